//! `advice probe`: a learner-side client that counts what it receives and can publish random
//! weights. It is how the tests (and a person at a robot) check a running control process.

use std::time::{Duration, Instant};

use advice_policy::ActorWeights;
use anyhow::Result;

use crate::ipc::{EpisodeMsg, LearnerClient, TransitionMsg};

/// Runs the probe for `seconds`; prints a JSON line each second and a final one.
pub fn run(
    run: &str,
    seconds: f64,
    publish: &[usize],
    publish_every: f64,
    stall_after: Option<f64>,
) -> Result<()> {
    let mut client = LearnerClient::attach(run)?;
    let start = Instant::now();
    let (mut transitions, mut episodes) = (Vec::<TransitionMsg>::new(), Vec::<EpisodeMsg>::new());
    let (mut last_time, mut last_seq, mut last_version, mut published) = (0.0, 0u64, 0u64, 0u64);
    let mut next_publish = 0.0;
    let mut next_report = 1.0;
    let report = |client: &LearnerClient,
                  last_time: f64,
                  last_seq: u64,
                  last_version: u64,
                  published: u64,
                  episodes: u64,
                  done: bool| {
        println!(
            "{{\"received\": {}, \"missed\": {}, \"episodes\": {episodes}, \"last_seq\": {last_seq}, \"last_time\": {last_time}, \"last_policy_version\": {last_version}, \"published\": {published}, \"final\": {done}}}",
            client.transition_seq.received, client.transition_seq.missed
        );
    };
    let mut episode_count = 0;
    loop {
        let t = start.elapsed().as_secs_f64();
        if t >= seconds {
            break;
        }
        if !publish.is_empty() && t >= next_publish {
            published += 1;
            client.publish_blob(&ActorWeights::random(publish, published, published).to_blob())?;
            next_publish += publish_every;
        }
        if stall_after.is_none_or(|s| t < s) {
            client.wait(Duration::from_millis(10))?;
            client.recv_transitions(&mut transitions)?;
            episode_count += client.recv_episodes(&mut episodes)?;
            if let Some(last) = transitions.last() {
                (last_time, last_seq, last_version) = (last.time, last.seq, last.policy_version);
            }
            transitions.clear();
            episodes.clear();
        } else {
            std::thread::sleep(Duration::from_millis(10));
        }
        if t >= next_report {
            report(
                &client,
                last_time,
                last_seq,
                last_version,
                published,
                episode_count as u64,
                false,
            );
            next_report += 1.0;
        }
    }
    client.recv_transitions(&mut transitions)?;
    if let Some(last) = transitions.last() {
        (last_time, last_seq, last_version) = (last.time, last.seq, last.policy_version);
    }
    report(
        &client,
        last_time,
        last_seq,
        last_version,
        published,
        episode_count as u64,
        true,
    );
    Ok(())
}
