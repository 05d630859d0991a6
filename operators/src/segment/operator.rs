//! The timely operator that runs a [`Segmenter`] (see the module docs of
//! [`segment`](super) for its time semantics), and the loop that has its interaction
//! groups solved on every worker.
//!
//! ```text
//!  inputs ──(exchange to 0)── Segment ──ok── assignments, tallies, seals
//!                               ▲   └──err── group jobs ──(exchange by number)── SolveGroups
//!                               └──── solutions (exchange to 0, time + 1) ◀──────────┘
//! ```
//!
//! At a boundary `B` the segmenter makes its windows' problems, splits them into
//! interaction groups on a thread, and sends every group as a job at `B`, holding
//! `B`'s capability; the solutions come back through a feedback edge at `B + 1`
//! (a cycle needs a non-zero step), and once every one is in, the assignment changes
//! go out at `B`. Meanwhile the operator takes no input, so its output is that of
//! [`Segmenter::recluster`], while the operators before it go on with later ticks.

use std::cell::RefCell;
use std::rc::Rc;
use std::sync::mpsc::{Receiver, TryRecvError};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Instant;

use timely::dataflow::channels::pact::Exchange;
use timely::dataflow::operators::core::OkErr;
use timely::dataflow::operators::generic::Operator;
use timely::dataflow::operators::{Capability, ConnectLoop, Feedback};
use timely::dataflow::StreamVec;

use super::segmenter::{GroupJob, GroupSolved, Reclustering, Segmenter};
use super::solve::solve_groups;
use super::{
    AssignmentTriple, Emitted, NameOrder, SegmentInput, SegmentParams, SegmentStats, TallyTriple,
};
use crate::stash::Stash;

/// What the segment operator sends besides group jobs: assignments, or else tallies,
/// or else seals (nested so that two `ok_err`s split them, copying nothing).
type Sent = Result<AssignmentTriple, Result<TallyTriple, i64>>;

/// What the segment operator sends: its updates, and group jobs to solve.
type Out = Result<Sent, GroupJob>;

/// The segment operator's outputs.
pub struct Segmented<'scope> {
    /// Assignment updates of ticks to steps.
    pub assignments: StreamVec<'scope, u64, AssignmentTriple>,
    /// Tallies of coherent ticks per step and hypothesis.
    pub tallies: StreamVec<'scope, u64, TallyTriple>,
    /// Seals, at the boundary that makes them: no assignment of a tick before the
    /// time (ns) changes any more.
    pub sealed: StreamVec<'scope, u64, i64>,
}

/// Runs the [`Segmenter`] as an operator (see the module docs for its time semantics),
/// its interaction groups solved wherever their numbers send them. `stats` is updated
/// after every re-clustering.
pub fn segment<'scope>(
    input: StreamVec<'scope, u64, SegmentInput>,
    params: SegmentParams,
    stats: Rc<RefCell<SegmentStats>>,
) -> Segmented<'scope> {
    let scope = input.scope();
    let (handle, solutions) = scope.feedback::<Vec<GroupSolved>>(1);
    let spectral = params.spectral;
    let threads = params.solve_threads.max(1);
    let (sent, jobs) = segmenter(input, solutions, params, stats)
        .ok_err::<Vec<Sent>, Sent, Vec<GroupJob>, GroupJob, _>(|r| r);
    solve_groups(jobs, spectral, threads).connect_loop(handle);
    let (assignments, rest) = sent.ok_err::<
        Vec<AssignmentTriple>,
        AssignmentTriple,
        Vec<Result<TallyTriple, i64>>,
        Result<TallyTriple, i64>,
        _,
    >(|s| s);
    let (tallies, sealed) = rest.ok_err::<Vec<TallyTriple>, TallyTriple, Vec<i64>, i64, _>(|r| r);
    Segmented {
        assignments,
        tallies,
        sealed,
    }
}

/// `out`'s updates at time `t`, as the operator sends them.
fn drain_at(out: &mut Emitted, t: u64) -> impl Iterator<Item = Out> + '_ {
    let assignments = out.assignments.drain(..).map(move |(d, r)| (d, t, r));
    let tallies = out.tallies.drain(..).map(move |(d, r)| (d, t, r));
    let sent = assignments
        .map(Ok)
        .chain(tallies.map(|t| Err(Ok(t))))
        .chain(out.sealed.take().map(|t| Err(Err(t))));
    sent.map(Ok)
}

/// Where the re-clustering of a boundary is.
enum Phase {
    /// None running: inputs are applied.
    Idle,
    /// The windows' problems being split into interaction groups on a thread.
    Splitting {
        cap: Capability<u64>,
        result: Receiver<Reclustering>,
        /// `None` when it was split on this thread.
        thread: Option<JoinHandle<()>>,
        started: Instant,
    },
    /// The groups sent out; their solutions coming back.
    Solving {
        cap: Capability<u64>,
        job: Reclustering,
        solved: Vec<GroupSolved>,
        left: usize,
        started: Instant,
    },
}

