//! `advice values`: what a finished run's critic and potential tell its actor, along the actor's
//! own episodes on the simulated task. Per step the actor's action, `Q1(s, a)`, `Phi(s, a)`,
//! the actor's objective `U = w * Q1 + Phi` (`w` the critic's weight at the checkpoint's update
//! count; `(1 - w) * Phi` with `learn.td3.shaped_critic = false`, the ascent form in place of
//! `Phi` with `learn.td3.actor_ascent`) and the action gradients of `Q1` and `Phi`; at each
//! episode's last step, the best action component by component on a grid (others at the
//! actor's) for `U`, `Q1` and `Phi` alone: who holds a policy where it stops.

use std::io::Write;
use std::path::Path;

use advice_policy::actor::Actor;
use advice_policy::noise::add_gaussian;
use advice_policy::td3::{Potential, Td3};
use advice_policy::{Policy, Rng};
use anyhow::{Context, Result};
use serde::Serialize;

use crate::cli::config::Config;
use crate::learn::potential::LoadedPotential;
use crate::tasks::{EpisodeRunner, Task};

/// Grid points per action component in the last step's scan.
const SCAN: usize = 41;

/// The actor the run's learner published last (the real-time network the control process
/// runs; the target actor with `act_with_target`), with Gaussian noise of `noise` std if
/// positive.
struct Acting {
    actor: Actor,
    noise: f64,
    rng: Rng,
}

impl Policy for Acting {
    fn act(&mut self, obs: &[f64], action: &mut [f64]) {
        self.actor.forward(obs, action);
        if self.noise > 0.0 {
            add_gaussian(&mut self.rng, self.noise, action);
        }
    }
}

/// The values at one pair.
#[derive(Debug, Clone, Serialize)]
pub struct PairValues {
    /// `Q1(s, a)`.
    pub q1: f32,
    /// `Phi(s, a)` (0 without a potential).
    pub phi: f32,
    /// The actor's objective at the pair (with `learn.td3.actor_ascent`, the potential's term
    /// is its ascent form).
    pub u: f32,
    /// `dQ1 / da`.
    pub dq1: Vec<f32>,
    /// `dPhi / da` (with `learn.td3.actor_ascent`, of the ascent form the actor climbs).
    pub dphi: Vec<f32>,
}

/// One action component's scan at a state.
#[derive(Debug, Clone, Serialize)]
pub struct AxisScan {
    /// The actor's value of the component.
    pub actor: f32,
    /// The value (of a grid over [-1, 1] and the actor's own) with the largest `U`.
    pub best_u: f32,
    /// ... with the largest `Q1`.
    pub best_q1: f32,
    /// ... with the largest `Phi`.
    pub best_phi: f32,
    /// `U` at the best value less `U` at the actor's: how much the objective would gain (>= 0).
    pub u_gain: f32,
    /// `U` on the grid (`-1 + 2 i / 40`, `i = 0..=40`).
    pub grid_u: Vec<f32>,
    /// `Q1` on the grid.
    pub grid_q1: Vec<f32>,
    /// `Phi` on the grid.
    pub grid_phi: Vec<f32>,
}

/// One episode's summary line.
#[derive(Debug, Clone, Serialize)]
pub struct EpisodeValues {
    /// Episode index.
    pub episode: u64,
    /// Whether the episode succeeded.
    pub success: bool,
    /// Its return.
    #[serde(rename = "return")]
    pub ret: f64,
    /// The last step's observation.
    pub last_obs: Vec<f64>,
    /// The last step's action.
    pub last_action: Vec<f64>,
    /// The values at the last step's pair.
    pub last: PairValues,
    /// The last step's scan, per action component.
    pub scan: Vec<AxisScan>,
}

/// A run's critic, potential and critic weight.
pub struct RunValues {
    td3: Td3,
    potential: Option<LoadedPotential>,
    /// The critic's weight in the actor's objective.
    pub critic_weight: f32,
    phi_weight: f32,
    /// The actor climbs the potential's ascent form (`learn.td3.actor_ascent`).
    ascent: bool,
    obs_dim: usize,
    act_dim: usize,
}

