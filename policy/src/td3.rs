//! TD3 on a shaped reward (the paper's Algorithm 1), one file, names from the paper.
//!
//! Per update, with a batch from the replay buffer:
//! - `a' = clip(pi'(s') + clip(N(0, target_noise), -noise_clip, noise_clip), -1, 1)`
//! - shaped reward `r~ = r + (1 - done) * (gamma * Phi(s', a') - Phi(s, a))` (Wiewiora's
//!   state-action advice; `a'` is the target policy's smoothed action)
//! - `y = r~ + gamma * (1 - done_cut) * min(Q1'(s', a'), Q2'(s', a'))`, where `done_cut` is
//!   `done` unless `bootstrap_on_timeout` (episodes end by a time limit, not a terminal state)
//! - with `n_step = n > 1` a row spans `k <= n` steps ([`crate::replay::NStep`]): `r` is their
//!   discounted reward, `s'` the state after them, and `gamma^k` replaces `gamma` in both the
//!   shaping term and the bootstrap (the intermediate shaping terms telescope); the shaping is
//!   then cut only at a terminal state, not at a time limit one bootstraps through
//! - critics minimise `(Q1(s, a) - y)^2 + (Q2(s, a) - y)^2`
//! - every `policy_delay` updates the actor maximises `Q1(s, pi(s)) + Phi(s, pi(s))` over the
//!   batch's states and a batch of demonstration states, minus `action_l2 * pi(s)^2`; then the
//!   targets move by polyak averaging.
//!
//! The networks are [`crate::dense`] MLPs with hand-written backward passes; the twin critics
//! train side by side on two threads. [`crate::td3_burn::BurnTd3`] is the same update in burn,
//! the reference this one is tested against.

use burn::tensor::{Device, Tensor};

use crate::Rng;
use crate::dense::{Adam, Dense, Tape, concat_columns};
use crate::nets::{RunningNorm, tensor2, values};
use crate::replay::Batch;
use crate::sil::OwnSuccesses;

/// A state-action potential `Phi(s, a)` for shaping. `obs` are raw observations.
pub trait Potential: Sync {
    /// `Phi` of each row, `[batch, 1]`; differentiable with respect to `action`.
    fn phi(&self, obs: Tensor<2>, action: Tensor<2>) -> Tensor<2>;

    /// A function with the same maximisers over actions as `phi` whose gradient still points
    /// somewhere far from the demonstrations (where a bounded `phi` is flat); the actor's
    /// pretraining climbs it. Default: `phi` itself.
    fn ascent(&self, obs: Tensor<2>, action: Tensor<2>) -> Tensor<2> {
        self.phi(obs, action)
    }

    /// A hand-written `Phi` (or, if `ascent`, the ascent form) of a block of raw rows and, if
    /// `grad`, its action gradient, which `values` and `phi_and_grad` run on each half of their
    /// rows on a thread of its own. None (the default): the potential has none, and they take
    /// burn's autodiff through `phi` and `ascent`.
    fn rows(
        &self,
        _obs: &[f32],
        _actions: &[f32],
        _obs_dim: usize,
        _act_dim: usize,
        _ascent: bool,
        _grad: bool,
    ) -> Option<(Vec<f32>, Vec<f32>)> {
        None
    }

    /// `Phi` for raw observation and action rows (f32, row-major).
    fn values(&self, obs: &[f32], actions: &[f32], obs_dim: usize, act_dim: usize) -> Vec<f32> {
        if let Some((value, _)) =
            on_row_halves(self, obs, actions, (obs_dim, act_dim), false, false)
        {
            return value;
        }
        let rows = obs.len() / obs_dim;
        let device = Device::flex().autodiff();
        let o = tensor2(obs.to_vec(), rows, obs_dim, &device);
        let a = tensor2(actions.to_vec(), rows, act_dim, &device);
        values(&self.phi(o, a).detach())
    }

    /// `Phi` (or, if `ascent`, [`Potential::ascent`]) of raw observation and action rows, and
    /// its gradient with respect to the actions (`[rows, act_dim]`). Default: burn's autodiff
    /// through `phi`.
    fn phi_and_grad(
        &self,
        obs: &[f32],
        actions: &[f32],
        obs_dim: usize,
        act_dim: usize,
        ascent: bool,
    ) -> (Vec<f32>, Vec<f32>) {
        if let Some(hand) = on_row_halves(self, obs, actions, (obs_dim, act_dim), ascent, true) {
            return hand;
        }
        let rows = obs.len() / obs_dim;
        let device = Device::flex().autodiff();
        let o = tensor2(obs.to_vec(), rows, obs_dim, &device);
        let a = tensor2(actions.to_vec(), rows, act_dim, &device).require_grad();
        let out = if ascent {
            self.ascent(o, a.clone())
        } else {
            self.phi(o, a.clone())
        };
        let value = values(&out.clone().detach());
        let grads = out.sum().backward();
        let grad = a
            .grad(&grads)
            .map_or_else(|| vec![0.0; rows * act_dim], |g| values(&g));
        (value, grad)
    }
}

/// A potential seen only through `phi` and `ascent`, so its values and action gradient take
/// the trait's defaults, burn's autodiff: the reference the hand-written passes are tested and
/// timed against.
pub struct Autodiff<'a>(pub &'a dyn Potential);

impl Potential for Autodiff<'_> {
    fn phi(&self, obs: Tensor<2>, action: Tensor<2>) -> Tensor<2> {
        self.0.phi(obs, action)
    }

    fn ascent(&self, obs: Tensor<2>, action: Tensor<2>) -> Tensor<2> {
        self.0.ascent(obs, action)
    }
}

