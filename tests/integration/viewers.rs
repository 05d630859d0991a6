//! The live viewers over real sockets on loopback: the plan page's HTTP endpoints and
//! server-sent events, read by a client written here from the protocol; Foxglove's
//! WebSocket protocol, spoken by `tungstenite` (a WebSocket client jointplan did not
//! write); the token; clients that stop reading.
//!
//! The revisions come from real pipeline runs over simulated trials (observations
//! only: the truth stays with the simulator).

use std::collections::BTreeSet;
use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};

use jointplan_app::viewers::{ViewerOptions, ViewerSink, Viewers};
use jointplan_dataflows::run::{run, RunOptions, RunOutput, SourceItem};
use jointplan_dataflows::Config;
use jointplan_datasets::sim::{simulate, SimConfig, Simulation};
use jointplan_schemas::live::RevisionMessage;
use jointplan_schemas::{Plan, PlanStep, Revision};
use serde_json::Value;

fn loopback() -> SocketAddr {
    SocketAddr::from(([127, 0, 0, 1], 0))
}

fn trial(n: u8, seed: u64) -> (Vec<jointplan_schemas::Observation>, Config) {
    let Simulation {
        observations, task, ..
    } = simulate(&SimConfig::trial(n, seed)).expect("simulation");
    let config = Config {
        task: Some(task),
        ..Config::default()
    };
    (observations, config)
}

fn start(http: bool, foxglove: bool, token: Option<&str>, queue_bytes: usize) -> Arc<Viewers> {
    let options = ViewerOptions {
        http: http.then(loopback),
        foxglove: foxglove.then(loopback),
        token: token.map(str::to_string),
        queue_bytes,
    };
    Arc::new(Viewers::start(&options, None).expect("viewers start"))
}

/// A pipeline run whose revisions and progress go to `viewers` as they happen.
fn watched_run(
    observations: &[jointplan_schemas::Observation],
    config: &Config,
    viewers: &Arc<Viewers>,
) -> RunOutput {
    let source: Vec<SourceItem> = observations
        .iter()
        .cloned()
        .map(SourceItem::Observation)
        .collect();
    run(
        source.into_iter(),
        RunOptions {
            config: config.clone(),
            watch: Some(Arc::new(ViewerSink::new(Arc::clone(viewers)))),
            ..RunOptions::default()
        },
    )
    .expect("pipeline runs")
}

/// One HTTP GET; returns status and body.
fn get(addr: SocketAddr, target: &str, headers: &str) -> (u16, String) {
    let mut s = TcpStream::connect(addr).expect("connects");
    write!(s, "GET {target} HTTP/1.1\r\nHost: x\r\n{headers}\r\n").expect("writes");
    let mut text = String::new();
    s.read_to_string(&mut text).expect("reads");
    let status = text
        .split(' ')
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0);
    let body = text
        .split_once("\r\n\r\n")
        .map_or("", |(_, b)| b)
        .to_string();
    (status, body)
}

/// One server-sent event.
#[derive(Debug, Default, Clone)]
struct Event {
    id: Option<u64>,
    event: String,
    data: String,
}

/// A reader of `/events`, from the protocol's text format.
struct Sse {
    reader: BufReader<TcpStream>,
}

impl Sse {
    fn open(addr: SocketAddr, headers: &str) -> Self {
        let mut s = TcpStream::connect(addr).expect("connects");
        s.set_read_timeout(Some(Duration::from_secs(30)))
            .expect("timeout");
        write!(s, "GET /events HTTP/1.1\r\nHost: x\r\n{headers}\r\n").expect("writes");
        let mut reader = BufReader::new(s);
        let mut line = String::new();
        reader.read_line(&mut line).expect("status line");
        assert!(line.starts_with("HTTP/1.1 200"), "{line}");
        loop {
            line.clear();
            reader.read_line(&mut line).expect("header");
            if line == "\r\n" {
                break;
            }
        }
        Self { reader }
    }

    fn next(&mut self) -> Option<Event> {
        let mut e = Event::default();
        let mut line = String::new();
        loop {
            line.clear();
            if self.reader.read_line(&mut line).ok()? == 0 {
                return None;
            }
            let l = line.trim_end_matches('\n');
            if l.is_empty() {
                if !e.event.is_empty() {
                    return Some(e);
                }
                continue;
            }
            if let Some(v) = l.strip_prefix("id: ") {
                e.id = v.parse().ok();
            } else if let Some(v) = l.strip_prefix("event: ") {
                e.event = v.to_string();
            } else if let Some(v) = l.strip_prefix("data: ") {
                e.data = v.to_string();
            }
        }
    }
}

