//! TD3 on a shaped reward (the paper's Algorithm 1), one file, names from the paper.
//!
//! Per update, with a batch from the replay buffer:
//! - `a' = clip(pi'(s') + clip(N(0, target_noise), -noise_clip, noise_clip), -1, 1)`
//! - shaped reward `r~ = r + (1 - done) * (gamma * Phi(s', a') - Phi(s, a))` (Wiewiora's
//!   state-action advice; `a'` is the target policy's smoothed action)
//! - `y = r~ + gamma * (1 - done_cut) * min(Q1'(s', a'), Q2'(s', a'))`, where `done_cut` is
//!   `done` unless `bootstrap_on_timeout` (episodes end by a time limit, not a terminal state)
//! - critics minimise `(Q1(s, a) - y)^2 + (Q2(s, a) - y)^2`
//! - every `policy_delay` updates the actor maximises `Q1(s, pi(s)) + Phi(s, pi(s))` over the
//!   batch's states and a batch of demonstration states, minus `action_l2 * pi(s)^2`; then the
//!   targets move by polyak averaging.

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor};

use crate::Rng;
use crate::nets::{Mlp, RunningNorm, tensor2, values};
use crate::replay::Batch;

/// A state-action potential `Phi(s, a)` for shaping. `obs` are raw observations.
pub trait Potential {
    /// `Phi` of each row, `[batch, 1]`; differentiable with respect to `action`.
    fn phi(&self, obs: Tensor<2>, action: Tensor<2>) -> Tensor<2>;

    /// A function with the same maximisers over actions as `phi` whose gradient still points
    /// somewhere far from the demonstrations (where a bounded `phi` is flat); the actor's
    /// pretraining climbs it. Default: `phi` itself.
    fn ascent(&self, obs: Tensor<2>, action: Tensor<2>) -> Tensor<2> {
        self.phi(obs, action)
    }

    /// `Phi` for raw observation and action rows (f32, row-major).
    fn values(&self, obs: &[f32], actions: &[f32], obs_dim: usize, act_dim: usize) -> Vec<f32> {
        let rows = obs.len() / obs_dim;
        let device = Device::flex().autodiff();
        let o = tensor2(obs.to_vec(), rows, obs_dim, &device);
        let a = tensor2(actions.to_vec(), rows, act_dim, &device);
        values(&self.phi(o, a).detach())
    }
}

/// TD3 hyperparameters.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Td3Config {
    /// Hidden layer widths of actor and critics (ref: 3 x 256).
    pub hidden: Vec<usize>,
    /// Actor learning rate (ref 1e-3).
    pub actor_lr: f64,
    /// Critic learning rate (ref 1e-3).
    pub critic_lr: f64,
    /// Replay batch size (ref 256).
    pub batch_size: usize,
    /// Demonstration states added to each actor batch (ref 128; 0 without demos).
    pub demo_batch_size: usize,
    /// Discount (ref 1 - 1/T).
    pub gamma: f64,
    /// Polyak rate per update: target = tau * online + (1 - tau) * target.
    pub tau: f64,
    /// Critic updates per actor update.
    pub policy_delay: usize,
    /// Std of the target policy smoothing noise, in action units.
    pub target_noise: f64,
    /// Clip of that noise.
    pub noise_clip: f64,
    /// Weight of the L2 penalty on the actor's actions (ref 0.4... as a mean square, 0 off).
    pub action_l2: f64,
    /// Bootstrap through the time limit (the tasks have no terminal states).
    pub bootstrap_on_timeout: bool,
    /// What the actor optimises: `td3` (Q + Phi, the method), `bc` (behaviour cloning on the
    /// demonstrations), `td3_bc` (`-bc_lambda * Q + BC`, the lambda-TD3+BC baseline).
    pub objective: Objective,
    /// lambda of `td3_bc`.
    pub bc_lambda: f64,
    /// `td3_bc`: clone a demonstrated action only where the critic rates it above the actor's
    /// (the Q-filter of Nair et al. 2018).
    pub q_filter: bool,
    /// Actor steps on demonstration states before the first episode's updates: with a
    /// potential, maximising `Phi(s, pi(s))` (the method's actor objective while the critic
    /// is still zero); for `bc` and `td3_bc`, the BC loss. 0: none.
    pub pretrain_steps: usize,
    /// Act with the target actor, the Polyak average of the online one (time constant
    /// `policy_delay / tau` updates), instead of the online actor: the published and
    /// checkpointed policy then moves smoothly between updates.
    #[serde(default)]
    pub act_with_target: bool,
    /// Seed of initialisation and sampling noise.
    pub seed: u64,
}

