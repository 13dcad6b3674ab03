//! Loading a URDF: structural validation with line numbers, then urdf-rs.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use rapier3d_urdf::urdf_rs;
use roxmltree::{Document, Node};

use crate::chain::Chain;
use crate::dynamics::Dynamics;
use crate::error::UrdfError;

/// The bundled Franka Panda with the Franka Hand (`robots/panda.urdf`).
pub const PANDA_URDF: &str = include_str!("../robots/panda.urdf");
/// The label under which the bundled Panda reports errors.
pub const PANDA_SOURCE: &str = "<bundled>/robots/panda.urdf";

/// A validated robot description.
#[derive(Debug, Clone)]
pub struct RobotModel {
    source: PathBuf,
    robot: urdf_rs::Robot,
}

impl RobotModel {
    /// The bundled Franka Panda.
    pub fn panda() -> Self {
        Self::from_str(PANDA_URDF, PANDA_SOURCE).expect("the bundled panda.urdf is valid")
    }

    /// The robot of a config's `urdf` setting: the bundled Panda when `path` is empty, else
    /// the file.
    pub fn from_setting(path: &str) -> Result<Self, UrdfError> {
        if path.is_empty() {
            Ok(Self::panda())
        } else {
            Self::from_file(path)
        }
    }

    /// Reads and validates a URDF file.
    pub fn from_file(path: impl AsRef<Path>) -> Result<Self, UrdfError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|error| UrdfError::Io {
            source_path: path.to_path_buf(),
            error,
        })?;
        Self::from_str(&text, path)
    }

    /// Validates URDF text; `source` names it in errors.
    pub fn from_str(text: &str, source: impl AsRef<Path>) -> Result<Self, UrdfError> {
        let source = source.as_ref().to_path_buf();
        validate(text, &source)?;
        let robot = urdf_rs::read_from_string(text).map_err(|e| UrdfError::Parse {
            source_path: source.clone(),
            message: e.to_string(),
        })?;
        Ok(Self { source, robot })
    }

    /// Where this model was loaded from.
    pub fn source(&self) -> &Path {
        &self.source
    }

    /// The parsed description (the urdf-rs types rapier3d-urdf consumes).
    pub fn urdf(&self) -> &urdf_rs::Robot {
        &self.robot
    }

    /// The kinematic chain from link `base` to link `tip`.
    pub fn chain(&self, base: &str, tip: &str) -> Result<Chain, UrdfError> {
        Chain::between(&self.robot, &self.source, base, tip)
    }

    /// The rigid-body dynamics of the chain from `base` to `tip`, from this model's inertias.
    pub fn dynamics(&self, base: &str, tip: &str) -> Result<Dynamics, UrdfError> {
        Dynamics::new(&self.robot, &self.source, &self.chain(base, tip)?)
    }
}

/// Structural checks urdf-rs does not make (or makes without saying where).
fn validate(text: &str, source: &Path) -> Result<(), UrdfError> {
    let doc = Document::parse(text).map_err(|e| UrdfError::Xml {
        source_path: source.to_path_buf(),
        message: e.to_string(),
    })?;
    let v = Validator { doc: &doc, source };
    let root = doc.root_element();
    if root.tag_name().name() != "robot" {
        return Err(v.structure(
            root,
            format!(
                "root element is <{}>, expected <robot>",
                root.tag_name().name()
            ),
        ));
    }
    let mut links: HashMap<&str, u32> = HashMap::new();
    for link in root.children().filter(|n| n.has_tag_name("link")) {
        let name = v.required_attr(link, "name", "link")?;
        if links.insert(name, v.line(link)).is_some() {
            return Err(v.structure(link, format!("link `{name}` is defined twice")));
        }
        v.numbers_below(link, name)?;
    }
    let mut parent_of: HashMap<&str, &str> = HashMap::new();
    for joint in root.children().filter(|n| n.has_tag_name("joint")) {
        let name = v.required_attr(joint, "name", "joint")?;
        let kind = v.required_attr(joint, "type", &format!("joint `{name}`"))?;
        const KINDS: [&str; 6] = [
            "revolute",
            "continuous",
            "prismatic",
            "fixed",
            "floating",
            "planar",
        ];
        if !KINDS.contains(&kind) {
            return Err(v.structure(
                joint,
                format!("joint `{name}` has unknown type `{kind}` (one of {KINDS:?})"),
            ));
        }
        let parent = v.link_ref(joint, name, "parent", &links)?;
        let child = v.link_ref(joint, name, "child", &links)?;
        if let Some(previous) = parent_of.insert(child, parent) {
            return Err(UrdfError::NotATree {
                source_path: source.to_path_buf(),
                message: format!(
                    "link `{child}` has two parents, `{previous}` and `{parent}` (joint `{name}`)"
                ),
            });
        }
        v.numbers_below(joint, name)?;
        if matches!(kind, "revolute" | "continuous" | "prismatic" | "planar") {
            let Some(axis) = joint.children().find(|n| n.has_tag_name("axis")) else {
                return Err(UrdfError::MissingAxis {
                    source_path: source.to_path_buf(),
                    line: v.line(joint),
                    joint: name.to_string(),
                    kind: kind.to_string(),
                });
            };
            let xyz = v.vec3(axis, "xyz", name)?.unwrap_or([1.0, 0.0, 0.0]);
            if xyz.iter().map(|c| c * c).sum::<f64>() < 1e-18 {
                return Err(UrdfError::ZeroAxis {
                    source_path: source.to_path_buf(),
                    line: v.line(joint),
                    joint: name.to_string(),
                });
            }
        }
        if matches!(kind, "revolute" | "prismatic")
            && !joint.children().any(|n| n.has_tag_name("limit"))
        {
            return Err(v.structure(
                joint,
                format!("{kind} joint `{name}` has no <limit> element"),
            ));
        }
    }
    for &link in links.keys() {
        let mut seen = vec![link];
        let mut at = link;
        while let Some(&parent) = parent_of.get(at) {
            if seen.contains(&parent) {
                return Err(UrdfError::NotATree {
                    source_path: source.to_path_buf(),
                    message: format!("the joints form a cycle through link `{parent}`"),
                });
            }
            seen.push(parent);
            at = parent;
        }
    }
    Ok(())
}

