//! Self-imitation (Oh et al., "Self-Imitation Learning", ICML 2018), for a deterministic actor:
//! the learner's own episodes that reached the task's goal, kept with each step's discounted
//! return, so that the actor can be pulled back to an action of its own that was better than
//! the critic now believes.
//!
//! [`OwnSuccesses`] folds each actor's stream of transitions into episodes. An episode in
//! which some reward reached the task's best (`reward_range[1]`: the goal) is kept whole, each
//! step with its return `R_t = r_t + gamma * R_{t+1}` to the episode's end; other episodes are
//! dropped. The actor's term ([`crate::td3::Td3`], `learn.td3.self_imitation`) is then
//! `(pi(s) - a)^2` over sampled kept steps where `R > Q1(s, a)`, SIL's advantage filter: once
//! the critic values the step as highly as it paid, the step stops pulling, so the term moves
//! the actor only towards its own rewarded actions the critic still undervalues and does not
//! hold it to them once it has found better.

use std::collections::BTreeMap;

use crate::Rng;

/// One actor's episode so far.
#[derive(Debug, Clone, Default)]
struct Open {
    obs: Vec<f32>,
    action: Vec<f32>,
    reward: Vec<f64>,
    reached: bool,
}

/// The steps of the learner's own episodes that reached the goal: a ring of fixed capacity
/// that overwrites the oldest step.
#[derive(Debug, Clone)]
pub struct OwnSuccesses {
    obs_dim: usize,
    act_dim: usize,
    capacity: usize,
    gamma: f64,
    goal: f64,
    open: BTreeMap<u32, Open>,
    obs: Vec<f32>,
    action: Vec<f32>,
    ret: Vec<f32>,
    next: usize,
    len: usize,
    episodes: u64,
}

/// Sampled steps: raw observations `[rows, obs_dim]`, actions `[rows, act_dim]`, returns.
#[derive(Debug, Clone, Default)]
pub struct Steps {
    /// Observations, row-major.
    pub obs: Vec<f32>,
    /// Actions, row-major.
    pub action: Vec<f32>,
    /// Each step's discounted return to its episode's end.
    pub ret: Vec<f32>,
}

impl OwnSuccesses {
    /// An empty store of at most `capacity` steps; an episode is kept if one of its rewards is
    /// at least `goal`, and its returns are discounted by `gamma`.
    pub fn new(obs_dim: usize, act_dim: usize, capacity: usize, gamma: f64, goal: f64) -> Self {
        Self {
            obs_dim,
            act_dim,
            capacity,
            gamma,
            goal,
            open: BTreeMap::new(),
            obs: Vec::new(),
            action: Vec::new(),
            ret: Vec::new(),
            next: 0,
            len: 0,
            episodes: 0,
        }
    }

    /// A transition of `actor`'s stream; `done` ends its episode, which is kept if it reached
    /// the goal.
    pub fn push(&mut self, actor: u32, obs: &[f64], action: &[f64], reward: f64, done: bool) {
        debug_assert_eq!(obs.len(), self.obs_dim);
        debug_assert_eq!(action.len(), self.act_dim);
        let open = self.open.entry(actor).or_default();
        open.obs.extend(obs.iter().map(|&v| v as f32));
        open.action.extend(action.iter().map(|&v| v as f32));
        open.reward.push(reward);
        open.reached |= reward >= self.goal;
        if done {
            let episode = std::mem::take(open);
            if episode.reached {
                self.keep(&episode);
            }
        }
    }

    fn keep(&mut self, e: &Open) {
        if self.capacity == 0 {
            return;
        }
        let (n, m) = (self.obs_dim, self.act_dim);
        let mut ret = vec![0.0f64; e.reward.len()];
        let mut g = 0.0;
        for (t, r) in e.reward.iter().enumerate().rev() {
            g = r + self.gamma * g;
            ret[t] = g;
        }
        for (t, &g) in ret.iter().enumerate() {
            let (o, a) = (&e.obs[t * n..(t + 1) * n], &e.action[t * m..(t + 1) * m]);
            if self.len < self.capacity {
                self.obs.extend_from_slice(o);
                self.action.extend_from_slice(a);
                self.ret.push(g as f32);
                self.len += 1;
            } else {
                let i = self.next;
                self.obs[i * n..(i + 1) * n].copy_from_slice(o);
                self.action[i * m..(i + 1) * m].copy_from_slice(a);
                self.ret[i] = g as f32;
            }
            self.next = (self.next + 1) % self.capacity;
        }
        self.episodes += 1;
    }

    /// Steps kept.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether no step is kept.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Episodes kept so far (also those whose steps have since been overwritten).
    pub fn episodes(&self) -> u64 {
        self.episodes
    }

    /// `rows` steps drawn uniformly with replacement; empty if none is kept.
    pub fn sample(&self, rows: usize, rng: &mut Rng) -> Steps {
        let (n, m) = (self.obs_dim, self.act_dim);
        let mut out = Steps::default();
        if self.len == 0 {
            return out;
        }
        for _ in 0..rows {
            let i = (rng.uniform() * self.len as f64) as usize % self.len;
            out.obs.extend_from_slice(&self.obs[i * n..(i + 1) * n]);
            out.action
                .extend_from_slice(&self.action[i * m..(i + 1) * m]);
            out.ret.push(self.ret[i]);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_episodes_that_reach_the_goal_are_kept_with_their_discounted_returns() {
        let mut s = OwnSuccesses::new(1, 1, 100, 0.5, 0.0);
        // Actor 0 misses, actor 1 reaches the goal on its last step; interleaved.
        for t in 0..3 {
            let last = t == 2;
            s.push(0, &[t as f64], &[0.1], -1.0, last);
            s.push(
                1,
                &[10.0 + t as f64],
                &[0.2],
                if last { 0.0 } else { -1.0 },
                last,
            );
        }
        assert_eq!((s.len(), s.episodes()), (3, 1));
        // R_2 = 0, R_1 = -1 + 0.5 * 0, R_0 = -1 + 0.5 * -1.
        assert_eq!(s.ret, vec![-1.5, -1.0, 0.0]);
        assert_eq!(s.obs, vec![10.0, 11.0, 12.0]);
        assert!(s.action.iter().all(|&a| a == 0.2));
    }

    #[test]
    fn the_ring_overwrites_the_oldest_steps() {
        let mut s = OwnSuccesses::new(1, 1, 4, 1.0, 0.0);
        for e in 0..2 {
            for t in 0..3 {
                s.push(0, &[(e * 10 + t) as f64], &[0.0], 0.0, t == 2);
            }
        }
        assert_eq!(s.len(), 4);
        assert_eq!(s.obs, vec![11.0, 12.0, 2.0, 10.0]);
        let mut rng = Rng::new(3);
        let drawn = s.sample(50, &mut rng);
        assert_eq!(drawn.obs.len(), 50);
        assert!(drawn.obs.iter().all(|o| s.obs.contains(o)));
        assert!(
            OwnSuccesses::new(1, 1, 4, 1.0, 0.0)
                .sample(5, &mut rng)
                .obs
                .is_empty()
        );
    }
}
