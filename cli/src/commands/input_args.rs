//! The input flags that `replay`, `report` and `convert` share: the format, and how an
//! MRCLAM folder becomes observations.

use clap::Args as ClapArgs;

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
    /// MRCLAM: the observation tick the ~67 Hz command stream is aggregated into.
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
}
