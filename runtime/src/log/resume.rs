//! Where an interrupted run stands, read from its control log alone: the training episodes
//! that finished (their records are in the log), the evaluations that finished, the states of
//! the loop's noise streams after them, and the transitions of the finished episodes in the
//! order they ran. A control process that died mid-episode left that episode's first
//! transitions in its file without a record: they belong to no finished episode and are left
//! out, and the resumed process runs the episode again.

use std::path::Path;

use super::channel::LogError;
use super::reader::{log_segments, read_log_with};
use crate::tasks::EvalResult;

/// A finished evaluation and the evaluation noise stream's state after its last episode.
#[derive(Debug, Clone)]
pub struct LoggedEval {
    /// The result.
    pub result: EvalResult,
    /// The evaluation noise stream after it.
    pub eval_noise: [u64; 4],
}

/// Where a run stands.
#[derive(Debug, Clone, Default)]
pub struct ResumePoint {
    /// Training episodes finished (0, 1, ... without a gap).
    pub trained: u64,
    /// Successful ones among them.
    pub successes: u64,
    /// Finished evaluations after at most `trained` training episodes, in order.
    pub evaluations: Vec<LoggedEval>,
    /// Noise streams (training, evaluation) after the last finished episode or evaluation.
    pub noise: Option<[[u64; 4]; 2]>,
    /// Processes that wrote the log so far.
    pub segments: usize,
    /// The newest policy version the control process took.
    pub newest_version: u64,
}

impl ResumePoint {
    /// Whether the evaluation after the last finished training episode has finished too.
    pub fn evaluated_at_end(&self) -> bool {
        self.evaluations
            .last()
            .is_some_and(|e| e.result.train_episodes == self.trained)
    }
}

/// A logged transition: obs, action, reward, next obs, done.
pub type LoggedTransition = (Vec<f64>, Vec<f64>, f64, Vec<f64>, bool);

/// A finished training episode's transitions, as logged.
#[derive(Debug, Clone, Default)]
pub struct LoggedEpisode {
    /// Index of the episode.
    pub episode: u64,
    /// Its return and success (the record).
    pub ret: f64,
    /// Whether it succeeded.
    pub success: bool,
    /// Transitions: obs, action, reward, next obs, done.
    pub transitions: Vec<LoggedTransition>,
}

/// The noise streams of an episode record: eight words (training, then evaluation), or in a
/// log from before the protobuf encoding two arrays of four.
fn noise_of(v: &serde_json::Value) -> Option<[[u64; 4]; 2]> {
    let words: Vec<u64> = v["noise"]
        .as_array()?
        .iter()
        .flat_map(|x| match x.as_array() {
            Some(a) => a.iter().map(|w| w.as_u64()).collect(),
            None => vec![x.as_u64()],
        })
        .collect::<Option<_>>()?;
    let words: [u64; 8] = words.try_into().ok()?;
    Some([
        std::array::from_fn(|i| words[i]),
        std::array::from_fn(|i| words[4 + i]),
    ])
}

fn numbers(v: &serde_json::Value, k: &str) -> Vec<f64> {
    v[k].as_array()
        .map(|a| a.iter().map(|x| x.as_f64().unwrap_or(f64::NAN)).collect())
        .unwrap_or_default()
}

/// Reads the run's state from the control log in `dir` (every process's files); with
/// `transitions`, also every finished training episode's transitions.
pub fn read_resume(
    dir: &Path,
    transitions: bool,
) -> Result<(ResumePoint, Vec<LoggedEpisode>), LogError> {
    let segments = log_segments(dir)?;
    let mut point = ResumePoint {
        segments: segments.len(),
        ..ResumePoint::default()
    };
    let mut episodes: Vec<LoggedEpisode> = Vec::new();
    let mut train_noise: Option<[[u64; 4]; 2]> = None;
    for files in &segments {
        // This process's transitions of the episode running, until its record comes.
        let mut pending: Vec<(u64, LoggedTransition)> = Vec::new();
        let mut eval_noise: Option<[u64; 4]> = None;
        for file in files {
            let info = read_log_with(file, |t| {
                matches!(
                    t,
                    "/control/episode"
                        | "/control/eval_episode"
                        | "/control/eval"
                        | "/control/policy"
                ) || (transitions && t == "/control/transition")
            })?;
            for (topic, _, v) in info.messages {
                match topic.as_str() {
                    "/control/transition" => {
                        let e = v["episode"].as_u64().unwrap_or(u64::MAX);
                        pending.push((
                            e,
                            (
                                numbers(&v, "obs"),
                                numbers(&v, "action"),
                                v["reward"].as_f64().unwrap_or(f64::NAN),
                                numbers(&v, "next_obs"),
                                v["done"].as_bool().unwrap_or(false),
                            ),
                        ));
                    }
                    "/control/episode" => {
                        let e = v["episode"].as_u64().unwrap_or(u64::MAX);
                        let mine: Vec<_> = pending
                            .drain(..)
                            .filter(|(k, _)| *k == e)
                            .map(|(_, t)| t)
                            .collect();
                        if e != point.trained {
                            // Another process finished this one already (or a gap): not ours.
                            continue;
                        }
                        let success = v["success"].as_bool().unwrap_or(false);
                        point.trained += 1;
                        point.successes += u64::from(success);
                        train_noise = noise_of(&v);
                        point.noise = train_noise;
                        episodes.push(LoggedEpisode {
                            episode: e,
                            ret: v["return"].as_f64().unwrap_or(f64::NAN),
                            success,
                            transitions: mine,
                        });
                    }
                    "/control/eval_episode" => {
                        eval_noise = noise_of(&v).map(|n| n[1]);
                    }
                    "/control/eval" => {
                        let Ok(result) = serde_json::from_value::<EvalResult>(v) else {
                            continue;
                        };
                        let done = point
                            .evaluations
                            .iter()
                            .any(|e| e.result.train_episodes == result.train_episodes);
                        if done || result.train_episodes != point.trained {
                            continue;
                        }
                        let after = eval_noise.or(train_noise.map(|n| n[1])).unwrap_or_default();
                        point.evaluations.push(LoggedEval {
                            result,
                            eval_noise: after,
                        });
                        if let Some(n) = point.noise.as_mut() {
                            n[1] = after;
                        }
                    }
                    "/control/policy" if v["accepted"] == true => {
                        point.newest_version =
                            point.newest_version.max(v["version"].as_u64().unwrap_or(0));
                    }
                    _ => {}
                }
            }
        }
    }
    Ok((point, episodes))
}
