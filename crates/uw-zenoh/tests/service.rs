//! The detector service's answers as a client sees them: boxes, a refusal, silence past the
//! timeout, no service at all. In-process, on a loopback port.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use uw_core::{
    Detection, Detector, ImageFrame, PixelFormat, StageError, StageErrorKind, Timestamp,
};
use uw_zenoh::{PixelCodec, RemoteDetector, Role, ServiceCounts, serve_detector, session};

type TestResult = Result<(), Box<dyn std::error::Error>>;

/// Refuses frames narrower than 32 px, sleeps `delay` on the others and finds nothing.
struct Picky {
    delay: Duration,
    names: Vec<String>,
}

impl Detector for Picky {
    fn detect(&mut self, frame: &ImageFrame) -> Result<Vec<Detection>, StageError> {
        if frame.width_px < 32 {
            return Err(StageError::new(
                "detect",
                StageErrorKind::InvalidInput,
                format!("{} px is too narrow", frame.width_px),
            ));
        }
        std::thread::sleep(self.delay);
        Ok(Vec::new())
    }

    fn class_names(&self) -> &[String] {
        &self.names
    }
}

fn frame(width_px: u32) -> Result<ImageFrame, Box<dyn std::error::Error>> {
    Ok(ImageFrame::new(
        Timestamp::new(2.0)?,
        "cam0",
        width_px,
        8,
        PixelFormat::Gray8,
        vec![7; width_px as usize * 8],
    )?)
}

/// A service on a fresh loopback port running `detector` under `key`, and a client session.
fn start(
    key: &'static str,
    detector: Picky,
) -> Result<(zenoh::Session, impl FnOnce() -> ServiceCounts), Box<dyn std::error::Error>> {
    let port = std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port();
    let dir = std::env::temp_dir().join(format!("uw-zenoh-service-{key}-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let files = [Role::Service, Role::Client].map(|role| {
        let path = dir.join(format!("{role:?}.json5"));
        std::fs::write(&path, session::loopback_json5(role, port)).map(|()| path)
    });
    let [service_file, client_file] = files;
    let (service_file, client_file) = (service_file?, client_file?);
    let service = session::open(Some(&service_file), Role::Service)?;
    let client = session::open(Some(&client_file), Role::Client)?;
    std::fs::remove_dir_all(&dir)?;
    let stop = Arc::new(AtomicBool::new(false));
    let thread = {
        let stop = stop.clone();
        std::thread::spawn(move || {
            let mut detector = detector;
            serve_detector(&service, key, &mut detector, "picky", &stop)
        })
    };
    // The client's link comes up in the background.
    for _ in 0..100 {
        if uw_zenoh::detector_info(&client, key, Duration::from_millis(200)).is_ok() {
            break;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let finish = move || {
        stop.store(true, Ordering::Relaxed);
        thread.join().ok().and_then(Result::ok).unwrap_or_default()
    };
    Ok((client, finish))
}

#[test]
fn a_refused_frame_is_invalid_input_and_a_slow_service_is_unavailable() -> TestResult {
    let names = vec!["plastic".to_string()];
    let (client, finish) = start(
        "picky",
        Picky {
            delay: Duration::from_millis(1500),
            names: names.clone(),
        },
    )?;
    let mut patient = RemoteDetector::connect(
        client.clone(),
        "picky",
        Duration::from_secs(10),
        PixelCodec::Png,
        Vec::new(),
    );
    // The service's class names replace the client's own.
    assert_eq!(patient.class_names(), names.as_slice());
    assert_eq!(patient.detect(&frame(64)?)?, Vec::new());
    let refused = patient
        .detect(&frame(16)?)
        .err()
        .ok_or("a narrow frame was answered")?;
    assert_eq!(refused.kind, StageErrorKind::InvalidInput, "{refused}");
    assert!(
        refused.to_string().contains("16 px is too narrow"),
        "{refused}"
    );

    let mut hurried = RemoteDetector::connect(
        client,
        "picky",
        Duration::from_millis(200),
        PixelCodec::Png,
        names,
    );
    let late = hurried
        .detect(&frame(64)?)
        .err()
        .ok_or("a late answer was taken")?;
    assert_eq!(late.kind, StageErrorKind::Unavailable, "{late}");
    assert!(
        late.to_string().contains("no reply within 200 ms"),
        "{late}"
    );
    let counts = finish();
    assert_eq!((counts.answered, counts.refused), (2, 1), "{counts:?}");
    Ok(())
}

#[test]
fn no_service_is_unavailable_at_once() -> TestResult {
    let port = std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port();
    let path = std::env::temp_dir().join(format!("uw-zenoh-none-{}.json5", std::process::id()));
    std::fs::write(&path, session::loopback_json5(Role::Client, port))?;
    let client = session::open(Some(&path), Role::Client)?;
    std::fs::remove_file(&path)?;
    let mut detector = RemoteDetector::connect(
        client,
        "nobody",
        Duration::from_secs(30),
        PixelCodec::Png,
        Vec::new(),
    );
    let e = detector
        .detect(&frame(64)?)
        .err()
        .ok_or("answered by nobody")?;
    assert_eq!(e.kind, StageErrorKind::Unavailable);
    assert!(e.to_string().contains("none reachable"), "{e}");
    Ok(())
}
