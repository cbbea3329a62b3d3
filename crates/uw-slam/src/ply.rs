//! The semantic map as an ASCII PLY point cloud: position, a colour per class (unlabelled
//! points grey) and the class id (-1 when unlabelled), readable by MeshLab, CloudCompare and
//! Open3D. The file is in the frame of the points given: a tracker's map frame
//! ([`SemanticMapPoint`]) or the world ([`SemanticWorldPoint`]).

use std::fmt::Write as _;
use std::path::Path;

use nalgebra::Point3;
use uw_core::{ClassId, SemanticMapPoint, SemanticWorldPoint};

use crate::SlamError;

/// Colours for classes 0 (plastic), 1 (bio), 2 (rov); other classes cycle through them.
const CLASS_RGB: [[u8; 3]; 3] = [[230, 60, 40], [40, 200, 80], [60, 110, 240]];
const UNLABELLED_RGB: [u8; 3] = [150, 150, 150];

/// A point with a class, in some frame: what a PLY row holds.
pub trait LabelledPoint {
    /// Where it is.
    fn position(&self) -> Point3<f64>;
    /// Its class, if known.
    fn class_id(&self) -> Option<ClassId>;
}

impl LabelledPoint for SemanticMapPoint {
    fn position(&self) -> Point3<f64> {
        self.point_in_map
    }
    fn class_id(&self) -> Option<ClassId> {
        self.class_id
    }
}

impl LabelledPoint for SemanticWorldPoint {
    fn position(&self) -> Point3<f64> {
        self.point_in_world
    }
    fn class_id(&self) -> Option<ClassId> {
        self.class_id
    }
}

/// An ASCII PLY with x, y, z, class (-1 unknown) and an RGB colour per class.
pub fn to_ply<P: LabelledPoint>(points: &[P]) -> String {
    let mut out = format!(
        "ply\nformat ascii 1.0\ncomment uwnav semantic map\nelement vertex {}\n\
         property float x\nproperty float y\nproperty float z\n\
         property uchar red\nproperty uchar green\nproperty uchar blue\n\
         property int class\nend_header\n",
        points.len()
    );
    for p in points {
        let (rgb, class) = match p.class_id() {
            Some(c) => (
                CLASS_RGB[usize::from(c.0) % CLASS_RGB.len()],
                i32::from(c.0),
            ),
            None => (UNLABELLED_RGB, -1),
        };
        let q = p.position();
        let _ = writeln!(
            out,
            "{} {} {} {} {} {} {class}",
            q.x, q.y, q.z, rgb[0], rgb[1], rgb[2]
        );
    }
    out
}

/// Writes [`to_ply`] of `points` to `path`.
pub fn write_ply<P: LabelledPoint>(path: &Path, points: &[P]) -> Result<(), SlamError> {
    std::fs::write(path, to_ply(points)).map_err(|source| SlamError::Io {
        path: path.to_path_buf(),
        source,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_counts_vertices_and_rows_carry_class_colours() {
        let points = [
            SemanticMapPoint {
                point_in_map: Point3::new(1.0, 2.0, 3.0),
                class_id: Some(ClassId::BIO),
                cleaning_priority: 0.0,
                observations: 3,
            },
            SemanticMapPoint {
                point_in_map: Point3::new(0.5, 0.0, -1.0),
                class_id: None,
                cleaning_priority: 0.0,
                observations: 2,
            },
        ];
        let text = to_ply(&points);
        assert!(text.contains("element vertex 2\n"));
        let rows: Vec<&str> = text
            .split("end_header\n")
            .nth(1)
            .unwrap_or("")
            .lines()
            .collect();
        assert_eq!(rows, ["1 2 3 40 200 80 1", "0.5 0 -1 150 150 150 -1"]);
    }
}
