//! Stages on other machines over Zenoh (the `zenoh` feature, uw-zenoh): a remote detector
//! (`[detector] kind = "remote"`) and the run's topics published live (`[zenoh] publish`).
//! Without the feature both are configuration errors that say how to build with it.

use uw_core::Detector;

use crate::PipelineError;
use crate::config::{RemoteDetectorConfig, ZenohConfig};

/// What a topic sink for the live topics is: one the recorder can hand its messages to.
pub type LiveSink = Box<dyn uw_ros::TopicSink + Send>;

#[cfg(not(feature = "zenoh"))]
const NO_ZENOH: &str = "this uwnav was built without Zenoh: build it with \
                        `cargo build --release -p uw-cli --features zenoh`";

/// The remote detector `remote` asks for, on `[zenoh]`'s session.
#[cfg(feature = "zenoh")]
pub fn remote_detector(
    remote: &RemoteDetectorConfig,
    zenoh: &ZenohConfig,
) -> Result<Box<dyn Detector>, PipelineError> {
    let session = uw_zenoh::session::open(zenoh.config.as_deref(), uw_zenoh::Role::Client)
        .map_err(|e| PipelineError::Config(e.to_string()))?;
    let codec = match remote.codec {
        crate::FrameCodec::Png => uw_zenoh::PixelCodec::Png,
        crate::FrameCodec::Jpeg => uw_zenoh::PixelCodec::Jpeg {
            quality: remote.jpeg_quality,
        },
    };
    Ok(Box::new(uw_zenoh::RemoteDetector::connect(
        session,
        &remote.key,
        std::time::Duration::from_millis(remote.timeout_ms),
        codec,
        remote.class_names.clone(),
    )))
}

/// The remote detector `remote` asks for: refused, this build has no Zenoh.
#[cfg(not(feature = "zenoh"))]
pub fn remote_detector(
    _remote: &RemoteDetectorConfig,
    _zenoh: &ZenohConfig,
) -> Result<Box<dyn Detector>, PipelineError> {
    Err(PipelineError::Config(format!(
        "[detector] kind = \"remote\": {NO_ZENOH}"
    )))
}

/// The live publisher `[zenoh]` asks for, `None` when it does not publish.
#[cfg(feature = "zenoh")]
pub fn live_publisher(zenoh: &ZenohConfig) -> Result<Option<LiveSink>, PipelineError> {
    if !zenoh.publish {
        return Ok(None);
    }
    let session = uw_zenoh::session::open(zenoh.config.as_deref(), uw_zenoh::Role::Client)
        .map_err(|e| PipelineError::Config(e.to_string()))?;
    Ok(Some(Box::new(uw_zenoh::LivePublisher::new(
        session,
        zenoh.domain_id,
        match zenoh.type_hash {
            crate::config::TypeHashStyle::Rihs01 => uw_zenoh::TypeHash::Rihs01,
            crate::config::TypeHashStyle::Humble => uw_zenoh::TypeHash::Humble,
        },
    ))))
}

/// The live publisher `[zenoh]` asks for: refused when it publishes, this build has no Zenoh.
#[cfg(not(feature = "zenoh"))]
pub fn live_publisher(zenoh: &ZenohConfig) -> Result<Option<LiveSink>, PipelineError> {
    if zenoh.publish {
        return Err(PipelineError::Config(format!(
            "[zenoh] publish: {NO_ZENOH}"
        )));
    }
    Ok(None)
}
