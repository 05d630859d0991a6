//! Applies a stateful step function to a stream in timestamp order.
//!
//! Timely may deliver records of different timestamps in any order. The per-robot
//! operators of jointplan (odometry, short memory, HAMMER) are state machines that
//! must see each robot's records in time order, so they stash records by timestamp
//! and release a timestamp only once the input frontier has passed it (a
//! [`Stash`]).
//!
//! Inputs are `(data, time)`; outputs are produced at the time of the record that
//! caused them. Records sharing a timestamp are first sorted with [`Step::sort`], so
//! the result does not depend on arrival order.

use timely::dataflow::channels::pact::ParallelizationContract;
use timely::dataflow::operators::generic::Operator;
use timely::dataflow::StreamVec;

use crate::stash::Stash;

/// A state machine fed one record at a time, in timestamp order.
pub trait Step: 'static {
    /// Input record.
    type In: timely::ExchangeData;
    /// Output record.
    type Out: timely::ExchangeData;
    /// Consumes one record at timely time `time`, pushing outputs into `out`.
    fn step(&mut self, time: u64, record: Self::In, out: &mut Vec<Self::Out>);
    /// Orders records that share a timestamp. The default keeps arrival order.
    fn sort(_records: &mut [Self::In]) {}
}

/// Two state machines in a row, run as one: whatever the first emits for a record goes
/// straight to the second, at the same time. The stream then waits for its frontier
/// once instead of twice. The second machine's [`Step::sort`] is not applied: it sees
/// a time's records in the order the first emits them, so `Then` suits machines for
/// which that order is one the second would sort into anyway (per-robot machines
/// that sort by time and robot, such as odometry and short memory).
#[derive(Debug)]
pub struct Then<A: Step, B: Step<In = A::Out>> {
    first: A,
    second: B,
    between: Vec<A::Out>,
}

impl<A: Step, B: Step<In = A::Out>> Then<A, B> {
    /// `first`, then `second`.
    pub fn new(first: A, second: B) -> Self {
        Self {
            first,
            second,
            between: Vec::new(),
        }
    }
}

impl<A: Step, B: Step<In = A::Out>> Step for Then<A, B> {
    type In = A::In;
    type Out = B::Out;

    fn step(&mut self, time: u64, record: A::In, out: &mut Vec<B::Out>) {
        self.first.step(time, record, &mut self.between);
        for r in self.between.drain(..) {
            self.second.step(time, r, out);
        }
    }

    fn sort(records: &mut [A::In]) {
        A::sort(records);
    }
}

/// Extension trait: run a [`Step`] over a stream in time order.
pub trait InOrder<'scope> {
    /// The record type.
    type Item;
    /// Runs `state` over the stream in timestamp order, exchanging records with `pact`.
    fn in_order<S, P>(self, name: &str, pact: P, state: S) -> StreamVec<'scope, u64, S::Out>
    where
        S: Step<In = Self::Item>,
        P: ParallelizationContract<u64, Vec<Self::Item>>;
}

impl<'scope, D: timely::ExchangeData> InOrder<'scope> for StreamVec<'scope, u64, D> {
    type Item = D;

    fn in_order<S, P>(self, name: &str, pact: P, mut state: S) -> StreamVec<'scope, u64, S::Out>
    where
        S: Step<In = D>,
        P: ParallelizationContract<u64, Vec<D>>,
    {
        self.unary_frontier(pact, name, move |_cap, _info| {
            let mut pending: Stash<Vec<D>> = Stash::default();
            let mut out = Vec::new();
            move |(input, frontier), output| {
                input.for_each_stamp(|cap, data| {
                    let Some(owned) = cap.retain_least(output.output_index()) else {
                        return;
                    };
                    pending.push(owned, data);
                });
                while let Some((cap, mut records)) = pending.pop_ready(|t| !frontier.less_equal(t))
                {
                    let time = *cap.time();
                    S::sort(&mut records);
                    for r in records {
                        state.step(time, r, &mut out);
                    }
                    if !out.is_empty() {
                        output.session(&cap).give_iterator(out.drain(..));
                    }
                }
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use timely::dataflow::channels::pact::Pipeline;
    use timely::dataflow::operators::capture::Extract;
    use timely::dataflow::operators::Capture;

    struct RunningSum(i64);
    impl Step for RunningSum {
        type In = i64;
        type Out = i64;
        fn step(&mut self, _time: u64, record: i64, out: &mut Vec<i64>) {
            self.0 += record;
            out.push(self.0);
        }
        fn sort(records: &mut [i64]) {
            records.sort();
        }
    }

    #[test]
    fn sorts_within_a_time_and_follows_time_order() {
        let (send, recv) = std::sync::mpsc::channel();
        let send = std::sync::Mutex::new(send);
        timely::execute_directly(move |worker| {
            let mut input = timely::dataflow::InputHandleVec::<u64, i64>::new();
            let send = send.lock().map(|s| s.clone()).unwrap();
            let probe = worker.dataflow(|scope| {
                let out = input
                    .to_stream(scope)
                    .in_order("Sum", Pipeline, RunningSum(0));
                out.clone().capture_into(send);
                let (probe, _) = timely::dataflow::operators::Probe::probe(out);
                probe
            });
            // At time 1 the records arrive unsorted; they must be summed sorted.
            input.send(5);
            input.send(1);
            input.advance_to(2);
            input.send(100);
            input.advance_to(3);
            worker.step_while(|| probe.less_than(input.time()));
        });
        let mut got: Vec<(u64, Vec<i64>)> = recv.extract();
        got.sort();
        assert_eq!(got, vec![(0, vec![1, 6]), (2, vec![106])]);
    }

    /// Doubles each record: with [`RunningSum`] after it, a second machine.
    struct Double;
    impl Step for Double {
        type In = i64;
        type Out = i64;
        fn step(&mut self, _time: u64, record: i64, out: &mut Vec<i64>) {
            out.push(2 * record);
        }
        fn sort(records: &mut [i64]) {
            records.sort();
        }
    }

    #[test]
    fn two_machines_in_a_row_give_what_they_give_apart() {
        let run = |fused: bool| {
            timely::example(move |scope| {
                use timely::dataflow::operators::ToStream;
                let input = vec![5i64, 1, 100, 7].to_stream(scope);
                let out = if fused {
                    input.in_order("Both", Pipeline, Then::new(Double, RunningSum(0)))
                } else {
                    input.in_order("Double", Pipeline, Double).in_order(
                        "Sum",
                        Pipeline,
                        RunningSum(0),
                    )
                };
                out.capture()
            })
            .extract()
        };
        let (fused, apart) = (run(true), run(false));
        assert_eq!(fused, vec![(0, vec![2, 12, 26, 226])]);
        assert_eq!(fused, apart);
    }
}
