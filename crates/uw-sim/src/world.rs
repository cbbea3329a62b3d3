use nalgebra::{Point2, Point3, Vector3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use uw_core::ClassId;

use crate::SimConfig;
use crate::noise::{fbm, value};

/// What an object is; the class follows from it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ObjectKind {
    /// Plastic debris on the seabed: the thing to collect.
    Debris,
    /// Coral or seaweed: biological, static, to be avoided.
    Plant,
    /// A fish: biological, moving on a circle.
    Fish,
    /// An ROV or equipment: an obstacle.
    Rov,
}

impl ObjectKind {
    /// The detector class of this kind.
    pub fn class(self) -> ClassId {
        match self {
            ObjectKind::Debris => ClassId::PLASTIC,
            ObjectKind::Plant | ObjectKind::Fish => ClassId::BIO,
            ObjectKind::Rov => ClassId::ROV,
        }
    }
}

/// One object of the world, an ellipsoid with radii (r, r, half_height).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SimObject {
    /// Its id in [`RenderedFrame::object_ids`](crate::RenderedFrame::object_ids) (from 1).
    pub id: u16,
    /// What it is.
    pub kind: ObjectKind,
    /// Its detector class.
    pub class_id: ClassId,
    /// Centre at t = 0 (for fish, the centre of its circle plus the radius along its phase).
    pub position_m: Point3<f64>,
    /// Horizontal radius, metres.
    pub radius_m: f64,
    /// Half its height, metres.
    pub half_height_m: f64,
    /// Cleaning priority in [0, 1].
    pub cleaning_priority: f32,
    /// Whether the vehicle must avoid it.
    pub obstacle: bool,
    /// Colour, linear RGB in [0, 1].
    pub rgb: [f64; 3],
    /// Index into [`World::crops`]: a real debris photo mapped onto the object from above.
    pub texture: Option<usize>,
    /// Fish only: circle centre, radius, angular speed (rad/s) and phase.
    pub orbit: Option<([f64; 2], f64, f64, f64)>,
}

impl SimObject {
    /// Centre at time `t_s`.
    pub fn center_at(&self, t_s: f64) -> Point3<f64> {
        match self.orbit {
            Some((c, r, w, phase)) => {
                let a = w * t_s + phase;
                Point3::new(c[0] + r * a.cos(), c[1] + r * a.sin(), self.position_m.z)
            }
            None => self.position_m,
        }
    }
}

/// Seabed and objects.
#[derive(Debug, Clone)]
pub struct World {
    /// The seed it was generated from.
    pub seed: u64,
    /// Extent covered by the height field and texture (the survey area plus a margin).
    pub min_m: Point2<f64>,
    /// Upper corner of that extent.
    pub max_m: Point2<f64>,
    /// Mean seabed height, world z, metres.
    pub mean_seabed_z_m: f64,
    height_res_m: f64,
    height_w: usize,
    height_h: usize,
    heights: Vec<f32>,
    texture_res_m: f64,
    texture_w: usize,
    texture_h: usize,
    /// RGB albedo, row-major.
    texture: Vec<[u8; 3]>,
    /// Everything on the seabed and in the water.
    pub objects: Vec<SimObject>,
    /// Debris crops (RGB, `CROP_PX` square) from a Trash-ICRA19-layout dataset.
    pub crops: Vec<Vec<[u8; 3]>>,
}

/// Side of a debris crop texture in pixels.
pub const CROP_PX: usize = 64;

/// Plastic boxes (class 0) of a Trash-ICRA19 train split, cropped and resized, up to `max`,
/// taken from evenly spaced label files so that they come from many sequences. Files that
/// cannot be read are skipped (this texture is decoration, not data).
fn load_crops(root: &std::path::Path, max: usize) -> Result<Vec<Vec<[u8; 3]>>, crate::SimError> {
    let dir = root.join("dataset").join("train");
    let mut labels: Vec<std::path::PathBuf> = std::fs::read_dir(&dir)
        .map_err(|source| crate::SimError::Io {
            path: dir.clone(),
            source,
        })?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "txt"))
        .collect();
    labels.sort();
    let stride = (labels.len() / (4 * max.max(1))).max(1);
    let mut crops = Vec::new();
    for label in labels.iter().step_by(stride) {
        if crops.len() >= max {
            break;
        }
        let Ok(text) = std::fs::read_to_string(label) else {
            continue;
        };
        let Some(b) = text
            .lines()
            .filter_map(|l| {
                let v: Vec<f64> = l
                    .split_whitespace()
                    .filter_map(|f| f.parse().ok())
                    .collect();
                (v.len() == 5 && v[0] == 0.0 && v[1..].iter().all(|x| (0.0..=1.0).contains(x)))
                    .then(|| [v[1], v[2], v[3], v[4]])
            })
            .next()
        else {
            continue;
        };
        let Ok(img) = image::open(label.with_extension("jpg")) else {
            continue;
        };
        let img = img.to_rgb8();
        let (w, h) = (f64::from(img.width()), f64::from(img.height()));
        let (x0, y0) = (
            ((b[0] - b[2] / 2.0) * w).max(0.0) as u32,
            ((b[1] - b[3] / 2.0) * h).max(0.0) as u32,
        );
        let (cw, ch) = (((b[2] * w) as u32).max(2), ((b[3] * h) as u32).max(2));
        if x0 + cw > img.width() || y0 + ch > img.height() {
            continue;
        }
        let crop = image::imageops::crop_imm(&img, x0, y0, cw, ch).to_image();
        let small = image::imageops::resize(
            &crop,
            CROP_PX as u32,
            CROP_PX as u32,
            image::imageops::FilterType::Triangle,
        );
        crops.push(small.pixels().map(|p| p.0).collect());
    }
    Ok(crops)
}

