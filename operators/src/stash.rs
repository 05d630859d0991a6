//! Holds data by timestamp, with a capability for each, until the frontier passes it.
//!
//! Operators that must see their input in time order (the [`ordered`](crate::ordered)
//! state machines, the segmenter) stash what arrives by its timestamp and release a
//! timestamp only once no more input can arrive at it.
//!
//! Times are timely's `u64` (event-time ms), which are totally ordered. Time `t` is
//! *passed* once the input frontier holds no time `<= t`, that is
//! `!frontier.less_equal(&t)`: every record at `t` has arrived. An operator with two
//! inputs passes `t` once both frontiers have passed it. [`Stash::pop_ready`] takes
//! this test as a closure, so one stash serves one frontier or several:
//! `|t| !frontier.less_equal(t)` in a unary operator,
//! `|t| !frontier1.less_equal(t) && !frontier2.less_equal(t)` in a binary one.
//!
//! Each time holds one capability, the first one stashed at it, so output made when
//! the time is released can be sent at that time. Times are released in increasing
//! order; the data of one time is released together, in the order it was stashed.

use std::collections::BTreeMap;

use timely::dataflow::operators::Capability;

/// Data and a capability per timestamp, released in time order once passed.
#[derive(Debug)]
pub struct Stash<D> {
    pending: BTreeMap<u64, (Capability<u64>, D)>,
}

impl<D> Default for Stash<D> {
    fn default() -> Self {
        Self {
            pending: BTreeMap::new(),
        }
    }
}

impl<D: Default> Stash<D> {
    /// The data at `cap`'s time, empty if the time is new (then `cap` is held for it;
    /// otherwise it is dropped, as the time already has one).
    pub fn entry(&mut self, cap: Capability<u64>) -> &mut D {
        let time = *cap.time();
        &mut self
            .pending
            .entry(time)
            .or_insert_with(|| (cap, D::default()))
            .1
    }

    /// The data at `time`, empty if the time is new (then `cap` delayed to `time` is
    /// held for it).
    ///
    /// # Panics
    ///
    /// If the time is new and `cap`'s time is later than `time` (timely's
    /// [`Capability::delayed`]).
    pub fn entry_at(&mut self, cap: &Capability<u64>, time: u64) -> &mut D {
        &mut self
            .pending
            .entry(time)
            .or_insert_with(|| (cap.delayed(&time), D::default()))
            .1
    }
}

impl<D> Stash<D> {
    /// Whether nothing is held.
    pub fn is_empty(&self) -> bool {
        self.pending.is_empty()
    }

    /// The earliest time held, if `passed` says it is passed.
    pub fn next_ready(&self, passed: impl Fn(&u64) -> bool) -> Option<u64> {
        self.pending
            .first_key_value()
            .map(|(t, _)| *t)
            .filter(|t| passed(t))
    }

    /// Removes the earliest time held if `passed` says it is passed, and returns its
    /// capability (at that time) and data. Call it until `None` to release every
    /// passed time, earliest first.
    pub fn pop_ready(&mut self, passed: impl Fn(&u64) -> bool) -> Option<(Capability<u64>, D)> {
        self.next_ready(passed)?;
        self.pending.pop_first().map(|(_, held)| held)
    }

    /// Every time held, earliest first, with its capability and data.
    pub fn iter_mut(&mut self) -> impl Iterator<Item = (u64, &Capability<u64>, &mut D)> {
        self.pending.iter_mut().map(|(t, (cap, d))| (*t, &*cap, d))
    }
}

impl<T> Stash<Vec<T>> {
    /// Appends `batches` (emptying them) to the data at `cap`'s time.
    pub fn push<'a>(
        &mut self,
        cap: Capability<u64>,
        batches: impl IntoIterator<Item = &'a mut Vec<T>>,
    ) where
        T: 'a,
    {
        let held = self.entry(cap);
        for batch in batches {
            held.append(batch);
        }
    }
}

#[cfg(test)]
mod tests {
    use std::cell::RefCell;
    use std::rc::Rc;

    use timely::dataflow::channels::pact::Pipeline;
    use timely::dataflow::operators::generic::Operator;
    use timely::dataflow::InputHandleVec;

    use super::*;

    /// What the test operator released: each time and its records.
    type Released = Rc<RefCell<Vec<(u64, Vec<i64>)>>>;

    /// Two inputs into one stash: a time is released, with everything both inputs sent
    /// at it, only once both frontiers have passed it, and times come out in order.
    #[test]
    fn a_time_is_released_once_every_frontier_passed_it() {
        timely::execute_directly(|worker| {
            let mut a = InputHandleVec::<u64, i64>::new();
            let mut b = InputHandleVec::<u64, i64>::new();
            let released: Released = Rc::default();
            let log = Rc::clone(&released);
            let probe = worker.dataflow(|scope| {
                let out: timely::dataflow::StreamVec<u64, i64> =
                    a.to_stream(scope).binary_frontier(
                        b.to_stream(scope),
                        Pipeline,
                        Pipeline,
                        "Release",
                        move |_cap, _info| {
                            let mut stash: Stash<Vec<i64>> = Stash::default();
                            move |(input1, frontier1), (input2, frontier2), output| {
                                input1.for_each_stamp(|cap, data| {
                                    if let Some(cap) = cap.retain_least(output.output_index()) {
                                        stash.push(cap, data);
                                    }
                                });
                                input2.for_each_stamp(|cap, data| {
                                    if let Some(cap) = cap.retain_least(output.output_index()) {
                                        stash.push(cap, data);
                                    }
                                });
                                let passed =
                                    |t: &u64| !frontier1.less_equal(t) && !frontier2.less_equal(t);
                                while let Some((cap, records)) = stash.pop_ready(passed) {
                                    log.borrow_mut().push((*cap.time(), records.clone()));
                                    output.session(&cap).give_iterator(records.into_iter());
                                }
                            }
                        },
                    );
                let (probe, _) = timely::dataflow::operators::Probe::probe(out);
                probe
            });
            a.advance_to(2);
            b.advance_to(2);
            a.send(20);
            b.send(21);
            a.advance_to(4);
            a.send(40);
            a.advance_to(9);
            for _ in 0..10 {
                worker.step();
            }
            assert!(released.borrow().is_empty(), "b still at time 2");
            b.advance_to(3);
            worker.step_while(|| probe.less_than(&3));
            assert_eq!(*released.borrow(), vec![(2, vec![20, 21])]);
            b.send(30);
            b.advance_to(9);
            worker.step_while(|| probe.less_than(&9));
            assert_eq!(
                *released.borrow(),
                vec![(2, vec![20, 21]), (3, vec![30]), (4, vec![40])]
            );
        });
    }
}
