//! The number of a named thing (an object, a landmark, a robot as another robot sees
//! it) that is the same on every worker and in every process, with no table to share.
//!
//! Detections name what they see with strings (`"box3"`, `"r2"`, a fiducial's number).
//! Per-tick records carry an [`EntityId`] instead: a fixed 64-bit hash (FNV-1a) of the
//! name, so a worker that meets a name for the first time numbers it as every other
//! worker does, and a robot seen by another robot has the id of its own name. Orders
//! that must not depend on arrival (which object comes first at one time) use the id:
//! the same in a replay and in a live run, and from run to run.
//!
//! Two names with one hash would be one object; the source's driver sees every name
//! first and rejects the observation that brings the second (a counted
//! [`RejectReason::NameCollision`](crate::RejectReason::NameCollision)), which
//! [`EntityNames::admit`] decides.
//!
//! ```
//! use jointplan_schemas::{EntityId, EntityNames};
//!
//! assert_eq!(EntityId::of("box1"), EntityId::of("box1"));
//! assert_ne!(EntityId::of("box1"), EntityId::of("box2"));
//! let mut names = EntityNames::default();
//! assert!(names.admit("box1").is_ok());
//! assert_eq!(names.name(EntityId::of("box1")), Some("box1"));
//! ```

use std::fmt;

use foldhash::HashMap;
use serde::{Deserialize, Serialize};

/// A named entity's fixed number: the FNV-1a hash of its name.
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize,
)]
#[serde(transparent)]
pub struct EntityId(pub u64);

impl EntityId {
    /// The id of a name (64-bit FNV-1a of its UTF-8 bytes).
    pub const fn of(name: &str) -> Self {
        const OFFSET: u64 = 0xcbf2_9ce4_8422_2325;
        const PRIME: u64 = 0x0000_0100_0000_01b3;
        let bytes = name.as_bytes();
        let mut hash = OFFSET;
        let mut i = 0;
        while i < bytes.len() {
            hash ^= bytes[i] as u64;
            hash = hash.wrapping_mul(PRIME);
            i += 1;
        }
        EntityId(hash)
    }
}

impl fmt::Display for EntityId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "#{:016x}", self.0)
    }
}

/// Names by id: what turns ids back into names for output, and the check that no two
/// names share an id.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct EntityNames {
    names: HashMap<EntityId, String>,
}

impl EntityNames {
    /// The id of `name`, remembered with it. `Err` carries the name already holding
    /// that id when it is another name.
    pub fn admit(&mut self, name: &str) -> Result<EntityId, &str> {
        let id = EntityId::of(name);
        match self.names.entry(id) {
            std::collections::hash_map::Entry::Occupied(held) => {
                let held = held.into_mut();
                if held == name {
                    Ok(id)
                } else {
                    Err(held.as_str())
                }
            }
            std::collections::hash_map::Entry::Vacant(free) => {
                free.insert(name.to_owned());
                Ok(id)
            }
        }
    }

    /// Remembers the name of an id (the first name given for it wins).
    pub fn insert(&mut self, id: EntityId, name: &str) {
        self.names.entry(id).or_insert_with(|| name.to_owned());
    }

    /// Whether the id has a name here.
    pub fn contains(&self, id: EntityId) -> bool {
        self.names.contains_key(&id)
    }

    /// The name of an id, if known.
    pub fn name(&self, id: EntityId) -> Option<&str> {
        self.names.get(&id).map(String::as_str)
    }

    /// How many names are known.
    pub fn len(&self) -> usize {
        self.names.len()
    }

    /// Whether no name is known.
    pub fn is_empty(&self) -> bool {
        self.names.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fnv1a_reference_values() {
        // The published FNV-1a 64 test vectors.
        assert_eq!(EntityId::of("").0, 0xcbf2_9ce4_8422_2325);
        assert_eq!(EntityId::of("a").0, 0xaf63_dc4c_8601_ec8c);
        assert_eq!(EntityId::of("foobar").0, 0x8594_4171_f739_67e8);
    }

    #[test]
    fn a_second_name_with_a_held_id_is_refused() {
        let mut names = EntityNames::default();
        let id = names.admit("box1").expect("new name");
        assert_eq!(names.admit("box1"), Ok(id));
        // Force a collision: another name recorded under the same id.
        let mut forced = EntityNames::default();
        forced.insert(EntityId::of("box2"), "box1");
        assert_eq!(forced.admit("box2"), Err("box1"));
        assert_eq!(names.len(), 1);
    }
}
