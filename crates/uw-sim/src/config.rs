use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use uw_core::CameraIntrinsics;

use crate::SimError;

/// Most samples of the fastest sensor a simulation holds: 2 million (2.8 h of a 200 Hz IMU,
/// about 512 MB of ground truth).
pub const MAX_STEPS: usize = 2_000_000;

/// Named scenarios.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Preset {
    /// Clear water, no current, rich seabed texture.
    Calm,
    /// The paper's Table 2 setting: a current with gusts, sparse landmarks, moving fish.
    Current,
    /// Murky water: strong attenuation, backscatter, particles and blur.
    Turbid,
}

/// Optical properties of the water, per channel R, G, B.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WaterConfig {
    /// Attenuation coefficient, 1/m.
    pub attenuation_per_m: [f64; 3],
    /// Colour of the backscatter veil at infinite distance, [0, 1].
    pub veil: [f64; 3],
    /// Ambient (sun) light reaching the seabed, [0, 1].
    pub ambient: f64,
    /// Vehicle light strength and its distance scale (falloff 1 / (1 + (d / d0)^2)).
    pub light: f64,
    /// Distance scale `d0` of the light's falloff, metres.
    pub light_range_m: f64,
    /// Bright suspended particles per frame.
    pub particles: usize,
    /// Box-blur radius in pixels (0: none).
    pub blur_px: usize,
    /// Gaussian pixel noise, 8-bit units.
    pub pixel_noise: f64,
}

/// Water current: mean plus slowly varying gusts, m/s.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CurrentConfig {
    /// Mean current in the world frame, m/s.
    pub mean_mps: [f64; 3],
    /// Amplitude of the gusts, m/s.
    pub gust_mps: f64,
    /// Period of the gusts, seconds.
    pub gust_period_s: f64,
}

/// Sensor noise; [`NoiseConfig::none`] makes every sensor exact.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct NoiseConfig {
    /// Gyroscope white noise per sample, rad/s.
    pub gyro_sigma_radps: f64,
    /// Accelerometer white noise per sample, m/s².
    pub accel_sigma_mps2: f64,
    /// Random walk of the gyroscope bias, rad/s per √s.
    pub gyro_bias_walk: f64,
    /// Random walk of the accelerometer bias, m/s² per √s.
    pub accel_bias_walk: f64,
    /// 1-σ of the initial gyroscope bias, rad/s.
    pub gyro_bias_initial: f64,
    /// 1-σ of the initial accelerometer bias, m/s².
    pub accel_bias_initial: f64,
    /// Depth sensor noise, metres.
    pub depth_sigma_m: f64,
    /// DVL noise per axis, m/s.
    pub dvl_sigma_mps: f64,
    /// Probability per DVL sample of losing bottom lock, and of regaining it.
    pub dvl_loss_probability: f64,
    /// Probability per DVL sample of regaining bottom lock once lost.
    pub dvl_regain_probability: f64,
    /// Position noise of the noisy pose sensor, metres.
    pub pose_sigma_m: f64,
    /// Orientation noise of the noisy pose sensor, radians.
    pub pose_sigma_rad: f64,
    /// Random-walk drift of the noisy pose sensor, m per sqrt(s).
    pub pose_drift: f64,
    /// Probability that a depth, pose or thrust sample is lost.
    pub dropout_probability: f64,
    /// Probability that an IMU sample or a camera frame is lost.
    #[serde(default)]
    pub imu_dropout_probability: f64,
    #[serde(default)]
    /// Probability that a camera frame is lost.
    pub camera_dropout_probability: f64,
    /// Gaussian noise on the reported thrust, newtons.
    #[serde(default)]
    pub thrust_sigma_n: f64,
}

impl NoiseConfig {
    /// Every sensor exact: no noise, no bias, no dropout.
    pub fn none() -> Self {
        Self {
            gyro_sigma_radps: 0.0,
            accel_sigma_mps2: 0.0,
            gyro_bias_walk: 0.0,
            accel_bias_walk: 0.0,
            gyro_bias_initial: 0.0,
            accel_bias_initial: 0.0,
            depth_sigma_m: 0.0,
            dvl_sigma_mps: 0.0,
            dvl_loss_probability: 0.0,
            dvl_regain_probability: 1.0,
            pose_sigma_m: 0.0,
            pose_sigma_rad: 0.0,
            pose_drift: 0.0,
            dropout_probability: 0.0,
            imu_dropout_probability: 0.0,
            camera_dropout_probability: 0.0,
            thrust_sigma_n: 0.0,
        }
    }

