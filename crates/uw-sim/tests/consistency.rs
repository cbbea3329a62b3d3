//! Ground truth against the sensors and the renderer.

use nalgebra::{UnitQuaternion, Vector3};
use uw_core::Measurement;
use uw_sim::{NoiseConfig, Preset, SimConfig, Simulation};

type TestResult = Result<(), Box<dyn std::error::Error>>;

fn short(preset: Preset, seed: u64, noise: NoiseConfig) -> Result<Simulation, uw_sim::SimError> {
    let mut config = SimConfig::preset(preset, seed);
    config.duration_s = 12.0;
    config.noise = noise;
    Simulation::new(config)
}

#[test]
fn same_seed_same_bytes_different_seed_different_world() -> TestResult {
    let a = short(Preset::Current, 7, NoiseConfig::typical())?;
    let b = short(Preset::Current, 7, NoiseConfig::typical())?;
    let c = short(Preset::Current, 8, NoiseConfig::typical())?;
    assert_eq!(
        serde_json::to_string(a.measurements())?,
        serde_json::to_string(b.measurements())?
    );
    assert_eq!(
        serde_json::to_string(&a.world.objects)?,
        serde_json::to_string(&b.world.objects)?
    );
    assert_eq!(a.render(5)?.image.data, b.render(5)?.image.data);
    assert_ne!(
        serde_json::to_string(&a.world.objects)?,
        serde_json::to_string(&c.world.objects)?
    );
    assert_ne!(a.render(5)?.image.data, c.render(5)?.image.data);
    assert_ne!(
        serde_json::to_string(a.measurements())?,
        serde_json::to_string(c.measurements())?
    );
    Ok(())
}

#[test]
fn noise_free_imu_integrates_to_ground_truth() -> TestResult {
    let sim = short(Preset::Current, 3, NoiseConfig::none())?;
    let gt = sim.ground_truth();
    let dt = 1.0 / sim.config.imu_rate_hz;
    let g = Vector3::new(0.0, 0.0, -9.81);
    let (mut p, mut v, mut q) = (
        gt[0].world_from_body.translation.vector,
        gt[0].velocity_world_mps,
        gt[0].world_from_body.rotation,
    );
    let imu: Vec<_> = sim
        .measurements()
        .iter()
        .filter_map(|m| {
            if let Measurement::Imu(s) = m {
                Some(*s)
            } else {
                None
            }
        })
        .collect();
    let steps = (10.0 / dt) as usize;
    for s in &imu[..steps] {
        let a = q * s.linear_acceleration_mps2 + g;
        p += v * dt + a * (0.5 * dt * dt);
        v += a * dt;
        q *= UnitQuaternion::from_scaled_axis(s.angular_velocity_radps * dt);
    }
    let truth = &gt[steps];
    let position_error = (p - truth.world_from_body.translation.vector).norm();
    let travelled: f64 = gt[..=steps]
        .windows(2)
        .map(|w| {
            (w[1].world_from_body.translation.vector - w[0].world_from_body.translation.vector)
                .norm()
        })
        .sum();
    eprintln!(
        "after 10 s ({travelled:.2} m): position error {position_error:.2e} m, angle error {:.2e} rad",
        q.angle_to(&truth.world_from_body.rotation)
    );
    assert!(travelled > 3.0, "the vehicle should move: {travelled} m");
    assert!(position_error < 1e-3, "{position_error} m");
    assert!(q.angle_to(&truth.world_from_body.rotation) < 1e-6);
    Ok(())
}

#[test]
fn noise_free_dvl_and_depth_match_the_body_motion() -> TestResult {
    let sim = short(Preset::Current, 4, NoiseConfig::none())?;
    let gt = sim.ground_truth();
    let at = |t: f64| {
        gt.iter().min_by(|a, b| {
            (a.stamp.as_secs() - t)
                .abs()
                .total_cmp(&(b.stamp.as_secs() - t).abs())
        })
    };
    let (mut dvl, mut depth) = (0, 0);
    for m in sim.measurements() {
        match m {
            Measurement::Dvl(s) => {
                let truth = at(s.stamp.as_secs()).ok_or("no ground truth")?;
                let expected = truth.world_from_body.rotation.inverse() * truth.velocity_world_mps;
                assert!(s.bottom_lock);
                assert!((s.velocity_in_body_mps - expected).norm() < 1e-12);
                dvl += 1;
            }
            Measurement::Depth(s) => {
                let truth = at(s.stamp.as_secs()).ok_or("no ground truth")?;
                assert!((s.depth_m + truth.world_from_body.translation.vector.z).abs() < 1e-12);
                depth += 1;
            }
            _ => {}
        }
    }
    assert!(
        dvl >= 50 && depth >= 100,
        "{dvl} DVL, {depth} depth samples"
    );
    Ok(())
}

