//! The robot model an FR3 serves over GetRobotModel.

/// `urdf` as an FR3 serves its model (GetRobotModel): the seven arm joints carry Franka's
/// `<position_based_velocity_limits>` (libfranka 0.18+ reads them), and the fingers (links
/// and joints) are left out: libfranka builds its dynamics model for exactly seven joints and
/// finds them by the suffix `joint1`..`joint7`, which `panda_finger_joint1` would also match.
/// The limits' offset is 0 and the deceleration the Panda's joint acceleration limit, so the
/// envelope libfranka computes, `min(v_max, sqrt(2 a (q_max - q)))`, is the one this robot
/// brakes by.
pub fn with_fci_limits(urdf: &str) -> String {
    let mut out = String::with_capacity(urdf.len() + 1024);
    let mut rest = urdf;
    loop {
        let next = ["<joint ", "<link "]
            .iter()
            .filter_map(|tag| rest.find(tag).map(|at| (at, *tag)))
            .min();
        let Some((at, tag)) = next else { break };
        let close = if tag == "<joint " {
            "</joint>"
        } else {
            "</link>"
        };
        let (before, from) = rest.split_at(at);
        out.push_str(before);
        let head_end = from.find('>').map_or(from.len(), |i| i + 1);
        let self_closing = from[..head_end].ends_with("/>");
        let end = if self_closing {
            head_end
        } else {
            from.find(close).map_or(from.len(), |i| i + close.len())
        };
        let element = &from[..end];
        rest = &from[end..];
        let head = &from[..head_end];
        if head.contains("finger") {
            continue; // the fingers are not part of the robot's model
        }
        let index = (1..=7).find(|i| head.contains(&format!("joint{i}\"")));
        match index {
            Some(i) if tag == "<joint " && !element.contains("position_based_velocity_limits") => {
                let a = crate::sim::PANDA_JOINT_ACCELERATION[i - 1];
                let body = &element[..element.len() - close.len()];
                out.push_str(body);
                out.push_str(&format!(
                    "  <position_based_velocity_limits velocity_offset=\"0.0\" deceleration_limit=\"{a}\"/>\n  "
                ));
                out.push_str(close);
            }
            _ => out.push_str(element),
        }
    }
    out.push_str(rest);
    out
}
