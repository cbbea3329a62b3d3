//! CDR payloads as ROS 2 puts them on the wire and in bags: a 4-byte encapsulation header
//! (`00 01 00 00` for little-endian plain CDR) and the message, aligned from the byte after
//! that header.

use byteorder::{BigEndian, LittleEndian};

use crate::{RosError, RosMessage};

/// Little-endian plain CDR, what every ROS 2 middleware on x86 and ARM writes.
const CDR_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// `message` as a ROS 2 CDR payload, little-endian.
pub fn encode<M: RosMessage>(message: &M) -> Result<Vec<u8>, RosError> {
    let body = cdr_encoding::to_vec::<M, LittleEndian>(message).map_err(|e| RosError::Cdr {
        type_name: M::NAME,
        reason: e.to_string(),
    })?;
    let mut payload = Vec::with_capacity(body.len() + CDR_LE.len());
    payload.extend_from_slice(&CDR_LE);
    payload.extend_from_slice(&body);
    Ok(payload)
}

/// A ROS 2 CDR payload (either byte order) as `M`.
pub fn decode<M: RosMessage>(payload: &[u8]) -> Result<M, RosError> {
    let cdr = |reason: String| RosError::Cdr {
        type_name: M::NAME,
        reason,
    };
    let (header, body) = payload
        .split_first_chunk::<4>()
        .ok_or_else(|| cdr(format!("{} bytes: no encapsulation header", payload.len())))?;
    let decoded = match header[..2] {
        [0x00, 0x01] => cdr_encoding::from_bytes::<M, LittleEndian>(body),
        [0x00, 0x00] => cdr_encoding::from_bytes::<M, BigEndian>(body),
        _ => {
            return Err(cdr(format!(
                "encapsulation {header:02x?} is not plain CDR (XCDR2 and PL_CDR are not read)"
            )));
        }
    };
    decoded.map(|(m, _)| m).map_err(|e| cdr(e.to_string()))
}

#[cfg(test)]
mod tests {
    use proptest::prelude::*;

    use super::*;
    use crate::msg::*;

    #[test]
    fn a_header_encodes_as_the_ros_2_layout() -> Result<(), RosError> {
        let header = Header {
            stamp: Time { sec: 3, nanosec: 5 },
            frame_id: "map".into(),
        };
        // Encapsulation, sec, nanosec, string length 4 (with its NUL), "map\0".
        let expected = [
            0, 1, 0, 0, 3, 0, 0, 0, 5, 0, 0, 0, 4, 0, 0, 0, b'm', b'a', b'p', 0,
        ];
        assert_eq!(encode(&header)?, expected);
        assert_eq!(decode::<Header>(&expected)?, header);
        Ok(())
    }

    #[test]
    fn doubles_align_to_8_from_the_body_start() -> Result<(), RosError> {
        // Header "map" ends at body offset 16; the f64 that follows starts at 16 (aligned).
        // With frame "ab" it ends at 15, and one pad byte comes first.
        let odometry = |frame: &str| Odometry {
            header: Header {
                stamp: Time::default(),
                frame_id: frame.into(),
            },
            ..Odometry::default()
        };
        let a = encode(&odometry("map"))?;
        let b = encode(&odometry("ab"))?;
        assert_eq!(a.len(), b.len());
        assert_eq!(decode::<Odometry>(&b)?, odometry("ab"));
        Ok(())
    }

    #[test]
    fn a_short_or_foreign_payload_is_refused_by_type() {
        assert!(matches!(
            decode::<Header>(&[0, 1]),
            Err(RosError::Cdr {
                type_name: "std_msgs/msg/Header",
                ..
            })
        ));
        assert!(decode::<Header>(&[0, 7, 0, 0, 1, 0, 0, 0]).is_err());
        assert!(decode::<Header>(&[0, 1, 0, 0, 1, 0]).is_err());
    }

    proptest! {
        #[test]
        fn odometry_round_trips(
            sec in any::<i32>(), nanosec in 0u32..1_000_000_000,
            frame in "[a-z_]{0,12}", values in proptest::collection::vec(-1e6f64..1e6, 36),
        ) {
            let mut covariance = [0.0; 36];
            covariance.copy_from_slice(&values);
            let message = Odometry {
                header: Header { stamp: Time { sec, nanosec }, frame_id: frame.clone() },
                child_frame_id: frame,
                pose: PoseWithCovariance { pose: Pose::default(), covariance },
                twist: TwistWithCovariance::default(),
            };
            let payload = encode(&message).map_err(|e| TestCaseError::fail(e.to_string()))?;
            let back: Odometry = decode(&payload).map_err(|e| TestCaseError::fail(e.to_string()))?;
            prop_assert_eq!(back, message);
        }
    }
}
