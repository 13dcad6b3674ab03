//! The safety filter: the last word before the driver.
//!
//! Per control tick it turns a desired end-effector twist into one that is finite, within a
//! velocity bound, reached with bounded acceleration and jerk (so commands start and end at zero
//! velocity and acceleration, as the Franka's Cartesian interface demands), and that does not
//! leave the workspace box. Limits are per axis: the Panda's Cartesian limits (1.7 m/s,
//! 13 m/s^2, 6500 m/s^3; 2.5 rad/s, 25 rad/s^2, 12500 rad/s^3) tightened by the config.

use serde::{Deserialize, Serialize};

/// The Panda's translational limits: velocity, acceleration, jerk.
pub const PANDA_TRANSLATION: [f64; 3] = [1.7, 13.0, 6500.0];
/// The Panda's rotational limits.
pub const PANDA_ROTATION: [f64; 3] = [2.5, 25.0, 12500.0];

/// The `[safety]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SafetyConfig {
    /// Largest speed per axis (m/s).
    pub max_velocity: f64,
    /// Largest acceleration per axis (m/s^2).
    pub max_acceleration: f64,
    /// Largest jerk per axis (m/s^3).
    pub max_jerk: f64,
    /// Largest angular speed per axis (rad/s).
    pub max_angular_velocity: f64,
    /// Largest angular acceleration per axis (rad/s^2).
    pub max_angular_acceleration: f64,
    /// Largest angular jerk per axis (rad/s^3).
    pub max_angular_jerk: f64,
    /// Lower corner of the box the TCP must stay in (m).
    pub workspace_low: [f64; 3],
    /// Upper corner of that box.
    pub workspace_high: [f64; 3],
}

impl SafetyConfig {
    /// Checks each limit against the Panda's and the box's corners.
    pub fn validate(&self) -> Result<(), String> {
        let checks = [
            (
                "safety.max_velocity",
                self.max_velocity,
                PANDA_TRANSLATION[0],
            ),
            (
                "safety.max_acceleration",
                self.max_acceleration,
                PANDA_TRANSLATION[1],
            ),
            ("safety.max_jerk", self.max_jerk, PANDA_TRANSLATION[2]),
            (
                "safety.max_angular_velocity",
                self.max_angular_velocity,
                PANDA_ROTATION[0],
            ),
            (
                "safety.max_angular_acceleration",
                self.max_angular_acceleration,
                PANDA_ROTATION[1],
            ),
            (
                "safety.max_angular_jerk",
                self.max_angular_jerk,
                PANDA_ROTATION[2],
            ),
        ];
        for (key, value, max) in checks {
            if !(value > 0.0 && value <= max) {
                return Err(format!(
                    "config field `{key}` = {value} is out of range: allowed (0, {max}] (the Panda's limit)"
                ));
            }
        }
        if !self
            .workspace_low
            .iter()
            .zip(&self.workspace_high)
            .all(|(l, h)| l < h)
        {
            return Err(format!(
                "`safety.workspace_low` {:?} must be below `safety.workspace_high` {:?} on every axis",
                self.workspace_low, self.workspace_high
            ));
        }
        Ok(())
    }
}

/// Where the filter is in its life.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// Passing (filtered) commands.
    Running,
    /// Ramping to rest; desired commands are ignored.
    Stopping,
    /// At rest after a stop.
    Stopped,
}

/// What the filter did to one command.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Intervention {
    /// The desired command held NaN or infinity (replaced by zero).
    pub non_finite: bool,
    /// Some component was cut by the velocity bound.
    pub velocity: bool,
    /// Some component was cut at the workspace box.
    pub workspace: bool,
}

/// The filter's state: the twist and its rate of change it last commanded.
#[derive(Debug, Clone)]
pub struct SafetyFilter {
    config: SafetyConfig,
    dt: f64,
    v: [f64; 6],
    a: [f64; 6],
    phase: Phase,
    /// Commands that held NaN or infinity, since start.
    pub rejected: u64,
}

impl SafetyFilter {
    /// A filter at rest for control period `dt`.
    pub fn new(config: SafetyConfig, dt: f64) -> Self {
        Self {
            config,
            dt,
            v: [0.0; 6],
            a: [0.0; 6],
            phase: Phase::Running,
            rejected: 0,
        }
    }

    /// The last commanded twist.
    pub fn velocity(&self) -> [f64; 6] {
        self.v
    }

    /// The phase.
    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// Starts ramping to rest: from now on the output goes to zero with bounded acceleration
    /// and jerk, whatever is desired.
    pub fn stop(&mut self) {
        if self.phase == Phase::Running {
            self.phase = Phase::Stopping;
        }
    }

    /// Back to running from rest (a new start ramps up from zero by construction).
    pub fn restart(&mut self) {
        self.phase = Phase::Running;
    }

    fn limits(&self, axis: usize) -> (f64, f64, f64) {
        let c = &self.config;
        if axis < 3 {
            (c.max_velocity, c.max_acceleration, c.max_jerk)
        } else {
            (
                c.max_angular_velocity,
                c.max_angular_acceleration,
                c.max_angular_jerk,
            )
        }
    }

