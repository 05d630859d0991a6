//! What the server does with each message before the dataflow sees it: decode,
//! check, count per robot, follow robots joining and leaving, and move the frontier.
//!
//! Pure: every method takes the wall-clock instant it happens at, so tests drive it
//! without a network. The checks are those of the pipeline's validator (finite
//! numbers, time moving forward per robot) plus two only the network has (the key
//! names another robot than the payload; the robot's queue was full) and lateness
//! against the live frontier; a record that passes them all is accepted downstream
//! too, so the per-robot ledger here and the run's counts agree.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use crate::run::SourceItem;
use jointplan_schemas::decode::{check, observation_from_json};
use jointplan_schemas::{Observation, RejectCounts, RejectReason};

use jointplan_schemas::live::{Presence, PresenceEvent};

/// What one robot is doing, as far as the server knows.
#[derive(Clone, Debug)]
struct RobotState {
    /// Its liveliness token is present.
    token: bool,
    /// It holds the frontier: up and not silent for the idle timeout.
    active: bool,
    /// Time stamp of its last accepted observation, ns.
    last_t_ns: Option<i64>,
    /// When it last sent or joined.
    last_wall: Instant,
}

/// The per-robot ledger and the live frontier.
///
/// The frontier promises that nothing in its millisecond or before will come. It is
/// the minimum over active robots of their last time stamp: each robot's next record
/// is later than its last, so only a robot sending twice within one millisecond, or
/// one coming back after the others moved on, can fall behind it (counted as late).
#[derive(Debug)]
pub struct Ingest {
    idle_timeout: Duration,
    robots: BTreeMap<String, RobotState>,
    /// The last frontier handed to the dataflow, ns.
    frontier_ns: Option<i64>,
    counts: BTreeMap<String, RejectCounts>,
    /// Messages whose key names no robot of the fleet (counted, never forwarded).
    unknown_key: RejectCounts,
    presence: Vec<PresenceEvent>,
    last_input: Option<Instant>,
    /// The last times of the robots that hold the frontier, so that a message moves
    /// it without a scan of the fleet.
    holders: Holders,
    /// The latest time any robot has sent, ns.
    latest_ns: Option<i64>,
}

/// The rejection of a message whose key names no robot.
fn no_robot_in_key() -> RejectReason {
    RejectReason::Malformed {
        what: "key names no robot".into(),
    }
}

/// The last times of the active robots, as a multiset, and how many active robots
/// have sent nothing yet.
#[derive(Debug, Default)]
struct Holders {
    times: BTreeMap<i64, u32>,
    waiting: usize,
}

impl Holders {
    fn add(&mut self, t_ns: Option<i64>) {
        match t_ns {
            Some(t) => *self.times.entry(t).or_default() += 1,
            None => self.waiting += 1,
        }
    }

    fn remove(&mut self, t_ns: Option<i64>) {
        match t_ns {
            Some(t) => {
                if let Some(n) = self.times.get_mut(&t) {
                    *n -= 1;
                    if *n == 0 {
                        self.times.remove(&t);
                    }
                }
            }
            None => self.waiting = self.waiting.saturating_sub(1),
        }
    }

    fn is_empty(&self) -> bool {
        self.waiting == 0 && self.times.is_empty()
    }

    /// The minimum time, unless a robot that has sent nothing holds it back.
    fn min(&self) -> Option<i64> {
        if self.waiting > 0 {
            None
        } else {
            self.times.keys().next().copied()
        }
    }
}

impl Ingest {
    /// A server that treats a robot silent for `idle_timeout` as gone.
    pub fn new(idle_timeout: Duration) -> Self {
        Self {
            idle_timeout,
            robots: BTreeMap::new(),
            frontier_ns: None,
            counts: BTreeMap::new(),
            unknown_key: RejectCounts::default(),
            presence: Vec::new(),
            last_input: None,
            holders: Holders::default(),
            latest_ns: None,
        }
    }