/// [`Potential::rows`] on each half of the rows on a thread of its own, the halves' outputs
/// joined in order; None if the potential has no hand-written rows.
fn on_row_halves<P: Potential + ?Sized>(
    p: &P,
    obs: &[f32],
    actions: &[f32],
    (n, m): (usize, usize),
    ascent: bool,
    grad: bool,
) -> Option<(Vec<f32>, Vec<f32>)> {
    let mid = obs.len() / n / 2;
    let (first, second) = rayon::join(
        || p.rows(&obs[..mid * n], &actions[..mid * m], n, m, ascent, grad),
        || p.rows(&obs[mid * n..], &actions[mid * m..], n, m, ascent, grad),
    );
    let ((mut v0, mut g0), (v1, g1)) = (first?, second?);
    v0.extend(v1);
    g0.extend(g1);
    Some((v0, g0))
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
    /// Steps per TD target (1: TD3's one-step target). The learner folds each actor's
    /// transitions into rows of up to this many steps ([`crate::replay::NStep`]).
    #[serde(default = "one")]
    pub n_step: usize,
    /// Updates in which the critics learn and the actor stays as it is (its first step comes
    /// at update `critic_warmup + policy_delay`): the critics first learn the values of the
    /// pretrained policy, so their first action gradients are not those of a random network.
    /// The targets keep their Polyak averaging. 0: the actor moves from the first update.
    #[serde(default)]
    pub critic_warmup: usize,
    /// Updates, counted from the end of the critic warm-up, over which the critic's weight in
    /// the method's actor objective `w * Q1 + Phi` rises linearly from 0 to 1: the actor first
    /// climbs the potential on the replayed states (the policy's own) while the critics learn,
    /// and from update `critic_warmup + critic_fade` on the objective is the method's. Only
    /// with a potential and `objective = td3`. 0: `w = 1` from the first update.
    #[serde(default)]
    pub critic_fade: usize,
    /// Clip every TD target to the values the task's rewards allow ([`target_bounds`] with
    /// `reward_range`: the return's bounds `lo / (1 - gamma)`, `hi / (1 - gamma)`, less the
    /// potential the shaped critic's value carries), as HER clips its targets on the Fetch
    /// tasks: an overestimating target critic then cannot lift the values it backs up past
    /// what any policy could earn.
    #[serde(default)]
    pub clip_targets: bool,
    /// The bounds `[lo, hi]` of the task's per-step reward, for `clip_targets` (the sparse
    /// tasks and the real-robot task: `[-1, 0]`).
    #[serde(default = "sparse_rewards")]
    pub reward_range: [f64; 2],
    /// Whether the critics learn the shaped reward (Wiewiora's advice, the method). false: they
    /// learn the task's own reward, and the potential enters only the actor's objective,
    /// `w * Q1 + (1 - w) * Phi` over the fade (`critic_fade`), so the critics never have to
    /// learn `-Phi` to cancel it. Both have the same optimum once `w = 1`: the task's. Only
    /// the hand-written learner has it.
    #[serde(default = "yes")]
    pub shaped_critic: bool,
    /// With `shaped_critic = false`: the actor's potential term climbs the potential's ascent
    /// form ([`Potential::ascent`]: the flow's `log p` and the GAN's standardised critic, each
    /// scaled as its `Phi`, without the floor) instead of the floored `Phi`. A monotone
    /// function of `Phi`, so it has the same best actions wherever `Phi` has a slope, and a
    /// slope where the floored `Phi` is flat (far from the demonstrations). The critics never
    /// see it. false: the floored `Phi`.
    #[serde(default)]
    pub actor_ascent: bool,
    /// With a potential and a fade (`critic_fade`): random candidate actions per actor state
    /// among which, with the actor's own action, the one of highest `Phi` is the state's
    /// greedy action `a*`; the actor's objective then also pulls its action towards it,
    /// `-(1 - w) * ||pi(s) - a*||^2`, `w` the critic's weight of the fade, so the pull is gone
    /// once the fade ends. The gradient of `Phi` alone climbs to the nearest maximum over
    /// actions; `a*` is the best one found. 0: none.
    #[serde(default)]
    pub greedy_candidates: usize,
    /// With `greedy_candidates`: the best of the search's candidates for each actor state
    /// (the actor's own action aside) is remembered ([`GreedyMemory`]) and joins that
    /// state's candidates at every later update, with a copy of it moved by Gaussian noise
    /// (std [`GREEDY_MEMORY_STEP`]). The potential is fixed while TD3 trains, so a state's
    /// remembered best only improves: the search over actions goes on over the updates that
    /// sample the state, wherever the actor is, instead of starting anew with
    /// `greedy_candidates` random actions each time. Costs two more `Phi` rows per actor row.
    #[serde(default)]
    pub greedy_memory: bool,
    /// With `greedy_candidates`: in a state where a candidate beats the actor's own action by
    /// `Phi`, the actor's objective there is the pull alone, without `Phi`'s gradient at its
    /// action (which climbs to the nearest maximum, a lower one there, and outweighs the pull
    /// where that maximum is narrow). Where the actor's own action is the best found, `Phi`'s
    /// gradient refines it as without this. Only with the unshaped critic (`shaped_critic`
    /// false): the shaped critic's value is `Q - Phi`, so in its objective `Q~ + Phi` the
    /// potential is part of `Q` (the configuration refuses the two together).
    #[serde(default)]
    pub greedy_gate: bool,
    /// With a fade (`critic_fade`): the fade starts once the replay holds a transition of the
    /// learner's own actors whose reward is above the floor `reward_range[0]` (the task's
    /// reward first seen, [`Td3::note_reward`]), not at the end of the warm-up. Until then the
    /// critic's weight `w` is 0 and the actor follows the advice alone, so a run whose
    /// exploration has not yet found the reward keeps its advice; after the fade the objective
    /// is the method's, as without it. false: the fade starts after `critic_warmup`.
    #[serde(default)]
    pub fade_on_reward: bool,
    /// With a fade (`critic_fade`): the critic's weight `w` never exceeds the share of this
    /// many rewarded transitions of the learner's own actors it has seen (a reward above the
    /// floor `reward_range[0]`, [`Td3::note_reward`]): `w = min(w_fade, seen / fade_evidence)`.
    /// The advice is then withdrawn no faster than the task's reward is found: a run whose
    /// first reward was a lucky one keeps its advice until more come. Where the count keeps
    /// ahead of the fade, `w` and every bit are the fade's alone. 0: no cap.
    #[serde(default)]
    pub fade_evidence: u64,
    /// With `fade_on_reward`: the update by which the fade starts if no reward has been noted
    /// yet, so that advice whose exploration never reaches the reward is still withdrawn and
    /// TD3 explores on its own after the fade (as without `fade_on_reward`). Where the first
    /// reward comes earlier, every bit is `fade_on_reward`'s alone. 0: none (the advice holds
    /// until a reward comes).
    #[serde(default)]
    pub fade_deadline: u64,
    /// Self-imitation ([`crate::sil`]): the weight of `mean(keep * (pi(s) - a)^2)` in the
    /// method's actor objective, over `self_imitation_batch` steps drawn from the learner's
    /// own episodes that reached the goal (a reward of at least `reward_range[1]`), `keep` 1
    /// where the step's discounted return to its episode's end exceeds the critic's value of
    /// it (`Q1(s, a)`, plus `Phi(s, a)` with the shaped critic, whose value is `Q - Phi`) and
    /// 0 elsewhere. A policy that found the goal and then left it is pulled back to its own
    /// rewarded actions until the critic values them as they paid. 0: off (no draw, every bit
    /// as without it).
    #[serde(default)]
    pub self_imitation: f64,
    /// With `self_imitation`: the kept steps drawn per actor update.
    #[serde(default = "self_imitation_batch")]
    pub self_imitation_batch: usize,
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
            n_step: 1,
            critic_warmup: 0,
            critic_fade: 0,
            clip_targets: false,
            reward_range: sparse_rewards(),
            shaped_critic: true,
            actor_ascent: false,
            greedy_candidates: 0,
            greedy_memory: false,
            greedy_gate: false,
            fade_on_reward: false,
            fade_evidence: 0,
            fade_deadline: 0,
            self_imitation: 0.0,
            self_imitation_batch: self_imitation_batch(),
            seed: 1,
        }
    }
}

fn one() -> usize {
    1
}

fn self_imitation_batch() -> usize {
    64
}

fn yes() -> bool {
    true
}

