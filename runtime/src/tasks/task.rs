//! The paper's tasks: observation, action mapping, sparse reward, success, initial states.
//!
//! The peg tasks read only the robot state (the peg is held rigidly, so its tip follows from the
//! end-effector pose), so they run unchanged on a real arm. Pick and place also needs the
//! object's position, which a [`Scenario`] provides (the simulator here; a tracker on a robot).

use advice_drivers::{
    ArmCommand, ArmDriver, FciArm, GripperCommand, RobotState, Scene, SimArm, SimError,
};
use advice_policy::Rng;
use nalgebra::{Point3, Quaternion, UnitQuaternion, Vector3};

use advice_drivers::{PegInHole, PickPlace};
use serde::{Deserialize, Serialize};

/// Which task.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TaskKind {
    /// 3-D peg insertion.
    PegInsertion,
    /// 3-D pick and place.
    PickAndPlace,
    /// Peg insertion in the vertical x-z plane from a fixed start.
    Peg2d,
}

/// Reward of the peg tasks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RewardKind {
    /// 0 on success, -1 otherwise.
    Sparse,
    /// The real-robot variant: 0 in the hole, -0.5 holding the peg above the hole, -1 otherwise.
    Real,
}

/// The task section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaskConfig {
    /// Which task.
    pub kind: TaskKind,
    /// Reward variant (peg tasks).
    pub reward: RewardKind,
    /// Policy steps per episode.
    pub episode_steps: usize,
    /// Control ticks (driver periods) per policy step.
    pub policy_period: usize,
    /// End-effector speed (m/s) at action magnitude 1.
    pub max_speed: f64,
    /// Lower corner of the box the TCP starts in (equal corners: a fixed start).
    pub start_low: [f64; 3],
    /// Upper corner of the start box.
    pub start_high: [f64; 3],
    /// Least distance (m) of the start from the target (hole or object).
    pub min_start_distance: f64,
    /// Lower corner of the box the TCP may move in; motion out of it is cut.
    pub workspace_low: [f64; 3],
    /// Upper corner of the workspace box.
    pub workspace_high: [f64; 3],
    /// Height band (m) above the hole that counts as "above the hole" for the real reward.
    pub above_hole_height: f64,
    /// Peg tasks: the scale (m) of more observation components, `tanh(d / fine_offset)` of
    /// each of the tip's offsets `d` from the hole's mouth (x, y, z; peg2d x, z), appended after
    /// the others: the offset resolved at the scale of the peg's fit, where the plain offsets
    /// differ by a few hundredths of their spread. 0: none.
    #[serde(default)]
    pub fine_offset: f64,
    /// The peg-in-hole scene.
    pub peg: PegInHole,
    /// The pick-and-place scene and goal.
    pub pick: PickTask,
}

/// The pick-and-place part of the task section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PickTask {
    /// The fixed goal of the object's centre (m).
    pub goal: [f64; 3],
    /// Success when the object's centre is within this distance of the goal (m).
    pub success_distance: f64,
    /// Lower corner of the box on the table the object starts in.
    pub object_low: [f64; 2],
    /// Upper corner of that box.
    pub object_high: [f64; 2],
    /// Least distance (m) of the object's start from the goal.
    pub min_goal_distance: f64,
    /// The object.
    pub scene: PickPlace,
}

/// Widest gripper opening (m).
pub const GRIPPER_MAX: f64 = 0.08;
/// Gain (1/s) that holds the peg2d end effector in its plane.
const PLANE_GAIN: f64 = 5.0;

/// What a task needs from the world beyond the robot state: resets between episodes, and the
/// position of a free object.
pub trait Scenario {
    /// Puts the TCP at `tcp` (hand pointing down) at rest, fingers `gripper_width` apart.
    fn reset_tcp(&mut self, tcp: [f64; 3], gripper_width: f64) -> Result<(), SimError>;
    /// Places the free object (if any) at `position`, at rest.
    fn place_object(&mut self, position: [f64; 3]);
    /// Position and velocity of the free object, if the scene has one.
    fn object(&self) -> Option<([f64; 3], [f64; 3])>;
}

/// Every episode on the simulated arm starts in a fresh physics world: what happened in the
/// episodes before it (contacts, the solver's warm start) cannot change it, so an episode is
/// a function of its start state and its actions (`advice log replay` reproduces it, and a
/// run's episodes do not depend on its evaluation schedule or on where it was resumed).
impl Scenario for SimArm {
    fn reset_tcp(&mut self, tcp: [f64; 3], gripper_width: f64) -> Result<(), SimError> {
        self.renew()?;
        let q = self.ik_down(tcp)?;
        self.reset(&q, gripper_width);
        Ok(())
    }

    fn place_object(&mut self, position: [f64; 3]) {
        SimArm::place_object(self, position)
    }

    fn object(&self) -> Option<([f64; 3], [f64; 3])> {
        SimArm::object(self)
    }
}

