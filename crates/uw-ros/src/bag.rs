//! MCAP bags with ROS 2 messages: the `ros2` profile, `ros2msg` schemas, `cdr` payloads.
//!
//! [`BagWriter`] writes zstd-compressed chunks with message indexes and, on
//! [`BagWriter::finish`], the summary (statistics, chunk and channel indexes) that lets
//! `ros2 bag info` and Foxglove seek. [`BagWriter::flush`] ends the chunk in progress and
//! hands it to the operating system: a writer killed after it leaves a file whose chunks up to
//! that point every streaming reader reads; what it loses is the chunk in progress and the
//! summary (readers then scan the file instead of seeking).

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::{Path, PathBuf};

use crate::{RosError, RosMessage, TopicSink, cdr, schema};

/// Chunks are ended at this size (before compression) or at each [`BagWriter::flush`].
const CHUNK_BYTES: u64 = 1 << 20;

/// Writes ROS 2 messages to an MCAP file; topics get their channel the first time they are
/// written to.
#[allow(
    missing_debug_implementations,
    reason = "mcap::Writer is not Debug; the topics are listed by BagWriter::topics"
)]
pub struct BagWriter<W: Write + Seek = BufWriter<File>> {
    writer: mcap::Writer<W>,
    /// Topic to (channel id, message type, messages written).
    channels: BTreeMap<String, (u16, &'static str, u32)>,
    schemas: BTreeMap<&'static str, u16>,
}

impl BagWriter {
    /// Creates (or replaces) the bag file at `path`.
    pub fn create(path: &Path) -> Result<Self, RosError> {
        let file = File::create(path).map_err(|source| RosError::Io {
            path: path.into(),
            source,
        })?;
        Self::new(BufWriter::new(file))
    }
}

impl<W: Write + Seek> BagWriter<W> {
    /// A bag written to `w`.
    pub fn new(w: W) -> Result<Self, RosError> {
        let writer = mcap::WriteOptions::new()
            .profile("ros2")
            .library(concat!("uw-ros ", env!("CARGO_PKG_VERSION")))
            .compression(Some(mcap::Compression::Zstd))
            .chunk_size(Some(CHUNK_BYTES))
            .create(w)?;
        Ok(Self {
            writer,
            channels: BTreeMap::new(),
            schemas: BTreeMap::new(),
        })
    }

    /// Writes `message` on `topic` at `log_time_ns` (nanoseconds; the stamp it was logged
    /// at, which readers order by). A topic keeps the type it was first written with.
    pub fn write<M: RosMessage>(
        &mut self,
        topic: &str,
        log_time_ns: u64,
        message: &M,
    ) -> Result<(), RosError> {
        self.write_cdr(topic, M::NAME, log_time_ns, &cdr::encode(message)?)
    }

    /// Writes an encoded `payload` of `type_name` (one of [`schema`]'s types) on `topic`.
    pub fn write_cdr(
        &mut self,
        topic: &str,
        type_name: &'static str,
        log_time_ns: u64,
        payload: &[u8],
    ) -> Result<(), RosError> {
        let (channel_id, sequence) = match self.channels.get_mut(topic) {
            Some((id, known, count)) => {
                if *known != type_name {
                    return Err(RosError::Content {
                        topic: topic.into(),
                        reason: format!("carries {known}, not {type_name}"),
                    });
                }
                *count += 1;
                (*id, *count)
            }
            None => {
                let schema_id = match self.schemas.get(type_name) {
                    Some(id) => *id,
                    None => {
                        let text = schema::schema_text(type_name)?;
                        let id = self
                            .writer
                            .add_schema(type_name, "ros2msg", text.as_bytes())?;
                        self.schemas.insert(type_name, id);
                        id
                    }
                };
                let id = self
                    .writer
                    .add_channel(schema_id, topic, "cdr", &BTreeMap::new())?;
                self.channels.insert(topic.into(), (id, type_name, 1));
                (id, 1)
            }
        };
        self.writer.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id,
                sequence,
                log_time: log_time_ns,
                publish_time: log_time_ns,
            },
            payload,
        )?;
        Ok(())
    }

    /// Ends the chunk in progress and flushes it to the file (see the module docs).
    pub fn flush(&mut self) -> Result<(), RosError> {
        Ok(self.writer.flush()?)
    }

    /// Topics written so far with their type and message count.
    pub fn topics(&self) -> Vec<(String, &'static str, u32)> {
        self.channels
            .iter()
            .map(|(topic, (_, type_name, count))| (topic.clone(), *type_name, *count))
            .collect()
    }

    /// Writes the summary and the footer: the bag is complete.
    pub fn finish(mut self) -> Result<(), RosError> {
        self.writer.finish()?;
        Ok(())
    }
}

