//! Tests of fleets, many teams in one arena: the site layout, that teams of one
//! site meet and part while teams of different sites stay apart, that every push is
//! one two-robot coalition and extra robots never push, and that the task map
//! holds every team's areas. The 1000-robot fleet is checked on its motion only
//! (rendering a thousand robots' sensors takes longer than a unit test should);
//! sensors are checked on a smaller fleet. Distances here are computed by brute
//! force (a sweep over y), not with the simulator's own index.
#![allow(clippy::unwrap_used, reason = "tests may unwrap")]

use super::engine::Phase;
use super::scenario::Role;
use super::world::{arena_height, band_centre_y, site_of, BAND_HEIGHT_M, SITE_PATTERN};
use super::{motion, run, simulate, truth, Motion, SimConfig, SimError};
use jointplan_schemas::{Hypothesis, ObjectKind};
use std::collections::{BTreeMap, BTreeSet};
use std::time::Instant;

/// Pairs `(i, j)`, `i < j`, of robots closer than `radius_m` at some tick.
fn close_pairs(m: &Motion, radius_m: f64) -> BTreeSet<(usize, usize)> {
    let mut pairs = BTreeSet::new();
    let mut by_y: Vec<usize> = Vec::new();
    for f in &m.frames {
        by_y.clear();
        by_y.extend(0..f.robots.len());
        by_y.sort_by(|&a, &b| f.robots[a].pose.y.total_cmp(&f.robots[b].pose.y));
        for (k, &i) in by_y.iter().enumerate() {
            let p = f.robots[i].pose;
            for &j in &by_y[k + 1..] {
                let q = f.robots[j].pose;
                if q.y - p.y >= radius_m {
                    break;
                }
                if p.distance(&q) < radius_m {
                    pairs.insert((i.min(j), i.max(j)));
                }
            }
        }
    }
    pairs
}

/// The band of each robot.
fn bands(m: &Motion) -> Vec<usize> {
    m.scenario.robots.iter().map(|r| r.band).collect()
}

#[test]
fn sites_follow_the_pattern_and_keep_the_first_bands_in_place() {
    let sites: Vec<usize> = (0..12).map(site_of).collect();
    assert_eq!(sites, [0, 0, 0, 1, 2, 2, 3, 4, 4, 5, 5, 5]);
    // One to three boxes: the stacked arena of old, bands 12 m apart.
    for m in 0..3 {
        assert_eq!(band_centre_y(m), BAND_HEIGHT_M * m as f64 + 6.0);
    }
    assert_eq!(arena_height(1), 12.0);
    assert_eq!(arena_height(3), 36.0);
    // Band 3 is a site of its own, one empty band's height further north.
    assert_eq!(band_centre_y(3), 54.0);
    assert_eq!(arena_height(4), 60.0);
    for m in 1..600 {
        let gap = band_centre_y(m) - band_centre_y(m - 1);
        let same_site = site_of(m) == site_of(m - 1);
        assert_eq!(gap, if same_site { 12.0 } else { 24.0 }, "band {m}");
    }
    let per_cycle: usize = SITE_PATTERN.iter().sum();
    assert_eq!(site_of(per_cycle), SITE_PATTERN.len());
    assert_eq!(site_of(499) + 1, 278);
}

