//! kornia-slam 0.1.0 (monocular, its defaults, 2000 ORB features) on a KITTI-layout sequence, for
//! the side-by-side table of issue #21. Not part of the uwnav workspace: it is run by hand
//! (`docs/results.md`, "Real underwater footage", gives the commands), and scored with
//! `uwnav-eval eval traj`. Build: `cargo build --release --manifest-path
//! tools/kornia-slam-driver/Cargo.toml` (about 12 minutes on 2 cores: kornia-rs and faer).
//!
//! `kornia-slam-driver <sequence folder> <out.tum> [features]` writes the camera trajectory
//! (`world_from_camera`, TUM) of the frames kornia-slam tracked, and prints per-status counts
//! and frames per second (features and tracking, image decoding excluded).

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use kornia_3d::camera::PinholeCamera;
use kornia_3d::pose::Pose3d;
use kornia_image::{Image, ImageSize};
use kornia_imgproc::features::OrbDetector;
use kornia_slam::{Frame, SlamConfig, SlamSystem, TrackingStatus};

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let [_, dir, out, rest @ ..] = args.as_slice() else {
        bail!("usage: kornia-slam-driver <kitti sequence folder> <out.tum> [features]");
    };
    let features: usize = rest.first().map_or(Ok(2000), |f| f.parse())?;
    let dir = Path::new(dir);
    let camera = camera(dir)?;
    let times: Vec<f64> = std::fs::read_to_string(dir.join("times.txt"))?
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| l.trim().parse::<f64>())
        .collect::<Result<_, _>>()?;
    let mut images: Vec<PathBuf> = std::fs::read_dir(dir.join("image_0"))?
        .map(|e| e.map(|e| e.path()))
        .collect::<Result<_, _>>()?;
    images.sort();
    if images.len() != times.len() {
        bail!("{} images, {} times", images.len(), times.len());
    }
    let detector = OrbDetector {
        n_keypoints: features,
        ..Default::default()
    };
    let mut system = SlamSystem::new(camera, SlamConfig::default());
    let mut previous: Option<Image<u8, 1>> = None;
    let (mut busy, mut rows) = (Duration::ZERO, Vec::new());
    let (mut tracked, mut keyframes, mut skipped) = (0, 0, 0);
    let mut states = String::new();
    for (idx, (path, &t)) in images.iter().zip(&times).enumerate() {
        let grey = image::open(path)
            .with_context(|| path.display().to_string())?
            .to_luma8();
        let size = ImageSize {
            width: grey.width() as usize,
            height: grey.height() as usize,
        };
        let current = Image::<u8, 1>::new(size, grey.into_raw())?;
        let started = Instant::now();
        let orb = detector.detect_and_extract_u8(&current)?;
        let n = orb.keypoints_xy.len();
        let frame = Frame {
            idx,
            features: orb,
            pose_world_to_cam: Pose3d::IDENTITY,
            image_size: size,
            keypoint_colors: vec![[0; 3]; n],
            u_right: Vec::new(),
            depth: Vec::new(),
            keypoints_undist: Vec::new(),
        };
        let result = system.process_frame(frame, previous.as_ref(), &current, t, Vec::new());
        busy += started.elapsed();
        let ok = match result.status {
            TrackingStatus::Tracked => {
                tracked += 1;
                states.push('t');
                true
            }
            TrackingStatus::KeyframeAccepted => {
                keyframes += 1;
                states.push('k');
                true
            }
            TrackingStatus::Skipped => {
                skipped += 1;
                states.push('.');
                false
            }
        };
        if ok {
            rows.push(tum_row(t, &result.pose_world_to_cam.inverse()));
        }
        previous = Some(current);
    }
    std::fs::write(out, rows.join(""))?;
    println!(
        "{} frames: tracked {tracked}, keyframes {keyframes}, skipped {skipped} (posed {}); {:.2} frames/s",
        images.len(),
        rows.len(),
        images.len() as f64 / busy.as_secs_f64()
    );
    println!("per frame (t tracked, k keyframe, . skipped): {states}");
    Ok(())
}

/// The pinhole of `calib.txt`'s `P0` line (fx, cx, fy, cy), without distortion.
fn camera(dir: &Path) -> Result<PinholeCamera> {
    let text = std::fs::read_to_string(dir.join("calib.txt"))?;
    let line = text
        .lines()
        .find(|l| l.starts_with("P0:"))
        .context("no P0 line in calib.txt")?;
    let p: Vec<f64> = line[3..]
        .split_whitespace()
        .map(str::parse)
        .collect::<Result<_, _>>()?;
    if p.len() != 12 {
        bail!("P0 has {} numbers", p.len());
    }
    Ok(PinholeCamera {
        fx: p[0],
        fy: p[5],
        cx: p[2],
        cy: p[6],
        k1: 0.0,
        k2: 0.0,
        p1: 0.0,
        p2: 0.0,
    })
}

/// One TUM line: `t x y z qx qy qz qw` of a `world_from_camera` pose.
fn tum_row(t: f64, pose: &Pose3d) -> String {
    // kornia's matrices are column-major, as nalgebra's.
    let rotation = nalgebra::Matrix3::from_column_slice(&pose.rotation.to_cols_array());
    let q = nalgebra::UnitQuaternion::from_matrix(&rotation);
    let v = pose.translation;
    format!(
        "{t:.6} {} {} {} {} {} {} {}\n",
        v.x, v.y, v.z, q.i, q.j, q.k, q.w
    )
}
