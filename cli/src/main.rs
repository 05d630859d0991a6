//! `jointplan`: learn multirobot joint action plans from demonstrations.

use std::io::Write;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod commands;
mod figures;
mod foxglove;
mod live_plot;
mod output;

/// Learn multirobot joint action plans from demonstrations.
///
/// jointplan streams robot observations (odometry, motor commands, detections)
/// through timely/differential dataflow operators: HAMMER action recognition,
/// spatio-temporal spectral clustering, and an incrementally revised plan saying,
/// per robot, which action when, and where robots act jointly.
#[derive(Debug, Parser)]
#[command(name = "jointplan", version, about, long_about, max_term_width = 100)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Simulate a trial and replay it, printing the plan and its scores (the default job).
    Demo(commands::demo::Args),
    /// Replay an MCAP, Arrow IPC or Parquet file and write the plan.
    Replay(commands::replay::Args),
    /// Replay a file and write one self-contained HTML report: plan table, figures, summary, scores.
    Report(commands::report::Args),
    /// Simulate the search-and-rescue demonstration into an MCAP file plus ground truth.
    Simulate(commands::simulate::Args),
    /// Show channels, schemas, message counts and time range of any MCAP file.
    Inspect(commands::inspect::Args),
    /// Convert observations between MCAP, Arrow IPC and Parquet (by file extension).
    Convert(commands::convert::Args),
    /// Score a plan against the simulator's ground truth.
    Eval(commands::eval::Args),
    /// Measure replay throughput, revision cost, and incremental against from-scratch.
    Bench(commands::bench::Args),
    /// Keep the plan of a fleet streaming over Zenoh now: revisions, progress, snapshots.
    Serve(commands::live::ServeArgs),
    /// Play a file or a simulated team onto the network, one Zenoh publisher and token per robot.
    Publish(commands::live::PublishArgs),
    /// Follow a fleet's plan from any moment: the snapshot, then every revision.
    Watch(commands::live::WatchArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Demo(a) => commands::demo::run(a),
        Command::Replay(a) => commands::replay::run(a),
        Command::Report(a) => commands::report::run(a),
        Command::Simulate(a) => commands::simulate::run(a),
        Command::Inspect(a) => commands::inspect::run(a),
        Command::Convert(a) => commands::convert::run(a),
        Command::Eval(a) => commands::eval::run(a),
        Command::Bench(a) => commands::bench::run(a),
        Command::Serve(a) => commands::live::serve_run(a),
        Command::Publish(a) => commands::live::publish_run(a),
        Command::Watch(a) => commands::live::watch_run(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            // A closed pipe (`jointplan ... | head`) is not a failure.
            if err
                .chain()
                .filter_map(|e| e.downcast_ref::<std::io::Error>())
                .any(|e| e.kind() == std::io::ErrorKind::BrokenPipe)
            {
                return ExitCode::SUCCESS;
            }
            let _ = std::io::stdout().flush();
            eprintln!("error: {err:#}");
            ExitCode::FAILURE
        }
    }
}

#[cfg(test)]
mod tests {
    use clap::CommandFactory;

    /// Clap's own consistency checks over every subcommand: two flattened argument
    /// sets that name the same flag (`publish` takes the input and simulator flags)
    /// fail here, not when a user runs the command.
    #[test]
    fn the_command_line_is_consistent() {
        super::Cli::command().debug_assert();
    }
}
