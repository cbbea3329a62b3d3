//! Property-based fuzzing, on stable Rust, of every reader of outside bytes: arbitrary bytes and
//! mutations of a real sample (bit flips, cuts, insertions, repeated spans, extreme numbers)
//! never panic, and no read allocates more than [`heap_bound`] (Rust's heap, counted by this
//! test binary's allocator; OpenCV's own allocations are bounded by the detector's
//! `MAX_IMAGE_PIXELS`).
//!
//! `cargo xtask test` runs a short pass (`UWNAV_FUZZ_SECONDS`, default 2 s a reader);
//! `cargo xtask fuzz --minutes N` a long one (`UWNAV_FUZZ_ONLY=<reader>` for one reader). A failing input is shrunk by proptest and saved
//! under `tests/fuzz-findings/<reader>-<kind>-<hash>.bin` (a read that hangs is saved by a
//! watchdog, which then ends the test); every saved finding is replayed first, so it stays a
//! regression test once fixed. Executions per reader are printed.

use std::cell::Cell;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use proptest::prelude::*;
use proptest::test_runner::{Config, RngAlgorithm, TestCaseError, TestError, TestRng, TestRunner};

// The peak of the live heap, resettable per input (`peak_alloc`: a counting wrapper of the
// system allocator, so this test needs no unsafe code of its own).
#[global_allocator]
static HEAP: peak_alloc::PeakAlloc = peak_alloc::PeakAlloc;

/// The heap a read of `len` bytes may take beyond what was live before it: 32 MiB plus 64
/// bytes per input byte (parsed numbers, poses and JSON values are a few times their text).
fn heap_bound(len: usize) -> usize {
    32 * 1024 * 1024 + 64 * len
}

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// A reader under test: takes the bytes (writing them where its files go), ignores the
/// result, and must neither panic nor allocate beyond the bound.
struct Reader {
    name: &'static str,
    sample: Vec<u8>,
    read: ReadFn,
}

/// A reader's call on one input and its scratch folder.
type ReadFn = Box<dyn Fn(&[u8], &Path)>;

fn scratch(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("uwnav-fuzz-{name}-{}", std::process::id()))
}

fn put(dir: &Path, file: &str, bytes: &[u8]) -> PathBuf {
    let path = dir.join(file);
    if let Some(parent) = path.parent() {
        let _ = std::fs::create_dir_all(parent);
    }
    let _ = std::fs::write(&path, bytes);
    path
}

fn fixture(path: &str) -> Vec<u8> {
    std::fs::read(root().join(path)).unwrap_or_default()
}

const TUM: &[u8] = b"# timestamp tx ty tz qx qy qz qw
1403715523.912143 0.99862 2.0215 0.95876 -0.0083946 -0.08297 0.67131 0.7365
1403715524.012143 0.99867 2.0221 0.95922 -0.0082913 -0.082876 0.67131 0.73653
1403715524.112143 0.99869 2.0224 0.95958 -0.0082146 -0.082834 0.6713 0.73654
";
const KITTI: &[u8] = b"1.000000e+00 9.043680e-12 2.326809e-11 5.551115e-17 9.043683e-12 1.000000e+00 2.392370e-10 3.330669e-16 2.326810e-11 2.392370e-10 9.999999e-01 -4.440892e-16
9.999978e-01 5.272628e-04 -2.066935e-03 -4.690294e-02 -5.296506e-04 9.999992e-01 -1.154865e-03 -2.839928e-02 2.066324e-03 1.155958e-03 9.999971e-01 8.586941e-01
";
const KITTI_TIMES: &[u8] = b"0.000000e+00\n1.036224e-01\n";
const EUROC_GT: &[u8] = b"#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], q_RS_z []
1403715523912143104,-0.997,1.946,0.920,0.712,-0.002,-0.062,0.699
1403715523917143040,-0.997,1.946,0.920,0.712,-0.002,-0.062,0.699
";
const IMU: &[u8] = b"#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]
1403715523912143104,-0.0013962,0.0314159,0.0460766,9.2304344,0.0,-3.1463981
1403715523917143040,-0.0055851,0.0328122,0.0474729,9.1895732,0.0,-3.1463981
";
const SENSOR_YAML: &[u8] = b"sensor_type: camera
T_BS:
  cols: 4
  rows: 4
  data: [0.0148655429818, -0.999880929698, 0.00414029679422, -0.0216401454975,
         0.999557249008, 0.0149672133247, 0.025715529948, -0.064676986768,
        -0.0257744366974, 0.00375618835797, 0.999660727178, 0.00981073058949,
         0.0, 0.0, 0.0, 1.0]
