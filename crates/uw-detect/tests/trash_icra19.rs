//! The reader on the real Trash-ICRA19 release and on hand-made broken files.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use uw_detect::dataset::{ReadOptions, Severity, Split, read};

type TestResult = Result<(), Box<dyn std::error::Error>>;

#[test]
fn released_splits_read_with_their_quirks() -> TestResult {
    let Some(root) = uw_core::data::shared_dataset("trash_ICRA19")? else {
        return Ok(());
    };
    // Header-only reading keeps the test quick; decoding is exercised below.
    let options = ReadOptions {
        decode_images: false,
        ..ReadOptions::trash_icra19()
    };
    let test = read(&root, Split::Test, &options)?;
    let boxes: usize = test.images.iter().map(|i| i.boxes.len()).sum();
    assert_eq!((test.images.len(), boxes), (1144, 1668));
    let train = read(&root, Split::Train, &options)?;
    let boxes: usize = train.images.iter().map(|i| i.boxes.len()).sum();
    // 8,330 rows, less one box of no height (obj1616_frame0000005.txt line 2: h = 0 at the
    // image's bottom edge), dropped with a warning.
    assert_eq!((train.images.len(), boxes), (5720, 8329));
    assert!(train.problems.iter().any(|p| {
        p.path.ends_with("obj1616_frame0000005.txt")
            && p.line == Some(2)
            && p.message.starts_with("box has no area")
    }));
    let stray: Vec<String> = test
        .problems
        .iter()
        .filter(|p| p.message.contains("no image pairs"))
        .map(|p| p.to_string())
        .collect();
    assert_eq!(stray.len(), 1, "{stray:?}");
    assert!(
        stray[0].ends_with("bio0001_frame0000051(1).xml: no image pairs with this file"),
        "{}",
        stray[0]
    );
    assert!(
        train
            .problems
            .iter()
            .all(|p| p.severity == Severity::Warning),
        "{:?}",
        train
            .problems
            .iter()
            .find(|p| p.severity == Severity::Error)
    );
    // This copy of the release has no empty label file (the hand-made case below covers it).
    let empty = train
        .images
        .iter()
        .chain(&test.images)
        .filter(|i| i.boxes.is_empty())
        .count();
    let truncated = train
        .images
        .iter()
        .flat_map(|i| &i.boxes)
        .filter(|b| b.truncated)
        .count();
    let materials: usize = train.images.iter().map(|i| i.materials.len()).sum();
    let overlays: usize = train.images.iter().map(|i| i.overlays.len()).sum();
    eprintln!(
        "train: {truncated} truncated boxes, {materials} material objects, {overlays} timestamp overlays, {empty} empty label files"
    );
    assert!(truncated > 1000 && materials > 100 && overlays > 5000);
    // The holdout shares no sequence with the rest of train; the official test split does.
    let holdout = read(&root, Split::SeqHoldout { percent: 20 }, &options)?;
    let rest = read(&root, Split::SeqTrain { percent: 20 }, &options)?;
    let seqs = |d: &uw_detect::dataset::Dataset| {
        d.images
            .iter()
            .map(|i| i.sequence.clone())
            .collect::<BTreeSet<_>>()
    };
    assert!(seqs(&holdout).is_disjoint(&seqs(&rest)));
    assert_eq!(holdout.images.len() + rest.images.len(), train.images.len());
    assert!(
        holdout.images.len() > 500,
        "{} holdout images",
        holdout.images.len()
    );
    assert!(!seqs(&test).is_disjoint(&seqs(&train)));
    Ok(())
}

/// A Trash-ICRA19-layout folder in the temp dir with the given files.
fn layout(name: &str, files: &[(&str, &[u8])]) -> Result<PathBuf, Box<dyn std::error::Error>> {
    let root = std::env::temp_dir().join(format!("uw-detect-{name}-{}", std::process::id()));
    let dir = root.join("dataset").join("test");
    std::fs::create_dir_all(&dir)?;
    for (file, bytes) in files {
        std::fs::write(dir.join(file), bytes)?;
    }
    Ok(root)
}