impl<W: Write + Seek> TopicSink for BagWriter<W> {
    fn send(
        &mut self,
        topic: &str,
        type_name: &'static str,
        log_time_ns: u64,
        payload: &[u8],
    ) -> Result<(), RosError> {
        self.write_cdr(topic, type_name, log_time_ns, payload)
    }

    fn flush(&mut self) -> Result<(), RosError> {
        BagWriter::flush(self)
    }
}

/// One message of a bag, as stored.
#[derive(Debug, Clone, PartialEq)]
pub struct BagMessage {
    /// Its topic.
    pub topic: String,
    /// Its schema's name (`sensor_msgs/msg/Imu`), empty without a schema.
    pub type_name: String,
    /// The channel's message encoding (`cdr` for ROS 2).
    pub encoding: String,
    /// When it was logged, nanoseconds.
    pub log_time_ns: u64,
    /// The payload.
    pub data: Vec<u8>,
}

impl BagMessage {
    /// The payload as `M`, refused when the channel carries another type or encoding.
    pub fn decode<M: RosMessage>(&self) -> Result<M, RosError> {
        if self.type_name != M::NAME || self.encoding != "cdr" {
            return Err(RosError::Content {
                topic: self.topic.clone(),
                reason: format!(
                    "carries {} ({}), not {} (cdr)",
                    self.type_name,
                    self.encoding,
                    M::NAME
                ),
            });
        }
        cdr::decode(&self.data).map_err(|e| RosError::Content {
            topic: self.topic.clone(),
            reason: e.to_string(),
        })
    }
}

/// A bag read whole into memory, its messages gone through in file order.
#[derive(Debug)]
pub struct BagReader {
    path: PathBuf,
    bytes: Vec<u8>,
}

/// What reading a bag to its end gave: the messages, and why it stopped short, if it did.
#[derive(Debug, Default)]
pub struct BagContents {
    /// Every message read, in file order.
    pub messages: Vec<BagMessage>,
    /// A truncated or corrupt record after the last message read: the bag was cut short
    /// (a killed recorder) or damaged.
    pub truncated: Option<String>,
}

impl BagReader {
    /// Reads the file at `path`.
    pub fn open(path: &Path) -> Result<Self, RosError> {
        let bytes = std::fs::read(path).map_err(|source| RosError::Io {
            path: path.into(),
            source,
        })?;
        Ok(Self {
            path: path.into(),
            bytes,
        })
    }

