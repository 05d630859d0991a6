//! The search-and-rescue demonstration simulator.
//!
//! Two (or more) Pioneer-like differential-drive robots, each driven by a simulated
//! teleoperator, leave the base (area 1) through a corridor, one turning left and
//! the other right; they search area 2 for a box; the robot that sees it drives to
//! a push slot behind it and tells its mate, who comes too; the first to arrive
//! waits; both push the box together into area 3 (it moves only while two robots
//! push it); then both drive back and dock in the base. Every robot logs an
//! [`Observation`] every tick (0.5 s): drifting odometry, the command in force,
//! joystick, fiducial detections, laser and sonar. The teleoperator's behaviour
//! state at each tick is the ground truth ([`TruthRow`]), kept apart from the
//! observations.
//!
//! # World layout
//!
//! The arena is 20 m × 12 m (see `world.rs` for a sketch), world frame in metres:
//!
//! | area            | x           | y          |
//! |-----------------|-------------|------------|
//! | bounds          | 0 .. 20     | 0 .. 12    |
//! | 1 base          | 0.5 .. 3.5  | 3 .. 9     |
//! | corridor        | 4 .. 7      | 4.75 .. 7.25 |
//! | 2 search        | 7.5 .. 14.5 | 0.5 .. 11.5 |
//! | 3 destination   | 16.5 .. 19.5| 3.5 .. 8.5 |
//!
//! Robots start at (2.2, 7) and (2.2, 5) heading east; the one at y = 7 turns left
//! (north) out of the corridor, and the seed decides whether that is `r1` or `r2`.
//! The box (0.6 m square) is placed by the seed in x 9.6..13.2, 1.2..4 m north or
//! south of the corridor's axis. The base marker `base` is on a post at (1.4, 6);
//! landmarks `lm1`..`lm6` are on the corridor walls, on the search-room side of the
//! x = 7 wall, and on posts at (11.2, 0.4) and (11.2, 11.6).
//!
//! With `boxes: M` the arena stacks M such 12 m bands in y (height 12·M), each with
//! its own corridor, box (`box1`..`boxM`), base marker (`base`, `base2`, ...) and
//! landmarks, in one shared base room and search room; the [`TaskMap`] keeps one
//! base, one search and one destination area that span every band. Robots `r1`,
//! `r2` work band 1, `r3`, `r4` band 2, and so on; robots beyond `2·M` (at most
//! `4·M` in all) join the bands in turn as extra searchers, who dock once their
//! band's box is found.
//!
//! # Exact trial lengths
//!
//! `trial: Some(1..=4)` gives exactly 502, 534, 729 or 425 observations per robot,
//! like the four recorded trials. The seed still draws the box, the routes, the
//! speeds and all noise; the run is then tuned (module `fit`): the finder's search
//! distance sets when the box reaches the destination, and the docking speed sets
//! when the last robot reaches its dock point, 2 to 6 ticks before the end; the
//! final ticks are a slow docking creep inside the base. A seed that cannot be fitted
//! is retried with derived seeds, deterministically. Without a trial the run ends 4
//! ticks after the last robot docks.
//!
//! # Examples
//!
//! ```
//! use jointplan_datasets::sim::{simulate, SimConfig};
//!
//! let sim = simulate(&SimConfig::trial(4, 7)).unwrap();
//! assert_eq!(sim.observations.len(), 2 * 425);
//! assert_eq!(sim.truth.len(), sim.observations.len());
//! assert!(sim.task.base.contains(2.2, 7.0));
//! ```

mod buckets;
mod engine;
mod fit;
mod robot;
mod scenario;
mod sensors;
mod truth;
mod world;

pub use truth::{read_truth_csv, write_truth_csv, TruthRow, TRUTH_CSV_HEADER};

use crate::rng::mix;
use engine::{BoxMove, Engine, Frame, Knobs};
use jointplan_schemas::{Observation, TaskMap};
use scenario::{Scenario, Shape};

/// Observations per robot of the four recorded trials.
pub const TRIAL_OBSERVATIONS: [usize; 4] = [502, 534, 729, 425];

