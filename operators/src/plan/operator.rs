//! The plan operator: stashes updates by time and emits a revision once the frontier
//! passes each time.

use std::cell::RefCell;
use std::rc::Rc;
use std::time::Instant;

use jointplan_schemas::{EntityId, Revision, RobotId};
use serde::{Deserialize, Serialize};
use timely::dataflow::channels::pact::Exchange;
use timely::dataflow::operators::generic::Operator;
use timely::dataflow::StreamVec;

use super::coupling::Motion;
use super::{CountTriple, PlanState};
use crate::segment::AssignmentTriple;
use crate::stash::Stash;

/// What the plan operator takes besides confidences: assignment updates (which carry
/// their own time) and each tick's motion (at its stamp).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum PlanInput {
    /// An assignment update.
    Assign(AssignmentTriple),
    /// A robot tick's motion.
    Motion(Motion),
    /// A robot's name, at its first tick.
    Name(RobotId, String),
    /// An object's name, at the first tick (on some worker) that remembers it.
    ObjectName(EntityId, String),
    /// No assignment of a tick before this time (ns) changes any more: what only
    /// those ticks need is folded ([`PlanState::seal`]).
    Seal(i64),
}

/// The updates of one time: names, assignments, motions and counts, and a seal.
#[derive(Default)]
struct Batch {
    names: Vec<(RobotId, String)>,
    objects: Vec<(EntityId, String)>,
    assigned: Vec<AssignmentTriple>,
    moved: Vec<Motion>,
    counts: Vec<CountTriple>,
    sealed: Option<i64>,
}

/// Builds revisions from assignment, motion and confidence updates, in `state` (its
/// parameters as given). Between activations, `state.borrow_mut().plan()` is the plan
/// of every revision emitted so far.
pub fn build_plan<'scope>(
    inputs: StreamVec<'scope, u64, PlanInput>,
    counts: StreamVec<'scope, u64, CountTriple>,
    state: Rc<RefCell<PlanState>>,
    started: Instant,
) -> StreamVec<'scope, u64, Revision> {
    let to_zero_a = Exchange::new(|_: &PlanInput| 0u64);
    let to_zero_c = Exchange::new(|_: &CountTriple| 0u64);
    inputs.binary_frontier(
        counts,
        to_zero_a,
        to_zero_c,
        "BuildPlan",
        move |_cap, _info| {
            let mut pending: Stash<Batch> = Stash::default();
            move |(input1, frontier1), (input2, frontier2), output| {
                // Updates carry their own times, which may be later than their stamp:
                // each goes to the batch of its own time.
                input1.for_each_stamp(|cap, data| {
                    let Some(c) = cap.retain_least(output.output_index()) else {
                        return;
                    };
                    for d in data.flat_map(|d| d.drain(..)) {
                        match d {
                            PlanInput::Assign(u) => {
                                pending.entry_at(&c, u.1.max(*c.time())).assigned.push(u);
                            }
                            PlanInput::Motion(m) => {
                                pending.entry_at(&c, *c.time()).moved.push(m);
                            }
                            PlanInput::Name(id, name) => {
                                pending.entry_at(&c, *c.time()).names.push((id, name));
                            }
                            PlanInput::ObjectName(id, name) => {
                                pending.entry_at(&c, *c.time()).objects.push((id, name));
                            }
                            PlanInput::Seal(t_ns) => {
                                let sealed = &mut pending.entry_at(&c, *c.time()).sealed;
                                *sealed = Some(sealed.map_or(t_ns, |s| s.max(t_ns)));
                            }
                        }
                    }
                });
                input2.for_each_stamp(|cap, data| {
                    let Some(c) = cap.retain_least(output.output_index()) else {
                        return;
                    };
                    for u in data.flat_map(|d| d.drain(..)) {
                        pending.entry_at(&c, u.1.max(*c.time())).counts.push(u);
                    }
                });
                let passed = |t: &u64| !frontier1.less_equal(t) && !frontier2.less_equal(t);
                let mut state = state.borrow_mut();
                while let Some((cap, batch)) = pending.pop_ready(passed) {
                    let t = *cap.time();
                    // Names first: a robot's first updates come at its first tick.
                    for (id, name) in batch.names {
                        state.name(id, &name);
                    }
                    for (id, name) in batch.objects {
                        state.name_object(id, &name);
                    }
                    for motion in batch.moved {
                        state.moved(motion);
                    }
                    for ((tick, seg), _, diff) in batch.assigned {
                        state.assign(tick, seg, diff);
                    }
                    for ((key, count), _, diff) in batch.counts {
                        state.count(key, count, diff);
                    }
                    let (retracted, added) = state.revise();
                    // After the time's revision: it may still read what is folded.
                    if let Some(t_ns) = batch.sealed {
                        state.seal(t_ns);
                    }
                    if retracted.is_empty() && added.is_empty() {
                        continue;
                    }
                    let revision = Revision {
                        t_ns: (t as i64).saturating_mul(1_000_000),
                        wall_ns: started.elapsed().as_nanos() as u64,
                        retracted,
                        added,
                    };
                    output.session(&cap).give(revision);
                }
            }
        },
    )
}