/// What a page does: the snapshot, then each revision in `seq` order.
fn follow(sse: &mut Sse) -> (u64, Plan) {
    let first = sse.next().expect("a first event");
    assert_eq!(first.event, "snapshot", "the first event is the snapshot");
    let snap: Value = serde_json::from_str(&first.data).expect("snapshot JSON");
    let mut plan: Plan = serde_json::from_value(snap["plan"].clone()).expect("a plan");
    let mut seq = snap["seq"].as_u64().expect("seq");
    assert_eq!(first.id, Some(seq));
    while let Some(e) = sse.next() {
        match e.event.as_str() {
            "revision" => {
                let r: RevisionMessage = serde_json::from_str(&e.data).expect("revision JSON");
                assert_eq!(r.seq, seq + 1, "revisions come in seq order without gaps");
                assert_eq!(e.id, Some(r.seq));
                seq = r.seq;
                plan.apply(&Revision {
                    t_ns: r.t_ns,
                    wall_ns: 0,
                    retracted: r.retracted,
                    added: r.added,
                });
            }
            "progress" => {
                let p: Value = serde_json::from_str(&e.data).expect("progress JSON");
                if p["complete"] == Value::Bool(true) {
                    break;
                }
            }
            _ => {}
        }
    }
    (seq, plan)
}

fn steps(plan: &Plan) -> Vec<PlanStep> {
    let mut s = plan.steps.clone();
    s.sort_by(|a, b| (a.robot.as_str(), a.start_ns).cmp(&(b.robot.as_str(), b.start_ns)));
    s
}

#[test]
fn a_page_from_the_start_and_one_opened_late_end_with_the_runs_plan() {
    let (obs, config) = trial(1, 21);
    let viewers = start(true, false, None, 4 << 20);
    let addr = viewers.http_addr().expect("http");
    let mut early = Sse::open(addr, "");
    let reader = std::thread::spawn(move || follow(&mut early));
    let out = watched_run(&obs, &config, &viewers);
    let (seq, plan) = reader.join().expect("reader");
    assert_eq!(seq as usize, out.revisions.len());
    assert_eq!(steps(&plan), steps(&out.plan));
    // A page opened after the run: the snapshot is the whole plan.
    let mut late = Sse::open(addr, "");
    let (late_seq, late_plan) = follow(&mut late);
    assert_eq!(late_seq, seq);
    assert_eq!(steps(&late_plan), steps(&out.plan));
    // /plan.json is the same snapshot, with its seq.
    let (status, body) = get(addr, "/plan.json", "");
    assert_eq!(status, 200);
    let snap: Value = serde_json::from_str(&body).expect("JSON");
    assert_eq!(snap["seq"].as_u64(), Some(seq));
    assert_eq!(snap["complete"], Value::Bool(true));
    let json_plan: Plan = serde_json::from_value(snap["plan"].clone()).expect("plan");
    assert_eq!(steps(&json_plan), steps(&out.plan));
    assert!(!out.plan.coalitions.is_empty(), "trial 1 has a joint push");
    assert_eq!(json_plan.coalitions, out.plan.coalitions);
    // The page itself: no remote resources.
    let (status, page) = get(addr, "/", "");
    assert_eq!(status, 200);
    assert!(page.contains("EventSource"));
    assert!(!page.contains("http://") && !page.contains("https://"));
    assert_eq!(get(addr, "/nothing", "").0, 404);
}

fn revision(i: i64) -> Revision {
    let step = PlanStep {
        robot: format!("r{}", i % 7),
        start_ns: i * 1_000_000_000,
        end_ns: (i + 1) * 1_000_000_000,
        action: jointplan_schemas::Hypothesis::Search,
        cluster: 0,
        joint_with: Vec::new(),
        confidence: Default::default(),
        joint: Vec::new(),
    };
    Revision {
        t_ns: i * 1_000_000_000,
        wall_ns: 0,
        retracted: Vec::new(),
        added: vec![step],
    }
}

#[test]
fn a_reconnecting_page_gets_what_it_missed_or_a_fresh_snapshot() {
    let viewers = start(true, false, None, 4 << 20);
    let addr = viewers.http_addr().expect("http");
    for i in 1..=3 {
        viewers.revision(i as u64, &revision(i));
    }
    let mut first = Sse::open(addr, "");
    assert_eq!(first.next().expect("snapshot").id, Some(3));
    drop(first);
    for i in 4..=6 {
        viewers.revision(i as u64, &revision(i));
    }
    let mut again = Sse::open(addr, "Last-Event-ID: 3\r\n");
    let e = again.next().expect("an event");
    assert_eq!((e.event.as_str(), e.id), ("revision", Some(4)));
    // An id this run never had: a fresh snapshot.
    let mut other = Sse::open(addr, "Last-Event-ID: 999\r\n");
    let e = other.next().expect("an event");
    assert_eq!((e.event.as_str(), e.id), ("snapshot", Some(6)));
    let stats = &viewers.hub.stats;
    assert_eq!(stats.resumed.load(Ordering::Relaxed), 1);
    assert_eq!(stats.resynced.load(Ordering::Relaxed), 1);
}

