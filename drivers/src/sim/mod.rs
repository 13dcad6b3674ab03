//! `SimArm`: the Franka Panda simulated in rapier3d, behind [`ArmDriver`].
//!
//! The URDF is loaded as one reduced-coordinate multibody. Each joint has a position motor,
//! force-limited to the joint's effort limit, whose target `q_d` is integrated from the
//! commanded velocity, as the joint controller inside a Franka does; the arm links have their
//! gravity compensated (the payload does not). Cartesian velocity commands are integrated into
//! a reference pose and tracked through damped-least-squares IK at `q_d`, with joint position
//! and velocity limits respected. `q_d` never lags the measured joints by more than
//! `max_joint_lag`, which bounds the force the arm builds up against an obstacle.
//!
//! Measured torques are an estimate: the torque that holds the arm's links against gravity at
//! the measured configuration (rapier exposes no motor impulses).

mod config;
mod fingers;
mod merge;
mod scene;

pub use config::SimConfig;
pub use scene::{PegInHole, PickPlace, Scene};

use std::path::Path;

use advice_urdf::{
    Chain, DiffIk, PANDA_BASE, PANDA_FINGERS, PANDA_HAND, PANDA_READY, PANDA_TCP, RobotModel,
};
use nalgebra::{
    Isometry3, Matrix6xX, Point3, Quaternion, Translation3, UnitQuaternion, Vector3, Vector6,
};
use rapier3d::dynamics::MultibodyDofCoupling;
use rapier3d::math::{Pose, Vector};
use rapier3d::prelude::*;
use rapier3d_urdf::{UrdfLoaderOptions, UrdfMultibodyOptions, UrdfRobot};

use crate::driver::{ArmDriver, DriverError};
use crate::state::{ArmCommand, DOF, GripperCommand, RobotState};

