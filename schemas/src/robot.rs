//! A robot's number within one run, and the names it stands for.
//!
//! Files and the network name robots with strings (`"r1"`, `"robot_07"`). A run gives
//! each name a [`RobotId`] where it first sees it (the source's driver, on one
//! worker), in first-seen order, and from then on records carry the number: keys of
//! per-tick state and of differential collections are small `Copy` values, not
//! strings. [`RobotNames`] keeps the names for output, which is always in the names'
//! order, so numbering by arrival never shows in a plan.
//!
//! ```
//! use jointplan_schemas::{RobotId, RobotNames};
//!
//! let mut names = RobotNames::default();
//! assert_eq!(names.intern("r2"), RobotId(0));
//! assert_eq!(names.intern("r1"), RobotId(1));
//! assert_eq!(names.intern("r2"), RobotId(0));
//! assert_eq!(names.name(RobotId(1)), Some("r1"));
//! assert_eq!(names.get("r3"), None);
//! ```

use foldhash::HashMap;
use std::fmt;

use serde::{Deserialize, Serialize};

/// A robot's number within one run: dense, from 0, in the order the run first saw the
/// robots. Meaningless across runs; outputs use the name.
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize,
)]
#[serde(transparent)]
pub struct RobotId(pub u32);

impl RobotId {
    /// The number as an index into per-robot vectors.
    pub fn index(self) -> usize {
        self.0 as usize
    }
}

impl fmt::Display for RobotId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "#{}", self.0)
    }
}

/// The names of a run's robots and their [`RobotId`]s, both ways.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RobotNames {
    ids: HashMap<String, RobotId>,
    names: Vec<String>,
}

impl RobotNames {
    /// The id of `name`, given now if the name is new.
    pub fn intern(&mut self, name: &str) -> RobotId {
        if let Some(&id) = self.ids.get(name) {
            return id;
        }
        let id = RobotId(u32::try_from(self.names.len()).unwrap_or(u32::MAX));
        self.ids.insert(name.to_owned(), id);
        self.names.push(name.to_owned());
        id
    }

    /// The id of `name`, if it has one.
    pub fn get(&self, name: &str) -> Option<RobotId> {
        self.ids.get(name).copied()
    }

    /// The name of `id`, if it was given.
    pub fn name(&self, id: RobotId) -> Option<&str> {
        self.names.get(id.index()).map(String::as_str)
    }

    /// How many robots have ids.
    pub fn len(&self) -> usize {
        self.names.len()
    }

    /// Whether no robot has an id yet.
    pub fn is_empty(&self) -> bool {
        self.names.is_empty()
    }

    /// Ids and names, in id order.
    pub fn iter(&self) -> impl Iterator<Item = (RobotId, &str)> + '_ {
        self.names
            .iter()
            .enumerate()
            .map(|(i, n)| (RobotId(i as u32), n.as_str()))
    }
}
