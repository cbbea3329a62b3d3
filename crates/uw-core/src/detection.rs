use serde::{Deserialize, Serialize};

use crate::CoreError;

/// A class index as the detector's model numbers it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct ClassId(pub u16);

impl ClassId {
    /// Trash-ICRA19 class 0: plastic debris, the thing to collect.
    pub const PLASTIC: ClassId = ClassId(0);
    /// Trash-ICRA19 class 1: biological matter (fish, plants); may move, must be avoided.
    pub const BIO: ClassId = ClassId(1);
    /// Trash-ICRA19 class 2: ROVs and man-made equipment; an obstacle, not debris.
    pub const ROV: ClassId = ClassId(2);
}

/// An axis-aligned box in pixel coordinates of the original image, `min` inclusive corner and
/// `max` exclusive corner, with `min <= max`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BoundingBox {
    /// Left edge, pixels.
    pub x_min: f32,
    /// Top edge, pixels.
    pub y_min: f32,
    /// Right edge, pixels (at least `x_min`).
    pub x_max: f32,
    /// Bottom edge, pixels (at least `y_min`).
    pub y_max: f32,
}

impl BoundingBox {
    /// Rejects non-finite or inverted corners.
    pub fn new(x_min: f32, y_min: f32, x_max: f32, y_max: f32) -> Result<Self, CoreError> {
        for v in [x_min, y_min, x_max, y_max] {
            if !v.is_finite() {
                return Err(CoreError::NonFinite {
                    what: "box corner",
                    value: f64::from(v),
                });
            }
        }
        if x_max < x_min || y_max < y_min {
            return Err(CoreError::OutOfRange {
                what: "box extent",
                value: f64::from((x_max - x_min).min(y_max - y_min)),
                expected: "max corner >= min corner",
            });
        }
        Ok(Self {
            x_min,
            y_min,
            x_max,
            y_max,
        })
    }

    /// `x_max - x_min`, pixels.
    pub fn width(&self) -> f32 {
        self.x_max - self.x_min
    }

    /// `y_max - y_min`, pixels.
    pub fn height(&self) -> f32 {
        self.y_max - self.y_min
    }

    /// Width times height, square pixels.
    pub fn area(&self) -> f32 {
        self.width() * self.height()
    }

    /// The centre `(x, y)`, pixels.
    pub fn center(&self) -> (f32, f32) {
        (
            0.5 * (self.x_min + self.x_max),
            0.5 * (self.y_min + self.y_max),
        )
    }

    /// Whether a pixel position falls inside the box.
    pub fn contains(&self, x: f32, y: f32) -> bool {
        x >= self.x_min && x < self.x_max && y >= self.y_min && y < self.y_max
    }

    /// Intersection over union; 0 when both boxes are empty.
    pub fn iou(&self, other: &BoundingBox) -> f32 {
        let w = (self.x_max.min(other.x_max) - self.x_min.max(other.x_min)).max(0.0);
        let h = (self.y_max.min(other.y_max) - self.y_min.max(other.y_min)).max(0.0);
        let inter = w * h;
        let union = self.area() + other.area() - inter;
        if union > 0.0 { inter / union } else { 0.0 }
    }

    /// The box clipped to an image of `width` x `height` pixels.
    pub fn clipped(&self, width: f32, height: f32) -> BoundingBox {
        BoundingBox {
            x_min: self.x_min.clamp(0.0, width),
            y_min: self.y_min.clamp(0.0, height),
            x_max: self.x_max.clamp(0.0, width),
            y_max: self.y_max.clamp(0.0, height),
        }
    }
}

/// One detected object in one image.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Detection {
    /// Where in the image, pixels of the frame passed to the detector.
    pub bbox: BoundingBox,
    /// What it is.
    pub class_id: ClassId,
    /// Confidence in [0, 1].
    pub score: f32,
    /// How much collecting this object is worth, in [0, 1], from the detector's per-class
    /// configuration (plastic 1.0, bio and rov 0.0 by default).
    pub cleaning_priority: f32,
}

#[cfg(test)]
mod tests {
    use proptest::prelude::*;

    use super::*;

    #[test]
    fn iou_of_known_boxes() -> Result<(), CoreError> {
        let a = BoundingBox::new(0.0, 0.0, 10.0, 10.0)?;
        let b = BoundingBox::new(5.0, 0.0, 15.0, 10.0)?;
        assert!((a.iou(&b) - 50.0 / 150.0).abs() < 1e-6);
        assert_eq!(a.iou(&a), 1.0);
        assert!(BoundingBox::new(1.0, 0.0, 0.0, 1.0).is_err());
        Ok(())
    }

    proptest! {
        #[test]
        fn iou_symmetric_and_bounded(
            a in prop::array::uniform4(0.0f32..100.0),
            b in prop::array::uniform4(0.0f32..100.0),
        ) {
            let ba = BoundingBox::new(a[0].min(a[2]), a[1].min(a[3]), a[0].max(a[2]), a[1].max(a[3]))
                .map_err(|e| TestCaseError::fail(e.to_string()))?;
            let bb = BoundingBox::new(b[0].min(b[2]), b[1].min(b[3]), b[0].max(b[2]), b[1].max(b[3]))
                .map_err(|e| TestCaseError::fail(e.to_string()))?;
            let (x, y) = (ba.iou(&bb), bb.iou(&ba));
            prop_assert!((x - y).abs() < 1e-6);
            prop_assert!((0.0..=1.0 + 1e-6).contains(&x));
        }
    }

    #[test]
    fn serde_round_trip() -> Result<(), Box<dyn std::error::Error>> {
        let d = Detection {
            bbox: BoundingBox::new(1.0, 2.0, 30.5, 40.25)?,
            class_id: ClassId::PLASTIC,
            score: 0.75,
            cleaning_priority: 1.0,
        };
        let back: Detection = serde_json::from_str(&serde_json::to_string(&d)?)?;
        assert_eq!(back, d);
        Ok(())
    }
}
