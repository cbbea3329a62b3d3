//! TUM, KITTI and EuRoC trajectory files.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Matrix3, Quaternion, Translation3, UnitQuaternion};
use serde::{Deserialize, Serialize};
use uw_core::{StampedPose, Timestamp};

use crate::{TrajError, Trajectory};

/// The file layouts understood here.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TrajectoryFormat {
    /// `t x y z qx qy qz qw`, seconds, whitespace or comma separated.
    Tum,
    /// 12 numbers per row, the 3x4 `world_from_camera` matrix row-major; no times (frame index
    /// is used) unless a times file is given.
    Kitti,
    /// EuRoC ground truth CSV: `timestamp [ns], p_x, p_y, p_z, q_w, q_x, q_y, q_z, ...`.
    Euroc,
}

/// How strictly time order is enforced.
///
/// The default accepts a repeated time but not a decreasing one: real files, including evo's
/// own test data (`fr2_desk_groundtruth.txt` line 10863, `V102.txt` line 433), repeat stamps, and
/// evo reads them. In every order a repeated time must not jump farther than the trajectory
/// moves around it: two different poses at one instant are refused, naming the line.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TimeOrder {
    /// A time smaller than the previous one is an error naming the line.
    NonDecreasing,
    /// A time not greater than the previous one is an error naming the line.
    StrictlyIncreasing,
    /// Lines may come in any order; poses are sorted by time (stable for repeats).
    Sort,
}

#[derive(Debug, Clone, Copy)]
/// How strictly a file is read.
pub struct ReadOptions {
    /// What to do with stamps out of order.
    pub order: TimeOrder,
    /// Largest accepted `| |q| - 1 |`; quaternions within it are normalised.
    pub quaternion_tolerance: f64,
}

impl Default for ReadOptions {
    fn default() -> Self {
        Self {
            order: TimeOrder::NonDecreasing,
            quaternion_tolerance: 1e-3,
        }
    }
}

fn io_error(path: &Path) -> impl FnOnce(std::io::Error) -> TrajError + '_ {
    move |source| TrajError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Reads a trajectory file. For KITTI this uses frame indices as times; see [`read_kitti`].
pub fn read(
    path: &Path,
    format: TrajectoryFormat,
    options: ReadOptions,
) -> Result<Trajectory, TrajError> {
    let text = std::fs::read_to_string(path).map_err(io_error(path))?;
    parse(&text, path, format, options)
}

/// Reads a TUM file (`t x y z qx qy qz qw`) with the default options.
pub fn read_tum(path: &Path) -> Result<Trajectory, TrajError> {
    read(path, TrajectoryFormat::Tum, ReadOptions::default())
}

/// Reads a EuRoC ground-truth CSV (nanosecond stamps) with the default options.
pub fn read_euroc(path: &Path) -> Result<Trajectory, TrajError> {
    read(path, TrajectoryFormat::Euroc, ReadOptions::default())
}

/// Reads KITTI poses, with times from a one-number-per-line file when given.
pub fn read_kitti(path: &Path, times: Option<&Path>) -> Result<Trajectory, TrajError> {
    let mut trajectory = read(path, TrajectoryFormat::Kitti, ReadOptions::default())?;
    if let Some(times_path) = times {
        let text = std::fs::read_to_string(times_path).map_err(io_error(times_path))?;
        let stamps: Vec<(usize, Timestamp)> = data_lines(&text)
            .map(|(line, row)| {
                let fields = fields(row);
                let [value] = fields.as_slice() else {
                    return Err(parse_error(
                        times_path,
                        line,
                        format!("expected 1 column, got {}", fields.len()),
                    ));
                };
                Ok((
                    line,
                    stamp(times_path, line, number(times_path, line, value)?)?,
                ))
            })
            .collect::<Result<_, _>>()?;
        if stamps.len() != trajectory.len() {
            return Err(parse_error(
                times_path,
                stamps.last().map_or(0, |s| s.0),
                format!(
                    "{} times for {} poses in {}",
                    stamps.len(),
                    trajectory.len(),
                    path.display()
                ),
            ));
        }
        for window in stamps.windows(2) {
            if window[1].1 <= window[0].1 {
                return Err(parse_error(
                    times_path,
                    window[1].0,
                    "time does not increase".into(),
                ));
            }
        }
        for (pose, (_, t)) in trajectory.poses.iter_mut().zip(stamps) {
            pose.stamp = t;
        }
    }
    Ok(trajectory)
}

