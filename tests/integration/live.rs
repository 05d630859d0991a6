//! The live service over real Zenoh sessions on loopback: `serve`, `publish` and
//! `watch` as the library runs them for the command-line tool. A fleet played live
//! ends with the plan of a replay of the same observations; supervisors joining at
//! random moments end with the server's plan; robots leave and come back; bad input
//! is counted and never stops the server; a log resumed after the server stops
//! rebuilds the same plan.

use std::net::TcpListener;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::thread;
use std::time::Duration;

use jointplan_app::live::messages::Presence;
use jointplan_app::live::publish::{publish, PublishOptions, Scripted};
use jointplan_app::live::serve::{serve, ServeOptions, ServeOutput};
use jointplan_app::live::session::Endpoints;
use jointplan_app::live::watch::{watch, WatchOptions, WatchState};
use jointplan_dataflows::Config;
use jointplan_datasets::sim::{simulate, SimConfig, Simulation};
use jointplan_schemas::decode::observation_to_json;
use jointplan_schemas::{Observation, Plan};
use jointplan_tests::run_with;
use zenoh::Wait;

/// A loopback endpoint on a port the OS just handed out.
fn endpoint() -> String {
    let port = TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("a free port")
        .port();
    format!("tcp/127.0.0.1:{port}")
}

/// Simulated observations only: the truth stays with the test.
fn trial(trial: u8, seed: u64) -> (Vec<Observation>, Config) {
    let Simulation {
        observations, task, ..
    } = simulate(&SimConfig {
        trial: Some(trial),
        seed,
        ..SimConfig::default()
    })
    .expect("simulation");
    let config = Config {
        task: Some(task),
        ..Config::default()
    };
    (observations, config)
}

fn start_server(
    fleet: &str,
    at: &str,
    config: &Config,
    tweak: impl FnOnce(&mut ServeOptions),
) -> thread::JoinHandle<ServeOutput> {
    let mut options = ServeOptions::new(fleet, Endpoints::listen(at), config.clone());
    options.until_idle = Some(Duration::from_millis(1500));
    tweak(&mut options);
    thread::spawn(move || serve(options, Arc::new(AtomicBool::new(false))).expect("serve runs"))
}

fn start_watcher(fleet: &str, at: &str, after: Duration) -> thread::JoinHandle<WatchState> {
    let options = WatchOptions {
        fleet: fleet.to_string(),
        endpoints: Endpoints::connect(at),
        until_idle: Some(Duration::from_secs(20)),
        wait_for_server: Duration::from_secs(30),
    };
    thread::spawn(move || {
        thread::sleep(after);
        watch(&options, Arc::new(AtomicBool::new(false)), |_| {}).expect("watch runs")
    })
}

fn publish_options(fleet: &str, at: &str, speed: f64, script: Vec<Scripted>) -> PublishOptions {
    PublishOptions {
        fleet: fleet.to_string(),
        endpoints: Endpoints::connect(at),
        speed,
        script,
        wait_for_server: Duration::from_secs(30),
        hold: Duration::from_secs(30),
        batched: false,
    }
}

fn assert_counts_reconcile(out: &ServeOutput) {
    let c = &out.run.counts;
    assert_eq!(c.read(), c.accepted() + c.rejected(), "{c}");
    let per_robot_read: u64 = out.per_robot.iter().map(|(_, c)| c.read()).sum();
    assert_eq!(
        per_robot_read + out.unknown_key.read(),
        c.read(),
        "per robot vs run"
    );
    let per_robot_accepted: u64 = out.per_robot.iter().map(|(_, c)| c.accepted()).sum();
    assert_eq!(
        per_robot_accepted,
        c.accepted(),
        "accepted per robot vs run"
    );
}

fn same_plan(a: &Plan, b: &Plan, what: &str) {
    assert_eq!(a.steps.len(), b.steps.len(), "{what}: step counts");
    assert_eq!(a, b, "{what}");
}