impl RunValues {
    /// The networks of `run`'s `learn.safetensors` and its potential (if `learn.potential`).
    pub fn load(config: &Config, run: &Path) -> Result<Self> {
        let task = Task::new(config.task.clone());
        let (obs_dim, act_dim) = (task.obs_dim(), task.act_dim());
        let mut td3 = Td3::new(config.learn.td3.clone(), obs_dim, act_dim);
        let checkpoint = run.join("learn.safetensors");
        td3.restore(&checkpoint).context("the run's critic")?;
        let potential = if config.learn.potential.is_empty() {
            None
        } else {
            let dir = run.join("potential");
            let dir = if dir.is_dir() {
                dir
            } else {
                Path::new(&config.learn.potential).to_path_buf()
            };
            Some(LoadedPotential::load(&dir, obs_dim, act_dim)?)
        };
        let c = &td3.config;
        let ascent = c.actor_ascends();
        let critic_weight = td3.critic_weight(potential.is_some());
        let phi_weight = c.phi_weight(critic_weight);
        Ok(Self {
            td3,
            potential,
            critic_weight,
            phi_weight,
            ascent,
            obs_dim,
            act_dim,
        })
    }

    /// The values of each pair of `obs` rows and `actions` rows.
    pub fn pairs(&self, obs: &[f64], actions: &[f32]) -> Vec<PairValues> {
        let m = self.act_dim;
        let rows = actions.len() / m;
        let (q1, dq1) = self.td3.q1_and_grad(obs, actions);
        let (phi, climbed, dphi) = match &self.potential {
            Some(p) => {
                let o: Vec<f32> = obs.iter().map(|&v| v as f32).collect();
                let (phi, dphi) = p.phi_and_grad(&o, actions, self.obs_dim, m, false);
                if self.ascent {
                    let (climbed, dclimbed) = p.phi_and_grad(&o, actions, self.obs_dim, m, true);
                    (phi, climbed, dclimbed)
                } else {
                    (phi.clone(), phi, dphi)
                }
            }
            None => (vec![0.0; rows], vec![0.0; rows], vec![0.0; rows * m]),
        };
        (0..rows)
            .map(|r| PairValues {
                q1: q1[r],
                phi: phi[r],
                u: self.critic_weight * q1[r] + self.phi_weight * climbed[r],
                dq1: dq1[r * m..(r + 1) * m].to_vec(),
                dphi: dphi[r * m..(r + 1) * m].to_vec(),
            })
            .collect()
    }

    /// Each action component of `action` swept over a grid at `obs`, the others held.
    pub fn scan(&self, obs: &[f64], action: &[f64]) -> Vec<AxisScan> {
        let m = self.act_dim;
        let base: Vec<f32> = action.iter().map(|&v| v as f32).collect();
        let grid: Vec<f32> = (0..SCAN)
            .map(|i| -1.0 + 2.0 * i as f32 / (SCAN - 1) as f32)
            .collect();
        // The state once per row: the grid's and the actor's own (the last row).
        let obs_rows: Vec<f64> = (0..=SCAN).flat_map(|_| obs.iter().copied()).collect();
        (0..m)
            .map(|k| {
                let mut actions = Vec::with_capacity((SCAN + 1) * m);
                for &g in &grid {
                    let mut a = base.clone();
                    a[k] = g;
                    actions.extend(a);
                }
                actions.extend(&base);
                let v = self.pairs(&obs_rows, &actions);
                // The grid and the actor's own value (the last row).
                let point = |i: usize| if i < SCAN { grid[i] } else { base[k] };
                let best = |f: &dyn Fn(&PairValues) -> f32| {
                    let i = (0..=SCAN)
                        .max_by(|&i, &j| f(&v[i]).total_cmp(&f(&v[j])))
                        .unwrap_or(SCAN);
                    (point(i), f(&v[i]))
                };
                let (best_u, u_max) = best(&|p| p.u);
                AxisScan {
                    actor: base[k],
                    best_u,
                    best_q1: best(&|p| p.q1).0,
                    best_phi: best(&|p| p.phi).0,
                    u_gain: u_max - v[SCAN].u,
                    grid_u: v[..SCAN].iter().map(|p| p.u).collect(),
                    grid_q1: v[..SCAN].iter().map(|p| p.q1).collect(),
                    grid_phi: v[..SCAN].iter().map(|p| p.phi).collect(),
                }
            })
            .collect()
    }
}

