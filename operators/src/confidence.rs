//! Accumulates each hypothesis's confidence per robot and plan step, incrementally.
//!
//! `C_i(t) = C_i(t-1) + 1` whenever hypothesis `i` is coherent at `t`: over a step, the
//! confidence of `i` is the number of the step's ticks at which `i` was coherent. Here
//! that is a differential `join` of the coherent ticks `((robot, t_ns), hypothesis)`
//! with the current assignment `((robot, t_ns), segment)`, then a `count` (a `reduce`)
//! keyed by `(segment, hypothesis)`, where the segment names the robot. Every key is
//! `Copy` (the robot is its [`RobotId`](jointplan_schemas::RobotId)): arranging and
//! comparing them touches no string. When
//! re-clustering moves a boundary, the assignment of the moved ticks is retracted and
//! re-added, and only the counts of the affected steps change: nothing is recomputed
//! from scratch. Both inputs are exchanged by key hash inside differential.
//!
//! # Examples
//!
//! ```
//! use differential_dataflow::AsCollection;
//! use jointplan_operators::confidence::confidence;
//! use jointplan_schemas::{Hypothesis, RobotId};
//! use timely::dataflow::operators::capture::Extract;
//! use timely::dataflow::operators::{Capture, ToStream};
//!
//! let r1 = RobotId(0);
//! let out = timely::example(move |scope| {
//!     let key = |t: i64| (r1, t);
//!     let seg = (r1, 0i64, 7u32);
//!     let coherent = vec![((key(0), Hypothesis::Push), 0u64, 1isize), ((key(1), Hypothesis::Push), 0, 1)]
//!         .to_stream(scope).as_collection();
//!     let assigned = vec![((key(0), seg), 0u64, 1isize), ((key(1), seg), 0, 1)]
//!         .to_stream(scope).as_collection();
//!     confidence(coherent, assigned).inner.capture()
//! });
//! let counts: Vec<_> = out.extract().into_iter().flat_map(|(_, v)| v).collect();
//! assert_eq!(counts, vec![(((r1, 0, 7), Hypothesis::Push), 2, 0, 1)]
//!     .into_iter().map(|(k, n, t, r)| ((k, n), t, r)).collect::<Vec<_>>());
//! ```

use differential_dataflow::VecCollection;
use jointplan_schemas::Hypothesis;

use crate::segment::{SegKey, Tick};

/// Confidence counts `((segment, hypothesis), count)` from coherent ticks and the
/// current assignment of ticks to segments.
pub fn confidence<'scope>(
    coherent: VecCollection<'scope, u64, (Tick, Hypothesis), isize>,
    assignment: VecCollection<'scope, u64, (Tick, SegKey), isize>,
) -> VecCollection<'scope, u64, ((SegKey, Hypothesis), isize), isize> {
    assignment
        .join_map(coherent, |_tick, seg, h| (*seg, *h))
        .count()
}
