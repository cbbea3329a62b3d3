use std::fmt::Write as _;
use std::path::Path;

use rayon::prelude::*;
use serde_json::json;
use uw_core::Measurement;

use crate::{SimError, Simulation};

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> SimError + '_ {
    move |source| SimError::Io {
        path: path.to_path_buf(),
        source,
    }
}

fn write(path: &Path, text: &str) -> Result<(), SimError> {
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent).map_err(io(parent))?;
    }
    std::fs::write(path, text).map_err(io(path))
}

fn ns(t: uw_core::Timestamp) -> i64 {
    (t.as_secs() * 1e9).round() as i64
}

/// Writes the run in the layout the crate docs describe; frames are rendered in parallel.
pub fn write_sequence(sim: &Simulation, dir: &Path) -> Result<(), SimError> {
    let mav = dir.join("mav0");
    let (mut imu, mut depth, mut dvl, mut thrust, mut pose) = (
        String::from(
            "#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]\n",
        ),
        String::from("#timestamp [ns],depth [m],sigma [m]\n"),
        String::from(
            "#timestamp [ns],v_x [m s^-1],v_y [m s^-1],v_z [m s^-1],sigma [m s^-1],bottom_lock\n",
        ),
        String::from("#timestamp [ns],f_x [N],f_y [N],f_z [N]\n"),
        String::from("#timestamp [ns],p_x [m],p_y [m],p_z [m],q_w,q_x,q_y,q_z\n"),
    );
    // Writing to a String cannot fail.
    for m in sim.measurements() {
        match m {
            Measurement::Imu(s) => {
                let (w, a) = (s.angular_velocity_radps, s.linear_acceleration_mps2);
                let _ = writeln!(
                    imu,
                    "{},{},{},{},{},{},{}",
                    ns(s.stamp),
                    w.x,
                    w.y,
                    w.z,
                    a.x,
                    a.y,
                    a.z
                );
            }
            Measurement::Depth(s) => {
                let _ = writeln!(depth, "{},{},{}", ns(s.stamp), s.depth_m, s.sigma_m);
            }
            Measurement::Dvl(s) => {
                let v = s.velocity_in_body_mps;
                let _ = writeln!(
                    dvl,
                    "{},{},{},{},{},{}",
                    ns(s.stamp),
                    v.x,
                    v.y,
                    v.z,
                    s.sigma_mps,
                    u8::from(s.bottom_lock)
                );
            }
            Measurement::Thrust(s) => {
                let f = s.force_in_body_n;
                let _ = writeln!(thrust, "{},{},{},{}", ns(s.stamp), f.x, f.y, f.z);
            }
            Measurement::VisualPose(s) => {
                let (p, q) = (
                    s.world_from_body.translation.vector,
                    s.world_from_body.rotation,
                );
                let _ = writeln!(
                    pose,
                    "{},{},{},{},{},{},{},{}",
                    ns(s.stamp),
                    p.x,
                    p.y,
                    p.z,
                    q.w,
                    q.i,
                    q.j,
                    q.k
                );
            }
        }
    }
    let mut gt = String::from(
        "#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], q_RS_z [], v_RS_R_x [m s^-1], v_RS_R_y [m s^-1], v_RS_R_z [m s^-1], b_w_RS_S_x [rad s^-1], b_w_RS_S_y [rad s^-1], b_w_RS_S_z [rad s^-1], b_a_RS_S_x [m s^-2], b_a_RS_S_y [m s^-2], b_a_RS_S_z [m s^-2]\n",
    );
    for s in sim.ground_truth() {
        let (p, q, v, bg, ba) = (
            s.world_from_body.translation.vector,
            s.world_from_body.rotation,
            s.velocity_world_mps,
            s.gyro_bias_radps,
            s.accel_bias_mps2,
        );
        let _ = writeln!(
            gt,
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            ns(s.stamp),
            p.x,
            p.y,
            p.z,
            q.w,
            q.i,
            q.j,
            q.k,
            v.x,
            v.y,
            v.z,
            bg.x,
            bg.y,
            bg.z,
            ba.x,
            ba.y,
            ba.z
        );
    }
    write(&mav.join("imu0/data.csv"), &imu)?;
    write(&mav.join("depth0/data.csv"), &depth)?;
    write(&mav.join("dvl0/data.csv"), &dvl)?;
    write(&mav.join("thrust0/data.csv"), &thrust)?;
    write(&mav.join("pose0/data.csv"), &pose)?;
    write(&mav.join("state_groundtruth_estimate0/data.csv"), &gt)?;
    let stereo = sim.config.stereo_baseline_m.is_some();
    for camera in if stereo {
        &["cam0", "cam1"][..]
    } else {
        &["cam0"][..]
    } {
        let cam = mav.join(camera).join("data");
        std::fs::create_dir_all(&cam).map_err(io(&cam))?;
        let mut cam_csv = String::from("#timestamp [ns],filename\n");
        for i in 0..sim.frame_count() {
            if let Some(t) = sim.frame_stamp(i) {
                let _ = writeln!(cam_csv, "{},{}.png", ns(t), ns(t));
            }
        }
        write(&mav.join(camera).join("data.csv"), &cam_csv)?;
        (0..sim.frame_count())
            .into_par_iter()
            .try_for_each(|i| -> Result<(), SimError> {
                let frame = if *camera == "cam1" {
                    sim.render_right(i)?
                } else {
                    sim.render(i)?
                };
                let path = cam.join(format!("{}.png", ns(frame.image.stamp)));
                image::save_buffer(
                    &path,
                    &frame.image.data,
                    frame.image.width_px,
                    frame.image.height_px,
                    image::ExtendedColorType::Rgb8,
                )
                .map_err(|e| SimError::Write {
                    path: path.clone(),
                    reason: e.to_string(),
                })
            })?;
    }
    let objects =
        serde_json::to_string_pretty(&sim.world.objects).map_err(|e| SimError::Write {
            path: dir.join("objects.json"),
            reason: e.to_string(),
        })?;
    write(&dir.join("objects.json"), &objects)?;
    let meta = json!({
        "config": sim.config,
        "intrinsics": sim.intrinsics(),
        "body_from_camera": sim.body_from_camera(),
        "frames": sim.frame_count(),
        "stereo_baseline_m": sim.config.stereo_baseline_m,
    });
    write(
        &dir.join("sim.json"),
        &serde_json::to_string_pretty(&meta).unwrap_or_default(),
    )?;
    Ok(())
}