impl Default for Td3Config {
    fn default() -> Self {
        Self {
            hidden: vec![256, 256, 256],
            actor_lr: 1e-3,
            critic_lr: 1e-3,
            batch_size: 256,
            demo_batch_size: 128,
            gamma: 0.975,
            tau: 0.005,
            policy_delay: 2,
            target_noise: 0.2,
            noise_clip: 0.5,
            action_l2: 0.0,
            bootstrap_on_timeout: true,
            objective: Objective::Td3,
            bc_lambda: 1e-2,
            q_filter: false,
            pretrain_steps: 0,
            act_with_target: false,
            seed: 1,
        }
    }
}

/// The actor's objective.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Objective {
    /// Maximise `Q1(s, pi(s)) + Phi(s, pi(s))` (plain TD3 without a potential).
    Td3,
    /// Minimise `(pi(s_d) - a_d)^2` over demonstrations.
    Bc,
    /// Minimise `-lambda * Q1(s, pi(s)) + (pi(s_d) - a_d)^2`.
    Td3Bc,
}

/// `count` rows drawn uniformly with replacement from row-major `obs` (`obs_dim` wide) and
/// the matching `actions` (`act_dim` wide); `obs` must hold at least one row.
pub fn sample_rows(
    obs: &[f32],
    actions: &[f32],
    obs_dim: usize,
    act_dim: usize,
    count: usize,
    rng: &mut Rng,
) -> (Vec<f32>, Vec<f32>) {
    let total = obs.len() / obs_dim;
    let (mut o, mut a) = (
        Vec::with_capacity(count * obs_dim),
        Vec::with_capacity(count * act_dim),
    );
    for _ in 0..count {
        let i = (rng.uniform() * total as f64) as usize % total;
        o.extend_from_slice(&obs[i * obs_dim..(i + 1) * obs_dim]);
        a.extend_from_slice(&actions[i * act_dim..(i + 1) * act_dim]);
    }
    (o, a)
}

/// Demonstrations for the actor: raw observations and actions, row-major.
#[derive(Debug, Clone, Default)]
pub struct Demos {
    /// `[rows, obs_dim]`.
    pub obs: Vec<f32>,
    /// `[rows, act_dim]`.
    pub actions: Vec<f32>,
}

/// The twin critics, one module so one optimizer steps both.
#[derive(Module, Debug)]
pub struct Critics {
    /// Q1.
    pub q1: Mlp,
    /// Q2.
    pub q2: Mlp,
}

/// What one update measured.
#[derive(Debug, Clone, Copy, Default)]
pub struct UpdateStats {
    /// Critic loss (sum of both critics' MSE).
    pub critic_loss: f32,
    /// Actor loss, when the actor was updated.
    pub actor_loss: Option<f32>,
    /// Mean Q1 on the batch.
    pub q_mean: f32,
    /// Mean shaping term `gamma * Phi(s', a') - Phi(s, a)`.
    pub shaping_mean: f32,
    /// Mean `Phi(s, a)` on the batch.
    pub phi_mean: f32,
}

