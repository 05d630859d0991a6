//! Windows of event time, and the clustering problem of one window.

use foldhash::{HashMap, HashMapExt};

use jointplan_schemas::EntityId;

use super::groups;
use super::labels::nearest_index;
use super::segmenter::Segmenter;
use crate::resample::resample;
use crate::spectral::{Clustering, EventLink, Sample};

/// A window of event time: the ticks, sightings and events it holds.
#[derive(Clone, Copy, Debug)]
pub(super) struct Window {
    pub(super) index: i64,
    /// Origin of the samples' time.
    pub(super) origin_ns: i64,
    /// Inputs at or after this time belong to the window...
    pub(super) start_ns: i64,
    /// ...and before this one.
    pub(super) end_ns: i64,
    /// The last event-time ms the window holds; `None` for the whole history.
    pub(super) end_ms: Option<i64>,
    /// Its length, to scale the samples of trajectories that cover part of it.
    pub(super) len_ns: Option<i64>,
}

impl Window {
    pub(super) fn whole(origin_ns: i64) -> Self {
        Self {
            index: 0,
            origin_ns,
            start_ns: i64::MIN,
            end_ns: i64::MAX,
            end_ms: None,
            len_ns: None,
        }
    }

    /// Window `i` of `w` ms from `t0` ms holds event-time ms `[t0 + i w, t0 + (i + 1) w)`.
    pub(super) fn of(i: i64, w: i64, t0: i64) -> Self {
        let ns = |m: i64| m.saturating_mul(1_000_000);
        let start = t0.saturating_add(i.saturating_mul(w));
        Self {
            index: i,
            origin_ns: ns(start),
            start_ns: ns(start),
            end_ns: ns(start.saturating_add(w)),
            end_ms: Some(start.saturating_add(w) - 1),
            len_ns: Some(ns(w)),
        }
    }

    /// The part of a time-sorted slice inside the window.
    pub(super) fn slice<'a, T>(&self, items: &'a [T], t: impl Fn(&T) -> i64) -> (usize, &'a [T]) {
        let lo = items.partition_point(|x| t(x) < self.start_ns);
        let hi = items.partition_point(|x| t(x) < self.end_ns);
        (lo, &items[lo..hi.max(lo)])
    }
}

/// Event-time ms of a time stamp, as timely times are.
pub(super) fn ms_of(t_ns: i64) -> i64 {
    t_ns.div_euclid(1_000_000)
}

/// The window (of `w` ms from `t0` ms) holding time `t_ns`.
pub(super) fn window_of(t_ns: i64, w: i64, t0: i64) -> i64 {
    (ms_of(t_ns) - t0).div_euclid(w)
}

/// A point of a trajectory: `(t_ns, x, y)`.
type Point = (i64, f64, f64);

/// A window whose clustering is kept.
#[derive(Clone, Copy, Debug)]
pub(super) struct Frozen {
    pub(super) index: i64,
    pub(super) start_ns: i64,
    /// The first class the window's clustering allocated.
    pub(super) class_start: u32,
}

/// One window's clustering: per robot, the index of its first tick in the window and
/// the labels of its ticks there.
pub(super) type WindowLabels = Vec<(String, usize, Vec<u32>)>;

/// One window's clustering problems, one per interaction group (made by the
/// segmenter, solved anywhere). The segmenter leaves the window whole; finding its
/// interaction groups and splitting it into them ([`WindowProblem::split`]) is left to
/// whoever solves it, so it runs off the dataflow's worker.
#[derive(Debug)]
pub(super) struct WindowProblem {
    pub(super) window: Window,
    pub(super) groups: Vec<GroupProblem>,
    whole: Option<Whole>,
    /// Samples of the groups whose problems were taken out to be solved elsewhere.
    taken_samples: usize,
}

/// A window's problem before it is split into interaction groups.
#[derive(Debug)]
struct Whole {
    problem: GroupProblem,
    /// The entity of each of `problem.robots`.
    robot_entity: Vec<u32>,
    /// The number of entities.
    entities: usize,
    /// `SegmentParams::interaction_radius_m`.
    radius: Option<f64>,
    /// "At the same time": within the samples' spacing, in seconds.
    dt: f64,
}

/// The clustering problem of one interaction group of one window: its entities'
/// samples and event links (entities numbered within the group), and what maps the
/// labels back to its robots' ticks.
#[derive(Debug)]
pub(super) struct GroupProblem {
    pub(super) samples: Vec<Sample>,
    pub(super) links: Vec<EventLink>,
    robots: Vec<RobotSamples>,
}

/// A robot's ticks in a window and its entity's samples there.
#[derive(Debug)]
struct RobotSamples {
    robot: String,
    /// Index of its first tick in the window.
    first: usize,
    /// Times of its ticks in the window.
    ticks: Vec<i64>,
    /// Index of its entity's first sample.
    offset: usize,
    /// Times of its entity's samples.
    sample_times: Vec<i64>,
}

