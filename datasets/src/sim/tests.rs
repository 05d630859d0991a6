//! Tests of whole runs: the four trials' exact lengths and action sequences,
//! realism of the motion and sensors, determinism, untimed runs, truth CSV, and the
//! errors of bad configs. Fleets are covered in `fleet_tests.rs`.
#![allow(clippy::unwrap_used, reason = "tests may unwrap")]

use super::*;
use engine::Phase;
use jointplan_schemas::{Hypothesis, ObjectKind};
use std::collections::BTreeMap;
use std::time::Instant;

/// Per robot: the sequence of distinct contiguous actions.
fn action_sequences(truth: &[TruthRow]) -> BTreeMap<String, Vec<Hypothesis>> {
    let mut seqs: BTreeMap<String, Vec<Hypothesis>> = BTreeMap::new();
    for r in truth {
        let s = seqs.entry(r.robot.clone()).or_default();
        if s.last() != Some(&r.action) {
            s.push(r.action);
        }
    }
    seqs
}

fn per_robot_counts(sim: &Simulation) -> BTreeMap<String, usize> {
    let mut c = BTreeMap::new();
    for o in &sim.observations {
        *c.entry(o.robot.clone()).or_insert(0) += 1;
    }
    c
}

/// Checks everything a trial must satisfy.
fn check_trial(trial: u8, seed: u64) -> Run {
    let run = run(&SimConfig::trial(trial, seed))
        .unwrap_or_else(|e| panic!("trial {trial} seed {seed}: {e}"));
    let sim = &run.simulation;
    let n = TRIAL_OBSERVATIONS[usize::from(trial) - 1];
    let counts = per_robot_counts(sim);
    assert_eq!(counts.len(), 2);
    assert!(
        counts.values().all(|&c| c == n),
        "trial {trial} seed {seed}: {counts:?}"
    );

    // Sorted by (t_ns, robot); truth matches one to one.
    assert!(sim
        .observations
        .windows(2)
        .all(|w| (w[0].t_ns, &w[0].robot) < (w[1].t_ns, &w[1].robot)));
    assert_eq!(sim.truth.len(), sim.observations.len());
    for (o, t) in sim.observations.iter().zip(&sim.truth) {
        assert_eq!((&o.robot, o.t_ns), (&t.robot, t.t_ns));
    }

    // Search → Approach → (Idle) → Push → Dock for both, Idle for at least one.
    let seqs = action_sequences(&sim.truth);
    let mut idles = 0;
    for (robot, s) in &seqs {
        let with_idle = [
            Hypothesis::Search,
            Hypothesis::Approach,
            Hypothesis::Idle,
            Hypothesis::Push,
            Hypothesis::Dock,
        ];
        let without: Vec<Hypothesis> = with_idle
            .iter()
            .copied()
            .filter(|&h| h != Hypothesis::Idle)
            .collect();
        if s[..] == with_idle[..] {
            idles += 1;
        } else {
            assert_eq!(s, &without, "trial {trial} seed {seed} {robot}");
        }
    }
    assert!(idles >= 1, "trial {trial} seed {seed}: nobody idled");

    // Push is joint: same group, same ticks, for both robots.
    let push: Vec<&TruthRow> = sim
        .truth
        .iter()
        .filter(|r| r.action == Hypothesis::Push)
        .collect();
    assert!(push.iter().all(|r| r.group == "push-box1"));
    let times = |id: &str| -> Vec<i64> {
        push.iter()
            .filter(|r| r.robot == id)
            .map(|r| r.t_ns)
            .collect()
    };
    let (t1, t2) = (times("r1"), times("r2"));
    assert!(!t1.is_empty());
    assert_eq!(t1, t2);

    // The robots never run into each other.
    for (k, f) in run.frames.iter().enumerate() {
        let d = f.robots[0].pose.distance(&f.robots[1].pose);
        assert!(
            d > 0.35,
            "trial {trial} seed {seed}: robots {d} m apart at tick {k}"
        );
    }

    // The box moved, only with two robots pushing, and ended in the destination.
    assert!(!run.box_moves.is_empty());
    assert!(run
        .box_moves
        .iter()
        .all(|m| m.contacts >= 2 && m.pushing == 2));
    let last = run.frames.last().map(|f| f.boxes[0]).unwrap();
    assert!(sim.task.destination.contains(last.x, last.y));
    for w in run.frames.windows(2) {
        let moved = w[0].boxes[0] != w[1].boxes[0];
        // A push may start or end mid-tick: then one of the two frames shows it.
        let pushing = |f: &Frame| f.robots.iter().all(|r| r.phase == Phase::Push);
        if moved {
            assert!(pushing(&w[0]) || pushing(&w[1]));
        }
    }
    run
}

