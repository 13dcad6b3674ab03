//! The replay buffer: fixed capacity, overwrites the oldest, uniform sampling; and [`NStep`],
//! which folds a stream of transitions into n-step ones before they enter it.

use std::collections::VecDeque;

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
    steps: Vec<f32>,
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
    /// Environment steps each row spans (1, or up to `n` for [`NStep`] rows): `reward` is
    /// the discounted sum of that many rewards and `next_obs` the state after the last. Empty
    /// reads as 1 everywhere.
    pub steps: Vec<f32>,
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
            steps: vec![0.0; capacity],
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
            &mut self.steps,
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
        self.push_steps(obs, action, reward, next_obs, done, 1);
    }

    /// Adds a transition that spans `steps` environment steps: `reward` is their discounted
    /// sum, `next_obs` the state after the last of them, `done` whether that one ended the
    /// episode.
    pub fn push_steps(
        &mut self,
        obs: &[f64],
        action: &[f64],
        reward: f64,
        next_obs: &[f64],
        done: bool,
        steps: usize,
    ) {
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
        self.steps[i] = steps as f32;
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
            b.steps.push(self.steps[i]);
        }
        b
    }
}

/// One transition of a stream, held until it is folded.
#[derive(Debug, Clone)]
struct Step {
    obs: Vec<f64>,
    action: Vec<f64>,
    reward: f64,
    next_obs: Vec<f64>,
    done: bool,
}

/// Folds one actor's stream of transitions into n-step transitions: the row for step `t`
/// holds `s_t`, `a_t`, `sum_{i<k} gamma^i r_{t+i}`, `s_{t+k}` and `k`, with `k = n` or fewer
/// where the episode ended (or the stream broke off) before `n` more steps. A transition
/// whose state is not the previous one's next state (a gap in the stream, a new episode
/// without a `done` before it) ends the window there, so no row spans two episodes.
/// `n = 1` passes every transition through unchanged.
#[derive(Debug, Clone)]
pub struct NStep {
    n: usize,
    gamma: f64,
    window: VecDeque<Step>,
}

impl NStep {
    /// A fold of `n` steps (1: none) with discount `gamma`.
    pub fn new(n: usize, gamma: f64) -> Self {
        Self {
            n: n.max(1),
            gamma,
            window: VecDeque::new(),
        }
    }

    /// Takes the stream's next transition and writes every row it completes into `buffer`.
    pub fn push(
        &mut self,
        obs: &[f64],
        action: &[f64],
        reward: f64,
        next_obs: &[f64],
        done: bool,
        buffer: &mut ReplayBuffer,
    ) {
        if self.n == 1 {
            buffer.push(obs, action, reward, next_obs, done);
            return;
        }
        if self.window.back().is_some_and(|last| last.next_obs != obs) {
            self.flush(buffer);
        }
        self.window.push_back(Step {
            obs: obs.to_vec(),
            action: action.to_vec(),
            reward,
            next_obs: next_obs.to_vec(),
            done,
        });
        if done {
            self.flush(buffer);
        } else if self.window.len() == self.n {
            self.emit_oldest(buffer);
        }
    }

    /// Writes the rows of every transition still held (each spanning what follows it).
    pub fn flush(&mut self, buffer: &mut ReplayBuffer) {
        while !self.window.is_empty() {
            self.emit_oldest(buffer);
        }
    }

    /// Transitions held, waiting for the steps that follow them.
    pub fn pending(&self) -> usize {
        self.window.len()
    }

    /// Writes the row of the oldest transition held, spanning the window, and drops it.
    fn emit_oldest(&mut self, buffer: &mut ReplayBuffer) {
        let (Some(first), Some(last)) = (self.window.front(), self.window.back()) else {
            return;
        };
        let mut ret = 0.0;
        for s in self.window.iter().rev() {
            ret = s.reward + self.gamma * ret;
        }
        buffer.push_steps(
            &first.obs,
            &first.action,
            ret,
            &last.next_obs,
            last.done,
            self.window.len(),
        );
        self.window.pop_front();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A stream of one-dimensional states 0, 1, 2, ... with reward -state.
    fn stream(
        fold: &mut NStep,
        buffer: &mut ReplayBuffer,
        from: usize,
        to: usize,
        done_at_end: bool,
    ) {
        for t in from..to {
            let done = done_at_end && t + 1 == to;
            fold.push(
                &[t as f64],
                &[0.5],
                -(t as f64),
                &[(t + 1) as f64],
                done,
                buffer,
            );
        }
    }

    fn rows(buffer: &ReplayBuffer) -> Vec<(f32, f32, f32, f32, f32)> {
        (0..buffer.len())
            .map(|i| {
                (
                    buffer.obs[i],
                    buffer.reward[i],
                    buffer.next_obs[i],
                    buffer.done[i],
                    buffer.steps[i],
                )
            })
            .collect()
    }

    #[test]
    fn n_step_rows_sum_discounted_rewards_and_stop_at_the_episode_end() {
        let gamma = 0.5;
        let mut buffer = ReplayBuffer::new(1, 1, 100);
        let mut fold = NStep::new(3, gamma);
        stream(&mut fold, &mut buffer, 0, 5, true);
        assert_eq!(fold.pending(), 0, "an episode's end writes what it held");
        let got = rows(&buffer);
        // Step t: -(t + 0.5 (t + 1) + 0.25 (t + 2)) for the full windows, then shorter ones.
        assert_eq!(
            got,
            vec![
                (0.0, -(0.5 + 0.5), 3.0, 0.0, 3.0),
                (1.0, -(1.0 + 1.0 + 0.75), 4.0, 0.0, 3.0),
                (2.0, -(2.0 + 1.5 + 1.0), 5.0, 1.0, 3.0),
                (3.0, -(3.0 + 2.0), 5.0, 1.0, 2.0),
                (4.0, -4.0, 5.0, 1.0, 1.0),
            ]
        );
    }

    #[test]
    fn a_gap_in_the_stream_ends_the_window_without_joining_the_two_sides() {
        let mut buffer = ReplayBuffer::new(1, 1, 100);
        let mut fold = NStep::new(3, 1.0);
        stream(&mut fold, &mut buffer, 0, 2, false);
        // States 2..4 went missing: the next transition starts at 4.
        stream(&mut fold, &mut buffer, 4, 6, true);
        let got = rows(&buffer);
        assert_eq!(
            got,
            vec![
                (0.0, -1.0, 2.0, 0.0, 2.0),
                (1.0, -1.0, 2.0, 0.0, 1.0),
                (4.0, -9.0, 6.0, 1.0, 2.0),
                (5.0, -5.0, 6.0, 1.0, 1.0),
            ]
        );
    }

    #[test]
    fn one_step_passes_transitions_through() {
        let mut buffer = ReplayBuffer::new(1, 1, 100);
        let mut fold = NStep::new(1, 0.9);
        stream(&mut fold, &mut buffer, 0, 3, true);
        assert_eq!(
            rows(&buffer),
            vec![
                (0.0, 0.0, 1.0, 0.0, 1.0),
                (1.0, -1.0, 2.0, 0.0, 1.0),
                (2.0, -2.0, 3.0, 1.0, 1.0)
            ]
        );
    }
}
