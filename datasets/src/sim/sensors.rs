//! What each robot logs at each tick, rendered from the true world state after the
//! run: odometry pose, motor command, joystick, camera detections, laser and sonar.
//!
//! - **Camera**: fiducial markers within 2 m and ±45° of the heading, not hidden by
//!   a wall, another robot or a box; about 4 % of sightings are missed. Boxes are
//!   reported as a noisy `RelativePose` (the marker frame in the robot frame), robots,
//!   the base and landmarks as a noisy `RangeBearing`.
//! - **Laser**: 181 beams at 1° steps from −90° to +90° about the heading, cast from
//!   0.1 m ahead of the centre against walls, posts, other robots (circles) and boxes
//!   (squares); 8 m maximum, `f32::INFINITY` beyond; 1 cm noise.
//! - **Sonar**: 16 transducers every 22.5° on a 0.2 m ring, each the nearest of
//!   three rays over a 15° cone; 5 m maximum, `f32::INFINITY` beyond.
//! - **Joystick**: the command normalised by the top speeds, plus a little noise.
//!
//! Each robot has its own noise stream, so the rendering is deterministic and
//! independent of the order robots are rendered in.
//!
//! Each frame's robots and boxes are filed in [`YBuckets`] strips, and walls and
//! markers in the world's own; every sensor reads only the candidates near it and
//! then applies the same exact test as before, in the same (ascending) order, so
//! a fleet renders in time linear in its size and the noise streams are drawn
//! exactly as an all-pairs rendering would draw them.

use super::buckets::YBuckets;
use super::engine::{Frame, BOX_HALF_M, CAMERA_HALF_FOV, CAMERA_RANGE_M};
use super::robot::{OMEGA_MAX, ROBOT_RADIUS_M, V_MAX};
use super::scenario::{stream_id, Scenario, STREAM_SENSE};
use super::world::{
    add_scaled, dist, ray_circle, segment_hits_circle, sub, unit, wrap_angle, Seg, P2,
    POST_RADIUS_M, QUERY_MARGIN_M,
};
use crate::rng::Rng;
use jointplan_schemas::{Detection, Joystick, Measurement, ObjectKind, Observation, Pose2};
use std::f64::consts::{FRAC_PI_2, PI};

/// Number of laser beams.
pub(crate) const LASER_BEAMS: usize = 181;
/// Laser range, m.
pub(crate) const LASER_MAX_M: f64 = 8.0;
/// Number of sonar transducers.
pub(crate) const SONAR_COUNT: usize = 16;
/// Sonar range, m.
pub(crate) const SONAR_MAX_M: f64 = 5.0;
const LASER_AHEAD_M: f64 = 0.1;
const SONAR_RING_M: f64 = 0.2;
const SONAR_HALF_CONE: f64 = 7.5 * std::f64::consts::PI / 180.0;
const DETECTION_MISS: f64 = 0.04;

/// Obstacles near one robot at one tick, for ray casting.
struct Scene {
    walls: Vec<Seg>,
    circles: Vec<(P2, f64)>,
}