#[test]
fn trials_have_exact_counts() {
    for trial in 1..=4 {
        for seed in [0, 1, 7, 23] {
            check_trial(trial, seed);
        }
    }
}

#[test]
fn trials_fit_for_seeds_0_to_30() {
    let start = Instant::now();
    for seed in 0..=30 {
        for trial in 1..=4 {
            check_trial(trial, seed);
        }
    }
    eprintln!("124 checked trial runs in {:?}", start.elapsed());
}

#[test]
fn realism() {
    let run = check_trial(1, 5);
    let sim = &run.simulation;
    let task = &sim.task;
    let mut speeds: BTreeMap<Hypothesis, Vec<f64>> = BTreeMap::new();
    for (o, t) in sim.observations.iter().zip(&sim.truth) {
        let c = o.command.unwrap();
        speeds.entry(t.action).or_default().push(c.v);
    }
    let frac = |h: Hypothesis, f: &dyn Fn(f64) -> bool| {
        let v = &speeds[&h];
        v.iter().filter(|&&x| f(x)).count() as f64 / v.len() as f64
    };
    assert!(frac(Hypothesis::Search, &|v| v > 0.15) > 0.8);
    assert!(frac(Hypothesis::Idle, &|v| v.abs() < 0.02) > 0.95);
    assert!(frac(Hypothesis::Push, &|v| (0.15..=0.32).contains(&v)) > 0.6);

    let ids = ["r1", "r2"];
    let (mut push_ticks, mut push_aligned) = (0, 0);
    for (k, f) in run.frames.iter().enumerate() {
        for (i, r) in f.robots.iter().enumerate() {
            // Robots never scrape the walls.
            let c = run.scenario.world.wall_clearance((r.pose.x, r.pose.y));
            assert!(c > 0.2, "{} at tick {k} is {c} m from a wall", ids[i]);
            if r.phase == Phase::Push {
                // The box is just ahead, and the robot heads for the destination.
                let b = f.boxes[0];
                let d = engine::front_distance(&r.pose, (b.x, b.y));
                assert!(d < 0.5, "box {d} m from the bumper");
                let (gx, gy) = task.destination.centre();
                let to_goal = (gy - r.pose.y).atan2(gx - r.pose.x);
                push_ticks += 1;
                if (r.pose.theta - to_goal).cos() > 0.9 {
                    push_aligned += 1;
                }
            }
        }
    }
    assert!(
        push_aligned * 10 >= push_ticks * 9,
        "{push_aligned} of {push_ticks}"
    );
    // Search sees the box first, then Approach; boxes are relative poses.
    let first_box = sim
        .observations
        .iter()
        .zip(&sim.truth)
        .find(|(o, _)| o.detections.iter().any(|d| d.kind == ObjectKind::Box));
    let (_, t) = first_box.unwrap();
    assert!(matches!(
        t.action,
        Hypothesis::Approach | Hypothesis::Search
    ));
    // Docked robots end in the base.
    let last = run.frames.last().unwrap();
    for r in &last.robots {
        assert!(task.base.contains(r.pose.x, r.pose.y));
    }
    // Laser and sonar shapes.
    let o = &sim.observations[0];
    assert_eq!(o.laser.as_ref().unwrap().len(), 181);
    assert_eq!(o.sonar.as_ref().unwrap().len(), 16);
    assert!(sim
        .observations
        .iter()
        .all(|o| o.first_non_finite().is_none()));
    // Odometry starts exact and drifts.
    let first = sim.observations[0].pose.unwrap();
    assert_eq!(first, run.frames[0].robots[0].odom);
    assert_eq!(run.frames[0].robots[0].odom, run.frames[0].robots[0].pose);
    let lf = &run.frames.last().unwrap().robots[0];
    assert!(lf.odom.distance(&lf.pose) > 0.0);
}