/// Parses the text of a trajectory file; `path` only names the source in errors.
pub fn parse(
    text: &str,
    path: &Path,
    format: TrajectoryFormat,
    options: ReadOptions,
) -> Result<Trajectory, TrajError> {
    let mut rows: Vec<(usize, StampedPose)> = Vec::new();
    for (line, row) in data_lines(text) {
        let values: Vec<f64> = fields(row)
            .iter()
            .map(|f| number(path, line, f))
            .collect::<Result<_, _>>()?;
        let pose = match format {
            TrajectoryFormat::Tum => {
                let [t, x, y, z, qx, qy, qz, qw] = values[..] else {
                    return Err(parse_error(
                        path,
                        line,
                        format!("expected 8 columns, got {}", values.len()),
                    ));
                };
                let rotation = quaternion(path, line, qw, qx, qy, qz, options)?;
                StampedPose {
                    stamp: stamp(path, line, t)?,
                    world_from_body: pose(x, y, z, rotation),
                }
            }
            TrajectoryFormat::Euroc => {
                if values.len() < 8 {
                    return Err(parse_error(
                        path,
                        line,
                        format!("expected at least 8 columns, got {}", values.len()),
                    ));
                }
                let ns = values[0];
                if ns.fract() != 0.0 || ns < 0.0 {
                    return Err(parse_error(
                        path,
                        line,
                        format!("timestamp {ns} is not integer nanoseconds"),
                    ));
                }
                // EuRoC stamps (~1.4e18 ns) exceed f64's exact integer range only in the last
                // few ns; seconds keep ~0.2 us resolution, far below the 10 ms association.
                let rotation = quaternion(
                    path, line, values[4], values[5], values[6], values[7], options,
                )?;
                StampedPose {
                    stamp: stamp(path, line, ns / 1e9)?,
                    world_from_body: pose(values[1], values[2], values[3], rotation),
                }
            }
            TrajectoryFormat::Kitti => {
                let [r00, r01, r02, x, r10, r11, r12, y, r20, r21, r22, z] = values[..] else {
                    return Err(parse_error(
                        path,
                        line,
                        format!("expected 12 columns, got {}", values.len()),
                    ));
                };
                let m = Matrix3::new(r00, r01, r02, r10, r11, r12, r20, r21, r22);
                let orthonormality = (m.transpose() * m - Matrix3::identity()).abs().max();
                let det = m.determinant();
                if det <= 0.0 {
                    return Err(parse_error(
                        path,
                        line,
                        format!("not a rotation matrix: det = {det:.3} (a reflection)"),
                    ));
                }
                if orthonormality > options.quaternion_tolerance * 10.0 {
                    return Err(parse_error(
                        path,
                        line,
                        format!("not a rotation matrix (|RᵀR - I| = {orthonormality:.3e})"),
                    ));
                }
                let rotation = uw_core::rotation_from_matrix(&m);
                StampedPose {
                    stamp: stamp(path, line, rows.len() as f64)?,
                    world_from_body: pose(x, y, z, rotation),
                }
            }
        };
        if let (Some((_, previous)), TimeOrder::NonDecreasing | TimeOrder::StrictlyIncreasing) =
            (rows.last(), options.order)
        {
            let repeated_not_allowed = options.order == TimeOrder::StrictlyIncreasing;
            if pose.stamp < previous.stamp || (repeated_not_allowed && pose.stamp == previous.stamp)
            {
                return Err(parse_error(
                    path,
                    line,
                    format!(
                        "time {} does not increase (previous {})",
                        pose.stamp.as_secs(),
                        previous.stamp.as_secs()
                    ),
                ));
            }
        }
        rows.push((line, pose));
    }
    if rows.is_empty() {
        return Err(parse_error(
            path,
            0,
            "no poses: the file is empty or holds only comments".into(),
        ));
    }
    if options.order == TimeOrder::Sort {
        rows.sort_by(|a, b| a.1.stamp.total_cmp(&b.1.stamp));
    }
    check_repeats(&rows, path)?;
    Ok(Trajectory {
        poses: rows.into_iter().map(|(_, p)| p).collect(),
    })
}