/// Runs `episodes` episodes of `run`'s actor (seed `seed`, action noise `noise`) on the
/// simulated task of `config` (the run's own), writes one CSV row per step to `csv` if given,
/// and returns one summary per episode.
pub fn run(
    config: &Config,
    run: &Path,
    episodes: usize,
    seed: u64,
    noise: f64,
    csv: Option<&Path>,
) -> Result<Vec<EpisodeValues>> {
    let values = RunValues::load(config, run)?;
    let task = Task::new(config.task.clone());
    let arm = advice_drivers::sim::SimArm::from_config(config.sim.clone(), task.scene())?;
    let mut runner = EpisodeRunner::new(arm, task.clone())?;
    let mut actor = Acting {
        actor: Actor::from_blob(&values.td3.actor_blob(values.td3.updates))?,
        noise,
        rng: Rng::new(seed ^ 0x5eed),
    };
    let (n, m) = (task.obs_dim(), task.act_dim());
    let mut out = match csv {
        Some(path) => {
            let mut f = std::io::BufWriter::new(
                std::fs::File::create(path)
                    .with_context(|| format!("creating {}", path.display()))?,
            );
            let mut head = vec!["episode".to_string(), "step".into()];
            head.extend((0..n).map(|i| format!("obs.{i}")));
            head.extend((0..m).map(|i| format!("action.{i}")));
            head.extend(["reward".into(), "q1".into(), "phi".into(), "u".into()]);
            head.extend((0..m).map(|i| format!("dq1.{i}")));
            head.extend((0..m).map(|i| format!("dphi.{i}")));
            writeln!(f, "{}", head.join(","))?;
            Some(f)
        }
        None => None,
    };
    let root = Rng::new(seed);
    let mut lines = Vec::new();
    for episode in 0..episodes as u64 {
        let (mut obs, mut acts, mut rewards) = (Vec::new(), Vec::new(), Vec::new());
        let s = runner.run(episode, &mut actor, &mut root.fork(episode), |step| {
            obs.extend_from_slice(step.obs);
            acts.extend(step.action.iter().map(|&a| a as f32));
            rewards.push(step.reward);
        })?;
        let pairs = values.pairs(&obs, &acts);
        if let Some(f) = out.as_mut() {
            for (k, p) in pairs.iter().enumerate() {
                let mut row = vec![episode.to_string(), k.to_string()];
                row.extend(obs[k * n..(k + 1) * n].iter().map(|v| v.to_string()));
                row.extend(acts[k * m..(k + 1) * m].iter().map(|v| v.to_string()));
                row.extend(
                    [rewards[k], p.q1 as f64, p.phi as f64, p.u as f64].map(|v| v.to_string()),
                );
                row.extend(p.dq1.iter().chain(&p.dphi).map(|v| v.to_string()));
                writeln!(f, "{}", row.join(","))?;
            }
        }
        let last = pairs
            .len()
            .checked_sub(1)
            .context("an episode of no steps")?;
        let last_obs = obs[last * n..].to_vec();
        let last_action: Vec<f64> = acts[last * m..].iter().map(|&a| a as f64).collect();
        lines.push(EpisodeValues {
            episode,
            success: s.success,
            ret: s.ret,
            scan: values.scan(&last_obs, &last_action),
            last_obs,
            last_action,
            last: pairs[last].clone(),
        });
    }
    if let Some(mut f) = out {
        f.flush()?;
    }
    Ok(lines)
}
