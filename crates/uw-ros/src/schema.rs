//! `ros2msg` schemas: a message's `.msg` text followed by every type it uses, each after a
//! line of 80 `=` and `MSG: package/Type`, the layout rosbag2 writes and the MCAP readers
//! (`mcap-ros2-support`, Foxglove, `rosbags`) parse.

use crate::RosError;
use crate::msg::*;

/// Every message type this crate knows: `(name, definition)`.
pub const DEFINITIONS: &[(&str, &str)] = &[
    definition::<Time>(),
    definition::<Header>(),
    definition::<Float64>(),
    definition::<Point>(),
    definition::<Vector3>(),
    definition::<Quaternion>(),
    definition::<Pose>(),
    definition::<PoseStamped>(),
    definition::<PoseWithCovariance>(),
    definition::<Twist>(),
    definition::<TwistWithCovariance>(),
    definition::<TwistWithCovarianceStamped>(),
    definition::<Wrench>(),
    definition::<WrenchStamped>(),
    definition::<Transform>(),
    definition::<TransformStamped>(),
    definition::<TfMessage>(),
    definition::<Odometry>(),
    definition::<Path>(),
    definition::<MapMetaData>(),
    definition::<OccupancyGrid>(),
    definition::<CompressedImage>(),
    definition::<Image>(),
    definition::<RegionOfInterest>(),
    definition::<CameraInfo>(),
    definition::<Imu>(),
    definition::<FluidPressure>(),
    definition::<PointField>(),
    definition::<PointCloud2>(),
    definition::<Point2D>(),
    definition::<Pose2D>(),
    definition::<BoundingBox2D>(),
    definition::<ObjectHypothesis>(),
    definition::<ObjectHypothesisWithPose>(),
    definition::<Detection2D>(),
    definition::<Detection2DArray>(),
];

const fn definition<M: RosMessage>() -> (&'static str, &'static str) {
    (M::NAME, M::DEFINITION)
}

const SEPARATOR: &str =
    "================================================================================";

/// `pkg/Type` as a field names it, to `pkg/msg/Type` as schemas are named.
pub(crate) fn full_name(field_type: &str) -> String {
    match field_type.split_once('/') {
        Some((package, name)) if !name.contains('/') => format!("{package}/msg/{name}"),
        _ => field_type.to_string(),
    }
}

/// The message types a definition's fields name (primitives and constants left out).
fn field_types(definition: &str) -> impl Iterator<Item = &str> {
    definition
        .lines()
        .filter_map(|line| line.split_whitespace().next())
        .map(|t| t.split('[').next().unwrap_or(t))
        .filter(|t| t.contains('/'))
}

/// The `ros2msg` schema of `name` (`nav_msgs/msg/Odometry`): its definition, then each type
/// it depends on, depth first, once.
pub fn schema_text(name: &str) -> Result<String, RosError> {
    let lookup = |name: &str| {
        DEFINITIONS
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(_, d)| *d)
            .ok_or_else(|| RosError::UnknownType(name.to_string()))
    };
    let mut text = lookup(name)?.to_string();
    let mut done = vec![name.to_string()];
    let mut pending: Vec<String> = field_types(lookup(name)?).map(full_name).collect();
    pending.reverse();
    while let Some(dependency) = pending.pop() {
        if done.contains(&dependency) {
            continue;
        }
        let definition = lookup(&dependency)?;
        let short = dependency.replace("/msg/", "/");
        text.push_str(&format!("{SEPARATOR}\nMSG: {short}\n{definition}"));
        let mut nested: Vec<String> = field_types(definition).map(full_name).collect();
        nested.reverse();
        pending.extend(nested);
        done.push(dependency);
    }
    Ok(text)
}

/// The schema of `M`.
pub fn schema_of<M: RosMessage>() -> Result<String, RosError> {
    schema_text(M::NAME)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_field_type_is_known() -> Result<(), RosError> {
        for (name, _) in DEFINITIONS {
            schema_text(name)?;
        }
        Ok(())
    }

    #[test]
    fn odometry_schema_lists_each_dependency_once() -> Result<(), RosError> {
        let text = schema_of::<Odometry>()?;
        assert!(text.starts_with("std_msgs/Header header\n"));
        for dependency in [
            "std_msgs/Header",
            "builtin_interfaces/Time",
            "geometry_msgs/PoseWithCovariance",
            "geometry_msgs/Pose",
            "geometry_msgs/Point",
            "geometry_msgs/Quaternion",
            "geometry_msgs/TwistWithCovariance",
            "geometry_msgs/Twist",
            "geometry_msgs/Vector3",
        ] {
            assert_eq!(
                text.matches(&format!("MSG: {dependency}\n")).count(),
                1,
                "{dependency}"
            );
        }
        Ok(())
    }

    #[test]
    fn an_unknown_type_is_named() {
        let e = schema_text("my_msgs/msg/Nothing");
        assert!(matches!(e, Err(RosError::UnknownType(n)) if n == "my_msgs/msg/Nothing"));
    }
}
