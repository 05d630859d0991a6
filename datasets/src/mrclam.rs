//! Loads the UTIAS MRCLAM dataset layout (Leung et al., IJRR 2011) into observations.
//!
//! A dataset folder such as `MRCLAM_Dataset7/` holds `Barcodes.dat` (subject,
//! barcode), `Landmark_Groundtruth.dat` (subject, x, y, σx, σy) and, per robot
//! N = 1..5, `RobotN_Odometry.dat` (time s, v m/s, ω rad/s, about 67 Hz),
//! `RobotN_Measurement.dat` (time s, barcode, range m, bearing rad) and
//! `RobotN_Groundtruth.dat` (time s, Vicon x, y, θ). Lines starting with `#` are
//! headers; columns are separated by whitespace; times are Unix seconds with
//! decimals, parsed to integer nanoseconds from the decimal string itself, never
//! through `f64`.
//!
//! [`load`] turns the odometry and measurement files into one [`Observation`] per
//! robot per tick (0.5 s by default):
//!
//! - Robots are the subjects 1–5 whose `RobotN_Odometry.dat` is present; their ids
//!   are the subject numbers, `"1"` to `"5"`.
//! - Tick k of every robot starts at `t_k = t0 + k·tick`, where `t0` is the first
//!   odometry time of all robots floored to a multiple of the tick. A robot gets the
//!   ticks from the one holding its first odometry row to the one holding its last.
//! - Each odometry row's command holds from its time until the next row's time (the
//!   last row holds for no time). The observation at tick k carries the time-weighted
//!   mean command over `[t_k, t_{k+1})`, time without a command counting as standing
//!   still, so integrating the tick commands piecewise-constant over whole ticks
//!   gives the same ∫v dt and ∫ω dt as the raw rows. This is the command for the
//!   interval *after* `t_k`, which is what jointplan's odometry operator expects: it
//!   integrates the previous observation's command over the elapsed time.
//! - Every measurement becomes a range–bearing [`Detection`] of the tick whose
//!   interval holds its time; sightings sharing a time stamp are all kept. Its
//!   barcode maps through `Barcodes.dat` to a subject: 1–5 are robots
//!   ([`ObjectKind::Robot`]), 6–20 landmarks ([`ObjectKind::Landmark`]), any other
//!   subject [`ObjectKind::Other`]; the object id is the subject number.
//! - `pose` is always `None`: poses come from integrating the commands downstream.
//!   Ground truth never enters an observation. With
//!   [`MrclamOptions::initial_pose_from_groundtruth`] the first ground-truth pose of
//!   each robot is returned separately in [`MrclamDataset::initial_poses`], for the
//!   caller to hand to the odometry operator.
//!
//! Every odometry and measurement row is one record of its file's [`FileCounts`]:
//! accepted, or rejected with a [`RejectReason`] — never dropped silently. Header,
//! comment and blank lines are not records. `Barcodes.dat` must be clean: a bad line
//! there is an error, as it would mislabel every sighting.
//!
//! [`load_groundtruth`] and [`load_landmarks`] read the Vicon and surveyed ground
//! truth. **They are for evaluation only**: nothing the method learns from may use
//! them.
//!
//! # Examples
//!
//! ```no_run
//! use std::path::Path;
//! use jointplan_datasets::mrclam::{load, MrclamOptions};
//!
//! let dir = Path::new("../shared/datasets/mrclam/MRCLAM_Dataset7");
//! let data = load(dir, &MrclamOptions::default()).unwrap();
//! assert_eq!(data.robots, ["1", "2", "3", "4", "5"]);
//! for file in &data.files {
//!     println!("{}: {}", file.file, file.counts);
//! }
//! println!("unknown barcodes: {:?}", data.unknown_barcodes);
//! ```

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{self, BufRead, BufReader};
use std::path::{Path, PathBuf};

use jointplan_schemas::{
    Command, Detection, Measurement, ObjectKind, Observation, Pose2, RejectCounts, RejectReason,
};
use serde::{Deserialize, Serialize};

/// The default observation tick, 0.5 s.
pub const DEFAULT_TICK_NS: i64 = 500_000_000;

/// The most observations [`load`] builds in all robots together; a longer span is
/// refused with [`MrclamError::TooManyTicks`] rather than exhausting memory (at
/// 0.5 s, this is about 58 robot-days).
pub const MAX_OBSERVATIONS: u64 = 10_000_000;

/// The name of the barcode table.
pub const BARCODES_FILE: &str = "Barcodes.dat";

/// The name of the landmark ground-truth table.
pub const LANDMARKS_FILE: &str = "Landmark_Groundtruth.dat";

/// How [`load`] builds observations.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default)]
pub struct MrclamOptions {
    /// Observation tick, ns; must be positive. Default 500 ms.
    pub tick_ns: i64,
    /// Whether to read each robot's first ground-truth pose into
    /// [`MrclamDataset::initial_poses`]. Default false: every robot starts at the
    /// origin of its own frame.
    pub initial_pose_from_groundtruth: bool,
    /// The event kind downstream tags landmark sightings with. Informational: the
    /// loader itself does not use it. Default `SEESLANDMARK`.
    pub landmark_event: String,
}

impl Default for MrclamOptions {
    fn default() -> Self {
        Self {
            tick_ns: DEFAULT_TICK_NS,
            initial_pose_from_groundtruth: false,
            landmark_event: "SEESLANDMARK".to_string(),
        }
    }
}

/// The records read from one file: read = accepted + rejected, by reason.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct FileCounts {
    /// The file's name within the dataset folder, e.g. `Robot1_Odometry.dat`.
    pub file: String,
    /// Its rows: accepted, or rejected by reason.
    pub counts: RejectCounts,
}

/// A loaded MRCLAM dataset.
#[derive(Clone, Debug, PartialEq)]
pub struct MrclamDataset {
    /// One observation per robot per tick, sorted by `(t_ns, robot)`.
    pub observations: Vec<Observation>,
    /// Counts of each odometry and measurement file, robot by robot (odometry, then
    /// measurement).
    pub files: Vec<FileCounts>,
    /// Measurement rows whose barcode maps to no subject, by barcode. Each is also
    /// rejected with [`RejectReason::UnknownBarcode`] in its file's counts.
    pub unknown_barcodes: BTreeMap<String, u64>,
    /// Each robot's first ground-truth pose when
    /// [`MrclamOptions::initial_pose_from_groundtruth`] is set; otherwise empty (every
    /// robot starts at the origin).
    pub initial_poses: BTreeMap<String, Pose2>,
    /// Robot ids, in subject order.
    pub robots: Vec<String>,
}

