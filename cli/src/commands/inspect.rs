//! `jointplan inspect`: what an MCAP file holds, and how `replay` would read each channel.

use std::path::PathBuf;

use anyhow::Context;
use clap::Args as ClapArgs;

use super::topics::TopicArgs;

/// Inspect an MCAP file.
#[derive(Debug, ClapArgs)]
pub struct Args {
    /// The MCAP file.
    pub file: PathBuf,
    #[command(flatten)]
    pub topics: TopicArgs,
}

/// Runs `jointplan inspect`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let patterns = args.topics.patterns(None)?;
    let report = jointplan_io::inspect(&args.file)
        .with_context(|| format!("cannot inspect {}", args.file.display()))?;
    print!("{report}");
    println!("read as observations (topic patterns {patterns}):");
    for (channel, reading) in report.readings(&patterns) {
        match reading {
            Ok(what) => println!("  {}: {what}", channel.topic),
            Err(why) => println!("  {}: skipped: {why}", channel.topic),
        }
    }
    Ok(())
}
