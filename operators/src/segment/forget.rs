//! Forgetting what no input still to come can reach, and sealing it.
//!
//! With `SegmentParams::retain_ms`, an input still to come has a time at most that
//! far before the last re-clustering's horizon. What lies further back than such an
//! input could unsettle is read by no later re-clustering: after each re-clustering
//! the segmenter drops it and seals it (see the module docs of
//! [`segment`](super)).

use super::segmenter::Segmenter;
use super::window::{window_of, LinkCache, Window};

impl Segmenter {
    /// Forgets what no input still to come can change, after a re-clustering with
    /// horizon `horizon_ms` (later inputs have times after it, and reach at most
    /// `SegmentParams::retain_ms` before it).
    ///
    /// An input at `t` unsettles the window before its own (see `unsettle`), whose
    /// relabel reads from a margin before that window's start, and a step going on
    /// reads the tick just before; a reopened window re-clusters its own ticks,
    /// sightings and events. So everything before that margin, for the earliest `t`
    /// still possible, is read by no later re-clustering: the settled ticks there (all
    /// but the last of each robot), the sightings and the events are dropped. Their
    /// steps and tallies were emitted and stay as they are. Nothing is forgotten
    /// without windows, or before windows are settled. Returns the new seal: no
    /// assignment of a tick before it changes any more (window `s`'s start; what is
    /// emitted is emitted from there on).
    pub(super) fn forget(&mut self, horizon_ms: i64) -> Option<i64> {
        let (Some(retain), Some(w), Some(t0)) = (
            self.params.retain_ms,
            self.params.window_ms.filter(|&w| w > 0),
            self.origin_ms,
        ) else {
            return None;
        };
        let (retain, w) = (
            i64::try_from(retain).unwrap_or(i64::MAX),
            i64::try_from(w).unwrap_or(i64::MAX),
        );
        let reach_ns = horizon_ms.saturating_sub(retain).saturating_mul(1_000_000);
        // The window an input at `reach_ns` would unsettle, at most the first one not
        // settled (read whole by every relabel).
        let s = (window_of(reach_ns, w, t0) - 1).min(self.settled as i64);
        if s <= 0 {
            return None;
        }
        let keep_ns = Window::of(s, w, t0)
            .start_ns
            .saturating_sub(self.margin_ns());
        // An input from the next window on unsettles window `s` at most.
        let reach_from = Window::of(s + 1, w, t0).start_ns;
        if self.forgotten_ns.is_some_and(|f| f >= reach_from) {
            return None;
        }
        self.forgotten_ns = Some(reach_from);
        for track in self.robots.values_mut() {
            // The last tick before `keep_ns` stays: a step may go on from it.
            let cut = track.ticks.partition_point(|t| t.0 < keep_ns);
            let d = cut.saturating_sub(1).min(track.settled.len());
            if d > 0 {
                track.ticks.drain(..d);
                track.rows.drain(..d);
                track.assigned.drain(..d);
                track.classes.drain(..d);
                track.settled.drain(..d);
                self.stats.ticks_forgotten += d as u64;
            }
            track.early.retain(|&t, _| t >= keep_ns);
        }
        for o in self.orphans.values_mut() {
            o.retain(|&t, _| t >= keep_ns);
        }
        for sightings in self.objects.values_mut() {
            let d = sightings.partition_point(|o| o.0 < keep_ns);
            sightings.drain(..d);
        }
        self.objects.retain(|_, s| !s.is_empty());
        let d = self.events.partition_point(|e| e.t_ns < keep_ns);
        if d > 0 {
            // The links made of them go too (rare: once per window settled).
            self.events.drain(..d);
            self.link_cache = LinkCache::default();
        }
        Some(Window::of(s, w, t0).start_ns)
    }
}
