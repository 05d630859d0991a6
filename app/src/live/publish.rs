//! `jointplan publish`: play observations onto the network at their own pace, one
//! publisher and one liveliness token per robot, like `ros2 bag play`; robots may be
//! scripted to leave and come back.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use jointplan_schemas::decode::observation_to_json;
use jointplan_schemas::Observation;
use zenoh::qos::CongestionControl;
use zenoh::{Session, Wait};

use super::keys::{valid_chunk, FleetKeys};
use super::session::Endpoints;

/// A scripted change: `robot` leaves (or joins) at `at_s` event seconds after the
/// first observation.
#[derive(Clone, Debug, PartialEq)]
pub struct Scripted {
    /// Robot id.
    pub robot: String,
    /// Event seconds from the first observation.
    pub at_s: f64,
    /// Joins (true) or leaves.
    pub join: bool,
}

impl Scripted {
    /// Parses `ROBOT@SECONDS`.
    pub fn parse(text: &str, join: bool) -> anyhow::Result<Self> {
        let (robot, at) = text
            .rsplit_once('@')
            .ok_or_else(|| anyhow::anyhow!("`{text}`: expected ROBOT@SECONDS, e.g. r2@60"))?;
        let at_s: f64 = at
            .parse()
            .map_err(|_| anyhow::anyhow!("`{text}`: `{at}` is not a number of seconds"))?;
        if !valid_chunk(robot) || !at_s.is_finite() || at_s < 0.0 {
            anyhow::bail!("`{text}`: expected ROBOT@SECONDS with a robot id and seconds ≥ 0");
        }
        Ok(Self {
            robot: robot.to_string(),
            at_s,
            join,
        })
    }
}

/// How `publish` plays.
#[derive(Clone, Debug)]
pub struct PublishOptions {
    /// The fleet's name.
    pub fleet: String,
    /// Where to connect.
    pub endpoints: Endpoints,
    /// Event seconds per wall second; 0 plays as fast as possible.
    pub speed: f64,
    /// Scripted leaves and joins.
    pub script: Vec<Scripted>,
    /// How long to wait for `serve` to answer before giving up.
    pub wait_for_server: Duration,
    /// While no server subscribes (it crashed and is being restarted), a robot holds
    /// its next message up to this long before sending it anyway.
    pub hold: Duration,
    /// Let Zenoh batch the robots' messages of a tick (fewer writes; for a large fleet
    /// played from one machine) instead of sending each at once, as a robot with a
    /// session of its own would.
    pub batched: bool,
}

/// What `publish` sent.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct PublishReport {
    /// Observations sent, per robot.
    pub sent: BTreeMap<String, u64>,
    /// Observations not sent because their robot was away, per robot.
    pub away: BTreeMap<String, u64>,
    /// Per time stamp sent, ns, when its last observation was sent.
    pub sent_at: BTreeMap<i64, Instant>,
    /// Bytes of observations sent.
    pub bytes: u64,
    /// Messages held back because no server subscribed.
    pub held: u64,
}

/// Waits until a `serve` of `keys` answers its snapshot queryable.
pub fn wait_for_server(
    session: &Session,
    keys: &FleetKeys,
    within: Duration,
) -> anyhow::Result<()> {
    super::watch::snapshot(session, keys, within).map(|_| ())
}

