//! Fixed links merged into their parents (`sim.merge_fixed_links`).
//!
//! A link that hangs from its parent by a fixed joint moves with it, yet in rapier's multibody
//! it is a link of its own: the mass matrix, the Coriolis terms and the forward kinematics are
//! computed for it at every substep. On the Panda that is the hand (through the empty
//! `panda_link8`) on `panda_link7`. With `sim.merge_fixed_links` the sim arm is built from a
//! copy of the URDF in which every such link's collision shapes, visuals and inertia belong to
//! its parent, and the joints it carried hang from the parent with their origins composed:
//! the same bodies rigidly joined, one multibody link fewer. Rigid bodies joined by a fixed
//! joint of a reduced-coordinate multibody are one rigid body, so the motion is the same up
//! to rounding.

use nalgebra::Isometry3;

use advice_urdf::{origin_to_isometry, urdf_rs};

use super::fingers::{absorb, to_origin};

/// A link taken into another: its name, the link that now carries it, and its pose in that
/// link's frame.
#[derive(Debug, Clone, PartialEq)]
pub struct CarriedLink {
    /// The merged link's URDF name.
    pub name: String,
    /// The link whose body it is part of.
    pub carrier: String,
    /// Its pose in the carrier's frame.
    pub pose: Isometry3<f64>,
}

/// `robot` with every link that hangs from its parent by a fixed joint merged into the parent,
/// and the merged links that have shapes or mass with their carriers and poses, so that their
/// frames can still be reported. Empty links are merged too, and not listed (rapier drops
/// them anyway).
pub fn merge_fixed_links(robot: &urdf_rs::Robot) -> (urdf_rs::Robot, Vec<CarriedLink>) {
    let mut out = robot.clone();
    let mut carried: Vec<CarriedLink> = Vec::new();
    let is_link = |robot: &urdf_rs::Robot, name: &str| robot.links.iter().any(|l| l.name == name);
    // A fixed joint between two links of the robot (one to a link that is not there is left).
    while let Some(index) = out.joints.iter().position(|j| {
        matches!(j.joint_type, urdf_rs::JointType::Fixed)
            && j.parent.link != j.child.link
            && is_link(&out, &j.parent.link)
            && is_link(&out, &j.child.link)
    }) {
        let joint = out.joints.remove(index);
        let (parent, child) = (joint.parent.link, joint.child.link);
        let in_parent = origin_to_isometry(&joint.origin);
        let child_index = out
            .links
            .iter()
            .position(|l| l.name == child)
            .expect("a link");
        let link = out.links.remove(child_index);
        let empty =
            link.collision.is_empty() && link.visual.is_empty() && link.inertial.mass.value == 0.0;
        let carrier = out
            .links
            .iter_mut()
            .find(|l| l.name == parent)
            .expect("a link");
        absorb(carrier, link, &in_parent);
        for j in out.joints.iter_mut().filter(|j| j.parent.link == child) {
            j.parent.link = parent.clone();
            j.origin = to_origin(&(in_parent * origin_to_isometry(&j.origin)));
        }
        for c in carried.iter_mut().filter(|c| c.carrier == child) {
            c.carrier = parent.clone();
            c.pose = in_parent * c.pose;
        }
        if !empty {
            carried.push(CarriedLink {
                name: child,
                carrier: parent,
                pose: in_parent,
            });
        }
    }
    (out, carried)
}

#[cfg(test)]
mod tests {
    use super::*;
    use advice_urdf::{PANDA_BASE, PANDA_HAND, RobotModel};

