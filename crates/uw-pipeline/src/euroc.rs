//! EuRoC MAV sequences (`mav0/`) for `uwnav run --euroc`: `cam0` images with `data.csv`,
//! `imu0/data.csv`, the ground truth (`state_groundtruth_estimate0` or `gt0`), and the
//! underwater extensions `uw-sim` writes in the same layout (`depth0`, `dvl0`, `thrust0`).
//!
//! The camera model comes from `cam0/sensor.yaml` (EuRoC: `intrinsics`, `resolution`,
//! `distortion_coefficients` radial-tangential, `T_BS`) or from `sim.json` beside `mav0/`.
//! Distorted images are undistorted with OpenCV before tracking.

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Matrix4, Rotation3, Translation3, UnitQuaternion, Vector3};
use opencv::core::{Mat, Vector};
use opencv::prelude::*;
use uw_core::{
    CameraIntrinsics, DepthSample, DvlSample, ImageFrame, ImuSample, Measurement, PixelFormat,
    ThrustSample, Timestamp,
};
use uw_traj::Trajectory;

use crate::PipelineError;

/// An opened sequence: frame list, sensor stream, camera.
#[derive(Debug)]
pub struct EurocSequence {
    pub dir: PathBuf,
    pub frames: Vec<(Timestamp, PathBuf)>,
    /// Every non-camera measurement, in timestamp order.
    pub measurements: Vec<Measurement>,
    pub ground_truth: Option<Trajectory>,
    pub intrinsics: CameraIntrinsics,
    pub body_from_camera: Isometry3<f64>,
    /// k1, k2, p1, p2 (all zero: already rectified).
    pub distortion: [f64; 4],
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

/// The numbers in `key: [a, b, ...]` (one line) or `key:` followed by `data: [...]` lines.
fn yaml_numbers(text: &str, key: &str) -> Option<Vec<f64>> {
    let start = text.find(&format!("{key}:"))?;
    let rest = &text[start..];
    let open = rest.find('[')?;
    let close = rest[open..].find(']')? + open;
    rest[open + 1..close]
        .split(',')
        .map(|v| v.trim().parse::<f64>().ok())
        .collect()
}

fn camera_model(dir: &Path) -> Result<(CameraIntrinsics, Isometry3<f64>, [f64; 4]), PipelineError> {
    let sim_json = dir.join("sim.json");
    if sim_json.is_file() {
        let text = std::fs::read_to_string(&sim_json).map_err(io(&sim_json))?;
        let meta: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| bad(&sim_json, e.line(), e.to_string()))?;
        let intrinsics: CameraIntrinsics = serde_json::from_value(meta["intrinsics"].clone())
            .map_err(|e| bad(&sim_json, 0, format!("intrinsics: {e}")))?;
        let body_from_camera: Isometry3<f64> =
            serde_json::from_value(meta["body_from_camera"].clone())
                .map_err(|e| bad(&sim_json, 0, format!("body_from_camera: {e}")))?;
        return Ok((intrinsics, body_from_camera, [0.0; 4]));
    }
    let yaml = dir.join("mav0/cam0/sensor.yaml");
    let text = std::fs::read_to_string(&yaml).map_err(io(&yaml))?;
    let k = yaml_numbers(&text, "intrinsics").filter(|v| v.len() == 4);
    let res = yaml_numbers(&text, "resolution").filter(|v| v.len() == 2);
    let (Some(k), Some(res)) = (k, res) else {
        return Err(bad(
            &yaml,
            0,
            "needs intrinsics: [fu, fv, cu, cv] and resolution: [w, h]",
        ));
    };
    let d = yaml_numbers(&text, "distortion_coefficients").unwrap_or_default();
    let distortion = [0, 1, 2, 3].map(|i| d.get(i).copied().unwrap_or(0.0));
    let body_from_camera = match yaml_numbers(&text, "T_BS").filter(|v| v.len() == 16) {
        Some(t) => {
            let m = Matrix4::from_row_slice(&t);
            let r = Rotation3::from_matrix(&m.fixed_view::<3, 3>(0, 0).into_owned());
            Isometry3::from_parts(
                Translation3::from(Vector3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)])),
                UnitQuaternion::from_rotation_matrix(&r),
            )
        }
        None => Isometry3::identity(),
    };
    let intrinsics = CameraIntrinsics::new(k[0], k[1], k[2], k[3], res[0] as u32, res[1] as u32)
        .map_err(|e| bad(&yaml, 0, e))?;
    Ok((intrinsics, body_from_camera, distortion))
}

