//! The operator that clusters interaction groups where they were exchanged to.
//!
//! A re-clustering's groups are independent problems. The segmenter (on worker 0)
//! sends each as a [`GroupJob`], exchanged by its number, so the groups of one
//! re-clustering spread over every worker of every process; each worker solves what
//! it received on a thread (on `threads` threads, largest first) while its dataflow
//! goes on, and sends each [`GroupSolved`] back at the job's time. A group's spectral
//! solve stays in one place, and its result does not depend on where that is
//! (the kernels do not depend on the machine: see `spectral`).

use std::sync::mpsc::{Receiver, TryRecvError};
use std::sync::Arc;
use std::thread::JoinHandle;

use timely::dataflow::channels::pact::Exchange;
use timely::dataflow::operators::generic::Operator;
use timely::dataflow::operators::Capability;
use timely::dataflow::StreamVec;

use super::segmenter::{solve_all, GroupJob, GroupSolved};
use crate::spectral::SpectralParams;

/// A batch of jobs being solved on a thread.
struct Flight {
    cap: Capability<u64>,
    result: Receiver<Vec<GroupSolved>>,
    thread: JoinHandle<()>,
}

/// Solves each job where its number sends it, on up to `threads` threads per worker.
pub(super) fn solve_groups<'scope>(
    jobs: StreamVec<'scope, u64, GroupJob>,
    params: SpectralParams,
    threads: usize,
) -> StreamVec<'scope, u64, GroupSolved> {
    let scope = jobs.scope();
    jobs.unary_frontier(
        Exchange::new(|j: &GroupJob| u64::from(j.index)),
        "SolveGroups",
        move |_cap, info| {
            let activator = scope.worker().sync_activator_for(info.address.to_vec());
            let mut flights: Vec<Flight> = Vec::new();
            move |(input, _frontier), output| {
                input.for_each_stamp(|cap, data| {
                    let Some(cap) = cap.retain_least(output.output_index()) else {
                        return;
                    };
                    let batch: Vec<GroupJob> = data.flat_map(|d| d.drain(..)).collect();
                    if batch.is_empty() {
                        return;
                    }
                    let batch = Arc::new(batch);
                    let (send, result) = std::sync::mpsc::sync_channel(1);
                    let activator = activator.clone();
                    let jobs = Arc::clone(&batch);
                    let spawned = std::thread::Builder::new()
                        .name("jointplan-solve".into())
                        .spawn(move || {
                            let solved = solve_all(&jobs, &params, threads);
                            // The result first, then wake the worker (it may be
                            // parked). Errors mean the dataflow is gone.
                            let _ = send.send(solved);
                            let _ = activator.activate();
                        });
                    match spawned {
                        Ok(thread) => flights.push(Flight {
                            cap,
                            result,
                            thread,
                        }),
                        // No thread to be had: solve them here.
                        Err(_) => {
                            let solved = solve_all(&batch, &params, 1);
                            output.session(&cap).give_iterator(solved.into_iter());
                        }
                    }
                });
                let mut i = 0;
                while i < flights.len() {
                    match flights[i].result.try_recv() {
                        Ok(solved) => {
                            let flight = flights.swap_remove(i);
                            output
                                .session(&flight.cap)
                                .give_iterator(solved.into_iter());
                        }
                        Err(TryRecvError::Empty) => i += 1,
                        // The thread ended without a result: it panicked.
                        Err(TryRecvError::Disconnected) => {
                            let flight = flights.swap_remove(i);
                            match flight.thread.join() {
                                Err(e) => std::panic::resume_unwind(e),
                                Ok(()) => unreachable!("the thread sends before it ends"),
                            }
                        }
                    }
                }
            }
        },
    )
}
