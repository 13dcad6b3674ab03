//! Client-side command shaping, as libfranka does it before every send: a first-order
//! low-pass filter (`franka/lowpass_filter.h`, 100 Hz by default), then rate limiting to the
//! robot's velocity, acceleration and jerk limits (`franka/rate_limiting.h`): the Panda's on
//! FCI 5, the FR3's on FCI 10. Plain arrays,
//! no allocation.

use advice_urdf::Chain;

use crate::DOF;

/// The limits a command is shaped to: one robot's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// Cartesian: translation (m/s, m/s^2, m/s^3), then rotation (rad/s, rad/s^2, rad/s^3).
    pub cartesian: [[f64; 3]; 2],
    /// Joint velocity limits (rad/s).
    pub joint_velocity: [f64; DOF],
    /// Joint acceleration limits (rad/s^2).
    pub joint_acceleration: [f64; DOF],
    /// Joint jerk limits (rad/s^3).
    pub joint_jerk: [f64; DOF],
}

/// The Panda's (libfranka 0.9, FCI 5).
pub const PANDA: Limits = Limits {
    cartesian: [[1.7, 13.0, 6500.0], [2.5, 25.0, 12500.0]],
    joint_velocity: [2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61],
    joint_acceleration: [15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0],
    joint_jerk: [7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0],
};

/// The FR3's (libfranka 0.18-0.21, FCI 10): Cartesian 3 m/s, 9 m/s^2, 4500 m/s^3 and
/// 2.5 rad/s, 17 rad/s^2, 8500 rad/s^3; joints 10 rad/s^2 and 5000 rad/s^3 (here also within
/// the Panda's, since the arm driven may be a Panda model).
pub const FR3: Limits = Limits {
    cartesian: [[3.0, 9.0, 4500.0], [2.5, 17.0, 8500.0]],
    joint_velocity: [2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61],
    joint_acceleration: [10.0, 7.5, 10.0, 10.0, 10.0, 10.0, 10.0],
    joint_jerk: [5000.0, 3750.0, 5000.0, 5000.0, 5000.0, 5000.0, 5000.0],
};

/// How far before a joint's position limit the joint velocity commands brake to rest (rad).
const BRAKE_MARGIN: f64 = 0.005;

/// libfranka's limits are met with a safety margin; a command is scaled into 99 % of them.
const MARGIN: f64 = 0.99;

fn lowpass(dt: f64, cutoff: f64, last: f64, x: f64) -> f64 {
    let gain = dt / (dt + 1.0 / (2.0 * std::f64::consts::PI * cutoff));
    gain * x + (1.0 - gain) * last
}

/// Limits the change from `last` towards `target` (a vector of `N` components, limited as one
/// norm) given the last acceleration `acc`, as libfranka's `limitRate`: the jerk is bounded,
/// then the acceleration by a bound that shrinks as the velocity nears its limit (so the
/// approach to the limit needs no jerk beyond the bound), then integrated.
fn limit_norm<const N: usize>(
    dt: f64,
    [vmax, amax, jmax]: [f64; 3],
    target: [f64; N],
    last: &mut [f64; N],
    acc: &mut [f64; N],
) -> [f64; N] {
    let (vmax, amax, jmax) = (vmax * MARGIN, amax * MARGIN, jmax * MARGIN);
    let norm = |v: &[f64; N]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
    let scale_into = |v: &mut [f64; N], max: f64| {
        let n = norm(v);
        if n > max {
            let s = max / n;
            v.iter_mut().for_each(|x| *x *= s);
        }
    };
    let mut jerk: [f64; N] = std::array::from_fn(|i| ((target[i] - last[i]) / dt - acc[i]) / dt);
    scale_into(&mut jerk, jmax);
    let mut a: [f64; N] = std::array::from_fn(|i| acc[i] + jerk[i] * dt);
    let speed = norm(last);
    let safe = ((jmax / amax) * (vmax - speed)).clamp(0.0, amax);
    // Speeding up is bounded by the safe acceleration; slowing down by the plain limit.
    let along: f64 = if speed > 0.0 {
        a.iter().zip(last.iter()).map(|(x, v)| x * v).sum::<f64>() / speed
    } else {
        norm(&a)
    };
    scale_into(&mut a, if along > 0.0 { safe.max(0.0) } else { amax });
    let v: [f64; N] = std::array::from_fn(|i| last[i] + a[i] * dt);
    *acc = a;
    *last = v;
    v
}

/// Shapes twists: low-pass, then translation and rotation rate limits.
#[derive(Debug, Clone)]
pub struct CartesianLimiter {
    limits: [[f64; 3]; 2],
    dt: f64,
    cutoff: f64,
    rate_limit: bool,
    filtered: [f64; 6],
    last: [[f64; 3]; 2],
    acc: [[f64; 3]; 2],
}

impl CartesianLimiter {
    /// A limiter to `limits` for period `dt` (s), filter cutoff (Hz; >= 1000: off), limits
    /// on or off.
    pub fn new(limits: &Limits, dt: f64, cutoff: f64, rate_limit: bool) -> Self {
        Self {
            limits: limits.cartesian,
            dt,
            cutoff,
            rate_limit,
            filtered: [0.0; 6],
            last: [[0.0; 3]; 2],
            acc: [[0.0; 3]; 2],
        }
    }

    /// Back to rest (a motion starts from zero velocity).
    pub fn reset(&mut self) {
        self.filtered = [0.0; 6];
        self.last = [[0.0; 3]; 2];
        self.acc = [[0.0; 3]; 2];
    }