fn jpeg() -> Result<Vec<u8>, Box<dyn std::error::Error>> {
    let img = image::RgbImage::from_pixel(40, 30, image::Rgb([10, 120, 140]));
    let mut bytes = std::io::Cursor::new(Vec::new());
    img.write_to(&mut bytes, image::ImageFormat::Jpeg)?;
    Ok(bytes.into_inner())
}

fn problems(
    root: &Path,
) -> Result<(uw_detect::dataset::Dataset, Vec<String>), Box<dyn std::error::Error>> {
    let d = read(root, Split::Test, &ReadOptions::trash_icra19())?;
    let texts = d
        .problems
        .iter()
        .map(|p| p.to_string().replace(&root.display().to_string(), "ROOT"))
        .collect();
    Ok((d, texts))
}

const XML: &[u8] = b"<annotation><object><name>plastic</name><truncated>1</truncated><difficult>0</difficult><bndbox><xmin>10</xmin><ymin>7</ymin><xmax>30</xmax><ymax>22</ymax></bndbox></object></annotation>";

#[test]
fn edge_cases_are_reported_exactly() -> TestResult {
    let good = jpeg()?;
    let root = layout(
        "edges",
        &[
            ("a_frame1.jpg", &good),
            ("a_frame1.txt", b"0 0.5 0.5 0.5 0.5\n"),
            ("a_frame1.xml", XML),
            ("b_frame1.jpg", &good),
            ("b_frame1.txt", b""),
            ("c_frame1.jpg", b"\xff\xd8\xff not a jpeg"),
            ("c_frame1.txt", b"0 0.5 0.5 0.1 0.1\n"),
            ("d_frame1.jpg", &good),
            ("d_frame1.txt", b"0 0.5 0.5 0.1 0.1\n7 0.5 0.5 0.1 0.1\n"),
            ("e_frame1.jpg", &good),
            ("e_frame1.txt", b"1 1.2 0.5 0.1 0.1\n"),
            ("f_frame1.jpg", &good),
            ("f_frame1.txt", b"2 0.5 0.5\n"),
            ("g_frame1.jpg", &good),
            ("g_frame1.txt", b"0 0.5 0.5 0.0 0.2\n"),
        ],
    )?;
    let (d, p) = problems(&root)?;
    let expected = [
        "warning: ROOT/dataset/test/b_frame1.xml: no VOC xml: truncation flags and materials unknown",
        "error: ROOT/dataset/test/d_frame1.txt:2: unknown class id 7 (classes: 3)",
        "error: ROOT/dataset/test/e_frame1.txt:1: coordinate 1.2 outside [0, 1]",
        "error: ROOT/dataset/test/f_frame1.txt:1: expected 5 fields (class cx cy w h), got 3",
        "warning: ROOT/dataset/test/g_frame1.txt:1: box has no area (0 x 6 px in the 40 x 30 image): dropped",
    ];
    for e in expected {
        assert!(p.iter().any(|x| x == e), "missing {e:?} in {p:#?}");
    }
    // The decoder's own words follow our prefix.
    let corrupt = "error: ROOT/dataset/test/c_frame1.jpg: image does not decode: ";
    assert!(
        p.iter().any(|x| x.starts_with(corrupt)),
        "missing {corrupt:?} in {p:#?}"
    );
    let kept: Vec<&str> = d
        .images
        .iter()
        .filter_map(|i| i.path.file_name()?.to_str())
        .collect();
    assert_eq!(kept, vec!["a_frame1.jpg", "b_frame1.jpg", "g_frame1.jpg"]);
    assert_eq!(d.excluded.len(), 4);
    // The empty label is an image without objects; the VOC flags reach the darknet box.
    assert!(d.images[1].boxes.is_empty());
    assert!(d.images[0].boxes[0].truncated);
    assert_eq!(
        d.images[0].boxes[0].bbox,
        uw_core::BoundingBox::new(10.0, 7.5, 30.0, 22.5)?
    );
    // Strict mode fails on the first problem.
    let strict = read(
        &root,
        Split::Test,
        &ReadOptions {
            strict: true,
            ..ReadOptions::trash_icra19()
        },
    );
    assert!(strict.is_err_and(|e| e.to_string().contains("b_frame1.xml")));
    std::fs::remove_dir_all(&root)?;
    Ok(())
}
