//! Hostile and careless input to the `uwnav` binary, as a new user would give it: each case
//! gets a clear error (exit 1, no panic) naming what is wrong, or a noted result.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

type TestResult = Result<(), Box<dyn std::error::Error>>;

fn uwnav() -> Command {
    Command::new(env!("CARGO_BIN_EXE_uwnav"))
}

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// A fresh folder for one test.
fn temp(name: &str) -> Result<PathBuf, std::io::Error> {
    let dir = std::env::temp_dir().join(format!("uwnav-hostile-{name}-{}", std::process::id()));
    if dir.exists() {
        std::fs::remove_dir_all(&dir)?;
    }
    std::fs::create_dir_all(&dir)?;
    Ok(dir)
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// Exit 1 (anyhow's error), never 101 (a panic), and the message says `needle`.
fn refused(out: &Output, needle: &str) {
    let text = stderr(out);
    assert_eq!(out.status.code(), Some(1), "{text}");
    assert!(!text.contains("panicked"), "{text}");
    assert!(text.contains(needle), "expected {needle:?} in: {text}");
}

/// A 6 x 4 m grid with a rock across the middle, saved; its JSON for editing.
fn saved_grid(dir: &Path) -> Result<(PathBuf, serde_json::Value), Box<dyn std::error::Error>> {
    let mut grid = uw_grid::SemanticGrid::new(uw_grid::GridConfig {
        width_m: 6.0,
        height_m: 4.0,
        obstacle_band_m: [-5.0, 0.0],
        ..uw_grid::GridConfig::default()
    })?;
    let rock: Vec<uw_core::SemanticWorldPoint> = (0..3)
        .map(|_| uw_core::SemanticWorldPoint {
            point_in_world: nalgebra::Point3::new(3.05, 2.05, -2.0),
            class_id: None,
            cleaning_priority: 0.0,
            observations: 3,
        })
        .collect();
    grid.integrate_points(&rock)?;
    let path = dir.join("grid.json");
    grid.save(&path)?;
    let json = serde_json::from_str(&std::fs::read_to_string(&path)?)?;
    Ok((path, json))
}

fn plan(grid: &Path, from: &str, to: &str, out: &Path, extra: &[&str]) -> std::io::Result<Output> {
    uwnav()
        .args(["plan", "--grid"])
        .arg(grid)
        .args(["--from", from, "--to", to])
        .args(extra)
        .arg("--out")
        .arg(out)
        .output()
}

#[test]
fn a_grid_file_with_a_degenerate_resolution_is_refused_by_name() -> TestResult {
    let dir = temp("resolution")?;
    let (path, json) = saved_grid(&dir)?;
    for resolution in [0.0, 1e-300] {
        let mut bad = json.clone();
        bad["geometry"]["resolution_m"] = resolution.into();
        bad["config"]["resolution_m"] = resolution.into();
        std::fs::write(&path, bad.to_string())?;
        let out = plan(&path, "1,1", "5,1", &dir, &[])?;
        refused(&out, "grid");
        assert!(
            stderr(&out).contains("resolution") || stderr(&out).contains("cells"),
            "{}",
            stderr(&out)
        );
    }
    std::fs::remove_dir_all(dir)?;
    Ok(())
}

#[test]
fn a_huge_vehicle_radius_blocks_the_grid_in_bounded_time_and_memory() -> TestResult {
    let dir = temp("radius")?;
    let (path, mut json) = saved_grid(&dir)?;
    // 10 km of radius: stamping a disc per obstacle cell was 10^10 offsets; the distance
    // transform's cost does not depend on it. The rock's inflation now covers the grid.
    json["config"]["vehicle_radius_m"] = 10_000.0.into();
    std::fs::write(&path, json.to_string())?;
    let out = plan(&path, "1,1", "5,1", &dir, &[])?;
    refused(&out, "blocked");
    std::fs::remove_dir_all(dir)?;
    Ok(())
}

#[test]
fn plan_takes_negative_coordinates_config_grid_settings_and_a_zero_route() -> TestResult {
    let dir = temp("plan-args")?;
    let (path, _) = saved_grid(&dir)?;
    // `--from -50,1` is a value, not an unknown flag; the point is outside the grid.
    let out = plan(&path, "-50,1", "5,1", &dir, &[])?;
    refused(&out, "outside");
    // Start == goal: a route of 0.00 m, not -0.00 m.
    let out = plan(&path, "1,1", "1,1", &dir, &[])?;
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(text.starts_with("route of 0.00 m"), "{text}");
    // A --config [grid] radius applies to the saved grid: 2.5 m around the rock at (3, 2)
    // closes the 4 m high grid from side to side.
    let config = dir.join("wide.toml");
    std::fs::write(&config, "[grid]\nvehicle_radius_m = 2.5\nwidth_m = 9.0\n")?;
    let config_arg = config.to_string_lossy().into_owned();
    let out = plan(&path, "1,1", "5,1", &dir, &["--config", &config_arg])?;
    let text = stderr(&out);
    assert!(
        text.contains("[grid] from --config: vehicle_radius_m"),
        "{text}"
    );
    assert!(text.contains("width_m of --config not used"), "{text}");
    assert!(
        !out.status.success(),
        "the widened rock should close the way"
    );
    std::fs::remove_dir_all(dir)?;
    Ok(())
}

#[test]
fn run_refuses_non_finite_config_values_and_missions_that_cannot_fit() -> TestResult {
    let dir = temp("run")?;
    let config = dir.join("inf.toml");
    std::fs::write(&config, "[grid]\nwidth_m = inf\n")?;
    let out = uwnav()
        .args(["run", "--sim", "1", "--config"])
        .arg(&config)
        .arg("--out")
        .arg(dir.join("run"))
        .output()?;
    refused(&out, "grid.width_m = inf");
    std::fs::write(&config, "[ekf]\naccel_noise_mps2 = nan\n")?;
    let out = uwnav()
        .args(["run", "--sim", "1", "--config"])
        .arg(&config)
        .output()?;
    refused(&out, "ekf.accel_noise_mps2 = NaN: must be a finite number");
    // A million seconds would need 51 GB of ground truth: refused with the limit named.
    let out = uwnav()
        .args(["run", "--sim", "1", "--duration", "1e6", "--out"])
        .arg(dir.join("run"))
        .output()?;
    refused(&out, "at most 2000000");
    std::fs::remove_dir_all(dir)?;
    Ok(())
}

#[test]
fn detect_refuses_thresholds_that_are_not_fractions() -> TestResult {
    let dir = temp("conf")?;
    let model = root().join("fixtures/models/tiny-yolov8-3c.onnx");
    for conf in ["nan", "2", "-0.5"] {
        let out = uwnav()
            .arg("detect")
            .arg(&dir)
            .arg("--model")
            .arg(&model)
            .args(["--conf", conf, "--out"])
            .arg(dir.join("out"))
            .output()?;
        refused(&out, "conf");
    }
    std::fs::remove_dir_all(dir)?;
    Ok(())
}

/// A PNG claiming `width` x `height` pixels, with a few bytes of image data behind it (a
/// decoder reads the size before the data).
fn png_header(width: u32, height: u32) -> Vec<u8> {
    let mut header = width.to_be_bytes().to_vec();
    header.extend(height.to_be_bytes());
    header.extend([8, 0, 0, 0, 0]);
    let mut png = b"\x89PNG\r\n\x1a\n".to_vec();
    // An empty zlib stream's first bytes: the data chunk is there, the pixels are not.
    for (kind, data) in [
        (&b"IHDR"[..], &header[..]),
        (b"IDAT", &[0x78, 0x9c, 0x03, 0x00]),
        (b"IEND", &[]),
    ] {
        png.extend(u32::try_from(data.len()).unwrap_or(0).to_be_bytes());
        let mut chunk = kind.to_vec();
        chunk.extend(data);
        png.extend(&chunk);
        png.extend(crc32(&chunk).to_be_bytes());
    }
    png
}

/// The CRC-32 of PNG chunks (ISO 3309), bit by bit: a test needs a few bytes of it.
fn crc32(bytes: &[u8]) -> u32 {
    let mut crc = u32::MAX;
    for &b in bytes {
        crc ^= u32::from(b);
        for _ in 0..8 {
            crc = if crc & 1 == 1 {
                (crc >> 1) ^ 0xEDB8_8320
            } else {
                crc >> 1
            };
        }
    }
    !crc
}

#[test]
fn detect_names_every_drawing_apart_and_refuses_giant_and_empty_images() -> TestResult {
    if !common::onnx_runtime_or_skip() {
        return Ok(());
    }
    let (input, out_dir) = (temp("detect-in")?, temp("detect-out")?);
    let sample = root().join("fixtures/trash_icra19_sample/dataset/test/obj0236_frame0000025.jpg");
    std::fs::create_dir_all(input.join("sub"))?;
    for name in ["x.jpg", "sub/x.jpg"] {
        std::fs::copy(&sample, input.join(name))?;
    }
    // The same picture as a PNG named x.png: its drawing must not overwrite x.jpg's.
    let decoded = opencv::imgcodecs::imread(&sample, opencv::imgcodecs::IMREAD_COLOR)?;
    let png = input.join("x.png");
    opencv::imgcodecs::imwrite(&png, &decoded, &opencv::core::Vector::new())?;
    // A name that is not UTF-8 (Linux allows any bytes but / and NUL).
    #[cfg(unix)]
    {
        use std::os::unix::ffi::OsStrExt;
        let name = std::ffi::OsStr::from_bytes(b"caf\xe9.jpg");
        std::fs::copy(&sample, input.join(name))?;
    }
    std::fs::write(input.join("giant.png"), png_header(40_000, 30_000))?;
    std::fs::write(input.join("empty.jpg"), b"")?;
    let out = uwnav()
        .arg("detect")
        .arg(&input)
        .arg("--model")
        .arg(root().join("fixtures/models/tiny-yolov8-3c.onnx"))
        .arg("--out")
        .arg(&out_dir)
        .output()?;
    let text = stderr(&out);
    assert!(out.status.success(), "{text}");
    assert!(!text.contains("panicked"), "{text}");
    let drawn = if cfg!(unix) { 4 } else { 3 };
    assert!(text.contains(&format!("{drawn} images drawn")), "{text}");
    assert!(
        text.contains("giant.png") && text.contains("40000 x 30000"),
        "{text}"
    );
    assert!(
        text.contains("empty.jpg") && text.contains("empty file"),
        "{text}"
    );
    for name in ["x.jpg.png", "x.png.png", "sub/x.jpg.png"] {
        assert!(out_dir.join(name).is_file(), "{name} missing");
    }
    assert_eq!(String::from_utf8(out.stdout)?.lines().count(), drawn);
    std::fs::remove_dir_all(input)?;
    std::fs::remove_dir_all(out_dir)?;
    Ok(())
}

#[test]
fn a_run_never_mixes_into_another_and_checks_its_folder_first() -> TestResult {
    let dir = temp("mix")?;
    let out = dir.join("run");
    std::fs::create_dir_all(&out)?;
    std::fs::write(out.join("notes.txt"), "mine")?;
    std::fs::write(out.join("run.json"), "{\"stale\": true}")?;
    let run = |extra: &[&str]| {
        uwnav()
            .args(["run", "--sim", "1", "--duration", "2", "--out"])
            .arg(&out)
            .args(extra)
            .output()
    };
    refused(&run(&[])?, "--force");
    let forced = run(&["--force"])?;
    assert!(forced.status.success(), "{}", stderr(&forced));
    assert_eq!(std::fs::read_to_string(out.join("notes.txt"))?, "mine");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("run.json"))?)?;
    assert!(
        json.get("stale").is_none(),
        "run.json kept the earlier run's"
    );
    // An output folder that cannot be made is refused before the mission runs.
    let blocked = dir.join("a-file");
    std::fs::write(&blocked, "")?;
    let out = uwnav()
        .args(["run", "--sim", "1", "--duration", "2", "--out"])
        .arg(blocked.join("run"))
        .output()?;
    refused(&out, "a-file");
    assert!(out.stdout.is_empty(), "the mission ran first");
    std::fs::remove_dir_all(dir)?;
    Ok(())
}

