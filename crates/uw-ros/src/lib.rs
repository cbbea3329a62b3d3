#![doc = include_str!("../README.md")]
//!
//! # Design notes
//!
//! - [`msg`]: the messages, plain serde structs in `.msg` field order; [`schema`] builds the
//!   `ros2msg` schema text a bag stores with each channel; [`cdr`] the payloads.
//! - [`bag`]: an MCAP writer that adds channels as topics first appear and ends a chunk when
//!   asked (so a killed writer leaves every finished chunk readable), and a reader that goes
//!   through a bag in file order and stops with a typed error at a truncated record, after
//!   [`bag_check`] has refused any length field that reaches past its record.
//! - [`convert`]: uwnav's types to and from the messages, with the frame conventions.
//! - [`type_hash`]: REP-2011 type hashes (`RIHS01_...`), as Jazzy's discovery and rmw_zenoh's
//!   key expressions carry them.
//!
//! Dependencies: `mcap` (Foxglove's MCAP library; zstd chunks only, no lz4, to keep one
//! native compressor), `cdr-encoding` (RustDDS's serde CDR) with `byteorder` for its byte
//! order parameter, `serde_bytes` (byte arrays as one block, not element by element),
//! `serde-big-array` (the 36-element covariance arrays), `image` (JPEG and PNG for
//! `CompressedImage`), `sha2` (the type hashes), `serde_json` (the type description they hash, string quoting),
//! `zstd` (the bounds check decompresses chunks, streaming), `nalgebra`,
//! `thiserror`.

pub mod bag;
pub mod bag_check;
pub mod cdr;
pub mod convert;
pub mod msg;
pub mod schema;
pub mod type_hash;

pub use bag::{BagMessage, BagReader, BagWriter};
pub use msg::RosMessage;

/// Where encoded messages go, topic by topic: a bag ([`BagWriter`]), a live transport
/// (uw-zenoh's publisher), or several. Object-safe, so one recorder feeds any mix; the payload
/// is CDR as [`cdr::encode`] writes it, `type_name` one of [`schema`]'s types.
pub trait TopicSink {
    /// Sends `payload` of `type_name` on `topic`, stamped `log_time_ns`.
    fn send(
        &mut self,
        topic: &str,
        type_name: &'static str,
        log_time_ns: u64,
        payload: &[u8],
    ) -> Result<(), RosError>;
    /// Hands what is buffered on (a bag ends its chunk); called about once a second.
    fn flush(&mut self) -> Result<(), RosError>;
}

/// Errors of this crate, each naming the message type, topic or file concerned.
#[derive(Debug, thiserror::Error)]
pub enum RosError {
    /// A payload that does not decode as its type (or a message that cannot be encoded).
    #[error("{type_name}: {reason}")]
    Cdr {
        /// The message type.
        type_name: &'static str,
        /// What went wrong.
        reason: String,
    },
    /// A schema names a type this crate has no definition of.
    #[error("no definition of the message type {0}")]
    UnknownType(String),
    /// The MCAP library refused a record.
    #[error("MCAP: {0}")]
    Mcap(#[from] mcap::McapError),
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: std::path::PathBuf,
        /// What the system said.
        source: std::io::Error,
    },
    /// A message whose content cannot be used (an unsupported image encoding, a non-finite
    /// value, a negative stamp).
    #[error("{topic}: {reason}")]
    Content {
        /// Topic or message type.
        topic: String,
        /// Why.
        reason: String,
    },
}
