//! Families of simulated demonstrations that differ from the recorded trials one or
//! two factors at a time (see [`crate::sim::Variation`]): what recognition is held to
//! beyond the trials it was built on.
//!
//! Each family is a recipe: [`Family::configs`] gives its runs for a number of seeds.
//! The `trials` family runs trials 1–4 for each seed; every other family is an
//! untimed two-robot run (unless it says otherwise) with the family's knobs.

use crate::sim::{MapTransform, SearchPattern, SimConfig};

/// One family of demonstrations.
#[derive(Clone, Debug)]
pub struct Family {
    /// Short name, as on the command line.
    pub name: &'static str,
    /// What differs from the trials.
    pub about: &'static str,
    /// Why recognition does not yet reach the targets on this family, if it does not:
    /// such a family is measured and held to its present level, not to the targets.
    pub open: Option<&'static str>,
    /// The run of one seed (the trial number is ignored unless the family is `trials`).
    base: SimConfig,
}

impl Family {
    #[expect(
        dead_code,
        reason = "every family reaches the targets now; one added below them is marked with it"
    )]
    fn open(self, why: &'static str) -> Self {
        Self {
            open: Some(why),
            ..self
        }
    }

    /// The runs of this family for seeds `0..seeds` (offset by `first_seed`).
    pub fn configs(&self, first_seed: u64, seeds: u64) -> Vec<SimConfig> {
        let seeds = first_seed..first_seed + seeds;
        if self.name == "trials" {
            seeds
                .flat_map(|seed| (1..=4).map(move |t| SimConfig::trial(t, seed)))
                .collect()
        } else {
            seeds
                .map(|seed| SimConfig {
                    seed,
                    ..self.base.clone()
                })
                .collect()
        }
    }
}

const MS: i64 = 1_000_000;

fn family(name: &'static str, about: &'static str, base: SimConfig) -> Family {
    Family {
        name,
        about,
        open: None,
        base,
    }
}

/// A second search after a delivery that sweeps towards the base reads as Dock until
/// the robot turns away from home (see `HammerParams::search_again_m`).
fn with(f: impl FnOnce(&mut SimConfig)) -> SimConfig {
    let mut c = SimConfig::default();
    f(&mut c);
    c
}

/// Every family, the recorded trials first.
pub fn families() -> Vec<Family> {
    vec![
        family(
            "trials",
            "the four recorded trials' lengths",
            SimConfig::default(),
        ),
        family(
            "10hz-jitter",
            "10 Hz logging, 1 cm and 0.01 rad of pose jitter",
            with(|c| {
                c.tick_ns = 100 * MS;
                c.variation.pose_jitter_m = 0.01;
                c.variation.heading_jitter_rad = 0.01;
            }),
        ),
        family(
            "20hz",
            "20 Hz logging, 0.5 cm of pose jitter",
            with(|c| {
                c.tick_ns = 50 * MS;
                c.variation.pose_jitter_m = 0.005;
            }),
        ),
        family(
            "drift",
            "3 % odometry scale error, heading drift growing with distance",
            with(|c| c.variation.drift = Some(0.03)),
        ),
        family(
            "three-robots",
            "a third robot searches and never pushes",
            with(|c| c.robots = 3),
        ),
        family(
            "mirrored",
            "the arena mirrored east-west and turned a quarter turn",
            with(|c| {
                c.variation.map = MapTransform {
                    mirror: true,
                    quarter_turns: 1,
                    ..MapTransform::default()
                };
            }),
        ),
        family(
            "lawnmower",
            "lawnmower search, 5 Hz logging",
            with(|c| {
                c.tick_ns = 200 * MS;
                c.variation.pattern = SearchPattern::Lawnmower;
            }),
        ),
        family(
            "spiral",
            "spiral search, arena turned half a turn",
            with(|c| {
                c.variation.pattern = SearchPattern::Spiral;
                c.variation.map.quarter_turns = 2;
            }),
        ),
        family(
            "random-walk",
            "random-walk search, 1 Hz logging",
            with(|c| {
                c.tick_ns = 1000 * MS;
                c.variation.pattern = SearchPattern::RandomWalk;
            }),
        ),
        family(
            "resized",
            "everything 1.3 times larger, 4 Hz logging",
            with(|c| {
                c.tick_ns = 250 * MS;
                c.variation.map.scale = 1.3;
            }),
        ),
        family(
            "two-teams",
            "two teams of two in one arena, searching at the same time",
            with(|c| {
                c.robots = 4;
                c.boxes = 2;
            }),
        ),
        family(
            "drift-jitter-team",
            "three robots, 1 % drift, 10 Hz with 1 cm jitter",
            with(|c| {
                c.robots = 3;
                c.tick_ns = 100 * MS;
                c.variation.drift = Some(0.01);
                c.variation.pose_jitter_m = 0.01;
            }),
        ),
        family(
            "short-2hz",
            "runs tuned to 270 observations (135 s) at 2 Hz, shorter than any trial",
            with(|c| c.observations = Some(270)),
        ),
        family(
            "two-in-turn",
            "one team delivers two boxes, searching again after the first",
            with(|c| c.variation.later_boxes = 1),
        ),
        family(
            "three-in-turn",
            "three boxes one after another, a third robot searching, 4 Hz logging",
            with(|c| {
                c.robots = 3;
                c.tick_ns = 250 * MS;
                c.variation.later_boxes = 2;
            }),
        ),
        family(
            "waiting-mate",
            "the mate waits in the base until the box is found, 0.5 cm jitter at 5 Hz",
            with(|c| {
                c.tick_ns = 200 * MS;
                c.variation.waiting_mate = true;
                c.variation.pose_jitter_m = 0.005;
            }),
        ),
    ]
}

/// The family of a name.
pub fn family_named(name: &str) -> Option<Family> {
    families().into_iter().find(|f| f.name == name)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_unique_and_configs_valid() {
        let all = families();
        let mut names: Vec<&str> = all.iter().map(|f| f.name).collect();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), all.len());
        assert!(all.len() >= 8);
        assert_eq!(
            family_named("trials").map(|f| f.configs(0, 3).len()),
            Some(12)
        );
        for f in &all {
            for c in f.configs(5, 2) {
                assert!(c.seed == 5 || c.seed == 6, "{}", f.name);
            }
        }
    }
}
