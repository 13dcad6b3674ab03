//! The `[train]` section and the methods a run can train with.

use serde::{Deserialize, Serialize};

/// Which learning method a run trains with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// TD3 shaped by the WGAN-GP potential (the paper's method).
    Gan,
    /// TD3 shaped by the normalizing-flow potential (the paper's method).
    Flow,
    /// TD3 alone on the sparse reward.
    Td3,
    /// Behaviour cloning of the demonstrations.
    Bc,
    /// lambda-TD3+BC (`learn.td3.bc_lambda`, `learn.td3.q_filter`).
    Td3Bc,
    /// GAIL: TD3 on a discriminator's reward (`[learn.gail]`).
    Gail,
}

impl Method {
    pub fn name(self) -> &'static str {
        match self {
            Self::Gan => "gan",
            Self::Flow => "flow",
            Self::Td3 => "td3",
            Self::Bc => "bc",
            Self::Td3Bc => "td3_bc",
            Self::Gail => "gail",
        }
    }

    pub fn needs_demos(self) -> bool {
        self != Self::Td3
    }

    pub fn potential(self) -> Option<&'static str> {
        match self {
            Self::Gan => Some("gan"),
            Self::Flow => Some("flow"),
            _ => None,
        }
    }
}

/// The `[train]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// gan | flow | td3 | bc | td3_bc | gail.
    pub method: Method,
    /// Training episodes.
    pub episodes: u64,
    /// A demonstration MCAP to use; empty: record `demo_episodes` with `[expert]`.
    pub demos: String,
    /// Demonstrations to record.
    pub demo_episodes: usize,
    /// A trained potential folder to use; empty: train one (`[potential]`) if the method needs it.
    pub potential: String,
    /// How many times a learner that died is restarted before the run gives up.
    pub learner_restarts: u32,
    /// Hardware in the loop: `advice sim-robot` runs as a third supervised process and the
    /// control process drives it over FCI, in wall time (`advice train --hil`).
    #[serde(default)]
    pub hil: bool,
    /// Control processes (simulated arms) feeding the one learner, each with seeds of its own;
    /// the first also runs the evaluations (`advice train --actors N`).
    #[serde(default = "one")]
    pub actors: u32,
    /// The learner behind a Zenoh bridge pair on loopback (`advice bridge learner` and
    /// `advice bridge robot`): it runs on another run name, so it sees the control processes
    /// only through Zenoh, as on a host of its own (`advice train --bridge`).
    #[serde(default)]
    pub bridge: bool,
}

fn one() -> u32 {
    1
}
