//! The run's live state on Zenoh, laid out as rmw_zenoh lays out ROS 2 topics, so a ROS 2 node
//! on rmw_zenoh or any Zenoh client can subscribe.
//!
//! A topic `/uwnav/odometry` of type `nav_msgs/msg/Odometry` in ROS domain 0 is published on
//! `0/uwnav/odometry/nav_msgs::msg::dds_::Odometry_/<type hash>` with the CDR payload a ROS 2
//! publisher sends (the same bytes as the topic's messages in `run.mcap`) and rmw_zenoh's
//! attachment (sequence number, source time in ns, a 16-byte publisher id, in Zenoh's
//! serialisation). As rmw_zenoh does for ROS 2's graph (`ros2 topic list`, `ros2 node list`),
//! the publisher also holds a liveliness token for its node (`uwnav`) and one per topic
//! (`@ros2_lv/<domain>/<session id>/0/<entity>/MP/%/%/uwnav/<topic, / as %>/<type>/<hash>/<QoS>`,
//! the QoS that of ROS 2's default profile: reliable, volatile, keep last 10). The type hash is the REP-2011 hash of the type (ROS 2 Jazzy and later,
//! [`TypeHash::Rihs01`]), or `TypeHashNotSupported` for Humble's rmw_zenoh
//! ([`TypeHash::Humble`]); the definitions are Humble's, which Jazzy's of these types equal.

use std::collections::BTreeMap;
use std::time::{SystemTime, UNIX_EPOCH};

use uw_ros::{RosError, TopicSink};
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::Publisher;
use zenoh::{Session, Wait};

/// The last key level of a topic's key expression.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum TypeHash {
    /// The type's REP-2011 hash, `RIHS01_<sha256>`: ROS 2 Jazzy and later.
    #[default]
    Rihs01,
    /// `TypeHashNotSupported`: ROS 2 Humble's rmw_zenoh.
    Humble,
}

/// The node the published topics belong to in ROS 2's graph.
pub const NODE_NAME: &str = "uwnav";

/// ROS 2's default QoS profile (reliable, volatile, keep last 10, no deadline, lifespan or
/// lease) in rmw_zenoh's liveliness form, where an empty field is the default.
const DEFAULT_QOS: &str = "::,10:,:,:,,";

fn hash_text(type_name: &str, hash: TypeHash) -> Result<String, RosError> {
    Ok(match hash {
        TypeHash::Rihs01 => uw_ros::type_hash::type_hash(type_name)?,
        TypeHash::Humble => "TypeHashNotSupported".into(),
    })
}

/// The key expression of `topic` carrying `type_name` (`pkg/msg/Type`) in `domain_id`.
pub fn topic_key(
    domain_id: u32,
    topic: &str,
    type_name: &str,
    hash: TypeHash,
) -> Result<String, RosError> {
    Ok(format!(
        "{domain_id}/{}/{}/{}",
        topic.trim_matches('/'),
        dds_type_name(type_name),
        hash_text(type_name, hash)?
    ))
}

/// The liveliness key of a publisher of `topic` (entity `entity` of node [`NODE_NAME`] in the
/// session `session_id`), as rmw_zenoh announces one to ROS 2's graph.
pub fn publisher_token_key(
    domain_id: u32,
    session_id: &str,
    entity: u64,
    topic: &str,
    type_name: &str,
    hash: TypeHash,
) -> Result<String, RosError> {
    Ok(format!(
        "@ros2_lv/{domain_id}/{session_id}/0/{entity}/MP/%/%/{NODE_NAME}/{}/{}/{}/{DEFAULT_QOS}",
        topic.replace('/', "%"),
        dds_type_name(type_name),
        hash_text(type_name, hash)?
    ))
}

/// `nav_msgs/msg/Odometry` as DDS names it: `nav_msgs::msg::dds_::Odometry_`.
pub fn dds_type_name(type_name: &str) -> String {
    match type_name.rsplit_once('/') {
        Some((package, name)) => format!("{}::dds_::{name}_", package.replace('/', "::")),
        None => format!("{type_name}_"),
    }
}

/// Publishes what a recorder sends on each topic (a [`TopicSink`]).
pub struct LivePublisher {
    session: Session,
    domain_id: u32,
    hash: TypeHash,
    /// Topic to its publisher, the sequence number of its last message and its token.
    publishers: BTreeMap<String, (Publisher<'static>, i64, LivelinessToken)>,
    /// The node's own token, held while publishing.
    node_token: Option<LivelinessToken>,
    /// rmw_zenoh's GID: one per publishing process here, from the session's id.
    gid: [u8; 16],
}

impl std::fmt::Debug for LivePublisher {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LivePublisher")
            .field("domain_id", &self.domain_id)
            .field("topics", &self.publishers.keys().collect::<Vec<_>>())
            .field("node_token", &self.node_token.is_some())
            .finish_non_exhaustive()
    }
}