/// 2010-01-01T00:00:00Z in ns since the Unix epoch: the default start time.
pub const DEFAULT_START_NS: i64 = 1_262_304_000_000_000_000;

/// Default logging period: 0.5 s.
pub const DEFAULT_TICK_NS: i64 = 500_000_000;

/// Runs that do not finish within this much simulated time are errors, s.
const MAX_DURATION_S: f64 = 7200.0;

/// Seeds tried per run: the given one, then derived ones.
const MAX_ATTEMPTS: u32 = 8;

/// Teleoperators' base cruise speed for each trial, m/s (slower for the long trial).
const TRIAL_SPEED: [f64; 4] = [0.36, 0.35, 0.27, 0.38];

/// Cruise speed without a trial, m/s.
const FREE_SPEED: f64 = 0.36;

/// Errors of the simulator and of truth CSV reading.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SimError {
    /// The trial number is not 1..=4.
    #[error("unknown trial {trial} (trials are 1 to 4)")]
    UnknownTrial {
        /// The trial asked for.
        trial: u8,
    },
    /// The team cannot do the task: it needs 1 to 1000 boxes and 2 to 4 robots per box.
    #[error(
        "{robots} robots cannot push {boxes} boxes (need 1..=1000 boxes and 2..=4 robots per box)"
    )]
    TeamSize {
        /// Robots asked for.
        robots: usize,
        /// Boxes asked for.
        boxes: usize,
    },
    /// The logging period is outside 50 ms ..= 10 s.
    #[error("tick of {tick_ns} ns is outside 50 ms ..= 10 s")]
    BadTick {
        /// The period asked for, ns.
        tick_ns: i64,
    },
    /// Time stamps would overflow i64 nanoseconds.
    #[error("time stamps overflow: start {start_ns} ns plus {ticks} ticks of {tick_ns} ns")]
    TimeOverflow {
        /// Start time, ns.
        start_ns: i64,
        /// Ticks logged.
        ticks: usize,
        /// Tick length, ns.
        tick_ns: i64,
    },
    /// No box position satisfied the layout constraints.
    #[error("seed {seed}: no valid box position in band {band}")]
    Placement {
        /// Scenario seed.
        seed: u64,
        /// Band index.
        band: usize,
    },
    /// No derived seed could be tuned to the trial's length.
    #[error(
        "trial {trial}, seed {seed}: no run fits {target} observations after {attempts} attempts"
    )]
    NoFit {
        /// Trial number.
        trial: u8,
        /// Seed asked for.
        seed: u64,
        /// Observations per robot required.
        target: usize,
        /// Seeds tried.
        attempts: u32,
    },
    /// The team did not finish within the tick cap.
    #[error("seed {seed}: the team did not finish within {max_ticks} ticks")]
    DidNotFinish {
        /// Seed asked for.
        seed: u64,
        /// The cap.
        max_ticks: usize,
    },
    /// A truth CSV file does not start with the expected header.
    #[error("truth CSV header is {found:?}, expected \"robot,t_ns,action,group\"")]
    CsvHeader {
        /// The first line found.
        found: String,
    },
    /// A truth CSV row is malformed.
    #[error("truth CSV line {line}: {reason}")]
    CsvRow {
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        reason: &'static str,
    },
    /// A truth CSV field does not parse.
    #[error("truth CSV line {line}: bad {field} {value:?}")]
    CsvField {
        /// 1-based line number.
        line: usize,
        /// The field's name.
        field: &'static str,
        /// The text found.
        value: String,
    },
    /// Reading failed.
    #[error(transparent)]
    Io(#[from] std::io::Error),
}

/// Result with [`SimError`].
pub type Result<T> = std::result::Result<T, SimError>;

