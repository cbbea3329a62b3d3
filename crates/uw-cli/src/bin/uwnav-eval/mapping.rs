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
        clahe: false,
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

/// Table 4b's columns.
pub const MATCHING_HEADER: [&str; 12] = [
    "data",
    "gating",
    "CLAHE",
    "frames tracked",
    "APE [cm]",
    "to map per frame",
    "to map confirmed",
    "to map recall",
    "to frame per keyframe",
    "to frame confirmed",
    "to frame recall",
    "on bio objects",
];

fn on_off(value: &Value) -> String {
    if value.as_bool() == Some(true) {
        "on"
    } else {
        "off"
    }
    .into()
}

fn matching_row(label: &str, run: &Value) -> Vec<String> {
    let m = &run["matching_accuracy"];
    let per = |v: &Value| v.as_f64().map_or("-".into(), |v| format!("{v:.0}"));
    let (map, frame) = (&m["frame_to_map"], &m["frame_to_frame"]);
    let on_bio = map["on_bio"].as_u64().unwrap_or(0) + frame["on_bio"].as_u64().unwrap_or(0);
    vec![
        label.to_string(),
        on_off(&run["semantic_gating"]),
        on_off(&run["clahe"]),
        format!("{}/{}", run["tracked_frames"], run["frames"]),
        cm(&run["ape_rmse_m"]),
        per(&map["accepted_per_frame"]),
        share(&map["confirmed_share"]),
        share(&map["recall"]),
        per(&frame["accepted_per_frame"]),
        share(&frame["confirmed_share"]),
        share(&frame["recall"]),
        on_bio.to_string(),
    ]
}

/// Tables 4 and 4b: their data line, rows and runs.
pub struct MappingTables {
    pub data: String,
    /// The simulated runs' data only (Table 4b has no KITTI row: no depth truth).
    pub matching_data: String,
    pub mapping_rows: Vec<Vec<String>>,
    pub matching_rows: Vec<Vec<String>>,
    /// Every run (Table 4's results).
    pub json: Value,
    /// Each simulated run's matching figures (Table 4b's results).
    pub matching_json: Value,
}

/// Runs uw-slam on KITTI 07 (when the shared datasets are there) and on the calm and current
/// presets with its defaults (Table 4), then the simulated ones again with semantic gating
/// off, CLAHE on, and both (Table 4b: matching accuracy).
pub fn evaluate_runs(seed: u64, duration_s: f64, out: &Path) -> Result<MappingTables> {
    let mut mapping_rows = Vec::new();
    let mut matching_rows = Vec::new();
    let mut runs = Vec::new();
    let mut matching = Vec::new();
    let mut data = Vec::new();
    let mut matching_data = Vec::new();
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
        mapping_rows.extend(rows_of("KITTI 07", &r.json));
        data.push(r.data);
        runs.push(json!({ "label": "KITTI 07", "run": r.json }));
    }
    for (preset, name) in [(PresetArg::Calm, "calm"), (PresetArg::Current, "current")] {
        let label = format!("sim {name}, seed {seed}");
        for (no_gating, clahe) in [(false, false), (true, false), (false, true), (true, true)] {
            let arm = match (no_gating, clahe) {
                (false, false) => String::new(),
                _ => format!(
                    "{}{}",
                    if no_gating { "-no-gating" } else { "" },
                    if clahe { "-clahe" } else { "" }
                ),
            };
            let run_out = out.join(format!("{name}{arm}"));
            std::fs::create_dir_all(&run_out)?;
            let r = evaluate(
                &SlamArgs {
                    sim: Some(seed),
                    preset,
                    duration: duration_s,
                    no_gating,
                    clahe,
                    ..plain_args()
                },
                &run_out,
            )?;
            if arm.is_empty() {
                mapping_rows.extend(rows_of(&label, &r.json));
                matching_data.push(r.data.clone());
                data.push(r.data);
            }
            matching_rows.push(matching_row(&label, &r.json));
            matching.push(json!({
                "label": format!("{label}{arm}"),
                "semantic_gating": !no_gating,
                "clahe": clahe,
                "matching_accuracy": r.json["matching_accuracy"],
            }));
            runs.push(json!({ "label": format!("{label}{arm}"), "run": r.json }));
        }
    }
    Ok(MappingTables {
        data: data.join("; "),
        matching_data: matching_data.join("; "),
        mapping_rows,
        matching_rows,
        json: json!({ "runs": runs }),
        matching_json: json!({ "runs": matching }),
    })
}