impl MrclamDataset {
    /// The counts of all files merged.
    pub fn total_counts(&self) -> RejectCounts {
        let mut total = RejectCounts::default();
        for f in &self.files {
            total.merge(&f.counts);
        }
        total
    }
}

/// One Vicon ground-truth pose of one robot. **For evaluation only.**
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GroundTruthPose {
    /// Robot id (the subject number).
    pub robot: String,
    /// Time stamp, ns since the Unix epoch.
    pub t_ns: i64,
    /// x, m.
    pub x: f64,
    /// y, m.
    pub y: f64,
    /// Heading, rad.
    pub theta: f64,
}

/// Errors of the MRCLAM loader.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum MrclamError {
    /// A file or folder could not be read.
    #[error("cannot read {}: {source}", path.display())]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: io::Error,
    },
    /// A required file is absent.
    #[error("{} is missing", path.display())]
    MissingFile {
        /// The file expected.
        path: PathBuf,
    },
    /// The folder holds no `RobotN_Odometry.dat` with N in 1..=5.
    #[error("no RobotN_Odometry.dat (N = 1 to 5) in {}", dir.display())]
    NoRobots {
        /// The folder searched.
        dir: PathBuf,
    },
    /// The tick is not positive.
    #[error("the observation tick must be positive, got {tick_ns} ns")]
    BadTick {
        /// The tick asked for.
        tick_ns: i64,
    },
    /// A line of a table that must be clean (barcodes, ground truth, landmarks) is
    /// bad.
    #[error("{}, line {line}: {what}", path.display())]
    BadTable {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: u64,
        /// What is wrong.
        what: String,
    },
    /// The odometry spans more ticks than [`MAX_OBSERVATIONS`] allows.
    #[error(
        "robot {robot}'s odometry brings the observations to {ticks}, more than the {limit} allowed"
    )]
    TooManyTicks {
        /// The robot whose span crossed the limit.
        robot: String,
        /// Observations with this robot's.
        ticks: u64,
        /// The limit.
        limit: u64,
    },
    /// A ground-truth file holds no pose.
    #[error("{} holds no ground-truth pose", path.display())]
    NoGroundTruth {
        /// The file.
        path: PathBuf,
    },
}

/// Loads the odometry and measurements of an MRCLAM dataset folder into observations.
///
/// See the [module documentation](self) for the semantics. Reads `Barcodes.dat`, and
/// `RobotN_Odometry.dat` and `RobotN_Measurement.dat` of each robot found (both
/// required); with [`MrclamOptions::initial_pose_from_groundtruth`], also the first
/// pose of each `RobotN_Groundtruth.dat`.
pub fn load(dir: &Path, options: &MrclamOptions) -> Result<MrclamDataset, MrclamError> {
    let tick_ns = options.tick_ns;
    if tick_ns <= 0 {
        return Err(MrclamError::BadTick { tick_ns });
    }
    let robots = discover_robots(dir)?;
    let barcodes = read_barcodes(&dir.join(BARCODES_FILE))?;

    // The robots' command files are independent: read them on threads (most of the
    // load time is parsing them), then go on in robot order.
    let read: Vec<_> = std::thread::scope(|scope| {
        let readers: Vec<_> = robots
            .iter()
            .map(|robot| {
                let file = format!("Robot{robot}_Odometry.dat");
                let path = dir.join(&file);
                (file, scope.spawn(move || read_odometry(&path)))
            })
            .collect();
        readers
            .into_iter()
            .map(|(file, reader)| {
                let read = reader
                    .join()
                    .unwrap_or_else(|e| std::panic::resume_unwind(e));
                (file, read)
            })
            .collect()
    });
    let mut odometry = Vec::with_capacity(robots.len());
    for (file, read) in read {
        let (rows, counts) = read?;
        odometry.push((rows, FileCounts { file, counts }));
    }

    let first_ns = odometry
        .iter()
        .filter_map(|(rows, _)| rows.first().map(|r| r.t_ns))
        .min();
    let t0_ns = first_ns.map_or(0, |t| t.div_euclid(tick_ns) * tick_ns);
    let ticks = Ticks { t0_ns, tick_ns };

    let mut observations = Vec::new();
    let mut files = Vec::with_capacity(2 * robots.len());
    let mut unknown_barcodes = BTreeMap::new();
    for (robot, (rows, odo_counts)) in robots.iter().zip(odometry) {
        let mut track = aggregate(robot, &rows, ticks)?;
        let total = observations.len() as u64 + track.observations.len() as u64;
        if total > MAX_OBSERVATIONS {
            return Err(MrclamError::TooManyTicks {
                robot: robot.clone(),
                ticks: total,
                limit: MAX_OBSERVATIONS,
            });
        }
        let file = format!("Robot{robot}_Measurement.dat");
        let counts = read_measurements(
            &dir.join(&file),
            &barcodes,
            ticks,
            &mut track,
            &mut unknown_barcodes,
        )?;
        observations.append(&mut track.observations);
        files.push(odo_counts);
        files.push(FileCounts { file, counts });
    }
    observations.sort_by(|a, b| (a.t_ns, &a.robot).cmp(&(b.t_ns, &b.robot)));

    let mut initial_poses = BTreeMap::new();
    if options.initial_pose_from_groundtruth {
        for robot in &robots {
            let path = dir.join(format!("Robot{robot}_Groundtruth.dat"));
            let mut first = None;
            read_groundtruth_file(&path, robot, &mut |p| {
                first = Some(Pose2::new(p.x, p.y, p.theta));
                false
            })?;
            match first {
                Some(pose) => initial_poses.insert(robot.clone(), pose),
                None => return Err(MrclamError::NoGroundTruth { path }),
            };
        }
    }

    Ok(MrclamDataset {
        observations,
        files,
        unknown_barcodes,
        initial_poses,
        robots,
    })
}