const MARGIN_M: f64 = 12.0;

impl World {
    /// The world of `config`: seabed, textures and objects from its seed.
    pub fn generate(config: &SimConfig) -> Result<World, crate::SimError> {
        let seed = config.seed;
        let mut rng = StdRng::seed_from_u64(seed ^ 0x5EA_BED);
        let min_m = Point2::new(-MARGIN_M, -MARGIN_M);
        let max_m = Point2::new(config.area_m[0] + MARGIN_M, config.area_m[1] + MARGIN_M);
        let mean_seabed_z_m = -config.seabed_depth_m;
        let extent = max_m - min_m;
        // Rocks: height bumps and dark patches; stones: flat patches. Their number sets how many
        // landmarks the camera finds.
        let area = extent.x * extent.y;
        let n_rocks = (area * config.landmarks_per_m2 * 0.015) as usize;
        let n_stones = (area * config.landmarks_per_m2) as usize;
        let rocks: Vec<(Point2<f64>, f64, f64)> = (0..n_rocks)
            .map(|_| {
                let p = Point2::new(
                    rng.random_range(min_m.x..max_m.x),
                    rng.random_range(min_m.y..max_m.y),
                );
                (p, rng.random_range(0.3..1.2), rng.random_range(0.15..0.6))
            })
            .collect();
        let stones: Vec<(Point2<f64>, f64, f64)> = (0..n_stones)
            .map(|_| {
                let p = Point2::new(
                    rng.random_range(min_m.x..max_m.x),
                    rng.random_range(min_m.y..max_m.y),
                );
                (p, rng.random_range(0.03..0.18), rng.random_range(0.25..1.0))
            })
            .collect();
        let ripple_angle: f64 = rng.random_range(0.0..std::f64::consts::PI);
        let (ra_s, ra_c) = ripple_angle.sin_cos();
        let sparse = config.landmarks_per_m2 < 1.0;

        let height_res_m = 0.1;
        let (height_w, height_h) = (
            (extent.x / height_res_m) as usize + 1,
            (extent.y / height_res_m) as usize + 1,
        );
        let heights: Vec<f32> = (0..height_w * height_h)
            .into_par_iter()
            .map(|i| {
                let (x, y) = (
                    min_m.x + (i % height_w) as f64 * height_res_m,
                    min_m.y + (i / height_w) as f64 * height_res_m,
                );
                let mut z = mean_seabed_z_m + 0.8 * (fbm(seed ^ 11, x / 12.0, y / 12.0, 3) - 0.5);
                z += 0.03 * ((x * ra_c + y * ra_s) / 0.35 * std::f64::consts::TAU).sin();
                for (p, r, h) in &rocks {
                    let d2 = (x - p.x).powi(2) + (y - p.y).powi(2);
                    if d2 < r * r {
                        z += h * (1.0 - d2 / (r * r)).sqrt();
                    }
                }
                z as f32
            })
            .collect();

        let texture_res_m = 0.02;
        let (texture_w, texture_h) = (
            (extent.x / texture_res_m) as usize + 1,
            (extent.y / texture_res_m) as usize + 1,
        );
        // Stones binned on a coarse grid so each texel only tests its neighbours.
        let bin_m = 0.5;
        let (bins_w, bins_h) = (
            (extent.x / bin_m) as usize + 1,
            (extent.y / bin_m) as usize + 1,
        );
        let mut bins: Vec<Vec<usize>> = vec![Vec::new(); bins_w * bins_h];
        for (k, (p, _, _)) in stones.iter().enumerate() {
            let (bx, by) = (
                ((p.x - min_m.x) / bin_m) as usize,
                ((p.y - min_m.y) / bin_m) as usize,
            );
            bins[by.min(bins_h - 1) * bins_w + bx.min(bins_w - 1)].push(k);
        }
        let texture: Vec<[u8; 3]> = (0..texture_w * texture_h)
            .into_par_iter()
            .map(|i| {
                let (x, y) = (
                    min_m.x + (i % texture_w) as f64 * texture_res_m,
                    min_m.y + (i / texture_w) as f64 * texture_res_m,
                );
                // Sand: warm grey with multi-scale mottling (fine detail only where landmarks are rich).
                let detail = if sparse { 0.15 } else { 0.55 };
                let mottle = 0.75
                    + 0.35 * (fbm(seed ^ 23, x / 1.5, y / 1.5, 3) - 0.5)
                    + detail * (value(seed ^ 29, x / 0.06, y / 0.06) - 0.5);
                let ripple = 1.0
                    + 0.12
                        * ((x * ra_c + y * ra_s) / 0.35 * std::f64::consts::TAU
                            + 3.0 * value(seed ^ 31, x / 2.0, y / 2.0))
                        .sin();
                let mut rgb = [
                    0.78 * mottle * ripple,
                    0.72 * mottle * ripple,
                    0.55 * mottle * ripple,
                ];
                let (bx, by) = (
                    ((x - min_m.x) / bin_m) as i64,
                    ((y - min_m.y) / bin_m) as i64,
                );
                for dy in -1..=1 {
                    for dx in -1..=1 {
                        let (cx, cy) = (bx + dx, by + dy);
                        if cx < 0 || cy < 0 || cx >= bins_w as i64 || cy >= bins_h as i64 {
                            continue;
                        }
                        for &k in &bins[cy as usize * bins_w + cx as usize] {
                            let (p, r, shade) = stones[k];
                            if (x - p.x).powi(2) + (y - p.y).powi(2) < r * r {
                                let grain =
                                    0.8 + 0.4 * value(seed ^ (k as u64), x / 0.03, y / 0.03);
                                rgb = [
                                    0.35 * shade * grain,
                                    0.33 * shade * grain,
                                    0.30 * shade * grain,
                                ];
                            }
                        }
                    }
                }
                for (p, r, _) in &rocks {
                    let d2 = (x - p.x).powi(2) + (y - p.y).powi(2);
                    if d2 < r * r {
                        let g = 0.3 + 0.4 * fbm(seed ^ 37, x / 0.15, y / 0.15, 2);
                        rgb = [g * 0.9, g * 0.85, g * 0.8];
                    }
                }
                rgb.map(|c| (c.clamp(0.0, 1.0) * 255.0) as u8)
            })
            .collect();

        let mut world = World {
            seed,
            min_m,
            max_m,
            mean_seabed_z_m,
            height_res_m,
            height_w,
            height_h,
            heights,
            texture_res_m,
            texture_w,
            texture_h,
            texture,
            objects: Vec::new(),
            crops: match &config.debris_texture_root {
                Some(root) => load_crops(root, config.debris)?,
                None => Vec::new(),
            },
        };
        world.objects = place_objects(config, &world, &mut rng);
        Ok(world)
    }

