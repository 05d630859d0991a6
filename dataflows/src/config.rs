//! Every parameter of the plan pipeline, in one serialisable struct.
//!
//! The defaults are those of the design: `N_T = 100`, `N_S = 8`, `σ_T = 0.1`,
//! re-clustering every 5 s of event time, a 3 s object memory, `SEESBOX` and
//! `SEESROBOT` of importance 1. Reconstructed choices are named fields of the operator
//! parameter structs; the CLI loads overrides from a TOML or JSON file and flags, and
//! prints the whole struct in its run summary.

use jointplan_operators::events::EventTable;
use jointplan_operators::hammer::HammerParams;
use jointplan_operators::memory::MemoryParams;
use jointplan_operators::odometry::OdometryParams;
use jointplan_operators::plan::coupling::CouplingParams;
use jointplan_operators::segment::SegmentParams;
use jointplan_schemas::TaskMap;
use serde::{Deserialize, Serialize};

/// The pipeline's parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Config {
    /// Odometry.
    pub odometry: OdometryParams,
    /// Short memory of objects.
    pub memory: MemoryParams,
    /// The event table.
    pub events: EventTable,
    /// HAMMER models.
    pub hammer: HammerParams,
    /// Resampling, affinity, clustering and step segmentation.
    pub segment: SegmentParams,
    /// When overlapping steps of one cluster are a joint action.
    pub coupling: CouplingParams,
    /// The task's a priori map (base, search area, destination), when known.
    pub task: Option<TaskMap>,
    /// Records later than this behind the latest time seen are rejected as late, ms.
    pub allowed_lateness_ms: u64,
    /// No plan step spans a silence of its robot longer than this, ms: the robot left
    /// (or its stream stopped) and came back.
    pub max_step_gap_ms: u64,
}

impl Default for Config {
    fn default() -> Self {
        Self {
            odometry: OdometryParams::default(),
            memory: MemoryParams::default(),
            events: EventTable::default(),
            hammer: HammerParams::default(),
            segment: SegmentParams::default(),
            coupling: CouplingParams::default(),
            task: None,
            allowed_lateness_ms: 0,
            max_step_gap_ms: jointplan_operators::plan::DEFAULT_MAX_GAP_MS,
        }
    }
}

/// A parameter outside its allowed range: the field (its path in the configuration
/// file, e.g. `segment.spectral.n_s`), the value found and what is allowed.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Invalid {
    /// The field's path.
    pub field: String,
    /// The value found, as written.
    pub value: String,
    /// What is allowed, e.g. `> 0 and finite`.
    pub allowed: String,
}

/// Every out-of-range parameter of a configuration, in the order of the fields.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("{}", describe(.0))]
pub struct InvalidConfig(pub Vec<Invalid>);

fn describe(invalid: &[Invalid]) -> String {
    let lines: Vec<String> = invalid
        .iter()
        .map(|i| format!("{} = {} (allowed: {})", i.field, i.value, i.allowed))
        .collect();
    format!("invalid parameter: {}", lines.join("; "))
}

/// Collects what is out of range.
#[derive(Default)]
struct Check(Vec<Invalid>);

impl Check {
    fn that(&mut self, ok: bool, field: &str, value: impl std::fmt::Debug, allowed: &str) {
        if !ok {
            self.0.push(Invalid {
                field: field.to_string(),
                value: format!("{value:?}"),
                allowed: allowed.to_string(),
            });
        }
    }

    /// A length, speed or scale: finite and above zero.
    fn positive(&mut self, field: &str, x: f64) {
        self.that(x.is_finite() && x > 0.0, field, x, "> 0 and finite");
    }

    /// A tolerance or floor that may be zero.
    fn non_negative(&mut self, field: &str, x: f64) {
        self.that(x.is_finite() && x >= 0.0, field, x, ">= 0 and finite");
    }

    /// A half angle or angular tolerance.
    fn angle(&mut self, field: &str, x: f64) {
        let ok = x > 0.0 && x <= std::f64::consts::PI;
        self.that(ok, field, x, "in (0, π] rad");
    }

