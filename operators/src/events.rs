//! Tags what a robot sees with events, from a configurable table.
//!
//! Each object in view (not merely remembered) whose kind is in the table yields one
//! [`Tag`] `(t, rule, observer, subject, importance)` per observation: the rule by its
//! place in the table, observer and subject by their [`EntityId`]s, so a tag is `Copy`.
//! [`EventTable::event`] names one as the exported [`Event`]. The default
//! table maps boxes to `SEESBOX`, robots to `SEESROBOT` and landmarks to
//! `SEESLANDMARK`, each of importance 1. Events add affinity between the observer and
//! the subject in spectral clustering when both are clustered entities.
//!
//! # Examples
//!
//! ```
//! use jointplan_operators::events::EventTable;
//! use jointplan_schemas::ObjectKind;
//!
//! let table = EventTable::default();
//! assert_eq!(table.lookup(ObjectKind::Box).unwrap().kind, "SEESBOX");
//! assert!(table.lookup(ObjectKind::Other).is_none());
//! ```

use jointplan_schemas::{EntityId, EntityNames, Event, ObjectKind};
use serde::{Deserialize, Serialize};

use crate::memory::Perceived;

/// One row of the event table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EventRule {
    /// Object kind that triggers the event.
    pub object: ObjectKind,
    /// Event name.
    pub kind: String,
    /// Importance added to affinity.
    pub importance: f64,
}

/// A tagged event: at `t_ns`, `observer` saw `subject`, by rule `rule` of the table.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Tag {
    /// Time, ns.
    pub t_ns: i64,
    /// The rule's index in [`EventTable::rules`].
    pub rule: u16,
    /// The observing robot, as an entity (the id of its name).
    pub observer: EntityId,
    /// The object or robot seen.
    pub subject: EntityId,
    /// Importance added to the affinity between observer and subject.
    pub importance: f64,
}

/// The table mapping what is seen to events.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EventTable {
    /// The rules; the first matching rule wins.
    pub rules: Vec<EventRule>,
}

impl Default for EventTable {
    fn default() -> Self {
        let rule = |object, kind: &str| EventRule {
            object,
            kind: kind.to_string(),
            importance: 1.0,
        };
        Self {
            rules: vec![
                rule(ObjectKind::Box, "SEESBOX"),
                rule(ObjectKind::Robot, "SEESROBOT"),
                rule(ObjectKind::Landmark, "SEESLANDMARK"),
            ],
        }
    }
}

impl EventTable {
    /// The rule for an object kind, if any.
    pub fn lookup(&self, kind: ObjectKind) -> Option<&EventRule> {
        self.position(kind).map(|i| &self.rules[i])
    }

    fn position(&self, kind: ObjectKind) -> Option<usize> {
        self.rules.iter().position(|r| r.object == kind)
    }

    /// The tags of one observation.
    pub fn tag(&self, perceived: &Perceived, out: &mut Vec<Tag>) {
        for p in perceived.objects.iter().filter(|p| p.in_view) {
            if let Some(i) = self.position(p.kind) {
                out.push(Tag {
                    t_ns: perceived.pose.t_ns,
                    rule: u16::try_from(i).unwrap_or(u16::MAX),
                    observer: perceived.entity,
                    subject: p.object,
                    importance: self.rules[i].importance,
                });
            }
        }
    }

    /// The exported event of a tag, its observer and subject named from `names`
    /// (an id without a name is written as its number).
    pub fn event(&self, tag: &Tag, names: &EntityNames) -> Event {
        let name = |id: EntityId| names.name(id).map_or_else(|| id.to_string(), str::to_owned);
        Event {
            t_ns: tag.t_ns,
            kind: self
                .rules
                .get(usize::from(tag.rule))
                .map_or_else(String::new, |r| r.kind.clone()),
            observer: name(tag.observer),
            subject: name(tag.subject),
            importance: tag.importance,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::memory::Seen;
    use jointplan_schemas::{PoseRecord, RobotId};

    #[test]
    fn only_objects_in_view_make_events() {
        let seen = |id: &str, kind, in_view| Seen {
            object: EntityId::of(id),
            kind,
            x: 0.0,
            y: 0.0,
            last_seen_ns: 5,
            in_view,
        };
        let p = Perceived {
            id: RobotId(0),
            entity: EntityId::of("r1"),
            pose: PoseRecord {
                robot: "r1".into(),
                t_ns: 5,
                x: 0.0,
                y: 0.0,
                theta: 0.0,
                v: 0.0,
                omega: 0.0,
            },
            objects: vec![
                seen("box1", ObjectKind::Box, true),
                seen("r2", ObjectKind::Robot, false),
                seen("x", ObjectKind::Other, true),
            ],
            named: Vec::new(),
        };
        let mut out = Vec::new();
        let table = EventTable::default();
        table.tag(&p, &mut out);
        assert_eq!(out.len(), 1);
        let mut names = EntityNames::default();
        names.insert(EntityId::of("r1"), "r1");
        names.insert(EntityId::of("box1"), "box1");
        let e = table.event(&out[0], &names);
        assert_eq!(
            (
                e.kind.as_str(),
                e.observer.as_str(),
                e.subject.as_str(),
                e.t_ns
            ),
            ("SEESBOX", "r1", "box1", 5)
        );
    }
}