/// What to simulate.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SimConfig {
    /// One of the four recorded trials (1..=4), fixing the number of observations
    /// per robot to [`TRIAL_OBSERVATIONS`]; `None` ends the run shortly after all
    /// robots dock.
    pub trial: Option<u8>,
    /// Seed of everything random: box placement, routes, timing, noise.
    pub seed: u64,
    /// Number of robots (default 2), ids `r1`..`rN`.
    pub robots: usize,
    /// Number of boxes (default 1), ids `box1`..`boxM`.
    pub boxes: usize,
    /// Logging period, ns (default 0.5 s).
    pub tick_ns: i64,
    /// Time stamp of the first observation, ns since the Unix epoch.
    pub start_ns: i64,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            trial: None,
            seed: 0,
            robots: 2,
            boxes: 1,
            tick_ns: DEFAULT_TICK_NS,
            start_ns: DEFAULT_START_NS,
        }
    }
}

impl SimConfig {
    /// Trial `trial` (1..=4) of the two-robot demonstration with `seed`.
    pub fn trial(trial: u8, seed: u64) -> Self {
        Self {
            trial: Some(trial),
            seed,
            ..Self::default()
        }
    }

    /// An untimed run of `robots` robots and `boxes` boxes with `seed`.
    pub fn team(robots: usize, boxes: usize, seed: u64) -> Self {
        Self {
            seed,
            robots,
            boxes,
            ..Self::default()
        }
    }

    /// The number of observations per robot this config demands, if it is a trial.
    pub fn target_observations(&self) -> Option<usize> {
        self.trial
            .and_then(|t| TRIAL_OBSERVATIONS.get(usize::from(t).wrapping_sub(1)))
            .copied()
    }

    fn validate(&self) -> Result<()> {
        if let Some(t) = self.trial {
            if !(1..=4).contains(&t) {
                return Err(SimError::UnknownTrial { trial: t });
            }
        }
        if !(1..=1000).contains(&self.boxes)
            || self.robots < 2 * self.boxes
            || self.robots > 4 * self.boxes
        {
            return Err(SimError::TeamSize {
                robots: self.robots,
                boxes: self.boxes,
            });
        }
        if !(50_000_000..=10_000_000_000).contains(&self.tick_ns) {
            return Err(SimError::BadTick {
                tick_ns: self.tick_ns,
            });
        }
        Ok(())
    }
}

/// A simulated demonstration.
#[derive(Clone, Debug, PartialEq)]
pub struct Simulation {
    /// Every robot's observations, sorted by `(t_ns, robot)`.
    pub observations: Vec<Observation>,
    /// Ground truth, one row per observation, in the same order.
    pub truth: Vec<TruthRow>,
    /// The a-priori task map (areas 1–3 and the arena's bounds).
    pub task: TaskMap,
}

/// The task map of the arena used for `boxes` boxes (see the module docs).
pub fn task_map(boxes: usize) -> TaskMap {
    world::task_map(boxes)
}

/// Simulates one demonstration.
pub fn simulate(cfg: &SimConfig) -> Result<Simulation> {
    run(cfg).map(|r| r.simulation)
}

/// A finished run with the internals tests look at.
pub(crate) struct Run {
    simulation: Simulation,
    #[cfg_attr(not(test), allow(dead_code, reason = "read by the tests"))]
    scenario: Scenario,
    #[cfg_attr(not(test), allow(dead_code, reason = "read by the tests"))]
    frames: Vec<Frame>,
    #[cfg_attr(not(test), allow(dead_code, reason = "read by the tests"))]
    box_moves: Vec<BoxMove>,
}

fn attempt_seed(seed: u64, attempt: u32) -> u64 {
    if attempt == 0 {
        seed
    } else {
        mix(seed, 0xA77E_0000 + u64::from(attempt))
    }
}