/// Reads every robot's Vicon ground truth, sorted by robot, then time.
///
/// **For evaluation only**: ground truth must never feed what the method learns
/// from. Robots are found as in [`load`] (by their `RobotN_Odometry.dat`), and each
/// needs its `RobotN_Groundtruth.dat`. Any bad line is an error.
pub fn load_groundtruth(dir: &Path) -> Result<Vec<GroundTruthPose>, MrclamError> {
    let mut out = Vec::new();
    for robot in discover_robots(dir)? {
        let path = dir.join(format!("Robot{robot}_Groundtruth.dat"));
        let start = out.len();
        read_groundtruth_file(&path, &robot, &mut |p| {
            out.push(p);
            true
        })?;
        out[start..].sort_by_key(|p| p.t_ns);
    }
    Ok(out)
}

/// Reads the surveyed landmark positions of `Landmark_Groundtruth.dat`: subject
/// number → (x, y) in metres.
///
/// **For evaluation only**: ground truth must never feed what the method learns
/// from. Any bad line is an error.
pub fn load_landmarks(dir: &Path) -> Result<BTreeMap<String, (f64, f64)>, MrclamError> {
    let path = dir.join(LANDMARKS_FILE);
    let mut out = BTreeMap::new();
    let mut bad = None;
    for_each_record(&path, |line, text| {
        let parsed = text.and_then(|text| {
            let [subject, x, y, sx, sy] = columns::<5>(text)
                .map_err(|n| format!("expected 5 columns (subject x y sx sy), found {n}"))?;
            let subject = parse_subject(subject)?;
            let x = table_number(x, "x")?;
            let y = table_number(y, "y")?;
            table_number(sx, "x std-dev")?;
            table_number(sy, "y std-dev")?;
            if out.insert(subject.to_string(), (x, y)).is_some() {
                return Err(format!("subject {subject} listed twice"));
            }
            Ok(())
        });
        match parsed {
            Ok(()) => true,
            Err(what) => {
                bad = Some((line, what));
                false
            }
        }
    })?;
    match bad {
        Some((line, what)) => Err(MrclamError::BadTable { path, line, what }),
        None => Ok(out),
    }
}

/// The robots whose `RobotN_Odometry.dat` is present, N in 1..=5, in subject order.
fn discover_robots(dir: &Path) -> Result<Vec<String>, MrclamError> {
    let entries = std::fs::read_dir(dir).map_err(|source| io_error(dir, source))?;
    let mut subjects = Vec::new();
    for entry in entries {
        let entry = entry.map_err(|source| io_error(dir, source))?;
        let name = entry.file_name();
        let Some(name) = name.to_str() else { continue };
        let Some(n) = name
            .strip_prefix("Robot")
            .and_then(|s| s.strip_suffix("_Odometry.dat"))
        else {
            continue;
        };
        match n.parse::<u32>() {
            Ok(s) if (1..=5).contains(&s) && s.to_string() == n => subjects.push(s),
            _ => {}
        }
    }
    if subjects.is_empty() {
        return Err(MrclamError::NoRobots {
            dir: dir.to_path_buf(),
        });
    }
    subjects.sort_unstable();
    subjects.dedup();
    Ok(subjects.into_iter().map(|s| s.to_string()).collect())
}

