//! Tuning a run to an exact number of ticks, as the four recorded trials require.
//!
//! Two knobs, turned one after the other, each on a part of the run that the other
//! does not touch:
//!
//! 1. **Search length.** Each finder walks its search route for `search_len_m`
//!    metres before it heads for the box. More walking delays the sighting, the
//!    approach, and the moment `P` the box reaches the destination, roughly by
//!    `1 / (v · tick)` ticks per metre. A safeguarded false-position search puts `P`
//!    within a tolerance of `target − dock time − 4`, where the dock time is
//!    measured once at the nominal docking speed.
//! 2. **Docking speed.** From the state at `P` (cloned, not re-run) the dock speed
//!    is bisected in 0.20..0.50 m/s until the last robot reaches its dock point
//!    between 6 and 2 ticks before the target. Docking time is continuous in the
//!    speed and nothing earlier depends on it, so this lands exactly.
//!
//! The remaining ticks are the slow final creep inside the base (still Dock). A seed
//! whose geometry cannot fit is reported as `None`; the caller then retries with a
//! derived seed.

use super::engine::{Engine, Knobs};
use super::scenario::Scenario;

/// The last robot docks at least this many ticks before the end.
const END_MARGIN_MIN: usize = 2;
/// ... and at most this many.
const END_MARGIN_MAX: usize = 6;
/// Where stage 1 aims inside that window.
const END_MARGIN_AIM: usize = 4;
/// Stage 1 accepts a push end this many ticks off its aim.
const PUSH_TOLERANCE: i64 = 18;
/// Docking speed range of stage 2, m/s.
const V_DOCK_MIN: f64 = 0.20;
const V_DOCK_MAX: f64 = 0.50;
/// Search lengths beyond this are not tried, m.
const SEARCH_LEN_MAX_M: f64 = 380.0;

/// A stage-1 evaluation: offset of the push end from its aim, and the engine there.
struct Eval<'s> {
    len_m: f64,
    diff: i64,
    engine: Option<Engine<'s>>,
}

/// Runs `scen` so that it logs exactly `target` ticks with every robot docked
/// before the end; returns the engine stopped after the last robot docked.
pub(crate) fn fit(scen: &Scenario, target: usize) -> Option<Engine<'_>> {
    let nominal = scen.v_dock_nominal;
    let run_push = |len_m: f64| -> Option<Engine<'_>> {
        let mut e = Engine::new(
            scen,
            Knobs {
                search_len_m: len_m,
                v_dock: nominal,
            },
        );
        e.run_until(target, |e| e.push_done_tick().is_some())
            .then_some(e)
    };

    let e0 = run_push(0.0)?;
    let p0 = e0.push_done_tick()?;
    let dock_ticks = {
        let mut e = e0.clone();
        e.run_until(p0 + 2000, |e| e.docked_all_tick().is_some())
            .then(|| e.docked_all_tick())??
            .saturating_sub(p0)
    };
    let aim = target as i64 - END_MARGIN_AIM as i64 - dock_ticks as i64;
    let base = if p0 as i64 >= aim - PUSH_TOLERANCE {
        e0
    } else {
        search_length(scen, aim, p0, &run_push)?
    };
    dock_speed(base, target)
}

/// Stage 1: a search length whose push end is within tolerance of `aim`.
fn search_length<'s>(
    scen: &'s Scenario,
    aim: i64,
    p0: usize,
    run_push: &dyn Fn(f64) -> Option<Engine<'s>>,
) -> Option<Engine<'s>> {
    let eval = |len_m: f64| -> Eval<'s> {
        match run_push(len_m) {
            Some(e) => match e.push_done_tick() {
                Some(p) => Eval {
                    len_m,
                    diff: p as i64 - aim,
                    engine: Some(e),
                },
                None => Eval {
                    len_m,
                    diff: i64::MAX / 4,
                    engine: None,
                },
            },
            None => Eval {
                len_m,
                diff: i64::MAX / 4,
                engine: None,
            },
        }
    };
    let finder_speed = scen
        .bands
        .first()
        .and_then(|b| b.pushers.get(b.finder))
        .and_then(|&i| scen.robots.get(i))
        .map_or(0.3, |r| r.v_search);
    let ticks_per_m = 1.0 / (finder_speed * scen.timing.tick_s()).max(1e-6);

    let mut lo = Eval {
        len_m: 0.0,
        diff: p0 as i64 - aim,
        engine: None,
    };
    let mut hi: Option<Eval<'s>> = None;
    // Expand from the low end with the slope estimate until the aim is bracketed.
    for _ in 0..8 {
        let step = ((-lo.diff) as f64 / ticks_per_m).max(1.0);
        let len_m = lo.len_m + step;
        if len_m > SEARCH_LEN_MAX_M {
            break;
        }
        let ev = eval(len_m);
        if ev.diff.abs() <= PUSH_TOLERANCE {
            return ev.engine;
        }
        if ev.diff < 0 {
            lo = ev;
        } else {
            hi = Some(ev);
            break;
        }
    }
    let mut hi = hi?;
    // Safeguarded false position between the bracket's ends.
    for _ in 0..16 {
        let w = hi.len_m - lo.len_m;
        if w < 0.02 {
            break;
        }
        let t = if hi.diff >= i64::MAX / 8 {
            0.5
        } else {
            (-lo.diff) as f64 / (hi.diff - lo.diff) as f64
        };
        let len_m = lo.len_m + w * t.clamp(0.15, 0.85);
        let ev = eval(len_m);
        if ev.diff.abs() <= PUSH_TOLERANCE {
            return ev.engine;
        }
        if ev.diff < 0 {
            lo = ev;
        } else {
            hi = ev;
        }
    }
    None
}

/// Stage 2: the docking speed that ends the run inside the margin window.
fn dock_speed(base: Engine<'_>, target: usize) -> Option<Engine<'_>> {
    let lo_end = target.checked_sub(END_MARGIN_MAX)?;
    let hi_end = target.checked_sub(END_MARGIN_MIN)?;
    let end_at = |v: f64| -> Option<(usize, Engine<'_>)> {
        let mut e = base.clone();
        e.set_knobs(Knobs {
            search_len_m: 0.0,
            v_dock: v,
        });
        if e.run_until(target, |e| e.docked_all_tick().is_some()) {
            e.docked_all_tick().map(|t| (t, e))
        } else {
            None
        }
    };
    let (fast_end, fast) = end_at(V_DOCK_MAX)?;
    if fast_end > hi_end {
        return None;
    }
    if fast_end >= lo_end {
        return Some(fast);
    }
    let (mut v_lo, mut v_hi) = (V_DOCK_MIN, V_DOCK_MAX);
    match end_at(V_DOCK_MIN) {
        Some((end, e)) if (lo_end..=hi_end).contains(&end) => return Some(e),
        Some((end, _)) if end < lo_end => return None,
        _ => {}
    }
    for _ in 0..40 {
        let v = 0.5 * (v_lo + v_hi);
        match end_at(v) {
            Some((end, e)) if (lo_end..=hi_end).contains(&end) => return Some(e),
            Some((end, _)) if end < lo_end => v_hi = v,
            _ => v_lo = v,
        }
        if v_hi - v_lo < 1e-6 {
            break;
        }
    }
    None
}