    /// A tactical-grade MEMS IMU, a good pressure sensor and DVL.
    pub fn typical() -> Self {
        Self {
            gyro_sigma_radps: 2e-3,
            accel_sigma_mps2: 2e-2,
            gyro_bias_walk: 2e-5,
            accel_bias_walk: 2e-4,
            gyro_bias_initial: 2e-3,
            accel_bias_initial: 3e-2,
            depth_sigma_m: 0.02,
            dvl_sigma_mps: 0.01,
            dvl_loss_probability: 0.01,
            dvl_regain_probability: 0.2,
            pose_sigma_m: 0.05,
            pose_sigma_rad: 0.01,
            pose_drift: 0.01,
            dropout_probability: 0.02,
            imu_dropout_probability: 0.0,
            camera_dropout_probability: 0.0,
            thrust_sigma_n: 0.2,
        }
    }
}

/// Everything that defines a run. Same configuration, same bytes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SimConfig {
    /// Seed of every random draw: world, noise, dropouts.
    pub seed: u64,
    /// The preset the configuration started from.
    pub preset: Preset,
    /// Mission length, seconds.
    pub duration_s: f64,
    /// Survey area: x and y extent from the origin, metres.
    pub area_m: [f64; 2],
    /// Depth of the mean seabed below the surface, metres.
    pub seabed_depth_m: f64,
    /// Survey altitude above the mean seabed.
    pub altitude_m: f64,
    /// Distance between survey lanes, metres.
    pub lane_spacing_m: f64,
    /// Survey speed, m/s.
    pub cruise_speed_mps: f64,
    /// Stones and rocks per square metre of seabed (landmark density).
    pub landmarks_per_m2: f64,
    /// Debris objects (targets).
    pub debris: usize,
    /// Fish (biological, moving).
    pub fish: usize,
    /// Plants (biological, fixed).
    pub plants: usize,
    /// ROVs and equipment (obstacles).
    pub rovs: usize,
    /// IMU rate, Hz (the simulation step).
    pub imu_rate_hz: f64,
    /// Camera rate, Hz.
    pub camera_rate_hz: f64,
    /// Depth sensor rate, Hz.
    pub depth_rate_hz: f64,
    /// DVL rate, Hz.
    pub dvl_rate_hz: f64,
    /// Noisy pose sensor rate, Hz.
    pub pose_rate_hz: f64,
    /// Image width, pixels.
    pub width_px: u32,
    /// Image height, pixels.
    pub height_px: u32,
    /// Focal length, pixels.
    pub focal_px: f64,
    /// Water optics.
    pub water: WaterConfig,
    /// Water current.
    pub current: CurrentConfig,
    /// Sensor noise.
    pub noise: NoiseConfig,
    /// Fly these world waypoints instead of the lawn-mower survey.
    #[serde(default)]
    pub waypoints: Option<Vec<[f64; 3]>>,
    /// Render a right camera this far to the right of the left one (a rectified pair).
    #[serde(default)]
    pub stereo_baseline_m: Option<f64>,
    /// A Trash-ICRA19-layout dataset root: debris objects are textured with real crops of its
    /// plastic boxes.
    #[serde(default)]
    pub debris_texture_root: Option<std::path::PathBuf>,
}

impl SimConfig {
    /// The configuration of `preset` with `seed`.
    pub fn preset(preset: Preset, seed: u64) -> Self {
        let clear = WaterConfig {
            attenuation_per_m: [0.30, 0.07, 0.05],
            veil: [0.05, 0.32, 0.42],
            ambient: 0.55,
            light: 0.6,
            light_range_m: 4.0,
            particles: 0,
            blur_px: 0,
            pixel_noise: 1.5,
        };
        let mut c = Self {
            seed,
            preset,
            duration_s: 90.0,
            area_m: [24.0, 16.0],
            seabed_depth_m: 12.0,
            altitude_m: 2.5,
            lane_spacing_m: 4.0,
            cruise_speed_mps: 0.5,
            landmarks_per_m2: 3.0,
            debris: 12,
            fish: 2,
            plants: 6,
            rovs: 2,
            imu_rate_hz: 200.0,
            camera_rate_hz: 10.0,
            depth_rate_hz: 10.0,
            dvl_rate_hz: 5.0,
            pose_rate_hz: 10.0,
            width_px: 640,
            height_px: 480,
            focal_px: 400.0,
            water: clear,
            current: CurrentConfig {
                mean_mps: [0.0; 3],
                gust_mps: 0.0,
                gust_period_s: 30.0,
            },
            noise: NoiseConfig::typical(),
            waypoints: None,
            stereo_baseline_m: None,
            debris_texture_root: None,
        };
        match preset {
            Preset::Calm => {}
            Preset::Current => {
                c.current = CurrentConfig {
                    mean_mps: [0.12, -0.06, 0.0],
                    gust_mps: 0.08,
                    gust_period_s: 25.0,
                };
                c.landmarks_per_m2 = 0.6;
                c.fish = 8;
            }
            Preset::Turbid => {
                c.water = WaterConfig {
                    attenuation_per_m: [0.55, 0.22, 0.18],
                    veil: [0.12, 0.38, 0.40],
                    ambient: 0.35,
                    light: 0.8,
                    light_range_m: 3.0,
                    particles: 400,
                    blur_px: 1,
                    pixel_noise: 3.0,
                };
            }
        }
        c
    }