/// A repeated time is kept when its two poses are no farther apart than the trajectory moves
/// around them (twice the larger neighbouring step, and at least these): real files repeat a
/// stamp, evo's V102 estimate with poses 0.12 m apart where it moves 0.1 m a step, and evo
/// reads them. A pose that jumps farther at one instant is two trajectories mixed, an error
/// naming both lines.
const REPEAT_MIN_M: f64 = 0.05;
const REPEAT_MIN_RAD: f64 = 0.087;

fn check_repeats(rows: &[(usize, StampedPose)], path: &Path) -> Result<(), TrajError> {
    let apart = |a: &StampedPose, b: &StampedPose| {
        let (a, b) = (&a.world_from_body, &b.world_from_body);
        (
            (a.translation.vector - b.translation.vector).norm(),
            a.rotation.angle_to(&b.rotation),
        )
    };
    for j in 1..rows.len() {
        let ((first, a), (line, b)) = (&rows[j - 1], &rows[j]);
        if a.stamp != b.stamp {
            continue;
        }
        let (apart_m, apart_rad) = apart(a, b);
        let neighbours = [
            j.checked_sub(2).map(|i| apart(&rows[i].1, a)),
            rows.get(j + 1).map(|(_, c)| apart(b, c)),
        ];
        let (step_m, step_rad) = neighbours
            .into_iter()
            .flatten()
            .fold((0.0_f64, 0.0_f64), |(m, r), (dm, dr)| {
                (m.max(dm), r.max(dr))
            });
        let (max_m, max_rad) = (
            (2.0 * step_m).max(REPEAT_MIN_M),
            (2.0 * step_rad).max(REPEAT_MIN_RAD),
        );
        if apart_m > max_m || apart_rad > max_rad {
            return Err(parse_error(
                path,
                *line,
                format!(
                    "time {} repeats line {first} with a pose {apart_m:.3} m and {:.1} deg away, \
                     farther than the trajectory moves around it ({max_m:.3} m, {:.1} deg)",
                    b.stamp.as_secs(),
                    apart_rad.to_degrees(),
                    max_rad.to_degrees()
                ),
            ));
        }
    }
    Ok(())
}

/// Longest piece of a bad field quoted in an error, characters.
const QUOTED_CHARS: usize = 40;

/// `field`, or its start and length when it is longer than [`QUOTED_CHARS`].
fn cut(field: &str) -> String {
    match field.char_indices().nth(QUOTED_CHARS) {
        None => field.to_string(),
        Some((end, _)) => format!("{}... ({} bytes)", &field[..end], field.len()),
    }
}

/// Non-blank, non-comment lines with their 1-based numbers.
fn data_lines(text: &str) -> impl Iterator<Item = (usize, &str)> {
    text.lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim()))
        .filter(|(_, l)| !l.is_empty() && !l.starts_with('#') && !l.starts_with("//"))
}

fn fields(row: &str) -> Vec<&str> {
    row.split(|c: char| c == ',' || c.is_whitespace())
        .filter(|f| !f.is_empty())
        .collect()
}

fn parse_error(path: &Path, line: usize, reason: String) -> TrajError {
    TrajError::Parse {
        path: PathBuf::from(path),
        line,
        reason,
    }
}

fn number(path: &Path, line: usize, field: &str) -> Result<f64, TrajError> {
    let value: f64 = field
        .parse()
        .map_err(|_| parse_error(path, line, format!("'{}' is not a number", cut(field))))?;
    if !value.is_finite() {
        return Err(parse_error(path, line, format!("'{field}' is not finite")));
    }
    Ok(value)
}

fn stamp(path: &Path, line: usize, seconds: f64) -> Result<Timestamp, TrajError> {
    Timestamp::new(seconds).map_err(|e| parse_error(path, line, e.to_string()))
}

fn quaternion(
    path: &Path,
    line: usize,
    w: f64,
    x: f64,
    y: f64,
    z: f64,
    options: ReadOptions,
) -> Result<UnitQuaternion<f64>, TrajError> {
    let q = Quaternion::new(w, x, y, z);
    let norm = q.norm();
    if (norm - 1.0).abs() > options.quaternion_tolerance {
        return Err(parse_error(
            path,
            line,
            format!(
                "quaternion norm {norm:.6} is not 1 (tolerance {})",
                options.quaternion_tolerance
            ),
        ));
    }
    Ok(UnitQuaternion::from_quaternion(q))
}