/// The learner's state.
pub struct Td3 {
    /// Settings.
    pub config: Td3Config,
    device: Device,
    obs_dim: usize,
    act_dim: usize,
    /// The policy `pi`.
    pub actor: Mlp,
    actor_target: Mlp,
    /// The twin critics.
    pub critics: Critics,
    critics_target: Critics,
    actor_opt: ModuleOptimizer,
    critic_opt: ModuleOptimizer,
    /// Observation statistics the networks see through.
    pub norm: RunningNorm,
    rng: Rng,
    /// Updates done.
    pub updates: u64,
    /// Network steps undone because they made a loss or a weight non-finite.
    pub skipped: u64,
}

/// Whether every weight of `mlp` is finite.
fn finite(mlp: &Mlp) -> bool {
    mlp.layers.iter().all(|l| {
        values(&l.weight.val()).iter().all(|v| v.is_finite())
            && l.bias
                .as_ref()
                .is_none_or(|b| values(&b.val()).iter().all(|v| v.is_finite()))
    })
}

impl Td3 {
    /// A fresh learner for `obs_dim` observations and `act_dim` actions.
    pub fn new(config: Td3Config, obs_dim: usize, act_dim: usize) -> Self {
        let device = Device::flex().autodiff();
        let mut rng = Rng::new(config.seed);
        let sizes = |i: usize, o: usize| {
            let mut s = vec![i];
            s.extend(&config.hidden);
            s.push(o);
            s
        };
        let actor = Mlp::new(&sizes(obs_dim, act_dim), &device, &mut rng);
        let critics = Critics {
            q1: Mlp::new(&sizes(obs_dim + act_dim, 1), &device, &mut rng),
            q2: Mlp::new(&sizes(obs_dim + act_dim, 1), &device, &mut rng),
        };
        let adam = AdamConfig::new().with_epsilon(1e-8);
        Self {
            actor_target: actor.clone().no_grad(),
            critics_target: critics.clone().no_grad(),
            actor,
            critics,
            actor_opt: adam.init(),
            critic_opt: adam.init(),
            norm: RunningNorm::new(obs_dim),
            rng,
            updates: 0,
            skipped: 0,
            device,
            obs_dim,
            act_dim,
            config,
        }
    }

    /// The device tensors live on.
    pub fn device(&self) -> &Device {
        &self.device
    }

    fn pi(actor: &Mlp, obs: Tensor<2>) -> Tensor<2> {
        actor.forward(obs).tanh()
    }

    fn q(critic: &Mlp, obs: Tensor<2>, action: Tensor<2>) -> Tensor<2> {
        critic.forward(Tensor::cat(vec![obs, action], 1))
    }

