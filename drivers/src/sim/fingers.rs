//! Rigid fingers: the Panda's two finger links merged into the hand at a fixed opening.
//!
//! The peg scenes hold the peg rigidly in the hand and never move the fingers, yet each
//! jointed finger is a degree of freedom and a link of the arm's multibody, and the multibody's
//! mass matrix, its factorisation and every constraint's solve grow with both. With
//! `sim.rigid_fingers` the sim arm is built from a copy of the URDF in which the finger links'
//! collision shapes, visuals and inertia belong to the hand, placed where the fingers stand at
//! the given opening: the same shapes in the same places, 7 joints instead of 9.

use nalgebra::{Isometry3, Matrix3, Translation3, Vector3};

use advice_urdf::{PANDA_FINGERS, PANDA_HAND, origin_to_isometry, urdf_rs};

/// A finger link taken into the hand: its name and its pose in the hand's frame.
pub type MergedLink = (String, Isometry3<f64>);

/// `robot` with the finger joints of [`PANDA_FINGERS`] removed and their child links merged
/// into [`PANDA_HAND`], each finger at `opening / 2` (clamped to its joint limits). Also the
/// merged links with their poses in the hand, so that their frames can still be reported.
pub fn merge_fingers(
    robot: &urdf_rs::Robot,
    opening: f64,
) -> Result<(urdf_rs::Robot, Vec<MergedLink>), String> {
    let mut out = robot.clone();
    let mut merged = Vec::new();
    for name in PANDA_FINGERS {
        let index = out
            .joints
            .iter()
            .position(|j| j.name == name)
            .ok_or_else(|| format!("no finger joint `{name}`"))?;
        let joint = out.joints.remove(index);
        if joint.parent.link != PANDA_HAND {
            return Err(format!(
                "finger joint `{name}` hangs from `{}`, not from `{PANDA_HAND}`",
                joint.parent.link
            ));
        }
        if out.joints.iter().any(|j| j.parent.link == joint.child.link) {
            return Err(format!(
                "finger link `{}` carries other links; only a leaf can be merged",
                joint.child.link
            ));
        }
        let q = (opening / 2.0).clamp(joint.limit.lower, joint.limit.upper);
        let axis = Vector3::from(joint.axis.xyz.0);
        let finger_in_hand = origin_to_isometry(&joint.origin) * Translation3::from(axis * q);
        let link_index = out
            .links
            .iter()
            .position(|l| l.name == joint.child.link)
            .ok_or_else(|| format!("no finger link `{}`", joint.child.link))?;
        let finger = out.links.remove(link_index);
        let hand = out
            .links
            .iter_mut()
            .find(|l| l.name == PANDA_HAND)
            .ok_or_else(|| format!("no link `{PANDA_HAND}`"))?;
        let name = finger.name.clone();
        absorb(hand, finger, &finger_in_hand);
        merged.push((name, finger_in_hand));
    }
    Ok((out, merged))
}

/// `link`, at `pose` in `carrier`'s frame, made part of `carrier`: its collision shapes and
/// visuals in the same places, its inertial added to the carrier's.
pub(super) fn absorb(carrier: &mut urdf_rs::Link, link: urdf_rs::Link, pose: &Isometry3<f64>) {
    for mut c in link.collision {
        c.origin = to_origin(&(pose * origin_to_isometry(&c.origin)));
        carrier.collision.push(c);
    }
    for mut v in link.visual {
        v.origin = to_origin(&(pose * origin_to_isometry(&v.origin)));
        carrier.visual.push(v);
    }
    carrier.inertial = combine(&carrier.inertial, &link.inertial, pose);
}

pub(super) fn to_origin(pose: &Isometry3<f64>) -> urdf_rs::Pose {
    let (roll, pitch, yaw) = pose.rotation.euler_angles();
    let t = pose.translation.vector;
    urdf_rs::Pose {
        xyz: urdf_rs::Vec3([t.x, t.y, t.z]),
        rpy: urdf_rs::Vec3([roll, pitch, yaw]),
    }
}

fn tensor(i: &urdf_rs::Inertia) -> Matrix3<f64> {
    Matrix3::new(
        i.ixx, i.ixy, i.ixz, //
        i.ixy, i.iyy, i.iyz, //
        i.ixz, i.iyz, i.izz,
    )
}