impl EurocSequence {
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
        let (intrinsics, body_from_camera, distortion) = camera_model(dir)?;
        let mut frames = Vec::new();
        let text = std::fs::read_to_string(&cam_csv).map_err(io(&cam_csv))?;
        for (i, line) in text.lines().enumerate() {
            let line = line.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let Some((ns, name)) = line.split_once(',') else {
                return Err(bad(&cam_csv, i + 1, "expected timestamp,filename"));
            };
            let ns: f64 = ns.trim().parse().map_err(|e| bad(&cam_csv, i + 1, e))?;
            frames.push((
                stamp(&cam_csv, i + 1, ns)?,
                mav.join("cam0/data").join(name.trim()),
            ));
        }
        if frames
            .windows(2)
            .any(|w| w[1].0.as_secs() <= w[0].0.as_secs())
        {
            return Err(PipelineError::Config(format!(
                "{}: frame timestamps are not increasing",
                cam_csv.display()
            )));
        }
        let mut measurements = Vec::new();
        let imu = mav.join("imu0/data.csv");
        for (line, v) in rows(&imu, 7)? {
            measurements.push(Measurement::Imu(ImuSample {
                stamp: stamp(&imu, line, v[0])?,
                angular_velocity_radps: Vector3::new(v[1], v[2], v[3]),
                linear_acceleration_mps2: Vector3::new(v[4], v[5], v[6]),
            }));
        }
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
        let ground_truth = ["state_groundtruth_estimate0/data.csv", "gt0/data.csv"]
            .iter()
            .map(|p| mav.join(p))
            .find(|p| p.is_file())
            .map(|p| uw_traj::read_euroc(&p))
            .transpose()?;
        Ok(Self {
            dir: dir.to_path_buf(),
            frames,
            measurements,
            ground_truth,
            intrinsics,
            body_from_camera,
            distortion,
        })
    }

    /// Frame `index`, decoded (and undistorted when the camera has distortion).
    pub fn frame(&self, index: usize) -> Result<ImageFrame, String> {
        let (stamp, path) = self
            .frames
            .get(index)
            .ok_or_else(|| format!("frame {index} does not exist"))?;
        let img = image::open(path).map_err(|e| format!("{}: {e}", path.display()))?;
        let (format, data, w, h) = match img {
            image::DynamicImage::ImageLuma8(g) => {
                let (w, h) = g.dimensions();
                (PixelFormat::Gray8, g.into_raw(), w, h)
            }
            other => {
                let rgb = other.to_rgb8();
                let (w, h) = rgb.dimensions();
                (PixelFormat::Rgb8, rgb.into_raw(), w, h)
            }
        };
        let data = if self.distortion.iter().any(|&d| d != 0.0) {
            self.undistort(&data, w, h, format)
                .map_err(|e| format!("{}: undistort: {e}", path.display()))?
        } else {
            data
        };
        ImageFrame::new(*stamp, "cam0", w, h, format, data)
            .map_err(|e| format!("{}: {e}", path.display()))
    }

    fn undistort(
        &self,
        data: &[u8],
        w: u32,
        h: u32,
        format: PixelFormat,
    ) -> opencv::Result<Vec<u8>> {
        let channels = format.channels() as i32;
        let src = Mat::new_rows_cols_with_data(h as i32, w as i32 * channels, data)?;
        let src = src.reshape(channels, h as i32)?;
        let k = &self.intrinsics;
        let camera = Mat::from_slice_2d(&[[k.fx, 0.0, k.cx], [0.0, k.fy, k.cy], [0.0, 0.0, 1.0]])?;
        let dist = Vector::<f64>::from_slice(&self.distortion);
        let mut dst = Mat::default();
        opencv::calib3d::undistort(&src, &mut dst, &camera, &dist, &camera)?;
        Ok(dst.data_bytes()?.to_vec())
    }
}

/// Runs the sequence through the pipeline; the grid is centred on the start, whose pose is the
/// first ground-truth pose (the start fix; identity without ground truth). Metrics against the
/// ground truth when there is one.
pub fn run_sequence(
    seq: &EurocSequence,
    config: &crate::PipelineConfig,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<crate::sim::SimOutcome, PipelineError> {
    let first = seq
        .frames
        .first()
        .map(|f| f.0)
        .ok_or_else(|| PipelineError::Config(format!("{}: no frames", seq.dir.display())))?;
    let start = seq
        .ground_truth
        .as_ref()
        .and_then(|t| {
            t.poses
                .iter()
                .find(|p| p.stamp.as_secs() >= first.as_secs() - 0.05)
        })
        .map_or(Isometry3::identity(), |p| p.world_from_body);
    let sigma = config.run.start_fix_sigma_m;
    let mut cov = nalgebra::Matrix6::identity() * (sigma * sigma);
    for i in 3..6 {
        cov[(i, i)] = 1e-4;
    }
    let fix = uw_core::PoseWithCovariance::new(first, start, cov)
        .map_err(|e| PipelineError::Config(e.to_string()))?;
    let g = &config.grid;
    let grid = uw_grid::GridConfig {
        origin_m: [
            start.translation.x - 0.5 * g.width_m,
            start.translation.y - 0.5 * g.height_m,
        ],
        ..g.clone()
    };
    let stages = crate::sim::build_stages(config, seq.intrinsics, grid, None)?;
    let mut pipeline = crate::Pipeline::new(
        stages,
        config.run.clone(),
        config.planner,
        seq.body_from_camera,
        Some(fix),
    )?;
    if seq.ground_truth.is_none() {
        pipeline
            .record
            .notes
            .push("no ground truth: the start fix is the identity".into());
    }
    let n = seq.frames.len();
    let started = std::time::Instant::now();
    let frames = (0..n).map(|i| seq.frame(i).map(|f| (i, f)));
    let error = crate::sim::drive(&mut pipeline, &seq.measurements, frames, &mut |i| {
        progress(i + 1, n)
    });
    let (record, stages) = pipeline.finish();
    let wall_s = started.elapsed().as_secs_f64();
    let ground_truth = seq.ground_truth.clone().unwrap_or_default();
    let metrics = crate::sim::mission_metrics(
        &record,
        &stages,
        &ground_truth,
        &seq.body_from_camera,
        wall_s,
    )?;
    Ok(crate::sim::SimOutcome {
        record,
        stages,
        ground_truth,
        metrics,
        data: format!("EuRoC-layout sequence {} ({n} frames)", seq.dir.display()),
        body_from_camera: seq.body_from_camera,
        error,
    })
}
