use nalgebra::{UnitVector3, Vector3};
use serde::{Deserialize, Serialize};

use crate::{CoreError, PoseWithCovariance, Timestamp};

/// Pixel layout of an [`ImageFrame`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum PixelFormat {
    /// One byte per pixel.
    Gray8,
    /// Three bytes per pixel, R then G then B.
    Rgb8,
}

impl PixelFormat {
    /// Bytes per pixel.
    pub fn channels(self) -> usize {
        match self {
            PixelFormat::Gray8 => 1,
            PixelFormat::Rgb8 => 3,
        }
    }
}

/// One camera image, row-major, tightly packed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ImageFrame {
    /// Exposure time.
    pub stamp: Timestamp,
    /// Which camera took it (`"cam0"`, `"cam1"`).
    pub camera: String,
    /// Width, pixels.
    pub width_px: u32,
    /// Height, pixels.
    pub height_px: u32,
    /// Layout of `data`.
    pub format: PixelFormat,
    /// Row-major pixels, `width_px * height_px * format.channels()` bytes.
    pub data: Vec<u8>,
}

impl ImageFrame {
    /// Checks the buffer length against the shape.
    pub fn new(
        stamp: Timestamp,
        camera: impl Into<String>,
        width_px: u32,
        height_px: u32,
        format: PixelFormat,
        data: Vec<u8>,
    ) -> Result<Self, CoreError> {
        let expected = width_px as usize * height_px as usize * format.channels();
        if data.len() != expected {
            return Err(CoreError::ShapeMismatch {
                what: "image buffer",
                expected,
                actual: data.len(),
            });
        }
        Ok(Self {
            stamp,
            camera: camera.into(),
            width_px,
            height_px,
            format,
            data,
        })
    }
}

fn check_finite(what: &'static str, values: &[f64]) -> Result<(), CoreError> {
    match values.iter().find(|v| !v.is_finite()) {
        Some(v) => Err(CoreError::NonFinite { what, value: *v }),
        None => Ok(()),
    }
}

/// Gyroscope and accelerometer reading in the IMU (= body) frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ImuSample {
    /// Sample time.
    pub stamp: Timestamp,
    /// Gyroscope reading in the body frame, rad/s.
    pub angular_velocity_radps: Vector3<f64>,
    /// Specific force (includes the reaction to gravity: +9.81 on z at rest, z up).
    pub linear_acceleration_mps2: Vector3<f64>,
}

impl ImuSample {
    /// Refuses non-finite readings.
    pub fn validate(&self) -> Result<(), CoreError> {
        check_finite(
            "IMU angular velocity",
            self.angular_velocity_radps.as_slice(),
        )?;
        check_finite("IMU acceleration", self.linear_acceleration_mps2.as_slice())
    }
}

/// Gravity ("down") in the body frame from an IMU log, at any instant: the negated mean
/// specific force over the `window_s` before it (causal, as on the vehicle).
#[derive(Debug, Clone, PartialEq)]
pub struct ImuGravity {
    samples: Vec<ImuSample>,
    /// Length of the averaging window before each instant, seconds.
    pub window_s: f64,
    /// The mean's magnitude may be this far off standard gravity; further off, the vehicle is
    /// accelerating and the mean is not gravity alone.
    pub tolerance_mps2: f64,
}

impl ImuGravity {
    /// Standard gravity, m/s^2.
    pub const G_MPS2: f64 = 9.806_65;

    /// From samples in any order; a quarter-second window and 0.5 m/s^2 tolerance (a
    /// cruising vehicle accelerates far less).
    pub fn new(mut samples: Vec<ImuSample>) -> Self {
        samples.sort_by(|a, b| a.stamp.as_secs().total_cmp(&b.stamp.as_secs()));
        Self {
            samples,
            window_s: 0.25,
            tolerance_mps2: 0.5,
        }
    }

    /// From the IMU samples of a measurement stream (the other kinds are skipped).
    pub fn from_measurements(measurements: &[Measurement]) -> Self {
        Self::new(
            measurements
                .iter()
                .filter_map(|m| match m {
                    Measurement::Imu(s) => Some(*s),
                    _ => None,
                })
                .collect(),
        )
    }

    /// `None` without samples in the window or when the vehicle is accelerating.
    pub fn down_in_body(&self, at: Timestamp) -> Option<UnitVector3<f64>> {
        let t = at.as_secs();
        let end = self.samples.partition_point(|s| s.stamp.as_secs() <= t);
        let begin = self
            .samples
            .partition_point(|s| s.stamp.as_secs() <= t - self.window_s);
        let window = &self.samples[begin..end];
        if window.is_empty() {
            return None;
        }
        let mean = window
            .iter()
            .map(|s| s.linear_acceleration_mps2)
            .sum::<Vector3<f64>>()
            / window.len() as f64;
        ((mean.norm() - Self::G_MPS2).abs() <= self.tolerance_mps2)
            .then(|| UnitVector3::try_new(-mean, 1e-9))
            .flatten()
    }
}

/// Depth below the surface from a pressure sensor, metres, positive down.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DepthSample {
    /// Sample time.
    pub stamp: Timestamp,
    /// Depth below the surface, metres (positive down).
    pub depth_m: f64,
    /// 1-σ noise of `depth_m`, metres.
    pub sigma_m: f64,
}

impl DepthSample {
    /// Refuses non-finite values.
    pub fn validate(&self) -> Result<(), CoreError> {
        check_finite("depth", &[self.depth_m, self.sigma_m])
    }
}