    /// Seabed height (world z) at a horizontal position, bilinear; the mean outside the field.
    pub fn seabed_z(&self, x: f64, y: f64) -> f64 {
        self.seabed(x, y).0
    }

    /// Height and its gradient (dz/dx, dz/dy) of the bilinear patch at a position.
    pub fn seabed(&self, x: f64, y: f64) -> (f64, f64, f64) {
        let (u, v) = (
            (x - self.min_m.x) / self.height_res_m,
            (y - self.min_m.y) / self.height_res_m,
        );
        if u < 0.0 || v < 0.0 || u >= (self.height_w - 1) as f64 || v >= (self.height_h - 1) as f64
        {
            return (self.mean_seabed_z_m, 0.0, 0.0);
        }
        let (iu, iv) = (u as usize, v as usize);
        let (tu, tv) = (u - iu as f64, v - iv as f64);
        let i = iv * self.height_w + iu;
        let (a, b) = (f64::from(self.heights[i]), f64::from(self.heights[i + 1]));
        let (c, d) = (
            f64::from(self.heights[i + self.height_w]),
            f64::from(self.heights[i + self.height_w + 1]),
        );
        let top = a + (b - a) * tu;
        let bottom = c + (d - c) * tu;
        let z = top + (bottom - top) * tv;
        let dzdu = (b - a) * (1.0 - tv) + (d - c) * tv;
        let dzdv = bottom - top;
        (z, dzdu / self.height_res_m, dzdv / self.height_res_m)
    }

