//! The plan files and the run summary (shared with the tests, in `jointplan_app`), and
//! what a process of a cluster that holds no output says.

use jointplan_dataflows::run::RunOutput;

use crate::commands::pipeline_args::PipelineArgs;

pub use jointplan_app::output::{plan_text, summary, write_plan_files};

/// Whether the run's output is on another process: true on the processes of a cluster
/// other than process 0, which holds the plan, revisions and counts (see
/// `jointplan_dataflows::run`). Then it says so on standard error, and the command
/// writes nothing, leaving the files to process 0.
pub fn output_elsewhere(out: &RunOutput, pipeline: &PipelineArgs) -> bool {
    if out.primary {
        return false;
    }
    eprintln!(
        "process {} of {}: done; process 0 holds the output",
        pipeline.process,
        pipeline.processes.max(1)
    );
    true
}
