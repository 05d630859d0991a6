//! `jointplan serve`, `publish` and `watch`: the live service over Zenoh (see
//! `jointplan_app::live`).

use std::io::IsTerminal;
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::Args as ClapArgs;
use jointplan_app::live::messages::Presence;
use jointplan_app::live::publish::{publish, PublishOptions, Scripted};
use jointplan_app::live::serve::{serve, ServeOptions, ServeOutput};
use jointplan_app::live::session::Endpoints;
use jointplan_app::live::watch::{watch, WatchOptions, WatchState};
use jointplan_app::output::{summary, write_plan_files};
use jointplan_app::source::load_observations;
use jointplan_datasets::sim::simulate;

use super::input_args::InputArgs;
use super::pipeline_args::PipelineArgs;
use super::viewer_args::ViewerArgs;
use crate::output::output_elsewhere;

/// Where to reach the Zenoh network.
#[derive(Debug, Clone, ClapArgs)]
pub struct NetArgs {
    /// The fleet's name: the second chunk of every key (`jointplan/<fleet>/...`).
    #[arg(long, default_value = "default")]
    pub fleet: String,
    /// Join an existing Zenoh network or router at this endpoint, e.g. `tcp/127.0.0.1:7447`.
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// Also find peers by multicast scouting (off by default: endpoints are explicit).
    #[arg(long)]
    pub multicast: bool,
    /// Start from this Zenoh configuration file (JSON5), e.g. for Zenoh's access
    /// control; the mode, endpoints and scouting of these flags are set over it.
    #[arg(long, value_name = "FILE")]
    pub zenoh_config: Option<PathBuf>,
}

impl NetArgs {
    /// The endpoints of a client: `--connect`, or the default server on loopback.
    fn connecting(&self) -> Endpoints {
        Endpoints {
            listen: Vec::new(),
            connect: if self.connect.is_empty() {
                vec!["tcp/127.0.0.1:7447".into()]
            } else {
                self.connect.clone()
            },
            multicast: self.multicast,
            config_file: self.zenoh_config.clone(),
        }
    }
}

fn stop_on_signals() -> anyhow::Result<Arc<AtomicBool>> {
    let stop = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(signal, Arc::clone(&stop))
            .context("cannot install the signal handler")?;
    }
    Ok(stop)
}

fn seconds(name: &str, s: f64) -> anyhow::Result<Duration> {
    anyhow::ensure!(
        s.is_finite() && s >= 0.0,
        "{name} must be a number of seconds >= 0"
    );
    Ok(Duration::from_secs_f64(s))
}

/// Keep the plan of a fleet that is running now.
#[derive(Debug, ClapArgs)]
#[command(disable_help_flag = true)]
pub struct ServeArgs {
    #[command(flatten)]
    pub net: NetArgs,
    /// Listen on this endpoint (unless `--connect` is given).
    #[arg(long, value_name = "ENDPOINT", default_value = "tcp/127.0.0.1:7447")]
    pub listen: String,
    /// Output folder for plan.txt, plan.json, revisions.ndjson and presence.json (who
    /// joined and left when), written at exit.
    #[arg(long, default_value = "out")]
    pub out: PathBuf,
    /// Append every input, accepted or rejected, to this MCAP input log.
    #[arg(long, value_name = "FILE.mcap")]
    pub log: Option<PathBuf>,
    /// Rebuild the state from this input log first (after a crash), then go on.
    #[arg(long, value_name = "FILE.mcap")]
    pub resume: Option<PathBuf>,
    /// A robot silent this many seconds no longer holds the frontier.
    #[arg(long, value_name = "S", default_value_t = 10.0)]
    pub idle_timeout: f64,
    /// Exit once robots have been seen and then, for S seconds, no robot holds a token
    /// and nothing comes (otherwise at SIGINT or SIGTERM).
    #[arg(long, value_name = "S")]
    pub until_idle: Option<f64>,
    /// The detailed cadence: re-cluster and refresh the snapshot every S seconds of
    /// event time (the same as `--recluster-every`; default 5).
    #[arg(long, value_name = "S")]
    pub detailed_every: Option<f64>,
    /// Take the task map (areas, arena) from this observation file.
    #[arg(long, value_name = "FILE")]
    pub task_from: Option<PathBuf>,
    /// Messages a robot may have waiting before more are dropped (and counted).
    #[arg(long, value_name = "N", default_value_t = 10_000)]
    pub queue: usize,
    /// No summary on standard error.
    #[arg(short, long)]
    pub quiet: bool,
    #[command(flatten)]
    pub viewers: ViewerArgs,
    #[command(flatten)]
    pub pipeline: PipelineArgs,
    /// Print help.
    #[arg(long, action = clap::ArgAction::Help)]
    pub help: Option<bool>,
}

