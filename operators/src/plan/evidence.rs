//! The coupling evidence of two robots over a span, and what the plan keeps of it
//! between revisions.
//!
//! `evidence` pairs the two tracks' ticks inside a span (see [`coupling`](super::coupling)
//! for the rules) and sums what the pairs show ([`Pairing`]). A span between two steps
//! that are over recurs unchanged from one revision to the next, and [`EvidenceCache`]
//! answers it again from its entry. A span between two steps still going on grows by a
//! tick or so per revision; working it out afresh each time would cost the length of
//! the steps on every revision, so the cache also keeps, per robot pair and span
//! start, the pairing so far: a tick whose nearest partner lies inside the span already
//! is paired for good (a later tick of the partner is farther away), and only the
//! ticks after the partner's last one are paired again on each revision. The answers
//! are those of `evidence` bit for bit: the sums are taken in the same order.

use foldhash::HashMap;
use std::borrow::Cow;
use std::collections::BTreeMap;

use jointplan_schemas::{EntityId, EntityNames, JointEvidence};

use super::coupling::{angle_diff, CouplingParams, Tick};

/// What the pairs of two tracks over a span show, summed in tick order.
#[derive(Clone, Debug, Default)]
struct Pairing {
    paired: usize,
    distance_sum: f64,
    /// How many pairs had both robots at each object, by number.
    at_object: BTreeMap<EntityId, usize>,
    /// The distance of each pair moving together, in order.
    together: Vec<f64>,
}

/// Where a [`Pairing`] stood before some pairs were added, to take them back.
struct Mark {
    paired: usize,
    distance_sum: f64,
    together: usize,
    objects: Vec<EntityId>,
}

impl Pairing {
    /// Adds the pair `(p, q)`; returns the object both are at, if any.
    fn add(&mut self, p: &Tick, q: &Tick, params: &CouplingParams) -> Option<EntityId> {
        self.paired += 1;
        let d = (p.x - q.x).hypot(p.y - q.y);
        self.distance_sum += d;
        let object = match (p.near, q.near) {
            (Some(o), Some(o2)) if o == o2 => {
                *self.at_object.entry(o).or_default() += 1;
                Some(o)
            }
            _ => None,
        };
        if d <= params.coupling_distance_m
            && p.v.abs() >= params.min_speed
            && q.v.abs() >= params.min_speed
            && (p.v - q.v).abs() <= params.max_speed_diff
            && angle_diff(p.theta, q.theta) <= params.max_heading_diff_rad
        {
            self.together.push(d);
        }
        object
    }

    fn mark(&self) -> Mark {
        Mark {
            paired: self.paired,
            distance_sum: self.distance_sum,
            together: self.together.len(),
            objects: Vec::new(),
        }
    }

    /// Takes back every pair added since `mark` (whose objects it lists).
    fn rewind(&mut self, mark: Mark) {
        self.paired = mark.paired;
        self.distance_sum = mark.distance_sum;
        self.together.truncate(mark.together);
        for o in mark.objects {
            if let Some(n) = self.at_object.get_mut(&o) {
                *n -= 1;
                if *n == 0 {
                    self.at_object.remove(&o);
                }
            }
        }
    }

