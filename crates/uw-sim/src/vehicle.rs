//! The vehicle: a lawn-mower survey flown with the paper's drag dynamics in a current.

use nalgebra::{Point3, UnitQuaternion, Vector3};
use uw_core::Timestamp;

use crate::sensors::GroundTruthState;
use crate::{SimConfig, World};

pub const MASS_KG: f64 = 50.0;
pub const DV: f64 = 0.5;
pub const DC: f64 = 0.3;
const MAX_THRUST_N: f64 = 25.0;
const GRAVITY: Vector3<f64> = Vector3::new(0.0, 0.0, -9.81);

/// Drag on the velocity relative to the water: `Dv x|x| + Dc |x| x`.
pub fn drag(relative_mps: &Vector3<f64>) -> Vector3<f64> {
    relative_mps * ((DV + DC) * relative_mps.norm())
}

/// The current at a place and time: mean plus two slow gust waves.
pub fn current(config: &SimConfig, p: &Point3<f64>, t: f64) -> Vector3<f64> {
    let c = &config.current;
    let w = std::f64::consts::TAU / c.gust_period_s;
    let gust = Vector3::new(
        (w * t + 0.15 * p.y).sin(),
        (0.7 * w * t + 0.11 * p.x + 1.3).sin(),
        0.2 * (1.3 * w * t).sin(),
    ) * c.gust_mps;
    Vector3::from(c.mean_mps) + gust
}

/// The configured waypoints, else lanes along x, stepping in y, at the survey altitude; then back to the start so that the
/// run revisits it (loop closure), repeated until the duration is used.
pub fn survey_waypoints(config: &SimConfig, world: &World) -> Vec<Point3<f64>> {
    if let Some(list) = &config.waypoints {
        return list.iter().map(|w| Point3::new(w[0], w[1], w[2])).collect();
    }
    let z = world.mean_seabed_z_m + config.altitude_m;
    let [ax, ay] = config.area_m;
    let (x0, x1) = (1.0, ax - 1.0);
    let mut points = Vec::new();
    let lanes = ((ay - 2.0) / config.lane_spacing_m).floor() as usize + 1;
    for lane in 0..lanes {
        let y = 1.0 + lane as f64 * config.lane_spacing_m;
        let (a, b) = if lane % 2 == 0 { (x0, x1) } else { (x1, x0) };
        points.push(Point3::new(a, y, z));
        points.push(Point3::new(b, y, z));
    }
    points.push(Point3::new(x0, 1.0, z));
    points
}

fn wrap(a: f64) -> f64 {
    (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
}

/// Integrates the mission at the IMU rate: acceleration and body rates constant over each step,
/// positions and orientation advanced exactly for that (see the crate docs).
pub fn fly(config: &SimConfig, world: &World) -> Vec<GroundTruthState> {
    let dt = 1.0 / config.imu_rate_hz;
    let steps = (config.duration_s * config.imu_rate_hz).round() as usize + 1;
    let waypoints = survey_waypoints(config, world);
    let mut target = 1usize;
    let mut p = waypoints[0];
    let mut v = Vector3::zeros();
    let first_leg = waypoints[1] - waypoints[0];
    let mut q = UnitQuaternion::from_euler_angles(0.0, 0.0, first_leg.y.atan2(first_leg.x));
    let mut out = Vec::with_capacity(steps);
    for k in 0..steps {
        let t = k as f64 * dt;
        // Guidance: head for the current waypoint, switch within 0.5 m; slow down near it.
        let mut to_target = waypoints[target] - p;
        if to_target.norm() < 0.5 {
            target = (target + 1) % waypoints.len();
            to_target = waypoints[target] - p;
        }
        let speed = config.cruise_speed_mps.min(0.4 * to_target.norm() + 0.1);
        let v_desired = to_target.normalize() * speed;
        let c = current(config, &p, t);
        // Velocity loop with drag feed-forward, saturated thrust.
        let mut thrust_world = (v_desired - v) * (MASS_KG * 0.8) + drag(&(v_desired - c));
        if thrust_world.norm() > MAX_THRUST_N {
            thrust_world *= MAX_THRUST_N / thrust_world.norm();
        }
        let a = (thrust_world - drag(&(v - c))) / MASS_KG;
        // Attitude: yaw towards the horizontal travel direction, gentle roll/pitch sway.
        let (roll, pitch, yaw) = q.euler_angles();
        let yaw_desired = if v_desired.xy().norm() > 1e-6 {
            v_desired.y.atan2(v_desired.x)
        } else {
            yaw
        };
        let roll_desired = 0.03 * (0.5 * t).sin();
        let pitch_desired = 0.02 * (0.3 * t + 1.0).sin();
        let omega_body = Vector3::new(
            (2.0 * (roll_desired - roll)).clamp(-0.2, 0.2),
            (2.0 * (pitch_desired - pitch)).clamp(-0.2, 0.2),
            (1.0 * wrap(yaw_desired - yaw)).clamp(-0.25, 0.25),
        );
        let thrust_body = q.inverse() * thrust_world;
        out.push(GroundTruthState {
            stamp: Timestamp::from_nanos((t * 1e9).round() as i64),
            world_from_body: nalgebra::Isometry3::from_parts(
                nalgebra::Translation3::from(p.coords),
                q,
            ),
            velocity_world_mps: v,
            accel_world_mps2: a,
            angular_velocity_body_radps: omega_body,
            specific_force_body_mps2: q.inverse() * (a - GRAVITY),
            thrust_body_n: thrust_body,
            current_world_mps: c,
            gyro_bias_radps: Vector3::zeros(),
            accel_bias_mps2: Vector3::zeros(),
        });
        p += v * dt + a * (0.5 * dt * dt);
        v += a * dt;
        q *= UnitQuaternion::from_scaled_axis(omega_body * dt);
    }
    out
}
