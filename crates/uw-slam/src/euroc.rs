//! EuRoC MAV camera streams (`mav0/cam0`, `mav0/cam1`): `data.csv` (timestamp in ns, file
//! name), the images under `data/`, and the camera model from `sensor.yaml` (`intrinsics`,
//! `resolution`, radial-tangential `distortion_coefficients`, `T_BS`) or from uw-sim's
//! `sim.json` beside `mav0/` (already rectified). Distorted images are undistorted with OpenCV
//! when read, so the tracker sees a pinhole camera.

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Matrix3, Matrix4, Translation3, Vector3};
use opencv::core::{Mat, Vector};
use opencv::prelude::*;
use uw_core::{CameraIntrinsics, ImageFrame, PixelFormat, Timestamp};

use crate::SlamError;

/// One camera of a EuRoC sequence.
#[derive(Debug, Clone)]
pub struct EurocCamera {
    /// `cam0` or `cam1`.
    pub name: String,
    /// Image stamps and files, in time order.
    pub frames: Vec<(Timestamp, PathBuf)>,
    /// The pinhole model from `sensor.yaml`.
    pub intrinsics: CameraIntrinsics,
    /// `T_BS` of `sensor.yaml`.
    pub body_from_camera: Isometry3<f64>,
    /// k1, k2, p1, p2 (all zero: already rectified).
    pub distortion: [f64; 4],
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> SlamError + '_ {
    move |source| SlamError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// `line` 0: the file as a whole.
fn bad(path: &Path, line: usize, reason: impl std::fmt::Display) -> SlamError {
    let (path, reason) = (path.to_path_buf(), reason.to_string());
    if line == 0 {
        SlamError::Invalid { path, reason }
    } else {
        SlamError::Parse { path, line, reason }
    }
}

/// Largest `|RᵀR - I|` of `T_BS`'s rotation (EuRoC's are orthonormal to about 1e-9).
const T_BS_ROTATION_TOLERANCE: f64 = 1e-3;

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

type CameraModel = (CameraIntrinsics, Isometry3<f64>, [f64; 4]);

fn camera_model(dir: &Path, camera: &str) -> Result<CameraModel, SlamError> {
    let sim_json = dir.join("sim.json");
    if sim_json.is_file() {
        let text = std::fs::read_to_string(&sim_json).map_err(io(&sim_json))?;
        let meta: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| bad(&sim_json, e.line(), e))?;
        let intrinsics: CameraIntrinsics = serde_json::from_value(meta["intrinsics"].clone())
            .map_err(|e| bad(&sim_json, 0, format!("intrinsics: {e}")))?;
        let mut body_from_camera: Isometry3<f64> =
            serde_json::from_value(meta["body_from_camera"].clone())
                .map_err(|e| bad(&sim_json, 0, format!("body_from_camera: {e}")))?;
        if camera == "cam1" {
            // uw-sim's right camera: the baseline along the left camera's x axis.
            let baseline = meta["stereo_baseline_m"]
                .as_f64()
                .ok_or_else(|| bad(&sim_json, 0, "cam1 needs stereo_baseline_m (a stereo run)"))?;
            body_from_camera *= Translation3::new(baseline, 0.0, 0.0);
        }
        return Ok((intrinsics, body_from_camera, [0.0; 4]));
    }
    let yaml = dir.join("mav0").join(camera).join("sensor.yaml");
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
    if distortion.iter().any(|v| !v.is_finite()) {
        return Err(bad(&yaml, 0, "distortion_coefficients must be finite"));
    }
    let body_from_camera = match yaml_numbers(&text, "T_BS").filter(|v| v.len() == 16) {
        Some(t) => {
            let m = Matrix4::from_row_slice(&t);
            let rotation = m.fixed_view::<3, 3>(0, 0).into_owned();
            // nalgebra's nearest-rotation iteration never ends on NaN: check first, and
            // bound it anyway.
            let error = (rotation.transpose() * rotation - Matrix3::identity())
                .abs()
                .max();
            if !(t.iter().all(|v| v.is_finite())
                && error <= T_BS_ROTATION_TOLERANCE
                && rotation.determinant() > 0.0)
            {
                return Err(bad(
                    &yaml,
                    0,
                    format!(
                        "T_BS: the upper-left 3x3 is not a rotation (|RᵀR - I| = {error:.3e}, \
                         det = {:.3})",
                        rotation.determinant()
                    ),
                ));
            }
            Isometry3::from_parts(
                Translation3::from(Vector3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)])),
                uw_core::rotation_from_matrix(&rotation),
            )
        }
        None => Isometry3::identity(),
    };
    // Casts: image sizes.
    let intrinsics = CameraIntrinsics::new(k[0], k[1], k[2], k[3], res[0] as u32, res[1] as u32)
        .map_err(|e| bad(&yaml, 0, e))?;
    Ok((intrinsics, body_from_camera, distortion))
}

