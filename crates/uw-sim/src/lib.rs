#![doc = include_str!("../README.md")]
//!
//! # Design notes
//!
//! A deterministic, seedable underwater mission simulator with ground truth.
//!
//! [`Simulation::new`] builds a [`World`] (seabed height field with a procedural texture of
//! sand, ripples, stones and rocks; debris, coral, seaweed, fish and ROVs), flies the vehicle
//! through its mission with the paper's surge dynamics in a current field, and samples every
//! sensor. Camera frames are rendered on demand ([`Simulation::render`]) with an underwater
//! image-formation model, so a long run does not hold a gigabyte of images.
//!
//! # Conventions
//! - World: x east, y north, z up; the surface is z = 0, the seabed near `-seabed_depth_m`.
//! - Body: x forward, y left, z up. Camera: optical frame (x right, y down, z forward),
//!   `body_from_camera` looks forward and 45 degrees down.
//! - IMU sample `k` holds the angular velocity and specific force that are constant over
//!   `[t_k, t_k + dt)`, the specific force in the body frame at `t_k`: integrating
//!   `p += v dt + ½ a dt²`, `v += a dt`, `R ← R exp(ω dt)` with `a = R f + g` reproduces the
//!   ground truth exactly. Gravity is `g = (0, 0, -9.81)`, so a vehicle at rest reads
//!   `f = (0, 0, +9.81)`.
//! - Dynamics: `m v' = F − D(v − c)`, `D(x) = Dv x|x| + Dc |x| x` (the paper's
//!   `F − Dv v² − Dc |v| v` with `v²` read sign-preserving, acting on the velocity relative to
//!   the water `c`), `m = 50`, `Dv = 0.5`, `Dc = 0.3`.
//!
//! # On disk
//! [`write_sequence`] writes an EuRoC-like folder: `mav0/cam0/data/<ns>.png` and
//! `mav0/cam0/data.csv` (and `cam1` for a stereo run), `mav0/imu0/data.csv` (EuRoC columns), `mav0/depth0/data.csv`,
//! `mav0/dvl0/data.csv`, `mav0/thrust0/data.csv`, `mav0/pose0/data.csv` (the noisy pose sensor),
//! `mav0/state_groundtruth_estimate0/data.csv` (EuRoC ground-truth columns), `objects.json`
//! (every object, class, pose, size, priority) and `sim.json` (configuration, intrinsics,
//! extrinsics).
//!
//! Dependencies: `nalgebra` (geometry), `rand`/`rand_distr` (seeded noise: `StdRng`, so the same
//! seed gives the same bytes with the same crate versions), `rayon` (rows rendered in parallel),
//! `image` (PNG output), `serde`/`serde_json` (configuration, `objects.json`), `thiserror`.

mod config;
mod noise;
mod output;
mod render;
mod sensors;
mod surface;
mod vehicle;
mod world;

pub use config::{CurrentConfig, MAX_STEPS, NoiseConfig, Preset, SimConfig, WaterConfig};
pub use output::write_sequence;
pub use render::RenderedFrame;
pub use sensors::GroundTruthState;
pub use surface::{SurfaceErrors, SurfaceKind, object_distance};
pub use world::{ObjectKind, SimObject, World};

use nalgebra::Isometry3;
use uw_core::{CameraIntrinsics, Measurement, Timestamp};

/// Errors of the simulator.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// A setting out of range, named.
    #[error("invalid simulation configuration: {0}")]
    Config(String),
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: std::path::PathBuf,
        /// What the system said.
        #[source]
        source: std::io::Error,
    },
    /// An output file could not be encoded or written.
    #[error("{path}: {reason}")]
    Write {
        /// The file.
        path: std::path::PathBuf,
        /// What failed.
        reason: String,
    },
    /// A frame index past the mission's frames.
    #[error("frame {index} does not exist ({count} frames)")]
    NoFrame {
        /// The index asked for.
        index: usize,
        /// Frames there are.
        count: usize,
    },
}

/// One simulated mission: world, ground truth, sensor stream and camera.
#[derive(Debug)]
pub struct Simulation {
    /// The configuration it was made from.
    pub config: SimConfig,
    /// The seabed and objects.
    pub world: World,
    ground_truth: Vec<GroundTruthState>,
    measurements: Vec<Measurement>,
    frame_steps: Vec<usize>,
    intrinsics: CameraIntrinsics,
}