    /// One message on `robots/<key_robot>/observation` (`key_robot` is `None` when the
    /// key names no robot). Appends what the dataflow should see to `out`. The same as
    /// [`Ingest::decoded`] of [`Ingest::decode`].
    pub fn message(
        &mut self,
        key_robot: Option<&str>,
        payload: &[u8],
        now: Instant,
        out: &mut Vec<SourceItem>,
    ) {
        self.decoded(key_robot, Self::decode(key_robot, payload), now, out);
    }

    /// The checks of a message that depend on the message alone (its JSON, the
    /// robot its key names, finite values), which need no ledger and so may run on
    /// the thread that receives the message.
    pub fn decode(key_robot: Option<&str>, payload: &[u8]) -> Result<Observation, RejectReason> {
        let Some(key_robot) = key_robot else {
            return Err(no_robot_in_key());
        };
        let obs = observation_from_json(payload)?;
        if obs.robot != key_robot {
            return Err(RejectReason::RobotKeyMismatch);
        }
        check(&obs)?;
        Ok(obs)
    }

    /// One message on `robots/<key_robot>/observation`, already through
    /// [`Ingest::decode`]: the checks against the ledger (time order, duplicates, negative
    /// times, lateness), then
    /// the ledger. Appends what the dataflow should see to `out`.
    pub fn decoded(
        &mut self,
        key_robot: Option<&str>,
        decoded: Result<Observation, RejectReason>,
        now: Instant,
        out: &mut Vec<SourceItem>,
    ) {
        self.last_input = Some(now);
        let Some(key_robot) = key_robot else {
            let reason = decoded.err().unwrap_or_else(no_robot_in_key);
            self.unknown_key.reject(&reason);
            out.push(SourceItem::Rejected(reason));
            return;
        };
        match decoded.and_then(|obs| self.check(key_robot, obs)) {
            Ok(obs) => {
                self.counts
                    .entry(key_robot.to_string())
                    .or_default()
                    .accept();
                self.seen(key_robot, obs.t_ns, now);
                out.push(SourceItem::Observation(obs));
                self.advance(out);
            }
            Err(reason) => {
                self.counts
                    .entry(key_robot.to_string())
                    .or_default()
                    .reject(&reason);
                out.push(SourceItem::Rejected(reason));
            }
        }
    }

    fn check(&self, key_robot: &str, obs: Observation) -> Result<Observation, RejectReason> {
        if let Some(last) = self.robots.get(key_robot).and_then(|r| r.last_t_ns) {
            if obs.t_ns < last {
                return Err(RejectReason::TimeWentBackwards);
            }
            if obs.t_ns == last {
                return Err(RejectReason::DuplicateTimestamp);
            }
        }
        if obs.t_ns < 0 {
            return Err(RejectReason::Malformed {
                what: "negative time stamp".into(),
            });
        }
        // The dataflow's time is milliseconds, and a frontier closes its millisecond: a
        // record in it or before it is late (a robot that sends twice within one
        // millisecond loses the second).
        if let Some(f) = self.frontier_ns {
            if obs.t_ns / 1_000_000 <= f / 1_000_000 {
                return Err(RejectReason::Late);
            }
        }
        Ok(obs)
    }

    /// `n` messages of `robot` dropped because its queue was full.
    pub fn dropped(&mut self, robot: &str, n: u64, out: &mut Vec<SourceItem>) {
        let counts = self.counts.entry(robot.to_string()).or_default();
        for _ in 0..n {
            counts.reject(&RejectReason::QueueFull);
            out.push(SourceItem::Rejected(RejectReason::QueueFull));
        }
    }

    /// `robot`'s token appeared.
    pub fn join(&mut self, robot: &str, now: Instant, out: &mut Vec<SourceItem>) {
        self.last_input = Some(now);
        self.state(robot, now).token = true;
        self.activate(robot, now, self.frontier_ns);
        self.advance(out);
    }

