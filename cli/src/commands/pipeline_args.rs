//! Flags shared by every command that runs the plan pipeline.

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;
use jointplan_dataflows::Config;

/// Pipeline parameters and timely's cluster flags.
#[derive(Debug, Clone, Args)]
pub struct PipelineArgs {
    /// Parameter file (TOML or JSON) with any fields of the pipeline configuration;
    /// flags below override it.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Re-cluster every this many seconds of event time (0: only at the end, i.e. batch).
    #[arg(long, value_name = "SECONDS")]
    pub recluster_every: Option<f64>,
    /// Cluster per window of this many seconds of event time, keeping the clustering
    /// of windows that are over (0: the whole history is one window).
    #[arg(long, value_name = "SECONDS")]
    pub window: Option<f64>,
    /// N_T, samples per resampled trajectory (per window).
    #[arg(long, value_name = "N")]
    pub n_t: Option<usize>,
    /// N_S, the neighbour whose distance sets each sample's local spatial scale.
    #[arg(long, value_name = "N")]
    pub n_s: Option<usize>,
    /// σ_T, temporal scale as a fraction of the span being split.
    #[arg(long, value_name = "X")]
    pub sigma_t: Option<f64>,
    /// σ_S, one global spatial scale in metres instead of local scales.
    #[arg(long, value_name = "METRES")]
    pub sigma_s: Option<f64>,
    /// How long an object stays remembered after it was last seen.
    #[arg(long, value_name = "SECONDS")]
    pub memory: Option<f64>,
    /// Records older than this behind the newest are rejected as late.
    #[arg(long, value_name = "MS")]
    pub lateness_ms: Option<u64>,
    /// Worker threads per process (timely `-w`).
    #[arg(short = 'w', long, default_value_t = 1)]
    pub workers: usize,
    /// Number of processes (timely `-n`).
    #[arg(short = 'n', long, default_value_t = 1)]
    pub processes: usize,
    /// This process's index (timely `-p`).
    #[arg(short = 'p', long, default_value_t = 0)]
    pub process: usize,
    /// Hostfile with one `host:port` per process (timely `-h`).
    #[arg(short = 'h', long, value_name = "FILE")]
    pub hostfile: Option<PathBuf>,
}

impl PipelineArgs {
    /// The configuration: defaults, then the file, then flags.
    pub fn config(&self) -> anyhow::Result<Config> {
        self.config_over(Config::default())
    }

    /// The configuration: `base` (the defaults of an input format), then the fields the
    /// file sets, then flags. A field the file leaves out keeps its value in `base`.
    pub fn config_over(&self, base: Config) -> anyhow::Result<Config> {
        let mut config = match &self.config {
            None => base,
            Some(path) => {
                let text = std::fs::read_to_string(path)
                    .with_context(|| format!("cannot read {}", path.display()))?;
                let invalid = || format!("{} is not a valid configuration", path.display());
                let is_json = path.extension().is_some_and(|e| e == "json");
                // Parsed as a configuration first, for errors that say where; then as
                // a tree, to lay the fields it sets over `base`.
                let file: serde_json::Value = if is_json {
                    serde_json::from_str::<Config>(&text).with_context(invalid)?;
                    serde_json::from_str(&text).with_context(invalid)?
                } else {
                    toml::from_str::<Config>(&text).with_context(invalid)?;
                    toml::from_str(&text).with_context(invalid)?
                };
                let mut tree = serde_json::to_value(&base).context("configuration")?;
                overlay(&mut tree, file);
                serde_json::from_value(tree).with_context(invalid)?
            }
        };
        if let Some(s) = self.recluster_every {
            anyhow::ensure!(s.is_finite() && s >= 0.0, "--recluster-every must be >= 0");
            config.segment.recluster_every_ms = (s > 0.0).then(|| (s * 1000.0).round() as u64);
        }
        if let Some(s) = self.window {
            anyhow::ensure!(s.is_finite() && s >= 0.0, "--window must be >= 0");
            config.segment.window_ms = (s > 0.0).then(|| (s * 1000.0).round() as u64);
        }
        if let Some(n) = self.n_t {
            anyhow::ensure!(n >= 2, "--n-t must be at least 2");
            config.segment.n_t = n;
        }
        if let Some(n) = self.n_s {
            anyhow::ensure!(n >= 1, "--n-s must be at least 1");
            config.segment.spectral.n_s = n;
        }
        if let Some(x) = self.sigma_t {
            anyhow::ensure!(x.is_finite() && x > 0.0, "--sigma-t must be > 0");
            config.segment.spectral.sigma_t = x;
        }
        if let Some(x) = self.sigma_s {
            anyhow::ensure!(x.is_finite() && x > 0.0, "--sigma-s must be > 0");
            config.segment.spectral.sigma_s = Some(x);
        }
        if let Some(s) = self.memory {
            anyhow::ensure!(s.is_finite() && s >= 0.0, "--memory must be >= 0");
            config.memory.memory_ns = (s * 1e9).round() as i64;
        }
        if let Some(ms) = self.lateness_ms {
            config.allowed_lateness_ms = ms;
        }
        Ok(config)
    }

