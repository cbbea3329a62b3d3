//! Invariants of alignment and metrics on random trajectories.

use std::fmt::Write as _;
use std::path::Path;

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use proptest::prelude::*;
use uw_core::{StampedPose, Timestamp};
use uw_traj::{
    Alignment, DeltaUnit, Matches, PoseRelation, ReadOptions, RpeConfig, Sim3, Stats, TimeOrder,
    Trajectory, TrajectoryFormat, align, ape, match_by_index, parse, rpe,
};

/// A smooth random walk, so that alignment is well conditioned (the positions span 3-D).
fn trajectory() -> impl Strategy<Value = Trajectory> {
    prop::collection::vec(
        (
            prop::array::uniform3(-1.0f64..1.0),
            prop::array::uniform3(-0.2f64..0.2),
        ),
        10..60,
    )
    .prop_map(|steps| {
        let mut pose = Isometry3::identity();
        let poses = steps
            .iter()
            .enumerate()
            .map(|(i, (dt, dr))| {
                pose *= Isometry3::from_parts(
                    Translation3::new(dt[0] + 0.5, dt[1], dt[2]),
                    UnitQuaternion::from_euler_angles(dr[0], dr[1], dr[2]),
                );
                StampedPose {
                    stamp: Timestamp::from_nanos(i as i64 * 100_000_000),
                    world_from_body: pose,
                }
            })
            .collect();
        Trajectory { poses }
    })
}

fn transform() -> impl Strategy<Value = (Isometry3<f64>, f64)> {
    (
        prop::array::uniform3(-50.0f64..50.0),
        prop::array::uniform3(-3.0f64..3.0),
        0.2f64..5.0,
    )
        .prop_map(|(t, r, s)| {
            (
                Isometry3::from_parts(
                    Translation3::new(t[0], t[1], t[2]),
                    UnitQuaternion::from_euler_angles(r[0], r[1], r[2]),
                ),
                s,
            )
        })
}

fn transformed(t: &Trajectory, sim3: &Sim3) -> Trajectory {
    Trajectory {
        poses: t
            .poses
            .iter()
            .map(|p| StampedPose {
                stamp: p.stamp,
                world_from_body: sim3.apply(&p.world_from_body),
            })
            .collect(),
    }
}

fn ape_rmse_after(
    reference: &Trajectory,
    estimate: &Trajectory,
    method: Alignment,
) -> Result<f64, TestCaseError> {
    let mut m: Matches =
        match_by_index(reference, estimate).map_err(|e| TestCaseError::fail(e.to_string()))?;
    align(&mut m, method, None).map_err(|e| TestCaseError::fail(e.to_string()))?;
    Stats::of(&ape(&m, PoseRelation::TranslationPart))
        .map(|s| s.rmse)
        .ok_or_else(|| TestCaseError::fail("empty"))
}

fn tum_text(t: &Trajectory) -> Vec<String> {
    t.poses
        .iter()
        .map(|p| {
            let (v, q) = (
                p.world_from_body.translation.vector,
                p.world_from_body.rotation.quaternion(),
            );
            let mut line = String::new();
            let _ = write!(
                line,
                "{} {} {} {} {} {} {} {}",
                p.stamp.as_secs(),
                v.x,
                v.y,
                v.z,
                q.i,
                q.j,
                q.k,
                q.w
            );
            line
        })
        .collect()
}