/// A robot over FCI cannot be teleported: an episode starts after a motion to its start pose
/// and the joint configuration the simulated arm starts from (`FciArm::move_to_start`: a lift,
/// a joint motion, the last millimetres at 0.1 m/s), and the gripper opens to the width asked. Nothing places objects on a real
/// table: the peg tasks (which read only the robot state) run over FCI, pick and place needs a
/// person or a tracker.
impl Scenario for FciArm {
    fn reset_tcp(&mut self, tcp: [f64; 3], gripper_width: f64) -> Result<(), SimError> {
        let _ = ArmDriver::gripper(
            self,
            &GripperCommand {
                width: gripper_width.clamp(0.0, 0.08),
                speed: 0.1,
                force: 20.0,
            },
        );
        self.move_to_start(tcp, 0.1)?;
        Ok(())
    }

    fn place_object(&mut self, _position: [f64; 3]) {}

    fn object(&self) -> Option<([f64; 3], [f64; 3])> {
        None
    }
}

/// One of the tasks, ready to run.
#[derive(Debug, Clone)]
pub struct Task {
    /// Its settings.
    pub config: TaskConfig,
}

/// Reward and success of one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Outcome {
    /// The sparse reward.
    pub reward: f64,
    /// Whether the success test holds.
    pub success: bool,
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn norm(a: [f64; 3]) -> f64 {
    (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt()
}

impl Task {
    /// The task of `config`.
    pub fn new(config: TaskConfig) -> Self {
        Self { config }
    }

    /// Task name as used in configs and logs.
    pub fn name(&self) -> &'static str {
        match (self.config.kind, self.config.reward) {
            (TaskKind::PegInsertion, RewardKind::Real) => "peg_insertion_real",
            (TaskKind::PegInsertion, _) => "peg_insertion",
            (TaskKind::Peg2d, _) => "peg2d",
            (TaskKind::PickAndPlace, _) => "pick_and_place",
        }
    }

    /// The simulated scene this task needs.
    pub fn scene(&self) -> Scene {
        match self.config.kind {
            TaskKind::PickAndPlace => Scene::PickPlace(self.config.pick.scene.clone()),
            _ => Scene::PegInHole(self.config.peg.clone()),
        }
    }

    /// Length of the observation vector.
    pub fn obs_dim(&self) -> usize {
        self.obs_names().len()
    }

    /// Length of the action vector (each component in [-1, 1]).
    pub fn act_dim(&self) -> usize {
        match self.config.kind {
            TaskKind::PegInsertion => 3,
            TaskKind::Peg2d => 2,
            TaskKind::PickAndPlace => 4,
        }
    }

    /// Names of the observation components, for logs.
    pub fn obs_names(&self) -> Vec<&'static str> {
        let fine = self.config.fine_offset > 0.0;
        match self.config.kind {
            TaskKind::PegInsertion if fine => vec![
                "tip_dx",
                "tip_dy",
                "tip_dz",
                "vx",
                "vy",
                "vz",
                "tip_fine_x",
                "tip_fine_y",
                "tip_fine_z",
            ],
            TaskKind::PegInsertion => vec!["tip_dx", "tip_dy", "tip_dz", "vx", "vy", "vz"],
            TaskKind::Peg2d if fine => {
                vec!["tip_dx", "tip_dz", "vx", "vz", "tip_fine_x", "tip_fine_z"]
            }
            TaskKind::Peg2d => vec!["tip_dx", "tip_dz", "vx", "vz"],
            TaskKind::PickAndPlace => vec![
                "tcp_x", "tcp_y", "tcp_z", "vx", "vy", "vz", "gripper", "obj_dx", "obj_dy",
                "obj_dz", "goal_dx", "goal_dy", "goal_dz", "obj_vx", "obj_vy", "obj_vz",
            ],
        }
    }

    /// The peg tip: the TCP pushed `peg_protrusion` along the hand's z axis.
    pub fn peg_tip(&self, state: &RobotState) -> [f64; 3] {
        let r = UnitQuaternion::from_quaternion(Quaternion::from(state.ee_orientation));
        let p = Point3::from(state.ee_position)
            + r * Vector3::new(0.0, 0.0, self.config.peg.peg_protrusion);
        p.coords.into()
    }

    /// Samples an initial state: TCP start (at least `min_start_distance` from the target) and,
    /// for pick and place, the object (at least that far from the TCP and `min_goal_distance`
    /// from the goal).
    pub fn reset(&self, world: &mut impl Scenario, rng: &mut Rng) -> Result<(), SimError> {
        let c = &self.config;
        let sample = |rng: &mut Rng| -> [f64; 3] {
            std::array::from_fn(|i| rng.range(c.start_low[i], c.start_high[i]))
        };
        let fixed = c.start_low == c.start_high;
        match c.kind {
            TaskKind::PegInsertion | TaskKind::Peg2d => {
                let mut tcp = sample(rng);
                for _ in 0..1000 {
                    let tip = [tcp[0], tcp[1], tcp[2] - c.peg.peg_protrusion];
                    if fixed || norm(sub(tip, c.peg.hole_top)) >= c.min_start_distance {
                        break;
                    }
                    tcp = sample(rng);
                }
                world.reset_tcp(tcp, 2.0 * (c.peg.peg_side / 2.0))
            }
            TaskKind::PickAndPlace => {
                let side = c.pick.scene.object_side;
                let tcp = sample(rng);
                let mut object = [0.0; 3];
                for _ in 0..1000 {
                    object = [
                        rng.range(c.pick.object_low[0], c.pick.object_high[0]),
                        rng.range(c.pick.object_low[1], c.pick.object_high[1]),
                        side / 2.0,
                    ];
                    if norm(sub(object, tcp)) >= c.min_start_distance
                        && norm(sub(object, c.pick.goal)) >= c.pick.min_goal_distance
                    {
                        break;
                    }
                }
                world.reset_tcp(tcp, GRIPPER_MAX)?;
                world.place_object(object);
                Ok(())
            }
        }
    }

    /// Writes the observation of `state` into `obs` (length [`Task::obs_dim`]).
    pub fn observe(&self, state: &RobotState, world: &impl Scenario, obs: &mut [f64]) {
        let c = &self.config;
        let v = &state.ee_velocity;
        let s = c.max_speed;
        match c.kind {
            TaskKind::PegInsertion => {
                let d = sub(self.peg_tip(state), c.peg.hole_top);
                obs[..6].copy_from_slice(&[d[0], d[1], d[2], v[0] / s, v[1] / s, v[2] / s]);
                if c.fine_offset > 0.0 {
                    obs[6..].copy_from_slice(&d.map(|x| (x / c.fine_offset).tanh()));
                }
            }
            TaskKind::Peg2d => {
                let d = sub(self.peg_tip(state), c.peg.hole_top);
                obs[..4].copy_from_slice(&[d[0], d[2], v[0] / s, v[2] / s]);
                if c.fine_offset > 0.0 {
                    obs[4..].copy_from_slice(&[d[0], d[2]].map(|x| (x / c.fine_offset).tanh()));
                }
            }
            TaskKind::PickAndPlace => {
                let (object, object_v) = world.object().unwrap_or(([0.0; 3], [0.0; 3]));
                let p = state.ee_position;
                let to_object = sub(object, p);
                let to_goal = sub(c.pick.goal, object);
                obs.copy_from_slice(&[
                    p[0],
                    p[1],
                    p[2],
                    v[0] / s,
                    v[1] / s,
                    v[2] / s,
                    state.gripper_width / GRIPPER_MAX,
                    to_object[0],
                    to_object[1],
                    to_object[2],
                    to_goal[0],
                    to_goal[1],
                    to_goal[2],
                    object_v[0],
                    object_v[1],
                    object_v[2],
                ]);
            }
        }
    }

    /// The arm and gripper commands of `action` (clipped to [-1, 1]; non-finite entries count
    /// as 0). Motion out of the workspace box is cut.
    pub fn command(
        &self,
        action: &[f64],
        state: &RobotState,
    ) -> (ArmCommand, Option<GripperCommand>) {
        let c = &self.config;
        let a = |i: usize| {
            if action[i].is_finite() {
                action[i].clamp(-1.0, 1.0)
            } else {
                0.0
            }
        };
        let mut v = match c.kind {
            TaskKind::PegInsertion | TaskKind::PickAndPlace => {
                [a(0), a(1), a(2)].map(|x| x * c.max_speed)
            }
            TaskKind::Peg2d => {
                let hold = (-PLANE_GAIN * (state.ee_position[1] - c.peg.hole_top[1]))
                    .clamp(-c.max_speed, c.max_speed);
                [a(0) * c.max_speed, hold, a(1) * c.max_speed]
            }
        };
        for i in 0..3 {
            let p = state.ee_position[i];
            if (p <= c.workspace_low[i] && v[i] < 0.0) || (p >= c.workspace_high[i] && v[i] > 0.0) {
                v[i] = 0.0;
            }
        }
        let arm = ArmCommand::CartesianVelocity([v[0], v[1], v[2], 0.0, 0.0, 0.0]);
        let gripper = (c.kind == TaskKind::PickAndPlace).then(|| GripperCommand {
            width: (a(3) + 1.0) / 2.0 * GRIPPER_MAX,
            speed: 0.1,
            force: 40.0,
        });
        (arm, gripper)
    }

    /// Reward and success in `state`.
    pub fn outcome(&self, state: &RobotState, world: &impl Scenario) -> Outcome {
        let c = &self.config;
        match c.kind {
            TaskKind::PegInsertion | TaskKind::Peg2d => {
                let d = sub(self.peg_tip(state), c.peg.hole_top);
                let h = c.peg.hole_half();
                let over_hole = d[0].abs() < h && d[1].abs() < h;
                let inside = over_hole && -d[2] > c.peg.peg_length / 2.0;
                let reward = match c.reward {
                    _ if inside => 0.0,
                    RewardKind::Real if over_hole && d[2] <= c.above_hole_height => -0.5,
                    _ => -1.0,
                };
                Outcome {
                    reward,
                    success: inside,
                }
            }
            TaskKind::PickAndPlace => {
                let success = world
                    .object()
                    .is_some_and(|(o, _)| norm(sub(o, c.pick.goal)) < c.pick.success_distance);
                Outcome {
                    reward: if success { 0.0 } else { -1.0 },
                    success,
                }
            }
        }
    }
}
