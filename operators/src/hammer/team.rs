//! The team's knowledge: every robot's first pose, and the latest sighting of each task
//! object by any robot, indexed by where its observer set out. Robots whose first poses
//! lie within `team_radius_m` set out together and are a team: what one saw of a box,
//! the others may be told.

use foldhash::{HashMap, HashMapExt};
use std::collections::{BTreeMap, BTreeSet};

use jointplan_schemas::{EntityId, Pose2, RobotId};

use crate::memory::Seen;

/// The latest sighting of one task object, with where its observer set out (looked up
/// once here, not on every tick that reads it).
#[derive(Debug)]
struct TeamSighting {
    seen: Seen,
    observer: RobotId,
    observer_start: Option<Pose2>,
    /// When the team first saw the object.
    first_seen_ns: i64,
}

/// Every robot's first pose and the team's sightings; see the module docs.
#[derive(Debug)]
pub(super) struct Team {
    radius_m: f64,
    /// Every robot's first pose.
    starts: HashMap<RobotId, Pose2>,
    /// The latest sighting of each task object outside the destination, by object id.
    sightings: BTreeMap<EntityId, TeamSighting>,
    /// The objects of `sightings` by the cell of their observer's first pose: a tick
    /// looks only at the sightings of robots that may have set out with it, not at the
    /// whole fleet's.
    cells: HashMap<(i64, i64), BTreeSet<EntityId>>,
}

impl Team {
    /// No robots yet; teams of first poses within `radius_m`.
    pub(super) fn new(radius_m: f64) -> Self {
        Self {
            radius_m,
            starts: HashMap::new(),
            sightings: BTreeMap::new(),
            cells: HashMap::new(),
        }
    }

    /// Records a robot's first pose (a later one changes nothing).
    pub(super) fn start(&mut self, robot: RobotId, pose: Pose2) {
        self.starts.entry(robot).or_insert(pose);
    }

    /// A robot's first pose, if it has one.
    pub(super) fn first_pose(&self, robot: RobotId) -> Option<Pose2> {
        self.starts.get(&robot).copied()
    }

    /// Records a sighting of a task object; one `delivered` (seen inside the
    /// destination) is no longer a target and is forgotten.
    pub(super) fn sighting(&mut self, observer: RobotId, p: Seen, delivered: bool) {
        if delivered {
            if let Some(gone) = self.sightings.remove(&p.object) {
                self.unindex(p.object, gone.observer_start);
            }
            return;
        }
        let before = self.sightings.get(&p.object);
        if before.is_some_and(|t| t.seen.last_seen_ns > p.last_seen_ns) {
            return;
        }
        let first_seen_ns = before.map_or(p.last_seen_ns, |t| t.first_seen_ns);
        let observer_start = self.first_pose(observer);
        if let Some(before) = before.map(|t| t.observer_start) {
            self.unindex(p.object, before);
        }
        if let Some(start) = observer_start {
            self.cells
                .entry(self.cell(start))
                .or_default()
                .insert(p.object);
        }
        self.sightings.insert(
            p.object,
            TeamSighting {
                seen: p,
                observer,
                observer_start,
                first_seen_ns,
            },
        );
    }

    /// Puts into `told` (cleared first), in the objects' ids' order, what `me`'s teammates saw
    /// within `memory_ns` of `t_ns`: the sightings by other robots that set out within
    /// the team radius of it, found in the 3 × 3 cells round its first pose. Returns
    /// whether the team first saw one of them at least `tell_ns` ago: then `me` has been
    /// told where it is.
    pub(super) fn told(
        &self,
        me: RobotId,
        t_ns: i64,
        memory_ns: i64,
        tell_ns: i64,
        told: &mut Vec<Seen>,
    ) -> bool {
        told.clear();
        let Some(mine) = self.first_pose(me) else {
            return false;
        };
        let (cx, cy) = self.cell(mine);
        let mut ids: Vec<EntityId> = Vec::new();
        for dx in -1..=1i64 {
            for dy in -1..=1i64 {
                let cell = (cx.saturating_add(dx), cy.saturating_add(dy));
                if let Some(in_cell) = self.cells.get(&cell) {
                    ids.extend(in_cell.iter().copied());
                }
            }
        }
        ids.sort_unstable();
        let mut has_been_told = false;
        for t in ids.into_iter().filter_map(|id| self.sightings.get(&id)) {
            let mate = t
                .observer_start
                .is_some_and(|q| (mine.x - q.x).hypot(mine.y - q.y) <= self.radius_m);
            if mate && t.observer != me && t_ns - t.seen.last_seen_ns <= memory_ns {
                has_been_told |= t_ns - t.first_seen_ns >= tell_ns;
                told.push(t.seen);
            }
        }
        has_been_told
    }

    /// The cell a first pose falls in: cells a little wider than the team radius, so
    /// that first poses within it are never two cells apart whatever the rounding.
    fn cell(&self, start: Pose2) -> (i64, i64) {
        let side = self.radius_m * 1.001 + 1e-9;
        (
            (start.x / side).floor() as i64,
            (start.y / side).floor() as i64,
        )
    }

    /// Takes an object out of the cell of its observer's first pose.
    fn unindex(&mut self, object: EntityId, observer_start: Option<Pose2>) {
        let Some(start) = observer_start else { return };
        let cell = self.cell(start);
        if let Some(ids) = self.cells.get_mut(&cell) {
            ids.remove(&object);
            if ids.is_empty() {
                self.cells.remove(&cell);
            }
        }
    }
}