impl Simulation {
    /// Generates the world, flies the mission and samples the sensors.
    pub fn new(config: SimConfig) -> Result<Self, SimError> {
        config.validate()?;
        let world = World::generate(&config)?;
        let mut ground_truth = vehicle::fly(&config, &world);
        let (measurements, frame_steps) = sensors::sample(&config, &mut ground_truth);
        let intrinsics = config.intrinsics()?;
        Ok(Self {
            config,
            world,
            ground_truth,
            measurements,
            frame_steps,
            intrinsics,
        })
    }

    /// Ground truth at the IMU rate.
    pub fn ground_truth(&self) -> &[GroundTruthState] {
        &self.ground_truth
    }

    /// Every non-camera measurement in timestamp order.
    pub fn measurements(&self) -> &[Measurement] {
        &self.measurements
    }

    /// The camera's pinhole model.
    pub fn intrinsics(&self) -> &CameraIntrinsics {
        &self.intrinsics
    }

    /// Where the camera sits on the vehicle.
    pub fn body_from_camera(&self) -> Isometry3<f64> {
        config::body_from_camera()
    }

    /// Camera frames of the mission.
    pub fn frame_count(&self) -> usize {
        self.frame_steps.len()
    }

    /// Time of frame `index`, `None` past the last.
    pub fn frame_stamp(&self, index: usize) -> Option<Timestamp> {
        self.frame_steps
            .get(index)
            .map(|&k| self.ground_truth[k].stamp)
    }

    /// Ground truth at the instant of frame `index`.
    pub fn frame_ground_truth(&self, index: usize) -> Option<&GroundTruthState> {
        self.frame_steps.get(index).map(|&k| &self.ground_truth[k])
    }

    /// Renders camera frame `index`.
    pub fn render(&self, index: usize) -> Result<RenderedFrame, SimError> {
        self.render_from(index, Isometry3::identity())
    }

    /// Boxes of the objects visible in a rendered frame, from its object-id buffer, with their
    /// true class and priority: a perfect detector, sorted by left edge.
    pub fn truth_boxes(&self, frame: &RenderedFrame) -> Vec<uw_core::Detection> {
        let width = frame.image.width_px as usize;
        let mut boxes: std::collections::BTreeMap<u16, (usize, usize, usize, usize)> =
            std::collections::BTreeMap::new();
        for (i, &id) in frame.object_ids.iter().enumerate() {
            if id == 0 {
                continue;
            }
            let (x, y) = (i % width, i / width);
            let b = boxes.entry(id).or_insert((x, y, x, y));
            *b = (b.0.min(x), b.1.min(y), b.2.max(x), b.3.max(y));
        }
        let mut detections: Vec<uw_core::Detection> = boxes
            .into_iter()
            .filter_map(|(id, (x0, y0, x1, y1))| {
                let object = self.world.objects.iter().find(|o| o.id == id)?;
                // Casts: pixel coordinates.
                Some(uw_core::Detection {
                    bbox: uw_core::BoundingBox {
                        x_min: x0 as f32,
                        y_min: y0 as f32,
                        x_max: (x1 + 1) as f32,
                        y_max: (y1 + 1) as f32,
                    },
                    class_id: object.class_id,
                    score: 1.0,
                    cleaning_priority: object.cleaning_priority,
                })
            })
            .collect();
        detections.sort_by(|a, b| a.bbox.x_min.total_cmp(&b.bbox.x_min));
        detections
    }

    /// Renders the right camera of the stereo pair (`stereo_baseline_m` to the right, same
    /// orientation: a rectified pair with the left camera's intrinsics).
    pub fn render_right(&self, index: usize) -> Result<RenderedFrame, SimError> {
        let baseline = self
            .config
            .stereo_baseline_m
            .ok_or_else(|| SimError::Config("no stereo_baseline_m configured".into()))?;
        let mut frame = self.render_from(index, Isometry3::translation(baseline, 0.0, 0.0))?;
        frame.image.camera = "cam1".into();
        Ok(frame)
    }

    fn render_from(
        &self,
        index: usize,
        left_from_camera: Isometry3<f64>,
    ) -> Result<RenderedFrame, SimError> {
        let gt = self.frame_ground_truth(index).ok_or(SimError::NoFrame {
            index,
            count: self.frame_count(),
        })?;
        let world_from_camera = gt.world_from_body * config::body_from_camera() * left_from_camera;
        Ok(render::render(
            &self.world,
            &self.config,
            &self.intrinsics,
            &world_from_camera,
            gt.stamp,
            index as u64,
        ))
    }
}