    /// The twist to command this tick, for a `desired` twist with the TCP at `position`.
    pub fn filter(&mut self, desired: &[f64; 6], position: &[f64; 3]) -> ([f64; 6], Intervention) {
        let mut info = Intervention::default();
        let mut target = *desired;
        if !target.iter().all(|x| x.is_finite()) || !position.iter().all(|x| x.is_finite()) {
            info.non_finite = true;
            self.rejected += 1;
            target = [0.0; 6];
        }
        if self.phase != Phase::Running {
            target = [0.0; 6];
        }
        for i in 0..6 {
            let (vmax, amax, _) = self.limits(i);
            if target[i].abs() > vmax {
                info.velocity = true;
                target[i] = target[i].clamp(-vmax, vmax);
            }
            if i < 3 && position[i].is_finite() {
                // Never move out of the box; approach its walls no faster than one can brake.
                let brake = 0.5 * amax;
                let up =
                    (2.0 * brake * (self.config.workspace_high[i] - position[i]).max(0.0)).sqrt();
                let down =
                    (2.0 * brake * (position[i] - self.config.workspace_low[i]).max(0.0)).sqrt();
                let cut = target[i].clamp(-down, up);
                if cut != target[i] {
                    info.workspace = true;
                    target[i] = cut;
                }
            }
        }
        for i in 0..6 {
            let (vmax, amax, jmax) = self.limits(i);
            let error = target[i] - self.v[i];
            // The acceleration that still lets the jerk bound stop it on the target.
            let wanted = error.signum()
                * amax
                    .min((2.0 * jmax * error.abs()).sqrt())
                    .min(error.abs() / self.dt);
            let a = wanted
                .clamp(self.a[i] - jmax * self.dt, self.a[i] + jmax * self.dt)
                .clamp(-amax, amax);
            let v = (self.v[i] + a * self.dt).clamp(-vmax, vmax);
            self.a[i] = (v - self.v[i]) / self.dt;
            self.v[i] = v;
        }
        if self.phase == Phase::Stopping && self.v.iter().chain(&self.a).all(|x| x.abs() < 1e-9) {
            self.v = [0.0; 6];
            self.a = [0.0; 6];
            self.phase = Phase::Stopped;
        }
        (self.v, info)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use advice_policy::Rng;

    fn config() -> SafetyConfig {
        SafetyConfig {
            max_velocity: 0.5,
            max_acceleration: 5.0,
            max_jerk: 1000.0,
            max_angular_velocity: 1.0,
            max_angular_acceleration: 10.0,
            max_angular_jerk: 2000.0,
            workspace_low: [0.3, -0.3, 0.05],
            workspace_high: [0.7, 0.3, 0.5],
        }
    }

    /// Arbitrary policy outputs: huge, tiny, NaN, infinite, switching every tick.
    fn wild(rng: &mut Rng) -> f64 {
        match (rng.uniform() * 8.0) as u32 {
            0 => f64::NAN,
            1 => {
                if rng.uniform() < 0.5 {
                    f64::INFINITY
                } else {
                    f64::NEG_INFINITY
                }
            }
            2 => rng.range(-1e12, 1e12),
            3 => 0.0,
            _ => rng.range(-3.0, 3.0),
        }
    }

    #[test]
    fn commands_stay_within_limits_for_arbitrary_inputs() {
        let dt = 1e-3;
        let c = config();
        let mut rng = Rng::new(9);
        for _ in 0..200 {
            let mut f = SafetyFilter::new(c.clone(), dt);
            let mut p = [
                rng.range(0.3, 0.7),
                rng.range(-0.3, 0.3),
                rng.range(0.05, 0.5),
            ];
            let (mut v_prev, mut a_prev) = ([0.0; 6], [0.0; 6]);
            for tick in 0..2000 {
                let desired: [f64; 6] = std::array::from_fn(|_| wild(&mut rng));
                if tick == 1500 {
                    f.stop();
                }
                let (v, _) = f.filter(&desired, &p);
                for i in 0..6 {
                    let (vmax, amax, jmax) = f.limits(i);
                    let a = (v[i] - v_prev[i]) / dt;
                    assert!(
                        v[i].is_finite() && v[i].abs() <= vmax + 1e-12,
                        "v[{i}] = {}",
                        v[i]
                    );
                    assert!(a.abs() <= amax + 1e-6, "a[{i}] = {a}");
                    assert!(
                        (a - a_prev[i]).abs() / dt <= jmax * (1.0 + 1e-6) + 1e-3,
                        "jerk[{i}] = {}",
                        (a - a_prev[i]) / dt
                    );
                    a_prev[i] = a;
                }
                v_prev = v;
                for i in 0..3 {
                    p[i] += v[i] * dt;
                    assert!(
                        p[i] >= c.workspace_low[i] - 1e-3 && p[i] <= c.workspace_high[i] + 1e-3,
                        "left the box: {p:?}"
                    );
                }
            }
            assert_eq!(
                f.phase(),
                Phase::Stopped,
                "did not come to rest within 0.5 s of stop"
            );
            assert_eq!(f.velocity(), [0.0; 6]);
        }
    }

    #[test]
    fn starts_from_rest_and_tracks_a_steady_command() {
        let mut f = SafetyFilter::new(config(), 1e-3);
        let (v, _) = f.filter(&[0.2, 0.0, 0.0, 0.0, 0.0, 0.0], &[0.5, 0.0, 0.3]);
        assert!(
            v[0] > 0.0 && v[0] <= 1000.0 * 1e-6 + 1e-12,
            "first tick jumps to {}",
            v[0]
        );
        let mut v = v;
        for _ in 0..200 {
            v = f
                .filter(&[0.2, 0.0, 0.0, 0.0, 0.0, 0.0], &[0.5, 0.0, 0.3])
                .0;
        }
        assert!((v[0] - 0.2).abs() < 1e-9, "settled at {}", v[0]);
        let (_, info) = f.filter(&[f64::NAN; 6], &[0.5, 0.0, 0.3]);
        assert!(info.non_finite);
        assert_eq!(f.rejected, 1);
    }
}