    /// `robot`'s token went away.
    pub fn leave(&mut self, robot: &str, now: Instant, out: &mut Vec<SourceItem>) {
        self.last_input = Some(now);
        if let Some(state) = self.robots.get_mut(robot) {
            state.token = false;
            if state.active {
                state.active = false;
                self.holders.remove(state.last_t_ns);
                let t_ns = state.last_t_ns;
                self.presence.push(PresenceEvent {
                    robot: robot.to_string(),
                    event: Presence::Leave,
                    t_ns,
                    cause: Some("token".into()),
                });
            }
        }
        self.advance(out);
    }

    /// Time passes: robots silent for the idle timeout stop holding the frontier.
    pub fn tick(&mut self, now: Instant, out: &mut Vec<SourceItem>) {
        let mut changed = false;
        for (robot, state) in &mut self.robots {
            if state.active && now.duration_since(state.last_wall) >= self.idle_timeout {
                state.active = false;
                self.holders.remove(state.last_t_ns);
                changed = true;
                self.presence.push(PresenceEvent {
                    robot: robot.clone(),
                    event: Presence::Leave,
                    t_ns: state.last_t_ns,
                    cause: Some("idle".into()),
                });
            }
        }
        if changed {
            self.advance(out);
        }
    }

    /// A robot sent something accepted: it is up (again) and its time moved.
    fn seen(&mut self, robot: &str, t_ns: i64, now: Instant) {
        let state = Self::state_in(&mut self.robots, robot, now);
        if state.active {
            self.holders.remove(state.last_t_ns);
            self.holders.add(Some(t_ns));
        }
        state.last_t_ns = Some(t_ns);
        self.latest_ns = self.latest_ns.max(Some(t_ns));
        self.activate(robot, now, Some(t_ns));
    }

    /// The state of `robot`, new (away, no time yet) if it was never heard of.
    fn state(&mut self, robot: &str, now: Instant) -> &mut RobotState {
        Self::state_in(&mut self.robots, robot, now)
    }

