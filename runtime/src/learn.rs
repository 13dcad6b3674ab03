//! `advice learn`: the learner process. It subscribes to the transitions of `advice control`
//! (iceoryx2), fills a replay buffer, runs TD3 updates after every episode, and publishes the
//! actor as a weight blob (a new version after every episode, so a lockstep control process
//! can go on). Metrics go to stdout as JSON lines, namespaced (`losses/critic`, ...).

use std::path::Path;
use std::time::{Duration, Instant};

use advice_policy::Rng;
use advice_policy::replay::ReplayBuffer;
use advice_policy::td3::{Td3, Td3Config, UpdateStats};
use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};

use crate::config::Config;
use crate::ipc::{EpisodeMsg, LearnerClient, TransitionMsg};
use crate::task::Task;

/// The `[learn]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LearnConfig {
    /// TD3 hyperparameters.
    pub td3: Td3Config,
    /// Transitions in the buffer before updates start.
    pub warmup: usize,
    /// Updates after every episode (ref: 40 updates per 4 episodes).
    pub updates_per_episode: usize,
    /// Replay buffer capacity.
    pub replay_capacity: usize,
    /// Stop after this many episodes received (0: no limit).
    pub episodes: u64,
    /// Stop when no data arrived for this many seconds.
    pub idle_timeout: f64,
}

fn push(buffer: &mut ReplayBuffer, td3: &mut Td3, t: &TransitionMsg) {
    td3.norm.update(t.obs());
    buffer.push(t.obs(), t.action(), t.reward, t.next_obs(), t.done == 1);
}

/// Rebuilds the replay buffer from the transitions in the MCAP logs under `dir`.
fn load_logs(dir: &Path, buffer: &mut ReplayBuffer, td3: &mut Td3) -> Result<usize> {
    let mut n = 0;
    let mut files: Vec<_> = std::fs::read_dir(dir)
        .with_context(|| format!("reading {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
        .collect();
    files.sort();
    for file in files {
        let info = crate::log::read_log(&file, true)?;
        for (topic, _, v) in info
            .messages
            .iter()
            .filter(|(t, _, _)| t == "/control/transition")
        {
            let _ = topic;
            let f = |k: &str| -> Vec<f64> {
                v[k].as_array()
                    .map(|a| a.iter().filter_map(|x| x.as_f64()).collect())
                    .unwrap_or_default()
            };
            let (obs, action, next_obs) = (f("obs"), f("action"), f("next_obs"));
            let reward = v["reward"].as_f64().unwrap_or(f64::NAN);
            if obs
                .iter()
                .chain(&action)
                .chain(&next_obs)
                .all(|x| x.is_finite())
                && reward.is_finite()
            {
                td3.norm.update(&obs);
                buffer.push(
                    &obs,
                    &action,
                    reward,
                    &next_obs,
                    v["done"].as_bool().unwrap_or(false),
                );
                n += 1;
            }
        }
    }
    Ok(n)
}

/// Runs the learner for `config` until its episode count, an idle timeout or a signal.
pub fn run(config: &Config, from_logs: Option<&Path>) -> Result<()> {
    let l = &config.learn;
    let task = Task::new(config.task.clone());
    let (n, m) = (task.obs_dim(), task.act_dim());
    let mut td3 = Td3::new(l.td3.clone(), n, m);
    let mut buffer = ReplayBuffer::new(n, m, l.replay_capacity);
    if let Some(dir) = from_logs {
        let loaded = load_logs(dir, &mut buffer, &mut td3)?;
        println!("{{\"charts/replay_loaded\": {loaded}}}");
    }
    let mut client = LearnerClient::attach(&config.control.run)?;
    let mut rng = Rng::new(l.td3.seed.wrapping_add(17));
    let (mut transitions, mut episodes) = (Vec::new(), Vec::<EpisodeMsg>::new());
    let mut version = 0u64;
    let mut received = 0u64;
    let mut last_data = Instant::now();
    while !crate::control::terminate_requested() {
        client.wait(Duration::from_millis(50))?;
        transitions.clear();
        episodes.clear();
        if client.recv_transitions(&mut transitions)? + client.recv_episodes(&mut episodes)? > 0 {
            last_data = Instant::now();
        } else if last_data.elapsed().as_secs_f64() > l.idle_timeout {
            println!("{{\"stop\": \"no data for {} s\"}}", l.idle_timeout);
            break;
        }
        for t in &transitions {
            push(&mut buffer, &mut td3, t);
        }
        for e in &episodes {
            // Transitions of this episode may still be in flight: take them first.
            transitions.clear();
            client.recv_transitions(&mut transitions)?;
            for t in &transitions {
                push(&mut buffer, &mut td3, t);
            }
            received += 1;
            let start = Instant::now();
            let mut last = UpdateStats::default();
            let mut done = 0;
            if buffer.len() >= l.warmup.max(1) {
                for _ in 0..l.updates_per_episode {
                    let batch = buffer.sample(l.td3.batch_size, &mut rng);
                    last = td3.update(&batch, None, None);
                    done += 1;
                }
            }
            version += 1;
            client.publish_blob(&td3.actor_blob(version))?;
            let secs = start.elapsed().as_secs_f64();
            println!(
                "{{\"episode\": {}, \"charts/return\": {}, \"charts/success\": {}, \"losses/critic\": {}, \"losses/actor\": {}, \"charts/q_mean\": {}, \"charts/updates\": {}, \"charts/updates_per_s\": {:.1}, \"charts/replay\": {}, \"charts/policy_version\": {version}, \"charts/transitions_missed\": {}}}",
                e.episode,
                e.ret,
                e.success,
                last.critic_loss,
                last.actor_loss.unwrap_or(f32::NAN),
                last.q_mean,
                td3.updates,
                done as f64 / secs.max(1e-9),
                buffer.len(),
                client.transition_seq.missed
            );
        }
        if l.episodes > 0 && received >= l.episodes {
            break;
        }
    }
    Ok(())
}
