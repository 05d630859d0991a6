//! `jointplan inspect`: what an MCAP file holds.

use std::path::PathBuf;

use anyhow::Context;
use clap::Args as ClapArgs;

/// Inspect an MCAP file.
#[derive(Debug, ClapArgs)]
pub struct Args {
    /// The MCAP file.
    pub file: PathBuf,
}

/// Runs `jointplan inspect`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let report = jointplan_io::inspect(&args.file)
        .with_context(|| format!("cannot inspect {}", args.file.display()))?;
    print!("{report}");
    Ok(())
}