impl WindowProblem {
    /// Finds the window's interaction groups and splits it into one problem per group
    /// (once; later calls do nothing).
    pub(super) fn split(&mut self) {
        let Some(whole) = self.whole.take() else {
            return;
        };
        let Whole {
            problem,
            robot_entity,
            entities,
            radius,
            dt,
        } = whole;
        let group = match radius {
            Some(radius) => groups::groups(entities, &problem.samples, &problem.links, radius, dt),
            None => vec![0; entities],
        };
        self.groups = split_groups(
            &group,
            problem.samples,
            problem.links,
            problem.robots,
            &robot_entity,
        );
    }

    /// Each robot tick takes the label of its entity's nearest sample in its group's
    /// clustering (one per group, in order); the labels of each group follow those of
    /// the groups before it, so groups never share a label.
    pub(super) fn labels(self, clusterings: &[Clustering]) -> WindowLabels {
        let mut out = Vec::new();
        let mut base = 0u32;
        for (group, clustering) in self.groups.into_iter().zip(clusterings) {
            for r in group.robots {
                let labels = r
                    .ticks
                    .iter()
                    .map(|&t| {
                        let i = nearest_index(&r.sample_times, t);
                        base + clustering.labels.get(r.offset + i).copied().unwrap_or(0)
                    })
                    .collect();
                out.push((r.robot, r.first, labels));
            }
            base += clustering.k.max(1) as u32;
        }
        // Robots in name order, as one problem of the whole window would give them.
        out.sort_by(|a, b| a.0.cmp(&b.0));
        out
    }

    /// Samples in all groups (those taken out by [`WindowProblem::take_group`] too).
    pub(super) fn samples(&self) -> usize {
        self.taken_samples + self.groups.iter().map(|g| g.samples.len()).sum::<usize>()
    }

    /// Group `g`'s samples and event links, taken out to be solved elsewhere; what
    /// maps its labels back to the robots' ticks stays.
    pub(super) fn take_group(&mut self, g: usize) -> (Vec<Sample>, Vec<EventLink>) {
        let Some(group) = self.groups.get_mut(g) else {
            return (Vec::new(), Vec::new());
        };
        self.taken_samples += group.samples.len();
        (
            std::mem::take(&mut group.samples),
            std::mem::take(&mut group.links),
        )
    }
}

/// Splits one window's problem (entities `0..n`, robots first) into its interaction
/// groups (`group[e]`: the lowest entity of `e`'s group), in order of their lowest
/// entity. A group without a robot has nothing to label and is left out. Entities keep
/// their order within a group, so a window of one group is the problem unchanged.
fn split_groups(
    group: &[u32],
    samples: Vec<Sample>,
    links: Vec<EventLink>,
    robots: Vec<RobotSamples>,
    robot_entity: &[u32],
) -> Vec<GroupProblem> {
    if group.iter().all(|&g| g == 0) {
        return vec![GroupProblem {
            samples,
            links,
            robots,
        }];
    }
    // Per entity: its group's position and its index within the group.
    let mut roots: Vec<u32> = group.to_vec();
    roots.sort_unstable();
    roots.dedup();
    let mut sizes = vec![0u32; roots.len()];
    let mut place: Vec<(usize, u32)> = Vec::with_capacity(group.len());
    for &g in group {
        let k = roots.partition_point(|&r| r < g);
        place.push((k, sizes[k]));
        sizes[k] += 1;
    }
    let mut problems: Vec<GroupProblem> = (0..roots.len())
        .map(|_| GroupProblem {
            samples: Vec::new(),
            links: Vec::new(),
            robots: Vec::new(),
        })
        .collect();
    // Sample offsets change: entity `e`'s first sample moves to the end of its group's
    // samples so far (an entity's samples are contiguous).
    let mut new_offset = vec![0usize; group.len()];
    let mut seen = vec![false; group.len()];
    for s in samples {
        let Some(&(k, e)) = place.get(s.entity as usize) else {
            continue;
        };
        let p = &mut problems[k];
        if !seen[s.entity as usize] {
            seen[s.entity as usize] = true;
            new_offset[s.entity as usize] = p.samples.len();
        }
        p.samples.push(Sample { entity: e, ..s });
    }
    for l in links {
        let (Some(&(ka, a)), Some(&(kb, b))) = (place.get(l.a as usize), place.get(l.b as usize))
        else {
            continue;
        };
        if ka == kb {
            problems[ka].links.push(EventLink { a, b, ..l });
        }
    }
    for (mut r, &e) in robots.into_iter().zip(robot_entity) {
        let Some(&(k, _)) = place.get(e as usize) else {
            continue;
        };
        r.offset = new_offset[e as usize];
        problems[k].robots.push(r);
    }
    problems.retain(|p| !p.robots.is_empty());
    problems
}

/// The event links of earlier re-clusterings. Events only ever arrive, so while the
/// entities (and their order) and the time origin stay the same, the links of the
/// events seen before are unchanged and only the new events need linking.
#[derive(Debug, Default)]
pub(super) struct LinkCache {
    entities: Vec<EntityId>,
    t0: i64,
    events_linked: usize,
    links: Vec<EventLink>,
}

