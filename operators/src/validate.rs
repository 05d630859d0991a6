//! Checks observations and splits them into accepted records and counted rejections.
//!
//! Exchanged by robot id (a [`RobotId`], given at the source; so one worker sees all
//! of a robot's records, in the order the source produced them), each observation is
//! checked: every number finite, the
//! robot's time stamp strictly after its previous one. Failures become [`Rejected`]
//! records with a [`RejectReason`], never panics and never silent drops.
//!
//! # Examples
//!
//! ```
//! use jointplan_operators::validate::Validator;
//! use jointplan_schemas::{Observation, RejectReason, RobotId};
//!
//! let mut v = Validator::default();
//! let r1 = RobotId(0);
//! assert!(v.check(r1, Observation::new("r1", 10)).is_ok());
//! let dup = v.check(r1, Observation::new("r1", 10)).unwrap_err();
//! assert_eq!(dup.reason, RejectReason::DuplicateTimestamp);
//! ```

use foldhash::HashMap;

use jointplan_schemas::decode::check;
use jointplan_schemas::{Observation, RejectReason, RobotId};
use serde::{Deserialize, Serialize};
use timely::dataflow::channels::pact::Exchange;
use timely::dataflow::operators::generic::Operator;
use timely::dataflow::StreamVec;

/// A record the pipeline did not accept, and why.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Rejected {
    /// Robot id.
    pub robot: String,
    /// Time stamp, ns.
    pub t_ns: i64,
    /// Why.
    pub reason: RejectReason,
}

/// Per-robot validation state: the last accepted time stamp.
#[derive(Debug, Default)]
pub struct Validator {
    last_t_ns: HashMap<RobotId, i64>,
}

impl Validator {
    /// Checks one observation (records of a robot in source order).
    pub fn check(
        &mut self,
        id: RobotId,
        obs: Observation,
    ) -> Result<(RobotId, Observation), Rejected> {
        let reject = |obs: &Observation, reason| Rejected {
            robot: obs.robot.clone(),
            t_ns: obs.t_ns,
            reason,
        };
        if let Err(reason) = check(&obs) {
            return Err(reject(&obs, reason));
        }
        if let Some(&last) = self.last_t_ns.get(&id) {
            if obs.t_ns < last {
                return Err(reject(&obs, RejectReason::TimeWentBackwards));
            }
            if obs.t_ns == last {
                return Err(reject(&obs, RejectReason::DuplicateTimestamp));
            }
        }
        self.last_t_ns.insert(id, obs.t_ns);
        Ok((id, obs))
    }
}

/// Extension trait: validate a stream of observations.
pub trait Validate<'scope> {
    /// Exchanges by robot and checks each observation.
    fn validate(self) -> StreamVec<'scope, u64, Result<(RobotId, Observation), Rejected>>;
}

impl<'scope> Validate<'scope> for StreamVec<'scope, u64, (RobotId, Observation)> {
    fn validate(self) -> StreamVec<'scope, u64, Result<(RobotId, Observation), Rejected>> {
        // Ids are dense from 0: consecutive robots go to consecutive workers.
        let pact = Exchange::new(|(id, _): &(RobotId, Observation)| u64::from(id.0));
        self.unary(pact, "Validate", |_cap, _info| {
            let mut validator = Validator::default();
            move |input, output| {
                input.for_each(|cap, data| {
                    let mut session = output.session(&cap);
                    for (id, obs) in data.drain(..) {
                        session.give(validator.check(id, obs));
                    }
                });
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use jointplan_schemas::Pose2;

    #[test]
    fn rejects_non_finite_and_backwards_time() {
        let mut v = Validator::default();
        let mut bad = Observation::new("r1", 5);
        bad.pose = Some(Pose2::new(f64::NAN, 0.0, 0.0));
        assert!(matches!(
            v.check(RobotId(0), bad).unwrap_err().reason,
            RejectReason::NonFinite { .. }
        ));
        assert!(v.check(RobotId(0), Observation::new("r1", 10)).is_ok());
        assert_eq!(
            v.check(RobotId(0), Observation::new("r1", 9))
                .unwrap_err()
                .reason,
            RejectReason::TimeWentBackwards
        );
        // Other robots have their own clocks.
        assert!(v.check(RobotId(1), Observation::new("r2", 9)).is_ok());
    }
}
