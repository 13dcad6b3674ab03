//! A serial kinematic chain between two links: forward kinematics and the geometric Jacobian.

use std::path::Path;

use nalgebra::{Isometry3, Matrix6xX, Point3, Translation3, Unit, UnitQuaternion, Vector3};
use rapier3d_urdf::urdf_rs;

use crate::error::UrdfError;

/// How a moving joint moves.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JointKind {
    /// Rotation about the axis (revolute or continuous).
    Revolute,
    /// Translation along the axis.
    Prismatic,
}

/// One moving joint of a chain, with the fixed joints before it folded into its origin.
#[derive(Debug, Clone)]
pub struct ChainJoint {
    /// URDF joint name.
    pub name: String,
    /// Revolute or prismatic.
    pub kind: JointKind,
    /// Pose of the joint frame in the previous moving joint's (moved) frame.
    pub origin: Isometry3<f64>,
    /// Joint axis in the joint frame.
    pub axis: Unit<Vector3<f64>>,
    /// Lower position limit (rad or m; `-inf` for continuous joints).
    pub lower: f64,
    /// Upper position limit.
    pub upper: f64,
    /// Velocity limit (rad/s or m/s).
    pub velocity: f64,
    /// Effort limit (N m or N).
    pub effort: f64,
}

/// The moving joints from a base link to a tip link.
#[derive(Debug, Clone)]
pub struct Chain {
    /// Base link name.
    pub base: String,
    /// Tip link name.
    pub tip: String,
    /// Moving joints, base to tip.
    pub joints: Vec<ChainJoint>,
    /// Pose of the tip link in the last moving joint's (moved) frame.
    pub tip_offset: Isometry3<f64>,
}

/// URDF `<origin>` as an isometry (rpy is fixed-axis roll, pitch, yaw: `Rz * Ry * Rx`).
pub fn origin_to_isometry(pose: &urdf_rs::Pose) -> Isometry3<f64> {
    let [x, y, z] = pose.xyz.0;
    let [roll, pitch, yaw] = pose.rpy.0;
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_euler_angles(roll, pitch, yaw),
    )
}

impl Chain {
    /// The chain from `base` to `tip` in `robot`.
    pub fn between(
        robot: &urdf_rs::Robot,
        source: &Path,
        base: &str,
        tip: &str,
    ) -> Result<Self, UrdfError> {
        let no_chain = |reason: String| UrdfError::NoChain {
            source_path: source.to_path_buf(),
            base: base.to_string(),
            tip: tip.to_string(),
            reason,
        };
        for link in [base, tip] {
            if !robot.links.iter().any(|l| l.name == link) {
                return Err(no_chain(format!("there is no link `{link}`")));
            }
        }
        // Walk up from the tip to the base.
        let mut path = Vec::new();
        let mut at = tip;
        while at != base {
            let joint = robot
                .joints
                .iter()
                .find(|j| j.child.link == at)
                .ok_or_else(|| no_chain(format!("`{base}` is not an ancestor of `{tip}`")))?;
            path.push(joint);
            at = &joint.parent.link;
        }
        path.reverse();

        let mut joints = Vec::new();
        let mut pending = Isometry3::identity();
        for joint in path {
            let origin = pending * origin_to_isometry(&joint.origin);
            let kind = match joint.joint_type {
                urdf_rs::JointType::Fixed => {
                    pending = origin;
                    continue;
                }
                urdf_rs::JointType::Revolute | urdf_rs::JointType::Continuous => {
                    JointKind::Revolute
                }
                urdf_rs::JointType::Prismatic => JointKind::Prismatic,
                ref other => {
                    return Err(no_chain(format!(
                        "joint `{}` is {other:?}; a chain holds revolute, continuous, prismatic and fixed joints",
                        joint.name
                    )));
                }
            };
            let [ax, ay, az] = joint.axis.xyz.0;
            let continuous = matches!(joint.joint_type, urdf_rs::JointType::Continuous);
            joints.push(ChainJoint {
                name: joint.name.clone(),
                kind,
                origin,
                axis: Unit::new_normalize(Vector3::new(ax, ay, az)),
                lower: if continuous {
                    f64::NEG_INFINITY
                } else {
                    joint.limit.lower
                },
                upper: if continuous {
                    f64::INFINITY
                } else {
                    joint.limit.upper
                },
                velocity: joint.limit.velocity,
                effort: joint.limit.effort,
            });
            pending = Isometry3::identity();
        }
        Ok(Self {
            base: base.to_string(),
            tip: tip.to_string(),
            joints,
            tip_offset: pending,
        })
    }