fn pose(x: f64, y: f64, z: f64, rotation: UnitQuaternion<f64>) -> Isometry3<f64> {
    Isometry3::from_parts(Translation3::new(x, y, z), rotation)
}

/// The first line [`write_tum`] writes: the column names, as a comment.
pub const TUM_HEADER: &str = "# timestamp tx ty tz qx qy qz qw\n";

/// Appends one `t x y z qx qy qz qw` line, full precision, to `out`.
pub fn push_tum_line(out: &mut String, pose: &StampedPose) {
    let t = pose.world_from_body.translation.vector;
    let q = pose.world_from_body.rotation.quaternion();
    // Writing to a String cannot fail.
    let _ = writeln!(
        out,
        "{:.9} {} {} {} {} {} {} {}",
        pose.stamp.as_secs(),
        t.x,
        t.y,
        t.z,
        q.i,
        q.j,
        q.k,
        q.w
    );
}

/// Writes `t x y z qx qy qz qw` lines, full precision.
pub fn write_tum(path: &Path, trajectory: &Trajectory) -> Result<(), TrajError> {
    let mut out = String::from(TUM_HEADER);
    for p in &trajectory.poses {
        push_tum_line(&mut out, p);
    }
    std::fs::write(path, out).map_err(io_error(path))
}