fn segmenter<'scope>(
    input: StreamVec<'scope, u64, SegmentInput>,
    solutions: StreamVec<'scope, u64, GroupSolved>,
    params: SegmentParams,
    stats: Rc<RefCell<SegmentStats>>,
) -> StreamVec<'scope, u64, Out> {
    let cadence = params.recluster_every_ms.filter(|&c| c > 0);
    let scope = input.scope();
    input.binary_frontier(
        solutions,
        Exchange::new(|_: &SegmentInput| 0u64),
        Exchange::new(|_: &GroupSolved| 0u64),
        "Segment",
        move |_cap, info| {
            let mut seg = Segmenter::new(params);
            // Robots by their names' order, for sorting each time's inputs.
            let mut order = NameOrder::default();
            let mut pending: Stash<Vec<SegmentInput>> = Stash::default();
            let mut boundaries: Stash<()> = Stash::default();
            let mut final_cap: Option<Capability<u64>> = None;
            let mut dirty = false;
            let mut out = Emitted::default();
            let mut phase = Phase::Idle;
            // Made here, on the worker's thread: it wakes this thread.
            let activator = scope.worker().sync_activator_for(info.address.to_vec());
            move |(input, frontier), (solutions, _), output| {
                input.for_each_stamp(|cap, data| {
                    let (Some(&t), Some(owned)) =
                        (cap.least(), cap.retain_least(output.output_index()))
                    else {
                        return;
                    };
                    match cadence {
                        Some(every) => {
                            let b = t.div_ceil(every).saturating_mul(every);
                            boundaries.entry_at(&owned, b);
                        }
                        None => {
                            if final_cap.as_ref().is_none_or(|c| *c.time() < t) {
                                final_cap = Some(owned.delayed(&t));
                            }
                        }
                    }
                    pending.push(owned, data);
                });
                solutions.for_each(|_cap, data| {
                    for s in data.drain(..) {
                        if let Phase::Solving { solved, left, .. } = &mut phase {
                            solved.push(s);
                            *left = left.saturating_sub(1);
                        }
                    }
                });
                loop {
                    // A re-clustering in progress: on with it, or wait.
                    match std::mem::replace(&mut phase, Phase::Idle) {
                        Phase::Idle => {}
                        Phase::Splitting {
                            cap,
                            result,
                            thread,
                            started,
                        } => {
                            let mut job = match result.try_recv() {
                                Ok(job) => job,
                                Err(TryRecvError::Empty) => {
                                    phase = Phase::Splitting {
                                        cap,
                                        result,
                                        thread,
                                        started,
                                    };
                                    break;
                                }
                                // The thread ended without a result: it panicked.
                                Err(TryRecvError::Disconnected) => {
                                    match thread.map(JoinHandle::join) {
                                        Some(Err(e)) => std::panic::resume_unwind(e),
                                        _ => unreachable!("the job is sent before it ends"),
                                    }
                                }
                            };
                            let jobs = job.take_jobs();
                            let left = jobs.len();
                            output
                                .session(&cap)
                                .give_iterator(jobs.into_iter().map(Err));
                            phase = Phase::Solving {
                                cap,
                                job,
                                solved: Vec::with_capacity(left),
                                left,
                                started,
                            };
                            continue;
                        }
                        Phase::Solving {
                            cap,
                            job,
                            solved,
                            left,
                            started,
                        } => {
                            if left > 0 {
                                phase = Phase::Solving {
                                    cap,
                                    job,
                                    solved,
                                    left,
                                    started,
                                };
                                break;
                            }
                            let solved = job.solved(solved, started.elapsed().as_nanos() as u64);
                            seg.finish_recluster(job, solved, &mut out);
                            *stats.borrow_mut() = seg.stats().clone();
                            let b = *cap.time();
                            if !out.is_empty() {
                                output.session(&cap).give_iterator(drain_at(&mut out, b));
                            }
                        }
                    }
                    let passed = |t: &u64| !frontier.less_equal(t);
                    let next_data = pending.next_ready(passed);
                    let next_boundary = boundaries.next_ready(passed);
                    let (cap, horizon) = match (next_data, next_boundary) {
                        (Some(t), b) if b.is_none_or(|b| t <= b) => {
                            let Some((cap, mut records)) = pending.pop_ready(passed) else {
                                break;
                            };
                            order.sort(&mut records);
                            for r in records {
                                seg.push(r, &mut out);
                            }
                            dirty = true;
                            if !out.is_empty() {
                                output.session(&cap).give_iterator(drain_at(&mut out, t));
                            }
                            continue;
                        }
                        (_, Some(b)) => {
                            let Some((cap, ())) = boundaries.pop_ready(passed) else {
                                break;
                            };
                            (cap, i64::try_from(b).ok())
                        }
                        // The input's end is the last boundary (no cadence: the only one).
                        _ if frontier.is_empty() => match final_cap.take() {
                            Some(cap) => (cap, None),
                            None => break,
                        },
                        _ => break,
                    };
                    if !dirty {
                        continue;
                    }
                    dirty = false;
                    let Some(job) = seg.begin_recluster(horizon) else {
                        continue;
                    };
                    let started = Instant::now();
                    let (send, result) = std::sync::mpsc::sync_channel(1);
                    let shared = Arc::new(Mutex::new(Some(job)));
                    let (sender, wake, mine) =
                        (send.clone(), activator.clone(), Arc::clone(&shared));
                    let spawned = std::thread::Builder::new()
                        .name("jointplan-recluster".into())
                        .spawn(move || {
                            let Some(mut job) = mine.lock().ok().and_then(|mut j| j.take()) else {
                                return;
                            };
                            job.split();
                            // The result first, then wake the worker (it may be
                            // parked). Errors mean the dataflow is gone.
                            let _ = sender.send(job);
                            let _ = wake.activate();
                        });
                    let thread = match spawned {
                        Ok(thread) => Some(thread),
                        // No thread to be had: split it here.
                        Err(_) => {
                            if let Some(mut job) = shared.lock().ok().and_then(|mut j| j.take()) {
                                job.split();
                                let _ = send.send(job);
                            }
                            None
                        }
                    };
                    phase = Phase::Splitting {
                        cap,
                        result,
                        thread,
                        started,
                    };
                }
            }
        },
    )
}
