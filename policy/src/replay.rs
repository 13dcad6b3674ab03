//! The replay buffer: fixed capacity, overwrites the oldest, uniform sampling.

use crate::Rng;

/// Transitions in flat row-major arrays.
#[derive(Debug, Clone)]
pub struct ReplayBuffer {
    obs_dim: usize,
    act_dim: usize,
    capacity: usize,
    len: usize,
    next: usize,
    obs: Vec<f32>,
    action: Vec<f32>,
    reward: Vec<f32>,
    next_obs: Vec<f32>,
    done: Vec<f32>,
}

/// A sampled batch, row-major.
#[derive(Debug, Clone, Default)]
pub struct Batch {
    /// Rows.
    pub size: usize,
    /// Observations `[size, obs_dim]`.
    pub obs: Vec<f32>,
    /// Actions `[size, act_dim]`.
    pub action: Vec<f32>,
    /// Rewards `[size]`.
    pub reward: Vec<f32>,
    /// Next observations.
    pub next_obs: Vec<f32>,
    /// 1 for the last step of an episode.
    pub done: Vec<f32>,
}

impl ReplayBuffer {
    /// An empty buffer of `capacity` transitions.
    pub fn new(obs_dim: usize, act_dim: usize, capacity: usize) -> Self {
        Self {
            obs_dim,
            act_dim,
            capacity,
            len: 0,
            next: 0,
            obs: vec![0.0; capacity * obs_dim],
            action: vec![0.0; capacity * act_dim],
            reward: vec![0.0; capacity],
            next_obs: vec![0.0; capacity * obs_dim],
            done: vec![0.0; capacity],
        }
        .prefaulted()
    }

    /// Touches every page of the buffer now, so its memory is resident from the start (a run
    /// whose buffer cannot fit fails at once, not hours in, and the resident size stays flat).
    fn prefaulted(mut self) -> Self {
        for v in [
            &mut self.obs,
            &mut self.action,
            &mut self.reward,
            &mut self.next_obs,
            &mut self.done,
        ] {
            for x in v.iter_mut().step_by(512) {
                // SAFETY: a write of a valid value through a valid &mut; volatile so the
                // (already zero) store is not elided.
                unsafe { std::ptr::write_volatile(x, 0.0) };
            }
        }
        self
    }

    /// Transitions held.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether it is empty.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Adds one transition (the oldest is overwritten when full).
    pub fn push(&mut self, obs: &[f64], action: &[f64], reward: f64, next_obs: &[f64], done: bool) {
        let (i, n, m) = (self.next, self.obs_dim, self.act_dim);
        for k in 0..n {
            self.obs[i * n + k] = obs[k] as f32;
            self.next_obs[i * n + k] = next_obs[k] as f32;
        }
        for k in 0..m {
            self.action[i * m + k] = action[k] as f32;
        }
        self.reward[i] = reward as f32;
        self.done[i] = if done { 1.0 } else { 0.0 };
        self.next = (self.next + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
    }

    /// `size` transitions drawn uniformly with replacement.
    pub fn sample(&self, size: usize, rng: &mut Rng) -> Batch {
        let (n, m) = (self.obs_dim, self.act_dim);
        let mut b = Batch {
            size,
            ..Default::default()
        };
        for _ in 0..size {
            let i = (rng.uniform() * self.len as f64) as usize % self.len.max(1);
            b.obs.extend_from_slice(&self.obs[i * n..(i + 1) * n]);
            b.action.extend_from_slice(&self.action[i * m..(i + 1) * m]);
            b.reward.push(self.reward[i]);
            b.next_obs
                .extend_from_slice(&self.next_obs[i * n..(i + 1) * n]);
            b.done.push(self.done[i]);
        }
        b
    }
}