    /// Timely's arguments, or none for the default single thread.
    pub fn timely_args(&self) -> Vec<String> {
        if self.workers <= 1 && self.processes <= 1 && self.hostfile.is_none() {
            return Vec::new();
        }
        let mut args = vec![
            "-w".to_string(),
            self.workers.max(1).to_string(),
            "-n".to_string(),
            self.processes.max(1).to_string(),
            "-p".to_string(),
            self.process.to_string(),
        ];
        if let Some(h) = &self.hostfile {
            args.push("-h".to_string());
            args.push(h.display().to_string());
        }
        args
    }

    /// `"W threads × N processes"` for summaries.
    pub fn describe(&self) -> String {
        format!(
            "{} thread(s) × {} process(es)",
            self.workers.max(1),
            self.processes.max(1)
        )
    }
}

/// Lays `top` over `base`: objects field by field, anything else replaced.
fn overlay(base: &mut serde_json::Value, top: serde_json::Value) {
    match (base, top) {
        (serde_json::Value::Object(base), serde_json::Value::Object(top)) => {
            for (key, value) in top {
                match base.get_mut(&key) {
                    Some(slot) => overlay(slot, value),
                    None => {
                        base.insert(key, value);
                    }
                }
            }
        }
        (base, top) => *base = top,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    // `-h` is timely's hostfile flag, as on the commands that run the pipeline.
    #[derive(Parser)]
    #[command(disable_help_flag = true)]
    struct Cli {
        #[command(flatten)]
        pipeline: PipelineArgs,
    }

    #[test]
    fn a_file_overrides_only_the_fields_it_sets() {
        let dir = std::env::temp_dir().join(format!("jp-config-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("c.toml");
        std::fs::write(&path, "[segment]\nn_t = 40\n").unwrap();
        let cli = Cli::parse_from(["x", "--config", path.to_str().unwrap()]);
        let mut base = Config::default();
        base.hammer.approach_kinds = vec![jointplan_schemas::ObjectKind::Landmark];
        let config = cli.pipeline.config_over(base).unwrap();
        assert_eq!(config.segment.n_t, 40);
        assert_eq!(
            config.hammer.approach_kinds,
            vec![jointplan_schemas::ObjectKind::Landmark]
        );
        std::fs::write(&path, "[hammer]\napproach_kinds = [\"box\"]\n").unwrap();
        let config = cli.pipeline.config_over(Config::default()).unwrap();
        assert_eq!(
            config.hammer.approach_kinds,
            vec![jointplan_schemas::ObjectKind::Box]
        );
        std::fs::write(&path, "[segment]\nn_t = \"many\"\n").unwrap();
        let err = cli.pipeline.config_over(Config::default()).unwrap_err();
        assert!(
            format!("{err:#}").contains("not a valid configuration"),
            "{err:#}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
