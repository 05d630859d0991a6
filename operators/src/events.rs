//! Tags what a robot sees with events, from a configurable table.
//!
//! Each object in view (not merely remembered) whose kind is in the table yields one
//! [`Event`] `(t, kind, observer, subject, importance)` per observation. The default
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

use jointplan_schemas::{Event, ObjectKind};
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
        self.rules.iter().find(|r| r.object == kind)
    }

    /// The events of one observation.
    pub fn tag(&self, perceived: &Perceived, out: &mut Vec<Event>) {
        for p in perceived.percepts.iter().filter(|p| p.in_view) {
            if let Some(rule) = self.lookup(p.kind) {
                out.push(Event {
                    t_ns: p.t_ns,
                    kind: rule.kind.clone(),
                    observer: p.robot.clone(),
                    subject: p.object_id.clone(),
                    importance: rule.importance,
                });
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use jointplan_schemas::{Percept, PoseRecord};

    #[test]
    fn only_objects_in_view_make_events() {
        let percept = |id: &str, kind, in_view| Percept {
            robot: "r1".into(),
            t_ns: 5,
            object_id: id.into(),
            kind,
            x: 0.0,
            y: 0.0,
            last_seen_ns: 5,
            in_view,
        };
        let p = Perceived {
            id: jointplan_schemas::RobotId(0),
            pose: PoseRecord {
                robot: "r1".into(),
                t_ns: 5,
                x: 0.0,
                y: 0.0,
                theta: 0.0,
                v: 0.0,
                omega: 0.0,
            },
            percepts: vec![
                percept("box1", ObjectKind::Box, true),
                percept("r2", ObjectKind::Robot, false),
                percept("x", ObjectKind::Other, true),
            ],
        };
        let mut out = Vec::new();
        EventTable::default().tag(&p, &mut out);
        assert_eq!(out.len(), 1);
        assert_eq!(
            (out[0].kind.as_str(), out[0].subject.as_str()),
            ("SEESBOX", "box1")
        );
    }
}
