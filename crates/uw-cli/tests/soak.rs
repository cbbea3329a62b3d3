//! `uwnav-eval soak` as a user runs it, in miniature: rows streamed as each interval ends.

use std::process::Command;

type TestResult = Result<(), Box<dyn std::error::Error>>;

#[test]
fn soak_streams_a_row_per_interval_and_summarises_them() -> TestResult {
    let out = std::env::temp_dir().join(format!("uwnav-eval-soak-{}", std::process::id()));
    let run = Command::new(env!("CARGO_BIN_EXE_uwnav-eval"))
        .args([
            "soak",
            "--duration",
            "3",
            "--row-s",
            "1",
            "--preset",
            "calm",
            "--out",
        ])
        .arg(&out)
        .output()?;
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let camera_hz = uw_sim::SimConfig::preset(uw_sim::Preset::Calm, 1).camera_rate_hz;
    let per_row = camera_hz.round() as u64;
    let streamed: Vec<serde_json::Value> = std::fs::read_to_string(out.join("soak-minutes.jsonl"))?
        .lines()
        .map(serde_json::from_str)
        .collect::<Result<_, _>>()?;
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("soak.json"))?)?;
    let frames = summary["frames"].as_u64().ok_or("frames")?;
    // Every full interval was streamed, numbered from 1, and the summary holds the same rows
    // (plus a partial last one, if any), each with the stages' figures that only the finished
    // mission's frame records give.
    assert_eq!(streamed.len() as u64, frames / per_row, "{streamed:?}");
    for (k, row) in streamed.iter().enumerate() {
        assert_eq!(row["minute"].as_u64(), Some(k as u64 + 1));
        assert_eq!(row["frames"].as_u64(), Some(per_row));
        assert!(row["frame_ms_p50"].as_f64().is_some_and(|ms| ms > 0.0));
        let summarised = &summary["minutes"][k];
        for (key, value) in row.as_object().ok_or("a row is an object")? {
            assert_eq!(&summarised[key], value, "{key} of minute {}", k + 1);
        }
        for stage in ["track_ms_p99", "map_ms_p99", "plan_ms_p99", "track_ms_max"] {
            assert!(
                summarised[stage].as_f64().is_some_and(|ms| ms >= 0.0),
                "{stage}"
            );
        }
        assert!(
            summarised["frames_tracked"]
                .as_u64()
                .is_some_and(|n| n <= per_row),
            "frames_tracked of minute {}",
            k + 1
        );
    }
    let refused = Command::new(env!("CARGO_BIN_EXE_uwnav-eval"))
        .args(["soak", "--duration", "3", "--row-s", "0", "--out"])
        .arg(&out)
        .output()?;
    assert!(!refused.status.success());
    assert!(String::from_utf8_lossy(&refused.stderr).contains("--row-s 0"));
    std::fs::remove_dir_all(&out)?;
    Ok(())
}