#[test]
fn projected_object_centres_land_on_their_pixels() -> TestResult {
    let mut checked = 0;
    for seed in 1..4 {
        let mut config = SimConfig::preset(Preset::Calm, seed);
        config.duration_s = 60.0;
        config.debris = 30;
        let sim = Simulation::new(config)?;
        let k = *sim.intrinsics();
        for frame in (0..sim.frame_count()).step_by(30) {
            let rendered = sim.render(frame)?;
            let gt = sim.frame_ground_truth(frame).ok_or("no ground truth")?;
            let camera_from_world = (gt.world_from_body * sim.body_from_camera()).inverse();
            for object in &sim.world.objects {
                let centre = camera_from_world * object.center_at(gt.stamp.as_secs());
                let Some(px) = k.project(&centre) else {
                    continue;
                };
                if !k.contains(&px) || centre.coords.norm() > 15.0 {
                    continue;
                }
                let i = px.y as usize * k.width_px as usize + px.x as usize;
                let (id, range) = (rendered.object_ids[i], f64::from(rendered.range_m[i]));
                // Either the object is there, or something nearer hides its centre.
                assert!(
                    id == object.id || range < centre.coords.norm(),
                    "frame {frame}: object {} ({:?}) projects to {px} but the pixel shows {id} at {range} m",
                    object.id,
                    object.kind
                );
                checked += usize::from(id == object.id);
            }
        }
    }
    assert!(checked >= 10, "only {checked} objects seen");
    Ok(())
}

#[test]
fn stereo_pair_has_the_disparity_of_its_baseline() -> TestResult {
    let mut config = SimConfig::preset(Preset::Calm, 2);
    config.duration_s = 5.0;
    config.stereo_baseline_m = Some(0.12);
    let sim = Simulation::new(config)?;
    let (left, right) = (sim.render(10)?, sim.render_right(10)?);
    assert_eq!(right.image.camera, "cam1");
    let k = sim.intrinsics();
    // Every seabed pixel of the left image at range r re-appears fx * b / z pixels to the left
    // in the right image: compare ranges along a row.
    let w = k.width_px as usize;
    let row = k.height_px as usize * 3 / 4;
    let mut matched = 0;
    for col in 100..540 {
        let i = row * w + col;
        let z = f64::from(left.range_m[i])
            / (1.0
                + ((col as f64 + 0.5 - k.cx) / k.fx).powi(2)
                + ((row as f64 + 0.5 - k.cy) / k.fy).powi(2))
            .sqrt();
        let shifted = col as f64 - k.fx * 0.12 / z;
        let j = row * w + shifted.round() as usize;
        let zr = f64::from(right.range_m[j])
            / (1.0
                + ((shifted.round() + 0.5 - k.cx) / k.fx).powi(2)
                + ((row as f64 + 0.5 - k.cy) / k.fy).powi(2))
            .sqrt();
        if (z - zr).abs() < 0.05 {
            matched += 1;
        }
    }
    assert!(
        matched > 400,
        "{matched} of 440 pixels consistent with the baseline"
    );
    Ok(())
}

/// The `q`-quantile of `values` (sorted in place).
fn quantile(values: &mut [f64], q: f64) -> f64 {
    values.sort_by(f64::total_cmp);
    // Casts: an index into the slice.
    values[((values.len() - 1) as f64 * q).round() as usize]
}

