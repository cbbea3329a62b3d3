//! `uwnav-eval remote-bench`: the remote detector over Zenoh on loopback against the same model
//! in-process, at 640x480 and 320x320 (a build with the `zenoh` feature).
//!
//! The service runs on a thread of this process with its own session listening on a free
//! loopback port, so both sides share the machine as two processes on one host would. Printed
//! per size: the local detector's latency, the remote round trip (encode, send, detect, reply,
//! decode) and its throughput with one frame in flight, the transport alone (the same service
//! with a detector that returns nothing) and the bytes on the wire per frame.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::Args;
use uw_core::{Detection, Detector, ImageFrame, StageError};
use uw_detect::{DetectorConfig, YoloDetector};
use uw_zenoh::{PixelCodec, RemoteDetector, Role, serve_detector, session, wire};

#[derive(Args, Debug)]
pub struct RemoteBenchArgs {
    /// The model both sides run.
    #[arg(long, default_value = "models/yolov8n-trash-320-seq-mix-e60.onnx")]
    model: PathBuf,
    /// Frames timed per size and side (after 5 warm-up frames).
    #[arg(long, default_value_t = 100)]
    frames: usize,
}

/// Returns no boxes: the service's own cost without a model.
struct Nothing(Vec<String>);

impl Detector for Nothing {
    fn detect(&mut self, _frame: &ImageFrame) -> Result<Vec<Detection>, StageError> {
        Ok(Vec::new())
    }
    fn class_names(&self) -> &[String] {
        &self.0
    }
}

const WARM_UP: usize = 5;

/// Median and 95th percentile of `f` over `frames`, milliseconds.
fn time(
    frames: &[ImageFrame],
    count: usize,
    f: &mut dyn FnMut(&ImageFrame) -> Result<()>,
) -> Result<(f64, f64)> {
    for frame in frames.iter().cycle().take(WARM_UP) {
        f(frame)?;
    }
    let mut ms = Vec::with_capacity(count);
    for frame in frames.iter().cycle().take(count) {
        let started = Instant::now();
        f(frame)?;
        ms.push(started.elapsed().as_secs_f64() * 1e3);
    }
    ms.sort_by(f64::total_cmp);
    let at = |q: f64| ms[((ms.len() - 1) as f64 * q).round() as usize];
    Ok((at(0.5), at(0.95)))
}

/// Simulated frames at 640x480 and their 320x320 centre crops.
fn frames() -> Result<Vec<(String, Vec<ImageFrame>)>> {
    let mut config = uw_sim::SimConfig::preset(uw_sim::Preset::Current, 1);
    config.duration_s = 3.0;
    let sim = uw_sim::Simulation::new(config)?;
    let full: Vec<ImageFrame> = (0..sim.frame_count().min(20))
        .map(|i| Ok(sim.render(i)?.image))
        .collect::<Result<_>>()?;
    let crop = |f: &ImageFrame| -> Result<ImageFrame> {
        let (w, side) = (f.width_px as usize, 320usize);
        let (x0, y0) = ((w - side) / 2, (f.height_px as usize - side) / 2);
        let channels = f.format.channels();
        let data = (y0..y0 + side)
            .flat_map(|y| {
                let start = (y * w + x0) * channels;
                f.data[start..start + side * channels].iter().copied()
            })
            .collect();
        Ok(ImageFrame::new(
            f.stamp,
            f.camera.clone(),
            320,
            320,
            f.format,
            data,
        )?)
    };
    let small = full.iter().map(crop).collect::<Result<Vec<_>>>()?;
    Ok(vec![("640x480".into(), full), ("320x320".into(), small)])
}

pub fn run(args: &RemoteBenchArgs) -> Result<()> {
    let port = std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port();
    let dir = std::env::temp_dir().join(format!("uwnav-remote-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let service_config = dir.join("service.json5");
    std::fs::write(
        &service_config,
        session::loopback_json5(Role::Service, port),
    )?;
    let client_config = dir.join("client.json5");
    std::fs::write(&client_config, session::loopback_json5(Role::Client, port))?;
    let load = || {
        YoloDetector::load(&args.model, DetectorConfig::default())
            .with_context(|| format!("loading {}", args.model.display()))
    };
    let mut local = load()?;
    let names = local.class_names().to_vec();
    let service = session::open(Some(&service_config), Role::Service)?;
    let stop = Arc::new(AtomicBool::new(false));
    let spawn = |key: &'static str, mut detector: Box<dyn Detector>| {
        let (service, stop) = (service.clone(), stop.clone());
        std::thread::spawn(move || serve_detector(&service, key, detector.as_mut(), "bench", &stop))
    };
    let servers = [
        spawn("bench/yolo", Box::new(load()?)),
        spawn("bench/nothing", Box::new(Nothing(names.clone()))),
    ];
    let client = session::open(Some(&client_config), Role::Client)?;
    // The link comes up in the background.
    let waited = Instant::now();
    while uw_zenoh::detector_info(&client, "bench/yolo", Duration::from_millis(500)).is_err() {
        if waited.elapsed() > Duration::from_secs(20) {
            anyhow::bail!("the benchmark's own service did not answer within 20 s");
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let connect = |key: &str, codec: PixelCodec| {
        RemoteDetector::connect(
            client.clone(),
            key,
            Duration::from_secs(5),
            codec,
            names.clone(),
        )
    };
    println!(
        "remote detector over Zenoh on loopback ({}), {} frames per row, median / p95 ms",
        args.model.display(),
        args.frames
    );
    println!(
        "| frame | local | remote PNG | remote JPEG 90 | transport alone (PNG) | PNG KiB | JPEG KiB | remote FPS (PNG) |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    for (size, frames) in frames()? {
        let run = |d: &mut dyn Detector| -> Result<(f64, f64)> {
            time(&frames, args.frames, &mut |f| {
                d.detect(f).map(drop).map_err(|e| anyhow::anyhow!("{e}"))
            })
        };
        let local_ms = run(&mut local)?;
        let png_ms = run(&mut connect("bench/yolo", PixelCodec::Png))?;
        let jpeg_ms = run(&mut connect("bench/yolo", PixelCodec::Jpeg { quality: 90 }))?;
        let transport_ms = run(&mut connect("bench/nothing", PixelCodec::Png))?;
        let kib = |codec| -> Result<f64> {
            let bytes: usize = frames
                .iter()
                .map(|f| wire::encode_frame(f, codec).map(|b| b.len()))
                .sum::<Result<usize, _>>()?;
            Ok(bytes as f64 / frames.len() as f64 / 1024.0)
        };
        let started = Instant::now();
        let mut png = connect("bench/yolo", PixelCodec::Png);
        for f in frames.iter().cycle().take(args.frames) {
            png.detect(f).map_err(|e| anyhow::anyhow!("{e}"))?;
        }
        let fps = args.frames as f64 / started.elapsed().as_secs_f64();
        println!(
            "| {size} | {:.1} / {:.1} | {:.1} / {:.1} | {:.1} / {:.1} | {:.1} / {:.1} | {:.0} | {:.0} | {fps:.1} |",
            local_ms.0,
            local_ms.1,
            png_ms.0,
            png_ms.1,
            jpeg_ms.0,
            jpeg_ms.1,
            transport_ms.0,
            transport_ms.1,
            kib(PixelCodec::Png)?,
            kib(PixelCodec::Jpeg { quality: 90 })?
        );
    }
    stop.store(true, Ordering::Relaxed);
    for server in servers {
        server
            .join()
            .map_err(|_| anyhow::anyhow!("a service thread panicked"))??;
    }
    std::fs::remove_dir_all(dir)?;
    Ok(())
}
