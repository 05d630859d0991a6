//! Whether two overlapping steps of two robots are one joint action.
//!
//! Sharing a cluster and overlapping in time is not enough: two robots searching one
//! room in sync share a cluster, yet each searches on its own. Two steps are joint
//! only when the robots are *physically coupled* over the overlap (the reading of the
//! method's own demonstration: Search and Approach are independent even when
//! synchronised, Push is tightly coupled):
//!
//! - **at the same object**: for at least `min_fraction` of the paired ticks both
//!   robots act on the same remembered object (of a kind in `object_kinds`): it is
//!   within `object_reach_m` of the robot and in front of it (within
//!   `object_bearing_rad` of its heading), as a pushed box is and a box the robot
//!   turns away from is not. Each robot measures against its own estimate of the
//!   object, so odometry drift between the robots does not matter; or
//! - **moving together**: for at least `min_fraction` of the paired ticks the robots
//!   are within `coupling_distance_m` of each other, both move (speed at least
//!   `min_speed`), with headings within `max_heading_diff_rad` and speeds within
//!   `max_speed_diff` of each other, and their distance over those ticks is steady
//!   (standard deviation at most `max_distance_std_m`).
//!
//! With `same_action` (the default) the two steps must also have the same action: a
//! joint action is one action done together, so a robot waiting at a box is not
//! pushing it with the robot that pushes.
//!
//! Ticks are paired by time: each tick of the robot whose name sorts first takes the
//! other robot's nearest tick within `pair_tolerance_ms`, both inside the overlap. The
//! pairing and so the answer are the same whichever step asks, and depend only on
//! ticks inside the overlap: a step's evidence never changes once both steps are
//! over. Fewer than `min_ticks` pairs are not enough evidence.

use jointplan_schemas::{JointEvidence, ObjectKind, PoseRecord, RobotId};
use serde::{Deserialize, Serialize};

use crate::memory::Perceived;

/// Thresholds of physical coupling. Reconstructed choices; see the module docs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CouplingParams {
    /// Joint steps have the same action.
    pub same_action: bool,
    /// Object kinds robots act on jointly.
    pub object_kinds: Vec<ObjectKind>,
    /// A robot within this distance of a remembered object is at it, m. Pushers of a
    /// box stand about half a box and half a robot from its centre.
    pub object_reach_m: f64,
    /// An object acted on lies within this angle of the robot's heading, rad.
    pub object_bearing_rad: f64,
    /// Robots moving together stay within this distance of each other, m: about two
    /// robot widths, closer than robots that merely drive the same way.
    pub coupling_distance_m: f64,
    /// Robots moving together head within this angle of each other, rad.
    pub max_heading_diff_rad: f64,
    /// Robots moving together have speeds within this of each other, m/s.
    pub max_speed_diff: f64,
    /// A robot slower than this is not moving, m/s.
    pub min_speed: f64,
    /// The distance of robots moving together varies at most this much (standard
    /// deviation), m.
    pub max_distance_std_m: f64,
    /// The fraction of the paired ticks a coupling must hold for.
    pub min_fraction: f64,
    /// Fewer paired ticks than this are not evidence.
    pub min_ticks: usize,
    /// Two robots' ticks at most this far apart in time are paired, ms.
    pub pair_tolerance_ms: u64,
}

impl Default for CouplingParams {
    fn default() -> Self {
        Self {
            same_action: true,
            object_kinds: vec![ObjectKind::Box],
            object_reach_m: 1.2,
            object_bearing_rad: std::f64::consts::FRAC_PI_2,
            coupling_distance_m: 1.0,
            max_heading_diff_rad: 0.5,
            max_speed_diff: 0.1,
            min_speed: 0.05,
            max_distance_std_m: 0.25,
            min_fraction: 0.5,
            min_ticks: 3,
            pair_tolerance_ms: 1_000,
        }
    }
}

impl CouplingParams {
    /// One line for the run summary.
    pub fn summary(&self) -> String {
        let kinds: Vec<&str> = self.object_kinds.iter().map(|k| k.as_str()).collect();
        format!(
            "joint = same cluster{} + overlap + coupled for {:.0}% of ≥{} paired ticks \
             (±{} ms): at one {} within {} m and {} rad of heading, or moving together within {} m (Δheading ≤ {} \
             rad, Δspeed ≤ {} m/s, speed ≥ {} m/s, distance sd ≤ {} m)",
            if self.same_action { " + action" } else { "" },
            self.min_fraction * 100.0,
            self.min_ticks,
            self.pair_tolerance_ms,
            if kinds.is_empty() {
                "(no object kind)".to_string()
            } else {
                kinds.join("/")
            },
            self.object_reach_m,
            self.object_bearing_rad,
            self.coupling_distance_m,
            self.max_heading_diff_rad,
            self.max_speed_diff,
            self.min_speed,
            self.max_distance_std_m,
        )
    }
}

