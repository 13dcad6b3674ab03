//! Objects around the arm: the table, the peg fixture, the object to pick.

use serde::{Deserialize, Serialize};

/// Which objects the simulated world holds besides the arm.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Scene {
    /// The arm on a table, nothing else.
    Empty,
    /// A peg held in the hand and a fixture with a square hole.
    PegInHole(PegInHole),
    /// A box on the table to pick up.
    PickPlace(PickPlace),
}

/// The peg-in-hole scene. Lengths in metres, in the base frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PegInHole {
    /// Centre of the hole's mouth (top face of the fixture).
    pub hole_top: [f64; 3],
    /// Side of the square peg.
    pub peg_side: f64,
    /// Length of the peg.
    pub peg_length: f64,
    /// How far the peg sticks out beyond the tool centre point.
    pub peg_protrusion: f64,
    /// Gap between peg and hole wall on each side.
    pub clearance: f64,
    /// Depth of the hole.
    pub hole_depth: f64,
    /// Side of the square fixture block.
    pub fixture_side: f64,
    /// Friction of peg and fixture.
    pub friction: f64,
}

impl Default for PegInHole {
    fn default() -> Self {
        Self {
            hole_top: [0.5, 0.0, 0.1],
            peg_side: 0.02,
            peg_length: 0.08,
            peg_protrusion: 0.06,
            clearance: 0.0015,
            hole_depth: 0.05,
            fixture_side: 0.12,
            friction: 0.3,
        }
    }
}

impl PegInHole {
    /// Half the side of the hole.
    pub fn hole_half(&self) -> f64 {
        self.peg_side / 2.0 + self.clearance
    }
}

/// The pick-and-place scene.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PickPlace {
    /// Side of the cubic object (m).
    pub object_side: f64,
    /// Mass of the object (kg).
    pub object_mass: f64,
    /// Friction of object, fingers and table.
    pub friction: f64,
}

impl Default for PickPlace {
    fn default() -> Self {
        Self {
            object_side: 0.04,
            object_mass: 0.1,
            friction: 1.0,
        }
    }
}
