//! Rigid-body dynamics of a chain from the URDF's inertias: what libfranka's `Model` offers
//! (gravity, Coriolis, mass matrix) and the inverse dynamics they come from (recursive
//! Newton-Euler). Links that hang off a moving joint through fixed joints, or through joints
//! outside the chain (the fingers, held at 0), are lumped into that joint's body.

use std::path::Path;

use nalgebra::{DMatrix, Isometry3, Matrix3, Rotation3, Unit, Vector3};
use rapier3d_urdf::urdf_rs;

use crate::chain::{Chain, JointKind, origin_to_isometry};
use crate::error::UrdfError;

/// Standard gravity, along -z of the base (m/s^2).
pub const GRAVITY: f64 = 9.81;

/// One moving body: mass, centre of mass and rotational inertia about it, in its joint's
/// (moved) frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Body {
    /// Mass (kg).
    pub mass: f64,
    /// Centre of mass (m).
    pub com: Vector3<f64>,
    /// Inertia about the centre of mass (kg m^2).
    pub inertia: Matrix3<f64>,
}

impl Body {
    const NONE: Self = Self {
        mass: 0.0,
        com: Vector3::new(0.0, 0.0, 0.0),
        inertia: Matrix3::new(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    };

    /// `self` and `other` as one rigid body (parallel axis theorem).
    fn join(&self, other: &Body) -> Body {
        let mass = self.mass + other.mass;
        if mass <= 0.0 {
            return *self;
        }
        let com = (self.com * self.mass + other.com * other.mass) / mass;
        let shift = |b: &Body| {
            let d = b.com - com;
            b.inertia + b.mass * (Matrix3::identity() * d.dot(&d) - d * d.transpose())
        };
        Body {
            mass,
            com,
            inertia: shift(self) + shift(other),
        }
    }
}

/// The dynamics of a chain.
#[derive(Debug, Clone)]
pub struct Dynamics {
    chain: Chain,
    bodies: Vec<Body>,
}

impl Dynamics {
    /// The dynamics of `chain` in `robot` (the chain's joints must be `robot`'s).
    pub fn new(robot: &urdf_rs::Robot, source: &Path, chain: &Chain) -> Result<Self, UrdfError> {
        let no_chain = |reason: String| UrdfError::NoChain {
            source_path: source.to_path_buf(),
            base: chain.base.clone(),
            tip: chain.tip.clone(),
            reason,
        };
        let in_chain = |name: &str| chain.joints.iter().any(|j| j.name == name);
        let mut bodies = Vec::with_capacity(chain.dof());
        for cj in &chain.joints {
            let joint = robot
                .joints
                .iter()
                .find(|j| j.name == cj.name)
                .ok_or_else(|| no_chain(format!("no joint `{}`", cj.name)))?;
            // Every link rigidly attached after this joint, with its pose in the moved frame.
            let mut body = Body::NONE;
            let mut stack = vec![(joint.child.link.clone(), Isometry3::identity())];
            while let Some((link_name, pose)) = stack.pop() {
                if let Some(link) = robot.links.iter().find(|l| l.name == link_name) {
                    let i = &link.inertial;
                    let at = pose * origin_to_isometry(&i.origin);
                    let r = at.rotation.to_rotation_matrix();
                    let local = Matrix3::new(
                        i.inertia.ixx,
                        i.inertia.ixy,
                        i.inertia.ixz,
                        i.inertia.ixy,
                        i.inertia.iyy,
                        i.inertia.iyz,
                        i.inertia.ixz,
                        i.inertia.iyz,
                        i.inertia.izz,
                    );
                    let part = Body {
                        mass: i.mass.value,
                        com: at.translation.vector,
                        inertia: r.matrix() * local * r.matrix().transpose(),
                    };
                    body = body.join(&part);
                }
                for child in robot.joints.iter().filter(|j| j.parent.link == link_name) {
                    if in_chain(&child.name) {
                        continue; // the next body
                    }
                    // Fixed, or outside the chain: held at its zero position.
                    stack.push((
                        child.child.link.clone(),
                        pose * origin_to_isometry(&child.origin),
                    ));
                }
            }
            bodies.push(body);
        }
        Ok(Self {
            chain: chain.clone(),
            bodies,
        })
    }

    /// The bodies, base to tip.
    pub fn bodies(&self) -> &[Body] {
        &self.bodies
    }