#[test]
fn a_fleet_played_live_ends_with_the_plan_of_replay_and_every_late_supervisor_agrees() {
    let (observations, config) = trial(1, 3);
    let replayed = run_with(&observations, &config, 1).plan;
    let at = endpoint();
    let dir = tempfile::tempdir().expect("a temporary folder");
    let written = dir.path().join("out").join("revisions.ndjson");
    let path = written.clone();
    let server = start_server("live-same", &at, &config, move |o| {
        o.revisions_file = Some(path)
    });
    // Event time is about 50 s; at 20× the fleet plays for about 2.5 s. Supervisors
    // join at 20 moments spread over it (a fixed pseudo-random draw), one from the start.
    let speed = 20.0;
    let span_s = (observations.last().unwrap().t_ns - observations[0].t_ns) as f64 * 1e-9;
    let mut x: u64 = 0x9e37_79b9_7f4a_7c15;
    let mut moments = vec![Duration::ZERO];
    for _ in 0..19 {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        let frac = (x % 1000) as f64 / 1000.0;
        moments.push(Duration::from_secs_f64(0.3 + frac * 0.85 * span_s / speed));
    }
    let watchers: Vec<_> = moments
        .iter()
        .map(|&m| start_watcher("live-same", &at, m))
        .collect();
    let report = publish(
        observations.clone(),
        &publish_options("live-same", &at, speed, Vec::new()),
        Arc::new(AtomicBool::new(false)),
    )
    .expect("publish runs");
    assert_eq!(
        report.sent.values().sum::<u64>(),
        observations.len() as u64,
        "every observation sent"
    );
    let out = server.join().expect("server thread");
    assert_counts_reconcile(&out);
    assert_eq!(
        out.run.counts.accepted(),
        observations.len() as u64,
        "{}",
        out.run.counts
    );
    same_plan(
        &out.run.plan,
        &replayed,
        "live plan vs replay of the same observations",
    );
    same_plan(
        &out.served,
        &out.run.plan,
        "served snapshot vs the run's plan",
    );
    // The revisions are not kept by the run; the file written as they were published
    // holds every one, in order: applied to an empty plan they give the plan.
    assert!(
        out.run.revisions.is_empty(),
        "a live run keeps no revisions"
    );
    assert_eq!(out.published, out.run.revision_count);
    assert_eq!(out.revisions_error, None);
    // The server timed how long the plan took to pass the input's frontier: once per
    // move of it at most, and never longer than the run.
    let c = &out.run.catch_up;
    assert!(c.len() > 10, "catch-up timed {} times", c.len());
    assert!(c.len() <= out.run.counts.accepted() + out.presence.len() as u64);
    let (p50, max) = (c.quantile_ms(0.5).unwrap(), c.quantile_ms(1.0).unwrap());
    assert!(p50 <= max && max <= out.run.wall.as_secs_f64() * 1e3);
    let text = std::fs::read_to_string(&written).expect("revisions.ndjson written");
    let mut from_file = Plan::empty();
    let mut lines = 0;
    for line in text.lines() {
        let r: jointplan_schemas::Revision = serde_json::from_str(line).expect("a revision");
        from_file.apply(&r);
        lines += 1;
    }
    assert_eq!(lines, out.published, "one line per published revision");
    same_plan(
        &from_file,
        &out.run.plan,
        "revisions.ndjson applied in order",
    );
    let mut late = 0;
    for (w, m) in watchers.into_iter().zip(&moments) {
        let state = w.join().expect("watcher thread");
        assert!(
            state.complete,
            "the watcher joining after {m:?} saw the run complete"
        );
        assert_eq!(state.seq, out.published, "joined after {m:?}");
        same_plan(
            &state.plan,
            &out.run.plan,
            &format!("watcher joining after {m:?}"),
        );
        if state.joined_at_seq > 0 {
            late += 1;
        }
    }
    assert!(
        late >= 10,
        "only {late} watchers joined after revisions had been published"
    );
}

/// Served by two timely processes over loopback TCP (`-n 2 -h hosts`, each on a
/// thread of this test): process 0 serves, process 1 is a peer that runs its workers'
/// share of the pipeline and holds no network and no output. The served plan is
/// replay's; the peer's output is empty.
#[test]
fn a_fleet_served_by_two_processes_ends_with_the_plan_of_replay() {
    let (observations, config) = trial(3, 2);
    let replayed = run_with(&observations, &config, 1).plan;
    let at = endpoint();
    let dir = tempfile::tempdir().expect("a temporary folder");
    let hosts = dir.path().join("hosts");
    let peers: Vec<String> = (0..2)
        .map(|_| {
            let l = TcpListener::bind("127.0.0.1:0").expect("a free port");
            l.local_addr().expect("an address").to_string()
        })
        .collect();
    std::fs::write(&hosts, peers.join("\n") + "\n").expect("writes the hostfile");
    let cluster = |process: usize| -> Vec<String> {
        [
            "-n",
            "2",
            "-p",
            &process.to_string(),
            "-h",
            &hosts.display().to_string(),
        ]
        .iter()
        .map(|s| s.to_string())
        .collect()
    };
    let server = start_server("two-processes", &at, &config, {
        let args = cluster(0);
        move |o| o.timely_args = args
    });
    let mut peer_options =
        ServeOptions::new("two-processes", Endpoints::listen(&at), config.clone());
    peer_options.timely_args = cluster(1);
    let peer = thread::spawn(move || {
        serve(peer_options, Arc::new(AtomicBool::new(false))).expect("the peer runs")
    });
    let report = publish(
        observations.clone(),
        &publish_options("two-processes", &at, 20.0, Vec::new()),
        Arc::new(AtomicBool::new(false)),
    )
    .expect("publish runs");
    assert_eq!(report.sent.values().sum::<u64>(), observations.len() as u64);
    let out = server.join().expect("server thread");
    let peer = peer.join().expect("peer thread");
    assert_counts_reconcile(&out);
    assert_eq!(out.run.counts.accepted(), observations.len() as u64);
    assert!(out.run.primary, "process 0 holds the output");
    same_plan(&out.run.plan, &replayed, "two served processes vs replay");
    same_plan(&out.served, &out.run.plan, "served plan vs the run's plan");
    assert!(!peer.run.primary, "the peer holds no output");
    assert!(peer.run.plan.steps.is_empty() && peer.published == 0);
    assert_eq!(peer.run.counts.read(), 0, "the peer reads nothing itself");
}