rate_hz: 20
resolution: [752, 480]
camera_model: pinhole
intrinsics: [458.654, 457.296, 367.215, 248.375]
distortion_model: radial-tangential
distortion_coefficients: [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]
";
const CAM_CSV: &[u8] = b"#timestamp [ns],filename\n1403715523912143104,1403715523912143104.png\n";

fn readers() -> Vec<Reader> {
    let sample_dir = "fixtures/trash_icra19_sample/dataset/test";
    let jpeg = fixture(&format!("{sample_dir}/obj0236_frame0000025.jpg"));
    let label = fixture(&format!("{sample_dir}/obj0236_frame0000025.txt"));
    let xml = fixture(&format!("{sample_dir}/obj0236_frame0000025.xml"));
    let grid = {
        let dir = scratch("grid-sample");
        let _ = std::fs::create_dir_all(&dir);
        let path = dir.join("grid.json");
        let saved = uw_grid::SemanticGrid::new(uw_grid::GridConfig {
            width_m: 1.0,
            height_m: 0.5,
            ..uw_grid::GridConfig::default()
        })
        .and_then(|g| g.save(&path));
        let bytes = saved.map(|()| std::fs::read(&path).unwrap_or_default());
        let _ = std::fs::remove_dir_all(&dir);
        bytes.unwrap_or_default()
    };
    // The results reader is fuzzed against the fixture's (unfuzzed) ground truth.
    let coco_truth =
        uw_detect::coco::read_ground_truth(&root().join("fixtures/coco/ground_truth.json")).ok();
    let bag = sample_bag();
    let config = uw_pipeline::PipelineConfig::default()
        .to_toml()
        .unwrap_or_default()
        .into_bytes();
    let dataset = |jpeg: Vec<u8>, label_file: &'static str| {
        move |bytes: &[u8], dir: &Path| {
            put(dir, "dataset/test/a_frame1.jpg", &jpeg);
            put(dir, &format!("dataset/test/a_frame1.{label_file}"), bytes);
            if label_file == "xml" {
                put(dir, "dataset/test/a_frame1.txt", b"0 0.5 0.5 0.2 0.2\n");
            }
            let options = uw_detect::dataset::ReadOptions::trash_icra19();
            let _ = uw_detect::dataset::read(dir, uw_detect::dataset::Split::Test, &options);
        }
    };
    vec![
        Reader {
            name: "tum",
            sample: TUM.to_vec(),
            read: Box::new(|b, dir| {
                let _ = uw_traj::read_tum(&put(dir, "t.tum", b));
            }),
        },
        Reader {
            name: "kitti-poses",
            sample: KITTI.to_vec(),
            read: Box::new(|b, dir| {
                let times = put(dir, "times.txt", KITTI_TIMES);
                let _ = uw_traj::read_kitti(&put(dir, "poses.txt", b), Some(&times));
            }),
        },
        Reader {
            name: "kitti-times",
            sample: KITTI_TIMES.to_vec(),
            read: Box::new(|b, dir| {
                let poses = put(dir, "poses.txt", KITTI);
                let _ = uw_traj::read_kitti(&poses, Some(&put(dir, "times.txt", b)));
            }),
        },
        Reader {
            name: "euroc-ground-truth",
            sample: EUROC_GT.to_vec(),
            read: Box::new(|b, dir| {
                let _ = uw_traj::read_euroc(&put(dir, "data.csv", b));
            }),
        },
        Reader {
            name: "euroc-imu",
            sample: IMU.to_vec(),
            read: Box::new(|b, dir| {
                let _ = uw_pipeline::euroc::read_imu(&put(dir, "imu.csv", b));
            }),
        },
        Reader {
            name: "euroc-sensor-yaml",
            sample: SENSOR_YAML.to_vec(),
            read: Box::new(|b, dir| {
                put(dir, "mav0/cam0/data.csv", CAM_CSV);
                put(dir, "mav0/cam0/sensor.yaml", b);
                let _ = uw_slam::euroc::EurocCamera::open(dir, "cam0");
            }),
        },
        Reader {
            name: "darknet-labels",
            sample: label,
            read: Box::new(dataset(jpeg.clone(), "txt")),
        },
        Reader {
            name: "voc-xml",
            sample: xml,
            read: Box::new(dataset(jpeg.clone(), "xml")),
        },
        Reader {
            name: "grid-json",
            sample: grid,
            read: Box::new(|b, dir| {
                let _ = uw_grid::SemanticGrid::load(&put(dir, "grid.json", b));
            }),
        },
        Reader {
            name: "config-toml",
            sample: config,
            read: Box::new(|b, _| {
                let _ = uw_pipeline::PipelineConfig::from_toml(&String::from_utf8_lossy(b));
            }),
        },
        Reader {
            name: "onnx-metadata",
            sample: fixture("fixtures/models/tiny-yolov8-3c.onnx"),
            read: Box::new(|b, _| {
                let _ = uw_detect::onnx_info::read(b);
            }),
        },
        Reader {
            name: "coco-ground-truth",
            sample: fixture("fixtures/coco/ground_truth.json"),
            read: Box::new(|b, dir| {
                let _ = uw_detect::coco::read_ground_truth(&put(dir, "truth.json", b));
            }),
        },
        Reader {
            name: "coco-results",
            sample: fixture("fixtures/coco/predictions.json"),
            read: Box::new(move |b, dir| {
                if let Some(truth) = &coco_truth {
                    let _ = uw_detect::coco::read_results(&put(dir, "results.json", b), truth);
                }
            }),
        },
        Reader {
            name: "mcap-bag",
            sample: bag,
            read: Box::new(|b, dir| {
                let path = put(dir, "bag.mcap", b);
                let config = uw_pipeline::mcap_in::BagInputConfig::default();
                if let Ok(seq) = uw_pipeline::mcap_in::BagSequence::open(&path, &config) {
                    use uw_pipeline::recorded::Recorded;
                    for i in 0..seq.frame_stamps().len() {
                        let _ = seq.frame(i);
                    }
                }
            }),
        },
        Reader {
            name: "image-decoding",
            sample: jpeg,
            read: Box::new(|b, dir| {
                let path = put(dir, "image.jpg", b);
                let _ = uw_detect::yolo::read_bgr(&path);
                let _ = uw_slam::kitti::load_grey(&path, uw_core::Timestamp::from_nanos(0));
            }),
        },
    ]
}

