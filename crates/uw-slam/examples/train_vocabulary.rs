//! Trains the committed ORB vocabulary (`vocabulary/uw-orb-k10-l4.bin`) from images the crate
//! may ship under its own licence: rendered uw-sim frames of all three presets (seeds 101-103,
//! not used by the tests) and, when given, every frame of a sequence in the KITTI layout whose
//! licence allows it (the committed vocabulary: the SUBVO pool frames, MIT; see
//! `vocabulary/PROVENANCE.md`). Never KITTI itself: its CC BY-NC-SA 3.0 would bind the crate.
//!
//! `cargo run -p uw-slam --release --example train_vocabulary -- [--frames <dir>] [--levels L]
//! [--out <file>]`

use std::path::PathBuf;

use opencv::core::{Mat, Scalar};
use opencv::prelude::*;
use uw_sim::{Preset, SimConfig, Simulation};
use uw_slam::features::{Descriptor, Extractor, FeatureConfig, grey_image};
use uw_slam::kitti::KittiSequence;
use uw_slam::vocabulary::Vocabulary;

fn descriptors(
    extractor: &mut Extractor,
    frame: &uw_core::ImageFrame,
) -> Result<Vec<Descriptor>, Box<dyn std::error::Error>> {
    let grey = grey_image(frame)?;
    let mask = Mat::new_rows_cols_with_default(
        grey.rows(),
        grey.cols(),
        opencv::core::CV_8UC1,
        Scalar::all(255.0),
    )?;
    Ok(extractor.extract(&grey, &mask)?.descriptors)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let value = |flag: &str| {
        args.iter()
            .position(|a| a == flag)
            .and_then(|i| args.get(i + 1))
            .cloned()
    };
    let out = value("--out").map_or_else(
        || PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("vocabulary/uw-orb-k10-l4.bin"),
        PathBuf::from,
    );
    let mut extractor = Extractor::new(FeatureConfig::default())?;
    let mut images = Vec::new();
    for (preset, seed) in [
        (Preset::Calm, 101),
        (Preset::Current, 102),
        (Preset::Turbid, 103),
    ] {
        let mut config = SimConfig::preset(preset, seed);
        config.duration_s = 80.0;
        let sim = Simulation::new(config)?;
        for i in (0..sim.frame_count()).step_by(8) {
            images.push(descriptors(&mut extractor, &sim.render(i)?.image)?);
        }
        eprintln!("{preset:?} seed {seed}: {} images so far", images.len());
    }
    if let Some(dir) = value("--frames") {
        let sequence = KittiSequence::open(&PathBuf::from(&dir))?;
        for i in 0..sequence.images.len() {
            images.push(descriptors(&mut extractor, &sequence.frame(i)?)?);
        }
        eprintln!("{dir}: {} images in all", images.len());
    }
    let count: usize = images.iter().map(Vec::len).sum();
    let levels: usize = value("--levels").and_then(|l| l.parse().ok()).unwrap_or(4);
    eprintln!(
        "training k=10, L={levels} on {count} descriptors of {} images",
        images.len()
    );
    let vocabulary = Vocabulary::train(&images, 10, levels, 0);
    std::fs::write(&out, vocabulary.to_bytes())?;
    eprintln!("wrote {} ({} words)", out.display(), vocabulary.words());
    Ok(())
}
