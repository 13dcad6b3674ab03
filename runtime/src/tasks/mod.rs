//! The paper's tasks on the arm: observation, action, sparse reward, success and resets
//! ([`task`]), the scripted demonstrators ([`expert`]), the episode runner and the result of an
//! evaluation ([`episode`]), and demonstration files ([`demo`]). Everything here runs without
//! a process or a clock; the control process and the tools build on it.

pub mod demo;
pub mod episode;
pub mod expert;
pub mod task;

pub use episode::{EpisodeRunner, EvalResult};
pub use expert::{Expert, ExpertConfig, ExpertKind};
pub use task::{PickTask, RewardKind, Scenario, Task, TaskConfig, TaskKind};
