//! The camera: per-pixel ray casting against the seabed height field and the objects, with an
//! underwater image-formation model: `I = J e^{-β d} + B (1 - e^{-β d})` per channel (direct
//! signal attenuated, backscatter veil added), `J` = albedo × (ambient + vehicle light falling
//! off with distance), then suspended particles, blur and sensor noise.

use nalgebra::{Isometry3, Point3, Vector3};
use rayon::prelude::*;
use uw_core::{CameraIntrinsics, ImageFrame, PixelFormat, Timestamp};

use crate::noise::{hash, lattice, value};
use crate::world::CROP_PX;
use crate::{SimConfig, World};

/// A rendered frame with, per pixel, which object it shows (0: seabed or open water) and at
/// what range (metres, infinite for open water).
#[derive(Debug, Clone)]
pub struct RenderedFrame {
    /// The image.
    pub image: ImageFrame,
    /// Per pixel, row-major: the object's id, 0 for seabed or open water.
    pub object_ids: Vec<u16>,
    /// Per pixel, row-major: range along the ray, metres.
    pub range_m: Vec<f32>,
    /// The camera's true pose.
    pub world_from_camera: Isometry3<f64>,
}

/// A point counts as seen by a frame when the range of the pixel it projects to is within
/// this fraction of the point's own range: nearer and something hides it.
const VISIBLE_RANGE_FRACTION: f64 = 0.03;

impl RenderedFrame {
    /// The world point a pixel shows, the pixel in OpenCV's convention (pixel centres at
    /// integer coordinates; the renderer casts each pixel's ray through its centre, at +0.5
    /// in the intrinsics' continuous coordinates). `None` outside the image or for open water.
    pub fn point_at(&self, k: &CameraIntrinsics, (u, v): (f32, f32)) -> Option<Point3<f64>> {
        let (col, row) = (u.round(), v.round());
        if col < 0.0 || row < 0.0 || col >= k.width_px as f32 || row >= k.height_px as f32 {
            return None;
        }
        // Casts: inside the image, checked above.
        let range = self.range_m[row as usize * k.width_px as usize + col as usize];
        if !range.is_finite() {
            return None;
        }
        let ray = Vector3::new(
            (f64::from(u) + 0.5 - k.cx) / k.fx,
            (f64::from(v) + 0.5 - k.cy) / k.fy,
            1.0,
        )
        .normalize();
        Some(self.world_from_camera * Point3::from(ray * f64::from(range)))
    }

    /// Where a world point appears in this frame (OpenCV's convention, as [`Self::point_at`]),
    /// if it is in front of the camera, inside the image and not hidden by something nearer.
    pub fn pixel_of(
        &self,
        k: &CameraIntrinsics,
        point_in_world: &Point3<f64>,
    ) -> Option<(f64, f64)> {
        let point_in_camera = self.world_from_camera.inverse() * point_in_world;
        let q = k.project(&point_in_camera)?;
        if !k.contains(&q) {
            return None;
        }
        // Casts: inside the image.
        let range = f64::from(self.range_m[q.y as usize * k.width_px as usize + q.x as usize]);
        let own = point_in_camera.coords.norm();
        (range >= own * (1.0 - VISIBLE_RANGE_FRACTION)).then_some((q.x - 0.5, q.y - 0.5))
    }
}

const MAX_RANGE_M: f64 = 40.0;

struct Visible<'a> {
    id: u16,
    texture: Option<&'a [[u8; 3]]>,
    center: Point3<f64>,
    radii: Vector3<f64>,
    rgb: [f64; 3],
    rows: (usize, usize),
    cols: (usize, usize),
}

/// Pixel rectangle covered by an object's bounding box, `None` when entirely behind.
fn screen_box(
    k: &CameraIntrinsics,
    camera_from_world: &Isometry3<f64>,
    c: &Point3<f64>,
    radii: &Vector3<f64>,
) -> Option<((usize, usize), (usize, usize))> {
    let (w, h) = (f64::from(k.width_px), f64::from(k.height_px));
    let mut lo = (f64::INFINITY, f64::INFINITY);
    let mut hi = (f64::NEG_INFINITY, f64::NEG_INFINITY);
    let mut any_behind = false;
    let mut any_front = false;
    for corner in 0..8 {
        let s = |bit: i32| if corner & bit == 0 { -1.0 } else { 1.0 };
        let p = c + Vector3::new(s(1) * radii.x, s(2) * radii.y, s(4) * radii.z);
        let pc = camera_from_world * p;
        if pc.z <= 0.05 {
            any_behind = true;
            continue;
        }
        any_front = true;
        let (u, v) = (k.fx * pc.x / pc.z + k.cx, k.fy * pc.y / pc.z + k.cy);
        lo = (lo.0.min(u), lo.1.min(v));
        hi = (hi.0.max(u), hi.1.max(v));
    }
    if !any_front {
        return None;
    }
    if any_behind {
        // Straddles the camera plane: test the whole image.
        return Some(((0, k.height_px as usize), (0, k.width_px as usize)));
    }
    if hi.0 < 0.0 || hi.1 < 0.0 || lo.0 >= w || lo.1 >= h {
        return None;
    }
    let clamp = |v: f64, max: f64| v.clamp(0.0, max) as usize;
    Some((
        (clamp(lo.1.floor(), h), clamp(hi.1.ceil() + 1.0, h)),
        (clamp(lo.0.floor(), w), clamp(hi.0.ceil() + 1.0, w)),
    ))
}