    /// One TD3 update on `batch`, shaped by `potential` if given, with `demos` (raw,
    /// row-major) as extra actor states.
    pub fn update(
        &mut self,
        batch: &Batch,
        potential: Option<&dyn Potential>,
        demos: Option<&Demos>,
    ) -> UpdateStats {
        let (n, m, b) = (self.obs_dim, self.act_dim, batch.size);
        let c = self.config.clone();
        let dev = self.device.clone();
        let raw_obs = tensor2(batch.obs.clone(), b, n, &dev);
        let raw_next = tensor2(batch.next_obs.clone(), b, n, &dev);
        let obs = tensor2(self.norm.normalize(&batch.obs), b, n, &dev);
        let next_obs = tensor2(self.norm.normalize(&batch.next_obs), b, n, &dev);
        let action = tensor2(batch.action.clone(), b, m, &dev);
        let reward = tensor2(batch.reward.clone(), b, 1, &dev);
        let done = tensor2(batch.done.clone(), b, 1, &dev);
        let not_done = done.clone().neg().add_scalar(1.0);

        // Target policy smoothing.
        let noise: Vec<f32> = (0..b * m)
            .map(|_| (c.target_noise * self.rng.normal()).clamp(-c.noise_clip, c.noise_clip) as f32)
            .collect();
        let next_action = (Self::pi(&self.actor_target, next_obs.clone())
            + tensor2(noise, b, m, &dev))
        .clamp(-1.0, 1.0)
        .detach();

        // Shaped reward.
        let mut stats = UpdateStats::default();
        let mut shaped = reward;
        if let Some(p) = potential {
            let phi_now = p.phi(raw_obs.clone(), action.clone()).detach();
            let phi_next = p.phi(raw_next, next_action.clone()).detach();
            let shaping = (phi_next.mul_scalar(c.gamma) - phi_now.clone()) * not_done.clone();
            stats.shaping_mean = shaping.clone().mean().into_scalar::<f32>();
            stats.phi_mean = phi_now.mean().into_scalar::<f32>();
            shaped = shaped + shaping;
        }
        let q_next = Self::q(
            &self.critics_target.q1,
            next_obs.clone(),
            next_action.clone(),
        )
        .min_pair(Self::q(&self.critics_target.q2, next_obs, next_action));
        let continuing = if c.bootstrap_on_timeout {
            not_done.ones_like()
        } else {
            not_done
        };
        let y = (shaped + q_next * continuing.mul_scalar(c.gamma)).detach();

        // Critics.
        let q1 = Self::q(&self.critics.q1, obs.clone(), action.clone());
        let q2 = Self::q(&self.critics.q2, obs.clone(), action);
        stats.q_mean = q1.clone().detach().mean().into_scalar::<f32>();
        let critic_loss = (q1 - y.clone()).powi_scalar(2).mean() + (q2 - y).powi_scalar(2).mean();
        stats.critic_loss = critic_loss.clone().detach().into_scalar::<f32>();
        let grads = GradientsParams::from_grads(critic_loss.backward(), &self.critics);
        let before = self.critics.clone();
        let critics = std::mem::replace(&mut self.critics, self.critics_target.clone());
        self.critics = self.critic_opt.step(c.critic_lr, critics, grads);
        if !(stats.critic_loss.is_finite() && finite(&self.critics.q1) && finite(&self.critics.q2))
        {
            // A non-finite step (a potential overflowing far from its data, say) is undone.
            self.critics = before;
            self.skipped += 1;
        }
        self.updates += 1;

        // Delayed actor and targets.
        if self.updates.is_multiple_of(c.policy_delay as u64) {
            // A demonstration batch, if there are demonstrations.
            let demo = demos
                .filter(|d| c.demo_batch_size > 0 && !d.obs.is_empty())
                .map(|d| sample_rows(&d.obs, &d.actions, n, m, c.demo_batch_size, &mut self.rng));
            let bc = |this: &Self, (o, a): &(Vec<f32>, Vec<f32>)| -> Tensor<1> {
                let rows = o.len() / n;
                let s = tensor2(this.norm.normalize(o), rows, n, &dev);
                let target = tensor2(a.clone(), rows, m, &dev);
                let pi = Self::pi(&this.actor, s.clone());
                let error = (pi.clone() - target.clone()).powi_scalar(2).sum_dim(1);
                if c.q_filter && c.objective == Objective::Td3Bc {
                    let q_demo = Self::q(&this.critics.q1, s.clone(), target).detach();
                    let q_pi = Self::q(&this.critics.q1, s, pi.detach()).detach();
                    let keep = q_demo.greater(q_pi).float();
                    (error * keep).mean()
                } else {
                    error.mean()
                }
            };
            let mut actor_loss = match (c.objective, &demo) {
                (Objective::Bc, Some(d)) => bc(self, d),
                (Objective::Td3Bc, Some(d)) => {
                    let pi = Self::pi(&self.actor, obs.clone());
                    Self::q(&self.critics.q1, obs.clone(), pi)
                        .mean()
                        .mul_scalar(-c.bc_lambda)
                        + bc(self, d)
                }
                _ => {
                    // The method: Q1 + Phi over replay and demonstration states.
                    let (actor_obs, actor_raw) = match &demo {
                        Some((o, _)) => {
                            let mut raw = batch.obs.clone();
                            raw.extend_from_slice(o);
                            let rows = b + o.len() / n;
                            (
                                tensor2(self.norm.normalize(&raw), rows, n, &dev),
                                tensor2(raw, rows, n, &dev),
                            )
                        }
                        None => (obs.clone(), raw_obs.clone()),
                    };
                    let pi = Self::pi(&self.actor, actor_obs.clone());
                    let mut objective = Self::q(&self.critics.q1, actor_obs, pi.clone());
                    if let Some(p) = potential {
                        objective = objective + p.phi(actor_raw, pi);
                    }
                    objective.mean().neg()
                }
            };
            if c.action_l2 > 0.0 {
                let pi = Self::pi(&self.actor, obs.clone());
                actor_loss = actor_loss + pi.powi_scalar(2).mean().mul_scalar(c.action_l2);
            }
            stats.actor_loss = Some(actor_loss.clone().detach().into_scalar::<f32>());
            let grads = GradientsParams::from_grads(actor_loss.backward(), &self.actor);
            let before = self.actor.clone();
            let actor = std::mem::replace(&mut self.actor, self.actor_target.clone());
            self.actor = self.actor_opt.step(c.actor_lr, actor, grads);
            if !(stats.actor_loss.is_some_and(f32::is_finite) && finite(&self.actor)) {
                self.actor = before;
                self.skipped += 1;
            }
            let tau = c.tau as f32;
            self.actor_target = std::mem::replace(&mut self.actor_target, self.actor.clone())
                .polyak(&self.actor, tau);
            let target = std::mem::replace(&mut self.critics_target, self.critics.clone());
            self.critics_target = Critics {
                q1: target.q1.polyak(&self.critics.q1, tau),
                q2: target.q2.polyak(&self.critics.q2, tau),
            };
        }
        stats
    }

