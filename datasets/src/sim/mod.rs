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
//! ## Fleets
//!
//! With `boxes: M` the arena stacks M such 12 m bands in y, one *team* per band:
//! robots `r1`, `r2` push band 1's box, `r3`, `r4` band 2's, and so on; robots
//! beyond `2·M` (at most `4·M` in all) join the bands in turn as extra searchers,
//! who search their band's half and dock once its box is found, never pushing.
//! Each band has its own corridor, box (`box1`..`boxM`), base marker (`base`,
//! `base2`, ...) and landmarks (`lm1`..`lm6` in band 1, `lm7`.. in band 2, ...).
//! With [`Variation::later_boxes`] a band holds one to three boxes, which its team
//! delivers one after another, searching again after each delivery; the boxes
//! are then numbered band by band in delivery order.
//!
//! Bands are grouped into *sites* of consecutive bands, of 3, 1, 2, 1 and 2 bands,
//! repeating (`--boxes 500`: 278 sites). Within a site the bands touch, 12 m
//! apart as they always were, so the searchers of neighbouring teams pass within a
//! few metres of each other along their shared edge now and then (rarely within
//! camera range), then part again; between two sites lies 12 m of empty arena (the walls
//! at x = 4 and x = 7 closed), so no robot ever comes within 10 m of a robot of
//! another site. Band `m` of site `s` has its corridor on `y = 12·(m + s) + 6`,
//! so up to three boxes give the layout of the original stacked arena. Teams do
//! not start in step either: each finder's search is longer by its own 4–20 m
//! (drawn from the seed), so some pairs push while others still search.
//!
//! The [`TaskMap`] is what the recognizer knows a priori, one rectangle per area,
//! so it spans the whole stack: the base is x 0.5..3.5, the search area x
//! 7.5..14.5 and the destination x 16.5..19.5, each over every band's y (from 3,
//! 0.5 and 3.5 m above the arena's floor to as far below its top). Every team's
//! base, search grid and push goal lie inside the matching area, and the three
//! areas never overlap; only their centres, which models use as Dock and Push
//! targets, sit in the middle of the stack rather than in each team's band.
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
mod variation;
mod world;

pub use truth::{read_truth_csv, write_truth_csv, TruthRow, TRUTH_CSV_HEADER};
pub use variation::{MapTransform, SearchPattern, Variation};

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
    #[error("{}seed {seed}: no run fits {target} observations after {attempts} attempts",
        trial.map_or(String::new(), |t| format!("trial {t}, ")))]
    NoFit {
        /// Trial number, if the length is a trial's.
        trial: Option<u8>,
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
    /// A variation knob is out of range.
    #[error("{knob} {value} is outside {lo} ..= {hi}")]
    Variation {
        /// The knob.
        knob: &'static str,
        /// The value asked for.
        value: f64,
        /// Smallest value allowed.
        lo: f64,
        /// Largest value allowed.
        hi: f64,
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
#[derive(Clone, Debug, PartialEq)]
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
    /// How the run differs from the recorded trials (none by default).
    pub variation: Variation,
    /// Exactly this many observations per robot (50 ..= 100 000), tuned like a trial's
    /// length (overrides the trial's count).
    pub observations: Option<usize>,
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
            variation: Variation::default(),
            observations: None,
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
        self.observations.or_else(|| {
            self.trial
                .and_then(|t| TRIAL_OBSERVATIONS.get(usize::from(t).wrapping_sub(1)))
                .copied()
        })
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
        let v = &self.variation;
        let knobs = [
            ("pose jitter", v.pose_jitter_m, 0.0..=0.5),
            ("heading jitter", v.heading_jitter_rad, 0.0..=0.5),
            ("drift", v.drift.unwrap_or(0.0), 0.0..=0.2),
            ("map scale", v.map.scale, 0.1..=10.0),
            ("later boxes", v.later_boxes as f64, 0.0..=2.0),
            (
                "observations",
                self.observations.map_or(50.0, |n| n as f64),
                50.0..=100_000.0,
            ),
        ];
        for (knob, value, range) in knobs {
            if !range.contains(&value) {
                return Err(SimError::Variation {
                    knob,
                    value,
                    lo: *range.start(),
                    hi: *range.end(),
                });
            }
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
    let motion = motion(cfg)?;
    let simulation = assemble(cfg, &motion.scenario, &motion.frames)?;
    Ok(Run {
        simulation,
        scenario: motion.scenario,
        frames: motion.frames,
        box_moves: motion.box_moves,
    })
}

/// How a finished run moved, before any sensor is rendered.
pub(crate) struct Motion {
    /// The plan drawn from the seed (a derived one if the first did not fit).
    pub(crate) scenario: Scenario,
    /// One frame per tick.
    pub(crate) frames: Vec<Frame>,
    /// Every substep in which a box moved.
    pub(crate) box_moves: Vec<BoxMove>,
}

/// Draws scenarios and runs them until one finishes (and fits the trial's length).
fn motion(cfg: &SimConfig) -> Result<Motion> {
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
        pattern: cfg.variation.pattern,
        drift: cfg.variation.drift,
        later_boxes: cfg.variation.later_boxes,
        waiting_mate: cfg.variation.waiting_mate,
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
        return Ok(Motion {
            scenario: scen,
            frames,
            box_moves,
        });
    }
    match (target, cfg.trial, placement_error) {
        (Some(n), trial, _) => Err(SimError::NoFit {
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
    let mut observations = sensors::render(scen, frames, &times_ns, &order);
    let mut task = scen.world.task.clone();
    let index: std::collections::HashMap<&str, usize> = ids
        .iter()
        .enumerate()
        .map(|(i, id)| (id.as_str(), i))
        .collect();
    cfg.variation.apply(
        scen.seed,
        &mut observations,
        |robot| index.get(robot).copied().unwrap_or(0),
        &mut task,
    );
    Ok(Simulation {
        observations,
        truth: truth::truth_rows(&ids, frames, &times_ns, &order),
        task,
    })
}

#[cfg(test)]
mod fleet_tests;
#[cfg(test)]
mod tests;
