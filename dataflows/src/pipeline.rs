//! The plan pipeline: observations in, plan revisions out.
//!
//! ```text
//!  observations ──Validate (exchange by robot)──┬── rejected ─────────────────────────▶ counts
//!                                               └── ok ─Odometry+Memory─┬─Hammer─ coherences ┐
//!                                                                       ├─Events─ events ─────┤
//!                                                                       └── poses, objects ───┤
//!                                                            Segment (exchange to 0) ◀────────┘
//!                            tallies ((step, hypothesis), ±1) │ │ assignments ((robot, t), step)
//!                                                  count ◀────┘ │
//!                                                 │ confidences ((step, hypothesis), n)
//!                                 BuildPlan (exchange to 0) ◀── assignments, motion
//!                                                 │   (pose, speed, object at: coupling)
//!                                             revisions
//! ```
//!
//! Observations come in with their robot's [`RobotId`], given where the run first saw
//! the robot (`run`'s driver, into [`Handles::robots`]); from there on every key is
//! the id, and the names are looked up only for output. Per-robot operators use
//! `Pipeline` after the exchange at validation, so a robot's work stays on one worker. Timely times are milliseconds of event time; the data keep
//! their nanosecond stamps.

use std::cell::RefCell;
use std::rc::Rc;
use std::time::Instant;

use differential_dataflow::{AsCollection, VecCollection};
use jointplan_operators::confidence::confidence;
use jointplan_operators::events::Tag;
use jointplan_operators::hammer::{Hammer, HammerInput, Judgement};
use jointplan_operators::memory::{Memory, Perceived, Seen};
use jointplan_operators::odometry::Odometry;
use jointplan_operators::ordered::{InOrder, Then};
use jointplan_operators::plan::coupling::Motion;
use jointplan_operators::plan::{build_plan, PlanInput, PlanState};
use jointplan_operators::segment::{segment, SegKey, SegmentInput, SegmentStats, Tick};
use jointplan_operators::shared::Shared;
use jointplan_operators::validate::{Rejected, Validate};
use jointplan_schemas::{EntityNames, Observation, PoseRecord, Revision, RobotId, RobotNames};
use timely::dataflow::channels::pact::Pipeline;
use timely::dataflow::operators::core::{Concat, OkErr};
use timely::dataflow::operators::vec::{Broadcast, Map};
use timely::dataflow::StreamVec;

use crate::config::Config;

/// Shared handles a pipeline reports into.
#[derive(Clone, Debug)]
pub struct Handles {
    /// The plan operator's state: `borrow_mut().plan()` is the plan of every revision
    /// emitted so far (built when asked for, not kept up to date on every revision).
    pub plan: Rc<RefCell<PlanState>>,
    /// The segmenter's counters.
    pub stats: Rc<RefCell<SegmentStats>>,
    /// The robots' names by id: the source's driver gives the ids (on the worker that
    /// reads the input, worker 0, where the plan and the exports are gathered too).
    pub robots: Rc<RefCell<RobotNames>>,
    /// Every name the driver let in (robots' and detected objects'), by
    /// [`EntityId`](jointplan_schemas::EntityId): what names the exports' objects.
    pub entities: Rc<RefCell<EntityNames>>,
    /// When the run started.
    pub started: Instant,
}

impl Default for Handles {
    fn default() -> Self {
        Self {
            plan: Rc::new(RefCell::new(PlanState::default())),
            stats: Rc::new(RefCell::new(SegmentStats::default())),
            robots: Rc::new(RefCell::new(RobotNames::default())),
            entities: Rc::new(RefCell::new(EntityNames::default())),
            started: Instant::now(),
        }
    }
}

/// The streams a pipeline produces.
pub struct Outputs<'scope> {
    /// Plan revisions (on worker 0).
    pub revisions: StreamVec<'scope, u64, Revision>,
    /// Accepted observations, for counting.
    pub accepted: StreamVec<'scope, u64, (RobotId, Observation)>,
    /// Rejected observations with their reasons.
    pub rejected: StreamVec<'scope, u64, Rejected>,
    /// Poses, when exporting (nothing else reads them).
    pub poses: Option<StreamVec<'scope, u64, PoseRecord>>,
    /// Remembered objects (robot, tick time, object), when exporting;
    /// [`Seen::percept`] names them.
    pub percepts: Option<StreamVec<'scope, u64, (RobotId, i64, Seen)>>,
    /// Events (by ids: [`EventTable::event`](jointplan_operators::events::EventTable::event)
    /// names them).
    pub events: StreamVec<'scope, u64, Tag>,
    /// Coherences (robots by id: [`Judgement::named`] gives the records).
    pub coherences: StreamVec<'scope, u64, Judgement>,
    /// Assignments of ticks to plan steps.
    pub assignments: VecCollection<'scope, u64, (Tick, SegKey), isize>,
}

