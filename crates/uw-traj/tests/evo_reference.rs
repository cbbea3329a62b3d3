//! Our metrics against evo's published figures on the shared trajectory pairs.

use std::path::{Path, PathBuf};

use uw_traj::{
    Alignment, DeltaUnit, PoseRelation, RpeConfig, Stats, TrajectoryFormat, align, ape, associate,
    match_by_index, read, read_euroc, read_kitti, read_tum, rpe,
};

type TestResult = Result<(), Box<dyn std::error::Error>>;

fn reference_dir() -> Result<Option<PathBuf>, String> {
    uw_core::data::shared_dataset("trajectory_reference")
}

fn evo_stats(path: &Path) -> Result<serde_json::Value, Box<dyn std::error::Error>> {
    Ok(serde_json::from_str(&std::fs::read_to_string(path)?)?)
}

fn assert_close(ours: f64, evo: &serde_json::Value, what: &str) -> TestResult {
    let evo = evo.as_f64().ok_or_else(|| format!("evo {what} missing"))?;
    let rel = ((ours - evo) / evo).abs();
    assert!(
        rel <= 1e-4,
        "{what}: ours {ours}, evo {evo}, relative difference {rel:.2e}"
    );
    Ok(())
}

fn assert_stats(ours: &Stats, evo: &serde_json::Value) -> TestResult {
    for (name, value) in [
        ("rmse", ours.rmse),
        ("mean", ours.mean),
        ("median", ours.median),
        ("std", ours.std),
        ("min", ours.min),
        ("max", ours.max),
        ("sse", ours.sse),
    ] {
        assert_close(value, &evo[name], name)?;
    }
    Ok(())
}

#[test]
fn kitti_00_orb_ape_se3_matches_evo() -> TestResult {
    let Some(dir) = reference_dir()? else {
        return Ok(());
    };
    let reference = read_kitti(
        &dir.join("KITTI_00_gt.txt"),
        Some(&dir.join("KITTI_00_gt_times.txt")),
    )?;
    let estimate = read_kitti(&dir.join("KITTI_00_ORB.txt"), None)?;
    let mut matches = match_by_index(&reference, &estimate)?;
    align(&mut matches, Alignment::Se3, None)?;
    let stats = Stats::of(&ape(&matches, PoseRelation::TranslationPart)).ok_or("no errors")?;
    eprintln!("KITTI 00 ORB APE (SE3): {stats:?}");
    assert_stats(
        &stats,
        &evo_stats(&dir.join("evo_KITTI_00_ORB_ape_se3.json"))?,
    )
}

/// evo 1.38.1's figures, full precision, from `fixtures/trajectory/evo_figures.py` (the shared
/// folder's RPE file is from an older evo, whose consecutive pairs by path started at the
/// first pose 10 m on; 1.38 starts them at pose 0).
fn evo_1_38(name: &str) -> Result<serde_json::Value, Box<dyn std::error::Error>> {
    let path =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/trajectory/evo-1.38.1.json");
    let figures = evo_stats(&path)?;
    Ok(figures[name].clone())
}

#[test]
fn kitti_00_orb_rpe_10m_matches_evo() -> TestResult {
    let Some(dir) = reference_dir()? else {
        return Ok(());
    };
    let reference = read(
        &dir.join("KITTI_00_gt.txt"),
        TrajectoryFormat::Kitti,
        Default::default(),
    )?;
    let estimate = read(
        &dir.join("KITTI_00_ORB.txt"),
        TrajectoryFormat::Kitti,
        Default::default(),
    )?;
    let matches = match_by_index(&reference, &estimate)?;
    let config = RpeConfig {
        delta: 10.0,
        unit: DeltaUnit::Meters,
        ..RpeConfig::default()
    };
    let stats = Stats::of(&rpe(&matches, &config)?).ok_or("no errors")?;
    eprintln!("KITTI 00 ORB RPE (10 m): {stats:?}");
    let evo = evo_1_38("kitti_00_orb_rpe_10m")?;
    assert_eq!(Some(stats.count as u64), evo["count"].as_u64());
    // The file's rotations have 6 digits and are orthonormal to about 1e-6, which our
    // quaternions make exact and evo's matrices keep: hence 1e-4, not 1e-6.
    assert_stats(&stats, &evo)
}

#[test]
fn fr2_desk_rpe_1m_matches_evo() -> TestResult {
    let Some(dir) = reference_dir()? else {
        return Ok(());
    };
    let matches = associate(
        &read_tum(&dir.join("fr2_desk_groundtruth.txt"))?,
        &read_tum(&dir.join("fr2_desk_ORB.txt"))?,
        0.01,
        0.0,
    )?;
    let config = RpeConfig {
        delta: 1.0,
        unit: DeltaUnit::Meters,
        ..RpeConfig::default()
    };
    let stats = Stats::of(&rpe(&matches, &config)?).ok_or("no errors")?;
    let evo = evo_1_38("fr2_desk_orb_rpe_1m")?;
    assert_eq!(Some(stats.count as u64), evo["count"].as_u64());
    assert_stats(&stats, &evo)
}

fn finite_figures(
    reference: &uw_traj::Trajectory,
    estimate: &uw_traj::Trajectory,
    alignment: Alignment,
) -> TestResult {
    let mut matches = associate(reference, estimate, 0.01, 0.0)?;
    assert!(matches.len() > 100, "only {} matches", matches.len());
    align(&mut matches, alignment, None)?;
    let ape = Stats::of(&ape(&matches, PoseRelation::TranslationPart)).ok_or("no APE")?;
    let rpe = Stats::of(&rpe(&matches, &RpeConfig::default())?).ok_or("no RPE")?;
    eprintln!(
        "{} matches, APE rmse {:.4} m, RPE rmse {:.4} m",
        matches.len(),
        ape.rmse,
        rpe.rmse
    );
    assert!(ape.rmse.is_finite() && rpe.rmse.is_finite());
    // Published SLAM results on these sequences are centimetre-level; a wrong association or
    // alignment gives metres.
    assert!(ape.rmse < 0.5, "APE rmse {} m is implausible", ape.rmse);
    Ok(())
}

#[test]
fn tum_pairs_associate_and_give_finite_figures() -> TestResult {
    let Some(dir) = reference_dir()? else {
        return Ok(());
    };
    finite_figures(
        &read_tum(&dir.join("fr2_desk_groundtruth.txt"))?,
        &read_tum(&dir.join("fr2_desk_ORB.txt"))?,
        Alignment::Sim3,
    )?;
    finite_figures(
        &read_tum(&dir.join("freiburg1_xyz-groundtruth.txt"))?,
        &read_tum(&dir.join("freiburg1_xyz-rgbdslam.txt"))?,
        Alignment::Se3,
    )
}

#[test]
fn euroc_pair_associates_and_gives_finite_figures() -> TestResult {
    let Some(dir) = reference_dir()? else {
        return Ok(());
    };
    finite_figures(
        &read_euroc(&dir.join("V102_groundtruth.csv"))?,
        &read_tum(&dir.join("V102.txt"))?,
        Alignment::Se3,
    )
}