/// Runs `jointplan serve`.
pub fn serve_run(args: ServeArgs) -> anyhow::Result<()> {
    let mut config = args.pipeline.config()?;
    if let Some(s) = args.detailed_every {
        anyhow::ensure!(s.is_finite() && s > 0.0, "--detailed-every must be > 0");
        config.segment.recluster_every_ms = Some((s * 1000.0).round() as u64);
    }
    anyhow::ensure!(
        config.segment.recluster_every_ms.is_some_and(|c| c > 0),
        "serve needs a detailed cadence: --detailed-every S with S > 0"
    );
    if let Some(path) = &args.task_from {
        let (_, task, _) = load_observations(path, &Default::default())?;
        config.task = Some(task.with_context(|| format!("{} holds no task map", path.display()))?);
    }
    let endpoints = Endpoints {
        listen: if args.net.connect.is_empty() {
            vec![args.listen.clone()]
        } else {
            Vec::new()
        },
        connect: args.net.connect.clone(),
        multicast: args.net.multicast,
        config_file: args.net.zenoh_config.clone(),
    };
    let mut options = ServeOptions::new(&args.net.fleet, endpoints.clone(), config.clone());
    options.timely_args = args.pipeline.timely_args();
    options.connect_timeout = args.pipeline.connect_timeout()?;
    options.idle_timeout = seconds("--idle-timeout", args.idle_timeout)?;
    options.until_idle = args
        .until_idle
        .map(|s| seconds("--until-idle", s))
        .transpose()?;
    options.queue_per_robot = args.queue;
    options.log = args.log.clone();
    options.resume = args.resume.clone();
    options.revisions_file = Some(args.out.join("revisions.ndjson"));
    if args.pipeline.process > 0 {
        // A peer of a served cluster: its share of the pipeline, no network, no
        // files, and the default signal handling (ending it ends the cluster).
        if !args.quiet {
            eprintln!(
                "jointplan serve: process {} of {}, a peer of process 0, which serves fleet `{}`",
                args.pipeline.process,
                args.pipeline.processes.max(1),
                args.net.fleet
            );
        }
        let out = serve(options, Arc::new(AtomicBool::new(false)))?;
        output_elsewhere(&out.run, &args.pipeline);
        return Ok(());
    }
    let viewers = args.viewers.start(config.task.clone(), args.quiet)?;
    options.viewers = viewers.clone();
    if !args.quiet {
        eprintln!(
            "jointplan serve: fleet `{}` on {}; Ctrl-C to stop",
            args.net.fleet,
            endpoints
                .listen
                .iter()
                .map(|e| format!("listen {e}"))
                .chain(endpoints.connect.iter().map(|e| format!("connect {e}")))
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    let out = serve(options, stop_on_signals()?)?;
    // revisions.ndjson was written as the revisions were published.
    write_plan_files(&args.out, &out.run, false)?;
    let presence = args.out.join("presence.json");
    std::fs::write(
        &presence,
        serde_json::to_string_pretty(&out.presence)? + "\n",
    )
    .with_context(|| format!("cannot write {}", presence.display()))?;
    if !args.quiet {
        eprint!(
            "{}",
            serve_summary(&out, &config, &args.pipeline.describe())
        );
        if let Some(v) = &viewers {
            eprintln!("  {}", v.summary());
        }
    }
    if let Some(e) = &out.revisions_error {
        anyhow::bail!("{e}");
    }
    Ok(())
}

/// The run summary with the live parts: per robot counts, joins and leaves.
fn serve_summary(out: &ServeOutput, config: &jointplan_dataflows::Config, workers: &str) -> String {
    use std::fmt::Write as _;
    let mut s = summary(&out.run, None, config, workers);
    let _ = writeln!(s, "  published:   {} revisions", out.published);
    let c = &out.run.catch_up;
    if let (Some(p50), Some(p99), Some(max)) =
        (c.quantile_ms(0.5), c.quantile_ms(0.99), c.quantile_ms(1.0))
    {
        let _ = writeln!(
            s,
            "  caught up:   {} input frontiers passed by the plan in p50 {p50:.2} ms, p99 {p99:.2} ms, max {max:.1} ms",
            c.len()
        );
    }
    if out.resumed > 0 {
        let _ = writeln!(s, "  resumed:     {} log entries", out.resumed);
    }
    let _ = writeln!(s, "  per robot:");
    for (robot, c) in &out.per_robot {
        let _ = writeln!(
            s,
            "    {robot:<12} {c}",
            c = c.to_string().replace('\n', "\n                 ")
        );
    }
    if out.unknown_key.read() > 0 {
        let _ = writeln!(s, "    (no robot)   {}", out.unknown_key);
    }
    let _ = writeln!(s, "  presence:");
    for p in &out.presence {
        let at = p.t_ns.map_or("before any observation".to_string(), |t| {
            format!("at {:.1} s", (t - out.run.plan.start_ns) as f64 * 1e-9)
        });
        let what = match p.event {
            Presence::Join => "joined",
            Presence::Leave => "left",
        };
        let cause = p
            .cause
            .as_deref()
            .map_or(String::new(), |c| format!(" ({c})"));
        let _ = writeln!(s, "    {:<12} {what} {at}{cause}", p.robot);
    }
    s
}

/// Play a file or a simulated team onto the network, one publisher and token per robot.
#[derive(Debug, ClapArgs)]
pub struct PublishArgs {
    /// Observations to play: a `.mcap`, `.arrow` or `.parquet` file, or with
    /// `--format mrclam` an MRCLAM folder.
    #[arg(required_unless_present = "simulate")]
    pub file: Option<PathBuf>,
    #[command(flatten)]
    pub net: NetArgs,
    #[command(flatten)]
    pub read: InputArgs,
    /// Play a simulated team instead of a file (with `--trial`, `--seed`, `--robots`,
    /// `--boxes`, as `simulate` takes them).
    #[arg(long, conflicts_with = "file")]
    pub simulate: bool,
    #[command(flatten)]
    pub sim: super::simulate::SimArgs,
    /// Event seconds per wall second (1: real time; 0: as fast as possible).
    #[arg(long, value_name = "X", default_value_t = 1.0)]
    pub speed: f64,
    /// A robot leaves at this many event seconds: `ROBOT@S` (repeatable).
    #[arg(long, value_name = "ROBOT@S")]
    pub leave: Vec<String>,
    /// A robot joins (again) at this many event seconds: `ROBOT@S` (repeatable); a
    /// robot whose first change is a join starts away.
    #[arg(long, value_name = "ROBOT@S")]
    pub join: Vec<String>,
    /// Seconds to wait for `serve` to answer.
    #[arg(long, value_name = "S", default_value_t = 30.0)]
    pub wait: f64,
    /// While no server listens (it is being restarted), a robot holds its next message
    /// up to S seconds, then sends it anyway.
    #[arg(long, value_name = "S", default_value_t = 30.0)]
    pub hold: f64,
    /// Let Zenoh batch the robots' messages of one tick into fewer writes (for a large
    /// fleet played from one machine) instead of sending each observation at once, as
    /// a robot with a session of its own would.
    #[arg(long)]
    pub batched: bool,
}

/// Runs `jointplan publish`.
pub fn publish_run(args: PublishArgs) -> anyhow::Result<()> {
    anyhow::ensure!(
        args.speed.is_finite() && args.speed >= 0.0,
        "--speed must be >= 0"
    );
    let observations = match (&args.file, args.simulate) {
        (_, true) => {
            let config = args.sim.config(args.read.tick);
            simulate(&config).context("simulation failed")?.observations
        }
        (Some(path), false) if args.read.is_mrclam() => args.read.load_mrclam(path)?.observations,
        (Some(path), false) => {
            let (obs, _, counts) = load_observations(path, &Default::default())?;
            if counts.rejected() > 0 {
                eprintln!("{}: {counts}", path.display());
            }
            obs
        }
        (None, false) => anyhow::bail!("give a FILE or --simulate"),
    };
    let mut script = Vec::new();
    for l in &args.leave {
        script.push(Scripted::parse(l, false)?);
    }
    for j in &args.join {
        script.push(Scripted::parse(j, true)?);
    }
    let endpoints = args.net.connecting();
    let options = PublishOptions {
        fleet: args.net.fleet.clone(),
        endpoints,
        speed: args.speed,
        script,
        wait_for_server: seconds("--wait", args.wait)?,
        hold: seconds("--hold", args.hold)?,
        batched: args.batched,
    };
    let started = Instant::now();
    let report = publish(observations, &options, stop_on_signals()?)?;
    let sent: u64 = report.sent.values().sum();
    let away: u64 = report.away.values().sum();
    eprintln!(
        "published {sent} observations of {} robots in {:.1} s ({away} not sent while their robot was away, {} held while no server listened)",
        report.sent.len(),
        started.elapsed().as_secs_f64(),
        report.held
    );
    Ok(())
}

/// Follow a fleet's plan from now on: the snapshot, then every revision.
#[derive(Debug, ClapArgs)]
pub struct WatchArgs {
    #[command(flatten)]
    pub net: NetArgs,
    /// Write DIR/plan.json and DIR/plan.txt at exit.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Exit after S seconds with nothing new (otherwise when the run completes, or at
    /// SIGINT or SIGTERM).
    #[arg(long, value_name = "S")]
    pub until_idle: Option<f64>,
    /// Seconds to wait for `serve` to answer.
    #[arg(long, value_name = "S", default_value_t = 30.0)]
    pub wait: f64,
    /// No live view.
    #[arg(short, long)]
    pub quiet: bool,
}

/// The live view: per robot its current action, and the coalitions now.
fn view(state: &WatchState) -> String {
    use std::fmt::Write as _;
    let plan = &state.plan;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "seq {}  frontier {:.1} s  {} robots  {} clusters  {} steps  {} coalitions{}",
        state.seq,
        (state.frontier_ns - plan.start_ns).max(0) as f64 * 1e-9,
        plan.robots.len(),
        plan.clusters,
        plan.steps.len(),
        plan.coalitions.len(),
        if state.complete { "  (complete)" } else { "" }
    );
    for robot in plan.robots.iter().take(20) {
        if let Some(step) = plan.steps_of(robot).last() {
            let with: Vec<&str> = step.joint.iter().map(|j| j.robot.as_str()).collect();
            let joint = if with.is_empty() {
                String::new()
            } else {
                format!("  with {}", with.join(", "))
            };
            let _ = writeln!(
                s,
                "  {robot:<12} {:<8} since {:>7.1} s  cluster {}{joint}",
                step.action.as_str(),
                (step.start_ns - plan.start_ns) as f64 * 1e-9,
                step.cluster
            );
        }
    }
    if plan.robots.len() > 20 {
        let _ = writeln!(s, "  … and {} more robots", plan.robots.len() - 20);
    }
    s
}

/// Runs `jointplan watch`.
pub fn watch_run(args: WatchArgs) -> anyhow::Result<()> {
    let endpoints = args.net.connecting();
    let options = WatchOptions {
        fleet: args.net.fleet.clone(),
        endpoints,
        until_idle: args
            .until_idle
            .map(|s| seconds("--until-idle", s))
            .transpose()?,
        wait_for_server: seconds("--wait", args.wait)?,
    };
    let terminal = std::io::stdout().is_terminal();
    let mut last_drawn: Option<Instant> = None;
    let quiet = args.quiet;
    let state = watch(&options, stop_on_signals()?, |state| {
        if quiet
            || last_drawn.is_some_and(|t| t.elapsed() < Duration::from_millis(500))
                && !state.complete
        {
            return;
        }
        last_drawn = Some(Instant::now());
        if terminal {
            // Redraw in place: clear the screen, cursor home.
            print!("\x1b[2J\x1b[H{}", view(state));
        } else {
            print!(
                "{}",
                view(state)
                    .lines()
                    .next()
                    .map_or(String::new(), |l| l.to_string() + "\n")
            );
        }
    })?;
    if let Some(dir) = &args.out {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        let json = dir.join("plan.json");
        std::fs::write(&json, serde_json::to_string_pretty(&state.plan)? + "\n")
            .with_context(|| format!("cannot write {}", json.display()))?;
        let txt = dir.join("plan.txt");
        std::fs::write(&txt, jointplan_app::output::plan_text(&state.plan))
            .with_context(|| format!("cannot write {}", txt.display()))?;
    }
    eprintln!(
        "watched from seq {} to {} ({} resyncs){}",
        state.joined_at_seq,
        state.seq,
        state.resyncs,
        if state.complete {
            "; the run is complete"
        } else {
            ""
        }
    );
    Ok(())
}
