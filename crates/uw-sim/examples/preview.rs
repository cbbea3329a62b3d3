//! Renders frame 100 (t = 10 s) of each preset, seed 1, to JPEG: the pictures in `docs/`.
//! `cargo run --release -p uw-sim --example preview -- docs`

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let dir = std::path::PathBuf::from(
        std::env::args()
            .nth(1)
            .unwrap_or_else(|| "target/sim-preview".into()),
    );
    std::fs::create_dir_all(&dir)?;
    for preset in [
        uw_sim::Preset::Calm,
        uw_sim::Preset::Current,
        uw_sim::Preset::Turbid,
    ] {
        let mut config = uw_sim::SimConfig::preset(preset, 1);
        config.duration_s = 20.0;
        // Real debris crops when the dataset is beside the checkout.
        config.debris_texture_root = uw_core::data::shared_dataset("trash_ICRA19")?;
        let sim = uw_sim::Simulation::new(config)?;
        let frame = sim.render(100)?;
        let path = dir.join(format!("sim-{preset:?}.jpg").to_lowercase());
        let rgb = image::RgbImage::from_raw(
            frame.image.width_px,
            frame.image.height_px,
            frame.image.data,
        )
        .ok_or("frame buffer does not match its size")?;
        let mut file = std::io::BufWriter::new(std::fs::File::create(&path)?);
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut file, 85).encode_image(&rgb)?;
        if std::env::var_os("UWNAV_PREVIEW_PNG").is_some() {
            rgb.save(path.with_extension("png"))?;
        }
        println!("wrote {}", path.display());
    }
    Ok(())
}