/// A small bag of every type `uwnav run --mcap` reads (image, camera info, IMU, pressure, DVL,
/// thrust, ground truth, static transform), as `uw-ros` writes it.
fn sample_bag() -> Vec<u8> {
    use uw_ros::{convert, msg};
    let dir = scratch("bag-sample");
    let _ = std::fs::create_dir_all(&dir);
    let path = dir.join("bag.mcap");
    let config = uw_pipeline::mcap_in::BagInputConfig::default();
    let written = (|| -> Result<(), uw_ros::RosError> {
        let mut bag = uw_ros::BagWriter::create(&path)?;
        let stamp = uw_core::Timestamp::from_nanos(1_000);
        let intrinsics = uw_core::CameraIntrinsics {
            fx: 4.0,
            fy: 4.0,
            cx: 2.0,
            cy: 1.0,
            width_px: 4,
            height_px: 2,
        };
        let frame =
            uw_core::ImageFrame::new(stamp, "cam0", 4, 2, uw_core::PixelFormat::Gray8, vec![7; 8])
                .map_err(|e| uw_ros::RosError::UnknownType(e.to_string()))?;
        bag.write(&config.image_topic, 1, &convert::image(&frame))?;
        bag.write(
            &config.camera_info_topic,
            1,
            &convert::camera_info(stamp, &intrinsics),
        )?;
        bag.write(
            &config.imu_topic,
            2,
            &msg::Imu {
                header: convert::header(stamp, "base_link"),
                ..msg::Imu::default()
            },
        )?;
        bag.write(
            &config.depth_topic,
            3,
            &msg::FluidPressure {
                header: convert::header(stamp, "base_link"),
                fluid_pressure: 2e5,
                variance: 1.0,
            },
        )?;
        bag.write(
            &config.dvl_topic,
            4,
            &msg::TwistWithCovarianceStamped::default(),
        )?;
        bag.write(&config.thrust_topic, 5, &msg::WrenchStamped::default())?;
        bag.write(
            &config.ground_truth_topic,
            6,
            &convert::slam_pose(stamp, &nalgebra::Isometry3::identity()),
        )?;
        bag.write(
            "/tf_static",
            7,
            &msg::TfMessage {
                transforms: vec![convert::transform_stamped(
                    stamp,
                    "base_link",
                    "camera",
                    &nalgebra::Isometry3::identity(),
                )],
            },
        )?;
        bag.finish()
    })();
    let bytes = written.map(|()| std::fs::read(&path).unwrap_or_default());
    let _ = std::fs::remove_dir_all(&dir);
    bytes.unwrap_or_default()
}