/// Why a sim arm could not be built.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// The robot description is unusable.
    #[error(transparent)]
    Urdf(#[from] advice_urdf::UrdfError),
    /// The URDF lacks a joint or link the sim arm drives.
    #[error("{source_path}: the sim arm needs {what} `{name}`, which the URDF does not have")]
    Missing {
        /// The URDF.
        source_path: String,
        /// "joint" or "link".
        what: &'static str,
        /// Its name.
        name: String,
    },
    /// The requested initial pose is out of reach.
    #[error("no joint configuration reaches the TCP position {0:?}")]
    Unreachable([f64; 3]),
    /// `sim.rigid_fingers` in a scene that needs the fingers, or a URDF whose fingers cannot
    /// be merged into the hand.
    #[error("sim.rigid_fingers: {0}")]
    RigidFingers(String),
    /// A reset that moves a real arm (over FCI) failed.
    #[error("moving to the episode's start: {0}")]
    Driver(#[from] crate::DriverError),
}

/// Franka's joint acceleration limits (rad/s^2).
pub const PANDA_JOINT_ACCELERATION: [f64; DOF] = [15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0];

/// Collision groups: the arm, the held peg, the world (table, fixture), free objects.
const ARM: Group = Group::GROUP_1;
const WORLD: Group = Group::GROUP_2;
const OBJECT: Group = Group::GROUP_3;

/// Collision groups of a member of `member` that touches members of `filter`.
fn groups(member: Group, filter: Group) -> InteractionGroups {
    InteractionGroups::new(member, filter, InteractionTestMode::And)
}

/// The simulated arm.
pub struct SimArm {
    world: PhysicsWorld,
    config: SimConfig,
    scene: Scene,
    chain: Chain,
    ik: DiffIk,
    joints: [MultibodyJointHandle; DOF],
    /// The finger joints; `None` with rigid fingers (`sim.rigid_fingers`).
    fingers: Option<[MultibodyJointHandle; 2]>,
    /// The opening of rigid fingers.
    rigid: Option<f64>,
    /// Robot bodies moved by joint i are `bodies[i..]` (serial arm, then hand and fingers).
    bodies: Vec<RigidBodyHandle>,
    link_names: Vec<(String, RigidBodyHandle)>,
    /// Links merged into others (the rigid fingers, `sim.merge_fixed_links`): name, carrier
    /// body, pose in it.
    carried: Vec<(String, RigidBodyHandle, Isometry3<f64>)>,
    /// The body the hand is part of (its own, or link7's with `sim.merge_fixed_links`), and
    /// the hand's pose in it.
    hand: RigidBodyHandle,
    hand_in_body: Isometry3<f64>,
    /// The TCP in the hand link's frame.
    hand_to_tcp: Isometry3<f64>,
    object: Option<RigidBodyHandle>,
    nominal: [f64; DOF],
    q_d: [f64; DOF],
    dq_d: [f64; DOF],
    pose_ref: Isometry3<f64>,
    cartesian: bool,
    finger_target: f64,
    gripper: GripperCommand,
    jac: Matrix6xX<f64>,
    qdot: [f64; DOF],
    time: f64,
    started: bool,
    /// The robot it was built from, to build it anew ([`SimArm::renew`]).
    model: std::sync::Arc<RobotModel>,
}

fn to_iso(p: &Pose) -> Isometry3<f64> {
    let t = p.translation;
    let r = p.rotation;
    Isometry3::from_parts(
        Translation3::new(t.x as f64, t.y as f64, t.z as f64),
        UnitQuaternion::new_normalize(Quaternion::new(
            r.w as f64, r.x as f64, r.y as f64, r.z as f64,
        )),
    )
}

fn iso_to_pose(p: &Isometry3<f64>) -> Pose {
    let (t, r) = (p.translation.vector, p.rotation);
    Pose::from_parts(
        Vector::new(t.x as f32, t.y as f32, t.z as f32),
        rapier3d::math::Rotation::from_xyzw(r.i as f32, r.j as f32, r.k as f32, r.w as f32),
    )
}

fn vec3(v: [f64; 3]) -> Vector {
    Vector::new(v[0] as f32, v[1] as f32, v[2] as f32)
}

impl SimArm {
    /// The bundled Panda in `scene`.
    pub fn panda(config: SimConfig, scene: Scene) -> Result<Self, SimError> {
        Self::new(&RobotModel::panda(), config, scene)
    }

    /// The robot of `config.urdf` (the bundled Panda when empty) in `scene`.
    pub fn from_config(config: SimConfig, scene: Scene) -> Result<Self, SimError> {
        let model = RobotModel::from_setting(&config.urdf)?;
        Self::new(&model, config, scene)
    }

    /// `model` (a Panda-like URDF with `panda_joint1..7`, `panda_hand` and the finger joints)
    /// in `scene`, at Franka's ready pose.
    pub fn new(model: &RobotModel, config: SimConfig, scene: Scene) -> Result<Self, SimError> {
        let chain = model.chain(PANDA_BASE, PANDA_TCP)?;
        let rigid = if config.rigid_fingers {
            let opening = match &scene {
                Scene::PegInHole(s) => s.peg_side,
                Scene::Empty => 0.08,
                Scene::PickPlace(_) => {
                    return Err(SimError::RigidFingers(
                        "pick and place grasps the object with the fingers: they must be jointed"
                            .into(),
                    ));
                }
            };
            let (robot, merged) = fingers::merge_fingers(model.urdf(), opening).map_err(|e| {
                SimError::RigidFingers(format!("{}: {e}", model.source().display()))
            })?;
            Some((opening, robot, merged))
        } else {
            None
        };
        let hand_to_tcp = model.chain(PANDA_HAND, PANDA_TCP)?.forward_kinematics(&[]);
        let mut world = PhysicsWorld::new();
        world.gravity = Vector::new(0.0, 0.0, -9.81);
        let p = &mut world.integration_parameters;
        p.dt = config.dt as f32;
        p.num_solver_iterations = config.solver_iterations;
        p.contact_softness.natural_frequency = config.contact_natural_frequency as f32;
        p.normalized_allowed_linear_error = config.allowed_linear_error as f32;
        p.normalized_prediction_distance = config.prediction_distance as f32;
        p.contact_recycling = config.contact_recycling;
        p.max_ccd_substeps = usize::from(config.ccd);
        p.num_internal_stabilization_iterations = config.stabilization_iterations;
        p.num_internal_pgs_iterations = config.pgs_iterations;

        let options = UrdfLoaderOptions {
            make_roots_fixed: true,
            rigid_body_blueprint: RigidBodyBuilder::dynamic()
                .can_sleep(false)
                .gravity_scale(0.0),
            collider_blueprint: ColliderBuilder::default()
                .density(0.0)
                .friction(1.0)
                .collision_groups(groups(ARM, WORLD | OBJECT)),
            ..Default::default()
        };
        let urdf = rigid.as_ref().map_or(model.urdf(), |(_, robot, _)| robot);
        let (urdf, carried) = if config.merge_fixed_links {
            let (robot, carried) = merge::merge_fixed_links(urdf);
            (std::borrow::Cow::Owned(robot), carried)
        } else {
            (std::borrow::Cow::Borrowed(urdf), Vec::new())
        };
        let urdf = urdf.as_ref();
        let robot = UrdfRobot::from_robot(urdf, options, Path::new("."));
        let joint_names: Vec<String> = robot
            .joints
            .iter()
            .map(|j| urdf.joints[j.urdf_joint_index].name.clone())
            .collect();
        let link_names: Vec<String> = robot
            .links
            .iter()
            .map(|l| urdf.links[l.urdf_link_index].name.clone())
            .collect();
        let handles = robot.insert_using_multibody_joints(
            &mut world.bodies,
            &mut world.colliders,
            &mut world.multibody_joints,
            UrdfMultibodyOptions::DISABLE_SELF_CONTACTS,
        );
        let missing = |what, name: &str| SimError::Missing {
            source_path: model.source().display().to_string(),
            what,
            name: name.to_string(),
        };
        let joint = |name: &str| {
            joint_names
                .iter()
                .position(|n| n == name)
                .and_then(|i| handles.joints[i].joint)
                .ok_or_else(|| missing("joint", name))
        };
        let link = |name: &str| {
            link_names
                .iter()
                .position(|n| n == name)
                .map(|i| handles.links[i].body)
                .ok_or_else(|| missing("link", name))
        };
        let mut joints = [MultibodyJointHandle::invalid(); DOF];
        for (i, j) in chain.joints.iter().enumerate() {
            joints[i] = joint(&j.name)?;
        }
        let fingers = match rigid {
            Some(_) => None,
            None => Some([joint(PANDA_FINGERS[0])?, joint(PANDA_FINGERS[1])?]),
        };
        let merged = carried
            .into_iter()
            .map(|c| Ok((c.name, link(&c.carrier)?, c.pose)))
            .collect::<Result<Vec<_>, SimError>>()?;
        let (hand, hand_in_body) = match merged.iter().find(|(n, _, _)| n == PANDA_HAND) {
            Some((_, body, pose)) => (*body, *pose),
            None => (link(PANDA_HAND)?, Isometry3::identity()),
        };
        let mut bodies = Vec::new();
        for j in chain.joints.iter() {
            let child = &urdf
                .joints
                .iter()
                .find(|u| u.name == j.name)
                .expect("chain joint is in the URDF")
                .child
                .link;
            bodies.push(link(child)?);
        }
        for name in [PANDA_HAND, "panda_leftfinger", "panda_rightfinger"] {
            if let Ok(b) = link(name) {
                bodies.push(b);
            }
        }
        let link_names = link_names
            .into_iter()
            .zip(handles.links.iter().map(|l| l.body))
            .collect();
        // The rigid fingers are carried by the hand, wherever the hand is.
        let (rigid, fingers_carried) = match rigid {
            Some((opening, _, fingers)) => (Some(opening), fingers),
            None => (None, Vec::new()),
        };
        let carried = fingers_carried
            .into_iter()
            .map(|(n, pose)| (n, hand, hand_in_body * pose))
            .chain(merged)
            .collect();

        let mut arm = Self {
            world,
            config,
            scene,
            ik: DiffIk {
                damping: 0.0,
                limit_margin: 0.02,
                posture_gain: 0.0,
            },
            chain,
            joints,
            fingers,
            rigid,
            bodies,
            link_names,
            carried,
            hand,
            hand_in_body,
            hand_to_tcp,
            object: None,
            nominal: PANDA_READY,
            q_d: PANDA_READY,
            dq_d: [0.0; DOF],
            pose_ref: Isometry3::identity(),
            cartesian: false,
            finger_target: 0.04,
            gripper: GripperCommand {
                width: 0.08,
                speed: 0.1,
                force: 40.0,
            },
            jac: Matrix6xX::zeros(DOF),
            qdot: [0.0; DOF],
            time: 0.0,
            started: false,
            model: std::sync::Arc::new(model.clone()),
        };
        arm.ik = DiffIk {
            damping: arm.config.ik_damping,
            limit_margin: 0.02,
            posture_gain: arm.config.posture_gain,
        };
        arm.configure_motors();
        arm.build_scene();
        arm.world.step();
        arm.reset(&PANDA_READY, 0.08);
        Ok(arm)
    }

    fn configure_motors(&mut self) {
        let (k, d) = (
            self.config.motor_stiffness as f32,
            self.config.motor_damping as f32,
        );
        for (i, h) in self.joints.iter().enumerate() {
            let effort = self.chain.joints[i].effort as f32;
            let (mb, link) = self
                .world
                .multibody_joints
                .get_mut(*h)
                .expect("arm joint handle");
            let data = &mut mb.link_mut(link).expect("arm link").joint.data;
            data.set_motor(JointAxis::AngX, PANDA_READY[i] as f32, 0.0, k, d);
            data.set_motor_max_force(JointAxis::AngX, effort);
        }
        let Some(fingers) = self.fingers else {
            return;
        };
        let link_of = |h| self.world.multibody_joints.get(h).expect("finger").1;
        let (left, right) = (link_of(fingers[0]), link_of(fingers[1]));
        let (mb, _) = self
            .world
            .multibody_joints
            .get_mut(fingers[0])
            .expect("finger");
        mb.add_dof_coupling(MultibodyDofCoupling {
            link1: left,
            dof1: 0,
            axis1: 0,
            link2: right,
            dof2: 0,
            axis2: 0,
            coeff: 1.0,
            offset: 0.0,
        });
        self.set_finger_motors(0.04, self.config.max_finger_force);
    }

    fn set_finger_motors(&mut self, target: f64, force: f64) {
        for h in self.fingers.into_iter().flatten() {
            let (mb, link) = self.world.multibody_joints.get_mut(h).expect("finger");
            let data = &mut mb.link_mut(link).expect("finger link").joint.data;
            data.set_motor(JointAxis::LinX, target as f32, 0.0, 1e5, 1e3);
            data.set_motor_max_force(JointAxis::LinX, force as f32);
        }
    }

    fn build_scene(&mut self) {
        let world_groups = groups(WORLD, ARM | OBJECT);
        let table = ColliderBuilder::cuboid(1.0, 1.0, 0.02)
            .translation(Vector::new(0.5, 0.0, -0.02))
            .friction(1.0)
            .collision_groups(world_groups)
            .build();
        self.world.colliders.insert(table);
        match self.scene.clone() {
            Scene::Empty => {}
            Scene::PegInHole(s) => {
                // Four walls around the hole and a floor, as one fixed body.
                let body = self
                    .world
                    .bodies
                    .insert(RigidBodyBuilder::fixed().translation(vec3(s.hole_top)));
                let (h, half, depth) = (s.hole_half(), s.fixture_side / 2.0, s.hole_depth);
                let wall = (half - h) / 2.0;
                let base_height = s.hole_top[2] - depth;
                let walls = [
                    ([h + wall, 0.0], [wall, half]),
                    ([-(h + wall), 0.0], [wall, half]),
                    ([0.0, h + wall], [h, wall]),
                    ([0.0, -(h + wall)], [h, wall]),
                ];
                for ([x, y], [hx, hy]) in walls {
                    let c = ColliderBuilder::cuboid(hx as f32, hy as f32, (depth / 2.0) as f32)
                        .translation(Vector::new(x as f32, y as f32, (-depth / 2.0) as f32))
                        .friction(s.friction as f32)
                        .collision_groups(world_groups);
                    self.world
                        .colliders
                        .insert_with_parent(c, body, &mut self.world.bodies);
                }
                if base_height > 0.0 {
                    let c = ColliderBuilder::cuboid(
                        half as f32,
                        half as f32,
                        (base_height / 2.0) as f32,
                    )
                    .translation(Vector::new(0.0, 0.0, (-depth - base_height / 2.0) as f32))
                    .friction(s.friction as f32)
                    .collision_groups(world_groups);
                    self.world
                        .colliders
                        .insert_with_parent(c, body, &mut self.world.bodies);
                }
                // The peg, held rigidly in the hand: its tip `peg_protrusion` beyond the TCP.
                let tcp_in_hand = self.hand_to_tcp;
                let centre = tcp_in_hand.translation.z + s.peg_protrusion - s.peg_length / 2.0;
                let peg = ColliderBuilder::cuboid(
                    (s.peg_side / 2.0) as f32,
                    (s.peg_side / 2.0) as f32,
                    (s.peg_length / 2.0) as f32,
                )
                .position(iso_to_pose(
                    &(self.hand_in_body * Translation3::new(0.0, 0.0, centre)),
                ))
                .density(0.0)
                .friction(s.friction as f32)
                .collision_groups(groups(ARM, WORLD | OBJECT));
                self.world
                    .colliders
                    .insert_with_parent(peg, self.hand, &mut self.world.bodies);
            }
            Scene::PickPlace(s) => {
                let half = (s.object_side / 2.0) as f32;
                let body = RigidBodyBuilder::dynamic()
                    .can_sleep(false)
                    .translation(Vector::new(0.5, 0.0, half));
                let body = self.world.bodies.insert(body);
                let volume = s.object_side.powi(3);
                let c = ColliderBuilder::cuboid(half, half, half)
                    .density((s.object_mass / volume) as f32)
                    .friction(s.friction as f32)
                    .collision_groups(groups(OBJECT, ARM | WORLD));
                self.world
                    .colliders
                    .insert_with_parent(c, body, &mut self.world.bodies);
                self.object = Some(body);
            }
        }
    }

    /// The same arm and scene built anew (a fresh physics world: no contact, warm-start or
    /// solver state carried over), at the same driver time and started or not as before, so
    /// an episode that starts from it depends on its own start state alone.
    pub fn renew(&mut self) -> Result<(), SimError> {
        let mut fresh = Self::new(&self.model, self.config.clone(), self.scene.clone())?;
        fresh.model = self.model.clone();
        fresh.time = self.time;
        fresh.started = self.started;
        *self = fresh;
        Ok(())
    }

    /// Teleports the arm to joint positions `q` at rest with the fingers `gripper_width` apart,
    /// and makes `q` the null-space posture. For resets between episodes only.
    pub fn reset(&mut self, q: &[f64; DOF], gripper_width: f64) {
        let finger = (gripper_width / 2.0).clamp(0.0, 0.04);
        let mut targets: Vec<(usize, usize, f64)> = Vec::new();
        for (i, h) in self.joints.iter().enumerate() {
            targets.push((
                self.world.multibody_joints.get(*h).expect("arm joint").1,
                3,
                q[i],
            ));
        }
        for h in self.fingers.into_iter().flatten() {
            targets.push((
                self.world.multibody_joints.get(h).expect("finger").1,
                0,
                finger,
            ));
        }
        let (mb, _) = self
            .world
            .multibody_joints
            .get_mut(self.joints[0])
            .expect("arm joint");
        let mut disp = vec![0.0f32; mb.ndofs()];
        for (link_id, axis, value) in targets {
            let link = mb.link(link_id).expect("link");
            disp[link.assembly_id()] = value as f32 - link.joint().coords()[axis];
        }
        mb.apply_displacements(&disp);
        mb.generalized_velocity_mut().fill(0.0);
        mb.forward_kinematics(&self.world.bodies, false);
        mb.update_rigid_bodies(&mut self.world.bodies, true);
        for &b in &self.bodies {
            let body = &mut self.world.bodies[b];
            body.set_linvel(Vector::ZERO, true);
            body.set_angvel(Vector::ZERO, true);
        }
        self.q_d = *q;
        self.nominal = *q;
        self.dq_d = [0.0; DOF];
        self.pose_ref = self.chain.forward_kinematics(q);
        self.finger_target = finger;
        self.gripper = GripperCommand {
            width: gripper_width,
            speed: 0.1,
            force: self.config.max_finger_force,
        };
        self.apply_motor_targets();
        self.set_finger_motors(finger, self.config.max_finger_force);
    }

    /// Joint positions that put the TCP at `position` with the hand pointing down (yaw as in
    /// the ready pose), or `Unreachable`.
    pub fn ik_down(&self, position: [f64; 3]) -> Result<[f64; DOF], SimError> {
        ik_down(&self.chain, position).ok_or(SimError::Unreachable(position))
    }

    /// The arm's kinematic chain (base to TCP).
    pub fn chain(&self) -> &Chain {
        &self.chain
    }

    /// The scene this arm is in.
    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    /// The simulation settings.
    pub fn config(&self) -> &SimConfig {
        &self.config
    }

    /// Pose of the hand link as simulated.
    pub fn hand_pose(&self) -> Isometry3<f64> {
        to_iso(self.world.bodies[self.hand].position()) * self.hand_in_body
    }

    /// The tip of the held peg (peg-in-hole scene), as simulated.
    pub fn peg_tip(&self) -> Option<Point3<f64>> {
        let Scene::PegInHole(s) = &self.scene else {
            return None;
        };
        Some(
            self.hand_pose()
                * Point3::new(0.0, 0.0, self.hand_to_tcp.translation.z + s.peg_protrusion),
        )
    }

    /// Position and linear velocity of the free object (pick-and-place scene).
    pub fn object(&self) -> Option<([f64; 3], [f64; 3])> {
        let body = &self.world.bodies[self.object?];
        let (p, v) = (body.translation(), body.linvel());
        Some((
            [p.x as f64, p.y as f64, p.z as f64],
            [v.x as f64, v.y as f64, v.z as f64],
        ))
    }

    /// Places the free object at `position`, upright and at rest.
    pub fn place_object(&mut self, position: [f64; 3]) {
        if let Some(h) = self.object {
            let body = &mut self.world.bodies[h];
            body.set_position(Pose::from_translation(vec3(position)), true);
            body.set_linvel(Vector::ZERO, true);
            body.set_angvel(Vector::ZERO, true);
        }
    }

    /// World poses of every robot link, by URDF link name.
    pub fn link_poses(&self) -> impl Iterator<Item = (&str, Isometry3<f64>)> {
        let body = |h: &RigidBodyHandle| to_iso(self.world.bodies[*h].position());
        self.link_names
            .iter()
            .map(move |(n, h)| (n.as_str(), body(h)))
            .chain(
                self.carried
                    .iter()
                    .map(move |(n, h, pose)| (n.as_str(), body(h) * pose)),
            )
    }

    fn joint_coord(&self, h: MultibodyJointHandle, axis: usize) -> (f64, f64) {
        let (mb, link_id) = self.world.multibody_joints.get(h).expect("joint handle");
        let link = mb.link(link_id).expect("link");
        (
            link.joint().coords()[axis] as f64,
            mb.joint_velocity(link)[0] as f64,
        )
    }

    fn measured(&self) -> ([f64; DOF], [f64; DOF]) {
        let (mut q, mut dq) = ([0.0; DOF], [0.0; DOF]);
        for (i, h) in self.joints.iter().enumerate() {
            (q[i], dq[i]) = self.joint_coord(*h, 3);
        }
        (q, dq)
    }

    /// Torques that hold the robot's links against gravity at `q`.
    fn gravity_torques(&self, q: &[f64; DOF]) -> [f64; DOF] {
        let frames = self.chain.joint_frames(q);
        let g = Vector3::new(0.0, 0.0, -9.81);
        let mut tau = [0.0; DOF];
        for (i, joint) in self.chain.joints.iter().enumerate() {
            let frame = frames[i];
            let axis = frame.rotation * joint.axis.into_inner();
            let p = frame.translation.vector;
            for &b in &self.bodies[i..] {
                let body = &self.world.bodies[b];
                let c = body.center_of_mass();
                let c = Vector3::new(c.x as f64, c.y as f64, c.z as f64);
                let torque = (c - p).cross(&(g * body.mass() as f64));
                tau[i] -= torque.dot(&axis);
            }
        }
        tau
    }

    fn apply_motor_targets(&mut self) {
        let (k, d) = (
            self.config.motor_stiffness as f32,
            self.config.motor_damping as f32,
        );
        for (i, h) in self.joints.iter().enumerate() {
            let (mb, link) = self.world.multibody_joints.get_mut(*h).expect("arm joint");
            let data = &mut mb.link_mut(link).expect("arm link").joint.data;
            data.set_motor(
                JointAxis::AngX,
                self.q_d[i] as f32,
                self.dq_d[i] as f32,
                k,
                d,
            );
        }
    }

    /// Integrates the joint controller's target one period ahead.
    fn integrate_target(&mut self, command: &ArmCommand) {
        let dt = self.config.dt;
        match command {
            ArmCommand::JointVelocity(v) => {
                for (i, joint) in self.chain.joints.iter().enumerate() {
                    let vmax = joint.velocity;
                    let mut vi = v[i].clamp(-vmax, vmax);
                    let next = self.q_d[i] + vi * dt;
                    if next > joint.upper || next < joint.lower {
                        vi = 0.0;
                    }
                    self.qdot[i] = vi;
                }
                self.cartesian = false;
            }
            ArmCommand::Hold | ArmCommand::CartesianVelocity(_) => {
                let twist = match command {
                    ArmCommand::CartesianVelocity(t) => *t,
                    _ => [0.0; 6],
                };
                let pose_d = self.chain.jacobian(&self.q_d, &mut self.jac);
                if !self.cartesian {
                    self.pose_ref = pose_d;
                    self.cartesian = true;
                }
                let v = Vector3::new(twist[0], twist[1], twist[2]);
                let w = Vector3::new(twist[3], twist[4], twist[5]);
                self.pose_ref.translation.vector += v * dt;
                self.pose_ref.rotation =
                    UnitQuaternion::from_scaled_axis(w * dt) * self.pose_ref.rotation;
                let mut dp = self.pose_ref.translation.vector - pose_d.translation.vector;
                // Do not let the reference run away from a blocked arm.
                if dp.norm() > 0.01 {
                    dp *= 0.01 / dp.norm();
                    self.pose_ref.translation.vector = pose_d.translation.vector + dp;
                }
                let dr = (self.pose_ref.rotation * pose_d.rotation.inverse()).scaled_axis();
                let k = self.config.cartesian_gain;
                let t = Vector6::new(
                    v.x + k * dp.x,
                    v.y + k * dp.y,
                    v.z + k * dp.z,
                    w.x + k * dr.x,
                    w.y + k * dr.y,
                    w.z + k * dr.z,
                );
                self.ik.solve(
                    &self.chain,
                    &self.jac,
                    &self.q_d,
                    &self.nominal,
                    &t,
                    dt,
                    &mut self.qdot,
                );
            }
        }
        let (q, _) = self.measured();
        let lag = self.config.max_joint_lag;
        // Franka's joint acceleration limits, applied to the whole velocity change at once so
        // that the end effector keeps its direction while it speeds up or slows down.
        let excess = (0..DOF)
            .map(|i| (self.qdot[i] - self.dq_d[i]).abs() / (PANDA_JOINT_ACCELERATION[i] * dt))
            .fold(1.0, f64::max);
        for (i, joint) in self.chain.joints.iter().enumerate() {
            // Then braking in time for the position limits.
            let a = PANDA_JOINT_ACCELERATION[i];
            let mut v = self.dq_d[i] + (self.qdot[i] - self.dq_d[i]) / excess;
            let brake_up = (2.0 * a * (joint.upper - self.q_d[i]).max(0.0)).sqrt();
            let brake_down = (2.0 * a * (self.q_d[i] - joint.lower).max(0.0)).sqrt();
            v = v.clamp(-brake_down, brake_up);
            let next = (self.q_d[i] + v * dt)
                .clamp(q[i] - lag, q[i] + lag)
                .clamp(joint.lower, joint.upper);
            self.dq_d[i] = (next - self.q_d[i]) / dt;
            self.q_d[i] = next;
        }
    }

    fn step_gripper(&mut self) {
        let goal = (self.gripper.width / 2.0).clamp(0.0, 0.04);
        let step = self.gripper.speed * self.config.dt;
        self.finger_target += (goal - self.finger_target).clamp(-step, step);
        let force = self.gripper.force.min(self.config.max_finger_force);
        self.set_finger_motors(self.finger_target, force);
    }
}

impl ArmDriver for SimArm {
    fn start(&mut self) -> Result<(), DriverError> {
        self.started = true;
        Ok(())
    }

    fn stop(&mut self) -> Result<(), DriverError> {
        self.started = false;
        self.dq_d = [0.0; DOF];
        self.apply_motor_targets();
        Ok(())
    }

    fn read(&mut self) -> Result<RobotState, DriverError> {
        let (q, dq) = self.measured();
        let pose = self.chain.jacobian(&q, &mut self.jac);
        let dqv = nalgebra::SVector::<f64, DOF>::from_column_slice(&dq);
        let twist = &self.jac * dqv;
        let r = pose.rotation;
        let width = match (self.fingers, &self.rigid) {
            (Some([l, r]), _) => self.joint_coord(l, 0).0 + self.joint_coord(r, 0).0,
            (None, rigid) => rigid.unwrap_or(0.0),
        };
        Ok(RobotState {
            time: self.time,
            q,
            dq,
            tau: self.gravity_torques(&q),
            q_d: self.q_d,
            ee_position: pose.translation.vector.into(),
            ee_orientation: [r.i, r.j, r.k, r.w],
            ee_velocity: twist.into(),
            gripper_width: width,
            command_success_rate: if self.started { 1.0 } else { 0.0 },
            errors: 0,
            reflex_reason: 0,
            robot_mode: if self.started { 2 } else { 1 },
        })
    }

    fn command(&mut self, command: &ArmCommand) -> Result<(), DriverError> {
        if !self.started {
            return Err(DriverError::NotStarted);
        }
        if !command.is_finite() {
            return Err(DriverError::NonFinite { what: "arm" });
        }
        self.integrate_target(command);
        self.apply_motor_targets();
        self.step_gripper();
        self.world.step();
        self.time += self.config.dt;
        Ok(())
    }

    fn gripper(&mut self, command: &GripperCommand) -> Result<(), DriverError> {
        if !self.started {
            return Err(DriverError::NotStarted);
        }
        command.validate()?;
        if let Some(opening) = self.rigid
            && (command.width - opening).abs() > 1e-9
        {
            return Err(DriverError::OutOfRange {
                what: "gripper width (the fingers are rigid: sim.rigid_fingers)",
                value: command.width,
                min: opening,
                max: opening,
            });
        }
        self.gripper = *command;
        Ok(())
    }

    fn period(&self) -> f64 {
        self.config.dt
    }

    fn joint_limits(&self) -> [(f64, f64); DOF] {
        std::array::from_fn(|i| (self.chain.joints[i].lower, self.chain.joints[i].upper))
    }

    fn velocity_limits(&self) -> [f64; DOF] {
        std::array::from_fn(|i| self.chain.joints[i].velocity)
    }
}

/// Joint positions that put `chain`'s tip (the TCP) at `position` with the hand pointing down
/// as in the ready posture, found by the differential IK from the ready posture (which is also
/// its null-space posture): the configuration an episode starting there starts from, on the
/// simulated arm and on a robot. `None` if it is out of reach.
pub fn ik_down(chain: &Chain, position: [f64; 3]) -> Option<[f64; DOF]> {
    let ready = chain.forward_kinematics(&PANDA_READY);
    let target = Isometry3::from_parts(
        Translation3::new(position[0], position[1], position[2]),
        ready.rotation,
    );
    let ik = DiffIk {
        damping: 0.01,
        limit_margin: 0.05,
        posture_gain: 1.0,
    };
    let q = ik.solve_pose(chain, &target, &PANDA_READY, 500, 1e-6)?;
    let mut out = [0.0; DOF];
    out.copy_from_slice(&q);
    Some(out)
}
