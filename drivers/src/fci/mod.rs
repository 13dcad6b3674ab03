//! The Franka Control Interface: the [`wire`] format both ends share, the [`FciArm`] client
//! (a real Panda or FR3, or `advice sim-robot`), libfranka-style command shaping
//! ([`limits`]), and [`SimRobot`], the rapier arm served behind the protocol for
//! hardware-in-the-loop runs.

mod client;
pub mod limits;
mod server;
pub mod wire;

pub use client::{FciArm, FciConfig};
pub use server::{
    Faults, RobotThread, ServeError, ServeSummary, SimRobot, SimRobotConfig, with_fci_limits,
};
