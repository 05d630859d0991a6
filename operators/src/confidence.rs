//! Accumulates each hypothesis's confidence per robot and plan step, incrementally.
//!
//! `C_i(t) = C_i(t-1) + 1` whenever hypothesis `i` is coherent at `t`: over a step, the
//! confidence of `i` is the number of the step's ticks at which `i` was coherent. The
//! segmenter holds every tick's step and coherences, so it emits each coherent tick's
//! tally `((step, hypothesis), +1)` and, when the tick's step or its coherence
//! changes, the tally's retraction (and its re-addition under the new step); here the
//! tallies are counted by a differential `count` (a `reduce`) keyed by
//! `(step, hypothesis)`, where the step names the robot. When re-clustering moves a
//! boundary, only the counts of the affected steps change: nothing is recomputed from
//! scratch. What is arranged is one entry per step and hypothesis, not one per tick,
//! so the arrangement grows with the plan, not with the length of the run. Every key
//! is `Copy` (the robot is its [`RobotId`](jointplan_schemas::RobotId)); the tallies
//! are exchanged by key hash inside differential.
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
//!     let (seg, other) = ((r1, 0i64, 7u32), (r1, 5i64, 8u32));
//!     // Two coherent ticks in step `seg`, then one of them moved to `other`.
//!     let tallies = vec![
//!         ((seg, Hypothesis::Push), 0u64, 1isize),
//!         ((seg, Hypothesis::Push), 0, 1),
//!         ((seg, Hypothesis::Push), 1, -1),
//!         ((other, Hypothesis::Push), 1, 1),
//!     ]
//!     .to_stream(scope)
//!     .as_collection();
//!     confidence(tallies).inner.capture()
//! });
//! let mut counts: Vec<_> = out.extract().into_iter().flat_map(|(_, v)| v).collect();
//! counts.sort();
//! let (seg, other) = ((r1, 0i64, 7u32), (r1, 5i64, 8u32));
//! assert_eq!(counts, vec![
//!     (((seg, Hypothesis::Push), 1), 1, 1),
//!     (((seg, Hypothesis::Push), 2), 0, 1),
//!     (((seg, Hypothesis::Push), 2), 1, -1),
//!     (((other, Hypothesis::Push), 1), 1, 1),
//! ]);
//! ```

use differential_dataflow::VecCollection;
use jointplan_schemas::Hypothesis;

use crate::segment::SegKey;

/// Confidence counts `((step, hypothesis), count)` from the segmenter's tallies of
/// coherent ticks (see the module docs).
pub fn confidence<'scope>(
    tallies: VecCollection<'scope, u64, (SegKey, Hypothesis), isize>,
) -> VecCollection<'scope, u64, ((SegKey, Hypothesis), isize), isize> {
    tallies.count()
}
