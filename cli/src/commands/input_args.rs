//! The input flags that `replay`, `report` and `convert` share: the format, and how an
//! MRCLAM folder becomes observations.

use std::path::Path;

use anyhow::Context;
use clap::Args as ClapArgs;
use jointplan_datasets::mrclam::{load, MrclamDataset, MrclamOptions};

/// How to read the input.
#[derive(Debug, Clone, ClapArgs)]
pub struct InputArgs {
    /// Input format: `auto` (by file extension) or `mrclam`.
    #[arg(long, default_value = "auto", value_parser = ["auto", "mrclam"])]
    pub format: String,
    /// MRCLAM: where robots start. `origin`, or `groundtruth` to take the first Vicon
    /// pose (ground truth then informs the start pose only, and the summary says so).
    #[arg(long, default_value = "origin", value_parser = ["origin", "groundtruth"])]
    pub initial_pose: String,
    /// MRCLAM: the observation tick the ~67 Hz command stream is aggregated into. With
    /// `publish --simulate`: the simulated team's logging period.
    #[arg(long, value_name = "SECONDS", default_value_t = 0.5)]
    pub tick: f64,
}

impl InputArgs {
    /// Whether the input is an MRCLAM folder.
    pub fn is_mrclam(&self) -> bool {
        self.format == "mrclam"
    }

    /// Whether MRCLAM robots start at their first Vicon pose.
    pub fn start_at_groundtruth(&self) -> bool {
        self.initial_pose == "groundtruth"
    }

    /// The MRCLAM options these flags give: their tick and initial pose.
    pub fn mrclam_options(&self) -> anyhow::Result<MrclamOptions> {
        anyhow::ensure!(
            self.tick.is_finite() && self.tick > 0.0,
            "--tick must be > 0"
        );
        Ok(MrclamOptions {
            tick_ns: (self.tick * 1e9).round() as i64,
            initial_pose_from_groundtruth: self.start_at_groundtruth(),
            ..MrclamOptions::default()
        })
    }

    /// Loads the MRCLAM folder `dir` with these flags' tick and initial pose.
    pub fn load_mrclam(&self, dir: &Path) -> anyhow::Result<MrclamDataset> {
        load(dir, &self.mrclam_options()?)
            .with_context(|| format!("cannot load MRCLAM folder {}", dir.display()))
    }
}