    fn state_in<'a>(
        robots: &'a mut BTreeMap<String, RobotState>,
        robot: &str,
        now: Instant,
    ) -> &'a mut RobotState {
        if !robots.contains_key(robot) {
            robots.insert(
                robot.to_string(),
                RobotState {
                    token: false,
                    active: false,
                    last_t_ns: None,
                    last_wall: now,
                },
            );
        }
        let Some(state) = robots.get_mut(robot) else {
            unreachable!("inserted above")
        };
        state
    }

    /// `robot` is up as of `now`; if it did not hold the frontier, it joins, at
    /// `join_t_ns`.
    fn activate(&mut self, robot: &str, now: Instant, join_t_ns: Option<i64>) {
        let state = Self::state_in(&mut self.robots, robot, now);
        state.last_wall = now;
        if !state.active {
            state.active = true;
            self.holders.add(state.last_t_ns);
            self.presence.push(PresenceEvent {
                robot: robot.to_string(),
                event: Presence::Join,
                t_ns: join_t_ns,
                cause: None,
            });
        }
    }

    /// Moves the frontier to the minimum over active robots of their last time (held
    /// where it is by an active robot that has sent nothing yet), or, with no robot
    /// active, to the latest time seen.
    fn advance(&mut self, out: &mut Vec<SourceItem>) {
        let candidate = if self.holders.is_empty() {
            self.latest_ns
        } else {
            self.holders.min()
        };
        debug_assert_eq!(candidate, self.scanned_candidate(), "the holders' index");
        if let Some(c) = candidate {
            if self.frontier_ns.is_none_or(|f| c > f) {
                self.frontier_ns = Some(c);
                out.push(SourceItem::Frontier(c));
            }
        }
    }

    /// What [`Ingest::advance`] moves the frontier to, by a scan of every robot: the
    /// definition its index keeps (checked in debug builds).
    fn scanned_candidate(&self) -> Option<i64> {
        let mut active = self.robots.values().filter(|r| r.active).peekable();
        if active.peek().is_none() {
            return self.robots.values().filter_map(|r| r.last_t_ns).max();
        }
        let mut min: Option<i64> = None;
        for r in active {
            match r.last_t_ns {
                Some(t) => min = Some(min.map_or(t, |m| m.min(t))),
                None => return None,
            }
        }
        min
    }

    /// The frontier handed to the dataflow so far, ns.
    pub fn frontier_ns(&self) -> Option<i64> {
        self.frontier_ns
    }

    /// Whether the fleet has gone quiet: some robot was seen, none holds a token, and
    /// nothing came for `quiet`.
    pub fn idle_for(&self, quiet: Duration, now: Instant) -> bool {
        let Some(last) = self.last_input else {
            return false;
        };
        !self.robots.values().any(|r| r.token) && now.duration_since(last) >= quiet
    }

    /// Robots holding a token now.
    pub fn up(&self) -> usize {
        self.robots.values().filter(|r| r.token).count()
    }

    /// Per robot: read = accepted + rejected, by reason.
    pub fn counts(&self) -> &BTreeMap<String, RejectCounts> {
        &self.counts
    }

    /// Messages on keys that name no robot.
    pub fn unknown_key(&self) -> &RejectCounts {
        &self.unknown_key
    }

    /// Every join and leave so far.
    pub fn presence(&self) -> &[PresenceEvent] {
        &self.presence
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use jointplan_schemas::decode::observation_to_json;

    fn obs(robot: &str, t_ns: i64) -> Vec<u8> {
        observation_to_json(&Observation::new(robot, t_ns))
    }

    fn frontiers(out: &[SourceItem]) -> Vec<i64> {
        out.iter()
            .filter_map(|i| match i {
                SourceItem::Frontier(f) => Some(*f),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn the_frontier_is_the_slowest_robot_that_is_up() {
        let t0 = Instant::now();
        let mut ing = Ingest::new(Duration::from_secs(10));
        let mut out = Vec::new();
        ing.join("a", t0, &mut out);
        ing.join("b", t0, &mut out);
        ing.message(Some("a"), &obs("a", 5_000_000), t0, &mut out);
        // b has joined but sent nothing: it holds the frontier.
        assert!(frontiers(&out).is_empty());
        ing.message(Some("b"), &obs("b", 2_000_000), t0, &mut out);
        assert_eq!(frontiers(&out), vec![2_000_000]);
        out.clear();
        ing.message(Some("a"), &obs("a", 9_000_000), t0, &mut out);
        assert!(frontiers(&out).is_empty(), "b is behind and still up");
        ing.leave("b", t0, &mut out);
        assert_eq!(frontiers(&out), vec![9_000_000]);
        // b comes back with a record older than the frontier: late.
        out.clear();
        ing.message(Some("b"), &obs("b", 3_000_000), t0, &mut out);
        assert!(matches!(out[0], SourceItem::Rejected(RejectReason::Late)));
        let counts = &ing.counts()["b"];
        assert_eq!(counts.read(), counts.accepted() + counts.rejected());
        // Joins of a and b, the leave of b; the rejected record is no join.
        assert_eq!(ing.presence().len(), 3);
    }

    #[test]
    fn a_silent_robot_stops_holding_the_frontier() {
        let t0 = Instant::now();
        let mut ing = Ingest::new(Duration::from_secs(1));
        let mut out = Vec::new();
        // Without tokens, the first record of a robot makes it join: b's first comes
        // after a's millisecond has closed.
        ing.message(Some("a"), &obs("a", 1_000_000), t0, &mut out);
        ing.message(Some("b"), &obs("b", 2_000_000), t0, &mut out);
        ing.message(
            Some("a"),
            &obs("a", 7_000_000),
            t0 + Duration::from_millis(900),
            &mut out,
        );
        out.clear();
        ing.tick(t0 + Duration::from_millis(1100), &mut out);
        assert_eq!(frontiers(&out), vec![7_000_000]);
        let leave = ing.presence().last().unwrap();
        assert_eq!((leave.robot.as_str(), leave.event), ("b", Presence::Leave));
        assert_eq!(leave.cause.as_deref(), Some("idle"));
    }

    #[test]
    fn decoding_elsewhere_gives_what_message_gives() {
        let t0 = Instant::now();
        let inputs: Vec<(Option<&str>, Vec<u8>)> = vec![
            (Some("a"), obs("a", 10_000_000)),
            (Some("b"), b"{not json".to_vec()),
            (Some("b"), obs("a", 11_000_000)),
            (Some("b"), obs("b", 12_000_000)),
            (Some("a"), obs("a", 9_000_000)),
            (Some("a"), obs("a", 12_000_000)),
            (Some("b"), obs("b", 12_000_000)),
            (None, obs("a", 13_000_000)),
            (Some("a"), obs("a", -1)),
        ];
        let (mut one, mut two) = (
            Ingest::new(Duration::from_secs(10)),
            Ingest::new(Duration::from_secs(10)),
        );
        let (mut out_one, mut out_two) = (Vec::new(), Vec::new());
        // Decoded on another thread, as the server's callback does.
        let decoded = std::thread::scope(|scope| {
            scope
                .spawn(|| {
                    inputs
                        .iter()
                        .map(|(k, p)| Ingest::decode(*k, p))
                        .collect::<Vec<_>>()
                })
                .join()
        })
        .unwrap_or_default();
        assert_eq!(decoded.len(), inputs.len());
        for ((key, payload), d) in inputs.iter().zip(decoded) {
            one.message(*key, payload, t0, &mut out_one);
            two.decoded(*key, d, t0, &mut out_two);
        }
        assert_eq!(format!("{out_one:?}"), format!("{out_two:?}"));
        assert_eq!(format!("{:?}", one.counts()), format!("{:?}", two.counts()));
        assert_eq!(one.unknown_key().rejected(), 1);
        assert_eq!(two.unknown_key().rejected(), 1);
        // Bad JSON and a payload of another robot are found by the decoding; times
        // going backwards and duplicates by the ledger.
        let (a, b) = (&two.counts()["a"], &two.counts()["b"]);
        assert_eq!(a.by_reason()["time went backwards"], 2);
        assert_eq!((a.accepted(), a.rejected()), (2, 2));
        assert_eq!(b.by_reason()["decode error"], 1);
        assert_eq!(b.by_reason()["robot key does not match the payload"], 1);
        assert_eq!(b.by_reason()["duplicate time stamp"], 1);
        assert_eq!((b.accepted(), b.rejected()), (1, 3));
    }

    #[test]
    fn bad_messages_are_counted_per_robot_with_their_reason() {
        let t0 = Instant::now();
        let mut ing = Ingest::new(Duration::from_secs(10));
        let mut out = Vec::new();
        ing.message(Some("a"), b"{not json", t0, &mut out);
        ing.message(Some("a"), &obs("b", 1), t0, &mut out);
        ing.message(Some("a"), &obs("a", 10), t0, &mut out);
        ing.message(Some("a"), &obs("a", 5), t0, &mut out);
        ing.message(Some("a"), &obs("a", 10), t0, &mut out);
        ing.message(
            Some("a"),
            br#"{"robot":"a","t_ns":20,"pose":{"x":1e999,"y":0,"theta":0}}"#,
            t0,
            &mut out,
        );
        ing.message(None, &obs("a", 30), t0, &mut out);
        ing.dropped("a", 2, &mut out);
        let a = &ing.counts()["a"];
        assert_eq!(a.read(), 8);
        assert_eq!(a.accepted(), 1);
        assert_eq!(a.read(), a.accepted() + a.rejected());
        let reasons = a.by_reason();
        // JSON has no NaN or infinity: 1e999 does not decode.
        assert_eq!(reasons["decode error"], 2);
        assert_eq!(reasons["robot key does not match the payload"], 1);
        assert_eq!(reasons["time went backwards"], 1);
        assert_eq!(reasons["duplicate time stamp"], 1);
        assert_eq!(reasons["input queue full (robot sent too fast)"], 2);
        assert_eq!(a.rejected(), 7);
        assert_eq!(ing.unknown_key().rejected(), 1);
        let rejected = out
            .iter()
            .filter(|i| matches!(i, SourceItem::Rejected(_)))
            .count();
        assert_eq!(rejected, 8);
    }
}