#[test]
fn thousand_robot_fleet_is_mostly_separate_teams() {
    let start = Instant::now();
    let cfg = SimConfig::team(1000, 500, 1);
    let m = motion(&cfg).unwrap();
    let n = m.frames.len();
    let band_of = bands(&m);
    // About 200 s of event time at 0.5 s.
    assert!((300..=600).contains(&n), "{n} ticks");

    // One shared truth group per coalition: push-boxN is band N's two pushers.
    let ids: Vec<String> = m.scenario.robots.iter().map(|r| r.id.clone()).collect();
    let order: Vec<usize> = (0..ids.len()).collect();
    let times: Vec<i64> = (0..n as i64).collect();
    let rows = truth::truth_rows(&ids, &m.frames, &times, &order);
    assert_eq!(rows.len(), 1000 * n);
    let mut groups: BTreeMap<&str, BTreeSet<&str>> = BTreeMap::new();
    for r in rows.iter().filter(|r| r.action == Hypothesis::Push) {
        groups.entry(&r.group).or_default().insert(&r.robot);
    }
    assert_eq!(groups.len(), 500);
    for (b, plan) in m.scenario.bands.iter().enumerate() {
        let want: BTreeSet<&str> = plan.pushers.iter().map(|&p| ids[p].as_str()).collect();
        assert_eq!(groups[format!("push-box{}", b + 1).as_str()], want);
    }

    // Teams are mostly apart: robots closer than 3 m are far fewer than all pairs,
    // yet more than the coalitions, and robots of different sites never come
    // within 10 m.
    let close = close_pairs(&m, 3.0);
    let coalitions: BTreeSet<(usize, usize)> = m
        .scenario
        .bands
        .iter()
        .map(|b| {
            (
                b.pushers[0].min(b.pushers[1]),
                b.pushers[0].max(b.pushers[1]),
            )
        })
        .collect();
    assert!(coalitions.is_subset(&close));
    let all_pairs = 1000 * 999 / 2;
    assert!(
        close.len() > coalitions.len(),
        "{} close pairs",
        close.len()
    );
    assert!(close.len() * 100 < all_pairs, "{} close pairs", close.len());
    // Teams of one site meet: neighbouring bands' robots pass within 3 m.
    let meetings: BTreeSet<(usize, usize)> = close
        .iter()
        .map(|&(i, j)| (band_of[i], band_of[j]))
        .filter(|(a, b)| a != b)
        .collect();
    for &(a, b) in &meetings {
        assert_eq!(site_of(a), site_of(b), "bands {a} and {b} met");
        assert_eq!(a.abs_diff(b), 1);
    }
    let adjacent = (1..500).filter(|&k| site_of(k) == site_of(k - 1)).count();
    assert!(
        meetings.len() * 5 >= adjacent && meetings.len() < adjacent,
        "{} of {adjacent} neighbouring teams met",
        meetings.len()
    );
    let far = close_pairs(&m, 10.0);
    assert!(far
        .iter()
        .all(|&(i, j)| site_of(band_of[i]) == site_of(band_of[j])));

    // Staggered: at some tick one pair pushes while another robot still searches.
    assert!(m.frames.iter().any(|f| {
        f.robots.iter().any(|r| r.phase == Phase::Push)
            && f.robots.iter().any(|r| r.phase == Phase::Search)
    }));

    // The task map holds every team: starts and final spots in the base, boxes
    // from the search area to the destination, and the areas do not overlap.
    let task = &m.scenario.world.task;
    assert!(task.base.x_max < task.search.x_min && task.search.x_max < task.destination.x_min);
    let first = &m.frames[0];
    let last = &m.frames[n - 1];
    for f in [first, last] {
        assert!(f
            .robots
            .iter()
            .all(|r| task.base.contains(r.pose.x, r.pose.y)));
    }
    assert!(first.boxes.iter().all(|b| task.search.contains(b.x, b.y)));
    assert!(last
        .boxes
        .iter()
        .all(|b| task.destination.contains(b.x, b.y)));
    assert!(m
        .scenario
        .bands
        .iter()
        .all(|b| task.destination.contains(b.goal.0, b.goal.1)));
    eprintln!(
        "1000 robots: {n} ticks, {} pairs within 3 m ({} coalitions), {} of {adjacent} \
         neighbouring teams met, in {:?}",
        close.len(),
        coalitions.len(),
        meetings.len(),
        start.elapsed()
    );
}

#[test]
fn extra_robots_search_and_never_push() {
    let m = motion(&SimConfig::team(33, 10, 4)).unwrap();
    let extras: Vec<usize> = (0..33)
        .filter(|&i| m.scenario.robots[i].role == Role::Extra)
        .collect();
    assert_eq!(extras.len(), 13);
    for &i in &extras {
        let mut seq: Vec<Hypothesis> = Vec::new();
        for f in &m.frames {
            let a = f.robots[i].phase.action();
            if seq.last() != Some(&a) {
                seq.push(a);
            }
        }
        assert_eq!(seq, [Hypothesis::Search, Hypothesis::Dock], "r{}", i + 1);
    }
}

#[test]
fn fleet_robots_see_robots_of_their_own_site_only() {
    let start = Instant::now();
    let run = run(&SimConfig::team(60, 24, 2)).unwrap();
    let sim = &run.simulation;
    let band_of: Vec<usize> = run.scenario.robots.iter().map(|r| r.band).collect();
    let index = |id: &str| id[1..].parse::<usize>().unwrap() - 1;
    let mut sightings = 0;
    for o in &sim.observations {
        let me = index(&o.robot);
        for d in o.detections.iter().filter(|d| d.kind == ObjectKind::Robot) {
            let other = index(&d.object_id);
            assert_eq!(site_of(band_of[me]), site_of(band_of[other]));
            sightings += 1;
        }
    }
    assert!(sightings > 0, "no robot saw another");
    eprintln!(
        "60 robots: {sightings} sightings of robots, in {:?}",
        start.elapsed()
    );
}

#[test]
fn rejects_fleets_of_bad_size() {
    for (robots, boxes) in [
        (1000, 1001),
        (1000, 200),
        (0, 0),
        (1, 1),
        (usize::MAX, 1000),
    ] {
        assert!(
            matches!(
                simulate(&SimConfig::team(robots, boxes, 0)),
                Err(SimError::TeamSize { .. })
            ),
            "{robots} robots, {boxes} boxes"
        );
    }
}