/// Wires the plan pipeline onto a stream of observations, each with its robot's id;
/// with `exports`, also the streams only exports read.
pub fn build<'scope>(
    observations: StreamVec<'scope, u64, (RobotId, Observation)>,
    config: &Config,
    handles: &Handles,
    exports: bool,
) -> Outputs<'scope> {
    let (accepted, rejected) = observations
        .validate()
        .ok_err::<Vec<(RobotId, Observation)>, (RobotId, Observation), Vec<Rejected>, Rejected, _>(
            |r| r,
        );

    // Odometry and short memory are one time-ordered operator: both are per robot and
    // see a time's ticks by time and robot, so Memory takes each pose as it is made
    // and the tick waits for the frontier once. Seven operators read each tick: they
    // share it rather than each copying it.
    let stages = Then::new(
        Odometry::new(config.odometry.clone()),
        Memory::new(config.memory.clone()),
    );
    let perceived: StreamVec<'scope, u64, Shared<Perceived>> = accepted
        .clone()
        .in_order("Odometry+Memory", Pipeline, stages)
        .map(Shared::new);
    let table = config.events.clone();
    let events = perceived.clone().flat_map(move |p| {
        let mut out = Vec::new();
        table.tag(&p, &mut out);
        out
    });
    // Each robot's ticks stay on its worker; what any robot sees of the task's objects
    // goes to every worker, so a robot's Approach may target what a teammate saw.
    let hammer_params = config.hammer.clone();
    let sightings = perceived
        .clone()
        .flat_map(move |p| {
            p.objects
                .iter()
                .filter(|q| q.in_view && hammer_params.is_task_object(q.kind))
                .map(|q| HammerInput::Sighting(p.id, p.entity, *q))
                .collect::<Vec<_>>()
        })
        .broadcast();
    // Each robot's first tick: its first pose goes to every worker (robots that set out
    // together are a team), its name to the plan. Memory emits a robot's ticks in time
    // order on the robot's worker, so the first one it emits is the robot's first.
    let mut started = std::collections::HashSet::new();
    let firsts = perceived.clone().flat_map(move |p| {
        started
            .insert(p.id)
            .then(|| (p.id, p.pose.robot.clone(), p.pose.pose()))
    });
    let starts = firsts
        .clone()
        .map(|(id, _, pose)| HammerInput::Start(id, pose))
        .broadcast();
    let names = firsts.map(|(id, name, _)| PlanInput::Name(id, name));
    let coherences: StreamVec<'scope, u64, Judgement> = perceived
        .clone()
        .map(HammerInput::Tick)
        .concat(sightings)
        .concat(starts)
        .in_order(
            "Hammer",
            Pipeline,
            Hammer::new(config.hammer.clone(), config.task.clone()),
        );
    // Built only to be exported: each would copy every tick's pose and remembered
    // objects, and step an operator per change of the frontier.
    let poses = exports.then(|| perceived.clone().map(|p| p.pose.clone()));
    let percepts = exports.then(|| {
        perceived.clone().flat_map(|p| {
            let (id, t_ns) = (p.id, p.pose.t_ns);
            p.objects.iter().map(|s| (id, t_ns, *s)).collect::<Vec<_>>()
        })
    });

    let object_kinds = config.segment.object_entities.clone();
    let segment_input = perceived
        .clone()
        .flat_map(move |p| {
            // The tick's pose, and the tracked objects in view.
            let (t_ns, observer) = (p.pose.t_ns, p.entity);
            let objects = p
                .objects
                .iter()
                .filter(|q| q.in_view && object_kinds.contains(&q.kind))
                .map(move |q| SegmentInput::Object {
                    t_ns,
                    observer,
                    seen: *q,
                });
            std::iter::once(SegmentInput::Pose(p.id, p.pose.clone()))
                .chain(objects)
                .collect::<Vec<_>>()
        })
        .concat(events.clone().map(SegmentInput::Event))
        .concat(coherences.clone().map(SegmentInput::Coherence));
    // The segmenter holds each tick's step and coherences (a revision flips one: see
    // `Coherence::revised`), so it tallies the coherent ticks per step itself.
    // No input reaches further back than a judgement does: what lies before that is
    // forgotten (a second over it for the ms rounding of times).
    let mut segment_params = config.segment.clone();
    segment_params.retain_ms = Some((config.hammer.reach_ns() / 1_000_000) as u64 + 1_000);
    let segmented = segment(segment_input, segment_params, Rc::clone(&handles.stats));
    let assignment_updates = segmented.assignments;
    let assignments = assignment_updates.clone().as_collection();
    let counts = confidence(segmented.tallies.as_collection());
    let coupling = config.coupling.clone();
    // An object's name goes to the plan once from each worker that remembers it, for
    // the evidence that names it (the plan applies a time's names before its motions;
    // a tick without names allocates nothing here).
    let motions = perceived.flat_map(move |p| {
        let motion = PlanInput::Motion(Motion::of(&p, &coupling));
        let names = p.named.clone().into_iter();
        std::iter::once(motion).chain(names.map(|(id, name)| PlanInput::ObjectName(id, name)))
    });
    *handles.plan.borrow_mut() =
        PlanState::with_max_gap(config.coupling.clone(), config.max_step_gap_ms);
    let revisions = build_plan(
        assignment_updates
            .map(PlanInput::Assign)
            .concat(segmented.sealed.map(PlanInput::Seal))
            .concat(motions)
            .concat(names),
        counts.inner,
        Rc::clone(&handles.plan),
        handles.started,
    );

    Outputs {
        revisions,
        accepted,
        rejected,
        poses,
        percepts,
        events,
        coherences,
        assignments,
    }
}
