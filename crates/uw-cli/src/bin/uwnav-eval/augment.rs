//! `cargo xtask augment` (`uwnav-eval augment`): writes augmented copies of a dataset split in
//! the Trash-ICRA19 release layout, for training.
//!
//! Each image gets `--copies` versions `<stem>_aug<k>.jpg` (the sequence prefix before
//! `_frame` survives, so sequence splits still apply) with darknet `.txt` labels and a VOC
//! `.xml` whose `truncated` flag carries occlusion (from the source XML or an occlusion block).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use opencv::core::Vector;
use opencv::prelude::*;
use rand::SeedableRng;
use uw_detect::augment::{AugmentConfig, LabelledBox, augment};
use uw_detect::dataset::{self, ReadOptions, Split};
use uw_detect::yolo;

#[derive(clap::Args, Debug)]
pub struct AugmentArgs {
    /// Dataset root (Trash-ICRA19 release layout or YOLO images/ + labels/).
    #[arg(long)]
    data: PathBuf,
    /// train, val, test, seq-holdout or seq-train.
    #[arg(long, default_value = "train")]
    split: String,
    /// Output root; images go to <out>/dataset/<train|val|test>/.
    #[arg(long)]
    out: PathBuf,
    /// Augmented versions per image.
    #[arg(long, default_value_t = 1)]
    copies: u32,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Also copy the split's source images (with their `.txt` and `.xml`) into the output, so
    /// it is a training root of its own: originals plus augmented versions.
    #[arg(long)]
    with_source: bool,
    /// Augmentation settings (TOML, fields of uw_detect::augment::AugmentConfig); default: the
    /// paper's recipe.
    #[arg(long)]
    config: Option<PathBuf>,
}

pub fn run(args: &AugmentArgs) -> Result<()> {
    let split =
        Split::parse(&args.split).with_context(|| format!("unknown split {:?}", args.split))?;
    let config: AugmentConfig = match &args.config {
        Some(path) => toml::from_str(
            &std::fs::read_to_string(path)
                .with_context(|| format!("reading {}", path.display()))?,
        )
        .with_context(|| format!("{}: not an augmentation config", path.display()))?,
        None => AugmentConfig::default(),
    };
    let set = dataset::read(&args.data, split, &ReadOptions::trash_icra19())?;
    for p in &set.problems {
        eprintln!("{p}");
    }
    let folder = match split {
        Split::Val => "val",
        Split::Test => "test",
        _ => "train",
    };
    let dir = args.out.join("dataset").join(folder);
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let bar = ProgressBar::new(set.images.len() as u64).with_style(
        ProgressStyle::with_template("augment {bar:40} {pos}/{len} eta {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let (mut written, mut boxes_in, mut boxes_out, mut occluded) = (0usize, 0usize, 0usize, 0usize);
    for image in &set.images {
        bar.inc(1);
        if args.with_source {
            copy_source(&image.path, &dir)?;
        }
        let source = yolo::read_bgr(&image.path)?;
        let labelled: Vec<LabelledBox> = image
            .boxes
            .iter()
            .map(|b| LabelledBox {
                class_id: b.class_id,
                bbox: b.bbox,
                occluded: b.truncated,
            })
            .collect();
        let stem = image
            .path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        for k in 0..args.copies {
            // One stream per (image, copy): the output does not depend on the order of work.
            let mut rng = rand::rngs::StdRng::seed_from_u64(
                args.seed ^ image.id.wrapping_mul(0x9e37_79b9_7f4a_7c15) ^ u64::from(k) << 48,
            );
            let (out, boxes) = augment(&source, &labelled, &config, &mut rng)?;
            let name = format!("{stem}_aug{k}");
            write_sample(&dir, &name, &out, &boxes, &set.class_names)?;
            written += 1;
            boxes_in += labelled.len();
            boxes_out += boxes.len();
            occluded += boxes.iter().filter(|b| b.occluded).count();
        }
    }
    bar.finish_and_clear();
    println!(
        "wrote {written} images to {} ({boxes_out} of {boxes_in} boxes kept, {occluded} marked occluded){}",
        dir.display(),
        if args.with_source {
            format!(", and copied the {} source images", set.images.len())
        } else {
            String::new()
        }
    );
    Ok(())
}

/// Copies an image and the label files beside it byte for byte (no re-encoding), so the
/// originals in a `--with-source` root are exactly the released ones.
fn copy_source(image: &Path, dir: &Path) -> Result<()> {
    let labels = [image.with_extension("txt"), image.with_extension("xml")];
    let present = labels.into_iter().filter(|p| p.is_file());
    for from in std::iter::once(image.to_path_buf()).chain(present) {
        let Some(name) = from.file_name() else {
            continue;
        };
        let to = dir.join(name);
        std::fs::copy(&from, &to)
            .with_context(|| format!("copying {} to {}", from.display(), to.display()))?;
    }
    Ok(())
}

fn write_sample(
    dir: &Path,
    name: &str,
    image: &Mat,
    boxes: &[LabelledBox],
    class_names: &[String],
) -> Result<()> {
    let jpg = dir.join(format!("{name}.jpg"));
    let mut bytes = Vector::<u8>::new();
    let params = Vector::from_slice(&[opencv::imgcodecs::IMWRITE_JPEG_QUALITY, 95]);
    opencv::imgcodecs::imencode(".jpg", image, &mut bytes, &params)?;
    std::fs::write(&jpg, bytes.as_slice()).with_context(|| format!("writing {}", jpg.display()))?;
    let (w, h) = (image.cols() as f32, image.rows() as f32);
    let mut txt = String::new();
    let mut xml = format!(
        "<annotation><filename>{name}.jpg</filename><size><width>{w}</width><height>{h}</height><depth>3</depth></size>"
    );
    for b in boxes {
        let (x0, y0, x1, y1) = (b.bbox.x_min, b.bbox.y_min, b.bbox.x_max, b.bbox.y_max);
        let _ = writeln!(
            txt,
            "{} {:.6} {:.6} {:.6} {:.6}",
            b.class_id.0,
            (x0 + x1) / 2.0 / w,
            (y0 + y1) / 2.0 / h,
            (x1 - x0) / w,
            (y1 - y0) / h
        );
        let class = class_names
            .get(usize::from(b.class_id.0))
            .map_or("unknown", String::as_str);
        let _ = write!(
            xml,
            "<object><name>{class}</name><truncated>{}</truncated><difficult>0</difficult><bndbox><xmin>{x0:.1}</xmin><ymin>{y0:.1}</ymin><xmax>{x1:.1}</xmax><ymax>{y1:.1}</ymax></bndbox></object>",
            u8::from(b.occluded)
        );
    }
    xml.push_str("</annotation>\n");
    for (ext, text) in [("txt", txt), ("xml", xml)] {
        let path = dir.join(format!("{name}.{ext}"));
        std::fs::write(&path, text).with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}