#[cfg(unix)]
#[test]
fn a_run_killed_part_way_leaves_its_trajectory_and_detections() -> TestResult {
    let dir = temp("kill")?;
    let mut child = uwnav()
        .args(["run", "--sim", "1", "--duration", "60", "--out"])
        .arg(&dir)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()?;
    let fused = dir.join("trajectory_fused.tum");
    let poses = |path: &Path| {
        std::fs::read_to_string(path)
            .map(|t| t.lines().filter(|l| !l.starts_with('#')).count())
            .unwrap_or(0)
    };
    let started = std::time::Instant::now();
    while poses(&fused) < 20 && started.elapsed().as_secs() < 300 {
        if child.try_wait()?.is_some() {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(200));
    }
    child.kill()?; // SIGKILL: no chance to write anything more
    child.wait()?;
    let trajectory = uw_traj::read_tum(&fused)?;
    assert!(trajectory.len() >= 20, "{} poses", trajectory.len());
    let detections = std::fs::read_to_string(dir.join("detections.jsonl"))?;
    for line in detections.lines() {
        serde_json::from_str::<serde_json::Value>(line)?;
    }
    // SLAM may not have initialised yet; what it wrote is whole lines.
    let slam = dir.join("trajectory_slam_map.tum");
    if poses(&slam) > 0 {
        uw_traj::read_tum(&slam)?;
    }
    std::fs::remove_dir_all(dir)?;
    Ok(())
}