/// One edit of a sample.
#[derive(Debug, Clone)]
enum Mutation {
    FlipBit(usize, u8),
    Cut(usize),
    Insert(usize, Vec<u8>),
    Delete(usize, usize),
    Repeat(usize, usize, usize),
    Number(usize, &'static str),
}

const EXTREMES: [&str; 8] = [
    "nan",
    "inf",
    "-inf",
    "1e308",
    "-1e308",
    "1e-320",
    "18446744073709551616",
    "-0",
];

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        (any::<usize>(), 0u8..8).prop_map(|(i, b)| Mutation::FlipBit(i, b)),
        any::<usize>().prop_map(Mutation::Cut),
        (
            any::<usize>(),
            proptest::collection::vec(any::<u8>(), 1..16)
        )
            .prop_map(|(i, v)| Mutation::Insert(i, v)),
        (any::<usize>(), 1usize..64).prop_map(|(i, n)| Mutation::Delete(i, n)),
        (any::<usize>(), 1usize..256, 1usize..64).prop_map(|(i, n, k)| Mutation::Repeat(i, n, k)),
        (any::<usize>(), proptest::sample::select(&EXTREMES[..]))
            .prop_map(|(i, s)| Mutation::Number(i, s)),
    ]
}

fn apply(sample: &[u8], mutations: &[Mutation]) -> Vec<u8> {
    let mut b = sample.to_vec();
    for m in mutations {
        let at = |i: usize, len: usize| if len == 0 { 0 } else { i % (len + 1) };
        match m {
            Mutation::FlipBit(i, bit) if !b.is_empty() => {
                let i = i % b.len();
                b[i] ^= 1 << bit;
            }
            Mutation::FlipBit(..) => {}
            Mutation::Cut(i) => b.truncate(at(*i, b.len())),
            Mutation::Insert(i, v) => {
                let i = at(*i, b.len());
                b.splice(i..i, v.iter().copied());
            }
            Mutation::Delete(i, n) => {
                let i = at(*i, b.len());
                b.drain(i..(i + n).min(b.len()));
            }
            Mutation::Repeat(i, n, k) => {
                let i = at(*i, b.len());
                let span: Vec<u8> = b[i..(i + n).min(b.len())].to_vec();
                for _ in 0..*k {
                    b.splice(i..i, span.iter().copied());
                }
            }
            Mutation::Number(i, s) => {
                // Replace the number-like token at or after `i`.
                let i = at(*i, b.len());
                let start = (i..b.len()).find(|&j| b[j].is_ascii_digit() || b[j] == b'-');
                if let Some(start) = start {
                    let end = (start + 1..b.len())
                        .find(|&j| !(b[j].is_ascii_digit() || b".eE+-".contains(&b[j])))
                        .unwrap_or(b.len());
                    b.splice(start..end, s.bytes());
                }
            }
        }
    }
    b
}

fn input() -> impl Strategy<Value = (bool, Vec<u8>, Vec<Mutation>)> {
    (
        any::<bool>(),
        proptest::collection::vec(any::<u8>(), 0..2048),
        proptest::collection::vec(mutation(), 1..8),
    )
}

/// A read that takes longer than this is a hang: the watchdog saves its input as a finding
/// and ends the test (a hung thread cannot be stopped).
const HANG: Duration = Duration::from_secs(30);

/// The input being read, for the watchdog: reader, bytes, start.
type Current = Mutex<Option<(&'static str, Vec<u8>, Instant)>>;

static CURRENT: Current = Mutex::new(None);

fn watchdog() {
    std::thread::spawn(|| {
        loop {
            std::thread::sleep(Duration::from_secs(1));
            let hung = CURRENT.lock().ok().and_then(|c| {
                c.as_ref()
                    .filter(|(_, _, since)| since.elapsed() > HANG)
                    .map(|(name, bytes, _)| (*name, bytes.clone()))
            });
            if let Some((name, bytes)) = hung {
                let path = save_finding(name, "hang", &bytes);
                eprintln!(
                    "fuzz {name}: one read ran over {} s; its input is saved as {}",
                    HANG.as_secs(),
                    path.display()
                );
                std::process::exit(1);
            }
        }
    });
}

/// Saves a failing input under `tests/fuzz-findings/` and returns where.
fn save_finding(reader: &str, kind: &str, bytes: &[u8]) -> PathBuf {
    let hash = bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x100_0000_01b3)
    });
    let path = findings_dir().join(format!("{reader}-{kind}-{hash:016x}.bin"));
    let _ = std::fs::create_dir_all(findings_dir());
    let _ = std::fs::write(&path, bytes);
    path
}