    fn at_least(&mut self, field: &str, n: usize, min: usize) {
        self.that(n >= min, field, n, &format!(">= {min}"));
    }

    fn within(&mut self, field: &str, n: usize, min: usize, max: usize) {
        self.that(
            (min..=max).contains(&n),
            field,
            n,
            &format!("{min} to {max}"),
        );
    }

    fn area(&mut self, field: &str, a: &jointplan_schemas::Area) {
        let ok = [a.x_min, a.y_min, a.x_max, a.y_max]
            .iter()
            .all(|v| v.is_finite())
            && a.x_min <= a.x_max
            && a.y_min <= a.y_max;
        let value = [a.x_min, a.y_min, a.x_max, a.y_max];
        self.that(
            ok,
            field,
            value,
            "finite [x_min, y_min, x_max, y_max] with min <= max",
        );
    }
}

impl Config {
    /// Checks every parameter against its allowed range: the one check that flags,
    /// configuration files and the live server all go through. Fields whose type
    /// already bounds them (counts that may be zero, flags, seeds) have no check.
    pub fn validate(&self) -> Result<(), InvalidConfig> {
        let mut c = Check::default();
        for (robot, p) in &self.odometry.initial_poses {
            let ok = p.x.is_finite() && p.y.is_finite() && p.theta.is_finite();
            let field = format!("odometry.initial_poses.{robot}");
            c.that(ok, &field, [p.x, p.y, p.theta], "finite x, y, theta");
        }
        let m = self.memory.memory_ns;
        c.that(m >= 0, "memory.memory_ns", m, ">= 0");
        for (i, rule) in self.events.rules.iter().enumerate() {
            let field = format!("events.rules[{i}].importance");
            c.non_negative(&field, rule.importance);
            let field = format!("events.rules[{i}].kind");
            c.that(
                !rule.kind.is_empty(),
                &field,
                &rule.kind,
                "a non-empty name",
            );
        }

        let h = &self.hammer;
        c.non_negative("hammer.idle_max_speed", h.idle_max_speed);
        c.non_negative("hammer.idle_max_turn", h.idle_max_turn);
        c.non_negative("hammer.move_min_speed", h.move_min_speed);
        c.angle("hammer.direction_tol_rad", h.direction_tol_rad);
        c.angle("hammer.heading_tol_rad", h.heading_tol_rad);
        c.positive("hammer.lookahead_m", h.lookahead_m);
        c.positive("hammer.omega_max", h.omega_max);
        for (i, v) in h.cruise_speed.iter().enumerate() {
            c.positive(&format!("hammer.cruise_speed[{i}]"), *v);
        }
        c.non_negative("hammer.approach_stop_m", h.approach_stop_m);
        c.non_negative("hammer.approach_offset_m", h.approach_offset_m);
        c.positive("hammer.push_max_distance_m", h.push_max_distance_m);
        c.angle("hammer.push_max_bearing_rad", h.push_max_bearing_rad);
        c.positive("hammer.dock_radius_m", h.dock_radius_m);
        // The exploration grid covers the search area: finer than 1 cm is memory, not
        // precision.
        let cell = h.grid_cell_m;
        let ok = cell.is_finite() && cell >= 0.01;
        c.that(ok, "hammer.grid_cell_m", cell, ">= 0.01 and finite");
        c.angle("hammer.explore_fov_rad", h.explore_fov_rad);
        c.positive("hammer.explore_range_m", h.explore_range_m);
        c.angle("hammer.search_cone_rad", h.search_cone_rad);
        c.positive("hammer.search_horizon_m", h.search_horizon_m);
        // Ticks wait a baseline for their comparison pose: a minute bounds the wait.
        let b = h.min_baseline_s;
        c.that(
            (0.0..=60.0).contains(&b),
            "hammer.min_baseline_s",
            b,
            "0 ..= 60",
        );
        // What a judgement reaches back is what the segmenter keeps: at least the
        // baseline, at most a day.
        let r = h.reach_s;
        c.that(
            r.is_finite() && r >= b && r <= 86_400.0,
            "hammer.reach_s",
            r,
            ">= hammer.min_baseline_s and <= 86400",
        );
        c.non_negative("hammer.noise_sigmas", h.noise_sigmas);
        let d = h.drift_margin_per_m;
        c.that(
            (0.0..=1.0).contains(&d),
            "hammer.drift_margin_per_m",
            d,
            "0 ..= 1",
        );
        c.non_negative("hammer.approach_memory_s", h.approach_memory_s);
        c.non_negative("hammer.team_radius_m", h.team_radius_m);
        let f = h.push_follow;
        c.that((0.0..=1.0).contains(&f), "hammer.push_follow", f, "0 ..= 1");
        let g = h.dock_progress;
        c.that(
            (0.0..=1.0).contains(&g),
            "hammer.dock_progress",
            g,
            "0 ..= 1",
        );
        c.non_negative("hammer.search_again_m", h.search_again_m);
        let w = h.home_window_s;
        c.that(
            (0.0..=3600.0).contains(&w),
            "hammer.home_window_s",
            w,
            "0 ..= 3600",
        );
        c.non_negative("hammer.home_window_path_m", h.home_window_path_m);
        c.non_negative("hammer.tell_delay_s", h.tell_delay_s);

        // Upper bounds keep a typo from sizing an allocation or a loop beyond any use:
        // each is at least a hundred times the default.
        let s = &self.segment;
        if let Some(r) = s.recluster_every_ms {
            c.that(
                r >= 10,
                "segment.recluster_every_ms",
                r,
                ">= 10, or absent for batch",
            );
        }
        if let Some(w) = s.window_ms {
            c.that(
                w >= 1000,
                "segment.window_ms",
                w,
                ">= 1000, or absent for one window",
            );
        }
        c.within("segment.n_t", s.n_t, 2, 10_000);
        c.non_negative("segment.behaviour_window_s", s.behaviour_window_s);
        c.non_negative("segment.min_step_s", s.min_step_s);
        c.non_negative("segment.min_phase_s", s.min_phase_s);
        if let Some(r) = s.interaction_radius_m {
            c.positive("segment.interaction_radius_m", r);
        }
        let threads = s.solve_threads;
        c.that(
            (1..=256).contains(&threads),
            "segment.solve_threads",
            threads,
            "1 to 256",
        );
        let sp = &s.spectral;
        c.within("segment.spectral.n_s", sp.n_s, 1, 1024);
        c.positive("segment.spectral.sigma_t", sp.sigma_t);
        if let Some(x) = sp.sigma_s {
            c.positive("segment.spectral.sigma_s", x);
        }
        c.positive("segment.spectral.min_sigma_s", sp.min_sigma_s);
        let ok = sp.max_ncut > 0.0 && sp.max_ncut <= 2.0;
        c.that(ok, "segment.spectral.max_ncut", sp.max_ncut, "in (0, 2]");
        c.at_least("segment.spectral.min_cluster_size", sp.min_cluster_size, 1);
        c.within("segment.spectral.max_clusters", sp.max_clusters, 1, 4096);
        // A dense solve of n samples holds n² numbers: 5000 is 200 MB.
        c.within("segment.spectral.dense_limit", sp.dense_limit, 2, 5000);
        c.within("segment.spectral.knn", sp.knn, 1, 1024);

        let k = &self.coupling;
        c.positive("coupling.object_reach_m", k.object_reach_m);
        c.angle("coupling.object_bearing_rad", k.object_bearing_rad);
        c.positive("coupling.coupling_distance_m", k.coupling_distance_m);
        c.angle("coupling.max_heading_diff_rad", k.max_heading_diff_rad);
        c.non_negative("coupling.max_speed_diff", k.max_speed_diff);
        c.non_negative("coupling.min_speed", k.min_speed);
        c.non_negative("coupling.max_distance_std_m", k.max_distance_std_m);
        let f = k.min_fraction;
        c.that(
            (0.0..=1.0).contains(&f),
            "coupling.min_fraction",
            f,
            "in [0, 1]",
        );
        c.at_least("coupling.min_ticks", k.min_ticks, 1);

        let g = self.max_step_gap_ms;
        c.that(g >= 100, "max_step_gap_ms", g, ">= 100");

        if let Some(t) = &self.task {
            c.area("task.base", &t.base);
            c.area("task.search", &t.search);
            c.area("task.destination", &t.destination);
            c.area("task.bounds", &t.bounds);
        }
        if c.0.is_empty() {
            Ok(())
        } else {
            Err(InvalidConfig(c.0))
        }
    }
}

