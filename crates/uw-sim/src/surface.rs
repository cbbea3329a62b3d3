//! The world's true surfaces as a yardstick for a map (the paper's mapping accuracy, section
//! 5.2): the distance from a point to the nearest of the seabed and the static objects, and
//! per-surface statistics of a whole point cloud.
//!
//! - Seabed: the least distance to the height field `(x, y, h(x, y))`. The nearest surface
//!   point lies within the vertical distance horizontally, so a grid over that disc finds its
//!   basin and a pattern search refines it (to 0.1 mm, or 0.2 % where it settles in a
//!   neighbouring ripple's basin; sand ripples curve the surface on a
//!   10 cm scale: a tangent plane would be off by several per cent at map-error distances).
//! - Objects (debris, plants, ROVs): the exact distance to the axis-aligned spheroid with radii
//!   `(r, r, half_height)`, reduced to the ellipse in the plane through its axis and found by
//!   golden-section search on the quarter arc. Fish are left out: they move, and semantic
//!   gating keeps map points off them.

use nalgebra::Point3;
use serde::Serialize;

use crate::{ObjectKind, SimObject, World};

/// Grid steps across the seabed search disc's radius, before the pattern search.
const SEABED_GRID: i32 = 16;
/// The seabed pattern search stops at this step, metres.
const SEABED_TOLERANCE_M: f64 = 1e-4;
/// Samples of the quarter ellipse before the golden-section refinement.
const ARC_SAMPLES: usize = 64;
/// Golden-section steps: each keeps 0.618 of the bracket, 60 reach 1e-12 of a radian.
const GOLDEN_STEPS: usize = 60;

/// The kind of true surface a point is nearest.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum SurfaceKind {
    /// The seabed height field.
    Seabed,
    /// Plastic debris.
    Debris,
    /// Coral or seaweed.
    Plant,
    /// An ROV or equipment.
    Rov,
}

impl SurfaceKind {
    /// Every kind, in the order of the report's rows.
    pub const ALL: [SurfaceKind; 4] = [Self::Seabed, Self::Debris, Self::Plant, Self::Rov];
}

/// The map's error against one kind of surface (or all, `kind: None`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SurfaceErrors {
    /// The surface kind; `None` for every point.
    pub kind: Option<SurfaceKind>,
    /// Points nearest this kind.
    pub points: usize,
    /// Root mean square distance, metres (NaN without points).
    pub rmse_m: f64,
    /// Median distance, metres.
    pub median_m: f64,
    /// 90th percentile of the distance, metres (the RMSE alone is ruled by a few far points).
    pub p90_m: f64,
    /// Share of the points within 5 cm of the surface.
    pub within_5cm: f64,
    /// Share within 10 cm.
    pub within_10cm: f64,
}

impl SurfaceErrors {
    fn of(kind: Option<SurfaceKind>, distances: &mut [f64]) -> Self {
        distances.sort_by(f64::total_cmp);
        let n = distances.len();
        let share =
            |limit: f64| distances.iter().filter(|&&d| d <= limit).count() as f64 / n as f64;
        let (rmse_m, median_m, p90_m) = if n == 0 {
            (f64::NAN, f64::NAN, f64::NAN)
        } else {
            let mean_square = distances.iter().map(|d| d * d).sum::<f64>() / n as f64;
            let median = if n % 2 == 1 {
                distances[n / 2]
            } else {
                0.5 * (distances[n / 2 - 1] + distances[n / 2])
            };
            let p90 = distances[((n - 1) as f64 * 0.9).round() as usize];
            (mean_square.sqrt(), median, p90)
        };
        Self {
            kind,
            points: n,
            rmse_m,
            median_m,
            p90_m,
            within_5cm: if n == 0 { f64::NAN } else { share(0.05) },
            within_10cm: if n == 0 { f64::NAN } else { share(0.10) },
        }
    }
}

fn kind_of(object: &SimObject) -> Option<SurfaceKind> {
    match object.kind {
        ObjectKind::Debris => Some(SurfaceKind::Debris),
        ObjectKind::Plant => Some(SurfaceKind::Plant),
        ObjectKind::Rov => Some(SurfaceKind::Rov),
        ObjectKind::Fish => None,
    }
}

