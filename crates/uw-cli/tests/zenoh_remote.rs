//! Two processes on 127.0.0.1: `uwnav serve detector` and `uwnav run --detector remote`, against
//! the same run with the model in-process; then the service killed part way and restarted.
#![cfg(feature = "zenoh")]

mod common;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use uw_zenoh::{Role, session};

type TestResult = Result<(), Box<dyn std::error::Error>>;

const MODEL: &str = "models/yolov8n-trash-320-seq-mix-e60.onnx";

fn uwnav() -> Command {
    Command::new(env!("CARGO_BIN_EXE_uwnav"))
}

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn temp(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("uwnav-zenoh-{name}-{}", std::process::id()))
}

/// A port nobody listens on now (the OS's pick, released).
fn free_port() -> std::io::Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

/// Zenoh configuration files for the service (listening) and the run (connecting).
fn configs(dir: &Path, port: u16) -> std::io::Result<(PathBuf, PathBuf)> {
    let (service, client) = (dir.join("service.json5"), dir.join("client.json5"));
    std::fs::write(&service, session::loopback_json5(Role::Service, port))?;
    std::fs::write(&client, session::loopback_json5(Role::Client, port))?;
    Ok((service, client))
}

/// Kills the service when a test ends, however it ends.
struct Service(Child);

impl Drop for Service {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn serve(config: &Path) -> std::io::Result<Service> {
    let child = uwnav()
        .args(["serve", "detector", "--model"])
        .arg(root().join(MODEL))
        .arg("--zenoh-config")
        .arg(config)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()?;
    Ok(Service(child))
}

/// `uwnav run --sim 1 --duration 20 --lockstep --out <out>` with `extra` arguments.
fn run(out: &Path, extra: &[&std::ffi::OsStr]) -> Command {
    let mut command = uwnav();
    command
        .args([
            "run",
            "--sim",
            "1",
            "--duration",
            "20",
            "--lockstep",
            "--force",
            "--out",
        ])
        .arg(out)
        .args(extra);
    command
}

#[derive(Debug, serde::Deserialize)]
struct Line {
    frame_index: usize,
    detections: Vec<uw_core::Detection>,
}

fn detections(dir: &Path) -> Result<Vec<Line>, Box<dyn std::error::Error>> {
    std::fs::read_to_string(dir.join("detections.jsonl"))?
        .lines()
        .map(|l| Ok(serde_json::from_str(l)?))
        .collect()
}

fn run_json(dir: &Path) -> Result<serde_json::Value, Box<dyn std::error::Error>> {
    Ok(serde_json::from_str(&std::fs::read_to_string(
        dir.join("run.json"),
    )?)?)
}

/// Waits until the service answers its info query, through a short remote run's first frames.
fn wait_for_service(client: &Path) -> Result<(), Box<dyn std::error::Error>> {
    let session = session::open(Some(client), Role::Client)?;
    let started = Instant::now();
    while started.elapsed() < Duration::from_secs(60) {
        if uw_zenoh::detector_info(&session, "uwnav/detector", Duration::from_millis(500)).is_ok() {
            return Ok(());
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    Err("the detector service did not come up within 60 s".into())
}

#[test]
fn a_remote_detector_gives_the_local_detections_and_trajectory() -> TestResult {
    if !common::onnx_runtime_or_skip() {
        return Ok(());
    }
    let dir = temp("same");
    std::fs::create_dir_all(&dir)?;
    let (service_config, client_config) = configs(&dir, free_port()?)?;
    let service = serve(&service_config)?;
    let (local, remote) = (dir.join("local"), dir.join("remote"));
    let model = root().join(MODEL);
    let out = run(&local, &["--model".as_ref(), model.as_os_str()]).output()?;
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    wait_for_service(&client_config)?;
    let out = run(
        &remote,
        &[
            "--detector".as_ref(),
            "remote".as_ref(),
            "--zenoh-config".as_ref(),
            client_config.as_os_str(),
        ],
    )
    .output()?;
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );

    let (a, b) = (detections(&local)?, detections(&remote)?);
    assert_eq!(a.len(), b.len(), "detector results, local against remote");
    let boxes: usize = a.iter().map(|l| l.detections.len()).sum();
    assert!(
        boxes > 0,
        "the model found nothing: the comparison would be empty"
    );
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(x.frame_index, y.frame_index);
        assert_eq!(
            x.detections.len(),
            y.detections.len(),
            "frame {}",
            x.frame_index
        );
        for (d, e) in x.detections.iter().zip(&y.detections) {
            assert_eq!(d.class_id, e.class_id, "frame {}", x.frame_index);
            assert!((d.score - e.score).abs() <= 1e-6, "frame {}", x.frame_index);
            for (p, q) in [
                (d.bbox.x_min, e.bbox.x_min),
                (d.bbox.y_min, e.bbox.y_min),
                (d.bbox.x_max, e.bbox.x_max),
                (d.bbox.y_max, e.bbox.y_max),
            ] {
                assert!(
                    (p - q).abs() <= 1e-3,
                    "frame {}: {p} against {q}",
                    x.frame_index
                );
            }
        }
    }
    let fused = |d: &Path| std::fs::read_to_string(d.join("trajectory_fused.tum"));
    assert_eq!(
        fused(&local)?,
        fused(&remote)?,
        "the fused trajectories differ"
    );
    let counts = &run_json(&remote)?["counts"];
    assert_eq!(counts["detection_unreachable"], 0, "{counts}");

    // The same run at the pace of its stamps, the service killed at 5 s and back at 10 s.
    let outage = dir.join("outage");
    let remote_args = [
        "--detector".as_ref(),
        "remote".as_ref(),
        "--zenoh-config".as_ref(),
        client_config.as_os_str(),
        "--realtime".as_ref(),
    ];
    let running = run(&outage, &remote_args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()?;
    let started = Instant::now();
    std::thread::sleep(Duration::from_secs(5));
    drop(service);
    std::thread::sleep(Duration::from_secs(10).saturating_sub(started.elapsed()));
    let _restarted = serve(&service_config)?;
    let out = running.wait_with_output()?;
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report = run_json(&outage)?;
    let counts = &report["counts"];
    let unreachable = counts["detection_unreachable"].as_u64().unwrap_or(0);
    assert!(unreachable > 0, "{counts}");
    let notes = report["notes"].to_string();
    assert!(notes.contains("detector unreachable since t="), "{notes}");
    assert!(notes.contains("detector back at t="), "{notes}");
    let rmse = |v: &serde_json::Value| v["metrics"]["fused_rmse_m"].as_f64();
    let (whole, cut) = (rmse(&run_json(&remote)?), rmse(&report));
    eprintln!(
        "fused RMSE {whole:?} m uninterrupted, {cut:?} m with the outage; {unreachable} frames without boxes"
    );
    match (whole, cut) {
        (Some(w), Some(c)) => assert!(c <= 1.2 * w, "fused RMSE {c} m against {w} m"),
        _ => return Err(format!("no fused RMSE: {whole:?}, {cut:?}").into()),
    }
    std::fs::remove_dir_all(dir)?;
    Ok(())
}