impl Scene {
    /// The 181 laser ranges from `o` for a robot heading `theta`, noise-free.
    ///
    /// Each obstacle is tested only against the beams inside the angle it subtends,
    /// which is what keeps rendering cheap.
    fn laser_scan(&self, o: P2, theta: f64) -> Vec<f64> {
        let step = PI / (LASER_BEAMS - 1) as f64;
        let first = theta - FRAC_PI_2;
        let (s, c) = step.sin_cos();
        let mut dirs = Vec::with_capacity(LASER_BEAMS);
        let mut d = unit(first);
        for _ in 0..LASER_BEAMS {
            dirs.push(d);
            d = (d.0 * c - d.1 * s, d.0 * s + d.1 * c);
        }
        let mut best = vec![f64::INFINITY; LASER_BEAMS];
        // Beams whose angle relative to the heading lies in [lo, hi], one beam of margin.
        let beams = |lo: f64, hi: f64| -> std::ops::Range<usize> {
            let k0 = ((lo + FRAC_PI_2) / step).floor() - 1.0;
            let k1 = ((hi + FRAC_PI_2) / step).ceil() + 1.0;
            let k0 = k0.clamp(0.0, LASER_BEAMS as f64) as usize;
            let k1 = (k1 + 1.0).clamp(0.0, LASER_BEAMS as f64) as usize;
            k0..k1.max(k0)
        };
        let rel = |p: P2| -> f64 {
            let v = sub(p, o);
            wrap_angle(v.1.atan2(v.0) - theta)
        };
        for w in &self.walls {
            let (r1, r2) = (rel(w.a), rel(w.b));
            let (lo, hi) = (r1.min(r2), r1.max(r2));
            let spans = if hi - lo <= PI {
                [beams(lo, hi), 0..0]
            } else {
                [beams(hi, PI), beams(-PI, lo)]
            };
            for k in spans.into_iter().flatten() {
                if let Some(t) = w.ray(o, dirs[k]) {
                    best[k] = best[k].min(t);
                }
            }
        }
        for &(centre, r) in &self.circles {
            let d = dist(centre, o);
            let half = if d > r { (r / d).asin() } else { PI };
            let mid = rel(centre);
            for k in beams(mid - half, mid + half) {
                if let Some(t) = ray_circle(o, dirs[k], centre, r) {
                    best[k] = best[k].min(t);
                }
            }
        }
        for b in &mut best {
            if *b > LASER_MAX_M {
                *b = f64::INFINITY;
            }
        }
        best
    }

    fn cast(&self, o: P2, theta: f64, max_m: f64) -> f64 {
        let d = unit(theta);
        let mut best = f64::INFINITY;
        for w in &self.walls {
            if let Some(t) = w.ray(o, d) {
                best = best.min(t);
            }
        }
        for &(c, r) in &self.circles {
            if let Some(t) = ray_circle(o, d, c, r) {
                best = best.min(t);
            }
        }
        if best > max_m {
            f64::INFINITY
        } else {
            best
        }
    }
}

/// The four sides of a box.
fn box_sides(p: &Pose2) -> [Seg; 4] {
    let u = unit(p.theta);
    let n = (-u.1, u.0);
    let c = (p.x, p.y);
    let corner = |a: f64, b: f64| add_scaled(add_scaled(c, u, a * BOX_HALF_M), n, b * BOX_HALF_M);
    let (p1, p2, p3, p4) = (
        corner(1.0, 1.0),
        corner(-1.0, 1.0),
        corner(-1.0, -1.0),
        corner(1.0, -1.0),
    );
    [
        Seg::new(p1, p2),
        Seg::new(p2, p3),
        Seg::new(p3, p4),
        Seg::new(p4, p1),
    ]
}

/// Where one frame's robots and boxes are, for neighbour queries.
struct FrameIndex<'f> {
    frame: &'f Frame,
    robots: YBuckets,
    boxes: YBuckets,
}

impl<'f> FrameIndex<'f> {
    fn new(scen: &Scenario, frame: &'f Frame) -> Self {
        let (y0, y1) = (scen.world.task.bounds.y_min, scen.world.task.bounds.y_max);
        Self {
            frame,
            robots: YBuckets::points(y0, y1, frame.robots.iter().map(|r| r.pose.y)),
            boxes: YBuckets::points(y0, y1, frame.boxes.iter().map(|b| b.y)),
        }
    }

    /// Robot indices, ascending, among them every robot within `reach` of y.
    fn robots_near(&self, y: f64, reach: f64, out: &mut Vec<usize>) {
        let reach = reach + QUERY_MARGIN_M;
        self.robots.sorted(y - reach, y + reach, out);
    }