/// What the plan needs of one robot tick to judge coupling.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Motion {
    /// The robot.
    pub robot: RobotId,
    /// Time, ns.
    pub t_ns: i64,
    /// x, m.
    pub x: f64,
    /// y, m.
    pub y: f64,
    /// Heading, rad.
    pub theta: f64,
    /// Translational speed, m/s.
    pub v: f64,
    /// The nearest remembered object of a coupling kind within reach and in front of
    /// the robot, if any.
    pub near: Option<String>,
}

impl Motion {
    /// The motion of one perceived tick.
    pub fn of(p: &Perceived, params: &CouplingParams) -> Self {
        let PoseRecord {
            t_ns,
            x,
            y,
            theta,
            v,
            ..
        } = &p.pose;
        let near = p
            .percepts
            .iter()
            .filter(|o| params.object_kinds.contains(&o.kind))
            .filter(|o| {
                let bearing = (o.y - y).atan2(o.x - x);
                angle_diff(bearing, *theta) <= params.object_bearing_rad
            })
            .map(|o| ((o.x - x).hypot(o.y - y), o))
            .filter(|(d, _)| *d <= params.object_reach_m)
            .min_by(|a, b| a.0.total_cmp(&b.0).then(a.1.object_id.cmp(&b.1.object_id)))
            .map(|(_, o)| o.object_id.clone());
        Self {
            robot: p.id,
            t_ns: *t_ns,
            x: *x,
            y: *y,
            theta: *theta,
            v: *v,
            near,
        }
    }
}

/// One tick of a robot's motion track (the robot is the track's); the object it is at
/// by its number in the plan's [`ObjectNames`].
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Tick {
    pub t_ns: i64,
    pub x: f64,
    pub y: f64,
    pub theta: f64,
    pub v: f64,
    pub near: Option<u32>,
}

impl Tick {
    /// The track tick of `m`, its object numbered in `objects`.
    pub(crate) fn of(m: Motion, objects: &mut ObjectNames) -> Self {
        Self {
            t_ns: m.t_ns,
            x: m.x,
            y: m.y,
            theta: m.theta,
            v: m.v,
            near: m.near.map(|name| objects.id(&name)),
        }
    }
}

/// Objects' names numbered as they are first seen: a track's ticks hold the number,
/// not the name, and evidence names the object only when it reports it.
#[derive(Debug, Default)]
pub(crate) struct ObjectNames {
    ids: std::collections::HashMap<String, u32>,
    names: Vec<String>,
}

impl ObjectNames {
    /// The number of `name`, numbered now if it is new.
    pub(crate) fn id(&mut self, name: &str) -> u32 {
        if let Some(&id) = self.ids.get(name) {
            return id;
        }
        let id = u32::try_from(self.names.len()).unwrap_or(u32::MAX);
        self.ids.insert(name.to_owned(), id);
        self.names.push(name.to_owned());
        id
    }

    /// The name of object `id`.
    pub(crate) fn name(&self, id: u32) -> &str {
        self.names.get(id as usize).map_or("", String::as_str)
    }
}

/// Inserts a tick into a time-sorted track (a repeated time replaces the tick).
pub(crate) fn insert(track: &mut Vec<Tick>, tick: Tick) {
    match track.last() {
        Some(last) if last.t_ns < tick.t_ns => track.push(tick),
        None => track.push(tick),
        _ => match track.binary_search_by_key(&tick.t_ns, |t| t.t_ns) {
            Ok(i) => track[i] = tick,
            Err(i) => track.insert(i, tick),
        },
    }
}

/// A robot pair and a span `(start_ns, end_ns)`, the lower robot id first.
type SpanKey = (u32, u32, i64, i64);

