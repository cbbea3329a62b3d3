//! COCO mAP of a results file against a ground-truth file, with the packaged uw-detect built
//! without its ONNX/OpenCV features. Prints `{"map50": .., "map50_95": ..}`.

use std::path::PathBuf;

use uw_detect::{coco, metrics};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<PathBuf> = std::env::args_os().skip(1).map(PathBuf::from).collect();
    let [truth, results] = args.as_slice() else {
        return Err("usage: downstream-detect <ground_truth.json> <results.json>".into());
    };
    let truth = coco::read_ground_truth(truth)?;
    let predictions = coco::read_results(results, &truth)?;
    let report = metrics::coco(&truth.images, &predictions, truth.class_names.len());
    println!(
        "{{\"map50\": {}, \"map50_95\": {}}}",
        report.map50, report.map50_95
    );
    Ok(())
}
