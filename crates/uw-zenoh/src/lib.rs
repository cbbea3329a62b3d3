#![doc = include_str!("../README.md")]
//!
//! # Design notes
//!
//! - [`session`]: a Zenoh configuration file as Zenoh documents it, or a loopback-only default.
//! - [`wire`]: the service's payloads, ROS 2 messages in CDR (uw-ros), frames PNG (lossless)
//!   or JPEG on the wire.
//! - [`detector`]: [`RemoteDetector`], a `uw_core::Detector` by query, and [`serve_detector`],
//!   the service loop. Blocking calls (Zenoh's `Wait`), so no async runtime reaches the
//!   pipeline; Zenoh runs its own.
//! - [`publish`]: [`LivePublisher`], a `uw_ros::TopicSink` that publishes each topic on the key
//!   expression rmw_zenoh uses for it.
//!
//! Dependencies: `zenoh` (Eclipse Zenoh, the transport of ROS 2's rmw_zenoh; TCP and TLS links
//! and user/password authentication only), `zenoh-ext` (Zenoh's own serialisation, which
//! rmw_zenoh's attachment uses), `uw-ros` (the messages and CDR), `serde_json` (the info
//! reply), `thiserror`.

pub mod detector;
pub mod publish;
pub mod session;
pub mod wire;

pub use detector::{RemoteDetector, ServiceCounts, detector_info, serve_detector};
pub use publish::{LivePublisher, TypeHash};
pub use session::Role;
pub use wire::PixelCodec;

/// Errors of this crate, each naming the file, key expression or payload concerned.
#[derive(Debug, thiserror::Error)]
pub enum ZenohError {
    /// A Zenoh configuration that Zenoh refused.
    #[error("zenoh configuration {path}: {reason}")]
    Config {
        /// The file (or the default setting) concerned.
        path: std::path::PathBuf,
        /// What Zenoh said.
        reason: String,
    },
    /// A session that could not be opened.
    #[error("zenoh session with {config}: {reason}")]
    Open {
        /// Which configuration.
        config: String,
        /// What Zenoh said.
        reason: String,
    },
    /// A queryable or publisher that could not be declared.
    #[error("zenoh: cannot declare {key}: {reason}")]
    Declare {
        /// The key expression.
        key: String,
        /// What Zenoh said.
        reason: String,
    },
    /// No answer from a service: it is down, the link dropped, or it is too slow.
    #[error("detector unreachable on {key}: {reason}")]
    Unreachable {
        /// The key expression asked.
        key: String,
        /// Why.
        reason: String,
    },
    /// The service answered with an error.
    #[error("the service on {key} refused the frame: {reason}")]
    Refused {
        /// The key expression asked.
        key: String,
        /// The service's reason.
        reason: String,
    },
    /// A payload that does not decode (or a value that cannot be encoded).
    #[error("{what} on the wire: {reason}")]
    Wire {
        /// Which payload.
        what: &'static str,
        /// Why.
        reason: String,
    },
}
