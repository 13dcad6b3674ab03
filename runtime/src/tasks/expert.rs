//! Scripted demonstrators: a near-optimal expert for every task and, for peg2d, the paper's
//! suboptimal one (and its like for pick and place). Each is a [`Policy`] on the task's
//! observation, so a demonstration is exactly what a learned policy would see and do.

use advice_policy::noise::add_gaussian;
use advice_policy::{Policy, Rng};

use serde::{Deserialize, Serialize};

use super::task::{GRIPPER_MAX, Task, TaskConfig, TaskKind};

/// Which scripted demonstrator.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum ExpertKind {
    /// Near-optimal: the shortest safe path.
    Optimal,
    /// Peg2d and pick and place: lifts far too high, and pushes away from the optimal path
    /// where it passes (on pick and place, once it holds the object).
    Suboptimal,
}

/// The expert section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExpertConfig {
    /// Which demonstrator.
    pub kind: ExpertKind,
    /// Standard deviation of Gaussian noise added to each action component.
    pub noise: f64,
    /// Proportional gain (1/s) of the expert's position controller.
    pub gain: f64,
    /// Height (m) above the hole (pick and place: the goal) the suboptimal expert lifts the
    /// peg (the object) to.
    pub lift_height: f64,
    /// Suboptimal expert: how fast (action units) it pushes away from the hole (the goal)
    /// while it climbs.
    #[serde(default = "default_push_away")]
    pub push_away: f64,
    /// Peg tasks: the share of episodes (0-1) in which the demonstrator misses: it aims
    /// `miss_offset` beside the hole and pushes on the fixture there, failing the task.
    #[serde(default)]
    pub fail_share: f64,
    /// How far beside the hole's axis (m) a missing demonstrator aims.
    #[serde(default = "default_miss_offset")]
    pub miss_offset: f64,
    /// Peg tasks: the lateral error (m) below which the optimal expert stops hovering
    /// [`HOVER`] above the mouth and descends. The smaller it is, the longer it waits there,
    /// with its vertical action near 0, while its lateral error shrinks.
    #[serde(default = "default_align_tolerance")]
    pub align_tolerance: f64,
    /// The TCP start box of the demonstrator's episodes, low corner (m; empty: the task's
    /// `task.start_low`). Demonstrations from part of the start distribution: training and
    /// evaluation keep the task's box.
    #[serde(default)]
    pub start_low: Vec<f64>,
    /// Its high corner (empty: `task.start_high`).
    #[serde(default)]
    pub start_high: Vec<f64>,
    /// Pick and place: the box `[x, y]` the demonstrator's episodes place the cube in, low
    /// corner (empty: `task.pick.object_low`).
    #[serde(default)]
    pub object_low: Vec<f64>,
    /// Its high corner (empty: `task.pick.object_high`).
    #[serde(default)]
    pub object_high: Vec<f64>,
}

impl ExpertConfig {
    /// The task the demonstrations are recorded on: `task` with the start and object boxes
    /// of this section where it gives them.
    pub fn demo_task(&self, task: &TaskConfig) -> TaskConfig {
        let mut t = task.clone();
        let copy = |to: &mut [f64], from: &[f64]| {
            if from.len() == to.len() {
                to.copy_from_slice(from);
            }
        };
        copy(&mut t.start_low, &self.start_low);
        copy(&mut t.start_high, &self.start_high);
        copy(&mut t.pick.object_low, &self.object_low);
        copy(&mut t.pick.object_high, &self.object_high);
        t
    }
}

fn default_push_away() -> f64 {
    0.3
}

fn default_miss_offset() -> f64 {
    0.04
}

fn default_align_tolerance() -> f64 {
    0.001
}

/// Height (m) above the hole mouth at which the peg experts line up before descending.
const HOVER: f64 = 0.012;

/// The lateral distance (m) from the goal within which the suboptimal pick-and-place
/// demonstrator comes down: wider than its noise moves the object in a step, so that it does
/// not climb again on the way down.
const PICK_OVER_GOAL: f64 = 0.015;

/// A scripted demonstrator.
pub struct Expert {
    task: Task,
    kind: ExpertKind,
    config: ExpertConfig,
    rng: Rng,
    /// Where this episode's demonstrator thinks the hole is, beside the real one (m along x;
    /// 0 unless it misses this episode).
    miss: f64,
}

impl Expert {
    /// The expert of `config` for `task`; `seed` fixes its noise.
    pub fn new(task: Task, config: ExpertConfig, seed: u64) -> Self {
        Self {
            task,
            kind: config.kind,
            config,
            rng: Rng::new(seed),
            miss: 0.0,
        }
    }

    /// Whether this episode's demonstrator misses the hole on purpose (`expert.fail_share`).
    pub fn misses(&self) -> bool {
        self.miss != 0.0
    }

    /// P-control towards `error` (target minus current, m), as an action in [-1, 1].
    fn toward(&self, error: f64) -> f64 {
        (self.config.gain * error / self.task.config.max_speed).clamp(-1.0, 1.0)
    }