/// Distance from `(u, v)` (both ≥ 0) to the ellipse `(a cos θ, b sin θ)`: the nearest point of
/// a point in the first quadrant lies on the first quarter.
fn ellipse_distance(a: f64, b: f64, u: f64, v: f64) -> f64 {
    let distance = |theta: f64| (a * theta.cos() - u).hypot(b * theta.sin() - v);
    let step = std::f64::consts::FRAC_PI_2 / ARC_SAMPLES as f64;
    let best = (0..=ARC_SAMPLES)
        .min_by(|&i, &j| distance(i as f64 * step).total_cmp(&distance(j as f64 * step)))
        .unwrap_or(0);
    let (mut lo, mut hi) = (
        (best as f64 - 1.0).max(0.0) * step,
        (best as f64 + 1.0).min(ARC_SAMPLES as f64) * step,
    );
    let ratio = (5f64.sqrt() - 1.0) / 2.0;
    for _ in 0..GOLDEN_STEPS {
        let (x1, x2) = (hi - ratio * (hi - lo), lo + ratio * (hi - lo));
        if distance(x1) < distance(x2) {
            hi = x2;
        } else {
            lo = x1;
        }
    }
    distance(0.5 * (lo + hi))
}

/// Distance from a point to an object's spheroid surface, metres.
pub fn object_distance(object: &SimObject, point_in_world: &Point3<f64>) -> f64 {
    let v = point_in_world - object.position_m;
    ellipse_distance(
        object.radius_m,
        object.half_height_m,
        v.xy().norm(),
        v.z.abs(),
    )
}

impl World {
    /// Least distance from a world point to the seabed, metres.
    pub fn seabed_distance(&self, point_in_world: &Point3<f64>) -> f64 {
        let p = point_in_world;
        let distance = |x: f64, y: f64| (p.z - self.seabed_z(x, y)).hypot((x - p.x).hypot(y - p.y));
        let vertical = (p.z - self.seabed_z(p.x, p.y)).abs();
        let (mut at, mut best) = ((p.x, p.y), vertical);
        let mut step = vertical / f64::from(SEABED_GRID);
        for i in -SEABED_GRID..=SEABED_GRID {
            for j in -SEABED_GRID..=SEABED_GRID {
                let (x, y) = (p.x + f64::from(i) * step, p.y + f64::from(j) * step);
                let d = distance(x, y);
                if d < best {
                    (at, best) = ((x, y), d);
                }
            }
        }
        while step > SEABED_TOLERANCE_M {
            let centre = at;
            for i in -1..=1 {
                for j in -1..=1 {
                    let (x, y) = (
                        centre.0 + f64::from(i) * step,
                        centre.1 + f64::from(j) * step,
                    );
                    let d = distance(x, y);
                    if d < best {
                        (at, best) = ((x, y), d);
                    }
                }
            }
            if at == centre {
                step /= 2.0;
            }
        }
        best
    }

    /// Distance from a world point to the nearest true surface, metres, and its kind.
    pub fn surface_distance(&self, point_in_world: &Point3<f64>) -> (f64, SurfaceKind) {
        self.objects
            .iter()
            .filter_map(|o| Some((object_distance(o, point_in_world), kind_of(o)?)))
            .fold(
                (self.seabed_distance(point_in_world), SurfaceKind::Seabed),
                |best, candidate| {
                    if candidate.0 < best.0 {
                        candidate
                    } else {
                        best
                    }
                },
            )
    }

    /// The cloud's errors against the true surfaces: all points first, then each kind in
    /// [`SurfaceKind::ALL`]'s order (a kind no point is nearest has `points: 0`).
    pub fn mapping_accuracy(&self, points_in_world: &[Point3<f64>]) -> Vec<SurfaceErrors> {
        let nearest: Vec<(f64, SurfaceKind)> = points_in_world
            .iter()
            .map(|p| self.surface_distance(p))
            .collect();
        let mut all: Vec<f64> = nearest.iter().map(|n| n.0).collect();
        std::iter::once(SurfaceErrors::of(None, &mut all))
            .chain(SurfaceKind::ALL.iter().map(|&kind| {
                let mut distances: Vec<f64> = nearest
                    .iter()
                    .filter(|n| n.1 == kind)
                    .map(|n| n.0)
                    .collect();
                SurfaceErrors::of(Some(kind), &mut distances)
            }))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::Vector3;
    use proptest::prelude::*;

    use super::*;
    use crate::{Preset, SimConfig};

    /// One small world, generated once for every case.
    fn world() -> Result<&'static World, TestCaseError> {
        static WORLD: std::sync::OnceLock<Result<World, String>> = std::sync::OnceLock::new();
        WORLD
            .get_or_init(|| {
                let mut config = SimConfig::preset(Preset::Calm, 3);
                config.area_m = [8.0, 6.0];
                World::generate(&config).map_err(|e| e.to_string())
            })
            .as_ref()
            .map_err(|e| TestCaseError::fail(e.clone()))
    }

