//! Malformed and inconsistent URDFs are refused with an error naming the element and file.

use advice_urdf::{PANDA_URDF, RobotModel, UrdfError};

fn load(text: &str) -> UrdfError {
    RobotModel::from_str(text, "bad.urdf").expect_err("must be refused")
}

#[test]
fn unknown_parent_link_names_joint_link_and_file() {
    let text = PANDA_URDF.replacen(
        "<parent link=\"panda_link2\"/>",
        "<parent link=\"panda_link99\"/>",
        1,
    );
    let err = load(&text);
    assert!(
        matches!(err, UrdfError::UnknownLink { ref link, role: "parent", .. } if link == "panda_link99")
    );
    let msg = err.to_string();
    assert!(msg.starts_with("bad.urdf:"), "{msg}");
    assert!(
        msg.contains("panda_joint3") && msg.contains("panda_link99"),
        "{msg}"
    );
}

#[test]
fn cycle_is_refused() {
    // Make link0 the child of link7: link0 -> ... -> link7 -> link0.
    let text = PANDA_URDF.replacen(
        "</robot>",
        "<joint name=\"loop\" type=\"fixed\"><parent link=\"panda_link7\"/><child link=\"panda_link0\"/></joint></robot>",
        1,
    );
    let err = load(&text);
    assert!(matches!(err, UrdfError::NotATree { .. }), "{err}");
    assert!(err.to_string().contains("cycle"), "{err}");
}

#[test]
fn two_parents_are_refused() {
    let text = PANDA_URDF.replacen(
        "</robot>",
        "<joint name=\"extra\" type=\"fixed\"><parent link=\"panda_link0\"/><child link=\"panda_link3\"/></joint></robot>",
        1,
    );
    assert!(load(&text).to_string().contains("two parents"));
}

#[test]
fn missing_axis_is_refused() {
    let text = PANDA_URDF.replacen(
        "<child link=\"panda_link4\"/>\n    <axis xyz=\"0 0 1\"/>",
        "<child link=\"panda_link4\"/>",
        1,
    );
    let err = load(&text);
    assert!(
        matches!(err, UrdfError::MissingAxis { ref joint, .. } if joint == "panda_joint4"),
        "{err}"
    );
}

#[test]
fn unparsable_number_names_element_attribute_and_line() {
    let text = PANDA_URDF.replacen("effort=\"12\"", "effort=\"twelve\"", 1);
    let err = load(&text);
    let UrdfError::BadNumber {
        ref element,
        ref attribute,
        line,
        ..
    } = err
    else {
        panic!("{err}")
    };
    assert_eq!(element, "panda_joint5 / limit");
    assert_eq!(attribute, "effort");
    assert_eq!(
        PANDA_URDF
            .lines()
            .nth(line as usize - 1)
            .map(|l| l.contains("effort=\"12\"")),
        Some(true)
    );
    let text = PANDA_URDF.replacen("xyz=\"0 0 0.333\"", "xyz=\"0 0\"", 1);
    assert!(load(&text).to_string().contains("3 finite numbers"));
}

#[test]
fn malformed_xml_and_missing_file_are_errors() {
    assert!(matches!(
        load("<robot name=\"x\"><link name=\"a\">"),
        UrdfError::Xml { .. }
    ));
    assert!(matches!(load("<robt/>"), UrdfError::Structure { .. }));
    let err = RobotModel::from_file("/nonexistent/robot.urdf").unwrap_err();
    assert!(err.to_string().contains("/nonexistent/robot.urdf"));
}

#[test]
fn chain_between_unrelated_links_is_refused() {
    let panda = RobotModel::panda();
    assert!(panda.chain("panda_link0", "panda_hand_tcp").is_ok());
    assert!(
        panda
            .chain("panda_leftfinger", "panda_hand_tcp")
            .unwrap_err()
            .to_string()
            .contains("not an ancestor")
    );
    assert!(
        panda
            .chain("panda_link0", "no_such_link")
            .unwrap_err()
            .to_string()
            .contains("no link")
    );
}
