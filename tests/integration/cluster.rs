//! Two timely processes over loopback TCP give the plan of one worker.
//!
//! Runs `run::run` twice in this test binary, as process 0 and process 1 of a
//! `-n 2 -h hostfile` cluster on free loopback ports, each on a thread of its own: the
//! data crosses real TCP connections and timely's serializer (bincode), as between
//! two machines. Process 0 must return the plan, revisions and counts of a 1-worker
//! run, process 1 an empty output. Leaves out separate OS processes and the CLI (CI
//! runs `jointplan replay -n 2 -p 0/1` as two processes) and lost connections
//! (timely's cluster mode is fail-stop).

use std::net::TcpListener;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use jointplan_dataflows::run::{run, RunOptions, RunOutput, SourceItem};
use jointplan_dataflows::Config;
use jointplan_datasets::sim::{simulate, SimConfig};
use jointplan_schemas::{Observation, PlanStep};
use jointplan_tests::run_with;

/// How long both processes may take together before the test fails (a run of a
/// trial takes a few seconds; timely retries a connection every second).
const DEADLINE: Duration = Duration::from_secs(300);

/// A loopback address with a port that was free a moment ago: the OS picks it for a
/// listener that is dropped at once, so tests running side by side do not collide.
fn free_loopback_address() -> String {
    let listener = TcpListener::bind("127.0.0.1:0").expect("binds a loopback port");
    let address = listener.local_addr().expect("has an address");
    address.to_string()
}

/// Runs `observations` as a cluster of `processes` processes of `threads` workers,
/// one thread per process; returns each process's output, in process order.
fn run_cluster(
    observations: &[Observation],
    config: &Config,
    processes: usize,
    threads: usize,
) -> Vec<RunOutput> {
    let dir = tempfile::tempdir().expect("a temporary folder");
    let hostfile = dir.path().join("hosts");
    let addresses: Vec<String> = (0..processes).map(|_| free_loopback_address()).collect();
    std::fs::write(&hostfile, addresses.join("\n") + "\n").expect("writes the hostfile");
    let (tx, rx) = mpsc::channel();
    for process in 0..processes {
        let tx = tx.clone();
        // Every process is given the source, as every `jointplan replay` opens its
        // file; only process 0 reads it.
        let source: Vec<SourceItem> = observations
            .iter()
            .cloned()
            .map(SourceItem::Observation)
            .collect();
        let options = RunOptions {
            config: config.clone(),
            timely_args: vec![
                "-w".into(),
                threads.to_string(),
                "-n".into(),
                processes.to_string(),
                "-p".into(),
                process.to_string(),
                "-h".into(),
                hostfile.display().to_string(),
            ],
            ..RunOptions::default()
        };
        std::thread::Builder::new()
            .name(format!("process {process}"))
            .spawn(move || {
                let out = run(source.into_iter(), options);
                let _ = tx.send((process, out));
            })
            .expect("starts a process thread");
    }
    drop(tx);
    let started = Instant::now();
    let mut outputs: Vec<Option<RunOutput>> = (0..processes).map(|_| None).collect();
    for _ in 0..processes {
        let left = DEADLINE.saturating_sub(started.elapsed());
        match rx.recv_timeout(left) {
            Ok((process, out)) => {
                outputs[process] = Some(out.unwrap_or_else(|e| panic!("process {process}: {e}")))
            }
            // A panicking process drops its sender; the others then fail or hang.
            Err(mpsc::RecvTimeoutError::Disconnected) => {
                panic!("a process panicked (see its message above)")
            }
            Err(mpsc::RecvTimeoutError::Timeout) => {
                panic!("the cluster did not finish within {DEADLINE:?}")
            }
        }
    }
    eprintln!(
        "{processes} processes × {threads} threads: {:.2} s",
        started.elapsed().as_secs_f64()
    );
    outputs.into_iter().flatten().collect()
}

fn trial(t: u8, seed: u64) -> (Vec<Observation>, Config) {
    let sim = simulate(&SimConfig::trial(t, seed)).expect("simulates");
    let config = Config {
        task: Some(sim.task),
        ..Config::default()
    };
    (sim.observations, config)
}

/// The revisions without their wall-clock times.
fn changes(out: &RunOutput) -> Vec<(i64, &[PlanStep], &[PlanStep])> {
    out.revisions
        .iter()
        .map(|r| (r.t_ns, &r.retracted[..], &r.added[..]))
        .collect()
}

/// Checks that 2 processes of `threads` workers give the output of 1 worker.
fn two_processes_of(threads: usize) {
    let (obs, config) = trial(1, 2);
    let one = run_with(&obs, &config, 1);
    let outputs = run_cluster(&obs, &config, 2, threads);
    let (first, second) = (&outputs[0], &outputs[1]);
    assert!(first.primary && !second.primary);
    assert_eq!(first.plan, one.plan);
    assert_eq!(changes(first), changes(&one));
    assert_eq!(first.counts, one.counts);
    assert_eq!(first.counts.read(), obs.len() as u64);
    assert!(second.plan.steps.is_empty() && second.revisions.is_empty());
    assert_eq!(second.counts.read(), 0);
}

#[test]
fn two_processes_give_the_plan_of_one_worker() {
    two_processes_of(1);
}

#[test]
fn two_processes_of_two_threads_give_the_plan_of_one_worker() {
    two_processes_of(2);
}
