//! The Zenoh key space of a fleet.
//!
//! | key | what |
//! |---|---|
//! | `jointplan/<fleet>/robots/<robot>/observation` | one JSON observation per message |
//! | `jointplan/<fleet>/robots/<robot>` | the liveliness token a robot holds while up |
//! | `jointplan/<fleet>/plan/revisions` | every revision, numbered (`seq`) |
//! | `jointplan/<fleet>/plan/progress` | the output frontier: nothing more below it |
//! | `jointplan/<fleet>/plan/snapshot` | queryable: the plan now, with its `seq` |

/// A fleet name that cannot be one chunk of a key.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error(
    "fleet name `{0}` cannot be part of a Zenoh key: it must be non-empty and hold none of / * $ ? #"
)]
pub struct InvalidFleet(pub String);

/// Keys of one fleet.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct FleetKeys {
    fleet: String,
}

impl FleetKeys {
    /// The keys of `fleet`; an error if the name cannot be one chunk of a key
    /// (empty, or holding `/`, `*`, `$`, `?` or `#`).
    pub fn new(fleet: &str) -> Result<Self, InvalidFleet> {
        if !valid_chunk(fleet) {
            return Err(InvalidFleet(fleet.to_string()));
        }
        Ok(Self {
            fleet: fleet.to_string(),
        })
    }

    /// The fleet's name.
    pub fn fleet(&self) -> &str {
        &self.fleet
    }

    /// Where `robot` publishes its observations.
    pub fn observation(&self, robot: &str) -> String {
        format!("jointplan/{}/robots/{robot}/observation", self.fleet)
    }

    /// Every robot's observations.
    pub fn observations(&self) -> String {
        format!("jointplan/{}/robots/*/observation", self.fleet)
    }

    /// The liveliness token of `robot`.
    pub fn token(&self, robot: &str) -> String {
        format!("jointplan/{}/robots/{robot}", self.fleet)
    }

    /// Every robot's token.
    pub fn tokens(&self) -> String {
        format!("jointplan/{}/robots/*", self.fleet)
    }

    /// Revisions.
    pub fn revisions(&self) -> String {
        format!("jointplan/{}/plan/revisions", self.fleet)
    }

    /// Progress markers.
    pub fn progress(&self) -> String {
        format!("jointplan/{}/plan/progress", self.fleet)
    }

    /// The snapshot queryable.
    pub fn snapshot(&self) -> String {
        format!("jointplan/{}/plan/snapshot", self.fleet)
    }

    /// The robot a key of this fleet names (`.../robots/<robot>` or
    /// `.../robots/<robot>/observation`), if it names one.
    pub fn robot_of<'k>(&self, key: &'k str) -> Option<&'k str> {
        let rest = key
            .strip_prefix("jointplan/")?
            .strip_prefix(self.fleet.as_str())?
            .strip_prefix("/robots/")?;
        let robot = rest.strip_suffix("/observation").unwrap_or(rest);
        (valid_chunk(robot)).then_some(robot)
    }
}

/// Whether `s` can be one chunk of a key expression.
pub fn valid_chunk(s: &str) -> bool {
    !s.is_empty() && !s.contains(['/', '*', '$', '?', '#'])
}

#[cfg(test)]
#[allow(clippy::unwrap_used, reason = "tests may unwrap")]
mod tests {
    use super::*;

    #[test]
    fn keys_name_the_fleet_and_the_robot() {
        let k = FleetKeys::new("lab").unwrap();
        assert_eq!(k.observation("r1"), "jointplan/lab/robots/r1/observation");
        assert_eq!(
            k.robot_of("jointplan/lab/robots/r1/observation"),
            Some("r1")
        );
        assert_eq!(k.robot_of("jointplan/lab/robots/r1"), Some("r1"));
        assert_eq!(k.robot_of("jointplan/other/robots/r1"), None);
        assert_eq!(k.robot_of("jointplan/lab/plan/revisions"), None);
        assert!(FleetKeys::new("a/b").is_err());
        assert!(FleetKeys::new("").is_err());
    }
}