/// [`evidence`] already worked out, by robot pair and span.
///
/// The evidence of a span depends only on both robots' ticks inside it. The plan asks
/// about a span only once it holds every tick up to the span's end (a step ends at a
/// tick it has applied, and ticks come in time order), so an answer stays right for as
/// long as no tick is added inside a span after the fact: [`EvidenceCache::tick_at`]
/// forgets everything when a tick comes at or before the end of a span asked about,
/// whatever the order of calls. Most spans recur from one revision to the next: a step that is over,
/// against any step that overlaps it, keeps its span while the open steps grow, so only
/// spans between two open steps are worked out afresh.
///
/// Memory stays bounded by generations: every revision is one, and once the cache has
/// doubled since its last sweep, a sweep drops what no revision since the last sweep
/// asked for.
#[derive(Debug, Default)]
pub(crate) struct EvidenceCache {
    entries: std::collections::HashMap<SpanKey, (Option<JointEvidence>, u64)>,
    generation: u64,
    swept_at: u64,
    kept: usize,
    /// The latest end of a span asked about.
    latest_end: i64,
}

impl EvidenceCache {
    /// Starts the next generation, sweeping first if the cache has doubled.
    pub(crate) fn next_generation(&mut self) {
        if self.entries.len() > (2 * self.kept).max(4096) {
            let since = self.swept_at;
            self.entries.retain(|_, (_, g)| *g >= since);
            self.kept = self.entries.len();
            self.swept_at = self.generation + 1;
        }
        self.generation += 1;
    }

    /// Takes note of a tick at `t_ns` added to a track: every answer is forgotten if it
    /// may fall inside a span already asked about.
    pub(crate) fn tick_at(&mut self, t_ns: i64) {
        if t_ns <= self.latest_end && !self.entries.is_empty() {
            self.entries.clear();
            self.kept = 0;
        }
    }

    /// [`evidence`] for robots `a` (id `ia`) and `b` (id `ib`) over `span`, naming
    /// `other`, from the cache when it is there.
    pub(crate) fn evidence(
        &mut self,
        (a, ia, ta): (&str, u32, &[Tick]),
        (b, ib, tb): (&str, u32, &[Tick]),
        span: (i64, i64),
        other: &str,
        params: &CouplingParams,
        objects: &ObjectNames,
    ) -> Option<JointEvidence> {
        let key = (ia.min(ib), ia.max(ib), span.0, span.1);
        self.latest_end = self.latest_end.max(span.1);
        let generation = self.generation;
        let (found, used) = self.entries.entry(key).or_insert_with(|| {
            let found = evidence((a, ta), (b, tb), span, other, params, objects);
            (found, generation)
        });
        *used = generation;
        let mut found = found.clone()?;
        if found.robot != other {
            found.robot = other.to_string();
        }
        Some(found)
    }
}

/// The smallest absolute difference of two angles, rad.
fn angle_diff(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(std::f64::consts::TAU);
    d.min(std::f64::consts::TAU - d)
}