/// Reads `bytes` once: a panic or an allocation over the bound is the failure's message.
fn check(reader: &Reader, bytes: &[u8], dir: &Path) -> Result<(), String> {
    if let Ok(mut current) = CURRENT.lock() {
        *current = Some((reader.name, bytes.to_vec(), Instant::now()));
    }
    let base = HEAP.current_usage();
    HEAP.reset_peak_usage();
    let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        (reader.read)(bytes, dir);
    }));
    let used = HEAP.peak_usage().saturating_sub(base);
    if let Ok(mut current) = CURRENT.lock() {
        *current = None;
    }
    if let Err(panic) = outcome {
        let text = panic
            .downcast_ref::<String>()
            .cloned()
            .or_else(|| panic.downcast_ref::<&str>().map(|s| (*s).to_string()))
            .unwrap_or_default();
        return Err(format!("panicked: {text}"));
    }
    if used > heap_bound(bytes.len()) {
        return Err(format!(
            "allocated {used} bytes for {} input bytes (bound {})",
            bytes.len(),
            heap_bound(bytes.len())
        ));
    }
    Ok(())
}

fn findings_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fuzz-findings")
}

fn seconds_per_reader() -> f64 {
    std::env::var("UWNAV_FUZZ_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(2.0)
}

#[test]
fn readers_of_outside_bytes_never_panic_or_allocate_without_bound() {
    // Panics are caught and reported per input; the default hook would print each one.
    std::panic::set_hook(Box::new(|_| {}));
    watchdog();
    let budget = Duration::from_secs_f64(seconds_per_reader());
    let mut failures = Vec::new();
    // `UWNAV_FUZZ_ONLY=<name>` fuzzes one reader (a long pass on a new one).
    let only = std::env::var("UWNAV_FUZZ_ONLY").ok();
    for reader in readers()
        .into_iter()
        .filter(|r| only.as_deref().is_none_or(|o| o == r.name))
    {
        assert!(
            !reader.sample.is_empty(),
            "{}: no sample to mutate",
            reader.name
        );
        let dir = scratch(reader.name);
        let _ = std::fs::create_dir_all(&dir);
        // Saved findings first: each is a regression test.
        let mut replayed = 0;
        for entry in std::fs::read_dir(findings_dir())
            .into_iter()
            .flatten()
            .flatten()
        {
            let name = entry.file_name().to_string_lossy().into_owned();
            if name.starts_with(&format!("{}-", reader.name))
                && let Ok(bytes) = std::fs::read(entry.path())
            {
                replayed += 1;
                if let Err(why) = check(&reader, &bytes, &dir) {
                    failures.push(format!("{}: finding {name}: {why}", reader.name));
                }
            }
        }
        let started = Instant::now();
        let executions = Cell::new(0u64);
        let mut batch = 0u64;
        while started.elapsed() < budget {
            // A runner per batch of 64, each with its own seed: reproducible, never repeated.
            batch += 1;
            let mut seed = [0u8; 32];
            seed[..8].copy_from_slice(&batch.to_le_bytes());
            seed[8..16].copy_from_slice(&(reader.name.len() as u64).to_le_bytes());
            let mut runner = TestRunner::new_with_rng(
                Config {
                    cases: 64,
                    failure_persistence: None,
                    ..Config::default()
                },
                TestRng::from_seed(RngAlgorithm::ChaCha, &seed),
            );
            let result = runner.run(&input(), |(arbitrary, random, mutations)| {
                executions.set(executions.get() + 1);
                let bytes = if arbitrary {
                    random
                } else {
                    apply(&reader.sample, &mutations)
                };
                check(&reader, &bytes, &dir).map_err(TestCaseError::fail)
            });
            if let Err(TestError::Fail(why, (arbitrary, random, mutations))) = result {
                let bytes = if arbitrary {
                    random
                } else {
                    apply(&reader.sample, &mutations)
                };
                let path = save_finding(reader.name, "fail", &bytes);
                failures.push(format!("{}: {why} (saved {})", reader.name, path.display()));
                break;
            }
        }
        eprintln!(
            "fuzz {:<20} {:>7} executions in {:.1} s, {replayed} findings replayed",
            reader.name,
            executions.get(),
            started.elapsed().as_secs_f64()
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
    let _ = std::panic::take_hook();
    assert!(failures.is_empty(), "{failures:#?}");
}