    /// Seabed albedo in [0, 1], bilinear.
    pub fn albedo(&self, x: f64, y: f64) -> [f64; 3] {
        let (u, v) = (
            (x - self.min_m.x) / self.texture_res_m,
            (y - self.min_m.y) / self.texture_res_m,
        );
        if u < 0.0
            || v < 0.0
            || u >= (self.texture_w - 1) as f64
            || v >= (self.texture_h - 1) as f64
        {
            return [0.5, 0.47, 0.38];
        }
        let (iu, iv) = (u as usize, v as usize);
        let (tu, tv) = (u - iu as f64, v - iv as f64);
        let i = iv * self.texture_w + iu;
        let (a, b) = (self.texture[i], self.texture[i + 1]);
        let (c, d) = (
            self.texture[i + self.texture_w],
            self.texture[i + self.texture_w + 1],
        );
        let (wa, wb, wc, wd) = (
            (1.0 - tu) * (1.0 - tv),
            tu * (1.0 - tv),
            (1.0 - tu) * tv,
            tu * tv,
        );
        std::array::from_fn(|k| {
            (f64::from(a[k]) * wa
                + f64::from(b[k]) * wb
                + f64::from(c[k]) * wc
                + f64::from(d[k]) * wd)
                / 255.0
        })
    }

    /// Seabed normal from the height gradient (for shading).
    pub fn seabed_normal(&self, x: f64, y: f64) -> Vector3<f64> {
        let (_, dzdx, dzdy) = self.seabed(x, y);
        Vector3::new(-dzdx, -dzdy, 1.0).normalize()
    }
}

fn place_objects(config: &SimConfig, world: &World, rng: &mut StdRng) -> Vec<SimObject> {
    let [ax, ay] = config.area_m;
    let mut objects = Vec::new();
    let kinds = std::iter::repeat_n(ObjectKind::Debris, config.debris)
        .chain(std::iter::repeat_n(ObjectKind::Plant, config.plants))
        .chain(std::iter::repeat_n(ObjectKind::Rov, config.rovs))
        .chain(std::iter::repeat_n(ObjectKind::Fish, config.fish));
    for kind in kinds {
        // Rejection sampling keeps static objects apart (1.5 m between surfaces).
        let mut placed = None;
        for _ in 0..200 {
            let p = Point2::new(
                rng.random_range(1.0..ax - 1.0),
                rng.random_range(1.0..ay - 1.0),
            );
            let r: f64 = match kind {
                ObjectKind::Debris => rng.random_range(0.12..0.3),
                ObjectKind::Plant => rng.random_range(0.35..0.7),
                ObjectKind::Rov => rng.random_range(0.5..0.8),
                ObjectKind::Fish => rng.random_range(0.12..0.25),
            };
            let clear = objects
                .iter()
                .filter(|o: &&SimObject| o.orbit.is_none())
                .all(|o| (o.position_m.xy() - p).norm() > o.radius_m + r + 1.5);
            if clear || kind == ObjectKind::Fish {
                placed = Some((p, r));
                break;
            }
        }
        let Some((p, r)) = placed else { continue };
        let ground = world.seabed_z(p.x, p.y);
        let (half_height, z, rgb, priority, obstacle) = match kind {
            ObjectKind::Debris => {
                let colours = [
                    [0.95, 0.95, 0.95],
                    [0.2, 0.45, 0.95],
                    [0.95, 0.25, 0.2],
                    [0.3, 0.85, 0.4],
                ];
                let h = r * 0.45;
                (
                    h,
                    ground + h * 0.8,
                    colours[rng.random_range(0..colours.len())],
                    1.0,
                    false,
                )
            }
            ObjectKind::Plant => {
                let h = rng.random_range(0.4..0.9);
                (h, ground + h * 0.9, [0.85, 0.35, 0.55], 0.0, true)
            }
            ObjectKind::Rov => (0.45, ground + 0.4, [0.95, 0.75, 0.1], 0.0, true),
            ObjectKind::Fish => (
                r * 0.5,
                ground + rng.random_range(0.5..1.2),
                [0.75, 0.7, 0.35],
                0.0,
                true,
            ),
        };
        let orbit = (kind == ObjectKind::Fish).then(|| {
            let radius = rng.random_range(1.0..3.0);
            let speed =
                rng.random_range(0.2..0.5) / radius * if rng.random_bool(0.5) { 1.0 } else { -1.0 };
            (
                [p.x, p.y],
                radius,
                speed,
                rng.random_range(0.0..std::f64::consts::TAU),
            )
        });
        let mut object = SimObject {
            // At most a few dozen objects; ids fit u16, 0 is reserved for "seabed".
            id: (objects.len() + 1) as u16,
            kind,
            class_id: kind.class(),
            position_m: Point3::new(p.x, p.y, z),
            radius_m: r,
            half_height_m: half_height,
            cleaning_priority: priority,
            obstacle,
            rgb,
            texture: (kind == ObjectKind::Debris && !world.crops.is_empty())
                .then(|| objects.len() % world.crops.len()),
            orbit,
        };
        object.position_m = object.center_at(0.0);
        objects.push(object);
    }
    objects
}
