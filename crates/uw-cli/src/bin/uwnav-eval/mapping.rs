//! The report's mapping table (the paper's mapping accuracy, section 5.2): uw-slam alone on
//! KITTI 07 (tracking and APE: KITTI has no surface truth) and on simulated missions, where the
//! final map, put in the world by the keyframes' Sim(3) alignment, is scored against the true
//! seabed and objects (`uw_sim::World::mapping_accuracy`: each point's least distance to the
//! nearest true surface, grouped by that surface's kind).

use std::path::Path;

use anyhow::Result;
use serde_json::{Value, json};

use crate::PresetArg;
use crate::slam::{SlamArgs, evaluate};

/// The table's columns.
pub const HEADER: [&str; 10] = [
    "data",
    "surface",
    "frames tracked",
    "APE [cm]",
    "map points",
    "RMSE [cm]",
    "median [cm]",
    "p90 [cm]",
    "within 5 cm",
    "within 10 cm",
];

/// Everything off and unset: the defaults a plain `eval slam` run has.
fn plain_args() -> SlamArgs {
    SlamArgs {
        kitti: None,
        euroc: None,
        sim: None,
        area: None,
        fish: None,
        stereo: None,
        no_loop_closure: false,
        config: None,
        vocabulary: None,
        preset: PresetArg::Calm,
        duration: 60.0,
        no_gating: false,
        no_gravity: false,
        limit: None,
    }
}

fn cm(value: &Value) -> String {
    value
        .as_f64()
        .map_or("-".into(), |v| format!("{:.1}", 100.0 * v))
}

fn share(value: &Value) -> String {
    value
        .as_f64()
        .map_or("-".into(), |v| format!("{:.0} %", 100.0 * v))
}

/// The rows of one run: one for a run without surface truth, else one per surface kind (all
/// points first).
fn rows_of(label: &str, run: &Value) -> Vec<Vec<String>> {
    let row = |surface: &str, points: String| {
        vec![
            label.to_string(),
            surface.to_string(),
            format!("{}/{}", run["tracked_frames"], run["frames"]),
            cm(&run["ape_rmse_m"]),
            points,
        ]
    };
    let Some(kinds) = run["mapping_accuracy"].as_array() else {
        let mut only = row("-", run["map_points"].to_string());
        only.extend(std::iter::repeat_n("-".to_string(), 5));
        return vec![only];
    };
    kinds
        .iter()
        .map(|k| {
            let mut r = row(k["kind"].as_str().unwrap_or("all"), k["points"].to_string());
            r.extend([
                cm(&k["rmse_m"]),
                cm(&k["median_m"]),
                cm(&k["p90_m"]),
                share(&k["within_5cm"]),
                share(&k["within_10cm"]),
            ]);
            r
        })
        .collect()
}

/// Runs uw-slam on KITTI 07 (when the shared datasets are there) and on the calm and current
/// presets; returns the data line, the rows and the runs' JSON.
pub fn evaluate_runs(
    seed: u64,
    duration_s: f64,
    out: &Path,
) -> Result<(String, Vec<Vec<String>>, Value)> {
    let mut rows = Vec::new();
    let mut runs = Vec::new();
    let mut data = Vec::new();
    if let Some(kitti) =
        uw_core::data::shared_dataset("kitti_odometry_07").map_err(anyhow::Error::msg)?
    {
        let run_out = out.join("kitti07");
        std::fs::create_dir_all(&run_out)?;
        let r = evaluate(
            &SlamArgs {
                kitti: Some(kitti),
                ..plain_args()
            },
            &run_out,
        )?;
        rows.extend(rows_of("KITTI 07", &r.json));
        data.push(r.data);
        runs.push(json!({ "label": "KITTI 07", "run": r.json }));
    }
    for (preset, name) in [(PresetArg::Calm, "calm"), (PresetArg::Current, "current")] {
        let run_out = out.join(name);
        std::fs::create_dir_all(&run_out)?;
        let r = evaluate(
            &SlamArgs {
                sim: Some(seed),
                preset,
                duration: duration_s,
                ..plain_args()
            },
            &run_out,
        )?;
        let label = format!("sim {name}, seed {seed}");
        rows.extend(rows_of(&label, &r.json));
        data.push(r.data);
        runs.push(json!({ "label": label, "run": r.json }));
    }
    Ok((data.join("; "), rows, json!({ "runs": runs })))
}
