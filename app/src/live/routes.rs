//! The robots' observation keys, declared to Zenoh so that its router keeps their
//! routes (see [`RobotRoutes`]).

use std::sync::mpsc::Sender;
use std::time::Duration;

use anyhow::Context;
use zenoh::{Session, Wait};

use super::keys::FleetKeys;

/// The observation key of every robot that joined or sent an accepted observation,
/// declared to Zenoh.
///
/// A robot's samples arrive under its own key, which the server's wildcard
/// subscription does not name: until the key is declared, Zenoh's router has no
/// resource for it and works out each sample's route again by matching the key against
/// every declaration (`perf`: most of its receiving thread's time at 100 robots). Once
/// declared, the route is kept with the key. A key is declared when its robot's token
/// appears, so usually before its first sample, and failing that at its first accepted
/// observation; at most [`MAX_DECLARED`] keys, so a flood of made-up robots cannot
/// grow it without bound (the others are routed as before, more slowly). Declarations
/// run on a thread of their own: never from a Zenoh callback (which runs under the
/// router's lock), and not on worker 0, which a fleet joining at once would hold up by
/// a declaration per robot.
pub(super) struct RobotRoutes {
    /// The robots whose keys were handed to the thread.
    asked: foldhash::HashSet<String>,
    tx: Sender<String>,
}

impl RobotRoutes {
    /// Starts the thread that declares the keys; it keeps them declared until `self`
    /// is dropped.
    pub(super) fn start(session: &Session, keys: &FleetKeys) -> anyhow::Result<Self> {
        let (tx, rx) = std::sync::mpsc::channel::<String>();
        let (session, keys) = (session.clone(), keys.clone());
        std::thread::Builder::new()
            .name("jointplan:routes".into())
            .spawn(move || {
                let mut declared = Vec::new();
                for robot in rx {
                    // A key that cannot be declared is routed as before: the cost is
                    // speed only.
                    if let Ok(key) = session.declare_keyexpr(keys.observation(&robot)).wait() {
                        declared.push(key);
                    }
                    // Each declaration holds the router's tables while samples wait to
                    // be routed: a fleet that joins at once has its keys declared one
                    // by one, with the samples in between.
                    std::thread::sleep(DECLARE_PAUSE);
                }
            })
            .context("cannot start the thread that declares the robots' keys")?;
        Ok(Self {
            asked: foldhash::HashSet::default(),
            tx,
        })
    }

    /// A robot's token appeared.
    pub(super) fn joined(&mut self, robot: &str) {
        self.declare(robot);
    }

    /// A robot's observation was accepted.
    pub(super) fn accepted(&mut self, robot: &str) {
        self.declare(robot);
    }

    fn declare(&mut self, robot: &str) {
        if self.asked.len() < MAX_DECLARED && !self.asked.contains(robot) {
            self.asked.insert(robot.to_string());
            let _ = self.tx.send(robot.to_string());
        }
    }
}

/// The most robot keys [`RobotRoutes`] declares.
const MAX_DECLARED: usize = 65_536;

/// The pause after each declaration of a robot's key.
const DECLARE_PAUSE: Duration = Duration::from_millis(5);