/// The syntax of a configuration file.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ConfigFormat {
    /// TOML (any file not named `.json`).
    Toml,
    /// JSON.
    Json,
}

impl ConfigFormat {
    /// The format of a file, by its extension: `.json` is JSON, anything else TOML.
    pub fn of_path(path: &std::path::Path) -> Self {
        if path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("json"))
        {
            ConfigFormat::Json
        } else {
            ConfigFormat::Toml
        }
    }
}

/// Why the text of a configuration file gives no configuration.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ConfigTextError {
    /// Not TOML or JSON of a configuration; the parser's message says where.
    #[error("not a valid configuration: {message}")]
    Syntax {
        /// What the parser said, with line and column.
        message: String,
    },
    /// A value the file sets is out of its range.
    #[error(transparent)]
    Invalid(#[from] InvalidConfig),
}

impl Config {
    /// The configuration of a file's text: `base`, with the fields the text sets laid
    /// over it (a field the text leaves out keeps its value in `base`). The values the
    /// text sets are checked with [`Config::validate`] on their own, before anything of
    /// `base` is mixed in; the caller checks the result once more after its own
    /// overrides.
    pub fn from_text(
        text: &str,
        format: ConfigFormat,
        base: Config,
    ) -> Result<Config, ConfigTextError> {
        let syntax = |message: String| ConfigTextError::Syntax { message };
        // Parsed as a configuration first, for errors that say where; then as a tree,
        // to lay the fields it sets over `base`.
        let (parsed, file): (Config, serde_json::Value) = match format {
            ConfigFormat::Json => (
                serde_json::from_str(text).map_err(|e| syntax(e.to_string()))?,
                serde_json::from_str(text).map_err(|e| syntax(e.to_string()))?,
            ),
            ConfigFormat::Toml => (
                toml::from_str(text).map_err(|e| syntax(e.to_string()))?,
                toml::from_str(text).map_err(|e| syntax(e.to_string()))?,
            ),
        };
        // The file's own values are checked here, before the tree (JSON) loses what
        // it cannot hold: NaN and infinities.
        parsed.validate()?;
        let mut tree = serde_json::to_value(&base).map_err(|e| syntax(e.to_string()))?;
        overlay(&mut tree, file);
        serde_json::from_value(tree).map_err(|e| syntax(e.to_string()))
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
#[allow(clippy::unwrap_used, reason = "tests may unwrap")]
mod tests {
    use super::*;

    #[test]
    fn the_defaults_are_valid() {
        assert_eq!(Config::default().validate(), Ok(()));
    }

    #[test]
    fn every_problem_is_named_with_its_value_and_range() {
        let mut config = Config::default();
        config.segment.n_t = 1;
        config.hammer.grid_cell_m = f64::NAN;
        let err = config.validate().unwrap_err();
        let fields: Vec<&str> = err.0.iter().map(|i| i.field.as_str()).collect();
        assert_eq!(fields, ["hammer.grid_cell_m", "segment.n_t"]);
        let text = err.to_string();
        assert!(
            text.contains("segment.n_t = 1 (allowed: 2 to 10000)"),
            "{text}"
        );
        assert!(text.contains("hammer.grid_cell_m = NaN"), "{text}");
    }
}