proptest! {
    #[test]
    fn se3_copy_has_zero_ape_after_se3_alignment(reference in trajectory(), (x, _) in transform()) {
        let estimate = transformed(&reference, &Sim3 { scale: 1.0, reference_from_estimate: x });
        prop_assert!(ape_rmse_after(&reference, &estimate, Alignment::Se3)? < 1e-6);
    }

    #[test]
    fn sim3_copy_has_zero_ape_after_sim3_alignment(reference in trajectory(), (x, s) in transform()) {
        let estimate = transformed(&reference, &Sim3 { scale: s, reference_from_estimate: x });
        prop_assert!(ape_rmse_after(&reference, &estimate, Alignment::Sim3)? < 1e-6);
    }

    #[test]
    fn metrics_do_not_depend_on_line_order(
        reference in trajectory(),
        noise in prop::collection::vec(prop::array::uniform3(-0.05f64..0.05), 60),
        seed in any::<u64>(),
    ) {
        let estimate = Trajectory {
            poses: reference.poses.iter().zip(&noise).map(|(p, n)| StampedPose {
                stamp: p.stamp,
                world_from_body: Isometry3::from_parts(Translation3::from(Vector3::new(n[0], n[1], n[2])), UnitQuaternion::identity()) * p.world_from_body,
            }).collect(),
        };
        let sorted = ReadOptions { order: TimeOrder::Sort, ..ReadOptions::default() };
        let read = |lines: &[String]| parse(&lines.join("\n"), Path::new("p.txt"), TrajectoryFormat::Tum, sorted)
            .map_err(|e| TestCaseError::fail(e.to_string()));
        let figures = |r: &Trajectory, e: &Trajectory| -> Result<(Stats, Stats), TestCaseError> {
            let mut m = match_by_index(r, e).map_err(|e| TestCaseError::fail(e.to_string()))?;
            align(&mut m, Alignment::Se3, None).map_err(|e| TestCaseError::fail(e.to_string()))?;
            let config = RpeConfig { delta: 2.0, unit: DeltaUnit::Meters, ..RpeConfig::default() };
            let rpe = rpe(&m, &config).map_err(|e| TestCaseError::fail(e.to_string()))?;
            Ok((Stats::of(&ape(&m, PoseRelation::TranslationPart)).ok_or_else(|| TestCaseError::fail("empty"))?,
                Stats::of(&rpe).ok_or_else(|| TestCaseError::fail("empty"))?))
        };
        let (ref_lines, est_lines) = (tum_text(&reference), tum_text(&estimate));
        let original = figures(&read(&ref_lines)?, &read(&est_lines)?)?;
        // A deterministic shuffle from the seed (Fisher-Yates with an LCG).
        let shuffle = |lines: &[String], mut state: u64| {
            let mut v = lines.to_vec();
            for i in (1..v.len()).rev() {
                state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                v.swap(i, (state >> 33) as usize % (i + 1));
            }
            v
        };
        let shuffled = figures(&read(&shuffle(&ref_lines, seed))?, &read(&shuffle(&est_lines, seed ^ 0xabc))?)?;
        prop_assert_eq!(original, shuffled);
    }
}

/// An estimate a half-turn away from its reference (a monocular map whose first camera faces
/// the other way): the alignment's rotation is a half-turn, the case that nalgebra's
/// nearest-rotation fit, started at the identity, handles worst (`uw_core::rotation_from_matrix`).
#[test]
fn a_copy_a_half_turn_away_aligns_to_zero_error() -> Result<(), TestCaseError> {
    let poses = (0..40)
        .map(|i| {
            let t = f64::from(i);
            StampedPose {
                stamp: Timestamp::from_nanos(i64::from(i) * 100_000_000),
                world_from_body: Isometry3::from_parts(
                    Translation3::new(t, (i % 7) as f64, (i % 5) as f64),
                    UnitQuaternion::from_euler_angles(0.0, 0.0, 0.1 * t),
                ),
            }
        })
        .collect();
    let reference = Trajectory { poses };
    let half_turn = Sim3 {
        scale: 1.0,
        reference_from_estimate: Isometry3::from_parts(
            Translation3::identity(),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
        ),
    };
    let estimate = transformed(&reference, &half_turn);
    for method in [Alignment::Se3, Alignment::Sim3] {
        let rmse = ape_rmse_after(&reference, &estimate, method)?;
        prop_assert!(rmse < 1e-9, "{method}: {rmse}");
    }
    Ok(())
}

#[test]
fn a_nan_pose_is_named_not_scored() -> Result<(), Box<dyn std::error::Error>> {
    let poses: Vec<StampedPose> = (0..10)
        .map(|i| StampedPose {
            stamp: Timestamp::from_nanos(i64::from(i) * 100_000_000),
            world_from_body: Isometry3::translation(f64::from(i), f64::from(i % 3), 0.0),
        })
        .collect();
    let reference = Trajectory {
        poses: poses.clone(),
    };
    let mut estimate = Trajectory { poses };
    estimate.poses[4].world_from_body.translation.vector.y = f64::NAN;
    for method in [Alignment::Sim3, Alignment::None] {
        let mut m = match_by_index(&reference, &estimate)?;
        let message = match align(&mut m, method, None) {
            Ok(_) => String::from("accepted"),
            Err(e) => e.to_string(),
        };
        assert_eq!(message, "the estimate pose at 0.4 s (pair 4) is not finite");
    }
    Ok(())
}
