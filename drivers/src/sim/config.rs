//! Settings of the simulated arm (the `[sim]` section of a config).

use serde::{Deserialize, Serialize};

/// Physics and controller settings of [`super::SimArm`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    /// Robot description: a URDF path, or "" for the bundled Franka Panda.
    pub urdf: String,
    /// Physics step and control period (s). Franka: 0.001.
    pub dt: f64,
    /// Solver iterations per step (rapier substeps); the main cost of a step.
    pub solver_iterations: usize,
    /// Contact stiffness (Hz) of rapier's soft contacts; higher keeps fingers from sinking in.
    pub contact_natural_frequency: f64,
    /// Allowed penetration, as a fraction of the length unit (1 m).
    pub allowed_linear_error: f64,
    /// Contact prediction distance, as a fraction of the length unit.
    pub prediction_distance: f64,
    /// Reuse contacts between steps (faster, but can jam a peg at the rim of a tight hole).
    pub contact_recycling: bool,
    /// Continuous collision detection (rapier CCD substeps); off is faster, and nothing here
    /// moves fast enough to tunnel at 1 ms steps.
    pub ccd: bool,
    /// Stabilization (position-correction) iterations per solver iteration.
    pub stabilization_iterations: usize,
    /// Velocity (PGS) iterations per solver iteration: more convergence of the contacts and
    /// joints without another substep, so without rebuilding the arm's mass matrix.
    pub pgs_iterations: usize,
    /// Stiffness of the joint position motors (rapier acceleration-based model).
    pub motor_stiffness: f64,
    /// Damping of the joint position motors.
    pub motor_damping: f64,
    /// Largest lag (rad) of the commanded joint position behind the measured one; bounds the
    /// force the arm can build up against an obstacle, like a Franka's impedance.
    pub max_joint_lag: f64,
    /// Gain (1/s) pulling the commanded pose back onto the integrated Cartesian reference.
    pub cartesian_gain: f64,
    /// Damping of the differential IK.
    pub ik_damping: f64,
    /// Null-space gain (1/s) towards the start posture.
    pub posture_gain: f64,
    /// Most force (N) one finger presses with, whatever a gripper command asks.
    pub max_finger_force: f64,
    /// The fingers as part of the hand, fixed where they hold the peg (the peg scenes; in an
    /// empty scene fully open): 7 joints instead of 9, a cheaper step. Refused with pick and
    /// place, which grasps with the fingers. A gripper command then must ask for that width.
    pub rigid_fingers: bool,
    /// Every link that hangs from its parent by a fixed joint merged into the parent (on the
    /// Panda: the hand into link7), the same shapes and inertia in one body: one multibody
    /// link fewer, a cheaper step, the same motion up to rounding.
    pub merge_fixed_links: bool,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            urdf: String::new(),
            dt: 0.001,
            solver_iterations: 1,
            contact_natural_frequency: 100.0,
            allowed_linear_error: 2e-4,
            prediction_distance: 2e-3,
            contact_recycling: false,
            ccd: false,
            stabilization_iterations: 1,
            pgs_iterations: 1,
            motor_stiffness: 1e6,
            motor_damping: 2e3,
            max_joint_lag: 0.05,
            cartesian_gain: 20.0,
            ik_damping: 0.01,
            posture_gain: 1.0,
            max_finger_force: 70.0,
            rigid_fingers: false,
            merge_fixed_links: false,
        }
    }
}