#[test]
fn a_pixels_true_point_lands_on_its_pixel_in_this_frame_and_near_it_in_the_next() -> TestResult {
    let sim = short(Preset::Calm, 4, NoiseConfig::none())?;
    let k = *sim.intrinsics();
    let (a, b) = (sim.render(20)?, sim.render(23)?);
    let (mut off_seabed_m, mut between_views_m) = (Vec::new(), Vec::new());
    for row in (10..k.height_px - 10).step_by(13) {
        for col in (10..k.width_px - 10).step_by(17) {
            let pixel = (col as f32, row as f32);
            let i = (row * k.width_px + col) as usize;
            // Seabed only: objects may move between the two frames.
            let Some(point) = a.point_at(&k, pixel).filter(|_| a.object_ids[i] == 0) else {
                continue;
            };
            let back = a
                .pixel_of(&k, &point)
                .ok_or("a frame's own point is hidden")?;
            assert!(
                (back.0 - f64::from(pixel.0)).hypot(back.1 - f64::from(pixel.1)) < 1e-3,
                "{pixel:?} comes back at {back:?}"
            );
            off_seabed_m.push((point.z - sim.world.seabed_z(point.x, point.y)).abs());
            // Seen again three frames later: the other frame's pixel shows nearly that point.
            if let Some(seen) = b.pixel_of(&k, &point) {
                let again = b
                    .point_at(&k, (seen.0 as f32, seen.1 as f32))
                    .ok_or("open water where the point projects")?;
                between_views_m.push((again - point).norm());
            }
        }
    }
    assert!(
        off_seabed_m.len() > 500 && between_views_m.len() > 300,
        "{} points checked, {} seen again",
        off_seabed_m.len(),
        between_views_m.len()
    );
    // The renderer's seabed is the height field's after three fixed-point steps: close, not
    // exact where ripples and rocks are steep (measured: median 0.8 mm, 95 % within 3.3 cm,
    // the worst 35 cm; two views 1.9 mm apart at the median; `docs/results.md`, issue #26).
    let (median, p95) = (
        quantile(&mut off_seabed_m, 0.5),
        quantile(&mut off_seabed_m, 0.95),
    );
    let views = quantile(&mut between_views_m, 0.5);
    eprintln!(
        "off the seabed: median {median:.4} m, p95 {p95:.4} m; between views: median {views:.4} m"
    );
    assert!(
        median < 0.06 && p95 < 0.3 && views < 0.03,
        "{median} {p95} {views}"
    );
    Ok(())
}

#[test]
fn waypoint_missions_are_flown() -> TestResult {
    let mut config = SimConfig::preset(Preset::Calm, 2);
    config.duration_s = 40.0;
    config.waypoints = Some(vec![[2.0, 2.0, -9.5], [8.0, 2.0, -9.5], [8.0, 6.0, -9.5]]);
    let sim = Simulation::new(config)?;
    let closest = sim
        .ground_truth()
        .iter()
        .map(|s| (s.world_from_body.translation.vector - Vector3::new(8.0, 2.0, -9.5)).norm())
        .fold(f64::INFINITY, f64::min);
    assert!(
        closest < 0.6,
        "never came within {closest} m of the second waypoint"
    );
    let mut bad = SimConfig::preset(Preset::Calm, 2);
    bad.waypoints = Some(vec![[0.0, 0.0, f64::NAN], [1.0, 1.0, 1.0]]);
    assert!(Simulation::new(bad).is_err());
    Ok(())
}

#[test]
fn debris_wears_real_trash_icra19_crops() -> TestResult {
    let Some(root) = uw_core::data::shared_dataset("trash_ICRA19")? else {
        return Ok(());
    };
    let mut config = SimConfig::preset(Preset::Calm, 5);
    config.duration_s = 5.0;
    config.debris_texture_root = Some(root);
    let sim = Simulation::new(config)?;
    assert_eq!(
        sim.world.crops.len(),
        sim.config.debris,
        "one crop per debris object"
    );
    let textured = sim
        .world
        .objects
        .iter()
        .filter(|o| o.texture.is_some())
        .count();
    assert_eq!(
        textured,
        sim.world
            .objects
            .iter()
            .filter(|o| o.kind == uw_sim::ObjectKind::Debris)
            .count()
    );
    Ok(())
}

#[test]
fn every_sensor_can_drop_out() -> TestResult {
    let mut noise = NoiseConfig::typical();
    noise.imu_dropout_probability = 0.1;
    noise.camera_dropout_probability = 0.2;
    noise.dropout_probability = 0.3;
    let sim = short(Preset::Calm, 9, noise)?;
    let count =
        |f: fn(&Measurement) -> bool| sim.measurements().iter().filter(|m| f(m)).count() as f64;
    let steps = sim.ground_truth().len() as f64;
    let imu = count(|m| matches!(m, Measurement::Imu(_))) / steps;
    let thrust = count(|m| matches!(m, Measurement::Thrust(_))) / (steps / 40.0);
    let depth = count(|m| matches!(m, Measurement::Depth(_))) / (steps / 20.0);
    let frames = sim.frame_count() as f64 / (steps / 20.0);
    eprintln!("kept: IMU {imu:.3}, thrust {thrust:.3}, depth {depth:.3}, frames {frames:.3}");
    assert!((imu - 0.9).abs() < 0.02 && (frames - 0.8).abs() < 0.1);
    assert!((thrust - 0.7).abs() < 0.15 && (depth - 0.7).abs() < 0.1);
    Ok(())
}
