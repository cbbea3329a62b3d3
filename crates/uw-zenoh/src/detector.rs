//! A detector on another machine: [`RemoteDetector`] asks, [`serve_detector`] answers.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use uw_core::{Detection, Detector, ImageFrame, StageError, StageErrorKind};
use zenoh::{Session, Wait};

use crate::ZenohError;
use crate::wire::{self, DetectorInfo, PixelCodec};

/// How long the service's loop waits for a query before it looks at its stop flag.
const POLL: Duration = Duration::from_millis(100);

/// How long [`RemoteDetector::connect`] waits for the service to describe itself.
const INFO_TIMEOUT: Duration = Duration::from_secs(2);

/// `uw_core::Detector` by a Zenoh query to a detector service.
///
/// A frame the service does not answer within the timeout (it is down, the link dropped, it
/// is too slow) is an [`StageErrorKind::Unavailable`] error, so a pipeline goes on without
/// boxes for that frame and uses the service again as soon as it answers; a frame the service
/// refuses is [`StageErrorKind::InvalidInput`].
pub struct RemoteDetector {
    session: Session,
    detect_key: String,
    timeout: Duration,
    codec: PixelCodec,
    class_names: Vec<String>,
}

impl std::fmt::Debug for RemoteDetector {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RemoteDetector")
            .field("detect_key", &self.detect_key)
            .field("timeout", &self.timeout)
            .field("codec", &self.codec)
            .field("class_names", &self.class_names)
            .finish_non_exhaustive()
    }
}

impl RemoteDetector {
    /// A client of the service at key prefix `key`. `class_names` are used until the service
    /// says otherwise: it is asked once here, and a service that is not up yet is not an
    /// error (the detector answers `Unavailable` until it is).
    pub fn connect(
        session: Session,
        key: &str,
        timeout: Duration,
        codec: PixelCodec,
        class_names: Vec<String>,
    ) -> Self {
        let mut detector = Self {
            session,
            detect_key: wire::detect_key(key),
            timeout,
            codec,
            class_names,
        };
        if let Ok(info) = detector_info(&detector.session, key, INFO_TIMEOUT) {
            detector.class_names = info.class_names;
        }
        detector
    }

    /// Sends one frame, returns the service's boxes.
    fn ask(&self, frame: &ImageFrame) -> Result<Vec<Detection>, StageError> {
        let payload = wire::encode_frame(frame, self.codec)
            .map_err(|e| StageError::new("detect", StageErrorKind::InvalidInput, e))?;
        let unavailable = |reason: String| {
            StageError::new(
                "detect",
                StageErrorKind::Unavailable,
                ZenohError::Unreachable {
                    key: self.detect_key.clone(),
                    reason,
                },
            )
        };
        let asked = Instant::now();
        let replies = self
            .session
            .get(&self.detect_key)
            .payload(payload)
            .timeout(self.timeout)
            .wait()
            .map_err(|e| unavailable(e.to_string()))?;
        // Past the timeout, silence is the service's; before it, nothing could be asked.
        let silence = |before_timeout: String| {
            if asked.elapsed() >= self.timeout {
                format!("no reply within {} ms", self.timeout.as_millis())
            } else {
                before_timeout
            }
        };
        let reply = replies.recv().map_err(|_| {
            unavailable(silence("no service answers on it (none reachable)".into()))
        })?;
        match reply.into_result() {
            Ok(sample) => wire::decode_boxes(&sample.payload().to_bytes(), &self.class_names)
                .map_err(|e| StageError::new("detect", StageErrorKind::Unavailable, e)),
            // Only the service's own refusals carry its prefix; Zenoh's error replies (a
            // timeout, a router that lost the route) mean no answer.
            Err(refusal) => {
                let text = String::from_utf8_lossy(&refusal.payload().to_bytes()).into_owned();
                match text.strip_prefix(wire::REFUSAL_PREFIX) {
                    Some(reason) => Err(StageError::new(
                        "detect",
                        StageErrorKind::InvalidInput,
                        ZenohError::Refused {
                            key: self.detect_key.clone(),
                            reason: reason.to_string(),
                        },
                    )),
                    None => Err(unavailable(silence(text))),
                }
            }
        }
    }
}

