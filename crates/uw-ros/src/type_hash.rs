//! ROS 2 type hashes (REP-2011, `RIHS01_<sha256>`): what Jazzy and later put in a topic's
//! discovery data and rmw_zenoh in its key expressions, so a subscriber matches only a
//! publisher of the same type description.
//!
//! The hash is SHA-256 over the JSON of the type description: the type's fields (name, type id,
//! array capacity, string bound, nested type name), then every type it refers to, sorted by
//! name; constants and default values are not part of it, and an empty message gets the dummy
//! field `structure_needs_at_least_one_member`. The JSON is written as Python's `json.dumps`
//! writes it (`", "` and `": "` separators), which is the form the hash is defined on.

use sha2::{Digest, Sha256};

use crate::RosError;
use crate::schema::{DEFINITIONS, full_name};

/// REP-2011's `FieldType` ids of the primitive types.
const PRIMITIVE_IDS: &[(&str, u8)] = &[
    ("int8", 2),
    ("uint8", 3),
    ("int16", 4),
    ("uint16", 5),
    ("int32", 6),
    ("uint32", 7),
    ("int64", 8),
    ("uint64", 9),
    ("float32", 10),
    ("float64", 11),
    ("float128", 12),
    ("char", 13),
    ("bool", 15),
    ("byte", 16),
    ("string", 17),
];
/// A nested message type.
const NESTED_ID: u8 = 1;
/// A bounded string (`string<=N`).
const BOUNDED_STRING_ID: u8 = 21;
/// Added to the element's id: a fixed array, a bounded sequence, a sequence.
const ARRAY_OFFSET: u8 = 48;
const BOUNDED_SEQUENCE_OFFSET: u8 = 96;
const SEQUENCE_OFFSET: u8 = 144;

/// One field of a type description.
struct Field {
    name: String,
    type_id: u8,
    capacity: u64,
    string_capacity: u64,
    nested_type_name: String,
}

fn unknown(type_name: &str, reason: String) -> RosError {
    RosError::Content {
        topic: type_name.into(),
        reason,
    }
}

fn definition_of(name: &str) -> Result<&'static str, RosError> {
    DEFINITIONS
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, d)| *d)
        .ok_or_else(|| RosError::UnknownType(name.to_string()))
}

/// The fields of `name`'s definition (constants left out).
fn fields(name: &str) -> Result<Vec<Field>, RosError> {
    let mut fields = Vec::new();
    for line in definition_of(name)?.lines() {
        let mut words = line.split_whitespace();
        let (Some(field_type), Some(field_name)) = (words.next(), words.next()) else {
            continue;
        };
        if field_name.contains('=') || words.next().is_some_and(|w| w.starts_with('=')) {
            continue;
        }
        let (element, offset, capacity) = match field_type.split_once('[') {
            None => (field_type, 0, 0),
            Some((element, rest)) => {
                let bound = rest.trim_end_matches(']');
                match bound.strip_prefix("<=") {
                    Some(n) => (element, BOUNDED_SEQUENCE_OFFSET, parse(name, n)?),
                    None if bound.is_empty() => (element, SEQUENCE_OFFSET, 0),
                    None => (element, ARRAY_OFFSET, parse(name, bound)?),
                }
            }
        };
        let (type_id, string_capacity, nested_type_name) = if element.contains('/') {
            (NESTED_ID, 0, full_name(element))
        } else if let Some(n) = element.strip_prefix("string<=") {
            (BOUNDED_STRING_ID, parse(name, n)?, String::new())
        } else {
            let id = PRIMITIVE_IDS
                .iter()
                .find(|(p, _)| *p == element)
                .map(|(_, id)| *id)
                .ok_or_else(|| unknown(name, format!("field type {element:?} is not known")))?;
            (id, 0, String::new())
        };
        fields.push(Field {
            name: field_name.to_string(),
            type_id: type_id + offset,
            capacity,
            string_capacity,
            nested_type_name,
        });
    }
    if fields.is_empty() {
        fields.push(Field {
            name: "structure_needs_at_least_one_member".into(),
            type_id: 3,
            capacity: 0,
            string_capacity: 0,
            nested_type_name: String::new(),
        });
    }
    Ok(fields)
}

fn parse(name: &str, n: &str) -> Result<u64, RosError> {
    n.parse()
        .map_err(|_| unknown(name, format!("bound {n:?} is not a number")))
}

/// `{"type_name": ..., "fields": [...]}` as `json.dumps` writes it.
fn description_json(name: &str, fields: &[Field]) -> Result<String, RosError> {
    let quote = |s: &str| serde_json::to_string(s).map_err(|e| unknown(name, e.to_string()));
    let fields = fields
        .iter()
        .map(|f| {
            Ok(format!(
                "{{\"name\": {}, \"type\": {{\"type_id\": {}, \"capacity\": {}, \
                 \"string_capacity\": {}, \"nested_type_name\": {}}}}}",
                quote(&f.name)?,
                f.type_id,
                f.capacity,
                f.string_capacity,
                quote(&f.nested_type_name)?
            ))
        })
        .collect::<Result<Vec<_>, RosError>>()?;
    Ok(format!(
        "{{\"type_name\": {}, \"fields\": [{}]}}",
        quote(name)?,
        fields.join(", ")
    ))
}

/// The `RIHS01_...` hash of `name` (`nav_msgs/msg/Odometry`), one of [`DEFINITIONS`].
pub fn type_hash(name: &str) -> Result<String, RosError> {
    // Every type reached from `name`, by name (so sorted, as the referenced list must be).
    let mut descriptions = std::collections::BTreeMap::new();
    let mut pending = vec![name.to_string()];
    while let Some(type_name) = pending.pop() {
        if descriptions.contains_key(&type_name) {
            continue;
        }
        let fields = fields(&type_name)?;
        pending.extend(
            fields
                .iter()
                .filter(|f| !f.nested_type_name.is_empty())
                .map(|f| f.nested_type_name.clone()),
        );
        let json = description_json(&type_name, &fields)?;
        descriptions.insert(type_name, json);
    }
    let own = descriptions
        .remove(name)
        .ok_or_else(|| RosError::UnknownType(name.to_string()))?;
    let all = format!(
        "{{\"type_description\": {own}, \"referenced_type_descriptions\": [{}]}}",
        descriptions.into_values().collect::<Vec<_>>().join(", ")
    );
    let digest = Sha256::digest(all.as_bytes());
    Ok(format!(
        "RIHS01_{}",
        digest
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect::<String>()
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// As rosbags 0.11.9's `hash_rihs01` computes it (interop/tests compares every type).
    #[test]
    fn the_odometry_hash_is_rosbags_one() -> Result<(), RosError> {
        assert_eq!(
            type_hash("nav_msgs/msg/Odometry")?,
            "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0"
        );
        Ok(())
    }

    #[test]
    fn every_type_has_a_hash() -> Result<(), RosError> {
        for (name, _) in DEFINITIONS {
            let hash = type_hash(name)?;
            assert_eq!(hash.len(), "RIHS01_".len() + 64, "{name}");
        }
        Ok(())
    }
}