    /// Peg tasks: `d` is the tip minus the hole mouth, `[dx, dy, dz]`; returns the velocity action.
    fn peg(&self, d: [f64; 3]) -> [f64; 3] {
        let depth = self.task.config.peg.hole_depth;
        let lateral = d[0].abs().max(d[1].abs());
        let target_z = if lateral < self.config.align_tolerance || d[2] < -0.005 {
            -depth
        } else {
            HOVER
        };
        // Below the mouth but not over the hole (beside the fixture): rise before moving over.
        let (tx, ty) = if d[2] < 0.0 && lateral > self.task.config.peg.hole_half() {
            (d[0], d[1])
        } else {
            (0.0, 0.0)
        };
        [
            self.toward(tx - d[0]),
            self.toward(ty - d[1]),
            self.toward(target_z - d[2]),
        ]
    }

    /// The suboptimal peg2d demonstrator (the paper's Fig. 2): while it is not over the hole it
    /// first climbs to `lift_height` above the mouth, pushing away from the hole as it climbs,
    /// right through the region the optimal path crosses; then it moves over and descends.
    fn peg_suboptimal(&self, dx: f64, dz: f64) -> [f64; 2] {
        let lift = self.config.lift_height;
        // Over the hole's axis, or already in the hole: go (or stay) down.
        let in_hole = dz < 0.0 && dx.abs() < self.task.config.peg.hole_half();
        let over_hole = dx.abs() < 0.004 || in_hole;
        if over_hole && dz < lift + 0.01 {
            [
                self.toward(-dx),
                self.toward(-self.task.config.peg.hole_depth - dz),
            ]
        } else if dz < lift - 0.01 {
            // Away from the hole: the sign of dx is the side the peg is on.
            [self.config.push_away * dx.signum(), 1.0]
        } else {
            [self.toward(-dx), self.toward(lift - dz)]
        }
    }

    /// The suboptimal pick-and-place demonstrator's carry, peg2d's detour in 3-D: while the
    /// object it holds is not over the goal it first climbs to `lift_height` above the goal,
    /// pushing away from the goal as it climbs, then moves over and comes down. `to_goal` is
    /// the goal minus the object.
    fn carry_suboptimal(&self, to_goal: [f64; 3]) -> [f64; 3] {
        let lift = self.config.lift_height;
        let height = -to_goal[2];
        let lateral = to_goal[0].hypot(to_goal[1]);
        if lateral < PICK_OVER_GOAL && height < lift + 0.01 {
            to_goal.map(|e| self.toward(e))
        } else if height < lift - 0.01 {
            let away = self.config.push_away / lateral;
            [-to_goal[0] * away, -to_goal[1] * away, 1.0]
        } else {
            [
                self.toward(to_goal[0]),
                self.toward(to_goal[1]),
                self.toward(lift - height),
            ]
        }
    }

    fn pick(&self, obs: &[f64]) -> [f64; 4] {
        let side = self.task.config.pick.scene.object_side;
        let width = obs[6] * GRIPPER_MAX;
        let to_object = [obs[7], obs[8], obs[9]];
        let to_goal = [obs[10], obs[11], obs[12]];
        let lateral = to_object[0].hypot(to_object[1]);
        let holding = width < side + 0.004
            && width > side - 0.015
            && lateral < 0.015
            && to_object[2].abs() < 0.02;
        if holding {
            let [x, y, z] = match self.kind {
                ExpertKind::Optimal => to_goal.map(|e| self.toward(e)),
                ExpertKind::Suboptimal => self.carry_suboptimal(to_goal),
            };
            return [x, y, z, -1.0];
        }
        let at_object = lateral < 0.008 && to_object[2].abs() < 0.006;
        if at_object {
            return [0.0, 0.0, 0.0, -1.0];
        }
        // Line up above the object, then go down to it with the fingers open.
        let dz = if lateral < 0.01 {
            to_object[2]
        } else {
            to_object[2] + 0.05
        };
        [
            self.toward(to_object[0]),
            self.toward(to_object[1]),
            self.toward(dz),
            1.0,
        ]
    }
}

impl Policy for Expert {
    fn act(&mut self, obs: &[f64], action: &mut [f64]) {
        // A missing demonstrator's hole is `miss` beside the real one.
        let dx = obs[0] - self.miss;
        match (self.task.config.kind, self.kind) {
            (TaskKind::PegInsertion, _) => action.copy_from_slice(&self.peg([dx, obs[1], obs[2]])),
            (TaskKind::Peg2d, ExpertKind::Optimal) => {
                let a = self.peg([dx, 0.0, obs[1]]);
                action.copy_from_slice(&[a[0], a[2]]);
            }
            (TaskKind::Peg2d, ExpertKind::Suboptimal) => {
                action.copy_from_slice(&self.peg_suboptimal(dx, obs[1]))
            }
            (TaskKind::PickAndPlace, _) => action.copy_from_slice(&self.pick(obs)),
        }
        if self.config.noise > 0.0 {
            add_gaussian(&mut self.rng, self.config.noise, action);
        }
    }

    /// Decides whether this episode's demonstrator misses (drawn only with a `fail_share`, so
    /// that demonstrations without one keep their noise sequence), and on which side.
    fn reset(&mut self) {
        self.miss = 0.0;
        let peg = matches!(
            self.task.config.kind,
            TaskKind::PegInsertion | TaskKind::Peg2d
        );
        if peg && self.config.fail_share > 0.0 && self.rng.uniform() < self.config.fail_share {
            let side = if self.rng.uniform() < 0.5 { -1.0 } else { 1.0 };
            self.miss = side * self.config.miss_offset;
        }
    }
}