    /// Checks every field; a mission longer than [`MAX_STEPS`] samples of its fastest sensor
    /// is refused by name before anything is allocated.
    pub fn validate(&self) -> Result<(), SimError> {
        let positive = [
            ("duration_s", self.duration_s),
            ("area x", self.area_m[0]),
            ("area y", self.area_m[1]),
            ("seabed_depth_m", self.seabed_depth_m),
            ("altitude_m", self.altitude_m),
            ("lane_spacing_m", self.lane_spacing_m),
            ("cruise_speed_mps", self.cruise_speed_mps),
            ("imu_rate_hz", self.imu_rate_hz),
            ("camera_rate_hz", self.camera_rate_hz),
            ("depth_rate_hz", self.depth_rate_hz),
            ("dvl_rate_hz", self.dvl_rate_hz),
            ("pose_rate_hz", self.pose_rate_hz),
            ("focal_px", self.focal_px),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(SimError::Config(format!(
                    "{name} must be finite and > 0, got {v}"
                )));
            }
        }
        let fastest_hz = [
            self.imu_rate_hz,
            self.camera_rate_hz,
            self.depth_rate_hz,
            self.dvl_rate_hz,
            self.pose_rate_hz,
        ]
        .into_iter()
        .fold(0.0, f64::max);
        let steps = self.duration_s * fastest_hz;
        if steps > MAX_STEPS as f64 {
            return Err(SimError::Config(format!(
                "duration_s {} at {fastest_hz} Hz is {steps:.3e} samples; the simulation holds \
                 its whole ground truth in memory (about 256 bytes a sample) and takes at most \
                 {MAX_STEPS} (at 200 Hz, {:.1} h)",
                self.duration_s,
                MAX_STEPS as f64 / 200.0 / 3600.0
            )));
        }
        if self.altitude_m >= self.seabed_depth_m {
            return Err(SimError::Config(
                "altitude_m must be below the surface".into(),
            ));
        }
        if self
            .waypoints
            .as_ref()
            .is_some_and(|w| w.len() < 2 || w.iter().flatten().any(|v| !v.is_finite()))
        {
            return Err(SimError::Config(
                "waypoints: at least two, all finite".into(),
            ));
        }
        if self.width_px == 0 || self.height_px == 0 {
            return Err(SimError::Config("image size must be > 0".into()));
        }
        Ok(())
    }

    /// The camera's pinhole model; an invalid focal length or image size is refused.
    pub fn intrinsics(&self) -> Result<CameraIntrinsics, SimError> {
        CameraIntrinsics::new(
            self.focal_px,
            self.focal_px,
            f64::from(self.width_px) / 2.0,
            f64::from(self.height_px) / 2.0,
            self.width_px,
            self.height_px,
        )
        .map_err(|e| SimError::Config(e.to_string()))
    }
}

/// The camera 20 cm ahead of the body origin, looking forward and 45 degrees down.
pub fn body_from_camera() -> Isometry3<f64> {
    let (s, c) = std::f64::consts::FRAC_PI_4.sin_cos();
    let z_cam = Vector3::new(c, 0.0, -s);
    let x_cam = Vector3::new(0.0, -1.0, 0.0);
    let y_cam = z_cam.cross(&x_cam);
    let rotation = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x_cam, y_cam, z_cam]));
    Isometry3::from_parts(
        Translation3::new(0.2, 0.0, 0.0),
        UnitQuaternion::from_rotation_matrix(&rotation),
    )
}
