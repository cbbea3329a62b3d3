use std::fmt;
use std::ops::Sub;

use serde::{Deserialize, Serialize};

use crate::CoreError;

/// A point in time in seconds, on the clock of the data source (sensor or simulator).
///
/// Always finite: construct it with [`Timestamp::new`], which rejects NaN and infinity, so that
/// ordering by timestamp (which every stage relies on) is total.
#[derive(Debug, Clone, Copy, PartialEq, PartialOrd, Serialize, Deserialize)]
#[serde(try_from = "f64", into = "f64")]
pub struct Timestamp(f64);

impl Timestamp {
    /// A timestamp of `seconds`; NaN and infinities are rejected.
    pub fn new(seconds: f64) -> Result<Self, CoreError> {
        if seconds.is_finite() {
            Ok(Self(seconds))
        } else {
            Err(CoreError::NonFinite {
                what: "timestamp",
                value: seconds,
            })
        }
    }

    /// From integer nanoseconds, as EuRoC and ROS store them.
    pub fn from_nanos(nanos: i64) -> Self {
        // i64 nanoseconds always fit a finite f64.
        Self(nanos as f64 / 1e9)
    }

    /// Seconds since the clock's origin.
    pub fn as_secs(self) -> f64 {
        self.0
    }

    /// Total order, well defined because the value is finite.
    pub fn total_cmp(&self, other: &Self) -> std::cmp::Ordering {
        self.0.total_cmp(&other.0)
    }
}

impl TryFrom<f64> for Timestamp {
    type Error = CoreError;
    fn try_from(seconds: f64) -> Result<Self, CoreError> {
        Self::new(seconds)
    }
}

impl From<Timestamp> for f64 {
    fn from(t: Timestamp) -> f64 {
        t.0
    }
}

impl Sub for Timestamp {
    /// The difference in seconds.
    type Output = f64;
    fn sub(self, rhs: Self) -> f64 {
        self.0 - rhs.0
    }
}

impl fmt::Display for Timestamp {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:.9} s", self.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rejects_non_finite() {
        assert!(Timestamp::new(f64::NAN).is_err());
        assert!(Timestamp::new(f64::INFINITY).is_err());
        let err = serde_json::from_str::<Timestamp>("1e999").map(|t| t.as_secs());
        assert!(err.is_err(), "{err:?}");
    }

    #[test]
    fn nanos_and_difference() -> Result<(), CoreError> {
        let a = Timestamp::from_nanos(1_403_715_524_907_143_168);
        let b = Timestamp::new(a.as_secs() + 0.5)?;
        assert!((b - a - 0.5).abs() < 1e-6);
        assert!(a < b);
        Ok(())
    }

    #[test]
    fn serde_round_trip() -> Result<(), serde_json::Error> {
        let t = Timestamp::from_nanos(123_456_789);
        let json = serde_json::to_string(&t)?;
        assert_eq!(json, "0.123456789");
        assert_eq!(serde_json::from_str::<Timestamp>(&json)?, t);
        Ok(())
    }
}