impl LivePublisher {
    /// Publishes on `session` in ROS domain `domain_id`; the node's liveliness token is declared
    /// now (a session that refuses it only costs the graph entry: the topics still go out).
    pub fn new(session: Session, domain_id: u32, hash: TypeHash) -> Self {
        let gid = session.zid().to_le_bytes();
        let node_key = format!(
            "@ros2_lv/{domain_id}/{}/0/0/NN/%/%/{NODE_NAME}",
            session.zid()
        );
        let node_token = session.liveliness().declare_token(node_key).wait().ok();
        Self {
            session,
            domain_id,
            hash,
            publishers: BTreeMap::new(),
            node_token,
            gid,
        }
    }

    /// Key expressions published on so far.
    pub fn keys(&self) -> Vec<String> {
        self.publishers
            .values()
            .map(|(p, _, _)| p.key_expr().to_string())
            .collect()
    }
}

fn ros_error(topic: &str, e: impl std::fmt::Display) -> RosError {
    RosError::Content {
        topic: topic.into(),
        reason: format!("zenoh: {e}"),
    }
}

impl TopicSink for LivePublisher {
    fn send(
        &mut self,
        topic: &str,
        type_name: &'static str,
        _log_time_ns: u64,
        payload: &[u8],
    ) -> Result<(), RosError> {
        if !self.publishers.contains_key(topic) {
            let key = topic_key(self.domain_id, topic, type_name, self.hash)?;
            let publisher = self
                .session
                .declare_publisher(key)
                .wait()
                .map_err(|e| ros_error(topic, e))?;
            let entity = self.publishers.len() as u64 + 1;
            let token_key = publisher_token_key(
                self.domain_id,
                &self.session.zid().to_string(),
                entity,
                topic,
                type_name,
                self.hash,
            )?;
            let token = self
                .session
                .liveliness()
                .declare_token(token_key)
                .wait()
                .map_err(|e| ros_error(topic, e))?;
            self.publishers
                .insert(topic.to_string(), (publisher, 0, token));
        }
        let Some((publisher, sequence, _)) = self.publishers.get_mut(topic) else {
            return Ok(());
        };
        *sequence += 1;
        // rmw_zenoh's source timestamp is the publisher's wall clock, not the data's stamp.
        let now_ns = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| i64::try_from(d.as_nanos()).unwrap_or(i64::MAX));
        let mut attachment = zenoh_ext::ZSerializer::new();
        attachment.serialize(*sequence);
        attachment.serialize(now_ns);
        attachment.serialize(self.gid);
        publisher
            .put(payload.to_vec())
            .attachment(attachment.finish())
            .wait()
            .map_err(|e| ros_error(topic, e))
    }

    fn flush(&mut self) -> Result<(), RosError> {
        // Zenoh sends each put as it comes; there is nothing held back to flush.
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tokens_are_laid_out_as_rmw_zenoh_does() -> Result<(), RosError> {
        assert_eq!(
            publisher_token_key(
                0,
                "ab12",
                3,
                "/uwnav/odometry",
                "nav_msgs/msg/Odometry",
                TypeHash::Humble
            )?,
            "@ros2_lv/0/ab12/0/3/MP/%/%/uwnav/%uwnav%odometry/nav_msgs::msg::dds_::Odometry_/\
             TypeHashNotSupported/::,10:,:,:,,"
        );
        Ok(())
    }

    #[test]
    fn keys_are_laid_out_as_rmw_zenoh_does() -> Result<(), RosError> {
        assert_eq!(
            topic_key(
                0,
                "/uwnav/odometry",
                "nav_msgs/msg/Odometry",
                TypeHash::Humble
            )?,
            "0/uwnav/odometry/nav_msgs::msg::dds_::Odometry_/TypeHashNotSupported"
        );
        assert_eq!(
            topic_key(7, "/tf", "tf2_msgs/msg/TFMessage", TypeHash::Rihs01)?,
            format!(
                "7/tf/tf2_msgs::msg::dds_::TFMessage_/{}",
                uw_ros::type_hash::type_hash("tf2_msgs/msg/TFMessage")?
            )
        );
        Ok(())
    }
}