#[test]
fn robots_leave_and_come_back_and_the_plan_is_that_of_what_they_sent() {
    let (observations, config) = trial(2, 4);
    let at = endpoint();
    let server = start_server("live-presence", &at, &config, |_| {});
    let script = vec![
        Scripted::parse("r2@20", false).unwrap(),
        Scripted::parse("r2@32", true).unwrap(),
    ];
    let report = publish(
        observations.clone(),
        &publish_options("live-presence", &at, 20.0, script),
        Arc::new(AtomicBool::new(false)),
    )
    .expect("publish runs");
    let out = server.join().expect("server thread");
    assert_counts_reconcile(&out);
    // What r2 sent: everything but the 12 s it was away.
    let t0 = observations[0].t_ns;
    let away = |o: &Observation| {
        let s = (o.t_ns - t0) as f64 * 1e-9;
        o.robot == "r2" && (20.0..32.0).contains(&s)
    };
    let sent: Vec<Observation> = observations.iter().filter(|o| !away(o)).cloned().collect();
    assert_eq!(report.away["r2"], (observations.len() - sent.len()) as u64);
    assert_eq!(
        out.run.counts.accepted(),
        sent.len() as u64,
        "{}",
        out.run.counts
    );
    same_plan(
        &out.run.plan,
        &run_with(&sent, &config, 1).plan,
        "live vs replay of what was sent",
    );
    // No step of r2 spans the time it was away: the one before ends at its last
    // observation before leaving.
    let last_before = sent
        .iter()
        .filter(|o| o.robot == "r2" && o.t_ns < t0 + 20_000_000_000)
        .map(|o| o.t_ns)
        .max()
        .expect("r2 sent before leaving");
    let first_after = sent
        .iter()
        .filter(|o| o.robot == "r2" && o.t_ns >= t0 + 32_000_000_000)
        .map(|o| o.t_ns)
        .min()
        .expect("r2 sent after coming back");
    let r2_steps: Vec<_> = out
        .run
        .plan
        .steps
        .iter()
        .filter(|s| s.robot == "r2")
        .collect();
    assert!(
        r2_steps
            .iter()
            .all(|s| s.end_ns <= last_before || s.start_ns >= first_after),
        "a step of r2 spans its absence: {r2_steps:?}"
    );
    assert!(
        r2_steps.iter().any(|s| s.end_ns == last_before),
        "{r2_steps:?}"
    );
    let r2: Vec<(Presence, Option<String>)> = out
        .presence
        .iter()
        .filter(|p| p.robot == "r2")
        .map(|p| (p.event, p.cause.clone()))
        .collect();
    assert_eq!(
        &r2[..3],
        &[
            (Presence::Join, None),
            (Presence::Leave, Some("token".into())),
            (Presence::Join, None)
        ],
        "{:?}",
        out.presence
    );
}

