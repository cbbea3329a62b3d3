//! What the detector service and its clients send: ROS 2 messages in CDR, so any Zenoh client
//! (or a ROS 2 node over rmw_zenoh) can ask the service too.
//!
//! | key | query payload | reply payload |
//! |---|---|---|
//! | `<prefix>/detect` | `sensor_msgs/CompressedImage` (PNG, or JPEG when asked) | `vision_msgs/Detection2DArray` (uw-ros' `convert::detections` layout) |
//! | `<prefix>/info` | none | JSON [`DetectorInfo`] |
//!
//! A frame the service cannot use gets an error reply whose payload is [`REFUSAL_PREFIX`] and
//! the reason, UTF-8 (Zenoh's own error replies, a timeout among them, have no such prefix).

use serde::{Deserialize, Serialize};
use uw_core::{Detection, ImageFrame};
use uw_ros::convert;
use uw_ros::msg::{CompressedImage, Detection2DArray};

use crate::ZenohError;

/// How the service's refusals begin.
pub const REFUSAL_PREFIX: &str = "refused: ";

/// The default key prefix of the detector service.
pub const DEFAULT_DETECTOR_KEY: &str = "uwnav/detector";

/// Largest frame the service decodes (a 4K camera has 8.3 Mpx): a request beyond it is refused
/// from the image header, before anything is allocated for its pixels.
pub const MAX_FRAME_PIXELS: u64 = 16_000_000;

/// How frames are compressed on the wire.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PixelCodec {
    /// Lossless: the service sees the very pixels, so its boxes equal a local detector's.
    Png,
    /// Lossy, about 10x smaller than PNG on camera frames: for a thin tether, where boxes may
    /// then differ slightly from a local detector's.
    Jpeg {
        /// 1-100.
        quality: u8,
    },
}

/// What `<prefix>/info` answers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DetectorInfo {
    /// Class names indexed by class id, as the service's detector has them.
    pub class_names: Vec<String>,
    /// What the service runs, for logs (a model file name).
    pub model: String,
}

/// The key a frame is sent to.
pub fn detect_key(prefix: &str) -> String {
    format!("{}/detect", prefix.trim_end_matches('/'))
}

/// The key the service describes itself on.
pub fn info_key(prefix: &str) -> String {
    format!("{}/info", prefix.trim_end_matches('/'))
}

/// A frame as a query payload.
pub fn encode_frame(frame: &ImageFrame, codec: PixelCodec) -> Result<Vec<u8>, ZenohError> {
    let image = match codec {
        PixelCodec::Png => convert::compressed_image_png(frame),
        PixelCodec::Jpeg { quality } => convert::compressed_image(frame, quality),
    }
    .map_err(|e| wire("frame", e))?;
    uw_ros::cdr::encode(&image).map_err(|e| wire("frame", e))
}

/// A query payload back as a frame of camera `camera`; refused beyond [`MAX_FRAME_PIXELS`].
pub fn decode_frame(payload: &[u8], camera: &str) -> Result<ImageFrame, ZenohError> {
    let image: CompressedImage = uw_ros::cdr::decode(payload).map_err(|e| wire("frame", e))?;
    let (w, h) = convert::compressed_image_size(&image).map_err(|e| wire("frame", e))?;
    let pixels = u64::from(w) * u64::from(h);
    if pixels > MAX_FRAME_PIXELS {
        return Err(ZenohError::Wire {
            what: "frame",
            reason: format!("{w}x{h} px is more than the {MAX_FRAME_PIXELS} px a frame may have"),
        });
    }
    convert::image_frame_from_compressed(&image, camera, (w, h)).map_err(|e| wire("frame", e))
}

/// Boxes as a reply payload.
pub fn encode_boxes(
    frame: &ImageFrame,
    boxes: &[Detection],
    class_names: &[String],
) -> Result<Vec<u8>, ZenohError> {
    uw_ros::cdr::encode(&convert::detections(frame.stamp, boxes, class_names))
        .map_err(|e| wire("detections", e))
}

/// A reply payload back as boxes, classes looked up in `class_names`.
pub fn decode_boxes(payload: &[u8], class_names: &[String]) -> Result<Vec<Detection>, ZenohError> {
    let message: Detection2DArray =
        uw_ros::cdr::decode(payload).map_err(|e| wire("detections", e))?;
    convert::boxes_from_detections(&message, class_names).map_err(|e| wire("detections", e))
}

fn wire(what: &'static str, e: uw_ros::RosError) -> ZenohError {
    ZenohError::Wire {
        what,
        reason: e.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use uw_core::{BoundingBox, ClassId, PixelFormat, Timestamp};

    use super::*;

    fn frame() -> Result<ImageFrame, Box<dyn std::error::Error>> {
        let data = (0..64 * 48 * 3).map(|i| (i % 253) as u8).collect();
        Ok(ImageFrame::new(
            Timestamp::new(3.25)?,
            "cam0",
            64,
            48,
            PixelFormat::Rgb8,
            data,
        )?)
    }

    #[test]
    fn png_frames_cross_unchanged() -> Result<(), Box<dyn std::error::Error>> {
        let f = frame()?;
        let back = decode_frame(&encode_frame(&f, PixelCodec::Png)?, "cam0")?;
        assert_eq!(back, f);
        let jpeg = decode_frame(&encode_frame(&f, PixelCodec::Jpeg { quality: 90 })?, "cam0")?;
        assert_eq!(
            (jpeg.width_px, jpeg.height_px, jpeg.stamp),
            (64, 48, f.stamp)
        );
        Ok(())
    }

    #[test]
    fn boxes_cross_unchanged() -> Result<(), Box<dyn std::error::Error>> {
        let names: Vec<String> = ["plastic", "bio", "rov"].map(String::from).into();
        let boxes = vec![Detection {
            bbox: BoundingBox::new(1.5, 2.25, 30.125, 40.0)?,
            class_id: ClassId(1),
            score: 0.812_345_6,
            cleaning_priority: 0.0,
        }];
        let back = decode_boxes(&encode_boxes(&frame()?, &boxes, &names)?, &names)?;
        assert_eq!(back, boxes);
        Ok(())
    }

    #[test]
    fn garbage_is_an_error_not_a_panic() {
        for bytes in [
            &b""[..],
            b"\x00\x01\x00\x00",
            b"\x00\x01\x00\x00\xff\xff\xff\xff",
        ] {
            assert!(decode_frame(bytes, "cam0").is_err());
            assert!(decode_boxes(bytes, &[]).is_err());
        }
    }
}
