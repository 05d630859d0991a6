//! Plan quality on simulated demonstrations, scored against the simulator's ground
//! truth: trials 1–4 and 20 further seeds. The recognizer sees only the observations
//! and the a priori task map; ground truth is read afterwards, for scoring only.
//! Runs in batch mode (re-clustering once at the end), which `incremental.rs` shows
//! equals the final revision of a live run.

use jointplan_dataflows::Config;
use jointplan_datasets::eval::score;
use jointplan_datasets::sim::{simulate, SimConfig};
use jointplan_tests::{batch, run_with};

/// Frame-wise accuracy every run of this suite must reach on average.
const MIN_MEAN_ACCURACY: f64 = 0.9;

/// Mean precision and recall of joint pairs (frame by frame, every pair of robots).
const MIN_MEAN_JOINT: f64 = 0.9;

#[test]
fn plans_match_ground_truth_over_trials_and_seeds() {
    let mut cases: Vec<(u8, u64)> = (1..=4).map(|t| (t, 0)).collect();
    cases.extend((1..=20).map(|k| ((k % 4 + 1) as u8, 100 + k)));
    let mut accuracy = Vec::new();
    let mut edit = Vec::new();
    let mut ari = Vec::new();
    let mut precision = Vec::new();
    let mut recall = Vec::new();
    let mut failures = Vec::new();
    for (trial, seed) in cases {
        let sim = simulate(&SimConfig::trial(trial, seed)).expect("simulates");
        let config = Config {
            task: Some(sim.task.clone()),
            ..Config::default()
        };
        // Only observations go in; `sim.truth` is used below, for scoring.
        let out = run_with(&sim.observations, &batch(&config), 1);
        let s = score(&out.plan, &sim.truth);
        eprintln!(
            "trial {trial} seed {seed:>3}: accuracy {:.3} edit {:>5.1} ARI {:.3} joint push {} \
             joint precision {:.3} recall {:.3} begins Search {} ends Dock {}",
            s.frame_accuracy,
            s.edit_score,
            s.adjusted_rand_index,
            s.joint_push_found,
            s.joint_precision,
            s.joint_recall,
            s.begins_with_search,
            s.ends_with_dock
        );
        if !s.joint_push_found {
            failures.push(format!(
                "trial {trial} seed {seed}: Push not found as a joint action"
            ));
        }
        if !s.begins_with_search || !s.ends_with_dock {
            failures.push(format!(
                "trial {trial} seed {seed}: plan does not run Search … Dock"
            ));
        }
        accuracy.push(s.frame_accuracy);
        edit.push(s.edit_score);
        ari.push(s.adjusted_rand_index);
        precision.push(s.joint_precision);
        recall.push(s.joint_recall);
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    eprintln!(
        "mean over {} runs: accuracy {:.3} (min {:.3}), edit score {:.1}, ARI {:.3}, \
         joint precision {:.3} recall {:.3}",
        accuracy.len(),
        mean(&accuracy),
        accuracy.iter().copied().fold(1.0, f64::min),
        mean(&edit),
        mean(&ari),
        mean(&precision),
        mean(&recall)
    );
    for (what, v) in [("precision", &precision), ("recall", &recall)] {
        assert!(
            mean(v) >= MIN_MEAN_JOINT,
            "mean joint-pair {what} {:.3} below {MIN_MEAN_JOINT}",
            mean(v)
        );
    }
    assert!(
        mean(&accuracy) >= MIN_MEAN_ACCURACY,
        "mean frame accuracy {:.3} below {MIN_MEAN_ACCURACY}",
        mean(&accuracy)
    );
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

/// A fleet of 100 robots pushing 50 boxes in teams spread over one arena, some
/// meeting their neighbours: joint pairs are found frame by frame, no step is joint
/// with more robots than its true coalition, and robots of teams that never meet
/// never share a cluster (each window is clustered per interaction group).
#[test]
fn a_fleet_of_100_robots_finds_its_coalitions() {
    let sim = simulate(&SimConfig::team(100, 50, 3)).expect("simulates");
    let config = Config {
        task: Some(sim.task.clone()),
        ..Config::default()
    };
    // Only observations go in; `sim.truth` is used below, for scoring.
    let out = run_with(&sim.observations, &config, 1);
    let s = score(&out.plan, &sim.truth);
    eprintln!(
        "100 robots: accuracy {:.3} joint precision {:.3} (one-sided {:.3}) recall {:.3} \
         pairs {:?} oversized {} groups {} clusters {}",
        s.frame_accuracy,
        s.joint_precision,
        s.joint_precision_one_sided,
        s.joint_recall,
        s.joint_pairs,
        s.oversized_joint_steps,
        out.stats.last_groups,
        out.plan.clusters
    );
    assert!(s.joint_precision >= MIN_MEAN_JOINT, "{s:?}");
    assert!(s.joint_recall >= MIN_MEAN_JOINT, "{s:?}");
    assert!(s.joint_push_found, "every coalition's push is found");
    assert_eq!(
        s.oversized_joint_steps, 0,
        "steps joint with too many robots"
    );
    assert!(s.frame_accuracy >= MIN_MEAN_ACCURACY, "{s:?}");
    // The largest site holds three teams: six robots.
    let mut per_cluster: std::collections::BTreeMap<u32, std::collections::BTreeSet<&str>> =
        Default::default();
    for step in &out.plan.steps {
        per_cluster
            .entry(step.cluster)
            .or_default()
            .insert(step.robot.as_str());
    }
    let widest = per_cluster.values().map(|r| r.len()).max().unwrap_or(0);
    assert!(widest <= 6, "a cluster holds {widest} robots");
    assert!(
        out.stats.last_groups >= 10,
        "groups: {}",
        out.stats.last_groups
    );
}

/// Recognition over families of demonstrations unlike the trials (tick rates with pose
/// jitter, odometry drift, a searcher who never pushes, mirrored, turned and resized
/// arenas, other search patterns, two teams, a mate who waits, boxes in turn), three
/// seeds each, trials 1–4 included: each family's frame accuracy, the mean edit
/// score, fragmentation, per-action recall and joint Push in every run. Families still
/// open (`Family::open`: below the targets, with the reason) are held to their present
/// level instead, so that they cannot get worse unnoticed. `app::families::score_run` gives the recognizer the
/// observations and the task map only; the truth is read afterwards, for scoring.
#[test]
fn recognition_holds_across_demonstration_families() {
    use jointplan_app::families::{evaluate, table};
    use jointplan_datasets::families::families;
    use jointplan_schemas::Hypothesis;

    /// Recall every action must reach in every family.
    const MIN_RECALL: f64 = 0.8;
    /// What a family still open (below the targets, see `Family::open`) is held to:
    /// its present level, with a margin.
    const OPEN_MIN_ACCURACY: f64 = 0.75;
    const OPEN_MIN_RECALL: f64 = 0.6;

    let all = families();
    assert!(all.len() >= 8);
    let results: Vec<_> = all
        .iter()
        .map(|f| evaluate(f, 0, 3, &Config::default(), 2).expect("family runs"))
        .collect();
    eprintln!("{}", table(&results));
    let mut failures = Vec::new();
    let held: Vec<_> = all
        .iter()
        .zip(&results)
        .filter(|(f, _)| f.open.is_none())
        .map(|(_, r)| r)
        .collect();
    assert!(
        held.len() >= 8,
        "{} families held to the targets",
        held.len()
    );
    let n = held.len() as f64;
    let edit = held.iter().map(|r| r.edit_score()).sum::<f64>() / n;
    let steps = held.iter().map(|r| r.steps_per_segment()).sum::<f64>() / n;
    if edit < 0.85 {
        failures.push(format!("mean edit score {edit:.3} below 0.85"));
    }
    if steps > 1.3 {
        failures.push(format!("{steps:.2} plan steps per true segment, above 1.3"));
    }
    for (f, r) in all.iter().zip(&results) {
        let (min_accuracy, min_recall) = match f.open {
            None => (MIN_MEAN_ACCURACY, MIN_RECALL),
            Some(_) => (OPEN_MIN_ACCURACY, OPEN_MIN_RECALL),
        };
        assert!(r.runs.len() >= 3, "{}: {} runs", r.name, r.runs.len());
        if r.frame_accuracy() < min_accuracy {
            failures.push(format!(
                "{}: frame accuracy {:.3} below {min_accuracy}",
                r.name,
                r.frame_accuracy()
            ));
        }
        let recall = r.recall();
        for h in Hypothesis::ALL {
            match recall.get(&h) {
                Some(&v) if v >= min_recall => {}
                Some(v) => failures.push(format!(
                    "{}: {} recall {v:.3} below {min_recall}",
                    r.name,
                    h.as_str()
                )),
                None => failures.push(format!("{}: no {} in the truth", r.name, h.as_str())),
            }
        }
        for c in r.missed_joint_push() {
            failures.push(format!("{}: seed {} misses the joint Push", r.name, c.seed));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