/// Plays `observations` (any order; sent in time order, ties in the given order).
pub fn publish(
    mut observations: Vec<Observation>,
    options: &PublishOptions,
    stop: Arc<AtomicBool>,
) -> anyhow::Result<PublishReport> {
    let keys = FleetKeys::new(&options.fleet)?;
    observations.sort_by_key(|o| o.t_ns);
    let mut robots: Vec<String> = observations.iter().map(|o| o.robot.clone()).collect();
    robots.sort();
    robots.dedup();
    if let Some(bad) = robots.iter().find(|r| !valid_chunk(r)) {
        anyhow::bail!("robot id `{bad}` cannot be part of a Zenoh key");
    }
    let session = options.endpoints.open()?;
    wait_for_server(&session, &keys, options.wait_for_server)?;

    // Each publisher with whether a server subscribes now, kept by a matching
    // listener, so that a message does not wait for a query of that.
    let mut publishers = BTreeMap::new();
    for r in &robots {
        let p = session
            .declare_publisher(keys.observation(r))
            .congestion_control(CongestionControl::Block)
            // Each observation leaves at once, as from a robot of its own: batched,
            // the robots' messages of one tick wait for each other in this session
            // (measured: 3 ms more sparse latency at 100 robots, but less at 1000).
            .express(!options.batched)
            .wait()
            .map_err(|e| anyhow::anyhow!("cannot publish on {}: {e}", keys.observation(r)))?;
        let matched = Arc::new(AtomicBool::new(false));
        let m = Arc::clone(&matched);
        p.matching_listener()
            .callback(move |status| m.store(status.matching(), Ordering::Relaxed))
            .background()
            .wait()
            .map_err(|e| anyhow::anyhow!("cannot follow {}: {e}", keys.observation(r)))?;
        if p.matching_status().wait().is_ok_and(|s| s.matching()) {
            matched.store(true, Ordering::Relaxed);
        }
        publishers.insert(r.clone(), (p, matched));
    }
    let mut script = options.script.clone();
    script.sort_by(|a, b| a.at_s.total_cmp(&b.at_s));
    // A robot whose first scripted change is a join starts away.
    let mut tokens = BTreeMap::new();
    for r in &robots {
        let first = script.iter().find(|s| &s.robot == r);
        if first.is_none_or(|s| !s.join) {
            tokens.insert(r.clone(), declare_token(&session, &keys, r)?);
        }
    }
    // Let the server see the tokens before the data.
    std::thread::sleep(Duration::from_millis(200));

    let mut report = PublishReport::default();
    let t0 = observations.first().map_or(0, |o| o.t_ns);
    let wall0 = Instant::now();
    let mut next = 0usize;
    // The messages of one time stamp are encoded before it is due, so that they
    // leave together when it is.
    let mut bodies: std::collections::VecDeque<Vec<u8>> = Default::default();
    for (i, obs) in observations.iter().enumerate() {
        if bodies.is_empty() {
            bodies.extend(
                observations[i..]
                    .iter()
                    .take_while(|o| o.t_ns == obs.t_ns)
                    .map(observation_to_json),
            );
        }
        let body = bodies
            .pop_front()
            .unwrap_or_else(|| observation_to_json(obs));
        if stop.load(Ordering::Relaxed) {
            break;
        }
        let at_s = (obs.t_ns - t0) as f64 * 1e-9;
        while next < script.len() && script[next].at_s <= at_s {
            let s = &script[next];
            if s.join {
                if !tokens.contains_key(&s.robot) {
                    tokens.insert(s.robot.clone(), declare_token(&session, &keys, &s.robot)?);
                    // A robot's token is up before its first message: the server then
                    // holds the frontier for it instead of letting the others close
                    // the millisecond it is about to send in.
                    std::thread::sleep(Duration::from_millis(100));
                }
            } else if let Some(token) = tokens.remove(&s.robot) {
                // Its last messages leave before its token does (Zenoh may deliver
                // the token's end ahead of data still queued).
                std::thread::sleep(Duration::from_millis(100));
                let _ = token.undeclare().wait();
            }
            next += 1;
        }
        if options.speed > 0.0 {
            let due = Duration::from_secs_f64(at_s / options.speed);
            let elapsed = wall0.elapsed();
            if due > elapsed {
                std::thread::sleep(due - elapsed);
            }
        }
        if !tokens.contains_key(&obs.robot) {
            *report.away.entry(obs.robot.clone()).or_default() += 1;
            continue;
        }
        if let Some((p, matched)) = publishers.get(&obs.robot) {
            let since = Instant::now();
            let mut held = false;
            while since.elapsed() < options.hold
                && !matched.load(Ordering::Relaxed)
                && !stop.load(Ordering::Relaxed)
            {
                held = true;
                std::thread::sleep(Duration::from_millis(10));
            }
            report.held += u64::from(held);
            report.bytes += body.len() as u64;
            p.put(body).wait().map_err(|e| {
                anyhow::anyhow!("cannot send on {}: {e}", keys.observation(&obs.robot))
            })?;
            *report.sent.entry(obs.robot.clone()).or_default() += 1;
            report.sent_at.insert(obs.t_ns, Instant::now());
        }
    }
    // Let the last messages leave before the robots do.
    std::thread::sleep(Duration::from_millis(300));
    for (_, token) in tokens {
        let _ = token.undeclare().wait();
    }
    drop(publishers);
    std::thread::sleep(Duration::from_millis(100));
    let _ = session.close().wait();
    Ok(report)
}

fn declare_token(
    session: &Session,
    keys: &FleetKeys,
    robot: &str,
) -> anyhow::Result<zenoh::liveliness::LivelinessToken> {
    session
        .liveliness()
        .declare_token(keys.token(robot))
        .wait()
        .map_err(|e| anyhow::anyhow!("cannot declare the token {}: {e}", keys.token(robot)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scripted_changes_parse_robot_at_seconds() {
        let s = Scripted::parse("r2@60.5", false).unwrap();
        assert_eq!((s.robot.as_str(), s.at_s, s.join), ("r2", 60.5, false));
        assert!(Scripted::parse("r2", true).is_err());
        assert!(Scripted::parse("r2@soon", true).is_err());
        assert!(Scripted::parse("@3", true).is_err());
        assert!(Scripted::parse("r2@-1", true).is_err());
    }
}