fn sparse_rewards() -> [f64; 2] {
    [-1.0, 0.0]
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

/// The critic's weight in the method's actor objective at update `updates` (counted from 1):
/// 0 through the warm-up, then rising linearly to 1 over `fade` updates.
pub fn critic_weight(updates: u64, warmup: usize, fade: usize) -> f32 {
    if fade == 0 {
        return 1.0;
    }
    let since = updates.saturating_sub(warmup as u64);
    (since as f64 / fade as f64).min(1.0) as f32
}

impl Td3Config {
    /// The critic's weight in the method's actor objective at update `updates`: the fade's
    /// ([`critic_weight`]) with a potential (`shaped`), else 1.
    pub fn critic_weight(&self, updates: u64, shaped: bool) -> f32 {
        if shaped {
            critic_weight(updates, self.critic_warmup, self.critic_fade)
        } else {
            1.0
        }
    }

    /// Whether the actor's potential term is the ascent form: `actor_ascent`, with the critic
    /// unshaped (a shaped critic's value carries `-Phi`, which only `Phi` itself cancels).
    pub fn actor_ascends(&self) -> bool {
        self.actor_ascent && !self.shaped_critic
    }

    /// The potential's weight in the actor objective at the critic weight `w`: 1 with the
    /// shaped critic (`Q~ + Phi`), `1 - w` without (`w * Q + (1 - w) * Phi`, the fade).
    pub fn phi_weight(&self, w: f32) -> f32 {
        if self.shaped_critic { 1.0 } else { 1.0 - w }
    }
}

/// The interval a TD target `y` of one row can hold when every step's reward lies in `[lo, hi]`.
///
/// The row's target is `y = r + (1 - cut) * (D * Phi' - Phi) + c * D * Q~'`, with `r` the
/// row's (discounted) reward over its `k` steps, `D = gamma^k`, `c` 1 where it bootstraps and
/// 0 at a terminal state, and `cut` 1 where the shaping is cut. The shaped critic's value is
/// the task's less the potential of its pair (Wiewiora: `Q~(s', a') = Q(s', a') - Phi'`), so
/// `y = R + o` with `R = r + c * D * Q'` a return of the task's rewards and the offset
/// `o = (1 - cut) * (D * Phi' - Phi) - c * D * Phi'`. `R` lies in `[lo, hi] * S` with
/// `S = (1 - D + c * D) / (1 - gamma)` (the discounted count of its steps), so `y` lies in
/// `[o + lo * S, o + hi * S]`. Without a potential `Phi = Phi' = 0`.
#[allow(clippy::too_many_arguments)]
pub fn target_bounds(
    [lo, hi]: [f64; 2],
    gamma: f32,
    discount: f32,
    continuing: f32,
    cut: f32,
    phi_now: f32,
    phi_next: f32,
) -> (f32, f32) {
    let steps = (1.0 - discount + continuing * discount) / (1.0 - gamma);
    let offset = (1.0 - cut) * (discount * phi_next - phi_now) - continuing * discount * phi_next;
    (offset + lo as f32 * steps, offset + hi as f32 * steps)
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
    /// Share of the batch's TD targets that `clip_targets` clipped (0 without it).
    pub clipped_share: f32,
}

/// Buffers of one update, allocated once and reused.
#[derive(Debug, Default)]
struct Scratch {
    /// Normalised observations, next observations.
    obs: Vec<f32>,
    next: Vec<f32>,
    /// Critic inputs `[s | a]` and `[s' | a']`.
    x: Vec<f32>,
    x_next: Vec<f32>,
    next_action: Vec<f32>,
    /// Per critic: target tape, online tape, output gradient, parameter gradients, backup.
    target_tapes: [Tape; 2],
    tapes: [Tape; 2],
    dq: [Vec<f32>; 2],
    grads: [Vec<f32>; 2],
    backup: [Vec<f32>; 2],
    /// Work on each half of the rows, on two threads.
    halves: [Half; 2],
    /// The actor's step.
    actor_tape: Tape,
    actor_grads: Vec<f32>,
    actor_backup: Vec<f32>,
}

/// One half of the rows of an actor pass: tapes and buffers of its own thread.
#[derive(Debug, Default)]
struct Half {
    actor: Tape,
    critic: Tape,
    pi: Vec<f32>,
    x: Vec<f32>,
    input_grad: Vec<f32>,
    dpi: Vec<f32>,
    grads: Vec<f32>,
}

/// The learner's state.
pub struct Td3 {
    /// Settings.
    pub config: Td3Config,
    obs_dim: usize,
    act_dim: usize,
    /// The policy `pi` (pre-`tanh` outputs).
    pub actor: Dense,
    actor_target: Dense,
    /// The twin critics `Q1`, `Q2`.
    pub critics: [Dense; 2],
    critics_target: [Dense; 2],
    actor_opt: Adam,
    critic_opt: [Adam; 2],
    /// Observation statistics the networks see through.
    pub norm: RunningNorm,
    rng: Rng,
    /// Updates done.
    pub updates: u64,
    /// Network steps undone because they made a loss or a weight non-finite.
    pub skipped: u64,
    /// With `fade_on_reward`: the update count at which a rewarded transition was first noted
    /// ([`Td3::note_reward`]); None before.
    pub rewarded_at: Option<u64>,
    /// Rewarded transitions of the learner's own actors noted so far ([`Td3::note_reward`]),
    /// the evidence of `fade_evidence`.
    pub rewarded: u64,
    /// With `greedy_memory`: the best action found so far per actor state.
    greedy_memory: GreedyMemory,
    /// With `self_imitation`: the steps of the learner's own episodes that reached the goal
    /// ([`Td3::note_step`]). Not checkpointed: a restarted learner refills it from the control
    /// log, as it does the replay buffer.
    pub own_successes: OwnSuccesses,
    /// With `self_imitation`: the share of the last actor update's drawn steps that pulled
    /// (their return above the critic's value).
    pub self_imitation_kept: f32,
    /// Threads a single matrix product may use (the twin critics run on two threads of their
    /// own, each product on one).
    threads: usize,
    scratch: Scratch,
}

/// What [`Td3::greedy_targets`] found: the actor's actions `pi` with the tape of their
/// pass, each state's greedy action, and whether it is the actor's own.
struct Greedy {
    pi: Vec<f32>,
    tape: Tape,
    targets: Vec<f32>,
    own_best: Vec<bool>,
}

/// Standard deviation of the step from a state's remembered best action that joins its
/// candidates (`greedy_memory`), in the actions' units (each in `[-1, 1]`).
pub const GREEDY_MEMORY_STEP: f32 = 0.1;

/// Steps of the learner's own successful episodes kept for self-imitation (the oldest are
/// overwritten): 1,000 episodes of 100 steps.
pub const OWN_SUCCESS_CAPACITY: usize = 100_000;

/// The search's best action so far per actor state (`greedy_memory`), keyed by the state's
/// bits.
/// Bounded: at [`GreedyMemory::CAPACITY`] states it starts again empty. Not checkpointed (a
/// restored learner starts it anew, as it does Adam's moments).
#[derive(Default)]
struct GreedyMemory {
    /// State hash to row.
    rows: std::collections::HashMap<u64, usize>,
    /// The states `[rows, obs_dim]` and their best actions `[rows, act_dim]`.
    states: Vec<f32>,
    actions: Vec<f32>,
}

impl GreedyMemory {
    const CAPACITY: usize = 1 << 18;

    fn key(state: &[f32]) -> u64 {
        // FNV-1a over the bits.
        state.iter().fold(0xcbf2_9ce4_8422_2325, |h, v| {
            (h ^ v.to_bits() as u64).wrapping_mul(0x0000_0100_0000_01b3)
        })
    }

    /// The remembered action of `state` (not of another state whose hash it shares).
    fn get(&self, state: &[f32]) -> Option<&[f32]> {
        let n = state.len();
        let r = *self.rows.get(&Self::key(state))?;
        let m = self.actions.len() / self.rows.len();
        (self.states[r * n..(r + 1) * n] == *state).then(|| &self.actions[r * m..(r + 1) * m])
    }

    fn insert(&mut self, state: &[f32], action: &[f32]) {
        let (n, m) = (state.len(), action.len());
        if self.rows.len() >= Self::CAPACITY {
            *self = Self::default();
        }
        let next = self.rows.len();
        let r = *self.rows.entry(Self::key(state)).or_insert(next);
        if r == next {
            self.states.extend_from_slice(state);
            self.actions.extend_from_slice(action);
        } else {
            self.states[r * n..(r + 1) * n].copy_from_slice(state);
            self.actions[r * m..(r + 1) * m].copy_from_slice(action);
        }
    }
}

/// One critic's step towards `y`: forward on `x`, the loss `mean((q - y)^2)` (returned with
/// the batch's mean `q`), backward, Adam. The parameters before the step are kept in `backup`.
#[allow(clippy::too_many_arguments)]
fn critic_step(
    net: &mut Dense,
    opt: &mut Adam,
    tape: &mut Tape,
    dq: &mut Vec<f32>,
    grads: &mut Vec<f32>,
    backup: &mut Vec<f32>,
    x: &[f32],
    y: &[f32],
    lr: f32,
) -> (f32, f32, bool) {
    let rows = y.len();
    let q = net.forward(x, rows, tape, 1);
    dq.clear();
    let (mut loss, mut q_sum) = (0.0f32, 0.0f32);
    for (&q, &y) in q.iter().zip(y) {
        let e = q - y;
        loss += e * e;
        q_sum += q;
        dq.push(2.0 * e / rows as f32);
    }
    grads.clear();
    grads.resize(net.params.len(), 0.0);
    net.backward(tape, dq, Some(grads), None, 1);
    backup.clear();
    backup.extend_from_slice(&net.params);
    opt.step(&mut net.params, grads, lr);
    (loss / rows as f32, q_sum / rows as f32, net.finite())
}

impl Td3 {
    /// A fresh learner for `obs_dim` observations and `act_dim` actions.
    pub fn new(config: Td3Config, obs_dim: usize, act_dim: usize) -> Self {
        let mut rng = Rng::new(config.seed);
        let sizes = |i: usize, o: usize| {
            let mut s = vec![i];
            s.extend(&config.hidden);
            s.push(o);
            s
        };
        let actor = Dense::new(&sizes(obs_dim, act_dim), &mut rng);
        let q1 = Dense::new(&sizes(obs_dim + act_dim, 1), &mut rng);
        let q2 = Dense::new(&sizes(obs_dim + act_dim, 1), &mut rng);
        let eps = 1e-8;
        Self {
            actor_opt: Adam::new(actor.params.len(), eps),
            critic_opt: [
                Adam::new(q1.params.len(), eps),
                Adam::new(q2.params.len(), eps),
            ],
            actor_target: actor.clone(),
            critics_target: [q1.clone(), q2.clone()],
            actor,
            critics: [q1, q2],
            norm: RunningNorm::new(obs_dim),
            rng,
            updates: 0,
            skipped: 0,
            rewarded_at: None,
            rewarded: 0,
            greedy_memory: GreedyMemory::default(),
            own_successes: OwnSuccesses::new(
                obs_dim,
                act_dim,
                OWN_SUCCESS_CAPACITY,
                config.gamma,
                config.reward_range[1],
            ),
            self_imitation_kept: 0.0,
            obs_dim,
            act_dim,
            config,
            threads: std::thread::available_parallelism().map_or(1, |n| n.get().min(8)),
            scratch: Scratch::default(),
        }
    }

    /// Notes the reward of a transition of the learner's own actors: one above
    /// `reward_range[0]` is counted (`rewarded`, the evidence of `fade_evidence`) and, with
    /// `fade_on_reward`, the first such starts the fade at the present update count.
    pub fn note_reward(&mut self, reward: f64) {
        let c = &self.config;
        if reward > c.reward_range[0] {
            self.rewarded += 1;
            if c.fade_on_reward && self.rewarded_at.is_none() {
                self.rewarded_at = Some(self.updates);
            }
        }
    }

    /// Notes a transition of `actor`'s stream (one of the learner's own actors) for
    /// self-imitation: with `self_imitation`, an episode that reaches the goal is kept whole
    /// when `done` ends it. Without it, nothing is kept.
    pub fn note_step(&mut self, actor: u32, obs: &[f64], action: &[f64], reward: f64, done: bool) {
        if self.config.self_imitation > 0.0 {
            self.own_successes.push(actor, obs, action, reward, done);
        }
    }

    /// The critic's weight `w` in the method's actor objective at the present update: the
    /// fade's ([`critic_weight`]), from the end of the warm-up or, with `fade_on_reward`, from
    /// the update at which the reward was first noted (0 before; or from `fade_deadline` if
    /// that comes first), capped by the evidence
    /// with `fade_evidence`; 1 without a potential (`shaped` false).
    pub fn critic_weight(&self, shaped: bool) -> f32 {
        let c = &self.config;
        let w = if !shaped || !c.fade_on_reward {
            c.critic_weight(self.updates, shaped)
        } else {
            let deadline = Some(c.fade_deadline).filter(|&d| d > 0 && self.updates >= d);
            match [self.rewarded_at, deadline].into_iter().flatten().min() {
                None => 0.0,
                Some(at) => critic_weight(
                    self.updates,
                    c.critic_warmup.max(at as usize),
                    c.critic_fade,
                ),
            }
        };
        if shaped && c.fade_evidence > 0 && c.critic_fade > 0 {
            let cap = (self.rewarded as f64 / c.fade_evidence as f64).min(1.0) as f32;
            w.min(cap)
        } else {
            w
        }
    }

    /// `tanh` of the actor's forward pass on normalised states `s` (`rows` rows), kept in
    /// `tape`, written to `pi`.
    fn pi(
        actor: &Dense,
        s: &[f32],
        rows: usize,
        tape: &mut Tape,
        threads: usize,
        pi: &mut Vec<f32>,
    ) {
        let out = actor.forward(s, rows, tape, threads);
        pi.clear();
        pi.extend(out.iter().map(|v| v.tanh()));
    }

    /// Backward through `tanh` and the actor from `dpi` (the loss's gradient with respect to
    /// the actions `pi`), adding to `grads`.
    fn actor_backward(
        actor: &Dense,
        tape: &mut Tape,
        pi: &[f32],
        dpi: &mut [f32],
        grads: &mut [f32],
        threads: usize,
    ) {
        for (d, &p) in dpi.iter_mut().zip(pi) {
            *d *= 1.0 - p * p;
        }
        actor.backward(tape, dpi, Some(grads), None, threads);
    }

    /// `Q1(s, a)` at normalised states `s` and actions `a` (`rows` rows).
    fn q1(&mut self, s: &[f32], a: &[f32], rows: usize) -> Vec<f32> {
        let (n, m) = (self.obs_dim, self.act_dim);
        let sc = &mut self.scratch;
        concat_columns(s, n, a, m, rows, &mut sc.x);
        self.critics[0]
            .forward(&sc.x, rows, &mut sc.tapes[0], self.threads)
            .to_vec()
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
        let mut stats = UpdateStats::default();

        // Target policy smoothing (the same draws, in the same order, as the burn learner).
        let noise: Vec<f32> = (0..b * m)
            .map(|_| (c.target_noise * self.rng.normal()).clamp(-c.noise_clip, c.noise_clip) as f32)
            .collect();
        {
            let sc = &mut self.scratch;
            sc.obs = self.norm.normalize(&batch.obs);
            sc.next = self.norm.normalize(&batch.next_obs);
            // The target actor on both halves of the rows at once.
            let mid = b / 2;
            let target = &self.actor_target;
            let [h0, h1] = &mut sc.halves;
            let next = &sc.next;
            rayon::join(
                || {
                    target
                        .forward(&next[..mid * n], mid, &mut h0.actor, 1)
                        .len()
                },
                || {
                    target
                        .forward(&next[mid * n..], b - mid, &mut h1.actor, 1)
                        .len()
                },
            );
            let mut next_action = std::mem::take(&mut sc.next_action);
            next_action.clear();
            next_action.extend(
                h0.actor
                    .output()
                    .iter()
                    .chain(h1.actor.output())
                    .map(|v| v.tanh()),
            );
            for (a, e) in next_action.iter_mut().zip(&noise) {
                *a = (*a + e).clamp(-1.0, 1.0);
            }
            sc.next_action = next_action;
            concat_columns(&sc.next, n, &sc.next_action, m, b, &mut sc.x_next);
            concat_columns(&sc.obs, n, &batch.action, m, b, &mut sc.x);
        }

        // The discount of each row's step span: `gamma` for one-step rows.
        let gamma = c.gamma as f32;
        let discount = |r: usize| batch.steps.get(r).map_or(gamma, |&k| gamma.powi(k as i32));
        // One-step rows cut the shaping at every episode end, as the method writes it; n-step
        // rows only at a terminal state.
        let cut_shaping = |r: usize| {
            if c.n_step > 1 && c.bootstrap_on_timeout {
                0.0
            } else {
                batch.done[r]
            }
        };

        // Shaped reward.
        let mut shaped = batch.reward.clone();
        let (mut phi_now, mut phi_next) = (Vec::new(), Vec::new());
        if let Some(p) = potential {
            if c.shaped_critic {
                // Both potentials in one call: `Phi(s, a)` on the first `b` rows, `Phi(s', a')`
                // on the rest.
                let mut obs = Vec::with_capacity(2 * b * n);
                obs.extend_from_slice(&batch.obs);
                obs.extend_from_slice(&batch.next_obs);
                let mut actions = Vec::with_capacity(2 * b * m);
                actions.extend_from_slice(&batch.action);
                actions.extend_from_slice(&self.scratch.next_action);
                phi_now = p.values(&obs, &actions, n, m);
                phi_next = phi_now.split_off(b);
            } else {
                phi_now = p.values(&batch.obs, &batch.action, n, m);
            }
            stats.phi_mean = phi_now.iter().sum::<f32>() / b.max(1) as f32;
        }
        if !phi_next.is_empty() {
            let mut shaping_sum = 0.0f32;
            for r in 0..b {
                let shaping = (phi_next[r] * discount(r) - phi_now[r]) * (1.0 - cut_shaping(r));
                shaping_sum += shaping;
                shaped[r] += shaping;
            }
            stats.shaping_mean = shaping_sum / b.max(1) as f32;
        }

        // Targets: both target critics at once.
        let [t1, t2] = &self.critics_target;
        let [tape1, tape2] = &mut self.scratch.target_tapes;
        let x_next = &self.scratch.x_next;
        let (q1_next, q2_next) = rayon::join(
            || t1.forward(x_next, b, tape1, 1),
            || t2.forward(x_next, b, tape2, 1),
        );
        let mut clipped = 0usize;
        let y: Vec<f32> = (0..b)
            .map(|r| {
                let continuing = if c.bootstrap_on_timeout {
                    1.0
                } else {
                    1.0 - batch.done[r]
                };
                let y = shaped[r] + q1_next[r].min(q2_next[r]) * (continuing * discount(r));
                if !c.clip_targets {
                    return y;
                }
                // The potential the critic's value carries: none for an unshaped critic.
                let phi = |v: &[f32]| {
                    if c.shaped_critic {
                        v.get(r).copied().unwrap_or(0.0)
                    } else {
                        0.0
                    }
                };
                let (low, high) = target_bounds(
                    c.reward_range,
                    gamma,
                    discount(r),
                    continuing,
                    cut_shaping(r),
                    phi(&phi_now),
                    phi(&phi_next),
                );
                let clamped = y.clamp(low, high);
                clipped += usize::from(clamped != y);
                clamped
            })
            .collect();
        stats.clipped_share = clipped as f32 / b.max(1) as f32;

        // Both critics at once.
        let lr = c.critic_lr as f32;
        let [c1, c2] = &mut self.critics;
        let [o1, o2] = &mut self.critic_opt;
        let sc = &mut self.scratch;
        let [tape1, tape2] = &mut sc.tapes;
        let [dq1, dq2] = &mut sc.dq;
        let [g1, g2] = &mut sc.grads;
        let [b1, b2] = &mut sc.backup;
        let x = &sc.x;
        let ((loss1, q_mean, finite1), (loss2, _, finite2)) = rayon::join(
            || critic_step(c1, o1, tape1, dq1, g1, b1, x, &y, lr),
            || critic_step(c2, o2, tape2, dq2, g2, b2, x, &y, lr),
        );
        stats.critic_loss = loss1 + loss2;
        stats.q_mean = q_mean;
        if !(stats.critic_loss.is_finite() && finite1 && finite2) {
            // A non-finite step (a potential overflowing far from its data, say) is undone.
            c1.params.copy_from_slice(b1);
            c2.params.copy_from_slice(b2);
            self.skipped += 1;
        }
        self.updates += 1;

        // Delayed actor and targets; during the critic warm-up only the targets.
        let delayed = self.updates.is_multiple_of(c.policy_delay as u64);
        if delayed && self.updates <= c.critic_warmup as u64 {
            self.polyak_targets(c.tau as f32, false);
        } else if delayed {
            let demo = demos
                .filter(|d| c.demo_batch_size > 0 && !d.obs.is_empty())
                .map(|d| sample_rows(&d.obs, &d.actions, n, m, c.demo_batch_size, &mut self.rng));
            let mut grads = std::mem::take(&mut self.scratch.actor_grads);
            grads.clear();
            grads.resize(self.actor.params.len(), 0.0);
            let mut loss = match (c.objective, &demo) {
                (Objective::Bc, Some(d)) => self.bc_term(d, &mut grads),
                (Objective::Td3Bc, Some(d)) => {
                    let s = self.scratch.obs.clone();
                    let weight = c.bc_lambda as f32;
                    let q =
                        self.q_term(&s, &batch.obs, b, None, weight, 1.0, 1.0, None, &mut grads);
                    q + self.bc_term(d, &mut grads)
                }
                _ => {
                    // The method: Q1 + Phi over replay and demonstration states.
                    let mut raw = batch.obs.clone();
                    if let Some((o, _)) = &demo {
                        raw.extend_from_slice(o);
                    }
                    let rows = raw.len() / n;
                    let s = self.norm.normalize(&raw);
                    let w = self.critic_weight(potential.is_some());
                    let phi_weight = c.phi_weight(w);
                    let pulled = potential.filter(|_| c.greedy_candidates > 0 && w < 1.0);
                    // With the gate the search runs first: it decides where Phi's gradient
                    // is kept.
                    let greedy = pulled
                        .filter(|_| c.greedy_gate)
                        .map(|p| self.greedy_targets(p, &s, &raw, rows));
                    let keep = greedy.as_ref().map(|g| &g.own_best[..]);
                    let mut loss = self.q_term(
                        &s, &raw, rows, potential, 1.0, w, phi_weight, keep, &mut grads,
                    );
                    if let Some(p) = pulled {
                        let g = greedy.unwrap_or_else(|| self.greedy_targets(p, &s, &raw, rows));
                        loss += self.greedy_pull(g, rows, 1.0 - w, &mut grads);
                    }
                    if c.self_imitation > 0.0 && !self.own_successes.is_empty() {
                        loss += self.self_imitation_term(potential, &mut grads);
                    }
                    loss
                }
            };
            if c.action_l2 > 0.0 {
                loss += self.l2_term(c.action_l2 as f32, &mut grads);
            }
            stats.actor_loss = Some(loss);
            let sc = &mut self.scratch;
            sc.actor_backup.clear();
            sc.actor_backup.extend_from_slice(&self.actor.params);
            self.actor_opt
                .step_halves(&mut self.actor.params, &grads, c.actor_lr as f32);
            if !(loss.is_finite() && self.actor.finite()) {
                self.actor.params.copy_from_slice(&sc.actor_backup);
                self.skipped += 1;
            }
            sc.actor_grads = grads;
            self.polyak_targets(c.tau as f32, true);
        }
        stats
    }

    /// Each of the `rows` normalised states' (`s`, raw `raw`) greedy action `a*`: of the
    /// actor's own `pi(s)`, with `greedy_memory` the state's remembered best and a step from
    /// it, and `config.greedy_candidates` uniform random actions, the one of highest `Phi`.
    fn greedy_targets(
        &mut self,
        potential: &dyn Potential,
        s: &[f32],
        raw: &[f32],
        rows: usize,
    ) -> Greedy {
        let memory = self.config.greedy_memory;
        let remembered = if memory { 2 } else { 0 };
        let (n, m, k) = (
            self.obs_dim,
            self.act_dim,
            self.config.greedy_candidates + 1 + remembered,
        );
        let mut tape = std::mem::take(&mut self.scratch.actor_tape);
        let pi: Vec<f32> = self
            .actor
            .forward(s, rows, &mut tape, 1)
            .iter()
            .map(|v| v.tanh())
            .collect();
        // Row `r`'s candidates: its own action first; with the memory, the state's
        // remembered best and a step from it (two random actions for a state not yet seen);
        // then the random ones.
        let mut obs = Vec::with_capacity(rows * k * n);
        let mut actions = Vec::with_capacity(rows * k * m);
        for r in 0..rows {
            let state = &raw[r * n..(r + 1) * n];
            for _ in 0..k {
                obs.extend_from_slice(state);
            }
            actions.extend_from_slice(&pi[r * m..(r + 1) * m]);
            if memory {
                match self.greedy_memory.get(state) {
                    Some(best) => {
                        actions.extend_from_slice(best);
                        for &b in best {
                            let step = GREEDY_MEMORY_STEP * self.rng.normal() as f32;
                            actions.push((b + step).clamp(-1.0, 1.0));
                        }
                    }
                    None => actions.extend((0..2 * m).map(|_| self.rng.range(-1.0, 1.0) as f32)),
                }
            }
            for _ in 0..self.config.greedy_candidates * m {
                actions.push(self.rng.range(-1.0, 1.0) as f32);
            }
        }
        let phi = potential.values(&obs, &actions, n, m);
        let mut targets = Vec::with_capacity(rows * m);
        let mut own_best = Vec::with_capacity(rows);
        for r in 0..rows {
            let scores = &phi[r * k..(r + 1) * k];
            // The best candidate of the search; the memory keeps it (not the actor's own
            // action, so the search goes on from its own best wherever the actor is).
            let found = (2..k).fold(1, |b, j| {
                if scores[j] > scores[b] || scores[b].is_nan() {
                    j
                } else {
                    b
                }
            });
            let best = if scores[found] > scores[0] { found } else { 0 };
            let target = &actions[(r * k + best) * m..(r * k + best + 1) * m];
            targets.extend_from_slice(target);
            own_best.push(best == 0);
            if memory {
                let found = &actions[(r * k + found) * m..(r * k + found + 1) * m];
                self.greedy_memory.insert(&raw[r * n..(r + 1) * n], found);
            }
        }
        Greedy {
            pi,
            tape,
            targets,
            own_best,
        }
    }

    /// `pull * mean ||pi(s) - a*||^2` over the `rows` states of `greedy`, its gradient added
    /// to `grads`.
    fn greedy_pull(&mut self, greedy: Greedy, rows: usize, pull: f32, grads: &mut [f32]) -> f32 {
        let Greedy {
            pi,
            mut tape,
            targets,
            ..
        } = greedy;
        let scale = pull / rows as f32;
        let mut loss = 0.0f32;
        let mut dpi = Vec::with_capacity(pi.len());
        for (p, t) in pi.iter().zip(&targets) {
            loss += (p - t) * (p - t);
            dpi.push(2.0 * scale * (p - t));
        }
        let mut g = vec![0.0; self.actor.params.len()];
        Self::actor_backward(&self.actor, &mut tape, &pi, &mut dpi, &mut g, 1);
        self.scratch.actor_tape = tape;
        crate::dense::add_into(grads, &g);
        scale * loss
    }

    /// Polyak averaging of the target critics (and of the target actor, if `actor`), each
    /// network on a thread of its own where two are free (every parameter on its own, so the
    /// bits do not depend on the threads).
    fn polyak_targets(&mut self, tau: f32, actor: bool) {
        let [t1, t2] = &mut self.critics_target;
        let [c1, c2] = &self.critics;
        let (target, source) = (&mut self.actor_target, &self.actor);
        rayon::join(
            || {
                t1.polyak(c1, tau);
                if actor {
                    target.polyak(source, tau);
                }
            },
            || t2.polyak(c2, tau),
        );
    }

    /// The actor objective `-weight * mean_r (w * Q1(s_r, pi(s_r)) + v * Phi(raw_r, pi(s_r)))`
    /// over normalised states `s` (raw `raw`), `w` the critic's weight `q_weight`, `v` the
    /// potential's `phi_weight`, `Phi` only if `potential` is given: its value, with its
    /// gradient added to `grads` (`Phi`'s only in the rows `phi_rows` keeps, if given). Each
    /// half of the rows runs on a thread of its own (the potential sees all rows at once); the
    /// halves' gradients are summed in a fixed order.
    #[allow(clippy::too_many_arguments)]
    fn q_term(
        &mut self,
        s: &[f32],
        raw: &[f32],
        rows: usize,
        potential: Option<&dyn Potential>,
        weight: f32,
        q_weight: f32,
        phi_weight: f32,
        phi_rows: Option<&[bool]>,
        grads: &mut [f32],
    ) -> f32 {
        let (n, m) = (self.obs_dim, self.act_dim);
        let ascent = self.config.actor_ascends();
        let mid = rows / 2;
        let (actor, critic) = (&self.actor, &self.critics[0]);
        let [h0, h1] = &mut self.scratch.halves;
        let forward = |h: &mut Half, s: &[f32], r: usize| {
            let out = actor.forward(s, r, &mut h.actor, 1);
            h.pi.clear();
            h.pi.extend(out.iter().map(|v| v.tanh()));
        };
        rayon::join(
            || forward(h0, &s[..mid * n], mid),
            || forward(h1, &s[mid * n..], rows - mid),
        );
        let mut total = 0.0f32;
        let phi_grad = potential.map(|p| {
            let mut pi = h0.pi.clone();
            pi.extend_from_slice(&h1.pi);
            let (phi, mut grad) = p.phi_and_grad(raw, &pi, n, m, ascent);
            total += phi_weight * phi.iter().sum::<f32>();
            if let Some(keep) = phi_rows {
                for (g, &k) in grad.chunks_mut(m).zip(keep) {
                    if !k {
                        g.fill(0.0);
                    }
                }
            }
            grad
        });
        let (g0, g1) = match &phi_grad {
            Some(g) => (Some(&g[..mid * m]), Some(&g[mid * m..])),
            None => (None, None),
        };
        let scale = weight / rows as f32;
        let backward = |h: &mut Half, s: &[f32], r: usize, gphi: Option<&[f32]>| -> f32 {
            concat_columns(s, n, &h.pi, m, r, &mut h.x);
            let q_sum: f32 = critic.forward(&h.x, r, &mut h.critic, 1).iter().sum();
            let coefficient = vec![-scale * q_weight; r];
            critic.backward(
                &mut h.critic,
                &coefficient,
                None,
                Some(&mut h.input_grad),
                1,
            );
            h.dpi.clear();
            for row in 0..r {
                for j in 0..m {
                    let mut d = h.input_grad[row * (n + m) + n + j];
                    if let Some(g) = gphi {
                        d -= scale * phi_weight * g[row * m + j];
                    }
                    let p = h.pi[row * m + j];
                    h.dpi.push(d * (1.0 - p * p));
                }
            }
            h.grads.clear();
            h.grads.resize(actor.params.len(), 0.0);
            actor.backward(&mut h.actor, &h.dpi, Some(&mut h.grads), None, 1);
            q_sum
        };
        let (q0, q1) = rayon::join(
            || backward(h0, &s[..mid * n], mid, g0),
            || backward(h1, &s[mid * n..], rows - mid, g1),
        );
        crate::dense::add_into(grads, &h0.grads);
        crate::dense::add_into(grads, &h1.grads);
        total += q_weight * (q0 + q1);
        -weight * total / rows as f32
    }

    /// Behaviour cloning on demonstration rows `(obs, actions)`: `mean_r |pi(s_r) - a_r|^2`,
    /// only where the critic rates the demonstrated action above the actor's with `q_filter`
    /// (and `td3_bc`); its value, with its gradient added to `grads`.
    fn bc_term(&mut self, (o, a): &(Vec<f32>, Vec<f32>), grads: &mut [f32]) -> f32 {
        let (n, threads) = (self.obs_dim, self.threads);
        let rows = o.len() / n;
        let s = self.norm.normalize(o);
        let mut pi = Vec::new();
        let mut tape = std::mem::take(&mut self.scratch.actor_tape);
        Self::pi(&self.actor, &s, rows, &mut tape, threads, &mut pi);
        let keep: Vec<f32> = if self.config.q_filter && self.config.objective == Objective::Td3Bc {
            let q_demo = self.q1(&s, a, rows);
            let q_pi = self.q1(&s, &pi, rows);
            q_demo
                .iter()
                .zip(&q_pi)
                .map(|(d, p)| if d > p { 1.0 } else { 0.0 })
                .collect()
        } else {
            vec![1.0; rows]
        };
        self.imitation_term(tape, &pi, a, &keep, 1.0, grads)
    }

    /// `weight * mean(keep * |pi - a|^2)` over the `keep.len()` rows of the actor's actions
    /// `pi` (its forward pass in `tape`) against the actions `a`: its value, with its gradient
    /// added to `grads`. The tape goes back to the scratch.
    fn imitation_term(
        &mut self,
        mut tape: Tape,
        pi: &[f32],
        a: &[f32],
        keep: &[f32],
        weight: f32,
        grads: &mut [f32],
    ) -> f32 {
        let (m, rows) = (self.act_dim, keep.len());
        let mut loss = 0.0f32;
        let mut dpi = vec![0.0; rows * m];
        for r in 0..rows {
            let mut error = 0.0;
            for j in 0..m {
                let e = pi[r * m + j] - a[r * m + j];
                error += e * e;
                dpi[r * m + j] = weight * 2.0 * e * keep[r] / rows as f32;
            }
            loss += error * keep[r];
        }
        Self::actor_backward(&self.actor, &mut tape, pi, &mut dpi, grads, self.threads);
        self.scratch.actor_tape = tape;
        weight * loss / rows as f32
    }

    /// `self_imitation * mean(keep * (pi(s) - a)^2)` over steps drawn from the learner's own
    /// episodes that reached the goal, `keep` where the step's return exceeds the critic's
    /// value of it (with the shaped critic, `Q1 + Phi`): its value, with its gradient added
    /// to `grads`. Sets `self_imitation_kept`.
    fn self_imitation_term(&mut self, potential: Option<&dyn Potential>, grads: &mut [f32]) -> f32 {
        let (n, m, threads) = (self.obs_dim, self.act_dim, self.threads);
        let c = &self.config;
        let (weight, rows, shaped) = (
            c.self_imitation as f32,
            c.self_imitation_batch.max(1),
            c.shaped_critic,
        );
        let steps = self.own_successes.sample(rows, &mut self.rng);
        let s = self.norm.normalize(&steps.obs);
        let mut value = self.q1(&s, &steps.action, rows);
        if let Some(p) = potential.filter(|_| shaped) {
            for (v, phi) in value
                .iter_mut()
                .zip(p.values(&steps.obs, &steps.action, n, m))
            {
                *v += phi;
            }
        }
        let keep: Vec<f32> = steps
            .ret
            .iter()
            .zip(&value)
            .map(|(r, v)| if r > v { 1.0 } else { 0.0 })
            .collect();
        self.self_imitation_kept = keep.iter().sum::<f32>() / rows as f32;
        let mut pi = Vec::new();
        let mut tape = std::mem::take(&mut self.scratch.actor_tape);
        Self::pi(&self.actor, &s, rows, &mut tape, threads, &mut pi);
        self.imitation_term(tape, &pi, &steps.action, &keep, weight, grads)
    }

    /// `weight * mean(pi(s)^2)` over the batch's normalised states: its value, with its
    /// gradient added to `grads`.
    fn l2_term(&mut self, weight: f32, grads: &mut [f32]) -> f32 {
        let threads = self.threads;
        let s = std::mem::take(&mut self.scratch.obs);
        let rows = s.len() / self.obs_dim;
        let mut pi = Vec::new();
        let mut tape = std::mem::take(&mut self.scratch.actor_tape);
        Self::pi(&self.actor, &s, rows, &mut tape, threads, &mut pi);
        let count = pi.len() as f32;
        let mut dpi: Vec<f32> = pi.iter().map(|p| weight * 2.0 * p / count).collect();
        let loss = weight * pi.iter().map(|p| p * p).sum::<f32>() / count;
        Self::actor_backward(&self.actor, &mut tape, &pi, &mut dpi, grads, threads);
        self.scratch.actor_tape = tape;
        self.scratch.obs = s;
        loss
    }

    /// Runs `config.pretrain_steps` actor steps on batches of demonstration states: ascent on
    /// `Phi(s, pi(s))` if a potential is given (and the objective is `td3`), else descent on
    /// the BC loss. Returns the last loss. The critics and the targets' polyak averaging are
    /// untouched; the actor target is set to the pretrained actor.
    pub fn pretrain(&mut self, potential: Option<&dyn Potential>, demos: &Demos) -> Option<f32> {
        let c = self.config.clone();
        let (n, m, threads) = (self.obs_dim, self.act_dim, self.threads);
        let rows_total = demos.obs.len() / n;
        if rows_total == 0 || c.pretrain_steps == 0 {
            return None;
        }
        let rows = c.batch_size.max(1);
        let mut last = None;
        let mut tape = Tape::default();
        let (mut pi, mut grads) = (Vec::new(), vec![0.0; self.actor.params.len()]);
        for _ in 0..c.pretrain_steps {
            let (o, a) = sample_rows(&demos.obs, &demos.actions, n, m, rows, &mut self.rng);
            let s = self.norm.normalize(&o);
            Self::pi(&self.actor, &s, rows, &mut tape, threads, &mut pi);
            let (value, mut dpi) = match potential {
                Some(p) if c.objective == Objective::Td3 => {
                    let (value, grad) = p.phi_and_grad(&o, &pi, n, m, true);
                    let dpi: Vec<f32> = grad.iter().map(|g| -g / rows as f32).collect();
                    (-value.iter().sum::<f32>() / rows as f32, dpi)
                }
                _ => {
                    let dpi: Vec<f32> = pi
                        .iter()
                        .zip(&a)
                        .map(|(p, a)| 2.0 * (p - a) / rows as f32)
                        .collect();
                    let loss: f32 = pi.iter().zip(&a).map(|(p, a)| (p - a) * (p - a)).sum();
                    (loss / rows as f32, dpi)
                }
            };
            grads.fill(0.0);
            Self::actor_backward(&self.actor, &mut tape, &pi, &mut dpi, &mut grads, threads);
            let before = self.actor.params.clone();
            self.actor_opt
                .step(&mut self.actor.params, &grads, c.actor_lr as f32);
            if !(value.is_finite() && self.actor.finite()) {
                self.actor.params = before;
                self.skipped += 1;
            }
            last = Some(value);
        }
        self.actor_target = self.actor.clone();
        last
    }

    /// `Q1(s, a)` of raw observation rows `obs` (`[rows, obs_dim]`) and action rows `actions`
    /// (`[rows, act_dim]`), and its gradient with respect to the actions (`[rows, act_dim]`):
    /// what the critic tells the actor at those pairs.
    pub fn q1_and_grad(&self, obs: &[f64], actions: &[f32]) -> (Vec<f32>, Vec<f32>) {
        let (n, m) = (self.obs_dim, self.act_dim);
        let rows = actions.len() / m;
        assert_eq!(obs.len(), rows * n, "observation rows");
        let x: Vec<f32> = obs.iter().map(|&v| v as f32).collect();
        let mut input = Vec::new();
        concat_columns(&self.norm.normalize(&x), n, actions, m, rows, &mut input);
        let mut tape = Tape::default();
        let q = self.critics[0].forward(&input, rows, &mut tape, 1).to_vec();
        let mut dx = Vec::new();
        self.critics[0].backward(&mut tape, &vec![1.0; rows], None, Some(&mut dx), 1);
        let grad = dx.chunks(n + m).flat_map(|r| r[n..].to_vec()).collect();
        (q, grad)
    }

    /// The deterministic policy's action for one raw observation.
    pub fn act(&self, obs: &[f64]) -> Vec<f32> {
        let x: Vec<f32> = obs.iter().map(|&v| v as f32).collect();
        let s = self.norm.normalize(&x);
        self.actor.eval(&s, 1).iter().map(|v| v.tanh()).collect()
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
        if let Some(at) = self.rewarded_at {
            meta.insert("rewarded_at".into(), at.to_string());
        }
        meta.insert("rewarded".into(), self.rewarded.to_string());
        let (mean, m2) = self.norm.moments();
        crate::checkpoint::save_dense(
            path,
            &[
                ("actor", &self.actor),
                ("critic1", &self.critics[0]),
                ("critic2", &self.critics[1]),
                ("actor_target", &self.actor_target),
                ("critic1_target", &self.critics_target[0]),
                ("critic2_target", &self.critics_target[1]),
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
        let d = &Device::flex().autodiff();
        let dense = |name: &str, sizes: &[usize]| ckpt.mlp(name, sizes, d).map(|x| x.to_dense());
        let actor = dense("actor", &sizes(n, m))?;
        let q1 = dense("critic1", &sizes(n + m, 1))?;
        let q2 = dense("critic2", &sizes(n + m, 1))?;
        let actor_target = dense("actor_target", &sizes(n, m))?;
        let q1_target = dense("critic1_target", &sizes(n + m, 1))?;
        let q2_target = dense("critic2_target", &sizes(n + m, 1))?;
        let mean = ckpt.vector("norm.mean", &[n])?;
        let m2 = ckpt.vector("norm.m2", &[n])?;
        let count = ckpt.meta_number("norm_count")?;
        let updates = ckpt.meta_number("updates")?;
        // Absent in a checkpoint written before the reward was first noted.
        let rewarded_at = ckpt
            .meta_number_if_present("rewarded_at")?
            .map(|at| at as u64);
        // Absent in a checkpoint written before the count was kept.
        let rewarded = ckpt.meta_number_if_present("rewarded")?.unwrap_or(0.0) as u64;
        self.actor = actor;
        self.critics = [q1, q2];
        self.actor_target = actor_target;
        self.critics_target = [q1_target, q2_target];
        self.norm = RunningNorm::from_moments(count, &mean, &m2);
        self.updates = updates as u64;
        self.rewarded_at = rewarded_at;
        self.rewarded = rewarded;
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

    /// The target networks: actor, critic 1, critic 2.
    pub fn targets(&self) -> [&Dense; 3] {
        [
            &self.actor_target,
            &self.critics_target[0],
            &self.critics_target[1],
        ]
    }
}