/// Doppler velocity log: velocity over ground in the body frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DvlSample {
    /// Sample time.
    pub stamp: Timestamp,
    /// Velocity over the seabed in the body frame, m/s.
    pub velocity_in_body_mps: Vector3<f64>,
    /// 1-σ noise per axis, m/s.
    pub sigma_mps: f64,
    /// False when the DVL lost bottom lock; the velocity is then meaningless.
    pub bottom_lock: bool,
}

impl DvlSample {
    /// Refuses non-finite values.
    pub fn validate(&self) -> Result<(), CoreError> {
        check_finite("DVL velocity", self.velocity_in_body_mps.as_slice())?;
        check_finite("DVL sigma", &[self.sigma_mps])
    }
}

/// Commanded thruster force along the body axes, newtons.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ThrustSample {
    /// Sample time.
    pub stamp: Timestamp,
    /// Thruster force in the body frame, newtons.
    pub force_in_body_n: Vector3<f64>,
}

impl ThrustSample {
    /// Refuses non-finite values.
    pub fn validate(&self) -> Result<(), CoreError> {
        check_finite("thrust", self.force_in_body_n.as_slice())
    }
}

/// Everything a state estimator can be fed, in timestamp order.
#[allow(
    clippy::large_enum_variant,
    reason = "a 360-byte value copied at sensor rates (<= 1 kHz) costs nothing; boxing would allocate per sample"
)]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Measurement {
    /// An inertial sample.
    Imu(ImuSample),
    /// A pressure depth.
    Depth(DepthSample),
    /// A Doppler velocity log sample.
    Dvl(DvlSample),
    /// The commanded thrust (input of a dynamics model).
    Thrust(ThrustSample),
    /// A pose from visual SLAM (`world_from_body` in the SLAM map frame) with its covariance.
    VisualPose(PoseWithCovariance),
}

impl Measurement {
    /// The sample's time.
    pub fn stamp(&self) -> Timestamp {
        match self {
            Measurement::Imu(m) => m.stamp,
            Measurement::Depth(m) => m.stamp,
            Measurement::Dvl(m) => m.stamp,
            Measurement::Thrust(m) => m.stamp,
            Measurement::VisualPose(m) => m.stamp,
        }
    }

    /// The sensor's name in messages: "IMU", "depth", "DVL", "thrust" or "pose".
    pub fn sensor_name(&self) -> &'static str {
        match self {
            Measurement::Imu(_) => "IMU",
            Measurement::Depth(_) => "depth",
            Measurement::Dvl(_) => "DVL",
            Measurement::Thrust(_) => "thrust",
            Measurement::VisualPose(_) => "pose",
        }
    }

    /// Rejects NaN and infinity anywhere in the payload.
    pub fn validate(&self) -> Result<(), CoreError> {
        match self {
            Measurement::Imu(m) => m.validate(),
            Measurement::Depth(m) => m.validate(),
            Measurement::Dvl(m) => m.validate(),
            Measurement::Thrust(m) => m.validate(),
            Measurement::VisualPose(m) => {
                let h = m.world_from_body.to_homogeneous();
                check_finite("visual pose", h.as_slice())
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn image_shape_checked() -> Result<(), CoreError> {
        let t = Timestamp::new(0.0)?;
        assert!(ImageFrame::new(t, "cam0", 4, 2, PixelFormat::Rgb8, vec![0; 24]).is_ok());
        let err = ImageFrame::new(t, "cam0", 4, 2, PixelFormat::Rgb8, vec![0; 8]);
        assert_eq!(
            err,
            Err(CoreError::ShapeMismatch {
                what: "image buffer",
                expected: 24,
                actual: 8
            })
        );
        Ok(())
    }

    #[test]
    fn nan_imu_rejected_and_serde_round_trip() -> Result<(), Box<dyn std::error::Error>> {
        let mut imu = ImuSample {
            stamp: Timestamp::new(1.0)?,
            angular_velocity_radps: Vector3::new(0.1, 0.0, -0.2),
            linear_acceleration_mps2: Vector3::new(0.0, 0.0, 9.81),
        };
        let m = Measurement::Imu(imu);
        m.validate()?;
        let back: Measurement = serde_json::from_str(&serde_json::to_string(&m)?)?;
        assert_eq!(back, m);
        imu.linear_acceleration_mps2.y = f64::NAN;
        assert!(Measurement::Imu(imu).validate().is_err());
        Ok(())
    }

    #[test]
    fn gravity_is_the_negated_mean_specific_force() -> Result<(), CoreError> {
        let g = ImuGravity::G_MPS2;
        let tilted = Vector3::new(0.0, g * 0.6, g * 0.8);
        let mut samples = Vec::new();
        for k in 0..100 {
            let jitter = if k % 2 == 0 { 0.1 } else { -0.1 };
            samples.push(ImuSample {
                stamp: Timestamp::new(f64::from(k) * 0.005)?,
                angular_velocity_radps: Vector3::zeros(),
                linear_acceleration_mps2: tilted + Vector3::x() * jitter,
            });
        }
        // Accelerating upward at 2 m/s^2 from 0.3 s on.
        for s in &mut samples[60..] {
            s.linear_acceleration_mps2 *= (g + 2.0) / g;
        }
        samples.reverse();
        let gravity = ImuGravity::new(samples);
        let down = gravity.down_in_body(Timestamp::new(0.2)?);
        assert!(
            down.is_some_and(|d| (d.into_inner() - Vector3::new(0.0, -0.6, -0.8)).norm() < 1e-3)
        );
        assert_eq!(gravity.down_in_body(Timestamp::new(-1.0)?), None);
        assert_eq!(gravity.down_in_body(Timestamp::new(0.49)?), None);
        assert!(gravity.down_in_body(Timestamp::new(0.29)?).is_some());
        Ok(())
    }
}