    /// Box indices, ascending, among them every box within `reach` of y.
    fn boxes_near(&self, y: f64, reach: f64, out: &mut Vec<usize>) {
        let reach = reach + QUERY_MARGIN_M;
        self.boxes.sorted(y - reach, y + reach, out);
    }
}

/// Reused candidate lists.
#[derive(Default)]
struct Scratch {
    walls: Vec<usize>,
    robots: Vec<usize>,
    markers: Vec<usize>,
    boxes: Vec<usize>,
}

/// Renders every robot's observations, tick by tick, robots in `order`.
pub(crate) fn render(
    scen: &Scenario,
    frames: &[Frame],
    times_ns: &[i64],
    order: &[usize],
) -> Vec<Observation> {
    let mut rngs: Vec<Rng> = (0..scen.robots.len())
        .map(|i| Rng::stream(scen.seed, stream_id(STREAM_SENSE, i)))
        .collect();
    let mut out = Vec::with_capacity(frames.len() * order.len());
    let mut sc = Scratch::default();
    // Laser-scene reach: other robots, posts and boxes up to this far count, m.
    let scene_reach = LASER_MAX_M + 1.0;
    for (frame, &t_ns) in frames.iter().zip(times_ns) {
        let fi = FrameIndex::new(scen, frame);
        for &i in order {
            let (Some(me), Some(rng), Some(plan)) =
                (frame.robots.get(i), rngs.get_mut(i), scen.robots.get(i))
            else {
                continue;
            };
            let mut obs = Observation::new(plan.id.clone(), t_ns);
            obs.pose = Some(me.odom);
            obs.command = Some(me.cmd);
            obs.joystick = Some(Joystick {
                forward: (me.cmd.v / V_MAX + rng.gaussian(0.0, 0.01)).clamp(-1.0, 1.0),
                turn: (me.cmd.omega / OMEGA_MAX + rng.gaussian(0.0, 0.01)).clamp(-1.0, 1.0),
            });
            obs.detections = detections(scen, &fi, i, rng, &mut sc);

            let pos = (me.pose.x, me.pose.y);
            scen.world.walls_near(pos, LASER_MAX_M + 0.5, &mut sc.walls);
            let mut walls: Vec<Seg> = sc
                .walls
                .iter()
                .filter_map(|&w| scen.world.walls.get(w))
                .copied()
                .collect();
            let mut circles = Vec::new();
            fi.robots_near(pos.1, scene_reach, &mut sc.robots);
            for &j in &sc.robots {
                let Some(other) = frame.robots.get(j) else {
                    continue;
                };
                let c = (other.pose.x, other.pose.y);
                if j != i && dist(c, pos) < scene_reach {
                    circles.push((c, ROBOT_RADIUS_M));
                }
            }
            scen.world
                .marker_candidates(pos, scene_reach, &mut sc.markers);
            for m in sc.markers.iter().filter_map(|&k| scen.world.markers.get(k)) {
                if m.on_post && dist(m.pos, pos) < scene_reach {
                    circles.push((m.pos, POST_RADIUS_M));
                }
            }
            fi.boxes_near(pos.1, scene_reach, &mut sc.boxes);
            for b in sc.boxes.iter().filter_map(|&k| frame.boxes.get(k)) {
                if dist((b.x, b.y), pos) < scene_reach {
                    walls.extend(box_sides(b));
                }
            }
            let scene = Scene { walls, circles };

            let origin = me.pose.transform_point(LASER_AHEAD_M, 0.0);
            let laser = scene
                .laser_scan(origin, me.pose.theta)
                .into_iter()
                .map(|r| {
                    if r.is_finite() {
                        (r + rng.gaussian(0.0, 0.01)).max(0.02) as f32
                    } else {
                        f32::INFINITY
                    }
                })
                .collect();
            obs.laser = Some(laser);
            let sonar_scene = Scene {
                walls: scene
                    .walls
                    .iter()
                    .filter(|w| w.distance(pos) <= SONAR_MAX_M + SONAR_RING_M)
                    .copied()
                    .collect(),
                circles: scene
                    .circles
                    .iter()
                    .filter(|(c, r)| dist(*c, pos) <= SONAR_MAX_M + SONAR_RING_M + r)
                    .copied()
                    .collect(),
            };
            let sonar = (0..SONAR_COUNT)
                .map(|k| {
                    let a = me.pose.theta + k as f64 * std::f64::consts::TAU / SONAR_COUNT as f64;
                    let o = add_scaled(pos, unit(a), SONAR_RING_M);
                    let r = [-SONAR_HALF_CONE, 0.0, SONAR_HALF_CONE]
                        .iter()
                        .map(|da| sonar_scene.cast(o, a + da, SONAR_MAX_M))
                        .fold(f64::INFINITY, f64::min);
                    if r.is_finite() {
                        (r + rng.gaussian(0.0, 0.02 + 0.01 * r)).max(0.02) as f32
                    } else {
                        f32::INFINITY
                    }
                })
                .collect();
            obs.sonar = Some(sonar);
            out.push(obs);
        }
    }
    out
}