    /// Joint forces that give accelerations `qdd` at `q`, `qd` under gravity: recursive
    /// Newton-Euler, in each body's frame. Writes into `tau`.
    pub fn inverse_dynamics(
        &self,
        q: &[f64],
        qd: &[f64],
        qdd: &[f64],
        gravity: f64,
        tau: &mut [f64],
    ) {
        let n = self.chain.dof();
        debug_assert!(q.len() >= n && qd.len() >= n && qdd.len() >= n && tau.len() >= n);
        let mut rot = [Matrix3::identity(); crate::ik::MAX_DOF];
        let mut pos = [Vector3::zeros(); crate::ik::MAX_DOF];
        let mut force = [Vector3::zeros(); crate::ik::MAX_DOF];
        let mut torque = [Vector3::zeros(); crate::ik::MAX_DOF];
        let (mut w, mut dw) = (Vector3::zeros(), Vector3::zeros());
        // The base accelerates upwards: gravity for free.
        let mut a = Vector3::new(0.0, 0.0, gravity);
        for i in 0..n {
            let j = &self.chain.joints[i];
            let z = j.axis.into_inner();
            let (motion_r, motion_p) = match j.kind {
                JointKind::Revolute => (
                    Rotation3::from_axis_angle(&Unit::new_unchecked(z), q[i]),
                    Vector3::zeros(),
                ),
                JointKind::Prismatic => (Rotation3::identity(), z * q[i]),
            };
            let r = j.origin.rotation.to_rotation_matrix() * motion_r;
            let p = j.origin.translation.vector + j.origin.rotation * motion_p;
            let rt = r.matrix().transpose();
            // Linear acceleration of this frame's origin, from the previous frame's motion.
            let a_new = rt * (a + dw.cross(&p) + w.cross(&w.cross(&p)));
            let (w_new, dw_new, a_new) = match j.kind {
                JointKind::Revolute => {
                    let w_new = rt * w + z * qd[i];
                    let dw_new = rt * dw + z * qdd[i] + (rt * w).cross(&(z * qd[i]));
                    (w_new, dw_new, a_new)
                }
                JointKind::Prismatic => {
                    let w_new = rt * w;
                    let dw_new = rt * dw;
                    let a_new = a_new + z * qdd[i] + 2.0 * w_new.cross(&(z * qd[i]));
                    (w_new, dw_new, a_new)
                }
            };
            (w, dw, a) = (w_new, dw_new, a_new);
            let b = &self.bodies[i];
            let ac = a + dw.cross(&b.com) + w.cross(&w.cross(&b.com));
            force[i] = b.mass * ac;
            torque[i] = b.inertia * dw + w.cross(&(b.inertia * w));
            rot[i] = *r.matrix();
            pos[i] = p;
        }
        let (mut f, mut m) = (Vector3::zeros(), Vector3::zeros());
        for i in (0..n).rev() {
            let b = &self.bodies[i];
            let (f_child, m_child) = if i + 1 < n {
                let r = rot[i + 1];
                let fc = r * f;
                (fc, r * m + pos[i + 1].cross(&fc))
            } else {
                (Vector3::zeros(), Vector3::zeros())
            };
            f = force[i] + f_child;
            m = torque[i] + b.com.cross(&force[i]) + m_child;
            let z = self.chain.joints[i].axis.into_inner();
            tau[i] = match self.chain.joints[i].kind {
                JointKind::Revolute => m.dot(&z),
                JointKind::Prismatic => f.dot(&z),
            };
        }
    }

    /// Gravity torques at `q` (libfranka's `Model::gravity`).
    pub fn gravity(&self, q: &[f64], tau: &mut [f64]) {
        let zero = [0.0; crate::ik::MAX_DOF];
        self.inverse_dynamics(q, &zero, &zero, GRAVITY, tau);
    }

    /// Coriolis and centrifugal torques `C(q, qd) qd` (libfranka's `Model::coriolis`).
    pub fn coriolis(&self, q: &[f64], qd: &[f64], tau: &mut [f64]) {
        let zero = [0.0; crate::ik::MAX_DOF];
        self.inverse_dynamics(q, qd, &zero, 0.0, tau);
    }

    /// The joint-space mass matrix at `q` (libfranka's `Model::mass`), column by column.
    pub fn mass_matrix(&self, q: &[f64]) -> DMatrix<f64> {
        let n = self.chain.dof();
        let zero = [0.0; crate::ik::MAX_DOF];
        let mut m = DMatrix::zeros(n, n);
        let mut col = [0.0; crate::ik::MAX_DOF];
        for j in 0..n {
            let mut e = [0.0; crate::ik::MAX_DOF];
            e[j] = 1.0;
            self.inverse_dynamics(q, &zero, &e, 0.0, &mut col);
            for i in 0..n {
                m[(i, j)] = col[i];
            }
        }
        m
    }
}
