//! PaperEkf against FilterPy's ExtendedKalmanFilter on one fixed sequence. The reference values
//! were made once by `fixtures/filterpy/make_paper_ekf.py` (FilterPy 1.4.5), which states how.

use nalgebra::{Matrix6, Vector3, Vector6};
use uw_ekf::{PaperEkf, PaperEkfConfig};

#[test]
fn paper_ekf_agrees_with_filterpy_to_1e9() -> Result<(), Box<dyn std::error::Error>> {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../fixtures/filterpy/paper_ekf.json"
    );
    let fixture: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(path)?)?;
    let num = |v: &serde_json::Value| v.as_f64().ok_or("not a number");
    let vec6 = |v: &serde_json::Value| -> Result<Vector6<f64>, Box<dyn std::error::Error>> {
        let a = v.as_array().ok_or("not an array")?;
        Ok(Vector6::from_iterator(
            a.iter().map(|x| x.as_f64().unwrap_or(f64::NAN)),
        ))
    };
    let mut ekf = PaperEkf::new(PaperEkfConfig {
        initial_covariance_diag: [1e-2, 1e-2, 1e-2, 1e-3, 1e-3, 1e-3],
        ..PaperEkfConfig::default()
    })?;
    ekf.x = vec6(&fixture["x0"])?;
    let dt = num(&fixture["dt"])?;
    let mut worst = 0.0f64;
    for (k, step) in fixture["steps"]
        .as_array()
        .ok_or("no steps")?
        .iter()
        .enumerate()
    {
        let thrust = step["thrust"].as_array().ok_or("thrust")?;
        ekf.set_thrust(Vector3::new(
            num(&thrust[0])?,
            num(&thrust[1])?,
            num(&thrust[2])?,
        ));
        ekf.predict(dt);
        let nis = ekf.update_pose(&vec6(&step["z"])?)?;
        let x_ref = vec6(&step["x"])?;
        let rows = step["P"].as_array().ok_or("P")?;
        let p_ref = Matrix6::from_fn(|r, c| rows[r][c].as_f64().unwrap_or(f64::NAN));
        let dx = (ekf.x - x_ref).abs().max();
        let dp = (ekf.p - p_ref).abs().max();
        let dn = (nis - num(&step["nis"])?).abs() / nis.max(1.0);
        worst = worst.max(dx).max(dp).max(dn);
        assert!(
            dx <= 1e-9 && dp <= 1e-9 && dn <= 1e-9,
            "step {k}: |dx| {dx:e}, |dP| {dp:e}, NIS {dn:e}"
        );
        assert!((ekf.q_scale - num(&step["q_scale"])?).abs() <= 1e-9 * ekf.q_scale);
    }
    eprintln!("worst difference to FilterPy over 200 steps: {worst:e}");
    Ok(())
}
