//! Every parameter of every stage, with the paper's defaults, as one serde (TOML) document:
//! `uwnav config --print-default` prints it and `--config <toml>` reads it back.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use uw_detect::DetectorConfig;
use uw_ekf::{PaperEkfConfig, UwEkfConfig};
use uw_grid::GridConfig;
use uw_plan::PlannerConfig;
use uw_slam::SlamConfig;

use crate::PipelineError;

/// Which detector feeds the pipeline.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum DetectorChoice {
    /// No detection: no feature gating, no labels, no targets.
    None,
    /// The simulator's box sensor (every visible object with its true class, from the
    /// renderer's object ids); only for `--sim` runs.
    Sim,
    /// A YOLO ONNX model through `uw-detect`.
    Yolo {
        /// The ONNX model file.
        model: PathBuf,
        #[serde(default)]
        /// The detector's settings.
        config: DetectorConfig,
    },
    /// A detector service on another machine, over Zenoh (`uwnav serve detector`; the session
    /// is `[zenoh]`'s). Needs a uwnav built with the `zenoh` feature.
    Remote(RemoteDetectorConfig),
}

/// How frames travel to a remote detector.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FrameCodec {
    /// Lossless: the service's boxes equal a local detector's.
    Png,
    /// Lossy and about 10x smaller, for a thin tether (`jpeg_quality`).
    Jpeg,
}

/// A remote detector (`[detector] kind = "remote"`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RemoteDetectorConfig {
    /// The service's key prefix (its `--key`).
    pub key: String,
    /// A frame not answered within this is a frame without boxes, milliseconds.
    pub timeout_ms: u64,
    /// How frames are compressed on the wire.
    pub codec: FrameCodec,
    /// JPEG quality when `codec = "jpeg"`, 1-100.
    pub jpeg_quality: u8,
    /// Class names until the service says otherwise (it is asked at start).
    pub class_names: Vec<String>,
}

impl Default for RemoteDetectorConfig {
    fn default() -> Self {
        Self {
            key: "uwnav/detector".into(),
            // A CPU detector answers in 20-100 ms; a tether adds its round trip.
            timeout_ms: 2000,
            codec: FrameCodec::Png,
            jpeg_quality: 90,
            class_names: ["plastic", "bio", "rov"].map(String::from).into(),
        }
    }
}

/// The Zenoh session of a run (`[zenoh]`): the remote detector's and the live publisher's.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ZenohConfig {
    /// A Zenoh configuration file (JSON5, as Zenoh documents it: mode, endpoints, TLS,
    /// user/password); none: a loopback-only peer connecting to tcp/127.0.0.1:7447.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub config: Option<PathBuf>,
    /// Publish the run's topics (those of `run.mcap`) live, as rmw_zenoh lays out ROS 2
    /// topics.
    pub publish: bool,
    /// The ROS domain id of the published key expressions.
    pub domain_id: u32,
    /// The last level of the key expressions: `"rihs01"`, the type's hash, for ROS 2 Jazzy
    /// and later; `"humble"` for Humble's rmw_zenoh (`TypeHashNotSupported`).
    pub type_hash: TypeHashStyle,
}

/// How published key expressions end (`[zenoh] type_hash`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TypeHashStyle {
    /// The REP-2011 hash of the type (Jazzy and later).
    #[default]
    Rihs01,
    /// `TypeHashNotSupported` (Humble).
    Humble,
}

/// Which estimator fuses the sensors.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EstimatorChoice {
    /// `UwEkf` (`[ekf]`): IMU, depth, DVL and SLAM, with the map scale as a state.
    Uw,
    /// The paper's `PaperEkf` (`[paper_ekf]`): SLAM pose and thrust only; SLAM poses reach it
    /// already in the world (it cannot refine the scale).
    Paper,
}

