//! Recognition over families of demonstrations: simulate each family's runs, plan
//! them in batch (re-clustering once at the end) from the observations and the task
//! map alone, and score the plans against the simulator's ground truth.
//!
//! Ground truth is read after planning, for scoring only. `jointplan eval --families`
//! prints what [`evaluate`] returns; the integration tests hold its targets.

use std::collections::BTreeMap;

use anyhow::Context;
use jointplan_dataflows::run::{run, RunOptions, SourceItem};
use jointplan_dataflows::Config;
use jointplan_datasets::eval::{score, Scores};
use jointplan_datasets::families::Family;
use jointplan_datasets::sim::{simulate, SimConfig};
use jointplan_schemas::Hypothesis;

/// One family's scores over its runs.
#[derive(Clone, Debug)]
pub struct FamilyScores {
    /// The family's name.
    pub name: &'static str,
    /// Each run's configuration and scores.
    pub runs: Vec<(SimConfig, Scores)>,
}

impl FamilyScores {
    fn mean(&self, f: impl Fn(&Scores) -> f64) -> f64 {
        self.runs.iter().map(|(_, s)| f(s)).sum::<f64>() / self.runs.len().max(1) as f64
    }

    /// Mean frame accuracy.
    pub fn frame_accuracy(&self) -> f64 {
        self.mean(|s| s.frame_accuracy)
    }

    /// Mean segmental edit score, in [0, 1].
    pub fn edit_score(&self) -> f64 {
        self.mean(|s| s.edit_score / 100.0)
    }

    /// Mean plan steps per true segment.
    pub fn steps_per_segment(&self) -> f64 {
        self.mean(|s| s.steps_per_segment)
    }

    /// Mean recall of each action over the runs where it occurs.
    pub fn recall(&self) -> BTreeMap<Hypothesis, f64> {
        let mut sums: BTreeMap<Hypothesis, (f64, usize)> = BTreeMap::new();
        for (_, s) in &self.runs {
            for h in Hypothesis::ALL {
                if let Some(r) = s.per_action_accuracy.get(h.as_str()) {
                    let e = sums.entry(h).or_default();
                    e.0 += r;
                    e.1 += 1;
                }
            }
        }
        sums.into_iter()
            .map(|(h, (sum, n))| (h, sum / n as f64))
            .collect()
    }

    /// Runs in which some true joint Push was not found.
    pub fn missed_joint_push(&self) -> Vec<&SimConfig> {
        self.runs
            .iter()
            .filter(|(_, s)| !s.joint_push_found)
            .map(|(c, _)| c)
            .collect()
    }
}

/// Plans one simulated run in batch and scores it.
pub fn score_run(sim_config: &SimConfig, config: &Config) -> anyhow::Result<Scores> {
    let sim = simulate(sim_config).with_context(|| format!("cannot simulate {sim_config:?}"))?;
    let mut config = config.clone();
    config.task = Some(sim.task.clone());
    config.segment.recluster_every_ms = None;
    // Only the observations go in; the truth is used below, for scoring.
    let source = sim
        .observations
        .into_iter()
        .map(SourceItem::Observation)
        .collect::<Vec<_>>();
    let out = run(
        source.into_iter(),
        RunOptions {
            config,
            ..RunOptions::default()
        },
    )
    .context("the pipeline failed")?;
    Ok(score(&out.plan, &sim.truth))
}

/// Simulates, plans and scores every run of `family` for `seeds` seeds from
/// `first_seed`, on up to `threads` runs at a time.
pub fn evaluate(
    family: &Family,
    first_seed: u64,
    seeds: u64,
    config: &Config,
    threads: usize,
) -> anyhow::Result<FamilyScores> {
    let configs = family.configs(first_seed, seeds);
    let next = std::sync::atomic::AtomicUsize::new(0);
    let results = std::sync::Mutex::new(Vec::new());
    std::thread::scope(|scope| {
        for _ in 0..threads.clamp(1, configs.len().max(1)) {
            scope.spawn(|| loop {
                let k = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                let Some(c) = configs.get(k) else { break };
                let r = score_run(c, config).map(|s| (k, c.clone(), s));
                results
                    .lock()
                    .unwrap_or_else(std::sync::PoisonError::into_inner)
                    .push(r);
            });
        }
    });
    let mut runs = results
        .into_inner()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
        .into_iter()
        .collect::<anyhow::Result<Vec<_>>>()?;
    runs.sort_by_key(|(k, _, _)| *k);
    Ok(FamilyScores {
        name: family.name,
        runs: runs.into_iter().map(|(_, c, s)| (c, s)).collect(),
    })
}

/// A plain-text table of family scores: one row per family, then the mean.
pub fn table(results: &[FamilyScores]) -> String {
    use std::fmt::Write;
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{:<18} {:>4} {:>6} {:>6} {:>6} {:>6} {:>6} {:>6} {:>6} {:>6} {:>6}",
        "family",
        "runs",
        "acc",
        "minacc",
        "edit",
        "steps",
        "Idle",
        "Search",
        "Appr",
        "Push",
        "Dock"
    );
    for r in results {
        let recall = r.recall();
        let min_acc = r
            .runs
            .iter()
            .map(|(_, s)| s.frame_accuracy)
            .fold(1.0, f64::min);
        let _ = write!(
            out,
            "{:<18} {:>4} {:>6.3} {:>6.3} {:>6.3} {:>6.2}",
            r.name,
            r.runs.len(),
            r.frame_accuracy(),
            min_acc,
            r.edit_score(),
            r.steps_per_segment()
        );
        for h in Hypothesis::ALL {
            match recall.get(&h) {
                Some(v) => {
                    let _ = write!(out, " {v:>6.3}");
                }
                None => {
                    let _ = write!(out, " {:>6}", "-");
                }
            }
        }
        let missed = r.missed_joint_push().len();
        if missed > 0 {
            let _ = write!(out, "  joint Push missed in {missed}");
        }
        out.push('\n');
    }
    let n = results.len().max(1) as f64;
    let mean = |f: &dyn Fn(&FamilyScores) -> f64| results.iter().map(f).sum::<f64>() / n;
    let _ = writeln!(
        out,
        "{:<18} {:>4} {:>6.3} {:>6} {:>6.3} {:>6.2}",
        "mean",
        results.iter().map(|r| r.runs.len()).sum::<usize>(),
        mean(&|r| r.frame_accuracy()),
        "",
        mean(&|r| r.edit_score()),
        mean(&|r| r.steps_per_segment())
    );
    out
}