/// Writes KITTI rows (times are not part of the format).
pub fn write_kitti(path: &Path, trajectory: &Trajectory) -> Result<(), TrajError> {
    let mut out = String::new();
    for p in &trajectory.poses {
        let m = p.world_from_body.to_homogeneous();
        let row: Vec<String> = (0..3)
            .flat_map(|r| (0..4).map(move |c| (r, c)))
            .map(|(r, c)| format!("{:e}", m[(r, c)]))
            .collect();
        let _ = writeln!(out, "{}", row.join(" "));
    }
    std::fs::write(path, out).map_err(io_error(path))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tum(text: &str) -> Result<Trajectory, TrajError> {
        parse(
            text,
            Path::new("t.txt"),
            TrajectoryFormat::Tum,
            ReadOptions::default(),
        )
    }

    fn error_of(result: Result<Trajectory, TrajError>) -> String {
        result
            .map(|t| format!("unexpected success: {} poses", t.len()))
            .unwrap_or_else(|e| e.to_string())
    }

    #[test]
    fn tum_comments_blank_lines_and_commas() -> Result<(), TrajError> {
        let t = tum("# header\n\n1.0 0 0 0 0 0 0 1\n2.0,1,2,3,0,0,0,1\n")?;
        assert_eq!(t.len(), 2);
        assert_eq!(t.poses[1].world_from_body.translation.vector.y, 2.0);
        Ok(())
    }

    #[test]
    fn errors_name_file_line_and_reason() {
        assert_eq!(
            error_of(tum("1 0 0 0 0 0 0 1\n2 0 0 0 0 0 1\n")),
            "t.txt:2: expected 8 columns, got 7"
        );
        assert_eq!(
            error_of(tum("1 0 0 nan 0 0 0 1\n")),
            "t.txt:1: 'nan' is not finite"
        );
        assert_eq!(
            error_of(tum("1 0 0 x 0 0 0 1\n")),
            "t.txt:1: 'x' is not a number"
        );
        assert_eq!(
            error_of(tum("1 0 0 0 0 0 0 1.1\n")),
            "t.txt:1: quaternion norm 1.100000 is not 1 (tolerance 0.001)"
        );
        assert_eq!(
            error_of(tum("# c\n2 0 0 0 0 0 0 1\n1 0 0 0 0 0 0 1\n")),
            "t.txt:3: time 1 does not increase (previous 2)"
        );
    }

    #[test]
    fn time_order_modes() -> Result<(), TrajError> {
        let sort = ReadOptions {
            order: TimeOrder::Sort,
            ..ReadOptions::default()
        };
        let t = parse(
            "2 1 0 0 0 0 0 1\n1 0 0 0 0 0 0 1\n",
            Path::new("t"),
            TrajectoryFormat::Tum,
            sort,
        )?;
        assert_eq!(t.poses[0].stamp.as_secs(), 1.0);
        // A repeated time with the same pose (to millimetres) is kept, as evo keeps it; with
        // a pose a metre away it is two trajectories mixed.
        let repeated = "2 1 0 0 0 0 0 1\n2 1.002 0 0 0 0 0 1\n";
        assert_eq!(tum(repeated)?.len(), 2);
        let mixed = error_of(tum("2 1 0 0 0 0 0 1\n2 0 0 0 0 0 0 1\n"));
        assert!(
            mixed.starts_with("t.txt:2: time 2 repeats line 1 with a pose 1.000 m"),
            "{mixed}"
        );
        let strict = ReadOptions {
            order: TimeOrder::StrictlyIncreasing,
            ..ReadOptions::default()
        };
        let err = parse(repeated, Path::new("t"), TrajectoryFormat::Tum, strict);
        assert_eq!(error_of(err), "t:2: time 2 does not increase (previous 2)");
        Ok(())
    }

    #[test]
    fn euroc_and_kitti_rows() -> Result<(), TrajError> {
        let e = parse(
            "#timestamp, p_x\n1403715524907143168,0.5,1.9,0.9,1,0,0,0,0.1,0.2\n",
            Path::new("gt.csv"),
            TrajectoryFormat::Euroc,
            ReadOptions::default(),
        )?;
        assert!((e.poses[0].stamp.as_secs() - 1_403_715_524.907_143).abs() < 1e-5);
        let k = parse(
            "1 0 0 5 0 1 0 6 0 0 1 7\n",
            Path::new("k"),
            TrajectoryFormat::Kitti,
            ReadOptions::default(),
        )?;
        assert_eq!(k.poses[0].world_from_body.translation.vector.z, 7.0);
        let bad = parse(
            "1 0 0 5 0 1 0 6 0 0 2 7\n",
            Path::new("k"),
            TrajectoryFormat::Kitti,
            ReadOptions::default(),
        );
        assert!(error_of(bad).starts_with("k:1: not a rotation matrix"));
        // A mirror is named as one, not by its (zero) orthonormality error.
        let mirror = parse(
            "-1 0 0 5 0 1 0 6 0 0 1 7\n",
            Path::new("k"),
            TrajectoryFormat::Kitti,
            ReadOptions::default(),
        );
        assert_eq!(
            error_of(mirror),
            "k:1: not a rotation matrix: det = -1.000 (a reflection)"
        );
        Ok(())
    }

    #[test]
    fn empty_files_and_huge_tokens_give_short_errors_naming_the_file() {
        assert_eq!(
            error_of(tum("# only a comment\n\n")),
            "t.txt:0: no poses: the file is empty or holds only comments"
        );
        let token = "x".repeat(1_000_000);
        let message = error_of(tum(&format!("{token} 0 0 0 0 0 0 1\n")));
        assert!(message.len() < 120, "{} bytes", message.len());
        assert!(message.contains("(1000000 bytes)"), "{message}");
    }

    #[test]
    fn tum_and_kitti_round_trip() -> Result<(), Box<dyn std::error::Error>> {
        let dir = std::env::temp_dir().join(format!("uw-traj-io-{}", std::process::id()));
        std::fs::create_dir_all(&dir)?;
        let original = tum("0.5 1 2 3 0.1 0.2 0.3 0.9273618495495703\n1.5 -1 0 2 0 0 0 1\n")?;
        write_tum(&dir.join("a.txt"), &original)?;
        let back = read_tum(&dir.join("a.txt"))?;
        write_kitti(&dir.join("k.txt"), &original)?;
        let kitti = read_kitti(&dir.join("k.txt"), None)?;
        for ((a, b), k) in original.poses.iter().zip(&back.poses).zip(&kitti.poses) {
            assert_eq!(a.stamp, b.stamp);
            let d = (a.world_from_body.to_homogeneous() - b.world_from_body.to_homogeneous())
                .abs()
                .max();
            let dk = (a.world_from_body.to_homogeneous() - k.world_from_body.to_homogeneous())
                .abs()
                .max();
            assert!(d < 1e-12 && dk < 1e-12, "{d} {dk}");
        }
        std::fs::remove_dir_all(&dir)?;
        Ok(())
    }
}