#[test]
fn determinism_and_seed_variation() {
    let a = simulate(&SimConfig::trial(2, 11)).unwrap();
    let b = simulate(&SimConfig::trial(2, 11)).unwrap();
    assert_eq!(a, b);
    let c = simulate(&SimConfig::trial(2, 12)).unwrap();
    assert_eq!(a.observations.len(), c.observations.len());
    assert_ne!(a.observations, c.observations);
    assert_ne!(a.truth, c.truth);
    let free = simulate(&SimConfig::default()).unwrap();
    assert_eq!(free, simulate(&SimConfig::default()).unwrap());
    assert_ne!(
        free,
        simulate(&SimConfig {
            seed: 1,
            ..SimConfig::default()
        })
        .unwrap()
    );
}

#[test]
fn untimed_run_ends_after_docking() {
    let run = run(&SimConfig::default()).unwrap();
    let seqs = action_sequences(&run.simulation.truth);
    assert_eq!(seqs.len(), 2);
    let n = run.frames.len();
    // Everyone docked, and the last dock happened 4 ticks before the end.
    let docked_at: Vec<usize> = (0..2)
        .map(|i| {
            run.frames
                .iter()
                .position(|f| f.robots[i].phase == Phase::Docked)
                .unwrap()
        })
        .collect();
    assert_eq!(docked_at.iter().max().copied(), Some(n - 4));
    let t0 = run.simulation.observations[0].t_ns;
    assert_eq!(t0, DEFAULT_START_NS);
    let t_last = run.simulation.observations.last().unwrap().t_ns;
    assert_eq!(t_last - t0, (n as i64 - 1) * DEFAULT_TICK_NS);
}

#[test]
fn truth_csv_round_trip_of_a_run() {
    let sim = simulate(&SimConfig::trial(4, 3)).unwrap();
    let mut buf = Vec::new();
    write_truth_csv(&mut buf, &sim.truth).unwrap();
    assert!(buf.starts_with(b"robot,t_ns,action,group\n"));
    assert_eq!(read_truth_csv(&buf[..]).unwrap(), sim.truth);
    // Segment ids: unique per robot except the shared push.
    let mut owners: BTreeMap<&str, std::collections::BTreeSet<&str>> = BTreeMap::new();
    for r in &sim.truth {
        owners.entry(&r.group).or_default().insert(&r.robot);
    }
    for (g, o) in owners {
        if g.starts_with("push-") {
            assert_eq!(o.len(), 2);
        } else {
            assert_eq!(o.len(), 1);
            assert!(g.starts_with(o.iter().next().unwrap()));
        }
    }
}

#[test]
fn larger_team_completes() {
    let start = Instant::now();
    let cfg = SimConfig::team(20, 10, 3);
    let run = run(&cfg).unwrap();
    let sim = &run.simulation;
    let counts = per_robot_counts(sim);
    assert_eq!(counts.len(), 20);
    assert!(sim
        .observations
        .windows(2)
        .all(|w| (w[0].t_ns, &w[0].robot) < (w[1].t_ns, &w[1].robot)));
    let n = run.frames.len();
    assert!(counts.values().all(|&c| c == n));
    let push_groups: std::collections::BTreeSet<&str> = sim
        .truth
        .iter()
        .filter(|r| r.action == Hypothesis::Push)
        .map(|r| r.group.as_str())
        .collect();
    assert_eq!(push_groups.len(), 10);
    assert!(run
        .box_moves
        .iter()
        .all(|m| m.contacts >= 2 && m.pushing == 2));
    let last = run.frames.last().unwrap();
    for b in &last.boxes {
        assert!(sim.task.destination.contains(b.x, b.y));
    }
    for r in &last.robots {
        assert!(sim.task.base.contains(r.pose.x, r.pose.y));
    }
    assert_eq!(simulate(&cfg).unwrap(), run.simulation);
    eprintln!(
        "20 robots, 10 boxes: {n} ticks, twice, in {:?}",
        start.elapsed()
    );
}

#[test]
fn extra_robots_search_then_dock() {
    let run = run(&SimConfig::team(3, 1, 2)).unwrap();
    let seqs = action_sequences(&run.simulation.truth);
    assert_eq!(seqs["r3"], vec![Hypothesis::Search, Hypothesis::Dock]);
}

#[test]
fn a_run_can_be_tuned_to_any_length_like_a_trial() {
    for seed in 0..3 {
        let cfg = SimConfig {
            observations: Some(270),
            seed,
            ..SimConfig::default()
        };
        let sim = simulate(&cfg).unwrap();
        let counts = per_robot_counts(&sim);
        assert!(
            counts.values().all(|&c| c == 270),
            "seed {seed}: {counts:?}"
        );
        let seqs = action_sequences(&sim.truth);
        assert_eq!(seqs["r1"].first(), Some(&Hypothesis::Search));
        assert_eq!(seqs["r1"].last(), Some(&Hypothesis::Dock));
    }
    let too_short = SimConfig {
        observations: Some(10),
        ..SimConfig::default()
    };
    assert!(matches!(
        simulate(&too_short),
        Err(SimError::Variation { .. })
    ));
}

