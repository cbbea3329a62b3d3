//! The `uwnav` binary as a user runs it: config, detect and plan.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

fn uwnav() -> Command {
    Command::new(env!("CARGO_BIN_EXE_uwnav"))
}

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn temp(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("uwnav-cli-{name}-{}", std::process::id()))
}

type TestResult = Result<(), Box<dyn std::error::Error>>;

#[test]
fn default_config_prints_and_reads_back() -> TestResult {
    let out = uwnav().args(["config", "--print-default"]).output()?;
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout)?;
    assert_eq!(
        uw_pipeline::PipelineConfig::from_toml(&text)?,
        uw_pipeline::PipelineConfig::default()
    );
    // A misspelt key stops the run and names the key.
    let bad = temp("bad.toml");
    std::fs::write(&bad, "[run]\nreplan_every = 2\n")?;
    let out = uwnav()
        .args(["run", "--sim", "1", "--config"])
        .arg(&bad)
        .output()?;
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("replan_every"));
    std::fs::remove_file(bad)?;
    Ok(())
}

#[test]
fn plan_on_a_saved_grid_writes_a_route() -> TestResult {
    let dir = temp("plan");
    std::fs::create_dir_all(&dir)?;
    let mut grid = uw_grid::SemanticGrid::new(uw_grid::GridConfig {
        width_m: 6.0,
        height_m: 4.0,
        obstacle_band_m: [-5.0, 0.0],
        ..uw_grid::GridConfig::default()
    })?;
    // A rock wall across the middle with a gap at the top.
    let wall: Vec<uw_core::SemanticWorldPoint> = (0..30)
        .flat_map(|k| {
            (0..3).map(move |_| uw_core::SemanticWorldPoint {
                point_in_world: nalgebra::Point3::new(3.0, 0.05 + f64::from(k) * 0.1, -2.0),
                class_id: None,
                cleaning_priority: 0.0,
                observations: 3,
            })
        })
        .collect();
    grid.integrate_points(&wall)?;
    let grid_path = dir.join("grid.json");
    grid.save(&grid_path)?;
    let out = uwnav()
        .args(["plan", "--grid"])
        .arg(&grid_path)
        .args(["--from", "1,1", "--to", "5,1", "--out"])
        .arg(&dir)
        .output()?;
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let route: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("route.json"))?)?;
    // Around the wall, not through it: longer than the 4 m straight line.
    let length = route["route"]["length_m"].as_f64().unwrap_or(0.0);
    assert!(length > 5.0, "{length}");
    assert!(dir.join("route.png").is_file());
    // A goal inside the wall is refused with the cell named.
    let out = uwnav()
        .args(["plan", "--grid"])
        .arg(&grid_path)
        .args(["--from", "1,1", "--to", "3.05,1", "--out"])
        .arg(&dir)
        .output()?;
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("blocked"));
    std::fs::remove_dir_all(dir)?;
    Ok(())
}

#[test]
fn detect_draws_boxes_for_every_image_and_reports_bad_ones() -> TestResult {
    if !common::onnx_runtime_or_skip() {
        return Ok(());
    }
    let (input, out_dir) = (temp("detect-in"), temp("detect-out"));
    std::fs::create_dir_all(&input)?;
    let sample = root().join("fixtures/trash_icra19_sample/dataset/test");
    for name in ["obj0236_frame0000025.jpg", "bio0002_frame0000106.jpg"] {
        std::fs::copy(sample.join(name), input.join(name))?;
    }
    std::fs::write(input.join("broken.jpg"), b"not a jpeg")?;
    let out = uwnav()
        .arg("detect")
        .arg(&input)
        .arg("--model")
        .arg(root().join("fixtures/models/tiny-yolov8-3c.onnx"))
        .arg("--out")
        .arg(&out_dir)
        .output()?;
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("broken.jpg") && stderr.contains("2 images drawn"),
        "{stderr}"
    );
    for name in ["obj0236_frame0000025.jpg", "bio0002_frame0000106.jpg"] {
        assert!(out_dir.join(format!("{name}.png")).is_file());
    }
    assert_eq!(String::from_utf8(out.stdout)?.lines().count(), 2);
    std::fs::remove_dir_all(input)?;
    std::fs::remove_dir_all(out_dir)?;
    Ok(())
}

#[test]
fn a_full_standard_output_is_an_error_not_a_panic() -> TestResult {
    let full = std::fs::OpenOptions::new().write(true).open("/dev/full");
    let Ok(full) = full else {
        eprintln!("skipped: no /dev/full on this system");
        return Ok(());
    };
    let out = uwnav()
        .args(["config", "--print-default"])
        .stdout(full)
        .output()?;
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("writing to standard output"), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    Ok(())
}
