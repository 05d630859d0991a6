//! The driver's check of the names an observation brings: per-tick records name robots
//! and objects by [`EntityId`], the hash of the name, so a name whose id another name
//! holds would be that other object, and every new name is kept for output.

use jointplan_schemas::{EntityId, EntityNames, Observation, RejectReason};

/// The most distinct names (robots' and objects') a run keeps: far beyond any fleet and
/// its objects, and a bound on the memory a client that sends ever new names can take.
pub const MAX_NAMES: usize = 1 << 20;

/// Lets the names of an observation (its robot's, and every detected object's) into
/// `names`, at most `limit` of them; `Err` with the reason for the first name refused:
/// its [`EntityId`](jointplan_schemas::EntityId) is another name's, or it is new and
/// `limit` names are held. Names before it stay admitted.
pub(crate) fn admit_names(
    names: &mut EntityNames,
    obs: &Observation,
    limit: usize,
) -> Result<(), RejectReason> {
    std::iter::once(obs.robot.as_str())
        .chain(obs.detections.iter().map(|d| d.object_id.as_str()))
        .try_for_each(|name| {
            if names.len() >= limit && names.name(EntityId::of(name)) != Some(name) {
                return Err(RejectReason::TooManyNames { limit });
            }
            names
                .admit(name)
                .map(|_| ())
                .map_err(|_| RejectReason::NameCollision {
                    name: name.to_owned(),
                })
        })
}

#[cfg(test)]
mod tests {
    use super::admit_names;
    use jointplan_schemas::{
        Detection, EntityId, EntityNames, Measurement, ObjectKind, Observation, RejectReason,
    };

    #[test]
    fn a_name_whose_id_another_name_holds_is_refused() {
        let seeing = |robot: &str, object: &str| {
            let mut obs = Observation::new(robot, 1);
            obs.detections.push(Detection {
                object_id: object.into(),
                kind: ObjectKind::Box,
                measurement: Measurement::RangeBearing {
                    range_m: 1.0,
                    bearing_rad: 0.0,
                },
            });
            obs
        };
        let limit = 100;
        let mut names = EntityNames::default();
        assert_eq!(
            admit_names(&mut names, &seeing("r1", "box1"), limit),
            Ok(())
        );
        assert_eq!(names.name(EntityId::of("r1")), Some("r1"));
        assert_eq!(names.name(EntityId::of("box1")), Some("box1"));
        // Names seen before pass again.
        assert_eq!(
            admit_names(&mut names, &seeing("r1", "box1"), limit),
            Ok(())
        );
        // A 64-bit collision cannot be written down here: one is made by holding
        // `box2`'s id under another name.
        names.insert(EntityId::of("box2"), "crate7");
        assert_eq!(
            admit_names(&mut names, &seeing("r1", "box2"), limit),
            Err(RejectReason::NameCollision {
                name: "box2".into()
            })
        );
        assert_eq!(names.name(EntityId::of("box2")), Some("crate7"));
    }

    #[test]
    fn new_names_beyond_the_bound_are_refused_and_known_ones_still_pass() {
        let mut names = EntityNames::default();
        for k in 0..3 {
            let obs = Observation::new(format!("r{k}"), 1);
            assert_eq!(admit_names(&mut names, &obs, 3), Ok(()));
        }
        let fourth = Observation::new("r3", 1);
        assert_eq!(
            admit_names(&mut names, &fourth, 3),
            Err(RejectReason::TooManyNames { limit: 3 })
        );
        assert_eq!(names.len(), 3);
        assert_eq!(
            admit_names(&mut names, &Observation::new("r1", 2), 3),
            Ok(())
        );
    }
}