#[test]
fn a_team_delivers_its_boxes_in_turn() {
    for seed in 0..4 {
        let mut cfg = SimConfig::team(3, 1, seed);
        cfg.variation.later_boxes = 2;
        let run = run(&cfg).unwrap_or_else(|e| panic!("seed {seed}: {e}"));
        let sim = &run.simulation;
        // Each box is pushed once, jointly by both pushers, one after another; between
        // pushes the pushers search again, or go straight for a box one of them saw.
        let seqs = action_sequences(&sim.truth);
        use Hypothesis::{Dock, Push};
        for r in ["r1", "r2"] {
            let s = &seqs[r];
            let pushes = s.iter().filter(|&&h| h == Push).count();
            assert_eq!(pushes, 3, "seed {seed} {r}: {s:?}");
            let last_push = s.iter().rposition(|&h| h == Push).unwrap();
            assert_eq!(&s[last_push + 1..], [Dock], "seed {seed} {r}: {s:?}");
            assert!(!s[..last_push].contains(&Dock), "seed {seed} {r}: {s:?}");
        }
        let mut groups: Vec<&str> = Vec::new();
        for row in sim.truth.iter().filter(|r| r.action == Push) {
            if groups.last() != Some(&row.group.as_str()) {
                groups.push(&row.group);
            }
        }
        groups.dedup();
        let mut sorted = groups.clone();
        sorted.sort_unstable();
        sorted.dedup();
        assert_eq!(
            sorted,
            ["push-box1", "push-box2", "push-box3"],
            "seed {seed}"
        );
        assert_eq!(
            groups.len(),
            3,
            "seed {seed}: pushes interleave: {groups:?}"
        );
        let last = run.frames.last().unwrap();
        assert_eq!(last.boxes.len(), 3);
        for b in &last.boxes {
            assert!(sim.task.destination.contains(b.x, b.y), "seed {seed}");
        }
        assert!(run
            .box_moves
            .iter()
            .all(|m| m.contacts >= 2 && m.pushing == 2));
    }
}

#[test]
fn a_waiting_mate_idles_in_the_base_until_the_box_is_found() {
    for seed in 0..4 {
        let mut cfg = SimConfig::team(2, 1, seed);
        cfg.variation.waiting_mate = true;
        let run = run(&cfg).unwrap();
        let sim = &run.simulation;
        let seqs = action_sequences(&sim.truth);
        use Hypothesis::{Approach, Idle, Search};
        let (waiter, finder) = if seqs["r1"][0] == Idle {
            ("r1", "r2")
        } else {
            ("r2", "r1")
        };
        assert_eq!(seqs[waiter][..2], [Idle, Approach], "seed {seed}");
        assert_eq!(seqs[finder][0], Search, "seed {seed}");
        // It waits where it started, in the base, until its mate has seen the box.
        let idx = usize::from(waiter == "r2");
        let waited = run
            .frames
            .iter()
            .take_while(|f| f.robots[idx].phase == Phase::Idle)
            .count();
        assert!(waited > 20, "seed {seed}: {waited} ticks");
        for f in &run.frames[..waited] {
            let p = f.robots[idx].pose;
            assert!(sim.task.base.contains(p.x, p.y), "seed {seed}: {p:?}");
        }
    }
}

#[test]
fn rejects_bad_configs() {
    assert!(matches!(
        simulate(&SimConfig::trial(5, 0)),
        Err(SimError::UnknownTrial { trial: 5 })
    ));
    assert!(matches!(
        simulate(&SimConfig::team(3, 2, 0)),
        Err(SimError::TeamSize { .. })
    ));
    assert!(matches!(
        simulate(&SimConfig::team(2, 0, 0)),
        Err(SimError::TeamSize { .. })
    ));
    assert!(matches!(
        simulate(&SimConfig {
            tick_ns: 0,
            ..SimConfig::default()
        }),
        Err(SimError::BadTick { .. })
    ));
    assert!(matches!(
        simulate(&SimConfig {
            start_ns: i64::MAX - 10,
            ..SimConfig::default()
        }),
        Err(SimError::TimeOverflow { .. })
    ));
}