    /// Number of moving joints.
    pub fn dof(&self) -> usize {
        self.joints.len()
    }

    /// Pose of the tip in the base frame. `q` has one entry per moving joint.
    pub fn forward_kinematics(&self, q: &[f64]) -> Isometry3<f64> {
        assert_eq!(
            q.len(),
            self.dof(),
            "forward_kinematics: q has the wrong length"
        );
        let mut pose = Isometry3::identity();
        for (joint, &qi) in self.joints.iter().zip(q) {
            pose = pose * joint.origin * joint.motion(qi);
        }
        pose * self.tip_offset
    }

    /// Tip pose and the geometric Jacobian in the base frame: rows 0-2 linear velocity of the
    /// tip origin, rows 3-5 angular velocity. `jac` must be 6 x dof; nothing is allocated.
    pub fn jacobian(&self, q: &[f64], jac: &mut Matrix6xX<f64>) -> Isometry3<f64> {
        assert_eq!(q.len(), self.dof(), "jacobian: q has the wrong length");
        assert_eq!(
            jac.ncols(),
            self.dof(),
            "jacobian: jac has the wrong number of columns"
        );
        let mut pose = Isometry3::identity();
        for (i, (joint, &qi)) in self.joints.iter().zip(q).enumerate() {
            let frame = pose * joint.origin;
            let z = frame.rotation * joint.axis.into_inner();
            let p = frame.translation.vector;
            // Store the axis and the joint origin for now; the linear part needs the tip.
            jac.fixed_view_mut::<3, 1>(0, i).copy_from(&p);
            jac.fixed_view_mut::<3, 1>(3, i).copy_from(&z);
            pose = frame * joint.motion(qi);
        }
        let tip = pose * self.tip_offset;
        let p_tip = tip.translation.vector;
        for (i, joint) in self.joints.iter().enumerate() {
            let p: Vector3<f64> = jac.fixed_view::<3, 1>(0, i).into_owned();
            let z: Vector3<f64> = jac.fixed_view::<3, 1>(3, i).into_owned();
            let (linear, angular) = match joint.kind {
                JointKind::Revolute => (z.cross(&(p_tip - p)), z),
                JointKind::Prismatic => (z, Vector3::zeros()),
            };
            jac.fixed_view_mut::<3, 1>(0, i).copy_from(&linear);
            jac.fixed_view_mut::<3, 1>(3, i).copy_from(&angular);
        }
        tip
    }

    /// Poses of every moving joint's child frame (after its motion), base to tip.
    pub fn joint_frames(&self, q: &[f64]) -> Vec<Isometry3<f64>> {
        let mut pose = Isometry3::identity();
        self.joints
            .iter()
            .zip(q)
            .map(|(joint, &qi)| {
                pose = pose * joint.origin * joint.motion(qi);
                pose
            })
            .collect()
    }

    /// The point `p` of the tip frame, in the base frame.
    pub fn tip_point(&self, q: &[f64], p: Point3<f64>) -> Point3<f64> {
        self.forward_kinematics(q) * p
    }
}

impl ChainJoint {
    /// The joint's motion at position `q`.
    pub fn motion(&self, q: f64) -> Isometry3<f64> {
        match self.kind {
            JointKind::Revolute => Isometry3::from_parts(
                Translation3::identity(),
                UnitQuaternion::from_axis_angle(&self.axis, q),
            ),
            JointKind::Prismatic => Isometry3::from_parts(
                Translation3::from(self.axis.into_inner() * q),
                UnitQuaternion::identity(),
            ),
        }
    }

    /// Whether `q` is inside the position limits.
    pub fn within_limits(&self, q: f64) -> bool {
        q >= self.lower && q <= self.upper
    }
}