/// Sends a WebSocket upgrade request by hand; returns the status code.
fn upgrade_status(addr: SocketAddr, target: &str) -> u16 {
    let mut s = TcpStream::connect(addr).expect("connects");
    write!(
        s,
        "GET {target} HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n\
         Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\
         Sec-WebSocket-Protocol: foxglove.sdk.v1\r\n\r\n"
    )
    .expect("writes");
    let mut line = String::new();
    BufReader::new(s).read_line(&mut line).expect("status");
    line.split(' ')
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0)
}

#[test]
fn without_the_token_every_listener_answers_401_and_counts_it() {
    let viewers = start(true, true, Some("tok-12345"), 4 << 20);
    let http = viewers.http_addr().expect("http");
    let ws = viewers.foxglove_addr().expect("foxglove");
    assert_eq!(get(http, "/plan.json", "").0, 401);
    assert_eq!(get(http, "/plan.json?token=wrong-1234", "").0, 401);
    assert_eq!(get(http, "/plan.json?token=tok-12345", "").0, 200);
    assert_eq!(
        get(http, "/plan.json", "Authorization: Bearer tok-12345\r\n").0,
        200
    );
    assert_eq!(get(http, "/events", "").0, 401);
    assert_eq!(upgrade_status(ws, "/"), 401);
    assert_eq!(upgrade_status(ws, "/?token=tok-12345"), 101);
    assert_eq!(viewers.unauthorized(), 4);
    // An address other than loopback is refused without a token.
    let open = ViewerOptions {
        http: Some("0.0.0.0:0".parse().expect("addr")),
        ..ViewerOptions::default()
    };
    let err = Viewers::start(&open, None).expect_err("refused");
    assert!(err.to_string().contains("--token"), "{err}");
}

type Ws = tungstenite::WebSocket<TcpStream>;

/// A Foxglove client: connects with the protocol's subprotocol and reads the
/// advertised channels.
fn foxglove_client(addr: SocketAddr) -> (Ws, Vec<Value>) {
    use tungstenite::client::IntoClientRequest;
    let mut request = format!("ws://{addr}/")
        .into_client_request()
        .expect("request");
    request.headers_mut().insert(
        "Sec-WebSocket-Protocol",
        "foxglove.sdk.v1".parse().expect("header"),
    );
    let stream = TcpStream::connect(addr).expect("connects");
    stream
        .set_read_timeout(Some(Duration::from_secs(10)))
        .expect("timeout");
    let (mut ws, _) = tungstenite::client(request, stream).expect("handshake");
    let mut channels = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(10);
    while channels.len() < 4 && Instant::now() < deadline {
        if let Ok(tungstenite::Message::Text(t)) = ws.read() {
            let v: Value = serde_json::from_str(&t).expect("JSON");
            if v["op"] == "advertise" {
                channels.extend(v["channels"].as_array().cloned().unwrap_or_default());
            }
        }
    }
    (ws, channels)
}

fn subscribe(ws: &mut Ws, channels: &[Value], topic: &str, id: u32) {
    let channel = channels
        .iter()
        .find(|c| c["topic"] == topic)
        .unwrap_or_else(|| panic!("{topic} is advertised"));
    let msg = serde_json::json!({"op": "subscribe", "subscriptions": [{"id": id, "channelId": channel["id"]}]});
    ws.send(tungstenite::Message::Text(msg.to_string().into()))
        .expect("subscribes");
}

/// The JSON payload of a message-data frame (opcode 1, subscription id, log time).
fn message_data(msg: &tungstenite::Message) -> Option<(u32, u64, Value)> {
    let tungstenite::Message::Binary(b) = msg else {
        return None;
    };
    if b.len() < 13 || b[0] != 1 {
        return None;
    }
    let sub = u32::from_le_bytes(b[1..5].try_into().ok()?);
    let t = u64::from_le_bytes(b[5..13].try_into().ok()?);
    Some((sub, t, serde_json::from_slice(&b[13..]).ok()?))
}

fn step_key(v: &Value) -> String {
    let mut v = v.clone();
    if let Some(o) = v.as_object_mut() {
        o.remove("seq");
        o.remove("retracted");
    }
    v.to_string()
}

