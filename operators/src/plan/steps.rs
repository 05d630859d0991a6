//! Building one robot's steps from its segments, and comparing step lists.

use jointplan_schemas::{Confidence, PlanStep};

use super::state::SegSummary;

/// The index of the first segment that differs between `old` and `new` (the shorter
/// length when one is a prefix of the other), or `None` when they are equal.
pub(super) fn first_difference(old: &[SegSummary], new: &[SegSummary]) -> Option<usize> {
    match old.iter().zip(new).position(|(a, b)| a != b) {
        Some(d) => Some(d),
        None if old.len() == new.len() => None,
        None => Some(old.len().min(new.len())),
    }
}

/// Appends to `steps` the steps built from `segs[i0..]` (joint partners empty), and to
/// `first_seg` the index of each one's first segment. A step ends where the next
/// begins, or at its last observation when the next begins more than `max_gap_ns`
/// later (the robot was away) or there is no next; consecutive segments with the same
/// action and cluster are one step unless such a gap lies between them.
pub(super) fn build_steps(
    robot: &str,
    segs: &[SegSummary],
    i0: usize,
    max_gap_ns: i64,
    steps: &mut Vec<PlanStep>,
    first_seg: &mut Vec<usize>,
) {
    let built_from = steps.len();
    for i in i0..segs.len() {
        let seg = &segs[i];
        let end = match segs.get(i + 1) {
            Some(next) if next.first.saturating_sub(seg.last) <= max_gap_ns => next.first,
            _ => seg.last,
        };
        let conf = Confidence::from_counts(seg.counts.map(|c| c.max(0) as u64));
        let action = conf.argmax();
        let own = steps.len() > built_from;
        match steps.last_mut() {
            Some(prev)
                if own
                    && prev.action == action
                    && prev.cluster == seg.cluster
                    && prev.end_ns >= seg.first =>
            {
                prev.end_ns = end;
                let mut c = prev.confidence.counts();
                for (k, v) in conf.counts().iter().enumerate() {
                    c[k] += v;
                }
                prev.confidence = Confidence::from_counts(c);
            }
            _ => {
                steps.push(PlanStep {
                    robot: robot.to_string(),
                    start_ns: seg.first,
                    end_ns: end,
                    action,
                    cluster: seg.cluster,
                    joint_with: Vec::new(),
                    confidence: conf,
                    joint: Vec::new(),
                });
                first_seg.push(i);
            }
        }
    }
}

/// The indices of the steps among `steps` (one robot's, in time order) in the cluster
/// of `step` that overlap it in time.
pub(super) fn overlapping<'a>(
    steps: &'a [PlanStep],
    step: &'a PlanStep,
) -> impl Iterator<Item = usize> + 'a {
    // Steps of one robot do not overlap, so their ends are in order too.
    let lo = steps.partition_point(|s| s.end_ns <= step.start_ns);
    let hi = steps.partition_point(|s| s.start_ns < step.end_ns);
    (lo..hi.max(lo)).filter(move |&i| {
        let s = &steps[i];
        s.cluster == step.cluster && s.start_ns < step.end_ns && step.start_ns < s.end_ns
    })
}

/// Calls `f(true, step)` for every step of one robot's `old` steps not in `new`, and
/// `f(false, step)` for every step of `new` not in `old`; both are in order of
/// (distinct) start times.
pub(super) fn diff_by_start(
    old: &[PlanStep],
    new: &[PlanStep],
    mut f: impl FnMut(bool, &PlanStep),
) {
    let (mut i, mut j) = (0, 0);
    while i < old.len() || j < new.len() {
        match (old.get(i), new.get(j)) {
            (Some(a), Some(b)) if a.start_ns == b.start_ns => {
                if a != b {
                    f(true, a);
                    f(false, b);
                }
                i += 1;
                j += 1;
            }
            (Some(a), b) if b.is_none_or(|b| a.start_ns < b.start_ns) => {
                f(true, a);
                i += 1;
            }
            (_, Some(b)) => {
                f(false, b);
                j += 1;
            }
            (_, None) => break,
        }
    }
}
