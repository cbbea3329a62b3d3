//! The KITTI odometry layout: `image_0/NNNNNN.png` (left grey camera), `calib.txt` (`P0: ...`,
//! 12 numbers of the 3x4 projection), `times.txt` (one time in seconds per frame).

use std::path::{Path, PathBuf};

use opencv::prelude::*;
use uw_core::{CameraIntrinsics, ImageFrame, PixelFormat, Timestamp};

use crate::SlamError;

#[derive(Debug, Clone)]
/// A KITTI odometry sequence folder (`calib.txt`, `times.txt`, `image_0/`).
pub struct KittiSequence {
    /// The left camera's pinhole model from `calib.txt`.
    pub intrinsics: CameraIntrinsics,
    /// Each image's time: the line of `times.txt` its file number names.
    pub stamps: Vec<Timestamp>,
    /// The image files, in frame order.
    pub images: Vec<PathBuf>,
    /// Frame numbers below the last image that have no file (a gap in the sequence).
    pub missing_frames: Vec<usize>,
}

fn read(path: &Path) -> Result<String, SlamError> {
    std::fs::read_to_string(path).map_err(|source| SlamError::Io {
        path: path.to_path_buf(),
        source,
    })
}

impl KittiSequence {
    /// Reads the folder's calibration, times and image list; problems name the file and line.
    pub fn open(dir: &Path) -> Result<Self, SlamError> {
        let calib_path = dir.join("calib.txt");
        let calib = read(&calib_path)?;
        let (line, p0) = calib
            .lines()
            .enumerate()
            .find(|(_, l)| l.starts_with("P0:"))
            .ok_or_else(|| SlamError::Parse {
                path: calib_path.clone(),
                line: 1,
                reason: "no P0 line".into(),
            })?;
        let values: Vec<f64> = p0[3..]
            .split_whitespace()
            .map(str::parse)
            .collect::<Result<_, _>>()
            .map_err(|e| SlamError::Parse {
                path: calib_path.clone(),
                line: line + 1,
                reason: format!("P0: {e}"),
            })?;
        if values.len() != 12 {
            return Err(SlamError::Parse {
                path: calib_path,
                line: line + 1,
                reason: format!("P0 has {} numbers, expected 12", values.len()),
            });
        }
        let times_path = dir.join("times.txt");
        let mut stamps = Vec::new();
        for (n, l) in read(&times_path)?
            .lines()
            .enumerate()
            .filter(|(_, l)| !l.trim().is_empty())
        {
            let t: f64 = l.trim().parse().map_err(|e| SlamError::Parse {
                path: times_path.clone(),
                line: n + 1,
                reason: format!("{e}"),
            })?;
            stamps.push(Timestamp::new(t).map_err(|e| SlamError::Parse {
                path: times_path.clone(),
                line: n + 1,
                reason: e.to_string(),
            })?);
        }
        let image_dir = dir.join("image_0");
        let mut numbered: Vec<(usize, PathBuf)> = Vec::new();
        let entries = std::fs::read_dir(&image_dir).map_err(|source| SlamError::Io {
            path: image_dir.clone(),
            source,
        })?;
        for path in entries.filter_map(|e| e.ok().map(|e| e.path())) {
            if path.extension().is_none_or(|x| x != "png") {
                continue;
            }
            // The file's number is its line in times.txt: a missing file must not shift
            // every later frame onto the next frame's time.
            let index = path
                .file_stem()
                .and_then(|s| s.to_str())
                .and_then(|s| s.parse::<usize>().ok())
                .ok_or_else(|| SlamError::Parse {
                    path: path.clone(),
                    line: 0,
                    reason: "a KITTI frame is named by its number (000000.png)".into(),
                })?;
            if index >= stamps.len() {
                return Err(SlamError::Parse {
                    path,
                    line: 0,
                    reason: format!(
                        "frame {index} has no time: {} has {} lines",
                        times_path.display(),
                        stamps.len()
                    ),
                });
            }
            numbered.push((index, path));
        }
        numbered.sort();
        let missing_frames: Vec<usize> = {
            let present: std::collections::HashSet<usize> =
                numbered.iter().map(|(i, _)| *i).collect();
            let last = numbered.last().map_or(0, |(i, _)| *i);
            (0..last).filter(|i| !present.contains(i)).collect()
        };
        let stamps: Vec<Timestamp> = numbered.iter().map(|(i, _)| stamps[*i]).collect();
        let images: Vec<PathBuf> = numbered.into_iter().map(|(_, p)| p).collect();
        let first = images.first().ok_or_else(|| SlamError::Parse {
            path: image_dir.clone(),
            line: 0,
            reason: "no PNG frames".into(),
        })?;
        let probe = load_grey(first, Timestamp::from_nanos(0))?;
        let intrinsics = CameraIntrinsics::new(
            values[0],
            values[5],
            values[2],
            values[6],
            probe.width_px,
            probe.height_px,
        )?;
        Ok(Self {
            intrinsics,
            stamps,
            images,
            missing_frames,
        })
    }

    /// Image `index` as a grey frame with its time.
    pub fn frame(&self, index: usize) -> Result<ImageFrame, SlamError> {
        load_grey(&self.images[index], self.stamps[index])
    }
}

/// An image file as an 8-bit grey frame.
pub fn load_grey(path: &Path, stamp: Timestamp) -> Result<ImageFrame, SlamError> {
    let bytes = std::fs::read(path).map_err(|source| SlamError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    // OpenCV answers an empty or broken file with an assertion text: name the file instead.
    let m = opencv::imgcodecs::imdecode(
        &opencv::core::Vector::<u8>::from_slice(&bytes),
        opencv::imgcodecs::IMREAD_GRAYSCALE,
    )
    .map_err(|_| SlamError::Image {
        path: path.to_path_buf(),
    })?;
    if m.empty() {
        return Err(SlamError::Image {
            path: path.to_path_buf(),
        });
    }
    let data = m.data_bytes()?.to_vec();
    Ok(ImageFrame::new(
        stamp,
        "cam0",
        m.cols() as u32,
        m.rows() as u32,
        PixelFormat::Gray8,
        data,
    )?)
}