#[test]
fn a_foxglove_client_subscribing_late_gets_the_current_steps_then_new_ones() {
    let (obs, config) = trial(2, 5);
    let batch = jointplan_tests::run_with(&obs, &config, 1);
    let viewers = start(false, true, None, 4 << 20);
    let addr = viewers.foxglove_addr().expect("foxglove");
    let half = batch.revisions.len() / 2;
    for (i, r) in batch.revisions[..half].iter().enumerate() {
        viewers.revision(i as u64 + 1, r);
    }
    let mut plan_at_half = Plan::empty();
    for r in &batch.revisions[..half] {
        plan_at_half.apply(r);
    }
    let (mut ws, channels) = foxglove_client(addr);
    for topic in [
        "/jointplan/plan_step",
        "/jointplan/plan",
        "/jointplan/scene",
        "/jointplan/task",
    ] {
        assert!(
            channels.iter().any(|c| c["topic"] == topic),
            "{topic} advertised"
        );
    }
    subscribe(&mut ws, &channels, "/jointplan/plan_step", 7);
    // First the steps of the plan so far, each as in plan.json.
    let mut held: BTreeSet<String> = BTreeSet::new();
    while held.len() < plan_at_half.steps.len() {
        let msg = ws.read().expect("a message");
        if let Some((sub, _, v)) = message_data(&msg) {
            assert_eq!(sub, 7);
            assert_eq!(
                v["retracted"],
                Value::Bool(false),
                "catch-up steps are current"
            );
            held.insert(step_key(&v));
        }
    }
    let expected: BTreeSet<String> = plan_at_half
        .steps
        .iter()
        .map(|s| step_key(&serde_json::to_value(s).expect("JSON")))
        .collect();
    assert_eq!(held, expected);
    // Then every later revision's steps, added and retracted.
    for (i, r) in batch.revisions[half..].iter().enumerate() {
        viewers.revision((half + i) as u64 + 1, r);
    }
    let want: BTreeSet<String> = batch
        .plan
        .steps
        .iter()
        .map(|s| step_key(&serde_json::to_value(s).expect("JSON")))
        .collect();
    let deadline = Instant::now() + Duration::from_secs(20);
    while held != want && Instant::now() < deadline {
        let Ok(msg) = ws.read() else { break };
        if let Some((_, _, v)) = message_data(&msg) {
            if v["retracted"] == Value::Bool(true) {
                held.remove(&step_key(&v));
            } else {
                held.insert(step_key(&v));
            }
        }
    }
    assert_eq!(held, want, "the client ends with the run's plan");
}

#[test]
fn a_client_that_never_reads_is_dropped_and_the_others_get_everything() {
    let viewers = start(true, true, None, 1 << 20);
    let http = viewers.http_addr().expect("http");
    let ws_addr = viewers.foxglove_addr().expect("foxglove");
    // Stalled: a page that never reads its stream, a Foxglove client that subscribes
    // and never reads again.
    let mut stalled_page = TcpStream::connect(http).expect("connects");
    write!(stalled_page, "GET /events HTTP/1.1\r\nHost: x\r\n\r\n").expect("writes");
    let (mut stalled_ws, channels) = foxglove_client(ws_addr);
    subscribe(&mut stalled_ws, &channels, "/jointplan/plan_step", 1);
    // A page that keeps up.
    let mut reader = Sse::open(http, "");
    assert_eq!(reader.next().expect("snapshot").event, "snapshot");
    let n = 3000u64;
    let keeps_up = std::thread::spawn(move || {
        let mut last = 0;
        while let Some(e) = reader.next() {
            if e.event == "revision" {
                assert_eq!(e.id, Some(last + 1));
                last += 1;
                if last == n {
                    break;
                }
            }
        }
        last
    });
    // Large revisions, 3000 × ~10 KB at about 10 MB/s: a pace a reading client keeps
    // up with, and in all far past the stalled clients' bound and their sockets'
    // buffers.
    let wide = |i: u64| {
        let mut r = revision(i as i64);
        let s = r.added[0].clone();
        r.added = (0..40)
            .map(|k| PlanStep {
                robot: format!("robot-{k:03}"),
                ..s.clone()
            })
            .collect();
        r
    };
    for i in 1..=n {
        viewers.revision(i, &wide(i));
        std::thread::sleep(Duration::from_millis(1));
    }
    assert_eq!(
        keeps_up.join().expect("reader"),
        n,
        "the page that reads gets every revision"
    );
    let deadline = Instant::now() + Duration::from_secs(20);
    while viewers.dropped() < 2 && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(50));
    }
    assert_eq!(
        viewers.hub.stats.dropped.load(Ordering::Relaxed),
        1,
        "the stalled page"
    );
    assert_eq!(viewers.dropped(), 2, "and the stalled Foxglove client");
    drop(stalled_page);
}
