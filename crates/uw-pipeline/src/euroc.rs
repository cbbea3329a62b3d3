//! EuRoC MAV sequences (`mav0/`) for `uwnav run --euroc`: `cam0` images with `data.csv`,
//! `imu0/data.csv`, the ground truth (`state_groundtruth_estimate0` or `gt0`), and the
//! underwater extensions `uw-sim` writes in the same layout (`depth0`, `dvl0`, `thrust0`).
//!
//! The camera (model, frame list, undistortion) is read by `uw_slam::euroc::EurocCamera`.

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Vector3};
use uw_core::{DepthSample, DvlSample, ImuSample, Measurement, ThrustSample, Timestamp};
use uw_slam::euroc::EurocCamera;
use uw_traj::Trajectory;

use crate::PipelineError;

/// An opened sequence: camera, sensor stream, ground truth.
#[derive(Debug)]
pub struct EurocSequence {
    /// The sequence folder (holding `mav0/`).
    pub dir: PathBuf,
    /// `cam0`: frames, intrinsics, extrinsics.
    pub camera: EurocCamera,
    /// Every non-camera measurement, in timestamp order.
    pub measurements: Vec<Measurement>,
    /// The ground truth, when the folder has one.
    pub ground_truth: Option<Trajectory>,
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> PipelineError + '_ {
    move |source| PipelineError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// `line` 0: the file as a whole.
fn bad(path: &Path, line: usize, reason: impl std::fmt::Display) -> PipelineError {
    PipelineError::Output {
        path: path.to_path_buf(),
        reason: if line == 0 {
            reason.to_string()
        } else {
            format!("line {line}: {reason}")
        },
    }
}

/// The numeric rows of a EuRoC csv (comments and blank lines skipped), at least `columns`
/// wide, with their 1-based line numbers.
fn rows(path: &Path, columns: usize) -> Result<Vec<(usize, Vec<f64>)>, PipelineError> {
    let text = std::fs::read_to_string(path).map_err(io(path))?;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let v: Vec<f64> = line
            .split(',')
            .map(|f| f.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|e| bad(path, i + 1, e))?;
        if v.len() < columns {
            return Err(bad(
                path,
                i + 1,
                format!("{} columns, expected {columns}", v.len()),
            ));
        }
        out.push((i + 1, v));
    }
    Ok(out)
}

fn stamp(path: &Path, line: usize, ns: f64) -> Result<Timestamp, PipelineError> {
    if !ns.is_finite() {
        return Err(bad(path, line, "timestamp is not finite"));
    }
    Ok(Timestamp::from_nanos(ns as i64))
}

/// EuRoC's `imu0/data.csv`: stamp (ns), angular velocity (rad/s), linear acceleration (m/s²).
///
/// A stamp that repeats the line before is refused, naming both lines: an IMU gives one sample
/// per instant, so a repeat is a logging fault, and neither keeping both (a doubled, possibly
/// wild sample integrated twice) nor choosing one silently is safe. Stamps that go back are
/// kept; the pipeline counts and notes them.
pub fn read_imu(path: &Path) -> Result<Vec<ImuSample>, PipelineError> {
    let mut samples: Vec<(usize, ImuSample)> = Vec::new();
    for (line, v) in rows(path, 7)? {
        let sample = ImuSample {
            stamp: stamp(path, line, v[0])?,
            angular_velocity_radps: Vector3::new(v[1], v[2], v[3]),
            linear_acceleration_mps2: Vector3::new(v[4], v[5], v[6]),
        };
        if let Some((previous, last)) = samples.last()
            && last.stamp == sample.stamp
        {
            return Err(bad(
                path,
                line,
                format!("time {} ns repeats line {previous}", v[0]),
            ));
        }
        samples.push((line, sample));
    }
    Ok(samples.into_iter().map(|(_, s)| s).collect())
}