    /// The evidence the pairs give over `(start, end)`, naming `other`, if they show
    /// a coupling.
    fn finish(
        &self,
        (start, end): (i64, i64),
        other: &str,
        params: &CouplingParams,
        objects: &EntityNames,
    ) -> Option<JointEvidence> {
        if self.paired < params.min_ticks.max(1) {
            return None;
        }
        let enough = |n: usize| n as f64 >= params.min_fraction * self.paired as f64;
        let at: usize = self.at_object.values().sum();
        // The object at most often; ties to the name that sorts first.
        let object = enough(at)
            .then(|| {
                // An object not named (yet) is called by its id.
                let mut best: Option<(Cow<'_, str>, usize)> = None;
                for (&o, &n) in &self.at_object {
                    let name = objects
                        .name(o)
                        .map_or_else(|| Cow::Owned(o.to_string()), Cow::Borrowed);
                    if best
                        .as_ref()
                        .is_none_or(|(b, bn)| n > *bn || (n == *bn && name < *b))
                    {
                        best = Some((name, n));
                    }
                }
                best.map(|(o, _)| o.into_owned())
            })
            .flatten();
        let moving_together = enough(self.together.len()) && {
            let n = self.together.len() as f64;
            let mean = self.together.iter().sum::<f64>() / n;
            let var = self
                .together
                .iter()
                .map(|d| (d - mean).powi(2))
                .sum::<f64>()
                / n;
            var.sqrt() <= params.max_distance_std_m
        };
        if object.is_none() && !moving_together {
            return None;
        }
        let mean_m = self.distance_sum / self.paired as f64;
        Some(JointEvidence {
            robot: other.to_string(),
            overlap_ns: end - start,
            mean_distance_mm: (mean_m * 1000.0).round().clamp(0.0, u32::MAX as f64) as u32,
            object,
        })
    }
}

/// The ticks of `t` inside `[start, end]`.
fn inside(t: &[Tick], start: i64, end: i64) -> &[Tick] {
    let lo = t.partition_point(|x| x.t_ns < start);
    let hi = t.partition_point(|x| x.t_ns <= end);
    &t[lo..hi.max(lo)]
}

/// The pairing tolerance in ns.
fn tolerance_ns(params: &CouplingParams) -> i64 {
    i64::try_from(params.pair_tolerance_ms)
        .unwrap_or(i64::MAX)
        .saturating_mul(1_000_000)
}

/// Pairs each tick of `ta` with its nearest tick of `tb` (the earlier one on ties),
/// `j` the index in `tb` to look from (the nearest tick of the tick before, or 0), and
/// hands each pair within `tolerance` to `pair`. Leaves `j` at the last tick's nearest.
fn walk(
    ta: &[Tick],
    tb: &[Tick],
    j: &mut usize,
    tolerance: i64,
    mut pair: impl FnMut(&Tick, &Tick),
) {
    for p in ta {
        while *j + 1 < tb.len() && (tb[*j + 1].t_ns - p.t_ns).abs() < (tb[*j].t_ns - p.t_ns).abs() {
            *j += 1;
        }
        let Some(q) = tb.get(*j) else { break };
        if (q.t_ns - p.t_ns).abs() <= tolerance {
            pair(p, q);
        }
    }
}

/// Whether robots `a` and `b` (tracks `ta`, `tb`) are coupled over `[start, end]`,
/// and the evidence naming `other` (one of the two) if they are. The answer does not
/// depend on which of the two robots asks. The plan asks [`EvidenceCache`], whose
/// answers the tests hold to this one's.
#[cfg(test)]
pub(crate) fn evidence(
    (a, ta): (&str, &[Tick]),
    (b, tb): (&str, &[Tick]),
    (start, end): (i64, i64),
    other: &str,
    params: &CouplingParams,
    objects: &EntityNames,
) -> Option<JointEvidence> {
    if end <= start {
        return None;
    }
    // The robot whose name sorts first leads the pairing.
    let (ta, tb) = if a <= b { (ta, tb) } else { (tb, ta) };
    let (ta, tb) = (inside(ta, start, end), inside(tb, start, end));
    let mut pairing = Pairing::default();
    walk(ta, tb, &mut 0, tolerance_ns(params), |p, q| {
        pairing.add(p, q, params);
    });
    pairing.finish((start, end), other, params, objects)
}

/// The pairing of one robot pair from one span start, as far as it is final.
#[derive(Debug, Default)]
struct Running {
    pairing: Pairing,
    /// The leading robot's last tick paired for good, and its nearest partner tick.
    through: Option<(i64, i64)>,
    /// The latest span end asked with this start: a shorter span starts again.
    end: i64,
    generation: u64,
}

impl Running {
    /// The evidence over `(start, end)` of the leading track `ta` and the other
    /// `tb`: the ticks paired for good are not paired again, and those of them that
    /// become final now are kept.
    fn evidence(
        &mut self,
        (ta, tb): (&[Tick], &[Tick]),
        (start, end): (i64, i64),
        other: &str,
        params: &CouplingParams,
        objects: &EntityNames,
    ) -> Option<JointEvidence> {
        if end < self.end {
            let generation = self.generation;
            *self = Self {
                generation,
                ..Self::default()
            };
        }
        self.end = end;
        let (ta, tb) = (inside(ta, start, end), inside(tb, start, end));
        let (rest, mut j) = match self.through {
            Some((p, q)) => (
                &ta[ta.partition_point(|t| t.t_ns <= p)..],
                tb.partition_point(|t| t.t_ns < q),
            ),
            None => (ta, 0),
        };
        // A tick no later than the partner's last is paired for good.
        let last_b = tb.last().map_or(i64::MIN, |t| t.t_ns);
        let (final_, open) = rest.split_at(rest.partition_point(|t| t.t_ns <= last_b));
        let tolerance = tolerance_ns(params);
        let pairing = &mut self.pairing;
        walk(final_, tb, &mut j, tolerance, |p, q| {
            pairing.add(p, q, params);
        });
        if let (Some(p), Some(q)) = (final_.last(), tb.get(j)) {
            self.through = Some((p.t_ns, q.t_ns));
        }
        let mut mark = pairing.mark();
        walk(open, tb, &mut j, tolerance, |p, q| {
            mark.objects.extend(pairing.add(p, q, params));
        });
        let found = pairing.finish((start, end), other, params, objects);
        pairing.rewind(mark);
        found
    }
}

/// A robot pair and a span `(start_ns, end_ns)`, the lower robot id first.
type SpanKey = (u32, u32, i64, i64);

/// Evidence already worked out, by robot pair and span, and the pairings of spans
/// still growing, by robot pair and start.
///
/// The evidence of a span depends only on both robots' ticks inside it. The plan asks
/// about a span only once it holds every tick up to the span's end (a step ends at a
/// tick it has applied, and ticks come in time order), so an answer stays right for as
/// long as no tick is added inside a span after the fact: [`EvidenceCache::tick_at`]
/// forgets everything when a tick comes at or before the end of a span asked about,
/// whatever the order of calls. Most spans recur from one revision to the next: a step
/// that is over, against any step that overlaps it, keeps its span while the open
/// steps grow; a span between two open steps keeps its start and grows, and its
/// pairing so far is kept (see the module docs).
///
/// Memory stays bounded by generations: every revision is one, and once the cache has
/// doubled since its last sweep, a sweep drops what no revision since the last sweep
/// asked for.
#[derive(Debug, Default)]
pub(crate) struct EvidenceCache {
    entries: HashMap<SpanKey, (Option<JointEvidence>, u64)>,
    running: HashMap<(u32, u32, i64), Running>,
    generation: u64,
    swept_at: u64,
    kept: usize,
    /// The latest end of a span asked about.
    latest_end: i64,
}

impl EvidenceCache {
    /// Starts the next generation, sweeping first if the cache has doubled.
    pub(crate) fn next_generation(&mut self) {
        let held = self.entries.len() + self.running.len();
        if held > (2 * self.kept).max(4096) {
            let since = self.swept_at;
            self.entries.retain(|_, (_, g)| *g >= since);
            self.running.retain(|_, r| r.generation >= since);
            self.kept = self.entries.len() + self.running.len();
            self.swept_at = self.generation + 1;
        }
        self.generation += 1;
    }

