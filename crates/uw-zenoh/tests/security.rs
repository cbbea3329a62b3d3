//! A detector service behind TLS and user/password: the right client is answered, a client with
//! the wrong password, without credentials, or without TLS is not. All on 127.0.0.1.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use uw_core::{
    BoundingBox, ClassId, Detection, Detector, ImageFrame, PixelFormat, StageError, StageErrorKind,
    Timestamp,
};
use uw_zenoh::{PixelCodec, RemoteDetector, Role, serve_detector, session};

type TestResult = Result<(), Box<dyn std::error::Error>>;

/// Answers every frame with one box at its centre: the transport is under test, not a model.
struct CentreBox(Vec<String>);

impl Detector for CentreBox {
    fn detect(&mut self, frame: &ImageFrame) -> Result<Vec<Detection>, StageError> {
        let (w, h) = (frame.width_px as f32, frame.height_px as f32);
        let bbox = BoundingBox::new(0.25 * w, 0.25 * h, 0.75 * w, 0.75 * h)
            .map_err(|e| StageError::new("detect", StageErrorKind::InvalidInput, e))?;
        Ok(vec![Detection {
            bbox,
            class_id: ClassId(1),
            score: 0.875,
            cleaning_priority: 0.0,
        }])
    }

    fn class_names(&self) -> &[String] {
        &self.0
    }
}

fn tls_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/zenoh-tls")
}

fn write(dir: &Path, name: &str, text: &str) -> std::io::Result<PathBuf> {
    let path = dir.join(name);
    std::fs::write(&path, text)?;
    Ok(path)
}

fn frame() -> Result<ImageFrame, Box<dyn std::error::Error>> {
    Ok(ImageFrame::new(
        Timestamp::new(1.0)?,
        "cam0",
        64,
        48,
        PixelFormat::Gray8,
        vec![128; 64 * 48],
    )?)
}

/// A client of the TLS endpoint: `auth` is its `usrpwd` section (or none), `tls` whether it
/// speaks TLS at all.
fn client_config(
    dir: &Path,
    name: &str,
    port: u16,
    auth: Option<(&str, &str)>,
    tls: bool,
) -> std::io::Result<PathBuf> {
    let ca = tls_dir().join("ca.pem");
    let endpoint = if tls {
        format!("tls/localhost:{port}")
    } else {
        format!("tcp/127.0.0.1:{port}")
    };
    let usrpwd = auth.map_or(String::new(), |(user, password)| {
        format!("auth: {{ usrpwd: {{ user: \"{user}\", password: \"{password}\" }} }},")
    });
    write(
        dir,
        name,
        &format!(
            "{{ mode: \"peer\", listen: {{ endpoints: [] }}, \
             connect: {{ endpoints: [\"{endpoint}\"], timeout_ms: 0, exit_on_failure: false }}, \
             scouting: {{ multicast: {{ enabled: false }} }}, \
             transport: {{ {usrpwd} link: {{ tls: {{ root_ca_certificate: {ca:?} }} }} }} }}"
        ),
    )
}

#[test]
fn only_a_client_with_the_credentials_is_answered() -> TestResult {
    let dir = std::env::temp_dir().join(format!("uw-zenoh-security-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let port = std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port();
    let users = write(&dir, "users.txt", "uwnav:s3cret-pool\n")?;
    let (cert, key) = (
        tls_dir().join("server.pem"),
        tls_dir().join("server-key.pem"),
    );
    let service_config = write(
        &dir,
        "service.json5",
        &format!(
            "{{ mode: \"peer\", listen: {{ endpoints: [\"tls/127.0.0.1:{port}\"] }}, \
             scouting: {{ multicast: {{ enabled: false }} }}, \
             transport: {{ auth: {{ usrpwd: {{ dictionary_file: {users:?} }} }}, \
               link: {{ tls: {{ listen_certificate: {cert:?}, listen_private_key: {key:?} }} }} }} }}"
        ),
    )?;
    let service = session::open(Some(&service_config), Role::Service)?;
    let stop = Arc::new(AtomicBool::new(false));
    let server = {
        let (service, stop) = (service.clone(), stop.clone());
        std::thread::spawn(move || {
            let mut detector = CentreBox(vec!["plastic".into(), "bio".into()]);
            serve_detector(
                &service,
                "test/detector",
                &mut detector,
                "centre box",
                &stop,
            )
        })
    };

    let ask =
        |config: &Path| -> Result<Result<Vec<Detection>, StageError>, Box<dyn std::error::Error>> {
            let session = session::open(Some(config), Role::Client)?;
            let mut detector = RemoteDetector::connect(
                session,
                "test/detector",
                Duration::from_secs(3),
                PixelCodec::Png,
                vec!["plastic".into(), "bio".into()],
            );
            // The link comes up in the background: a client with the credentials gets an answer
            // within a few tries, one without never does.
            let mut last = detector.detect(&frame()?);
            for _ in 0..5 {
                if last.is_ok() {
                    break;
                }
                std::thread::sleep(Duration::from_millis(300));
                last = detector.detect(&frame()?);
            }
            Ok(last)
        };

    let good = ask(&client_config(
        &dir,
        "good.json5",
        port,
        Some(("uwnav", "s3cret-pool")),
        true,
    )?)?;
    let boxes = good.map_err(|e| format!("the right client was refused: {e}"))?;
    assert_eq!(boxes.len(), 1);
    assert_eq!((boxes[0].class_id, boxes[0].score), (ClassId(1), 0.875));
    assert_eq!(boxes[0].bbox, BoundingBox::new(16.0, 12.0, 48.0, 36.0)?);

    for (name, auth, tls) in [
        ("wrong-password.json5", Some(("uwnav", "guess")), true),
        ("no-credentials.json5", None, true),
        ("plain-tcp.json5", Some(("uwnav", "s3cret-pool")), false),
    ] {
        let answer = ask(&client_config(&dir, name, port, auth, tls)?)?;
        match answer {
            Err(e) => assert_eq!(e.kind, StageErrorKind::Unavailable, "{name}: {e}"),
            Ok(_) => return Err(format!("{name}: answered without the credentials").into()),
        }
    }
    stop.store(true, Ordering::Relaxed);
    let counts = server.join().map_err(|_| "the service thread panicked")??;
    assert_eq!(counts.answered, 1, "{counts:?}");
    std::fs::remove_dir_all(dir)?;
    Ok(())
}