    /// Every message whose topic `keep` accepts; a bad start is an error, a bad end is
    /// [`BagContents::truncated`] (everything before it is kept).
    pub fn read(&self, keep: impl Fn(&str) -> bool) -> Result<BagContents, RosError> {
        let not_mcap = |why: String| RosError::Content {
            topic: self.path.display().to_string(),
            reason: format!("not an MCAP file: {why}"),
        };
        if !self.bytes.starts_with(mcap::MAGIC) {
            return Err(not_mcap(format!(
                "it starts with {:02x?}, not the MCAP magic",
                &self.bytes[..self.bytes.len().min(8)]
            )));
        }
        let whole = crate::bag_check::check(&self.bytes).map_err(|e| RosError::Content {
            topic: self.path.display().to_string(),
            reason: format!("refused before reading: {e}"),
        })?;
        let stream =
            mcap::MessageStream::new(&self.bytes[..whole]).map_err(|e| not_mcap(e.to_string()))?;
        let mut contents = BagContents::default();
        for message in stream {
            match message {
                Ok(m) if keep(&m.channel.topic) => contents.messages.push(BagMessage {
                    topic: m.channel.topic.clone(),
                    type_name: m
                        .channel
                        .schema
                        .as_ref()
                        .map(|s| s.name.clone())
                        .unwrap_or_default(),
                    encoding: m.channel.message_encoding.clone(),
                    log_time_ns: m.log_time,
                    data: m.data.into_owned(),
                }),
                Ok(_) => {}
                Err(e) => {
                    contents.truncated = Some(format!(
                        "{}: reading stopped after {} messages: {e}",
                        self.path.display(),
                        contents.messages.len()
                    ));
                    break;
                }
            }
        }
        Ok(contents)
    }
}

#[cfg(test)]
mod tests {
    use std::io::Cursor;

    use super::*;
    use crate::msg::{Float64, Header, PoseStamped, Time};

    fn pose(sec: i32) -> PoseStamped {
        PoseStamped {
            header: Header {
                stamp: Time { sec, nanosec: 0 },
                frame_id: "map".into(),
            },
            ..PoseStamped::default()
        }
    }

    #[test]
    fn messages_come_back_in_order_with_their_types() -> Result<(), RosError> {
        let mut bag = BagWriter::new(Cursor::new(Vec::new()))?;
        for i in 0..5 {
            bag.write("/pose", i as u64 * 1_000_000_000, &pose(i))?;
            bag.write(
                "/depth",
                i as u64 * 1_000_000_000 + 1,
                &Float64 { data: f64::from(i) },
            )?;
        }
        assert_eq!(
            bag.topics()[1],
            ("/pose".to_string(), "geometry_msgs/msg/PoseStamped", 5)
        );
        // A topic keeps its type.
        assert!(bag.write("/pose", 9, &Float64 { data: 0.0 }).is_err());
        bag.writer.finish()?;
        let bytes = bag.writer.into_inner().into_inner();
        let reader = BagReader {
            path: "test.mcap".into(),
            bytes,
        };
        let contents = reader.read(|t| t == "/pose")?;
        assert!(contents.truncated.is_none());
        let poses: Vec<PoseStamped> = contents
            .messages
            .iter()
            .map(BagMessage::decode)
            .collect::<Result<_, _>>()?;
        assert_eq!(poses, (0..5).map(pose).collect::<Vec<_>>());
        assert!(contents.messages[0].decode::<Float64>().is_err());
        Ok(())
    }

    #[test]
    fn a_cut_bag_keeps_its_flushed_chunks() -> Result<(), RosError> {
        let mut bag = BagWriter::new(Cursor::new(Vec::new()))?;
        for i in 0..3 {
            bag.write("/pose", i as u64, &pose(i))?;
        }
        bag.flush()?;
        for i in 3..6 {
            bag.write("/pose", i as u64, &pose(i))?;
        }
        // Killed here: the second chunk is half written, no summary.
        let mut bytes = bag.writer.into_inner().into_inner();
        let flushed = bytes.len();
        bytes.extend_from_slice(&[0x06, 0x40, 0x00]);
        let reader = BagReader {
            path: "cut.mcap".into(),
            bytes,
        };
        let contents = reader.read(|_| true)?;
        assert_eq!(contents.messages.len(), 3, "{flushed} bytes flushed");
        let why = contents.truncated.unwrap_or_default();
        assert!(
            why.contains("cut.mcap: reading stopped after 3 messages"),
            "{why}"
        );
        Ok(())
    }
}