/// Whether robot `i` sees `target` in the indexed frame; `skip_robot` / `skip_box`
/// is the target itself.
fn sees(
    scen: &Scenario,
    fi: &FrameIndex<'_>,
    i: usize,
    target: P2,
    skip_robot: Option<usize>,
    skip_box: Option<usize>,
) -> Option<(f64, f64)> {
    let frame = fi.frame;
    let me = frame.robots.get(i)?.pose;
    let pos = (me.x, me.y);
    let d = sub(target, pos);
    let r = d.0.hypot(d.1);
    if !(1e-6..=CAMERA_RANGE_M).contains(&r) {
        return None;
    }
    let bearing = wrap_angle(d.1.atan2(d.0) - me.theta);
    if bearing.abs() > CAMERA_HALF_FOV || !scen.world.line_of_sight(pos, target) {
        return None;
    }
    // Anything that hides the target lies within its radius of the sight line.
    let (lo, hi) = (pos.1.min(target.1), pos.1.max(target.1));
    let mid = 0.5 * (lo + hi);
    let robot_reach = 0.5 * (hi - lo) + ROBOT_RADIUS_M + QUERY_MARGIN_M;
    let robot_hides = fi
        .robots
        .candidates(mid - robot_reach, mid + robot_reach)
        .any(|j| {
            j != i
                && Some(j) != skip_robot
                && frame.robots.get(j).is_some_and(|o| {
                    segment_hits_circle(pos, target, (o.pose.x, o.pose.y), ROBOT_RADIUS_M)
                })
        });
    let box_reach = 0.5 * (hi - lo) + BOX_HALF_M + QUERY_MARGIN_M;
    let box_hides = fi
        .boxes
        .candidates(mid - box_reach, mid + box_reach)
        .any(|j| {
            Some(j) != skip_box
                && frame
                    .boxes
                    .get(j)
                    .is_some_and(|b| segment_hits_circle(pos, target, (b.x, b.y), BOX_HALF_M))
        });
    (!robot_hides && !box_hides).then_some((r, bearing))
}

