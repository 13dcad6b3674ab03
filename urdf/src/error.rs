//! Errors of URDF loading and kinematics.

use std::path::PathBuf;

/// Where a URDF came from: a file path, or a label for in-memory text.
pub type Source = PathBuf;

/// Everything that can be wrong with a URDF or with a chain request.
///
/// Every variant names the file (`source`) and, where the XML gives one, the line.
#[derive(Debug, thiserror::Error)]
pub enum UrdfError {
    /// The file could not be read.
    #[error("{source_path}: cannot read URDF: {error}")]
    Io {
        /// The path that failed.
        source_path: Source,
        /// The OS error.
        error: std::io::Error,
    },
    /// The text is not well-formed XML.
    #[error("{source_path}: malformed XML: {message}")]
    Xml {
        /// The file.
        source_path: Source,
        /// The XML parser's message, with line and column.
        message: String,
    },
    /// The document's structure is not a URDF robot (wrong root, missing required element).
    #[error("{source_path}:{line}: {message}")]
    Structure {
        /// The file.
        source_path: Source,
        /// Line of the offending element.
        line: u32,
        /// What is wrong.
        message: String,
    },
    /// A numeric attribute does not parse as the numbers it must hold.
    #[error(
        "{source_path}:{line}: <{element}> attribute `{attribute}` = \"{value}\" is not {expected}"
    )]
    BadNumber {
        /// The file.
        source_path: Source,
        /// Line of the element.
        line: u32,
        /// The element name, with its owner (`joint panda_joint1 / origin`).
        element: String,
        /// The attribute.
        attribute: String,
        /// The text found.
        value: String,
        /// What was expected ("a number", "3 numbers").
        expected: &'static str,
    },
    /// A joint names a parent or child link that the file does not define.
    #[error("{source_path}:{line}: joint `{joint}` names unknown {role} link `{link}`")]
    UnknownLink {
        /// The file.
        source_path: Source,
        /// Line of the joint.
        line: u32,
        /// The joint.
        joint: String,
        /// "parent" or "child".
        role: &'static str,
        /// The missing link name.
        link: String,
    },
    /// A moving joint has no `<axis>` element (URDF would silently default it to x).
    #[error("{source_path}:{line}: {kind} joint `{joint}` has no <axis> element")]
    MissingAxis {
        /// The file.
        source_path: Source,
        /// Line of the joint.
        line: u32,
        /// The joint.
        joint: String,
        /// Its type.
        kind: String,
    },
    /// A joint axis has zero length.
    #[error("{source_path}:{line}: joint `{joint}` has a zero-length axis")]
    ZeroAxis {
        /// The file.
        source_path: Source,
        /// Line of the joint.
        line: u32,
        /// The joint.
        joint: String,
    },
    /// The joints form a cycle, or a link has two parents: the links are not a tree.
    #[error("{source_path}: links are not a tree: {message}")]
    NotATree {
        /// The file.
        source_path: Source,
        /// Which link closes the cycle or has two parents.
        message: String,
    },
    /// urdf-rs refused the document after the structural checks passed.
    #[error("{source_path}: {message}")]
    Parse {
        /// The file.
        source_path: Source,
        /// urdf-rs's message.
        message: String,
    },
    /// A chain was asked for between links that do not exist or are not on one branch.
    #[error("{source_path}: no kinematic chain from `{base}` to `{tip}`: {reason}")]
    NoChain {
        /// The file.
        source_path: Source,
        /// Requested base link.
        base: String,
        /// Requested tip link.
        tip: String,
        /// Why.
        reason: String,
    },
}