/// Nearest ray parameter of an axis-aligned ellipsoid hit, with the outward normal.
fn hit_ellipsoid(
    o: &Point3<f64>,
    d: &Vector3<f64>,
    obj: &Visible<'_>,
) -> Option<(f64, Vector3<f64>)> {
    let inv = obj.radii.map(|r| 1.0 / r);
    let oc = (o - obj.center).component_mul(&inv);
    let dd = d.component_mul(&inv);
    let a = dd.norm_squared();
    let b = 2.0 * oc.dot(&dd);
    let c = oc.norm_squared() - 1.0;
    let disc = b * b - 4.0 * a * c;
    if disc < 0.0 {
        return None;
    }
    let t = (-b - disc.sqrt()) / (2.0 * a);
    if t <= 0.0 {
        return None;
    }
    let p = o + d * t;
    let n = (p - obj.center)
        .component_mul(&inv.component_mul(&inv))
        .normalize();
    Some((t, n))
}

pub fn render(
    world: &World,
    config: &SimConfig,
    k: &CameraIntrinsics,
    world_from_camera: &Isometry3<f64>,
    stamp: Timestamp,
    frame_index: u64,
) -> RenderedFrame {
    let (w, h) = (k.width_px as usize, k.height_px as usize);
    let camera_from_world = world_from_camera.inverse();
    let o = Point3::from(world_from_camera.translation.vector);
    let r = world_from_camera.rotation;
    let t_s = stamp.as_secs();
    let visible: Vec<Visible<'_>> = world
        .objects
        .iter()
        .filter_map(|obj| {
            let center = obj.center_at(t_s);
            let radii = Vector3::new(obj.radius_m, obj.radius_m, obj.half_height_m);
            let (rows, cols) = screen_box(k, &camera_from_world, &center, &radii)?;
            let texture = obj
                .texture
                .and_then(|t| world.crops.get(t))
                .map(Vec::as_slice);
            Some(Visible {
                id: obj.id,
                texture,
                center,
                radii,
                rgb: obj.rgb,
                rows,
                cols,
            })
        })
        .collect();
    let water = config.water;
    let seed = world.seed;
    let mut rgb = vec![[0.0f32; 3]; w * h];
    let mut ids = vec![0u16; w * h];
    let mut ranges = vec![f32::INFINITY; w * h];
    rgb.par_chunks_mut(w)
        .zip(ids.par_chunks_mut(w))
        .zip(ranges.par_chunks_mut(w))
        .enumerate()
        .for_each(|(row, ((rgb_row, id_row), range_row))| {
            let row_objects: Vec<&Visible<'_>> = visible
                .iter()
                .filter(|v| v.rows.0 <= row && row < v.rows.1)
                .collect();
            for col in 0..w {
                let d_cam = Vector3::new(
                    (col as f64 + 0.5 - k.cx) / k.fx,
                    (row as f64 + 0.5 - k.cy) / k.fy,
                    1.0,
                )
                .normalize();
                let d = r * d_cam;
                // Seabed: fixed-point iteration on the height field from the mean plane.
                let mut best: Option<(f64, Vector3<f64>, [f64; 3], u16)> = None;
                if d.z < -1e-6 {
                    let mut t = (world.mean_seabed_z_m - o.z) / d.z;
                    let mut surface = (0.0, 0.0, 0.0);
                    for _ in 0..3 {
                        let p = o + d * t;
                        surface = world.seabed(p.x, p.y);
                        t = (surface.0 - o.z) / d.z;
                    }
                    if t > 0.0 && t < MAX_RANGE_M {
                        let p = o + d * t;
                        let normal = Vector3::new(-surface.1, -surface.2, 1.0).normalize();
                        best = Some((t, normal, world.albedo(p.x, p.y), 0));
                    }
                }
                for obj in &row_objects {
                    if col < obj.cols.0 || col >= obj.cols.1 {
                        continue;
                    }
                    let Some((t, n)) = hit_ellipsoid(&o, &d, obj) else {
                        continue;
                    };
                    if best.is_none_or(|b| t < b.0) {
                        // Surface pattern so objects carry texture (and features).
                        let local = (o + d * t) - obj.center;
                        let (az, el) = (
                            local.y.atan2(local.x),
                            (local.z / obj.radii.z).clamp(-1.0, 1.0).asin(),
                        );
                        let albedo = match obj.texture {
                            // A real debris photo seen from above: planar projection.
                            Some(crop) => {
                                let px = |v: f64| {
                                    ((v / obj.radii.x * 0.5 + 0.5).clamp(0.0, 0.999)
                                        * CROP_PX as f64)
                                        as usize
                                };
                                let texel =
                                    crop[(CROP_PX - 1 - px(local.y)) * CROP_PX + px(local.x)];
                                texel.map(|c| f64::from(c) / 255.0)
                            }
                            None => {
                                let pattern =
                                    0.7 + 0.3 * value(seed ^ u64::from(obj.id), az * 2.5, el * 4.0);
                                obj.rgb.map(|c| c * pattern)
                            }
                        };
                        best = Some((t, n, albedo, obj.id));
                    }
                }
                let pixel = match best {
                    Some((t, n, albedo, id)) => {
                        id_row[col] = id;
                        range_row[col] = t as f32;
                        let ambient = water.ambient * (0.5 + 0.5 * n.z.max(0.0));
                        let light = water.light / (1.0 + (t / water.light_range_m).powi(2))
                            * n.dot(&-d).max(0.0);
                        std::array::from_fn(|c| {
                            let direct = albedo[c] * (ambient + light);
                            let transmission = (-water.attenuation_per_m[c] * t).exp();
                            direct * transmission + water.veil[c] * (1.0 - transmission)
                        })
                    }
                    None => {
                        // Open water: the veil, a little brighter looking up.
                        let lift = 0.8 + 0.3 * d.z.max(0.0);
                        water.veil.map(|v| v * lift)
                    }
                };
                rgb_row[col] = pixel.map(|v| v as f32);
            }
        });
    // Suspended particles: small bright dots, fixed per frame.
    for p in 0..water.particles {
        let hsh = hash(seed ^ hash(frame_index.wrapping_mul(1_000_003) ^ p as u64));
        let (x, y) = ((hsh % w as u64) as usize, ((hsh >> 20) % h as u64) as usize);
        let strength = 0.15 + 0.35 * lattice(seed, p as i64, frame_index as i64) as f32;
        for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
            if x + dx < w && y + dy < h {
                let px = &mut rgb[(y + dy) * w + x + dx];
                *px = px.map(|v| v + strength);
            }
        }
    }
    let rgb = if water.blur_px > 0 {
        box_blur(&rgb, w, h, water.blur_px)
    } else {
        rgb
    };
    let noise_seed = hash(seed ^ hash(frame_index ^ 0xC0FFEE));
    let data: Vec<u8> = rgb
        .par_iter()
        .enumerate()
        .flat_map_iter(|(i, px)| {
            (0..3).map(move |c| {
                // Approximately Gaussian pixel noise: the sum of the four 16-bit uniforms of one
                // hash (variance 4/12, hence the factor sqrt(3)).
                let bits = hash(noise_seed ^ (i * 3 + c) as u64);
                let n: f64 = (0..4)
                    .map(|j| f64::from((bits >> (16 * j)) as u16) / 65536.0)
                    .sum::<f64>()
                    - 2.0;
                let v = f64::from(px[c]) * 255.0 + n * water.pixel_noise * 3f64.sqrt();
                v.round().clamp(0.0, 255.0) as u8
            })
        })
        .collect();
    let image = ImageFrame {
        stamp,
        camera: "cam0".into(),
        width_px: k.width_px,
        height_px: k.height_px,
        format: PixelFormat::Rgb8,
        data,
    };
    RenderedFrame {
        image,
        object_ids: ids,
        range_m: ranges,
        world_from_camera: *world_from_camera,
    }
}

fn box_blur(src: &[[f32; 3]], w: usize, h: usize, radius: usize) -> Vec<[f32; 3]> {
    let r = radius as i64;
    let mut out = vec![[0.0f32; 3]; w * h];
    out.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        for (x, px) in row.iter_mut().enumerate() {
            let mut sum = [0.0f32; 3];
            let mut n = 0.0f32;
            for dy in -r..=r {
                for dx in -r..=r {
                    let (xx, yy) = (x as i64 + dx, y as i64 + dy);
                    if xx >= 0 && yy >= 0 && xx < w as i64 && yy < h as i64 {
                        let s = src[yy as usize * w + xx as usize];
                        for c in 0..3 {
                            sum[c] += s[c];
                        }
                        n += 1.0;
                    }
                }
            }
            *px = sum.map(|s| s / n);
        }
    });
    out
}