impl EurocCamera {
    /// Opens `mav0/<camera>` of the sequence at `dir`.
    pub fn open(dir: &Path, camera: &str) -> Result<Self, SlamError> {
        let folder = dir.join("mav0").join(camera);
        let csv = folder.join("data.csv");
        let text = std::fs::read_to_string(&csv).map_err(io(&csv))?;
        let (intrinsics, body_from_camera, distortion) = camera_model(dir, camera)?;
        let mut frames: Vec<(Timestamp, PathBuf)> = Vec::new();
        for (i, line) in text.lines().enumerate() {
            let line = line.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let Some((ns, name)) = line.split_once(',') else {
                return Err(bad(&csv, i + 1, "expected timestamp,filename"));
            };
            let ns: i64 = ns.trim().parse().map_err(|e| bad(&csv, i + 1, e))?;
            let stamp = Timestamp::from_nanos(ns);
            if let Some((last, _)) = frames.last()
                && stamp.as_secs() <= last.as_secs()
            {
                return Err(bad(&csv, i + 1, "timestamp is not after the previous one"));
            }
            frames.push((stamp, folder.join("data").join(name.trim())));
        }
        Ok(Self {
            name: camera.to_string(),
            frames,
            intrinsics,
            body_from_camera,
            distortion,
        })
    }

    /// Frame `index`, decoded (grey stays grey, colour becomes RGB) and undistorted when the
    /// camera has distortion.
    pub fn frame(&self, index: usize) -> Result<ImageFrame, SlamError> {
        let (stamp, path) = self.frames.get(index).ok_or_else(|| SlamError::Invalid {
            path: PathBuf::from(&self.name),
            reason: format!("frame {index} of {} does not exist", self.frames.len()),
        })?;
        let bytes = std::fs::read(path).map_err(io(path))?;
        let decoded = opencv::imgcodecs::imdecode(
            &Vector::<u8>::from_slice(&bytes),
            opencv::imgcodecs::IMREAD_UNCHANGED,
        )?;
        if decoded.empty() {
            return Err(SlamError::Image { path: path.clone() });
        }
        let (image, format) = match decoded.channels() {
            1 => (decoded, PixelFormat::Gray8),
            channels => {
                let code = if channels == 4 {
                    opencv::imgproc::COLOR_BGRA2RGB
                } else {
                    opencv::imgproc::COLOR_BGR2RGB
                };
                let mut rgb = Mat::default();
                opencv::imgproc::cvt_color(&decoded, &mut rgb, code, 0)?;
                (rgb, PixelFormat::Rgb8)
            }
        };
        let image = if self.distortion.iter().any(|&d| d != 0.0) {
            let k = &self.intrinsics;
            let camera =
                Mat::from_slice_2d(&[[k.fx, 0.0, k.cx], [0.0, k.fy, k.cy], [0.0, 0.0, 1.0]])?;
            let dist = Vector::<f64>::from_slice(&self.distortion);
            let mut undistorted = Mat::default();
            opencv::calib3d::undistort(&image, &mut undistorted, &camera, &dist, &camera)?;
            undistorted
        } else {
            image
        };
        // Casts: image sizes.
        let (w, h) = (image.cols() as u32, image.rows() as u32);
        Ok(ImageFrame::new(
            *stamp,
            &self.name,
            w,
            h,
            format,
            image.data_bytes()?.to_vec(),
        )?)
    }
}