    fn object(radius_m: f64, half_height_m: f64) -> SimObject {
        SimObject {
            id: 1,
            kind: ObjectKind::Debris,
            class_id: ObjectKind::Debris.class(),
            position_m: Point3::new(1.0, 2.0, -3.0),
            radius_m,
            half_height_m,
            cleaning_priority: 1.0,
            obstacle: false,
            rgb: [0.5; 3],
            texture: None,
            orbit: None,
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        /// Against a brute-force oracle: the least distance to 40 000 points spread over the
        /// spheroid's surface (≤ about 1 mm apart on these sizes).
        #[test]
        fn the_spheroid_distance_is_the_least_distance_to_its_surface(
            r in 0.05f64..0.6, h in 0.02f64..0.5,
            x in -1.0f64..1.0, y in -1.0f64..1.0, z in -1.0f64..1.0,
        ) {
            let o = object(r, h);
            let p = o.position_m + Vector3::new(x, y, z);
            let n = 200;
            let mut least = f64::INFINITY;
            for i in 0..n {
                let polar = std::f64::consts::PI * (i as f64 + 0.5) / n as f64;
                for j in 0..n {
                    let azimuth = std::f64::consts::TAU * j as f64 / n as f64;
                    let q = o.position_m + Vector3::new(
                        r * polar.sin() * azimuth.cos(),
                        r * polar.sin() * azimuth.sin(),
                        h * polar.cos(),
                    );
                    least = least.min((p - q).norm());
                }
            }
            let d = object_distance(&o, &p);
            prop_assert!(d <= least + 1e-9, "{d} > brute force {least}");
            prop_assert!(least - d < 0.01 * r.max(h), "{d} vs brute force {least}");
        }

        /// A cloud on the true seabed scores 0; shifted by `d` along the normal, `d` (for `d`
        /// under the ripples' radius of curvature, about 10 cm); and any point's distance is
        /// the least distance to a dense sample of the height field around it.
        #[test]
        fn a_seabed_cloud_scores_zero_and_a_shifted_one_its_shift(
            d in 0.002f64..0.03, lift in -0.3f64..0.3, seed in 0u64..1000,
        ) {
            let w = world()?;
            let mut rng = seed;
            let mut next = || {
                rng = rng.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                (rng >> 11) as f64 / (1u64 << 53) as f64
            };
            let on: Vec<Point3<f64>> = (0..40)
                .map(|_| {
                    let (x, y) = (w.min_m.x + 0.5 + 7.0 * next(), w.min_m.y + 0.5 + 5.0 * next());
                    Point3::new(x, y, w.seabed_z(x, y))
                })
                .filter(|p| w.objects.iter().all(|o| object_distance(o, p) > 0.5))
                .collect();
            prop_assume!(on.len() >= 10);
            let stats = w.mapping_accuracy(&on);
            prop_assert!(stats[0].rmse_m < 1e-9);
            prop_assert_eq!(stats[1].points, on.len());
            let shifted: Vec<Point3<f64>> = on
                .iter()
                .map(|p| p + w.seabed_normal(p.x, p.y) * d)
                .collect();
            let rmse = w.mapping_accuracy(&shifted)[0].rmse_m;
            prop_assert!((rmse - d).abs() < 0.1 * d, "{rmse} vs {d}");
            // Oracle: 1 mm samples of the field over the disc the nearest point lies in; the
            // search may settle in a neighbouring ripple's basin, 0.2 % farther at most.
            let p = on[0] + Vector3::new(0.0, 0.0, lift);
            let vertical = lift.abs();
            let n = (vertical / 0.001).ceil() as i32;
            let mut least = vertical;
            for i in -n..=n {
                for j in -n..=n {
                    let (x, y) = (p.x + f64::from(i) * 0.001, p.y + f64::from(j) * 0.001);
                    least = least.min((p - Point3::new(x, y, w.seabed_z(x, y))).norm());
                }
            }
            let ours = w.seabed_distance(&p);
            prop_assert!(ours <= 1.002 * least + SEABED_TOLERANCE_M && least - ours < 2e-3, "{ours} vs {least}");
        }
    }

    #[test]
    fn a_cloud_on_the_objects_is_attributed_to_them() -> Result<(), TestCaseError> {
        let w = world()?;
        let on: Vec<Point3<f64>> = w
            .objects
            .iter()
            .filter(|o| o.kind != ObjectKind::Fish)
            .map(|o| o.position_m + Vector3::new(0.0, 0.0, o.half_height_m))
            .collect();
        assert!(!on.is_empty());
        let stats = w.mapping_accuracy(&on);
        assert!(stats[0].rmse_m < 1e-9, "{}", stats[0].rmse_m);
        assert_eq!(stats[1].points, 0, "no point is the seabed's");
        assert_eq!(stats[2..].iter().map(|s| s.points).sum::<usize>(), on.len());
        Ok(())
    }
}