    /// The twist to send for the desired `twist`.
    pub fn next(&mut self, twist: &[f64; 6]) -> [f64; 6] {
        for i in 0..6 {
            self.filtered[i] = if self.cutoff < 1000.0 {
                lowpass(self.dt, self.cutoff, self.filtered[i], twist[i])
            } else {
                twist[i]
            };
        }
        if !self.rate_limit {
            return self.filtered;
        }
        let lin = [self.filtered[0], self.filtered[1], self.filtered[2]];
        let ang = [self.filtered[3], self.filtered[4], self.filtered[5]];
        let l = limit_norm(
            self.dt,
            self.limits[0],
            lin,
            &mut self.last[0],
            &mut self.acc[0],
        );
        let a = limit_norm(
            self.dt,
            self.limits[1],
            ang,
            &mut self.last[1],
            &mut self.acc[1],
        );
        [l[0], l[1], l[2], a[0], a[1], a[2]]
    }
}

/// Shapes joint velocities: low-pass, per-joint rate limits, and braking before the
/// position limits of `chain`.
#[derive(Debug, Clone)]
pub struct JointLimiter {
    limits: Limits,
    dt: f64,
    cutoff: f64,
    rate_limit: bool,
    filtered: [f64; DOF],
    last: [f64; DOF],
    acc: [f64; DOF],
}

impl JointLimiter {
    /// A limiter to `limits` for period `dt`, filter cutoff (Hz), limits on or off.
    pub fn new(limits: &Limits, dt: f64, cutoff: f64, rate_limit: bool) -> Self {
        Self {
            limits: *limits,
            dt,
            cutoff,
            rate_limit,
            filtered: [0.0; DOF],
            last: [0.0; DOF],
            acc: [0.0; DOF],
        }
    }

    /// Starts from the measured velocity `dq`.
    pub fn reset(&mut self, dq: &[f64; DOF]) {
        self.filtered = *dq;
        self.last = *dq;
        self.acc = [0.0; DOF];
    }

    /// The joint velocities to send for the desired `dq` at joint positions `q`.
    pub fn next(&mut self, dq: &[f64; DOF], q: &[f64; DOF], chain: &Chain) -> [f64; DOF] {
        let mut out = [0.0; DOF];
        for i in 0..DOF {
            self.filtered[i] = if self.cutoff < 1000.0 {
                lowpass(self.dt, self.cutoff, self.filtered[i], dq[i])
            } else {
                dq[i]
            };
            let mut target = self.filtered[i];
            if !self.rate_limit {
                out[i] = target;
                continue;
            }
            // Brake in time for the position limits, at half the acceleration limit and
            // stopping 5 mrad short of them (a robot's velocity tracking lags the command):
            // |v| <= sqrt(2 (a / 2) d).
            let j = &chain.joints[i];
            let amax = 0.5 * self.limits.joint_acceleration[i] * MARGIN;
            let room_up = (j.upper - BRAKE_MARGIN - q[i]).max(0.0);
            let room_down = (q[i] - j.lower - BRAKE_MARGIN).max(0.0);
            target = target
                .min((2.0 * amax * room_up).sqrt())
                .max(-(2.0 * amax * room_down).sqrt());
            let mut last = [self.last[i]];
            let mut acc = [self.acc[i]];
            let l = &self.limits;
            let limits = [
                l.joint_velocity[i],
                l.joint_acceleration[i],
                l.joint_jerk[i],
            ];
            out[i] = limit_norm(self.dt, limits, [target], &mut last, &mut acc)[0];
            self.last[i] = last[0];
            self.acc[i] = acc[0];
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_step_in_twist_is_smoothed_within_the_limits() {
        let mut l = CartesianLimiter::new(&PANDA, 0.001, 100.0, true);
        let (mut last, mut acc) = ([0.0f64; 6], [0.0f64; 6]);
        let mut out = [0.0; 6];
        for _ in 0..2000 {
            out = l.next(&[5.0, 0.0, 0.0, 0.0, 0.0, 10.0]);
            let a: [f64; 6] = std::array::from_fn(|i| (out[i] - last[i]) / 0.001);
            let j: [f64; 6] = std::array::from_fn(|i| (a[i] - acc[i]) / 0.001);
            assert!(
                out[0] <= 1.7 + 1e-9 && a[0].abs() <= 13.0 + 1e-6 && j[0].abs() <= 6500.0 + 1e-3
            );
            assert!(out[5] <= 2.5 + 1e-9 && a[5].abs() <= 25.0 + 1e-6);
            (last, acc) = (out, a);
        }
        assert!(
            (out[0] - 1.7 * MARGIN).abs() < 1e-6,
            "settles at the velocity limit: {}",
            out[0]
        );
        // Off: the command passes unchanged.
        let mut off = CartesianLimiter::new(&PANDA, 0.001, 1000.0, false);
        assert_eq!(
            off.next(&[5.0, 0.0, 0.0, 0.0, 0.0, 10.0]),
            [5.0, 0.0, 0.0, 0.0, 0.0, 10.0]
        );
    }

    #[test]
    fn the_lowpass_has_libfrankas_gain() {
        let g = 0.001 / (0.001 + 1.0 / (2.0 * std::f64::consts::PI * 100.0));
        assert!((lowpass(0.001, 100.0, 0.0, 1.0) - g).abs() < 1e-12);
        assert!((g - 0.3859).abs() < 1e-3);
    }
}