fn io_error(path: &Path, source: io::Error) -> MrclamError {
    MrclamError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Calls `f(line_number, text)` for each record line of a file (not header, comment
/// or blank lines), reading it once through a buffer; `text` is `Err` for a line that
/// is not UTF-8. Stops early when `f` returns false.
fn for_each_record(
    path: &Path,
    mut f: impl FnMut(u64, Result<&str, String>) -> bool,
) -> Result<(), MrclamError> {
    let file = File::open(path).map_err(|source| {
        if source.kind() == io::ErrorKind::NotFound {
            MrclamError::MissingFile {
                path: path.to_path_buf(),
            }
        } else {
            io_error(path, source)
        }
    })?;
    let mut reader = BufReader::with_capacity(1 << 16, file);
    let mut buf = Vec::with_capacity(128);
    let mut line = 0u64;
    loop {
        buf.clear();
        let n = reader
            .read_until(b'\n', &mut buf)
            .map_err(|source| io_error(path, source))?;
        if n == 0 {
            return Ok(());
        }
        line += 1;
        let text = match std::str::from_utf8(&buf) {
            Ok(text) => {
                let trimmed = text.trim_start();
                if trimmed.is_empty() || trimmed.starts_with('#') {
                    continue;
                }
                Ok(trimmed)
            }
            Err(_) => Err("not UTF-8".to_string()),
        };
        if !f(line, text) {
            return Ok(());
        }
    }
}

/// The first `N` whitespace-separated columns of a line, or the number found if it
/// is not exactly `N`.
fn columns<const N: usize>(line: &str) -> Result<[&str; N], usize> {
    let mut out = [""; N];
    let mut n = 0;
    for token in line.split_ascii_whitespace() {
        if let Some(slot) = out.get_mut(n) {
            *slot = token;
        }
        n += 1;
    }
    if n == N {
        Ok(out)
    } else {
        Err(n)
    }
}

/// Parses non-negative decimal seconds such as `1248272272.841` to nanoseconds,
/// exactly: the integer part and up to nine fraction digits are read as integers
/// (further fraction digits must be zeros). `None` if the string is not such a
/// number or overflows `i64`.
fn parse_time_ns(s: &str) -> Option<i64> {
    let (int, frac) = s.split_once('.').unwrap_or((s, ""));
    if int.is_empty() && frac.is_empty() {
        return None;
    }
    let mut secs: i64 = 0;
    for b in int.bytes() {
        if !b.is_ascii_digit() {
            return None;
        }
        secs = secs.checked_mul(10)?.checked_add(i64::from(b - b'0'))?;
    }
    let mut frac_ns: i64 = 0;
    for (i, b) in frac.bytes().enumerate() {
        if !b.is_ascii_digit() {
            return None;
        }
        if i < 9 {
            frac_ns = frac_ns * 10 + i64::from(b - b'0');
        } else if b != b'0' {
            return None;
        }
    }
    for _ in frac.len().min(9)..9 {
        frac_ns *= 10;
    }
    secs.checked_mul(1_000_000_000)?.checked_add(frac_ns)
}

/// A subject or barcode number.
fn parse_subject(s: &str) -> Result<u32, String> {
    s.parse::<u32>()
        .map_err(|_| format!("`{s}` is not a subject number"))
}

/// A number of a table that must be clean.
fn table_number(s: &str, field: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(x) if x.is_finite() => Ok(x),
        Ok(_) => Err(format!("{field} `{s}` is not finite")),
        Err(_) => Err(format!("{field} `{s}` is not a number")),
    }
}

/// A number of an odometry or measurement row.
fn row_number(s: &str, field: &str, line: u64) -> Result<f64, RejectReason> {
    match s.parse::<f64>() {
        Ok(x) if x.is_finite() => Ok(x),
        Ok(_) => Err(RejectReason::NonFinite {
            field: field.to_string(),
        }),
        Err(_) => Err(malformed(line, format!("{field} `{s}` is not a number"))),
    }
}

fn row_time(s: &str, line: u64) -> Result<i64, RejectReason> {
    parse_time_ns(s).ok_or_else(|| {
        malformed(
            line,
            format!("time `{s}` is not non-negative decimal seconds"),
        )
    })
}

fn malformed(line: u64, what: impl std::fmt::Display) -> RejectReason {
    RejectReason::Malformed {
        what: format!("line {line}: {what}"),
    }
}

/// `Barcodes.dat`: barcode → subject.
fn read_barcodes(path: &Path) -> Result<BTreeMap<u32, u32>, MrclamError> {
    let mut by_barcode = BTreeMap::new();
    let mut subjects = BTreeMap::new();
    let mut bad = None;
    for_each_record(path, |line, text| {
        let parsed = text.and_then(|text| {
            let [subject, barcode] = columns::<2>(text)
                .map_err(|n| format!("expected 2 columns (subject barcode), found {n}"))?;
            let subject = parse_subject(subject)?;
            let barcode = parse_subject(barcode)?;
            if let Some(other) = by_barcode.insert(barcode, subject) {
                return Err(format!(
                    "barcode {barcode} belongs to subjects {other} and {subject}"
                ));
            }
            if subjects.insert(subject, barcode).is_some() {
                return Err(format!("subject {subject} listed twice"));
            }
            Ok(())
        });
        match parsed {
            Ok(()) => true,
            Err(what) => {
                bad = Some((line, what));
                false
            }
        }
    })?;
    match bad {
        Some((line, what)) => Err(MrclamError::BadTable {
            path: path.to_path_buf(),
            line,
            what,
        }),
        None => Ok(by_barcode),
    }
}

/// One accepted odometry row: its command holds from `t_ns` until the next row.
#[derive(Clone, Copy, Debug, PartialEq)]
struct OdometryRow {
    t_ns: i64,
    v: f64,
    omega: f64,
}

/// Reads one odometry file into strictly increasing rows. Of rows sharing a time
/// stamp the last is kept (the earlier ones would hold for no time) and each earlier
/// one is counted as [`RejectReason::DuplicateTimestamp`].
fn read_odometry(path: &Path) -> Result<(Vec<OdometryRow>, RejectCounts), MrclamError> {
    let mut rows: Vec<OdometryRow> = Vec::new();
    let mut counts = RejectCounts::default();
    for_each_record(path, |line, text| {
        let parsed = text.map_err(|what| malformed(line, what)).and_then(|text| {
            let [t, v, omega] = columns::<3>(text).map_err(|n| {
                malformed(
                    line,
                    format!("expected 3 columns (time v omega), found {n}"),
                )
            })?;
            Ok(OdometryRow {
                t_ns: row_time(t, line)?,
                v: row_number(v, "v", line)?,
                omega: row_number(omega, "omega", line)?,
            })
        });
        match parsed {
            Err(reason) => counts.reject(&reason),
            Ok(row) => match rows.last_mut() {
                Some(last) if row.t_ns < last.t_ns => {
                    counts.reject(&RejectReason::TimeWentBackwards)
                }
                Some(last) if row.t_ns == last.t_ns => {
                    *last = row;
                    counts.reject(&RejectReason::DuplicateTimestamp);
                }
                _ => {
                    rows.push(row);
                    counts.accept();
                }
            },
        }
        true
    })?;
    Ok((rows, counts))
}

/// The tick grid shared by all robots.
#[derive(Clone, Copy, Debug)]
struct Ticks {
    t0_ns: i64,
    tick_ns: i64,
}

impl Ticks {
    /// The tick whose interval holds `t_ns`; `None` before `t0`.
    fn index(self, t_ns: i64) -> Option<i64> {
        t_ns.checked_sub(self.t0_ns)
            .filter(|d| *d >= 0)
            .map(|d| d / self.tick_ns)
    }

    /// The start of tick `k` (which holds some time stamp, so it fits).
    fn start(self, k: i64) -> i64 {
        self.t0_ns.saturating_add(k.saturating_mul(self.tick_ns))
    }
}

/// One robot's observations, tick `first_tick` onwards.
struct Track {
    observations: Vec<Observation>,
    first_tick: i64,
}

/// Aggregates a robot's odometry rows into tick commands that keep their integral.
fn aggregate(robot: &str, rows: &[OdometryRow], ticks: Ticks) -> Result<Track, MrclamError> {
    let (Some(first), Some(last)) = (rows.first(), rows.last()) else {
        return Ok(Track {
            observations: Vec::new(),
            first_tick: 0,
        });
    };
    // Rows are never before t0 (the earliest first row of all robots, floored).
    let first_tick = ticks.index(first.t_ns).unwrap_or(0);
    let last_tick = ticks.index(last.t_ns).unwrap_or(0);
    let n = (last_tick - first_tick) as u64 + 1;
    if n > MAX_OBSERVATIONS {
        return Err(MrclamError::TooManyTicks {
            robot: robot.to_string(),
            ticks: n,
            limit: MAX_OBSERVATIONS,
        });
    }
    // ∫v dt and ∫ω dt per tick, in m·ns and rad·ns.
    let mut v_ns = vec![0.0f64; n as usize];
    let mut omega_ns = vec![0.0f64; n as usize];
    for pair in rows.windows(2) {
        let [row, next] = pair else { continue };
        let mut a = row.t_ns;
        let mut k = ticks.index(a).unwrap_or(0);
        while a < next.t_ns {
            let end = next.t_ns.min(ticks.start(k).saturating_add(ticks.tick_ns));
            let dt = (end - a) as f64;
            let i = (k - first_tick) as usize;
            if let (Some(v), Some(w)) = (v_ns.get_mut(i), omega_ns.get_mut(i)) {
                *v += row.v * dt;
                *w += row.omega * dt;
            }
            a = end;
            k += 1;
        }
    }
    let tick = ticks.tick_ns as f64;
    let observations = v_ns
        .iter()
        .zip(&omega_ns)
        .enumerate()
        .map(|(i, (v, w))| {
            let mut obs = Observation::new(robot, ticks.start(first_tick + i as i64));
            obs.command = Some(Command {
                v: v / tick,
                omega: w / tick,
            });
            obs
        })
        .collect();
    Ok(Track {
        observations,
        first_tick,
    })
}

/// What a sighting's subject number is.
fn kind_of_subject(subject: u32) -> ObjectKind {
    match subject {
        1..=5 => ObjectKind::Robot,
        6..=20 => ObjectKind::Landmark,
        _ => ObjectKind::Other,
    }
}

/// Reads one measurement file, attaching each sighting to its robot's tick.
fn read_measurements(
    path: &Path,
    barcodes: &BTreeMap<u32, u32>,
    ticks: Ticks,
    track: &mut Track,
    unknown_barcodes: &mut BTreeMap<String, u64>,
) -> Result<RejectCounts, MrclamError> {
    let mut counts = RejectCounts::default();
    let mut last_ns: Option<i64> = None;
    for_each_record(path, |line, text| {
        let parsed = text.map_err(|what| malformed(line, what)).and_then(|text| {
            let [t, barcode, range, bearing] = columns::<4>(text).map_err(|n| {
                malformed(
                    line,
                    format!("expected 4 columns (time barcode range bearing), found {n}"),
                )
            })?;
            let t_ns = row_time(t, line)?;
            let barcode = barcode
                .parse::<u32>()
                .map_err(|_| malformed(line, format!("barcode `{barcode}` is not a number")))?;
            let range_m = row_number(range, "range_m", line)?;
            let bearing_rad = row_number(bearing, "bearing_rad", line)?;
            if last_ns.is_some_and(|last| t_ns < last) {
                return Err(RejectReason::TimeWentBackwards);
            }
            last_ns = Some(t_ns);
            let Some(&subject) = barcodes.get(&barcode) else {
                let barcode = barcode.to_string();
                *unknown_barcodes.entry(barcode.clone()).or_default() += 1;
                return Err(RejectReason::UnknownBarcode { barcode });
            };
            let obs = ticks
                .index(t_ns)
                .and_then(|k| usize::try_from(k - track.first_tick).ok())
                .and_then(|i| track.observations.get_mut(i))
                .ok_or_else(|| RejectReason::Malformed {
                    what: "time outside the robot's odometry ticks".to_string(),
                })?;
            obs.detections.push(Detection {
                object_id: subject.to_string(),
                kind: kind_of_subject(subject),
                measurement: Measurement::RangeBearing {
                    range_m,
                    bearing_rad,
                },
            });
            Ok(())
        });
        match parsed {
            Ok(()) => counts.accept(),
            Err(reason) => counts.reject(&reason),
        }
        true
    })?;
    Ok(counts)
}

/// Reads one ground-truth file, calling `f` with each pose until it returns false.
fn read_groundtruth_file(
    path: &Path,
    robot: &str,
    f: &mut dyn FnMut(GroundTruthPose) -> bool,
) -> Result<(), MrclamError> {
    let mut bad = None;
    for_each_record(path, |line, text| {
        let parsed = text.and_then(|text| {
            let [t, x, y, theta] = columns::<4>(text)
                .map_err(|n| format!("expected 4 columns (time x y theta), found {n}"))?;
            Ok(GroundTruthPose {
                robot: robot.to_string(),
                t_ns: parse_time_ns(t)
                    .ok_or_else(|| format!("time `{t}` is not non-negative decimal seconds"))?,
                x: table_number(x, "x")?,
                y: table_number(y, "y")?,
                theta: table_number(theta, "theta")?,
            })
        });
        match parsed {
            Ok(pose) => f(pose),
            Err(what) => {
                bad = Some((line, what));
                false
            }
        }
    })?;
    match bad {
        Some((line, what)) => Err(MrclamError::BadTable {
            path: path.to_path_buf(),
            line,
            what,
        }),
        None => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicU64, Ordering};

    /// A scratch folder under the system temp dir, removed on drop.
    struct Scratch(PathBuf);

    impl Scratch {
        fn new(tag: &str) -> Self {
            static NEXT: AtomicU64 = AtomicU64::new(0);
            let nanos = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .unwrap()
                .as_nanos();
            let dir = std::env::temp_dir().join(format!(
                "jointplan-mrclam-{tag}-{}-{nanos}-{}",
                std::process::id(),
                NEXT.fetch_add(1, Ordering::Relaxed)
            ));
            std::fs::create_dir_all(&dir).unwrap();
            Scratch(dir)
        }

        fn write(&self, name: &str, body: &str) {
            std::fs::write(self.0.join(name), body).unwrap();
        }
    }

    impl Drop for Scratch {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    const HEADER: &str = "# UTIAS Multi-Robot Cooperative Localization and Mapping Dataset\n\
                          # Time [s]    ...\n";

    const BARCODES: &str = "# Barcode Data Fomat:\n# Subject #    Barcode #\n  1 \t 5 \n  2 \t 14 \n  6 \t 63 \n  7 \t 81 \n";

    /// Two robots; robot 1 with uneven odometry, robot 2 short.
    fn tiny_dataset(s: &Scratch) {
        s.write(BARCODES_FILE, BARCODES);
        s.write(
            "Robot1_Odometry.dat",
            &format!(
                "{HEADER}100.100 \t 0.2 \t 0.1\n100.333 \t 0.5 \t -0.3\n100.900 \t 0.1 \t 0.7\n\
                 101.250 \t 0.3 \t 0.2\n101.251 \t 0.0 \t 0.0\n102.020 \t 0.4 \t 1.0\n"
            ),
        );
        s.write(
            "Robot1_Measurement.dat",
            &format!(
                "{HEADER}100.200 \t 63 \t 1.5 \t 0.1\n100.200 \t 81 \t 2.5 \t -0.2\n\
                 100.200 \t 14 \t 0.9 \t 0.3\n100.600 \t 34 \t 3.0 \t 0.0\n\
                 101.700 \t 52 \t 3.0 \t 0.0\n101.800 \t 34 \t 3.0 \t 0.0\n"
            ),
        );
        s.write(
            "Robot2_Odometry.dat",
            &format!("{HEADER}100.700 \t 0.1 \t 0.0\n101.100 \t 0.2 \t 0.1\n"),
        );
        s.write(
            "Robot2_Measurement.dat",
            &format!("{HEADER}100.800 \t 5 \t 1.0 \t 0.0\n"),
        );
    }

    /// ∫v dt and ∫ω dt of raw rows, each holding until the next, in m and rad.
    fn raw_integrals(rows: &[OdometryRow]) -> (f64, f64) {
        rows.windows(2).fold((0.0, 0.0), |(v, w), p| {
            let dt = (p[1].t_ns - p[0].t_ns) as f64 * 1e-9;
            (v + p[0].v * dt, w + p[0].omega * dt)
        })
    }

    /// ∫v dt and ∫ω dt of tick commands held over whole ticks.
    fn tick_integrals(observations: &[Observation], robot: &str, tick_ns: i64) -> (f64, f64) {
        let tick_s = tick_ns as f64 * 1e-9;
        observations
            .iter()
            .filter(|o| o.robot == robot)
            .fold((0.0, 0.0), |(v, w), o| {
                let c = o.command.unwrap();
                (v + c.v * tick_s, w + c.omega * tick_s)
            })
    }

    fn assert_rel(a: f64, b: f64, scale: f64) {
        assert!(
            (a - b).abs() <= 1e-9 * scale.abs().max(1e-300),
            "{a} vs {b} (scale {scale})"
        );
    }

    #[test]
    fn time_strings_parse_exactly() {
        assert_eq!(
            parse_time_ns("1248272272.841"),
            Some(1_248_272_272_841_000_000)
        );
        assert_eq!(
            parse_time_ns("1248446182.116"),
            Some(1_248_446_182_116_000_000)
        );
        assert_eq!(parse_time_ns("0.000000001"), Some(1));
        assert_eq!(parse_time_ns("12"), Some(12_000_000_000));
        assert_eq!(parse_time_ns("12."), Some(12_000_000_000));
        assert_eq!(parse_time_ns(".5"), Some(500_000_000));
        assert_eq!(parse_time_ns("1.1234567890"), Some(1_123_456_789));
        assert_eq!(parse_time_ns("1.1234567891"), None);
        for bad in [
            "",
            ".",
            "-1.0",
            "1e9",
            "1.2.3",
            "abc",
            "1,5",
            "99999999999.0",
        ] {
            assert_eq!(parse_time_ns(bad), None, "{bad}");
        }
        // Through f64 nanoseconds this cannot come out exact.
        assert_ne!((1248272272.841f64 * 1e9) as i64, 1_248_272_272_841_000_000);
    }

    #[test]
    fn aggregation_keeps_the_integral() {
        let s = Scratch::new("integral");
        tiny_dataset(&s);
        let data = load(&s.0, &MrclamOptions::default()).unwrap();
        assert_eq!(data.robots, ["1", "2"]);
        for robot in ["1", "2"] {
            let (rows, _) = read_odometry(&s.0.join(format!("Robot{robot}_Odometry.dat"))).unwrap();
            let (rv, rw) = raw_integrals(&rows);
            let (tv, tw) = tick_integrals(&data.observations, robot, DEFAULT_TICK_NS);
            assert_rel(tv, rv, rv);
            assert_rel(tw, rw, rw);
        }
        // t0 = 100.0 s; robot 1 spans ticks 0..=4 (100.0 to 102.0), robot 2 ticks 1..=2.
        let times = |r: &str| -> Vec<i64> {
            data.observations
                .iter()
                .filter(|o| o.robot == r)
                .map(|o| o.t_ns)
                .collect()
        };
        let s_ns = 1_000_000_000i64;
        assert_eq!(
            times("1"),
            [100, 100, 101, 101, 102]
                .iter()
                .zip([0, 5, 0, 5, 0])
                .map(|(s, h)| s * s_ns + h * 100_000_000)
                .collect::<Vec<_>>()
        );
        assert_eq!(times("2"), [100 * s_ns + 500_000_000, 101 * s_ns]);
        // Tick 0 of robot 1: 0.2 m/s over [100.1, 100.333), 0.5 m/s over [100.333, 100.5).
        let c = data.observations[0].command.unwrap();
        assert!((c.v - (0.2 * 0.233 + 0.5 * 0.167) / 0.5).abs() < 1e-12);
        assert!((c.omega - (0.1 * 0.233 - 0.3 * 0.167) / 0.5).abs() < 1e-12);
        // The last tick holds the tail of a standing row and the last row, which holds
        // for no time.
        let last = data.observations.iter().rfind(|o| o.robot == "1").unwrap();
        assert_eq!(last.command, Some(Command { v: 0.0, omega: 0.0 }));
        // Sorted by (t_ns, robot), no poses.
        assert!(data
            .observations
            .windows(2)
            .all(|w| (w[0].t_ns, &w[0].robot) < (w[1].t_ns, &w[1].robot)));
        assert!(data.observations.iter().all(|o| o.pose.is_none()));
        assert!(data.initial_poses.is_empty());
    }

    #[test]
    fn unknown_barcodes_are_counted_and_shared_stamps_kept() {
        let s = Scratch::new("barcodes");
        tiny_dataset(&s);
        let data = load(&s.0, &MrclamOptions::default()).unwrap();
        assert_eq!(
            data.unknown_barcodes,
            BTreeMap::from([("34".to_string(), 2), ("52".to_string(), 1)])
        );
        let meas = &data.files[1];
        assert_eq!(meas.file, "Robot1_Measurement.dat");
        assert_eq!(meas.counts.read(), 6);
        assert_eq!(meas.counts.accepted(), 3);
        assert_eq!(meas.counts.by_reason()["unknown barcode 34"], 2);
        assert_eq!(meas.counts.by_reason()["unknown barcode 52"], 1);
        // All three sightings at 100.200 s land in robot 1's first tick.
        let first = &data.observations[0];
        assert_eq!(first.robot, "1");
        let seen: Vec<(&str, ObjectKind)> = first
            .detections
            .iter()
            .map(|d| (d.object_id.as_str(), d.kind))
            .collect();
        assert_eq!(
            seen,
            [
                ("6", ObjectKind::Landmark),
                ("7", ObjectKind::Landmark),
                ("2", ObjectKind::Robot)
            ]
        );
        assert_eq!(
            first.detections[1].measurement,
            Measurement::RangeBearing {
                range_m: 2.5,
                bearing_rad: -0.2
            }
        );
        // Robot 2 saw robot 1 (barcode 5) in its tick 100.5 s.
        let r2 = data.observations.iter().find(|o| o.robot == "2").unwrap();
        assert_eq!(r2.detections[0].object_id, "1");
        let detections: usize = data.observations.iter().map(|o| o.detections.len()).sum();
        let accepted: u64 = data.files[1].counts.accepted() + data.files[3].counts.accepted();
        assert_eq!(detections as u64, accepted);
        // The duplicate-free odometry file accepts every row.
        assert_eq!(data.files[0].counts.accepted(), 6);
    }

    #[test]
    fn malformed_lines_are_counted_with_reasons() {
        let s = Scratch::new("malformed");
        s.write(BARCODES_FILE, BARCODES);
        s.write(
            "Robot1_Odometry.dat",
            &format!(
                "{HEADER}10.0 0.1 0.0\n\n   # an indented comment\n10.5 0.1\n10.6 nan 0.0\n\
                 10.7 0.1 inf\n10.8 x 0.0\n1e1 0.1 0.0\n9.5 0.1 0.0\n11.0 0.2 0.0\n\
                 11.0 0.3 0.0\n11.5 0.1 0.0 9\n12.0 0.0 0.0\r\n"
            ),
        );
        let mut meas = format!(
            "{HEADER}10.1 63 1.0 0.0\n10.1 63 1.0\n10.2 sixty 1.0 0.0\n10.3 63 NaN 0.0\n\
             10.05 63 1.0 0.0\n10.4 99 1.0 0.0\n30.0 63 1.0 0.0\n"
        )
        .into_bytes();
        meas.extend_from_slice(b"10.4 63 \xff 0.0\n");
        std::fs::write(s.0.join("Robot1_Measurement.dat"), meas).unwrap();

        let data = load(&s.0, &MrclamOptions::default()).unwrap();
        let odo = &data.files[0].counts;
        assert_eq!(odo.read(), 11, "{odo}");
        assert_eq!(odo.read(), odo.accepted() + odo.rejected());
        assert_eq!(odo.accepted(), 3, "{odo}");
        let r = odo.by_reason();
        assert_eq!(
            r["malformed: line 6: expected 3 columns (time v omega), found 2"],
            1
        );
        assert_eq!(r["non-finite v"], 1);
        assert_eq!(r["non-finite omega"], 1);
        assert_eq!(r["malformed: line 9: v `x` is not a number"], 1);
        assert_eq!(
            r["malformed: line 10: time `1e1` is not non-negative decimal seconds"],
            1
        );
        assert_eq!(r["time went backwards"], 1);
        assert_eq!(r["duplicate time stamp"], 1);
        assert_eq!(
            r["malformed: line 14: expected 3 columns (time v omega), found 4"],
            1
        );
        // The later of the two rows at 11.0 s is in force over [11.0, 12.0).
        let ticks: Vec<Command> = data
            .observations
            .iter()
            .map(|o| o.command.unwrap())
            .collect();
        assert_eq!(ticks.len(), 5);
        assert!((ticks[2].v - 0.3).abs() < 1e-12 && (ticks[3].v - 0.3).abs() < 1e-12);

        let m = &data.files[1].counts;
        assert_eq!(m.read(), 8, "{m}");
        assert_eq!(m.accepted(), 1, "{m}");
        let r = m.by_reason();
        assert_eq!(
            r["malformed: line 4: expected 4 columns (time barcode range bearing), found 3"],
            1
        );
        assert_eq!(r["malformed: line 5: barcode `sixty` is not a number"], 1);
        assert_eq!(r["non-finite range_m"], 1);
        assert_eq!(r["time went backwards"], 1);
        assert_eq!(r["unknown barcode 99"], 1);
        assert_eq!(r["malformed: time outside the robot's odometry ticks"], 1);
        assert_eq!(r["malformed: line 10: not UTF-8"], 1);
        assert_eq!(data.unknown_barcodes["99"], 1);
    }

    #[test]
    fn errors_are_structured() {
        let s = Scratch::new("errors");
        assert!(matches!(
            load(&s.0, &MrclamOptions::default()),
            Err(MrclamError::NoRobots { .. })
        ));
        s.write("Robot1_Odometry.dat", "10.0 0.1 0.0\n");
        assert!(matches!(
            load(&s.0, &MrclamOptions::default()),
            Err(MrclamError::MissingFile { path }) if path.ends_with(BARCODES_FILE)
        ));
        s.write(BARCODES_FILE, "1 5\n2 5\n");
        assert!(matches!(
            load(&s.0, &MrclamOptions::default()),
            Err(MrclamError::BadTable { line: 2, .. })
        ));
        s.write(BARCODES_FILE, BARCODES);
        assert!(matches!(
            load(&s.0, &MrclamOptions::default()),
            Err(MrclamError::MissingFile { path }) if path.ends_with("Robot1_Measurement.dat")
        ));
        s.write("Robot1_Measurement.dat", "");
        let bad_tick = MrclamOptions {
            tick_ns: 0,
            ..MrclamOptions::default()
        };
        assert!(matches!(
            load(&s.0, &bad_tick),
            Err(MrclamError::BadTick { tick_ns: 0 })
        ));
        s.write("Robot1_Odometry.dat", "10.0 0.1 0.0\n99999999.0 0.1 0.0\n");
        let tiny_tick = MrclamOptions {
            tick_ns: 1,
            ..MrclamOptions::default()
        };
        assert!(matches!(
            load(&s.0, &tiny_tick),
            Err(MrclamError::TooManyTicks { .. })
        ));
        let with_truth = MrclamOptions {
            initial_pose_from_groundtruth: true,
            ..MrclamOptions::default()
        };
        s.write("Robot1_Odometry.dat", "10.0 0.1 0.0\n");
        assert!(matches!(
            load(&s.0, &with_truth),
            Err(MrclamError::MissingFile { path }) if path.ends_with("Robot1_Groundtruth.dat")
        ));
        s.write("Robot1_Groundtruth.dat", "# nothing\n");
        assert!(matches!(
            load(&s.0, &with_truth),
            Err(MrclamError::NoGroundTruth { .. })
        ));
        s.write(
            "Robot1_Groundtruth.dat",
            "9.0 1.5 -2.0 0.25\n9.5 1.6 -2.0 0.25\n",
        );
        let data = load(&s.0, &with_truth).unwrap();
        assert_eq!(data.initial_poses["1"], Pose2::new(1.5, -2.0, 0.25));
        assert!(data.observations.iter().all(|o| o.pose.is_none()));
        s.write(
            "Robot1_Groundtruth.dat",
            "9.0 1.5 -2.0 0.25\n9.5 1.6 oops 0.25\n",
        );
        assert!(matches!(
            load_groundtruth(&s.0),
            Err(MrclamError::BadTable { line: 2, .. })
        ));
        s.write(
            LANDMARKS_FILE,
            "# x\n 6 0.5 -4.25 0.0 0.0\n 7 0.75 1.0 0.0 0.0\n",
        );
        assert_eq!(
            load_landmarks(&s.0).unwrap(),
            BTreeMap::from([
                ("6".to_string(), (0.5, -4.25)),
                ("7".to_string(), (0.75, 1.0))
            ])
        );
    }

    fn dataset7() -> Option<PathBuf> {
        let dir = PathBuf::from(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../shared/datasets/mrclam/MRCLAM_Dataset7"
        ));
        if dir.is_dir() {
            return Some(dir);
        }
        if std::env::var("CI").as_deref() == Ok("true") {
            panic!(
                "MRCLAM Dataset 7 is missing at {} (CI must have it)",
                dir.display()
            );
        }
        eprintln!(
            "\n*** SKIP: MRCLAM Dataset 7 is missing at {}; its tests did not run ***\n",
            dir.display()
        );
        None
    }

    fn record_lines(path: &Path) -> u64 {
        std::fs::read_to_string(path)
            .unwrap()
            .lines()
            .filter(|l| {
                let l = l.trim();
                !l.is_empty() && !l.starts_with('#')
            })
            .count() as u64
    }

    #[test]
    fn dataset7_loads_and_reconciles() {
        let Some(dir) = dataset7() else { return };
        let start = std::time::Instant::now();
        let data = load(&dir, &MrclamOptions::default()).unwrap();
        let elapsed = start.elapsed();
        eprintln!("MRCLAM Dataset 7 loaded in {elapsed:?}");
        assert_eq!(data.robots, ["1", "2", "3", "4", "5"]);
        assert_eq!(data.files.len(), 10);
        for f in &data.files {
            let lines = record_lines(&dir.join(&f.file));
            eprintln!("{}: {} lines; {}", f.file, lines, f.counts);
            assert_eq!(f.counts.read(), lines, "{}", f.file);
            assert_eq!(f.counts.read(), f.counts.accepted() + f.counts.rejected());
        }
        // Barcodes 34 and 52 map to no subject in Dataset 7.
        eprintln!("unknown barcodes: {:?}", data.unknown_barcodes);
        assert_eq!(
            data.unknown_barcodes,
            BTreeMap::from([("34".to_string(), 1), ("52".to_string(), 8)])
        );
        let unknown_rejections: u64 = data
            .files
            .iter()
            .flat_map(|f| f.counts.by_reason())
            .filter(|(k, _)| k.starts_with("unknown barcode"))
            .map(|(_, n)| n)
            .sum();
        assert_eq!(unknown_rejections, 9);
        let accepted_measurements: u64 = data
            .files
            .iter()
            .filter(|f| f.file.ends_with("_Measurement.dat"))
            .map(|f| f.counts.accepted())
            .sum();
        let detections: usize = data.observations.iter().map(|o| o.detections.len()).sum();
        assert_eq!(detections as u64, accepted_measurements);
        eprintln!(
            "{} observations, {} detections",
            data.observations.len(),
            detections
        );
        assert!(data
            .observations
            .windows(2)
            .all(|w| (w[0].t_ns, &w[0].robot) < (w[1].t_ns, &w[1].robot)));
        assert!(data.observations.iter().all(|o| o.pose.is_none()));
        assert!(data
            .observations
            .iter()
            .flat_map(|o| &o.detections)
            .any(|d| d.kind == ObjectKind::Robot));
        for robot in &data.robots {
            let (rows, _) = read_odometry(&dir.join(format!("Robot{robot}_Odometry.dat"))).unwrap();
            let (rv, rw) = raw_integrals(&rows);
            let (tv, tw) = tick_integrals(&data.observations, robot, DEFAULT_TICK_NS);
            let abs_w: f64 = rows
                .windows(2)
                .map(|p| (p[0].omega * (p[1].t_ns - p[0].t_ns) as f64 * 1e-9).abs())
                .sum();
            assert_rel(tv, rv, rv);
            assert_rel(tw, rw, abs_w);
        }
    }

    #[test]
    fn dataset7_ground_truth_for_evaluation() {
        let Some(dir) = dataset7() else { return };
        let with_truth = MrclamOptions {
            initial_pose_from_groundtruth: true,
            ..MrclamOptions::default()
        };
        let data = load(&dir, &with_truth).unwrap();
        assert_eq!(data.initial_poses.len(), 5);
        assert_eq!(
            data.initial_poses["1"],
            Pose2::new(2.2139091, 4.2288659, -1.7634)
        );
        let truth = load_groundtruth(&dir).unwrap();
        let rows: u64 = (1..=5)
            .map(|n| record_lines(&dir.join(format!("Robot{n}_Groundtruth.dat"))))
            .sum();
        assert_eq!(truth.len() as u64, rows);
        let landmarks = load_landmarks(&dir).unwrap();
        assert_eq!(landmarks.len(), 15);
        assert_eq!(landmarks["6"], (0.5884266, -4.28209684));
    }
}