impl Detector for RemoteDetector {
    fn detect(&mut self, frame: &ImageFrame) -> Result<Vec<Detection>, StageError> {
        self.ask(frame)
    }

    fn class_names(&self) -> &[String] {
        &self.class_names
    }
}

/// Asks the service at `key` what it runs.
pub fn detector_info(
    session: &Session,
    key: &str,
    timeout: Duration,
) -> Result<DetectorInfo, ZenohError> {
    let info_key = wire::info_key(key);
    let unreachable = |reason: String| ZenohError::Unreachable {
        key: info_key.clone(),
        reason,
    };
    let replies = session
        .get(&info_key)
        .timeout(timeout)
        .wait()
        .map_err(|e| unreachable(e.to_string()))?;
    let reply = replies
        .recv()
        .map_err(|_| unreachable(format!("no reply within {} ms", timeout.as_millis())))?;
    let sample = reply
        .into_result()
        .map_err(|e| unreachable(String::from_utf8_lossy(&e.payload().to_bytes()).into_owned()))?;
    serde_json::from_slice(&sample.payload().to_bytes()).map_err(|e| ZenohError::Wire {
        what: "detector info",
        reason: e.to_string(),
    })
}

/// What [`serve_detector`] did, for its log line.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ServiceCounts {
    /// Frames answered with boxes.
    pub answered: u64,
    /// Frames refused (undecodable, too large, the detector's own `InvalidInput`).
    pub refused: u64,
    /// Seconds spent in the detector.
    pub detector_s: f64,
}

/// Answers detection queries on `key` with `detector` until `stop` is set (see
/// [`crate::wire`] for the payloads). `model` names what runs, for the info reply.
pub fn serve_detector(
    session: &Session,
    key: &str,
    detector: &mut dyn Detector,
    model: &str,
    stop: &AtomicBool,
) -> Result<ServiceCounts, ZenohError> {
    let declare = |k: String| {
        session
            .declare_queryable(k.clone())
            .wait()
            .map_err(|e| ZenohError::Declare {
                key: k,
                reason: e.to_string(),
            })
    };
    let detect = declare(wire::detect_key(key))?;
    let info_queries = declare(wire::info_key(key))?;
    let info = serde_json::to_vec(&DetectorInfo {
        class_names: detector.class_names().to_vec(),
        model: model.to_string(),
    })
    .map_err(|e| ZenohError::Wire {
        what: "detector info",
        reason: e.to_string(),
    })?;
    let mut counts = ServiceCounts::default();
    while !stop.load(Ordering::Relaxed) {
        while let Ok(Some(query)) = info_queries.try_recv() {
            // A client that went away cannot be answered; nothing else depends on it.
            let _ = query.reply(query.key_expr().clone(), info.clone()).wait();
        }
        let Ok(query) = detect.recv_timeout(POLL) else {
            continue;
        };
        let Some(query) = query else { continue };
        let payload = query.payload().map(|p| p.to_bytes().into_owned());
        let started = Instant::now();
        let answer = payload
            .ok_or_else(|| "the query has no frame".to_string())
            .and_then(|p| wire::decode_frame(&p, "remote").map_err(|e| e.to_string()))
            .and_then(|frame| {
                let boxes = detector.detect(&frame).map_err(|e| e.to_string())?;
                wire::encode_boxes(&frame, &boxes, detector.class_names())
                    .map_err(|e| e.to_string())
            });
        counts.detector_s += started.elapsed().as_secs_f64();
        let sent = match answer {
            Ok(reply) => {
                counts.answered += 1;
                query.reply(query.key_expr().clone(), reply).wait()
            }
            Err(reason) => {
                counts.refused += 1;
                query
                    .reply_err(format!("{}{reason}", wire::REFUSAL_PREFIX))
                    .wait()
            }
        };
        // As above: the asker may have timed out and left.
        drop(sent);
    }
    Ok(counts)
}