struct Validator<'a, 'input> {
    doc: &'a Document<'input>,
    source: &'a Path,
}

/// Numeric attributes by element: (element, attribute, count of numbers).
const NUMERIC: [(&str, &str, usize); 20] = [
    ("origin", "xyz", 3),
    ("origin", "rpy", 3),
    ("axis", "xyz", 3),
    ("limit", "lower", 1),
    ("limit", "upper", 1),
    ("limit", "effort", 1),
    ("limit", "velocity", 1),
    ("mass", "value", 1),
    ("inertia", "ixx", 1),
    ("inertia", "ixy", 1),
    ("inertia", "ixz", 1),
    ("inertia", "iyy", 1),
    ("inertia", "iyz", 1),
    ("inertia", "izz", 1),
    ("box", "size", 3),
    ("cylinder", "radius", 1),
    ("cylinder", "length", 1),
    ("sphere", "radius", 1),
    ("mimic", "multiplier", 1),
    ("mimic", "offset", 1),
];

impl<'a, 'input> Validator<'a, 'input> {
    fn line(&self, node: Node) -> u32 {
        self.doc.text_pos_at(node.range().start).row
    }

    fn structure(&self, node: Node, message: String) -> UrdfError {
        UrdfError::Structure {
            source_path: self.source.to_path_buf(),
            line: self.line(node),
            message,
        }
    }

    fn required_attr(
        &self,
        node: Node<'a, 'input>,
        attr: &str,
        what: &str,
    ) -> Result<&'a str, UrdfError> {
        node.attribute(attr)
            .ok_or_else(|| self.structure(node, format!("{what} has no `{attr}` attribute")))
    }

    fn link_ref(
        &self,
        joint: Node<'a, 'input>,
        name: &str,
        role: &'static str,
        links: &HashMap<&str, u32>,
    ) -> Result<&'a str, UrdfError> {
        let element = joint
            .children()
            .find(|n| n.has_tag_name(role))
            .ok_or_else(|| {
                self.structure(joint, format!("joint `{name}` has no <{role}> element"))
            })?;
        let link = self.required_attr(element, "link", &format!("<{role}> of joint `{name}`"))?;
        if !links.contains_key(link) {
            return Err(UrdfError::UnknownLink {
                source_path: self.source.to_path_buf(),
                line: self.line(element),
                joint: name.to_string(),
                role,
                link: link.to_string(),
            });
        }
        Ok(link)
    }

    /// Checks every numeric attribute in the subtree of `owner` (a link or a joint).
    fn numbers_below(&self, owner: Node, owner_name: &str) -> Result<(), UrdfError> {
        for node in owner.descendants().filter(Node::is_element) {
            for (element, attribute, count) in NUMERIC {
                if node.has_tag_name(element) {
                    self.numbers(node, attribute, count, owner_name)?;
                }
            }
        }
        Ok(())
    }

    fn numbers(
        &self,
        node: Node,
        attribute: &str,
        count: usize,
        owner: &str,
    ) -> Result<Option<Vec<f64>>, UrdfError> {
        let Some(value) = node.attribute(attribute) else {
            return Ok(None);
        };
        let parsed: Result<Vec<f64>, _> = value.split_whitespace().map(str::parse::<f64>).collect();
        match parsed {
            Ok(v) if v.len() == count && v.iter().all(|x| x.is_finite()) => Ok(Some(v)),
            _ => Err(UrdfError::BadNumber {
                source_path: self.source.to_path_buf(),
                line: self.line(node),
                element: format!("{owner} / {}", node.tag_name().name()),
                attribute: attribute.to_string(),
                value: value.to_string(),
                expected: if count == 1 {
                    "a finite number"
                } else {
                    "3 finite numbers"
                },
            }),
        }
    }

    fn vec3(
        &self,
        node: Node,
        attribute: &str,
        owner: &str,
    ) -> Result<Option<[f64; 3]>, UrdfError> {
        Ok(self
            .numbers(node, attribute, 3, owner)?
            .map(|v| [v[0], v[1], v[2]]))
    }
}
