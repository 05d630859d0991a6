//! Flags shared by every command that runs the plan pipeline.

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;
use jointplan_dataflows::config::{ConfigFormat, ConfigTextError};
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
    /// With `-n` > 1: give up, naming the peers, if not every process has connected
    /// within this many seconds.
    #[arg(long, value_name = "SECONDS", default_value_t = 120.0)]
    pub connect_timeout: f64,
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
                Config::from_text(&text, ConfigFormat::of_path(path), base).map_err(
                    |e| match e {
                        ConfigTextError::Invalid(e) => {
                            anyhow::anyhow!("{e} (in {})", path.display())
                        }
                        e => anyhow::anyhow!("{} is {e}", path.display()),
                    },
                )?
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
            config.segment.n_t = n;
        }
        if let Some(n) = self.n_s {
            config.segment.spectral.n_s = n;
        }
        if let Some(x) = self.sigma_t {
            config.segment.spectral.sigma_t = x;
        }
        if let Some(x) = self.sigma_s {
            config.segment.spectral.sigma_s = Some(x);
        }
        if let Some(s) = self.memory {
            anyhow::ensure!(s.is_finite() && s >= 0.0, "--memory must be >= 0");
            config.memory.memory_ns = (s * 1e9).round() as i64;
        }
        if let Some(ms) = self.lateness_ms {
            config.allowed_lateness_ms = ms;
        }
        // One check of every field, whether a default, the file or a flag set it.
        config.validate().map_err(|e| match &self.config {
            Some(path) => anyhow::anyhow!("{e} (defaults, {}, then flags)", path.display()),
            None => anyhow::anyhow!("{e}"),
        })?;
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

    /// How long a process of a cluster waits for its peers.
    pub fn connect_timeout(&self) -> anyhow::Result<std::time::Duration> {
        std::time::Duration::try_from_secs_f64(self.connect_timeout)
            .ok()
            .filter(|d| !d.is_zero())
            .ok_or_else(|| anyhow::anyhow!("--connect-timeout must be > 0 seconds"))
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

    /// Every field of the configuration, as a path, from its JSON form (arrays and maps
    /// are one field each).
    fn fields(prefix: &str, v: &serde_json::Value, out: &mut Vec<String>) {
        match v.as_object() {
            Some(map) => {
                for (k, v) in map {
                    let path = if prefix.is_empty() {
                        k.clone()
                    } else {
                        format!("{prefix}.{k}")
                    };
                    fields(&path, v, out);
                }
            }
            None => out.push(prefix.to_string()),
        }
    }

    #[test]
    fn every_field_out_of_range_in_a_file_is_an_error_naming_it() {
        // (the file's text, the field the error must name)
        let bad: &[(&str, &str)] = &[
            ("[odometry.initial_poses.r1]\nx = nan\ny = 0.0\ntheta = 0.0", "odometry.initial_poses.r1"),
            ("[memory]\nmemory_ns = -1", "memory.memory_ns"),
            ("[[events.rules]]\nobject = \"box\"\nkind = \"SEESBOX\"\nimportance = -1.0", "events.rules[0].importance"),
            ("[[events.rules]]\nobject = \"box\"\nkind = \"\"\nimportance = 1.0", "events.rules[0].kind"),
            ("[hammer]\nidle_max_speed = -0.1", "hammer.idle_max_speed"),
            ("[hammer]\nidle_max_turn = inf", "hammer.idle_max_turn"),
            ("[hammer]\nmove_min_speed = -1.0", "hammer.move_min_speed"),
            ("[hammer]\ndirection_tol_rad = 0.0", "hammer.direction_tol_rad"),
            ("[hammer]\nheading_tol_rad = 4.0", "hammer.heading_tol_rad"),
            ("[hammer]\nlookahead_m = 0.0", "hammer.lookahead_m"),
            ("[hammer]\nomega_max = -1.0", "hammer.omega_max"),
            ("[hammer]\ncruise_speed = [0.3, 0.0, 0.3, 0.3]", "hammer.cruise_speed[1]"),
            ("[hammer]\napproach_stop_m = -0.5", "hammer.approach_stop_m"),
            ("[hammer]\napproach_offset_m = nan", "hammer.approach_offset_m"),
            ("[hammer]\npush_max_distance_m = 0.0", "hammer.push_max_distance_m"),
            ("[hammer]\npush_max_bearing_rad = -1.0", "hammer.push_max_bearing_rad"),
            ("[hammer]\ndock_radius_m = 0.0", "hammer.dock_radius_m"),
            ("[hammer]\ngrid_cell_m = 0.001", "hammer.grid_cell_m"),
            ("[hammer]\nexplore_fov_rad = 7.0", "hammer.explore_fov_rad"),
            ("[hammer]\nexplore_range_m = 0.0", "hammer.explore_range_m"),
            ("[hammer]\nsearch_cone_rad = 0.0", "hammer.search_cone_rad"),
            ("[hammer]\nsearch_horizon_m = -2.0", "hammer.search_horizon_m"),
            ("[hammer]\nmin_baseline_s = 1e9", "hammer.min_baseline_s"),
            ("[hammer]\nreach_s = 0.1", "hammer.reach_s"),
            ("[hammer]\nnoise_sigmas = -1.0", "hammer.noise_sigmas"),
            ("[hammer]\ndrift_margin_per_m = 2.0", "hammer.drift_margin_per_m"),
            ("[hammer]\napproach_memory_s = nan", "hammer.approach_memory_s"),
            ("[hammer]\npush_follow = -0.5", "hammer.push_follow"),
            ("[hammer]\nteam_radius_m = -3.0", "hammer.team_radius_m"),
            ("[hammer]\ndock_progress = 1.5", "hammer.dock_progress"),
            ("[hammer]\nsearch_again_m = -1.0", "hammer.search_again_m"),
            ("[hammer]\nhome_window_s = 1e9", "hammer.home_window_s"),
            ("[hammer]\nhome_window_path_m = nan", "hammer.home_window_path_m"),
            ("[hammer]\ntell_delay_s = -5.0", "hammer.tell_delay_s"),
            ("[segment]\nbehaviour_window_s = -1.0", "segment.behaviour_window_s"),
            ("[segment]\nmin_step_s = inf", "segment.min_step_s"),
            ("[segment]\nmin_phase_s = -30.0", "segment.min_phase_s"),
            ("[segment]\nwindow_ms = 0", "segment.window_ms"),
            ("[segment]\nrecluster_every_ms = 1", "segment.recluster_every_ms"),
            ("[segment]\nn_t = 390000000", "segment.n_t"),
            ("[segment.spectral]\ndense_limit = 100000", "segment.spectral.dense_limit"),
            ("[segment]\nn_t = 1", "segment.n_t"),
            ("[segment]\ninteraction_radius_m = 0.0", "segment.interaction_radius_m"),
            ("[segment]\nsolve_threads = 0", "segment.solve_threads"),
            ("[segment.spectral]\nn_s = 0", "segment.spectral.n_s"),
            ("[segment.spectral]\nsigma_t = 0.0", "segment.spectral.sigma_t"),
            ("[segment.spectral]\nsigma_s = -1.0", "segment.spectral.sigma_s"),
            ("[segment.spectral]\nmin_sigma_s = 0.0", "segment.spectral.min_sigma_s"),
            ("[segment.spectral]\nmax_ncut = 3.0", "segment.spectral.max_ncut"),
            ("[segment.spectral]\nmin_cluster_size = 0", "segment.spectral.min_cluster_size"),
            ("[segment.spectral]\nmax_clusters = 0", "segment.spectral.max_clusters"),
            ("[segment.spectral]\ndense_limit = 1", "segment.spectral.dense_limit"),
            ("[segment.spectral]\nknn = 0", "segment.spectral.knn"),
            ("[coupling]\nobject_reach_m = 0.0", "coupling.object_reach_m"),
            ("[coupling]\nobject_bearing_rad = 0.0", "coupling.object_bearing_rad"),
            ("[coupling]\ncoupling_distance_m = -1.0", "coupling.coupling_distance_m"),
            ("[coupling]\nmax_heading_diff_rad = 5.0", "coupling.max_heading_diff_rad"),
            ("[coupling]\nmax_speed_diff = -0.1", "coupling.max_speed_diff"),
            ("[coupling]\nmin_speed = nan", "coupling.min_speed"),
            ("[coupling]\nmax_distance_std_m = -1.0", "coupling.max_distance_std_m"),
            ("[coupling]\nmin_fraction = 1.5", "coupling.min_fraction"),
            ("[coupling]\nmin_ticks = 0", "coupling.min_ticks"),
            ("max_step_gap_ms = 0", "max_step_gap_ms"),
            (
                "[task.base]\nname = \"base\"\nx_min = 1.0\ny_min = 0.0\nx_max = 0.0\ny_max = 1.0\n\
                 [task.search]\nname = \"s\"\nx_min = 0.0\ny_min = 0.0\nx_max = 1.0\ny_max = 1.0\n\
                 [task.destination]\nname = \"d\"\nx_min = 0.0\ny_min = 0.0\nx_max = 1.0\ny_max = 1.0\n\
                 [task.bounds]\nname = \"b\"\nx_min = 0.0\ny_min = 0.0\nx_max = 1.0\ny_max = 1.0",
                "task.base",
            ),
        ];
        // Fields whose type already bounds them: sets of kinds, switches, seeds,
        // counts and times for which any value means something.
        let unbounded = [
            "hammer.approach_kinds",
            "hammer.push_kinds",
            "hammer.dock_after_delivery",
            "segment.refine_by_behaviour",
            "segment.object_entities",
            "segment.spectral.mode",
            "segment.spectral.seed",
            "coupling.same_action",
            "coupling.object_kinds",
            "coupling.pair_tolerance_ms",
            "allowed_lateness_ms",
        ];
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bad.toml");
        let cli = Cli::parse_from(["x", "--config", path.to_str().unwrap()]);
        for (text, field) in bad {
            std::fs::write(&path, text).unwrap();
            let err = cli.pipeline.config_over(Config::default()).unwrap_err();
            let message = format!("{err:#}");
            assert!(
                message.contains(&format!("{field} = ")) && message.contains("allowed: "),
                "{text}: {message}"
            );
            assert!(message.contains("bad.toml"), "{message}");
        }
        // Every field of the configuration is either checked above or bounded by its
        // type; a new field has to be put in one list or the other.
        let mut all = Vec::new();
        let mut config = Config::default();
        config.segment.spectral.sigma_s = Some(1.0);
        fields("", &serde_json::to_value(&config).unwrap(), &mut all);
        for field in all {
            let tested = bad.iter().any(|(_, f)| f.starts_with(&field));
            assert!(
                tested || unbounded.contains(&field.as_str()),
                "no out-of-range test for {field}"
            );
        }
    }
}
