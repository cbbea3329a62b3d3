//! Conversions between nalgebra poses and OpenCV's matrices (ORB-SLAM3's Converter): the
//! camera matrix, Rodrigues vectors and the 3x4 projection matrix.

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use opencv::calib3d;
use opencv::core::{self, Mat};
use opencv::prelude::*;
use uw_core::CameraIntrinsics;

/// The 3x3 camera matrix `K`.
pub(crate) fn camera_matrix(k: &CameraIntrinsics) -> opencv::Result<Mat> {
    Mat::from_slice_2d(&[[k.fx, 0.0, k.cx], [0.0, k.fy, k.cy], [0.0, 0.0, 1.0]])
}

/// The pose of OpenCV's Rodrigues rotation vector and translation (`f64`, 3x1 or 1x3).
pub(crate) fn isometry_from_cv(rvec: &Mat, tvec: &Mat) -> opencv::Result<Isometry3<f64>> {
    let mut r = Mat::default();
    calib3d::rodrigues(rvec, &mut r, &mut core::no_array())?;
    let mut m = Matrix3::zeros();
    for i in 0..3 {
        for j in 0..3 {
            m[(i, j)] = *r.at_2d::<f64>(i as i32, j as i32)?;
        }
    }
    let t = Vector3::new(
        *tvec.at::<f64>(0)?,
        *tvec.at::<f64>(1)?,
        *tvec.at::<f64>(2)?,
    );
    let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m));
    Ok(Isometry3::from_parts(Translation3::from(t), rotation))
}

/// OpenCV's Rodrigues vector and 3x1 translation of a pose (the inverse of
/// [`isometry_from_cv`]).
pub(crate) fn cv_from_isometry(pose: &Isometry3<f64>) -> opencv::Result<(Mat, Mat)> {
    let r = pose.rotation.to_rotation_matrix();
    let m = r.matrix();
    let rm = Mat::from_slice_2d(&[
        [m[(0, 0)], m[(0, 1)], m[(0, 2)]],
        [m[(1, 0)], m[(1, 1)], m[(1, 2)]],
        [m[(2, 0)], m[(2, 1)], m[(2, 2)]],
    ])?;
    let mut rvec = Mat::default();
    calib3d::rodrigues(&rm, &mut rvec, &mut core::no_array())?;
    let t = pose.translation.vector;
    let tvec = Mat::from_slice(&[t.x, t.y, t.z])?
        .reshape(1, 3)?
        .try_clone()?;
    Ok((rvec, tvec))
}

/// The 3x4 projection matrix `K [R | t]` of `camera_from_map`.
pub(crate) fn projection_matrix(
    k: &CameraIntrinsics,
    camera_from_map: &Isometry3<f64>,
) -> opencv::Result<Mat> {
    let m = camera_from_map.to_homogeneous();
    let mut rows = [[0.0f64; 4]; 3];
    for (i, row) in rows.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            let (kr0, kr1, kr2) = match i {
                0 => (k.fx, 0.0, k.cx),
                1 => (0.0, k.fy, k.cy),
                _ => (0.0, 0.0, 1.0),
            };
            *v = kr0 * m[(0, j)] + kr1 * m[(1, j)] + kr2 * m[(2, j)];
        }
    }
    Mat::from_slice_2d(&rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rodrigues_round_trip_keeps_the_pose() -> opencv::Result<()> {
        let pose = Isometry3::new(Vector3::new(0.3, -1.2, 2.5), Vector3::new(0.1, -0.4, 0.25));
        let (rvec, tvec) = cv_from_isometry(&pose)?;
        let back = isometry_from_cv(&rvec, &tvec)?;
        assert!((back.translation.vector - pose.translation.vector).norm() < 1e-12);
        assert!(back.rotation.angle_to(&pose.rotation) < 1e-12);
        Ok(())
    }

    #[test]
    fn projection_matrix_projects_like_the_pinhole() -> opencv::Result<()> {
        let k = CameraIntrinsics::new(500.0, 480.0, 320.0, 240.0, 640, 480)
            .map_err(|e| opencv::Error::new(core::StsError, e.to_string()))?;
        let pose = Isometry3::new(Vector3::new(0.1, 0.2, 0.3), Vector3::new(0.05, 0.1, -0.02));
        let p = nalgebra::Point3::new(0.4, -0.3, 4.0);
        let m = projection_matrix(&k, &pose)?;
        let h = [p.x, p.y, p.z, 1.0];
        let mut row = [0.0; 3];
        for (i, r) in row.iter_mut().enumerate() {
            for (j, x) in h.iter().enumerate() {
                *r += *m.at_2d::<f64>(i as i32, j as i32)? * x;
            }
        }
        let expected = k.project(&(pose * p)).ok_or_else(|| {
            opencv::Error::new(core::StsError, "point behind the camera".to_string())
        })?;
        assert!((row[0] / row[2] - expected.x).abs() < 1e-9);
        assert!((row[1] / row[2] - expected.y).abs() < 1e-9);
        Ok(())
    }
}