fn run(cfg: &SimConfig) -> Result<Run> {
    cfg.validate()?;
    let target = cfg.target_observations();
    let shape = Shape {
        robots: cfg.robots,
        boxes: cfg.boxes,
        tick_ns: cfg.tick_ns,
        base_speed: cfg
            .trial
            .and_then(|t| TRIAL_SPEED.get(usize::from(t).wrapping_sub(1)))
            .copied()
            .unwrap_or(FREE_SPEED),
        tuned: target.is_some(),
    };
    let max_ticks = (MAX_DURATION_S / (cfg.tick_ns as f64 * 1e-9)).ceil() as usize;
    let mut placement_error = None;
    for attempt in 0..MAX_ATTEMPTS {
        let scen = match Scenario::generate(shape, attempt_seed(cfg.seed, attempt)) {
            Ok(s) => s,
            Err(e @ SimError::Placement { .. }) => {
                placement_error = Some(e);
                continue;
            }
            Err(e) => return Err(e),
        };
        let finished = match target {
            Some(n) => fit::fit(&scen, n).and_then(|mut e| {
                e.run_until(n, |e| e.ticks() >= n);
                (e.ticks() == n).then_some((e.frames, e.box_moves))
            }),
            None => {
                let mut e = Engine::new(
                    &scen,
                    Knobs {
                        search_len_m: 0.0,
                        v_dock: scen.v_dock_nominal,
                    },
                );
                if !e.run_until(max_ticks, |e| e.docked_all_tick().is_some()) {
                    return Err(SimError::DidNotFinish {
                        seed: cfg.seed,
                        max_ticks,
                    });
                }
                let end = e.ticks() + 4;
                e.run_until(end, |e| e.ticks() >= end);
                Some((e.frames, e.box_moves))
            }
        };
        let Some((frames, box_moves)) = finished else {
            continue;
        };
        debug_assert!(
            box_moves.iter().all(|m| m.contacts >= 2 && m.pushing == 2),
            "a box moved without two robots pushing it"
        );
        let simulation = assemble(cfg, &scen, &frames)?;
        return Ok(Run {
            simulation,
            scenario: scen,
            frames,
            box_moves,
        });
    }
    match (target, cfg.trial, placement_error) {
        (Some(n), Some(trial), _) => Err(SimError::NoFit {
            trial,
            seed: cfg.seed,
            target: n,
            attempts: MAX_ATTEMPTS,
        }),
        (_, _, Some(e)) => Err(e),
        _ => Err(SimError::DidNotFinish {
            seed: cfg.seed,
            max_ticks,
        }),
    }
}