/// How the composition itself behaves.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RunConfig {
    /// Frames waiting for the detector; a frame that finds the queue full is skipped.
    pub detection_queue: usize,
    /// Wait for every frame's detections before tracking it (reproducible offline runs). Off
    /// for live use: tracking then uses the newest detections no older than
    /// `max_detection_age_s`.
    pub lockstep_detection: bool,
    /// Oldest detections used for a frame when not in lockstep, seconds.
    pub max_detection_age_s: f64,
    /// Feed frames no faster than their stamps, so that a simulated or recorded run goes at
    /// the pace of a live one (for live subscribers, remote stages, fault drills). Off: as
    /// fast as the stages go.
    pub realtime: bool,
    /// Distance the vehicle travels (by the fused estimate) after SLAM initialises before the
    /// map scale is fitted and SLAM poses are fused.
    pub scale_warmup_m: f64,
    /// SLAM is fused only once the scale fit leaves less than this share of the
    /// dead-reckoned displacements unexplained (given up after 4 warm-up distances).
    pub max_scale_residual: f64,
    /// Sigma of the log scale handed to an estimator that refines it.
    pub scale_prior_sigma: f64,
    /// For an estimator that cannot refine the scale: SLAM position sigma grows by this
    /// times the distance from the map origin.
    pub slam_scale_sigma: f64,
    /// Floor of the SLAM position sigma, metres.
    pub slam_min_sigma_m: f64,
    /// Floor of the SLAM orientation sigma (per axis), radians, for an estimator that holds
    /// the map. The tracker's own figure is its frame-to-map noise, a fraction of a
    /// milliradian; the map's attitude in the world is only as good as the anchor and drifts.
    pub slam_min_sigma_rad: f64,
    /// Sigma of the start fix (the surface position the mission starts from), metres.
    pub start_fix_sigma_m: f64,
    /// Send the SLAM map to the grid every this many keyframes.
    pub map_every_keyframes: usize,
    /// Integrate the fused pose into the grid's `err_loc` every this many frames.
    pub pose_every_frames: usize,
    /// Replan at most this often, seconds, when a new target appears or the route is blocked.
    pub replan_interval_s: f64,
    /// A target this far from every known one is new.
    pub new_target_distance_m: f64,
    /// Grid target patches smaller than this many cells are noise, not debris.
    pub min_target_cells: usize,
    /// Debris inside a blocked zone is collected from the nearest free cell within this reach.
    pub collect_reach_m: f64,
    /// SLAM map points seen in fewer keyframes stay out of the grid.
    pub min_point_observations: u32,
    /// A sensor stream silent for longer than this is noted as stopped, seconds.
    pub sensor_timeout_s: f64,
    /// Range at which a detection is placed when no map point lies in its box, metres.
    pub detection_range_m: f64,
}

impl Default for RunConfig {
    fn default() -> Self {
        Self {
            detection_queue: 1,
            lockstep_detection: false,
            max_detection_age_s: 0.3,
            realtime: false,
            scale_warmup_m: 2.0,
            max_scale_residual: 0.05,
            scale_prior_sigma: 0.05,
            slam_scale_sigma: 0.02,
            slam_min_sigma_m: 0.03,
            slam_min_sigma_rad: 0.01,
            start_fix_sigma_m: 0.05,
            map_every_keyframes: 5,
            pose_every_frames: 5,
            replan_interval_s: 5.0,
            new_target_distance_m: 0.5,
            min_target_cells: 4,
            collect_reach_m: 0.8,
            min_point_observations: 3,
            sensor_timeout_s: 1.0,
            detection_range_m: 2.5,
        }
    }
}

/// The whole configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PipelineConfig {
    /// How the composition behaves (`[run]`).
    pub run: RunConfig,
    /// Which detector (`[detector]`).
    pub detector: DetectorChoice,
    /// The SLAM tracker (`[slam]`).
    pub slam: SlamConfig,
    /// Which estimator fuses the sensors.
    pub estimator: EstimatorChoice,
    /// Settings of `UwEkf` (`[ekf]`).
    pub ekf: UwEkfConfig,
    /// Settings of the paper's filter (`[paper_ekf]`).
    pub paper_ekf: PaperEkfConfig,
    /// The semantic grid (`[grid]`).
    pub grid: GridConfig,
    /// The route planner (`[planner]`).
    pub planner: PlannerConfig,
    /// What `run.mcap` holds (`[mcap]`).
    pub mcap: crate::mcap_out::McapConfig,
    /// Where `uwnav run --mcap` finds each sensor in a bag (`[mcap_input]`).
    pub mcap_input: crate::mcap_in::BagInputConfig,
    /// The Zenoh session, for a remote detector and live topics (`[zenoh]`).
    pub zenoh: ZenohConfig,
}

