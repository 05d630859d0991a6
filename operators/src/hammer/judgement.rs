//! What HAMMER emits: a [`Coherence`] with its robot as a [`RobotId`].

use jointplan_schemas::{Coherence, Hypothesis, RobotId};
use serde::{Deserialize, Serialize};

/// One [`Coherence`] as the dataflow carries it: the robot by its [`RobotId`], so the
/// record is small and `Copy` and a tick's key `(robot, t_ns)` needs no string.
/// [`Judgement::named`] gives the file's record.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Judgement {
    /// The robot.
    pub robot: RobotId,
    /// Time of the state the prediction started from, ns.
    pub t_ns: i64,
    /// The hypothesis.
    pub hypothesis: Hypothesis,
    /// Binary coherence.
    pub coherent: bool,
    /// Whether this revises an earlier judgement (see [`Coherence::revised`]).
    pub revised: bool,
}

impl Judgement {
    /// The coherence record, with the robot's name.
    pub fn named(&self, robot: &str) -> Coherence {
        Coherence {
            robot: robot.to_owned(),
            t_ns: self.t_ns,
            hypothesis: self.hypothesis,
            coherent: self.coherent,
            revised: self.revised,
        }
    }
}