/// One rigid body's inertial from the hand's and a finger's (at `finger_in_hand`), in the
/// hand's frame: the masses add, the centre of mass is their weighted mean, and each
/// rotational inertia is rotated into the hand's axes and moved to it (parallel axes).
fn combine(
    hand: &urdf_rs::Inertial,
    finger: &urdf_rs::Inertial,
    finger_in_hand: &Isometry3<f64>,
) -> urdf_rs::Inertial {
    let parts = [
        (origin_to_isometry(&hand.origin), hand),
        (finger_in_hand * origin_to_isometry(&finger.origin), finger),
    ];
    let mass: f64 = parts.iter().map(|(_, p)| p.mass.value).sum();
    if mass <= 0.0 {
        return hand.clone();
    }
    let centre = parts
        .iter()
        .map(|(pose, p)| pose.translation.vector * p.mass.value)
        .sum::<Vector3<f64>>()
        / mass;
    let mut total = Matrix3::zeros();
    for (pose, p) in &parts {
        let r = pose.rotation.to_rotation_matrix();
        let d = pose.translation.vector - centre;
        total += r.matrix() * tensor(&p.inertia) * r.matrix().transpose()
            + p.mass.value * (Matrix3::identity() * d.norm_squared() - d * d.transpose());
    }
    urdf_rs::Inertial {
        origin: urdf_rs::Pose {
            xyz: urdf_rs::Vec3([centre.x, centre.y, centre.z]),
            rpy: urdf_rs::Vec3([0.0; 3]),
        },
        mass: urdf_rs::Mass { value: mass },
        inertia: urdf_rs::Inertia {
            ixx: total[(0, 0)],
            ixy: total[(0, 1)],
            ixz: total[(0, 2)],
            iyy: total[(1, 1)],
            iyz: total[(1, 2)],
            izz: total[(2, 2)],
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use advice_urdf::RobotModel;

    #[test]
    fn the_merged_hand_keeps_every_shape_in_place_and_the_mass() {
        let model = RobotModel::panda();
        let robot = model.urdf();
        let (merged, links) = merge_fingers(robot, 0.02).expect("merge");
        assert_eq!(merged.joints.len(), robot.joints.len() - 2);
        assert_eq!(merged.links.len(), robot.links.len() - 2);
        assert_eq!(links.len(), 2);
        let hand = |r: &urdf_rs::Robot| r.links.iter().find(|l| l.name == PANDA_HAND).cloned();
        let (before, after) = (hand(robot).unwrap(), hand(&merged).unwrap());
        let finger_count: usize = robot
            .links
            .iter()
            .filter(|l| l.name.contains("finger"))
            .map(|l| l.collision.len())
            .sum();
        assert_eq!(after.collision.len(), before.collision.len() + finger_count);
        let mass: f64 = robot
            .links
            .iter()
            .filter(|l| l.name == PANDA_HAND || l.name.contains("finger"))
            .map(|l| l.inertial.mass.value)
            .sum();
        assert!((after.inertial.mass.value - mass).abs() < 1e-12);
        // The left finger's box, 1 cm out along +y (opening 2 cm), in the hand's frame.
        let left = &robot
            .links
            .iter()
            .find(|l| l.name == "panda_leftfinger")
            .unwrap();
        let joint = robot
            .joints
            .iter()
            .find(|j| j.name == PANDA_FINGERS[0])
            .unwrap();
        let expected = origin_to_isometry(&joint.origin)
            * Translation3::new(0.0, 0.01, 0.0)
            * origin_to_isometry(&left.collision[0].origin);
        let got = origin_to_isometry(&after.collision[before.collision.len()].origin);
        assert!((got.translation.vector - expected.translation.vector).norm() < 1e-12);
        assert!(got.rotation.angle_to(&expected.rotation) < 1e-12);
    }

    #[test]
    fn a_finger_joint_that_is_missing_is_named() {
        let model = RobotModel::panda();
        let mut robot = model.urdf().clone();
        robot.joints.retain(|j| j.name != PANDA_FINGERS[1]);
        let error = merge_fingers(&robot, 0.02).unwrap_err();
        assert!(error.contains(PANDA_FINGERS[1]), "{error}");
    }
}
