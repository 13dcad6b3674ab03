//! The same TD3 update as [`crate::td3::Td3`], written with burn's autodiff: the reference the
//! hand-written learner is checked against (`policy/tests/dense_td3.rs`), and the burn column
//! of `advice bench learn`. It starts from the same weights as `Td3` for the same seed.

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor};

use crate::Rng;
use crate::nets::{Mlp, RunningNorm, tensor2, values};
use crate::replay::Batch;
use crate::td3::{Demos, Objective, Potential, Td3Config, UpdateStats, sample_rows};

/// The twin critics, one module so one optimizer steps both.
#[derive(Module, Debug)]
pub struct Critics {
    /// Q1.
    pub q1: Mlp,
    /// Q2.
    pub q2: Mlp,
}

/// The burn learner's state.
pub struct BurnTd3 {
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

impl BurnTd3 {
    /// A fresh learner for `obs_dim` observations and `act_dim` actions.
    pub fn new(config: Td3Config, obs_dim: usize, act_dim: usize) -> Self {
        assert!(
            config.shaped_critic,
            "the burn reference has the shaped critic only (learn.td3.shaped_critic = true)"
        );
        assert!(
            !config.fade_on_reward,
            "the burn reference fades from the warm-up only (learn.td3.fade_on_reward = false)"
        );
        assert!(
            config.fade_evidence == 0 && config.fade_deadline == 0,
            "the burn reference's fade has no cap or deadline (learn.td3.fade_evidence = 0, fade_deadline = 0)"
        );
        assert!(
            config.self_imitation == 0.0,
            "the burn reference has no self-imitation (learn.td3.self_imitation = 0)"
        );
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
        let mut phi_values = (Vec::new(), Vec::new());
        if let Some(p) = potential {
            let phi_now = p.phi(raw_obs.clone(), action.clone()).detach();
            let phi_next = p.phi(raw_next, next_action.clone()).detach();
            phi_values = (values(&phi_now), values(&phi_next));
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
        let mut y = (shaped + q_next * continuing.clone().mul_scalar(c.gamma)).detach();
        if c.clip_targets {
            // Row by row as the hand-written learner does it (`td3::target_bounds`).
            let (ys, cont, cut) = (values(&y), values(&continuing), values(&done));
            let gamma = c.gamma as f32;
            let mut clipped = 0usize;
            let ys: Vec<f32> = (0..b)
                .map(|r| {
                    let phi = |v: &[f32]| v.get(r).copied().unwrap_or(0.0);
                    let (low, high) = crate::td3::target_bounds(
                        c.reward_range,
                        gamma,
                        gamma,
                        cont[r],
                        cut[r],
                        phi(&phi_values.0),
                        phi(&phi_values.1),
                    );
                    let v = ys[r].clamp(low, high);
                    clipped += usize::from(v != ys[r]);
                    v
                })
                .collect();
            stats.clipped_share = clipped as f32 / b.max(1) as f32;
            y = tensor2(ys, b, 1, &dev);
        }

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

        // Delayed actor and targets; during the critic warm-up only the critics' targets.
        let delayed = self.updates.is_multiple_of(c.policy_delay as u64);
        if delayed && self.updates <= c.critic_warmup as u64 {
            let tau = c.tau as f32;
            let target = std::mem::replace(&mut self.critics_target, self.critics.clone());
            self.critics_target = Critics {
                q1: target.q1.polyak(&self.critics.q1, tau),
                q2: target.q2.polyak(&self.critics.q2, tau),
            };
        } else if delayed {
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
                        let w = c.critic_weight(self.updates, true);
                        objective = objective.mul_scalar(w) + p.phi(actor_raw, pi);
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
}
