//! `jointplan convert`: observations between MCAP, Arrow IPC and Parquet.

use std::path::PathBuf;

use anyhow::Context;
use clap::Args as ClapArgs;
use jointplan_io::{open_observations, Item, ReadOptions};

/// Convert between formats, chosen by extension.
#[derive(Debug, ClapArgs)]
pub struct Args {
    /// Input file (`.mcap`, `.arrow`, `.parquet`).
    pub input: PathBuf,
    /// Output file (`.mcap`, `.arrow`, `.parquet`).
    pub output: PathBuf,
    /// Quiet: no progress bar.
    #[arg(short, long)]
    pub quiet: bool,
}

/// Runs `jointplan convert`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let source = open_observations(&args.input, &ReadOptions::all())
        .with_context(|| format!("cannot open {}", args.input.display()))?;
    let task = source.task().cloned();
    let bar = crate::progress::records(&format!("reading {}", args.input.display()), args.quiet);
    let mut observations = Vec::new();
    let mut rejected = jointplan_schemas::RejectCounts::default();
    let mut fault = None;
    for item in source {
        bar.inc(1);
        match item {
            Ok(Item::Observation(o)) => {
                rejected.accept();
                observations.push(o);
            }
            Ok(Item::Rejected { reason, .. }) => rejected.reject(&reason),
            Err(e) => {
                fault = Some(e);
                break;
            }
        }
    }
    bar.finish_and_clear();
    if let Some(e) = fault {
        return Err(anyhow::Error::new(e).context(format!(
            "cannot convert {}: {} records were read before the fault",
            args.input.display(),
            rejected.read()
        )));
    }
    jointplan_io::write_observations(&args.output, &observations, task.as_ref())
        .with_context(|| format!("cannot write {}", args.output.display()))?;
    println!(
        "converted {} -> {}: {}",
        args.input.display(),
        args.output.display(),
        rejected
    );
    Ok(())
}