    /// Runs `config.pretrain_steps` actor steps on batches of demonstration states: ascent on
    /// `Phi(s, pi(s))` if a potential is given (and the objective is `td3`), else descent on
    /// the BC loss. Returns the last loss. The critics and the targets' polyak averaging are
    /// untouched; the actor target is set to the pretrained actor.
    pub fn pretrain(&mut self, potential: Option<&dyn Potential>, demos: &Demos) -> Option<f32> {
        let c = self.config.clone();
        let (n, m) = (self.obs_dim, self.act_dim);
        let rows_total = demos.obs.len() / n;
        if rows_total == 0 || c.pretrain_steps == 0 {
            return None;
        }
        let rows = c.batch_size.max(1);
        let mut last = None;
        for _ in 0..c.pretrain_steps {
            let (o, a) = sample_rows(&demos.obs, &demos.actions, n, m, rows, &mut self.rng);
            let s = tensor2(self.norm.normalize(&o), rows, n, &self.device);
            let pi = Self::pi(&self.actor, s);
            let loss = match potential {
                Some(p) if c.objective == Objective::Td3 => {
                    p.ascent(tensor2(o, rows, n, &self.device), pi).mean().neg()
                }
                _ => (pi - tensor2(a, rows, m, &self.device))
                    .powi_scalar(2)
                    .sum_dim(1)
                    .mean(),
            };
            let value = loss.clone().detach().into_scalar::<f32>();
            let grads = GradientsParams::from_grads(loss.backward(), &self.actor);
            let before = self.actor.clone();
            let actor = std::mem::replace(&mut self.actor, self.actor_target.clone());
            self.actor = self.actor_opt.step(c.actor_lr, actor, grads);
            if !(value.is_finite() && finite(&self.actor)) {
                self.actor = before;
                self.skipped += 1;
            }
            last = Some(value);
        }
        self.actor_target = self.actor.clone().no_grad();
        last
    }

    /// The deterministic policy's action for one raw observation.
    pub fn act(&self, obs: &[f64]) -> Vec<f32> {
        let x: Vec<f32> = obs.iter().map(|&v| v as f32).collect();
        let t = tensor2(self.norm.normalize(&x), 1, self.obs_dim, &self.device);
        values(&Self::pi(&self.actor, t).detach())
    }