#[test]
fn bad_input_over_the_network_is_counted_and_never_stops_the_server() {
    let (observations, config) = trial(1, 5);
    let at = endpoint();
    let server = start_server("live-bad", &at, &config, |o| o.queue_per_robot = 50);
    let session = Endpoints::connect(&at).open().expect("a client session");
    let keys = jointplan_app::live::keys::FleetKeys::new("live-bad").unwrap();
    jointplan_app::live::publish::wait_for_server(&session, &keys, Duration::from_secs(30))
        .expect("the server answers");
    // A well-behaved robot sends a message every 2 ms, never near its queue's bound.
    let put_slowly = |key: String, body: Vec<u8>| {
        thread::sleep(Duration::from_millis(2));
        session
            .put(key, body)
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .wait()
            .expect("put")
    };
    let put = |key: String, body: Vec<u8>| {
        session
            .put(key, body)
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .wait()
            .expect("put")
    };
    let r1 = &keys.observation("r1");
    let mut sent = 0u64;
    let good: Vec<&Observation> = observations.iter().filter(|o| o.robot == "r1").collect();
    put_slowly(r1.clone(), observation_to_json(good[1]));
    put_slowly(r1.clone(), b"{\"robot\": \"r1\", \"t_ns\": ".to_vec()); // bad JSON
    put_slowly(r1.clone(), observation_to_json(good[0])); // time went backwards
    put_slowly(r1.clone(), observation_to_json(good[1])); // the same time again
    put_slowly(
        r1.clone(),
        observation_to_json(&Observation::new("r9", good[2].t_ns)),
    ); // another robot
    put_slowly(
        "jointplan/live-bad/robots/a/b/observation".into(),
        observation_to_json(good[2]),
    );
    sent += 5;
    // A flood from one robot, as fast as the network takes it, into a queue of 50.
    let flood = keys.observation("flood");
    let base = good[0].t_ns;
    for i in 0..5000i64 {
        put(
            flood.clone(),
            observation_to_json(&Observation::new("flood", base + i * 1000)),
        );
    }
    // And the server still takes good records.
    for o in &good[2..20] {
        put_slowly(r1.clone(), observation_to_json(o));
    }
    sent += 18;
    drop(session);
    let out = server.join().expect("the server ran to the end");
    assert_counts_reconcile(&out);
    let per: std::collections::BTreeMap<_, _> = out.per_robot.iter().cloned().collect();
    let r1 = &per["r1"];
    assert_eq!(r1.read(), sent, "{r1}");
    assert_eq!(r1.accepted(), 19, "{r1}");
    let reasons = r1.by_reason();
    assert_eq!(reasons["decode error"], 1, "{r1}");
    assert_eq!(reasons["time went backwards"], 1, "{r1}");
    assert_eq!(reasons["duplicate time stamp"], 1, "{r1}");
    assert_eq!(reasons["robot key does not match the payload"], 1, "{r1}");
    // The key with two chunks after `robots/` is not one of the fleet's observation keys
    // and never reaches the server; everything the flood sent is either taken or counted.
    let flood = &per["flood"];
    assert_eq!(flood.read(), 5000, "{flood}");
    assert_eq!(flood.read(), flood.accepted() + flood.rejected());
    eprintln!("flood into a queue of 50: {flood}");
}

#[test]
fn a_served_run_resumed_from_its_input_log_rebuilds_the_plan_and_replays_to_it() {
    let (observations, config) = trial(3, 6);
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("input.mcap");
    // First part: the server logs the first half of the run, then stops (its session
    // ends as a crash would end it: the robots' tokens are still up).
    // Split between two ticks: the first server sees whole ticks only.
    let mut half = observations.len() / 2;
    while observations[half - 1].t_ns == observations[half].t_ns {
        half += 1;
    }
    let at = endpoint();
    let stop = Arc::new(AtomicBool::new(false));
    let first = {
        let mut options = ServeOptions::new("live-log", Endpoints::listen(&at), config.clone());
        options.log = Some(log.clone());
        let stop = Arc::clone(&stop);
        thread::spawn(move || serve(options, stop).expect("serve runs"))
    };
    publish(
        observations[..half].to_vec(),
        &publish_options("live-log", &at, 0.0, Vec::new()),
        Arc::new(AtomicBool::new(false)),
    )
    .expect("publish runs");
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    first.join().expect("first server");
    // Second part: resume from the log, log on into it, and take the rest.
    let at = endpoint();
    let server = start_server("live-log", &at, &config, |o| {
        o.resume = Some(log.clone());
        o.log = Some(log.clone());
    });
    publish(
        observations[half..].to_vec(),
        &publish_options("live-log", &at, 0.0, Vec::new()),
        Arc::new(AtomicBool::new(false)),
    )
    .expect("publish runs");
    let out = server.join().expect("resumed server");
    assert!(
        out.resumed as usize >= half,
        "resumed {} entries",
        out.resumed
    );
    assert_counts_reconcile(&out);
    assert_eq!(
        out.run.counts.accepted(),
        observations.len() as u64,
        "{}",
        out.run.counts
    );
    let whole = run_with(&observations, &config, 1).plan;
    same_plan(&out.run.plan, &whole, "resumed run vs uninterrupted replay");
    // The log itself replays to the same plan, read like any observation file.
    let (logged, _, counts) =
        jointplan_app::source::load_observations(&log, &Default::default()).expect("the log reads");
    assert_eq!(counts.accepted(), observations.len() as u64, "{counts}");
    same_plan(
        &run_with(&logged, &config, 1).plan,
        &whole,
        "replay of the log",
    );
}