fn detections(
    scen: &Scenario,
    fi: &FrameIndex<'_>,
    i: usize,
    rng: &mut Rng,
    sc: &mut Scratch,
) -> Vec<Detection> {
    let frame = fi.frame;
    let mut out = Vec::new();
    let Some(me) = frame.robots.get(i).map(|r| r.pose) else {
        return out;
    };
    fi.boxes_near(me.y, CAMERA_RANGE_M, &mut sc.boxes);
    for &j in &sc.boxes {
        let Some(b) = frame.boxes.get(j) else {
            continue;
        };
        if sees(scen, fi, i, (b.x, b.y), None, Some(j)).is_none() || rng.chance(DETECTION_MISS) {
            continue;
        }
        let d = sub((b.x, b.y), (me.x, me.y));
        let (s, c) = me.theta.sin_cos();
        out.push(Detection {
            object_id: format!("box{}", j + 1),
            kind: ObjectKind::Box,
            measurement: Measurement::RelativePose {
                x: c * d.0 + s * d.1 + rng.gaussian(0.0, 0.02),
                y: -s * d.0 + c * d.1 + rng.gaussian(0.0, 0.02),
                theta: wrap_angle(b.theta - me.theta + rng.gaussian(0.0, 0.03)),
            },
        });
    }
    let mut range_bearing = |id: &str, kind: ObjectKind, hit: Option<(f64, f64)>, rng: &mut Rng| {
        if let Some((r, b)) = hit {
            if !rng.chance(DETECTION_MISS) {
                out.push(Detection {
                    object_id: id.to_string(),
                    kind,
                    measurement: Measurement::RangeBearing {
                        range_m: r + rng.gaussian(0.0, 0.01 + 0.01 * r),
                        bearing_rad: wrap_angle(b + rng.gaussian(0.0, 0.015)),
                    },
                });
            }
        }
    };
    fi.robots_near(me.y, CAMERA_RANGE_M, &mut sc.robots);
    for &j in &sc.robots {
        let Some(other) = frame.robots.get(j) else {
            continue;
        };
        if j == i {
            continue;
        }
        let hit = sees(scen, fi, i, (other.pose.x, other.pose.y), Some(j), None);
        if let Some(plan) = scen.robots.get(j) {
            range_bearing(&plan.id, ObjectKind::Robot, hit, rng);
        }
    }
    scen.world
        .marker_candidates((me.x, me.y), CAMERA_RANGE_M, &mut sc.markers);
    for m in sc.markers.iter().filter_map(|&k| scen.world.markers.get(k)) {
        let hit = sees(scen, fi, i, m.pos, None, None);
        range_bearing(&m.id, m.kind, hit, rng);
    }
    out
}

#[cfg(test)]
#[allow(clippy::unwrap_used, reason = "tests may unwrap")]
mod tests {
    use super::*;

    #[test]
    fn box_sides_close() {
        let s = box_sides(&Pose2::new(1.0, 2.0, 0.3));
        for k in 0..4 {
            assert!(dist(s[k].b, s[(k + 1) % 4].a) < 1e-12);
        }
        let scene = Scene {
            walls: s.to_vec(),
            circles: vec![],
        };
        let r = scene.cast((0.0, 2.0), 0.0, 8.0);
        assert!(r > 0.6 && r < 0.75, "{r}");
        assert!(scene
            .cast((0.0, 2.0), std::f64::consts::PI, 8.0)
            .is_infinite());
    }

    #[test]
    fn culled_scan_matches_brute_force() {
        let mut rng = Rng::seed_from_u64(9);
        let world = super::super::world::World::new(1);
        for _ in 0..200 {
            let o = (rng.uniform(0.5, 19.5), rng.uniform(0.5, 11.5));
            let theta = rng.uniform(-4.0, 4.0);
            let mut walls = world.walls.clone();
            walls.extend(box_sides(&Pose2::new(
                rng.uniform(8.0, 14.0),
                rng.uniform(2.0, 10.0),
                rng.uniform(-1.0, 1.0),
            )));
            let circles = vec![
                ((rng.uniform(0.0, 20.0), rng.uniform(0.0, 12.0)), 0.25),
                ((rng.uniform(0.0, 20.0), rng.uniform(0.0, 12.0)), 0.08),
            ];
            let scene = Scene { walls, circles };
            let fast = scene.laser_scan(o, theta);
            for (k, &r) in fast.iter().enumerate() {
                let a = theta + (k as f64 - 90.0).to_radians();
                let slow = scene.cast(o, a, LASER_MAX_M);
                assert!(
                    (r.is_infinite() && slow.is_infinite()) || (r - slow).abs() < 1e-9,
                    "beam {k}: {r} vs {slow}"
                );
            }
        }
    }
}