/// Observations and truth from the frames of a finished run.
fn assemble(cfg: &SimConfig, scen: &Scenario, frames: &[Frame]) -> Result<Simulation> {
    let overflow = || SimError::TimeOverflow {
        start_ns: cfg.start_ns,
        ticks: frames.len(),
        tick_ns: cfg.tick_ns,
    };
    let times_ns = (0..frames.len())
        .map(|k| {
            i64::try_from(k)
                .ok()
                .and_then(|k| k.checked_mul(cfg.tick_ns))
                .and_then(|dt| cfg.start_ns.checked_add(dt))
                .ok_or_else(overflow)
        })
        .collect::<Result<Vec<i64>>>()?;
    let ids: Vec<String> = scen.robots.iter().map(|r| r.id.clone()).collect();
    let mut order: Vec<usize> = (0..ids.len()).collect();
    order.sort_by(|&a, &b| ids[a].cmp(&ids[b]));
    Ok(Simulation {
        observations: sensors::render(scen, frames, &times_ns, &order),
        truth: truth::truth_rows(&ids, frames, &times_ns, &order),
        task: scen.world.task.clone(),
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used, reason = "tests may unwrap")]
mod tests {
    use super::*;
    use engine::Phase;
    use jointplan_schemas::{Hypothesis, ObjectKind};
    use std::collections::BTreeMap;
    use std::time::Instant;

    /// Per robot: the sequence of distinct contiguous actions.
    fn action_sequences(truth: &[TruthRow]) -> BTreeMap<String, Vec<Hypothesis>> {
        let mut seqs: BTreeMap<String, Vec<Hypothesis>> = BTreeMap::new();
        for r in truth {
            let s = seqs.entry(r.robot.clone()).or_default();
            if s.last() != Some(&r.action) {
                s.push(r.action);
            }
        }
        seqs
    }

    fn per_robot_counts(sim: &Simulation) -> BTreeMap<String, usize> {
        let mut c = BTreeMap::new();
        for o in &sim.observations {
            *c.entry(o.robot.clone()).or_insert(0) += 1;
        }
        c
    }

    /// Checks everything a trial must satisfy.
    fn check_trial(trial: u8, seed: u64) -> Run {
        let run = run(&SimConfig::trial(trial, seed))
            .unwrap_or_else(|e| panic!("trial {trial} seed {seed}: {e}"));
        let sim = &run.simulation;
        let n = TRIAL_OBSERVATIONS[usize::from(trial) - 1];
        let counts = per_robot_counts(sim);
        assert_eq!(counts.len(), 2);
        assert!(
            counts.values().all(|&c| c == n),
            "trial {trial} seed {seed}: {counts:?}"
        );

        // Sorted by (t_ns, robot); truth matches one to one.
        assert!(sim
            .observations
            .windows(2)
            .all(|w| (w[0].t_ns, &w[0].robot) < (w[1].t_ns, &w[1].robot)));
        assert_eq!(sim.truth.len(), sim.observations.len());
        for (o, t) in sim.observations.iter().zip(&sim.truth) {
            assert_eq!((&o.robot, o.t_ns), (&t.robot, t.t_ns));
        }

        // Search → Approach → (Idle) → Push → Dock for both, Idle for at least one.
        let seqs = action_sequences(&sim.truth);
        let mut idles = 0;
        for (robot, s) in &seqs {
            let with_idle = [
                Hypothesis::Search,
                Hypothesis::Approach,
                Hypothesis::Idle,
                Hypothesis::Push,
                Hypothesis::Dock,
            ];
            let without: Vec<Hypothesis> = with_idle
                .iter()
                .copied()
                .filter(|&h| h != Hypothesis::Idle)
                .collect();
            if s[..] == with_idle[..] {
                idles += 1;
            } else {
                assert_eq!(s, &without, "trial {trial} seed {seed} {robot}");
            }
        }
        assert!(idles >= 1, "trial {trial} seed {seed}: nobody idled");

        // Push is joint: same group, same ticks, for both robots.
        let push: Vec<&TruthRow> = sim
            .truth
            .iter()
            .filter(|r| r.action == Hypothesis::Push)
            .collect();
        assert!(push.iter().all(|r| r.group == "push-box1"));
        let times = |id: &str| -> Vec<i64> {
            push.iter()
                .filter(|r| r.robot == id)
                .map(|r| r.t_ns)
                .collect()
        };
        let (t1, t2) = (times("r1"), times("r2"));
        assert!(!t1.is_empty());
        assert_eq!(t1, t2);

        // The robots never run into each other.
        for (k, f) in run.frames.iter().enumerate() {
            let d = f.robots[0].pose.distance(&f.robots[1].pose);
            assert!(
                d > 0.35,
                "trial {trial} seed {seed}: robots {d} m apart at tick {k}"
            );
        }

        // The box moved, only with two robots pushing, and ended in the destination.
        assert!(!run.box_moves.is_empty());
        assert!(run
            .box_moves
            .iter()
            .all(|m| m.contacts >= 2 && m.pushing == 2));
        let last = run.frames.last().map(|f| f.boxes[0]).unwrap();
        assert!(sim.task.destination.contains(last.x, last.y));
        for w in run.frames.windows(2) {
            let moved = w[0].boxes[0] != w[1].boxes[0];
            // A push may start or end mid-tick: then one of the two frames shows it.
            let pushing = |f: &Frame| f.robots.iter().all(|r| r.phase == Phase::Push);
            if moved {
                assert!(pushing(&w[0]) || pushing(&w[1]));
            }
        }
        run
    }

    #[test]
    fn trials_have_exact_counts() {
        for trial in 1..=4 {
            for seed in [0, 1, 7, 23] {
                check_trial(trial, seed);
            }
        }
    }

    #[test]
    fn trials_fit_for_seeds_0_to_30() {
        let start = Instant::now();
        for seed in 0..=30 {
            for trial in 1..=4 {
                check_trial(trial, seed);
            }
        }
        eprintln!("124 checked trial runs in {:?}", start.elapsed());
    }

    #[test]
    fn realism() {
        let run = check_trial(1, 5);
        let sim = &run.simulation;
        let task = &sim.task;
        let mut speeds: BTreeMap<Hypothesis, Vec<f64>> = BTreeMap::new();
        for (o, t) in sim.observations.iter().zip(&sim.truth) {
            let c = o.command.unwrap();
            speeds.entry(t.action).or_default().push(c.v);
        }
        let frac = |h: Hypothesis, f: &dyn Fn(f64) -> bool| {
            let v = &speeds[&h];
            v.iter().filter(|&&x| f(x)).count() as f64 / v.len() as f64
        };
        assert!(frac(Hypothesis::Search, &|v| v > 0.15) > 0.8);
        assert!(frac(Hypothesis::Idle, &|v| v.abs() < 0.02) > 0.95);
        assert!(frac(Hypothesis::Push, &|v| (0.15..=0.32).contains(&v)) > 0.6);

        let ids = ["r1", "r2"];
        let (mut push_ticks, mut push_aligned) = (0, 0);
        for (k, f) in run.frames.iter().enumerate() {
            for (i, r) in f.robots.iter().enumerate() {
                // Robots never scrape the walls.
                let c = run.scenario.world.wall_clearance((r.pose.x, r.pose.y));
                assert!(c > 0.2, "{} at tick {k} is {c} m from a wall", ids[i]);
                if r.phase == Phase::Push {
                    // The box is just ahead, and the robot heads for the destination.
                    let b = f.boxes[0];
                    let d = engine::front_distance(&r.pose, (b.x, b.y));
                    assert!(d < 0.5, "box {d} m from the bumper");
                    let (gx, gy) = task.destination.centre();
                    let to_goal = (gy - r.pose.y).atan2(gx - r.pose.x);
                    push_ticks += 1;
                    if (r.pose.theta - to_goal).cos() > 0.9 {
                        push_aligned += 1;
                    }
                }
            }
        }
        assert!(
            push_aligned * 10 >= push_ticks * 9,
            "{push_aligned} of {push_ticks}"
        );
        // Search sees the box first, then Approach; boxes are relative poses.
        let first_box = sim
            .observations
            .iter()
            .zip(&sim.truth)
            .find(|(o, _)| o.detections.iter().any(|d| d.kind == ObjectKind::Box));
        let (_, t) = first_box.unwrap();
        assert!(matches!(
            t.action,
            Hypothesis::Approach | Hypothesis::Search
        ));
        // Docked robots end in the base.
        let last = run.frames.last().unwrap();
        for r in &last.robots {
            assert!(task.base.contains(r.pose.x, r.pose.y));
        }
        // Laser and sonar shapes.
        let o = &sim.observations[0];
        assert_eq!(o.laser.as_ref().unwrap().len(), 181);
        assert_eq!(o.sonar.as_ref().unwrap().len(), 16);
        assert!(sim
            .observations
            .iter()
            .all(|o| o.first_non_finite().is_none()));
        // Odometry starts exact and drifts.
        let first = sim.observations[0].pose.unwrap();
        assert_eq!(first, run.frames[0].robots[0].odom);
        assert_eq!(run.frames[0].robots[0].odom, run.frames[0].robots[0].pose);
        let lf = &run.frames.last().unwrap().robots[0];
        assert!(lf.odom.distance(&lf.pose) > 0.0);
    }

    #[test]
    fn determinism_and_seed_variation() {
        let a = simulate(&SimConfig::trial(2, 11)).unwrap();
        let b = simulate(&SimConfig::trial(2, 11)).unwrap();
        assert_eq!(a, b);
        let c = simulate(&SimConfig::trial(2, 12)).unwrap();
        assert_eq!(a.observations.len(), c.observations.len());
        assert_ne!(a.observations, c.observations);
        assert_ne!(a.truth, c.truth);
        let free = simulate(&SimConfig::default()).unwrap();
        assert_eq!(free, simulate(&SimConfig::default()).unwrap());
        assert_ne!(
            free,
            simulate(&SimConfig {
                seed: 1,
                ..SimConfig::default()
            })
            .unwrap()
        );
    }

    #[test]
    fn untimed_run_ends_after_docking() {
        let run = run(&SimConfig::default()).unwrap();
        let seqs = action_sequences(&run.simulation.truth);
        assert_eq!(seqs.len(), 2);
        let n = run.frames.len();
        // Everyone docked, and the last dock happened 4 ticks before the end.
        let docked_at: Vec<usize> = (0..2)
            .map(|i| {
                run.frames
                    .iter()
                    .position(|f| f.robots[i].phase == Phase::Docked)
                    .unwrap()
            })
            .collect();
        assert_eq!(docked_at.iter().max().copied(), Some(n - 4));
        let t0 = run.simulation.observations[0].t_ns;
        assert_eq!(t0, DEFAULT_START_NS);
        let t_last = run.simulation.observations.last().unwrap().t_ns;
        assert_eq!(t_last - t0, (n as i64 - 1) * DEFAULT_TICK_NS);
    }

    #[test]
    fn truth_csv_round_trip_of_a_run() {
        let sim = simulate(&SimConfig::trial(4, 3)).unwrap();
        let mut buf = Vec::new();
        write_truth_csv(&mut buf, &sim.truth).unwrap();
        assert!(buf.starts_with(b"robot,t_ns,action,group\n"));
        assert_eq!(read_truth_csv(&buf[..]).unwrap(), sim.truth);
        // Segment ids: unique per robot except the shared push.
        let mut owners: BTreeMap<&str, std::collections::BTreeSet<&str>> = BTreeMap::new();
        for r in &sim.truth {
            owners.entry(&r.group).or_default().insert(&r.robot);
        }
        for (g, o) in owners {
            if g.starts_with("push-") {
                assert_eq!(o.len(), 2);
            } else {
                assert_eq!(o.len(), 1);
                assert!(g.starts_with(o.iter().next().unwrap()));
            }
        }
    }

    #[test]
    fn larger_team_completes() {
        let start = Instant::now();
        let cfg = SimConfig::team(20, 10, 3);
        let run = run(&cfg).unwrap();
        let sim = &run.simulation;
        let counts = per_robot_counts(sim);
        assert_eq!(counts.len(), 20);
        assert!(sim
            .observations
            .windows(2)
            .all(|w| (w[0].t_ns, &w[0].robot) < (w[1].t_ns, &w[1].robot)));
        let n = run.frames.len();
        assert!(counts.values().all(|&c| c == n));
        let push_groups: std::collections::BTreeSet<&str> = sim
            .truth
            .iter()
            .filter(|r| r.action == Hypothesis::Push)
            .map(|r| r.group.as_str())
            .collect();
        assert_eq!(push_groups.len(), 10);
        assert!(run
            .box_moves
            .iter()
            .all(|m| m.contacts >= 2 && m.pushing == 2));
        let last = run.frames.last().unwrap();
        for b in &last.boxes {
            assert!(sim.task.destination.contains(b.x, b.y));
        }
        for r in &last.robots {
            assert!(sim.task.base.contains(r.pose.x, r.pose.y));
        }
        assert_eq!(simulate(&cfg).unwrap(), run.simulation);
        eprintln!(
            "20 robots, 10 boxes: {n} ticks, twice, in {:?}",
            start.elapsed()
        );
    }

    #[test]
    fn extra_robots_search_then_dock() {
        let run = run(&SimConfig::team(3, 1, 2)).unwrap();
        let seqs = action_sequences(&run.simulation.truth);
        assert_eq!(seqs["r3"], vec![Hypothesis::Search, Hypothesis::Dock]);
    }

    #[test]
    fn rejects_bad_configs() {
        assert!(matches!(
            simulate(&SimConfig::trial(5, 0)),
            Err(SimError::UnknownTrial { trial: 5 })
        ));
        assert!(matches!(
            simulate(&SimConfig::team(3, 2, 0)),
            Err(SimError::TeamSize { .. })
        ));
        assert!(matches!(
            simulate(&SimConfig::team(2, 0, 0)),
            Err(SimError::TeamSize { .. })
        ));
        assert!(matches!(
            simulate(&SimConfig {
                tick_ns: 0,
                ..SimConfig::default()
            }),
            Err(SimError::BadTick { .. })
        ));
        assert!(matches!(
            simulate(&SimConfig {
                start_ns: i64::MAX - 10,
                ..SimConfig::default()
            }),
            Err(SimError::TimeOverflow { .. })
        ));
    }
}
