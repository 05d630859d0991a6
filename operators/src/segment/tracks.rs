//! Every robot's track, kept by the robot's id for the per-tick updates and in the
//! names' order for what a re-clustering goes through (windows, relabelling): a tick
//! touches no string, and no result depends on the order robots arrived in (the ids').

use foldhash::HashMap;
use std::collections::BTreeMap;

use jointplan_schemas::RobotId;

use super::segmenter::RobotTrack;

/// The robots' tracks; see the module docs.
#[derive(Debug, Default)]
pub(super) struct Tracks {
    tracks: Vec<RobotTrack>,
    by_id: HashMap<RobotId, usize>,
    by_name: BTreeMap<String, usize>,
}

impl Tracks {
    /// The track of robot `id`, if it has one.
    pub(super) fn by_id_mut(&mut self, id: RobotId) -> Option<&mut RobotTrack> {
        let &slot = self.by_id.get(&id)?;
        self.tracks.get_mut(slot)
    }

    /// Whether robot `id` has a track.
    pub(super) fn has(&self, id: RobotId) -> bool {
        self.by_id.contains_key(&id)
    }

    /// Adds the track of robot `id`, named `name` (a robot that has one keeps it).
    pub(super) fn insert(&mut self, id: RobotId, name: &str, track: RobotTrack) -> &mut RobotTrack {
        let slot = match self.by_id.get(&id) {
            Some(&slot) => slot,
            None => {
                let slot = self.tracks.len();
                self.tracks.push(track);
                self.by_id.insert(id, slot);
                self.by_name.insert(name.to_owned(), slot);
                slot
            }
        };
        &mut self.tracks[slot]
    }

    /// The track of the robot named `name`.
    pub(super) fn get(&self, name: &str) -> Option<&RobotTrack> {
        self.by_name.get(name).map(|&slot| &self.tracks[slot])
    }

    /// The track of the robot named `name`, to change.
    pub(super) fn get_mut(&mut self, name: &str) -> Option<&mut RobotTrack> {
        let &slot = self.by_name.get(name)?;
        self.tracks.get_mut(slot)
    }

    /// Names and tracks, in the names' order.
    pub(super) fn iter(&self) -> impl Iterator<Item = (&String, &RobotTrack)> + '_ {
        self.by_name
            .iter()
            .map(|(n, &slot)| (n, &self.tracks[slot]))
    }

    /// The tracks, in no particular order.
    pub(super) fn values(&self) -> impl Iterator<Item = &RobotTrack> + '_ {
        self.tracks.iter()
    }

    /// The tracks, in no particular order, to change.
    pub(super) fn values_mut(&mut self) -> impl Iterator<Item = &mut RobotTrack> + '_ {
        self.tracks.iter_mut()
    }
}
