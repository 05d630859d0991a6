//! The timely operator that runs a [`Segmenter`] (see the module docs of
//! [`segment`](super) for its time semantics).

use std::cell::RefCell;
use std::rc::Rc;

use timely::dataflow::channels::pact::Exchange;
use timely::dataflow::operators::generic::Operator;
use timely::dataflow::operators::Capability;
use timely::dataflow::StreamVec;

use super::segmenter::{Reclustering, Segmenter, Solved};
use super::{
    sort_inputs, AssignmentTriple, AssignmentUpdate, SegmentInput, SegmentParams, SegmentStats,
};
use crate::stash::Stash;

/// Runs the [`Segmenter`] as an operator (see the module docs for its time semantics).
/// `stats` is updated after every re-clustering.
pub fn segment<'scope>(
    input: StreamVec<'scope, u64, SegmentInput>,
    params: SegmentParams,
    stats: Rc<RefCell<SegmentStats>>,
) -> StreamVec<'scope, u64, AssignmentTriple> {
    let cadence = params.recluster_every_ms.filter(|&c| c > 0);
    let threads = params.solve_threads.max(1);
    let scope = input.scope();
    input.unary_frontier(
        Exchange::new(|_: &SegmentInput| 0u64),
        "Segment",
        move |_cap, info| {
            let mut seg = Segmenter::new(params);
            let mut pending: Stash<Vec<SegmentInput>> = Stash::default();
            let mut boundaries: Stash<()> = Stash::default();
            let mut final_cap: Option<Capability<u64>> = None;
            let mut dirty = false;
            let mut out: Vec<AssignmentUpdate> = Vec::new();
            // The re-clustering of a boundary, solved on a thread while the rest of
            // the dataflow goes on; this operator takes no input until it is back.
            let mut in_flight: Option<InFlight> = None;
            // Made here, on the worker's thread: it wakes this thread.
            let activator = scope.worker().sync_activator_for(info.address.to_vec());
            move |(input, frontier), output| {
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
                loop {
                    if let Some(flight) = in_flight.take() {
                        let (job, solved) = match flight.result.try_recv() {
                            Ok(result) => result,
                            Err(std::sync::mpsc::TryRecvError::Empty) => {
                                in_flight = Some(flight);
                                break;
                            }
                            // The thread ended without a result: it panicked.
                            Err(std::sync::mpsc::TryRecvError::Disconnected) => {
                                match flight.thread.join() {
                                    Err(e) => std::panic::resume_unwind(e),
                                    Ok(()) => unreachable!("the thread sends before it ends"),
                                }
                            }
                        };
                        seg.finish_recluster(job, solved, &mut out);
                        *stats.borrow_mut() = seg.stats().clone();
                        let b = *flight.cap.time();
                        if !out.is_empty() {
                            output
                                .session(&flight.cap)
                                .give_iterator(out.drain(..).map(|(d, r)| (d, b, r)));
                        }
                    }
                    let passed = |t: &u64| !frontier.less_equal(t);
                    let next_data = pending.next_ready(passed);
                    let next_boundary = boundaries.next_ready(passed);
                    match (next_data, next_boundary) {
                        (Some(t), b) if b.is_none_or(|b| t <= b) => {
                            let Some((cap, mut records)) = pending.pop_ready(passed) else {
                                break;
                            };
                            sort_inputs(&mut records);
                            for r in records {
                                seg.push(r, &mut out);
                            }
                            dirty = true;
                            if !out.is_empty() {
                                output
                                    .session(&cap)
                                    .give_iterator(out.drain(..).map(|(d, r)| (d, t, r)));
                            }
                        }
                        (_, Some(b)) => {
                            let Some((cap, ())) = boundaries.pop_ready(passed) else {
                                break;
                            };
                            if !dirty {
                                continue;
                            }
                            dirty = false;
                            if let Some(mut job) = seg.begin_recluster(i64::try_from(b).ok()) {
                                let activator = activator.clone();
                                let (send, result) = std::sync::mpsc::sync_channel(1);
                                let thread = std::thread::Builder::new()
                                    .name("jointplan-recluster".into())
                                    .spawn(move || {
                                        let solved = job.solve_on(threads);
                                        // The result first, then wake the worker (it may
                                        // be parked). Errors mean the dataflow is gone.
                                        let _ = send.send((job, solved));
                                        let _ = activator.activate();
                                    });
                                match thread {
                                    Ok(thread) => {
                                        in_flight = Some(InFlight {
                                            cap,
                                            result,
                                            thread,
                                        });
                                    }
                                    // No thread to be had: solve it here.
                                    Err(_) => {
                                        seg.recluster(i64::try_from(b).ok(), &mut out);
                                        *stats.borrow_mut() = seg.stats().clone();
                                        if !out.is_empty() {
                                            output.session(&cap).give_iterator(
                                                out.drain(..).map(|(d, r)| (d, b, r)),
                                            );
                                        }
                                    }
                                }
                            }
                        }
                        _ => break,
                    }
                }
                if frontier.is_empty() && in_flight.is_none() {
                    if let Some(cap) = final_cap.take() {
                        if dirty {
                            seg.recluster(None, &mut out);
                            dirty = false;
                            *stats.borrow_mut() = seg.stats().clone();
                        }
                        let t = *cap.time();
                        if !out.is_empty() {
                            output
                                .session(&cap)
                                .give_iterator(out.drain(..).map(|(d, r)| (d, t, r)));
                        }
                    }
                }
            }
        },
    )
}

/// A boundary's re-clustering being solved on a thread.
struct InFlight {
    cap: Capability<u64>,
    result: std::sync::mpsc::Receiver<(Reclustering, Solved)>,
    thread: std::thread::JoinHandle<()>,
}