    /// Writes the actor, both critics, their targets and the observation statistics to `path`
    /// (safetensors: `actor.layers.{i}.weight` `[in, out]`, ..., `critic1`, `critic2`,
    /// `actor_target`, `critic1_target`, `critic2_target`, `norm.mean`, `norm.m2`; metadata
    /// `kind = td3`, `obs_dim`, `act_dim`, `hidden`, `updates`, `norm_count` and `extra`).
    /// Written through a temporary file: a failed write leaves the previous checkpoint.
    /// The Adam moments are not saved; a restored learner restarts them.
    pub fn save(
        &self,
        path: &std::path::Path,
        extra: &[(&str, String)],
    ) -> Result<(), crate::checkpoint::CheckpointError> {
        let mut meta: std::collections::HashMap<String, String> = extra
            .iter()
            .map(|(k, v)| (k.to_string(), v.clone()))
            .collect();
        meta.insert("kind".into(), "td3".into());
        meta.insert("obs_dim".into(), self.obs_dim.to_string());
        meta.insert("act_dim".into(), self.act_dim.to_string());
        meta.insert("hidden".into(), format!("{:?}", self.config.hidden));
        meta.insert("updates".into(), self.updates.to_string());
        meta.insert("norm_count".into(), self.norm.count().to_string());
        let (mean, m2) = self.norm.moments();
        crate::checkpoint::save(
            path,
            &[
                ("actor", &self.actor),
                ("critic1", &self.critics.q1),
                ("critic2", &self.critics.q2),
                ("actor_target", &self.actor_target),
                ("critic1_target", &self.critics_target.q1),
                ("critic2_target", &self.critics_target.q2),
            ],
            &[("norm.mean", &mean), ("norm.m2", &m2)],
            meta,
        )
    }

    /// Replaces the networks and statistics with those saved in `path` by [`Td3::save`].
    /// A checkpoint of another architecture or task is refused, and `self` is left as it was.
    pub fn restore(
        &mut self,
        path: &std::path::Path,
    ) -> Result<(), crate::checkpoint::CheckpointError> {
        use crate::checkpoint::{Checkpoint, CheckpointError};
        let ckpt = Checkpoint::open(path)?;
        let kind = ckpt.meta("kind")?;
        if kind != "td3" {
            return Err(CheckpointError::Format {
                path: path.to_path_buf(),
                message: format!("a `{kind}` checkpoint, not a TD3 one"),
            });
        }
        let sizes = |i: usize, o: usize| {
            let mut s = vec![i];
            s.extend(&self.config.hidden);
            s.push(o);
            s
        };
        let (n, m) = (self.obs_dim, self.act_dim);
        let d = &self.device;
        let actor = ckpt.mlp("actor", &sizes(n, m), d)?;
        let q1 = ckpt.mlp("critic1", &sizes(n + m, 1), d)?;
        let q2 = ckpt.mlp("critic2", &sizes(n + m, 1), d)?;
        let actor_target = ckpt.mlp("actor_target", &sizes(n, m), d)?;
        let q1_target = ckpt.mlp("critic1_target", &sizes(n + m, 1), d)?;
        let q2_target = ckpt.mlp("critic2_target", &sizes(n + m, 1), d)?;
        let mean = ckpt.vector("norm.mean", &[n])?;
        let m2 = ckpt.vector("norm.m2", &[n])?;
        let count = ckpt.meta_number("norm_count")?;
        let updates = ckpt.meta_number("updates")?;
        self.actor = actor;
        self.critics = Critics { q1, q2 };
        self.actor_target = actor_target.no_grad();
        self.critics_target = Critics {
            q1: q1_target,
            q2: q2_target,
        }
        .no_grad();
        self.norm = RunningNorm::from_moments(count, &mean, &m2);
        self.updates = updates as u64;
        Ok(())
    }

    /// The actor (the target actor with `act_with_target`) as a real-time weight blob of
    /// `version`.
    pub fn actor_blob(&self, version: u64) -> Vec<u8> {
        let actor = if self.config.act_with_target {
            &self.actor_target
        } else {
            &self.actor
        };
        actor
            .to_actor_weights(version, &self.norm.mean(), &self.norm.std())
            .to_blob()
    }
}