/// Whether robots `a` and `b` (tracks `ta`, `tb`) are coupled over `[start, end]`,
/// and the evidence naming `other` (one of the two) if they are. The answer does not
/// depend on which of the two robots asks.
pub(crate) fn evidence(
    (a, ta): (&str, &[Tick]),
    (b, tb): (&str, &[Tick]),
    (start, end): (i64, i64),
    other: &str,
    params: &CouplingParams,
    objects: &ObjectNames,
) -> Option<JointEvidence> {
    if end <= start {
        return None;
    }
    // The robot whose name sorts first leads the pairing.
    let (ta, tb) = if a <= b { (ta, tb) } else { (tb, ta) };
    fn inside(t: &[Tick], start: i64, end: i64) -> &[Tick] {
        let lo = t.partition_point(|x| x.t_ns < start);
        let hi = t.partition_point(|x| x.t_ns <= end);
        &t[lo..hi.max(lo)]
    }
    let (ta, tb) = (inside(ta, start, end), inside(tb, start, end));
    let tolerance = i64::try_from(params.pair_tolerance_ms)
        .unwrap_or(i64::MAX)
        .saturating_mul(1_000_000);
    let mut paired = 0usize;
    let mut distance_sum = 0.0;
    let mut at_object: Vec<&str> = Vec::new();
    let mut together: Vec<f64> = Vec::new();
    let mut j = 0usize;
    for p in ta {
        // The nearest tick of `tb` to `p` (the earlier one on ties).
        while j + 1 < tb.len() && (tb[j + 1].t_ns - p.t_ns).abs() < (tb[j].t_ns - p.t_ns).abs() {
            j += 1;
        }
        let Some(q) = tb.get(j) else { break };
        if (q.t_ns - p.t_ns).abs() > tolerance {
            continue;
        }
        paired += 1;
        let d = (p.x - q.x).hypot(p.y - q.y);
        distance_sum += d;
        if let (Some(o), Some(o2)) = (p.near, q.near) {
            if o == o2 {
                at_object.push(objects.name(o));
            }
        }
        if d <= params.coupling_distance_m
            && p.v.abs() >= params.min_speed
            && q.v.abs() >= params.min_speed
            && (p.v - q.v).abs() <= params.max_speed_diff
            && angle_diff(p.theta, q.theta) <= params.max_heading_diff_rad
        {
            together.push(d);
        }
    }
    if paired < params.min_ticks.max(1) {
        return None;
    }
    let enough = |n: usize| n as f64 >= params.min_fraction * paired as f64;
    let object = enough(at_object.len())
        .then(|| {
            at_object.sort_unstable();
            // The object at most often; ties to the name that sorts first.
            let mut best: Option<(&str, usize)> = None;
            for run in at_object.chunk_by(|x, y| x == y) {
                if best.is_none_or(|(_, n)| run.len() > n) {
                    best = Some((run[0], run.len()));
                }
            }
            best.map(|(o, _)| o.to_string())
        })
        .flatten();
    let moving_together = enough(together.len()) && {
        let n = together.len() as f64;
        let mean = together.iter().sum::<f64>() / n;
        let var = together.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / n;
        var.sqrt() <= params.max_distance_std_m
    };
    if object.is_none() && !moving_together {
        return None;
    }
    let mean_m = distance_sum / paired as f64;
    Some(JointEvidence {
        robot: other.to_string(),
        overlap_ns: end - start,
        mean_distance_mm: (mean_m * 1000.0).round().clamp(0.0, u32::MAX as f64) as u32,
        object,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: i64 = 1_000_000_000;

    /// The tests' objects: `box1` is 0, `box2` is 1.
    fn names() -> ObjectNames {
        let mut names = ObjectNames::default();
        names.id("box1");
        names.id("box2");
        names
    }

    fn track(n: i64, f: impl Fn(i64) -> (f64, f64, f64, f64, Option<&'static str>)) -> Vec<Tick> {
        (0..n)
            .map(|k| {
                let (x, y, theta, v, near) = f(k);
                Tick {
                    t_ns: k * S / 2,
                    x,
                    y,
                    theta,
                    v,
                    near: near.map(|o| names().id(o)),
                }
            })
            .collect()
    }

    #[test]
    fn robots_at_one_box_are_joint_and_name_it() {
        let p = CouplingParams::default();
        let a = track(20, |k| (k as f64 * 0.1, 0.0, 0.0, 0.2, Some("box1")));
        let b = track(20, |k| (k as f64 * 0.1, 0.7, 0.0, 0.2, Some("box1")));
        let e = evidence(("a", &a), ("b", &b), (0, 10 * S), "b", &p, &names()).expect("coupled");
        assert_eq!(e.object.as_deref(), Some("box1"));
        assert_eq!(e.mean_distance_mm, 700);
        assert_eq!(e.overlap_ns, 10 * S);
    }

    #[test]
    fn robots_searching_apart_are_not_joint() {
        let p = CouplingParams::default();
        // Same speed and heading, 4 m apart: in sync, but not coupled.
        let a = track(20, |k| (k as f64 * 0.1, 0.0, 0.0, 0.3, None));
        let b = track(20, |k| (k as f64 * 0.1, 4.0, 0.0, 0.3, None));
        assert_eq!(
            evidence(("a", &a), ("b", &b), (0, 10 * S), "b", &p, &names()),
            None
        );
    }

    #[test]
    fn robots_at_different_boxes_are_not_joint() {
        let p = CouplingParams::default();
        let a = track(20, |_| (0.0, 0.0, 0.0, 0.0, Some("box1")));
        let b = track(20, |_| (0.0, 1.0, 0.0, 0.0, Some("box2")));
        assert_eq!(
            evidence(("a", &a), ("b", &b), (0, 10 * S), "b", &p, &names()),
            None
        );
    }

    #[test]
    fn robots_driving_side_by_side_are_joint_and_idle_neighbours_are_not() {
        let p = CouplingParams::default();
        let a = track(20, |k| (k as f64 * 0.15, 0.0, 0.05, 0.3, None));
        let b = track(20, |k| (k as f64 * 0.15, 1.0, -0.05, 0.32, None));
        let e = evidence(("a", &a), ("b", &b), (0, 10 * S), "a", &p, &names()).expect("coupled");
        assert_eq!((e.robot.as_str(), e.object), ("a", None));
        // Standing still side by side is not moving together.
        let a = track(20, |_| (0.0, 0.0, 0.0, 0.0, None));
        let b = track(20, |_| (0.0, 1.0, 0.0, 0.0, None));
        assert_eq!(
            evidence(("a", &a), ("b", &b), (0, 10 * S), "b", &p, &names()),
            None
        );
    }

    #[test]
    fn the_answer_is_the_same_whichever_robot_asks() {
        let p = CouplingParams::default();
        let a = track(30, |k| {
            (
                k as f64 * 0.1,
                0.0,
                0.0,
                0.2,
                (k % 3 != 0).then_some("box1"),
            )
        });
        // b ticks a quarter tick later and misses the box at other ticks.
        let b: Vec<Tick> = track(30, |k| {
            (
                k as f64 * 0.1,
                0.6,
                0.0,
                0.2,
                (k % 2 == 0).then_some("box1"),
            )
        })
        .into_iter()
        .map(|mut t| {
            t.t_ns += S / 8;
            t
        })
        .collect();
        let ab = evidence(("a", &a), ("b", &b), (S, 12 * S), "b", &p, &names());
        let ba = evidence(("b", &b), ("a", &a), (S, 12 * S), "b", &p, &names());
        assert_eq!(ab, ba);
    }

    #[test]
    fn too_few_ticks_are_no_evidence() {
        let p = CouplingParams::default();
        let a = track(2, |_| (0.0, 0.0, 0.0, 0.0, Some("box1")));
        let b = track(2, |_| (0.0, 0.5, 0.0, 0.0, Some("box1")));
        assert_eq!(
            evidence(("a", &a), ("b", &b), (0, S), "b", &p, &names()),
            None
        );
    }

    #[test]
    fn the_cache_answers_as_evidence_does_and_forgets_when_a_tick_lands_inside() {
        let p = CouplingParams::default();
        let a = track(20, |k| (k as f64 * 0.1, 0.0, 0.0, 0.2, Some("box1")));
        let b = track(20, |k| (k as f64 * 0.1, 0.7, 0.0, 0.2, Some("box1")));
        let mut cache = EvidenceCache::default();
        let span = (0, 10 * S);
        let direct = evidence(("a", &a), ("b", &b), span, "b", &p, &names());
        assert!(direct.is_some());
        let asked = |cache: &mut EvidenceCache, a: &[Tick], b: &[Tick], other| {
            cache.evidence(("a", 0, a), ("b", 1, b), span, other, &p, &names())
        };
        assert_eq!(asked(&mut cache, &a, &b, "b"), direct);
        // Asked the other way round, it names the other robot.
        let from_b = cache.evidence(("b", 1, &b), ("a", 0, &a), span, "a", &p, &names());
        assert_eq!(
            from_b,
            evidence(("b", &b), ("a", &a), span, "a", &p, &names())
        );
        assert_eq!(from_b.map(|e| e.robot), Some("a".to_string()));
        // b turns out to have been elsewhere: a tick after the span changes nothing,
        // one inside it makes the cache work the span out again.
        let away: Vec<Tick> = b
            .iter()
            .map(|t| Tick {
                near: None,
                y: 9.0,
                ..t.clone()
            })
            .collect();
        cache.tick_at(11 * S);
        assert_eq!(asked(&mut cache, &a, &away, "b"), direct);
        cache.tick_at(5 * S);
        assert_eq!(asked(&mut cache, &a, &away, "b"), None);
        // Generations keep what is asked for and drop the rest once the cache grows:
        // with 5 000 new spans asked about per revision, it holds at most five
        // revisions' worth, the latest among them.
        let key = |g: i64, k: i64| (0, 1, g * 10_000 + k, 10 * S);
        for g in 0..8 {
            cache.next_generation();
            for k in 0..5000 {
                let (_, _, start, end) = key(g, k);
                cache.evidence(("a", 0, &a), ("b", 1, &b), (start, end), "b", &p, &names());
            }
            assert!(
                cache.entries.len() <= 5 * 5000 + 2,
                "revision {g}: {}",
                cache.entries.len()
            );
        }
        assert!(!cache.entries.contains_key(&key(0, 0)));
        assert!(cache.entries.contains_key(&key(7, 4999)));
    }
}