    fn link<'a>(robot: &'a urdf_rs::Robot, name: &str) -> &'a urdf_rs::Link {
        robot.links.iter().find(|l| l.name == name).unwrap()
    }

    #[test]
    fn the_hand_becomes_part_of_link7_with_its_shapes_mass_and_fingers_in_place() {
        let model = RobotModel::panda();
        let robot = model.urdf();
        let (merged, carried) = merge_fixed_links(robot);
        // link8, the hand and the TCP frame are gone; the moving joints stay.
        let fixed = robot
            .joints
            .iter()
            .filter(|j| matches!(j.joint_type, urdf_rs::JointType::Fixed))
            .count();
        assert_eq!(fixed, 3);
        assert_eq!(merged.joints.len(), robot.joints.len() - fixed);
        assert_eq!(merged.links.len(), robot.links.len() - fixed);
        // The hand is listed on link7; the empty link8 and TCP frame are not.
        let names: Vec<&str> = carried.iter().map(|c| c.name.as_str()).collect();
        assert_eq!(names, [PANDA_HAND]);
        assert_eq!(carried[0].carrier, "panda_link7");
        // The hand is where the kinematic chain puts it, at any joint position.
        let q = [0.3, -0.4, 0.2, -2.0, 0.1, 1.7, 0.6];
        let seven = model
            .chain(PANDA_BASE, "panda_link7")
            .unwrap()
            .forward_kinematics(&q);
        for c in &carried {
            let truth = model
                .chain(PANDA_BASE, &c.name)
                .unwrap()
                .forward_kinematics(&q);
            let got = seven * c.pose;
            assert!(
                (got.translation.vector - truth.translation.vector).norm() < 1e-12,
                "{}",
                c.name
            );
            assert!(got.rotation.angle_to(&truth.rotation) < 1e-12, "{}", c.name);
        }
        // The hand's shapes join link7's, and the masses add.
        let (seven_before, hand) = (link(robot, "panda_link7"), link(robot, PANDA_HAND));
        let seven_after = link(&merged, "panda_link7");
        assert_eq!(
            seven_after.collision.len(),
            seven_before.collision.len() + hand.collision.len()
        );
        let mass = seven_before.inertial.mass.value + hand.inertial.mass.value;
        assert!((seven_after.inertial.mass.value - mass).abs() < 1e-12);
        // The fingers hang from link7, at the hand's pose composed with their own origins.
        let hand_pose = carried.iter().find(|c| c.name == PANDA_HAND).unwrap().pose;
        for name in advice_urdf::PANDA_FINGERS {
            let before = robot.joints.iter().find(|j| j.name == name).unwrap();
            let after = merged.joints.iter().find(|j| j.name == name).unwrap();
            assert_eq!(after.parent.link, "panda_link7");
            let expected = hand_pose * origin_to_isometry(&before.origin);
            let got = origin_to_isometry(&after.origin);
            assert!((got.translation.vector - expected.translation.vector).norm() < 1e-12);
            assert!(got.rotation.angle_to(&expected.rotation) < 1e-12);
        }
    }

    #[test]
    fn a_fixed_joint_to_a_link_that_is_not_there_is_left_as_it_is() {
        let mut robot = RobotModel::panda().urdf().clone();
        let joint = robot
            .joints
            .iter_mut()
            .find(|j| j.child.link == PANDA_HAND)
            .unwrap();
        joint.parent.link = "no_such_link".into();
        let (merged, carried) = merge_fixed_links(&robot);
        // The hand keeps its joint and its own body; link8 and the TCP frame still merge.
        assert!(merged.joints.iter().any(|j| j.child.link == PANDA_HAND));
        assert!(merged.links.iter().any(|l| l.name == PANDA_HAND));
        assert_eq!(merged.joints.len(), robot.joints.len() - 2);
        assert!(carried.iter().all(|c| c.name != PANDA_HAND));
    }

    #[test]
    fn a_robot_without_fixed_joints_is_unchanged() {
        let (once, _) = merge_fixed_links(RobotModel::panda().urdf());
        let (twice, carried) = merge_fixed_links(&once);
        assert!(carried.is_empty());
        assert_eq!(twice.links.len(), once.links.len());
        assert_eq!(twice.joints.len(), once.joints.len());
    }
}