/// The ground-truth file of a sequence folder (holding `mav0/`): EuRoC's
/// `state_groundtruth_estimate0`, else the `gt0` that uw-sim and the shared segment use.
pub fn ground_truth_path(dir: &Path) -> Option<PathBuf> {
    ["state_groundtruth_estimate0/data.csv", "gt0/data.csv"]
        .iter()
        .map(|p| dir.join("mav0").join(p))
        .find(|p| p.is_file())
}

impl EurocSequence {
    /// Opens a EuRoC-layout folder: `cam0` with its `sensor.yaml`, `imu0` and, when present,
    /// depth, DVL, thrust and ground truth; problems name the file and line.
    pub fn open(dir: &Path) -> Result<Self, PipelineError> {
        let mav = dir.join("mav0");
        let cam_csv = mav.join("cam0/data.csv");
        if !cam_csv.is_file() {
            return Err(PipelineError::Config(format!(
                "{}: no camera images (mav0/cam0/data.csv); a run needs them (the bundled \
                 EuRoC segment has IMU and ground truth only: `cargo xtask eval localize --euroc` \
                 measures those)",
                dir.display()
            )));
        }
        let camera = EurocCamera::open(dir, "cam0")?;
        let mut measurements: Vec<Measurement> = read_imu(&mav.join("imu0/data.csv"))?
            .into_iter()
            .map(Measurement::Imu)
            .collect();
        let optional = |name: &str| Some(mav.join(name)).filter(|p| p.is_file());
        if let Some(path) = optional("depth0/data.csv") {
            for (line, v) in rows(&path, 3)? {
                measurements.push(Measurement::Depth(DepthSample {
                    stamp: stamp(&path, line, v[0])?,
                    depth_m: v[1],
                    sigma_m: v[2],
                }));
            }
        }
        if let Some(path) = optional("dvl0/data.csv") {
            for (line, v) in rows(&path, 6)? {
                measurements.push(Measurement::Dvl(DvlSample {
                    stamp: stamp(&path, line, v[0])?,
                    velocity_in_body_mps: Vector3::new(v[1], v[2], v[3]),
                    sigma_mps: v[4],
                    bottom_lock: v.get(5).is_none_or(|&b| b != 0.0),
                }));
            }
        }
        if let Some(path) = optional("thrust0/data.csv") {
            for (line, v) in rows(&path, 4)? {
                measurements.push(Measurement::Thrust(ThrustSample {
                    stamp: stamp(&path, line, v[0])?,
                    force_in_body_n: Vector3::new(v[1], v[2], v[3]),
                }));
            }
        }
        measurements.sort_by(|a, b| a.stamp().total_cmp(&b.stamp()));
        let ground_truth = ground_truth_path(dir)
            .map(|p| uw_traj::read_euroc(&p))
            .transpose()?;
        Ok(Self {
            dir: dir.to_path_buf(),
            camera,
            measurements,
            ground_truth,
        })
    }
}

impl crate::recorded::Recorded for EurocSequence {
    fn describe(&self) -> String {
        format!(
            "EuRoC-layout sequence {} ({} frames)",
            self.dir.display(),
            self.camera.frames.len()
        )
    }
    fn intrinsics(&self) -> uw_core::CameraIntrinsics {
        self.camera.intrinsics
    }
    fn body_from_camera(&self) -> Isometry3<f64> {
        self.camera.body_from_camera
    }
    fn frame_stamps(&self) -> Vec<Timestamp> {
        self.camera.frames.iter().map(|f| f.0).collect()
    }
    fn frame(&self, index: usize) -> Result<uw_core::ImageFrame, String> {
        self.camera.frame(index).map_err(|e| e.to_string())
    }
    fn measurements(&self) -> &[Measurement] {
        &self.measurements
    }
    fn ground_truth(&self) -> Option<&Trajectory> {
        self.ground_truth.as_ref()
    }
}

/// Runs the sequence through the pipeline (see [`crate::recorded::run_recorded`]).
pub fn run_sequence(
    seq: &EurocSequence,
    config: &crate::PipelineConfig,
    stream: Option<&mut crate::output::RunStream>,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<crate::sim::SimOutcome, PipelineError> {
    crate::recorded::run_recorded(seq, config, stream, progress)
}