impl Default for PipelineConfig {
    fn default() -> Self {
        Self {
            run: RunConfig::default(),
            detector: DetectorChoice::Sim,
            slam: SlamConfig::default(),
            estimator: EstimatorChoice::Uw,
            paper_ekf: PaperEkfConfig::default(),
            // A tactical-grade MEMS gyro's turn-on bias is a few mrad/s; the estimator's
            // generic 0.1 rad/s prior lets DVL updates turn the heading while SLAM warms up
            // (measured: 1.1 m against 0.03 m fused RMSE over the first 12 s of sim seed 1).
            // A slow scale walk: 0.001/sqrt(s) gave 0.15 m fused RMSE on sim seeds 1 and 3
            // (60 s), 0.003 gave 0.66 m and 0.01 gave 0.86 m on seed 3 (it then follows
            // SLAM's own scale drift).
            ekf: UwEkfConfig {
                initial_gyro_bias_sigma: 0.01,
                log_scale_walk: 0.001,
                ..UwEkfConfig::default()
            },
            grid: GridConfig::default(),
            planner: PlannerConfig::default(),
            mcap: crate::mcap_out::McapConfig::default(),
            mcap_input: crate::mcap_in::BagInputConfig::default(),
            zenoh: ZenohConfig::default(),
        }
    }
}

impl PipelineConfig {
    /// The configuration as TOML (what `uwnav config --print-default` prints).
    pub fn to_toml(&self) -> Result<String, PipelineError> {
        toml::to_string(self).map_err(|e| PipelineError::Config(e.to_string()))
    }

    /// Parses a TOML document and [`validates`](Self::validate) it.
    pub fn from_toml(text: &str) -> Result<Self, PipelineError> {
        let config: Self =
            toml::from_str(text).map_err(|e| PipelineError::Config(e.to_string()))?;
        config.validate()?;
        Ok(config)
    }

    /// Reads a TOML file; unknown keys, non-finite numbers and out-of-range grid settings are
    /// errors naming the key.
    pub fn load(path: &Path) -> Result<Self, PipelineError> {
        let text = std::fs::read_to_string(path).map_err(|source| PipelineError::Io {
            path: path.into(),
            source,
        })?;
        let config: Self = toml::from_str(&text)
            .map_err(|e| PipelineError::Config(format!("{}: {e}", path.display())))?;
        config.validate().map_err(|e| match e {
            PipelineError::Config(reason) => {
                PipelineError::Config(format!("{}: {reason}", path.display()))
            }
            other => other,
        })?;
        Ok(config)
    }

    /// No parameter is NaN or infinite (TOML writes them as `nan` and `inf`; none of ours
    /// means anything then), and the grid's sizes are in range.
    pub fn validate(&self) -> Result<(), PipelineError> {
        let value =
            toml::Value::try_from(self).map_err(|e| PipelineError::Config(e.to_string()))?;
        if let Some((key, v)) = first_non_finite(&value, String::new()) {
            return Err(PipelineError::Config(format!(
                "{key} = {v}: must be a finite number"
            )));
        }
        self.grid
            .validate()
            .map_err(|e| PipelineError::Config(format!("[grid] {e}")))
    }
}

/// The dotted key of the first NaN or infinite number in a TOML value.
fn first_non_finite(value: &toml::Value, key: String) -> Option<(String, f64)> {
    match value {
        toml::Value::Float(v) if !v.is_finite() => Some((key, *v)),
        toml::Value::Table(table) => table.iter().find_map(|(k, v)| {
            let key = if key.is_empty() {
                k.clone()
            } else {
                format!("{key}.{k}")
            };
            first_non_finite(v, key)
        }),
        toml::Value::Array(items) => items
            .iter()
            .enumerate()
            .find_map(|(i, v)| first_non_finite(v, format!("{key}[{i}]"))),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_round_trips_through_toml() -> Result<(), PipelineError> {
        let config = PipelineConfig::default();
        let text = config.to_toml()?;
        assert_eq!(PipelineConfig::from_toml(&text)?, config);
        let yolo = PipelineConfig {
            detector: DetectorChoice::Yolo {
                model: "models/m.onnx".into(),
                config: DetectorConfig::default(),
            },
            ..config
        };
        assert_eq!(PipelineConfig::from_toml(&yolo.to_toml()?)?, yolo);
        let remote = PipelineConfig {
            detector: DetectorChoice::Remote(RemoteDetectorConfig::default()),
            zenoh: ZenohConfig {
                config: Some("zenoh.json5".into()),
                publish: true,
                domain_id: 3,
                type_hash: TypeHashStyle::Humble,
            },
            ..yolo
        };
        assert_eq!(PipelineConfig::from_toml(&remote.to_toml()?)?, remote);
        Ok(())
    }

    #[test]
    fn unknown_keys_are_named() {
        let err = PipelineConfig::from_toml("[run]\nreplan_every = 3\n");
        assert!(
            matches!(&err, Err(PipelineError::Config(m)) if m.contains("replan_every")),
            "{err:?}"
        );
    }
}
