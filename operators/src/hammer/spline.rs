//! Clamped cubic splines from the robot's pose to a target, and pure-pursuit steering
//! along them: how an inverse model turns "go there" into `(v, ω)`.

use jointplan_schemas::{Command, Pose2};

use crate::odometry::wrap_angle;

/// A clamped cubic (Hermite) spline in the plane.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ClampedCubic {
    p0: (f64, f64),
    m0: (f64, f64),
    p1: (f64, f64),
    m1: (f64, f64),
}

impl ClampedCubic {
    /// The spline leaving `from` along its heading and arriving at `to` with heading
    /// `arrive_heading` (clamped end tangents, both scaled by the chord length).
    pub fn new(from: Pose2, to: (f64, f64), arrive_heading: f64) -> Self {
        let chord = (to.0 - from.x).hypot(to.1 - from.y).max(1e-9);
        let (s0, c0) = from.theta.sin_cos();
        let (s1, c1) = arrive_heading.sin_cos();
        Self {
            p0: (from.x, from.y),
            m0: (c0 * chord, s0 * chord),
            p1: to,
            m1: (c1 * chord, s1 * chord),
        }
    }

    /// The point at parameter `u` in [0, 1].
    pub fn at(&self, u: f64) -> (f64, f64) {
        let u2 = u * u;
        let u3 = u2 * u;
        let h00 = 2.0 * u3 - 3.0 * u2 + 1.0;
        let h10 = u3 - 2.0 * u2 + u;
        let h01 = -2.0 * u3 + 3.0 * u2;
        let h11 = u3 - u2;
        (
            h00 * self.p0.0 + h10 * self.m0.0 + h01 * self.p1.0 + h11 * self.m1.0,
            h00 * self.p0.1 + h10 * self.m0.1 + h01 * self.p1.1 + h11 * self.m1.1,
        )
    }

    /// The first point along the spline at least `distance` from its start (by arc
    /// length, sampled in 32 steps), or the end point.
    pub fn lookahead(&self, distance: f64) -> (f64, f64) {
        let mut travelled = 0.0;
        let mut prev = self.p0;
        for i in 1..=32 {
            let p = self.at(f64::from(i) / 32.0);
            travelled += (p.0 - prev.0).hypot(p.1 - prev.1);
            if travelled >= distance {
                return p;
            }
            prev = p;
        }
        self.p1
    }
}

/// Steering limits used by inverse models.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Steering {
    /// Lookahead distance along the path, m.
    pub lookahead_m: f64,
    /// Rotational speed limit, rad/s.
    pub omega_max: f64,
}

/// Pure pursuit of the spline from `pose` to `target`: the command that follows it at
/// cruise speed `v`. Turns on the spot when the lookahead point is behind the robot.
pub fn follow(
    pose: Pose2,
    target: (f64, f64),
    arrive_heading: f64,
    v: f64,
    s: Steering,
) -> Command {
    let dist = (target.0 - pose.x).hypot(target.1 - pose.y);
    let path = ClampedCubic::new(pose, target, arrive_heading);
    let look = path.lookahead(s.lookahead_m.min(dist));
    let alpha = wrap_angle((look.1 - pose.y).atan2(look.0 - pose.x) - pose.theta);
    if alpha.abs() > std::f64::consts::FRAC_PI_2 {
        return Command {
            v: 0.0,
            omega: s.omega_max.copysign(alpha),
        };
    }
    let ell = (look.0 - pose.x).hypot(look.1 - pose.y).max(1e-6);
    let omega = (2.0 * v * alpha.sin() / ell).clamp(-s.omega_max, s.omega_max);
    Command { v, omega }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spline_is_clamped_at_both_ends() {
        let s = ClampedCubic::new(Pose2::new(0.0, 0.0, 0.0), (4.0, 2.0), 1.0);
        assert_eq!(s.at(0.0), (0.0, 0.0));
        let end = s.at(1.0);
        assert!((end.0 - 4.0).abs() < 1e-12 && (end.1 - 2.0).abs() < 1e-12);
        // Leaves along the heading (+x): a small step moves mostly in x.
        let p = s.at(0.01);
        assert!(p.0 > 0.0 && p.1.abs() < p.0);
    }

    #[test]
    fn follow_turns_towards_a_target_on_the_left() {
        let st = Steering {
            lookahead_m: 0.6,
            omega_max: 1.0,
        };
        let c = follow(Pose2::new(0.0, 0.0, 0.0), (2.0, 2.0), 1.5, 0.4, st);
        assert!(c.omega > 0.0 && c.v > 0.0);
        let behind = follow(Pose2::new(0.0, 0.0, 0.0), (-2.0, 0.1), 3.0, 0.4, st);
        assert_eq!(behind.v, 0.0);
    }
}
