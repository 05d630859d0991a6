//! `jointplan watch`: a supervisor that joins at any moment. It subscribes to the
//! revisions, then takes the snapshot, then applies every revision numbered after
//! the snapshot, in order; from then on its plan is that of a supervisor present
//! from the start. A gap in the numbers (a revision lost on the way) that does not
//! close within a second makes it take a fresh snapshot.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::RecvTimeoutError;
use std::sync::Arc;
use std::time::{Duration, Instant};

use jointplan_schemas::{LivePlan, Revision};
use zenoh::{Session, Wait};

use super::keys::FleetKeys;
use super::messages::{PresenceEvent, ProgressMessage, RevisionMessage, SnapshotMessage};
use super::session::Endpoints;

/// How `watch` runs.
#[derive(Clone, Debug)]
pub struct WatchOptions {
    /// The fleet's name.
    pub fleet: String,
    /// Where to connect.
    pub endpoints: Endpoints,
    /// Stop once something came and then nothing for this long.
    pub until_idle: Option<Duration>,
    /// How long to wait for the first snapshot.
    pub wait_for_server: Duration,
}

/// What a watcher holds.
#[derive(Clone, Debug, PartialEq)]
pub struct WatchState {
    /// The plan.
    pub plan: LivePlan,
    /// The last revision applied.
    pub seq: u64,
    /// The output frontier last heard of, ns.
    pub frontier_ns: i64,
    /// The server said the run is over, and every revision up to its end is applied.
    pub complete: bool,
    /// The `seq` of the first snapshot taken.
    pub joined_at_seq: u64,
    /// Fresh snapshots taken because of a gap.
    pub resyncs: u64,
    /// Joins and leaves, as of the last snapshot.
    pub presence: Vec<PresenceEvent>,
}

enum Heard {
    Revision(RevisionMessage),
    Progress(ProgressMessage),
}

/// Asks `keys`' snapshot queryable until a `serve` answers, for up to `within`.
pub fn snapshot(
    session: &Session,
    keys: &FleetKeys,
    within: Duration,
) -> anyhow::Result<SnapshotMessage> {
    let started = Instant::now();
    let mut last_error = None;
    while started.elapsed() < within {
        if let Ok(replies) = session
            .get(keys.snapshot())
            .timeout(Duration::from_millis(500))
            .wait()
        {
            while let Ok(reply) = replies.recv() {
                match reply.result() {
                    Ok(sample) => match serde_json::from_slice(&sample.payload().to_bytes()) {
                        Ok(s) => return Ok(s),
                        Err(e) => last_error = Some(e.to_string()),
                    },
                    Err(e) => last_error = Some(format!("{e:?}")),
                }
            }
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    match last_error {
        Some(e) => anyhow::bail!("the snapshot of fleet {} did not decode: {e}", keys.fleet()),
        None => anyhow::bail!(
            "no `jointplan serve --fleet {}` answered within {:.0} s",
            keys.fleet(),
            within.as_secs_f64()
        ),
    }
}

/// Follows the plan until the run completes, `until_idle` passes, or `stop` is
/// set; calls `on_change` after every change.
pub fn watch(
    options: &WatchOptions,
    stop: Arc<AtomicBool>,
    mut on_change: impl FnMut(&WatchState),
) -> anyhow::Result<WatchState> {
    let keys = FleetKeys::new(&options.fleet)?;
    let session = options.endpoints.open()?;
    let (tx, rx) = std::sync::mpsc::channel();
    let rev_tx = tx.clone();
    let _revisions = session
        .declare_subscriber(keys.revisions())
        .callback(move |sample| {
            if let Ok(m) = serde_json::from_slice(&sample.payload().to_bytes()) {
                let _ = rev_tx.send(Heard::Revision(m));
            }
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("cannot subscribe to {}: {e}", keys.revisions()))?;
    let _progress = session
        .declare_subscriber(keys.progress())
        .callback(move |sample| {
            if let Ok(m) = serde_json::from_slice(&sample.payload().to_bytes()) {
                let _ = tx.send(Heard::Progress(m));
            }
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("cannot subscribe to {}: {e}", keys.progress()))?;

    let first = snapshot(&session, &keys, options.wait_for_server)?;
    let mut state = WatchState {
        plan: first.plan.into(),
        seq: first.seq,
        frontier_ns: first.frontier_ns,
        complete: first.complete,
        joined_at_seq: first.seq,
        resyncs: 0,
        presence: first.presence,
    };
    on_change(&state);
    if state.complete {
        let _ = session.close().wait();
        return Ok(state);
    }
    let mut waiting: BTreeMap<u64, RevisionMessage> = BTreeMap::new();
    let mut gap_since: Option<Instant> = None;
    let mut end_seq: Option<u64> = None;
    let mut last_heard = Instant::now();
    loop {
        if stop.load(Ordering::Relaxed) {
            break;
        }
        match rx.recv_timeout(Duration::from_millis(50)) {
            Ok(Heard::Revision(m)) => {
                last_heard = Instant::now();
                if m.seq > state.seq {
                    waiting.insert(m.seq, m);
                }
            }
            Ok(Heard::Progress(p)) => {
                last_heard = Instant::now();
                state.frontier_ns = state.frontier_ns.max(p.frontier_ns);
                if p.complete {
                    end_seq = Some(p.seq);
                }
            }
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => break,
        }
        let mut changed = false;
        while let Some(m) = waiting.remove(&(state.seq + 1)) {
            state.plan.apply(&Revision {
                t_ns: m.t_ns,
                wall_ns: 0,
                retracted: m.retracted,
                added: m.added,
            });
            state.seq = m.seq;
            changed = true;
        }
        waiting.retain(|&seq, _| seq > state.seq);
        if waiting.is_empty() {
            gap_since = None;
        } else if gap_since.get_or_insert_with(Instant::now).elapsed() > Duration::from_secs(1) {
            let fresh = snapshot(&session, &keys, options.wait_for_server)?;
            if fresh.seq > state.seq {
                state.plan = fresh.plan.into();
                state.seq = fresh.seq;
                state.presence = fresh.presence;
                state.resyncs += 1;
                changed = true;
            }
            gap_since = None;
        }
        if end_seq.is_some_and(|e| state.seq >= e) {
            state.complete = true;
            on_change(&state);
            break;
        }
        if changed {
            on_change(&state);
        }
        if options
            .until_idle
            .is_some_and(|q| last_heard.elapsed() >= q)
        {
            break;
        }
    }
    let _ = session.close().wait();
    Ok(state)
}