    /// Takes note of a tick at `t_ns` added to a track: every answer is forgotten if it
    /// may fall inside a span already asked about.
    pub(crate) fn tick_at(&mut self, t_ns: i64) {
        if t_ns <= self.latest_end && !(self.entries.is_empty() && self.running.is_empty()) {
            self.entries.clear();
            self.running.clear();
            self.kept = 0;
        }
    }

    /// The evidence for robots `a` (id `ia`) and `b` (id `ib`) over `span`, naming
    /// `other`, from the cache when it is there.
    pub(crate) fn evidence(
        &mut self,
        (a, ia, ta): (&str, u32, &[Tick]),
        (b, ib, tb): (&str, u32, &[Tick]),
        span: (i64, i64),
        other: &str,
        params: &CouplingParams,
        objects: &EntityNames,
    ) -> Option<JointEvidence> {
        let key = (ia.min(ib), ia.max(ib), span.0, span.1);
        self.latest_end = self.latest_end.max(span.1);
        let generation = self.generation;
        let running = &mut self.running;
        let (found, used) = self.entries.entry(key).or_insert_with(|| {
            if span.1 <= span.0 {
                return (None, generation);
            }
            let r = running.entry((key.0, key.1, span.0)).or_default();
            r.generation = generation;
            // The robot whose name sorts first leads the pairing.
            let tracks = if a <= b { (ta, tb) } else { (tb, ta) };
            (r.evidence(tracks, span, other, params, objects), generation)
        });
        *used = generation;
        let mut found = found.clone()?;
        if found.robot != other {
            found.robot = other.to_string();
        }
        Some(found)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: i64 = 1_000_000_000;

    /// The tests' objects, `box1` and `box2`.
    fn names() -> EntityNames {
        let mut names = EntityNames::default();
        names.insert(EntityId::of("box1"), "box1");
        names.insert(EntityId::of("box2"), "box2");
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
                    near: near.map(EntityId::of),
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

    #[test]
    fn growing_spans_answer_as_evidence_does() {
        // Two robots ticking at uneven times (now and then silent for seconds), at one
        // box or another part of the time and driving side by side part of the time;
        // spans from several starts grow by a tick or so per revision, as spans between
        // open steps do, and now and then shrink (a revision takes a tick back).
        let p = CouplingParams::default();
        let objects = names();
        let mut rng = jointplan_schemas::rng::SplitMix64::new(11);
        let track = |rng: &mut jointplan_schemas::rng::SplitMix64, y: f64| {
            let mut t = 0;
            let mut out = Vec::new();
            while t < 60 * S {
                t += S / 5 + (rng.next_f64() * 0.5 * S as f64) as i64;
                if rng.next_f64() < 0.03 {
                    t += 3 * S;
                }
                let phase = (t / (7 * S)) % 3;
                out.push(Tick {
                    t_ns: t,
                    x: t as f64 / S as f64 * 0.2,
                    y: y + rng.next_f64() * 0.1,
                    theta: if phase == 1 { 0.0 } else { rng.next_f64() },
                    v: if phase == 2 {
                        0.0
                    } else {
                        0.2 + rng.next_f64() * 0.05
                    },
                    near: match (phase, rng.next_f64() < 0.8) {
                        (0, true) => Some(EntityId::of("box1")),
                        (2, true) => Some(EntityId::of("box2")),
                        _ => None,
                    },
                });
            }
            out
        };
        let (mut some, mut none) = (0, 0);
        for _ in 0..10 {
            let (a, b) = (track(&mut rng, 0.0), track(&mut rng, 0.6));
            let mut cache = EvidenceCache::default();
            for start in [0, 2 * S + S / 3, 11 * S, 30 * S] {
                let mut end = start;
                while end < 60 * S {
                    end += (rng.next_f64() * 0.7 * S as f64) as i64;
                    if rng.next_f64() < 0.05 {
                        end -= S;
                    }
                    cache.next_generation();
                    let (got, want) = if rng.next_f64() < 0.5 {
                        let got = cache.evidence(
                            ("a", 0, &a),
                            ("b", 1, &b),
                            (start, end),
                            "b",
                            &p,
                            &objects,
                        );
                        (
                            got,
                            evidence(("a", &a), ("b", &b), (start, end), "b", &p, &objects),
                        )
                    } else {
                        let got = cache.evidence(
                            ("b", 1, &b),
                            ("a", 0, &a),
                            (start, end),
                            "a",
                            &p,
                            &objects,
                        );
                        (
                            got,
                            evidence(("b", &b), ("a", &a), (start, end), "a", &p, &objects),
                        )
                    };
                    assert_eq!(got, want, "span {start}..{end}");
                    if want.is_some() {
                        some += 1;
                    } else {
                        none += 1;
                    }
                }
            }
        }
        assert!(some > 100 && none > 100, "{some} coupled, {none} not");
    }
}