impl Segmenter {
    /// The clustering problem of one window: every entity's part of it resampled, its
    /// events linked, and what maps the samples' labels back to the robots' ticks.
    pub(super) fn prepare_window(&mut self, window: &Window) -> WindowProblem {
        let secs = |t: i64| (t - window.origin_ns) as f64 * 1e-9;
        let n_t = self.params.n_t;
        // Samples per trajectory: N_T in a window that is over; in the window still
        // filling, N_T times the part of it that has passed (the newest robot tick),
        // so its clustering grows with it instead of costing a whole window's at once.
        let n = match window.len_ns {
            Some(len) if len > 0 => {
                let newest = self
                    .robots
                    .values()
                    .filter_map(|r| window.slice(&r.ticks, |t| t.0).1.last().map(|t| t.0))
                    .max()
                    .unwrap_or(window.start_ns);
                let passed = (newest - window.start_ns) as f64 / len as f64;
                ((n_t as f64 * passed).ceil() as usize).clamp(2.min(n_t), n_t)
            }
            _ => n_t,
        };
        let samples_for = |_: &[(i64, f64, f64)]| n;

        // Entities: robots first (in the names' order), then tracked objects (in their
        // ids'); a robot's entity is the id of its name, as others see it.
        let mut entity_index: HashMap<EntityId, u32> = HashMap::new();
        let mut entities: Vec<EntityId> = Vec::new();
        let mut samples = Vec::new();
        let mut sample_times: Vec<Vec<i64>> = Vec::new();
        let mut sample_offset = Vec::new();
        let mut robot_ticks: Vec<(&str, usize, &[Point])> = Vec::new();
        for (name, entity, track) in self
            .robots
            .iter()
            .map(|(n, r)| (Some(n.as_str()), EntityId::of(n), r.ticks.as_slice()))
            // Robot ticks and sightings are in time order (`push` keeps them so).
            .chain(self.objects.iter().map(|(&o, s)| (None, o, s.as_slice())))
        {
            let (first, part) = window.slice(track, |s| s.0);
            let rs = resample(part, samples_for(part));
            if rs.is_empty() {
                continue;
            }
            if let Some(name) = name {
                robot_ticks.push((name, first, part));
            }
            let e = sample_times.len() as u32;
            entity_index.insert(entity, e);
            entities.push(entity);
            sample_offset.push(samples.len());
            sample_times.push(rs.iter().map(|s| s.0).collect());
            samples.extend(rs.iter().map(|&(t, x, y)| Sample {
                entity: e,
                x,
                y,
                t: secs(t),
            }));
        }
        // Events only ever arrive, in time order: while the window's entities and
        // origin stay the same, the links made before are kept and only new events
        // are linked.
        let (events_from, events) = window.slice(&self.events, |e| e.t_ns);
        let events_to = events_from + events.len();
        let cache = &mut self.link_cache;
        if cache.t0 != window.origin_ns
            || cache.events_linked < events_from
            || cache.events_linked > events_to
            || cache.entities != entities
        {
            cache.entities.clone_from(&entities);
            cache.t0 = window.origin_ns;
            cache.events_linked = events_from;
            cache.links.clear();
        }
        cache.links.extend(
            self.events[cache.events_linked..events_to]
                .iter()
                .filter_map(|ev| {
                    let a = *entity_index.get(&ev.observer)?;
                    let b = *entity_index.get(&ev.subject)?;
                    Some(EventLink {
                        a,
                        b,
                        t: secs(ev.t_ns),
                        importance: ev.importance,
                    })
                }),
        );
        cache.events_linked = events_to;
        let links = cache.links.clone();
        // "At the same time": within the samples' spacing.
        let dt = sample_times
            .iter()
            .filter(|t| t.len() >= 2)
            .map(|t| (t[t.len() - 1] - t[0]) as f64 * 1e-9 / (t.len() - 1) as f64)
            .fold(0.0, f64::max);
        let robot_entity: Vec<u32> = robot_ticks
            .iter()
            .map(|(n, _, _)| entity_index[&EntityId::of(n)])
            .collect();
        let robots = robot_ticks
            .into_iter()
            .map(|(name, first, ticks)| {
                let e = entity_index[&EntityId::of(name)] as usize;
                RobotSamples {
                    robot: name.to_string(),
                    first,
                    ticks: ticks.iter().map(|t| t.0).collect(),
                    offset: sample_offset[e],
                    sample_times: std::mem::take(&mut sample_times[e]),
                }
            })
            .collect();
        WindowProblem {
            window: *window,
            groups: Vec::new(),
            taken_samples: 0,
            whole: Some(Whole {
                problem: GroupProblem {
                    samples,
                    links,
                    robots,
                },
                robot_entity,
                entities: entities.len(),
                radius: self.params.interaction_radius_m,
                dt: dt.max(1e-3),
            }),
        }
    }
}
