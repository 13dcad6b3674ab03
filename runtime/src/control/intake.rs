//! Policy intake: weight blobs from the learner are read and validated on a thread of their
//! own; the loop only receives actors that are ready to act, and hands the ones it replaced
//! back to be dropped off the control path.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

use advice_policy::{Actor, Policy, RandomPolicy};
use crossbeam_channel::{Receiver, Sender};

use super::summary::ControlError;
use crate::ipc::PolicyInbox;
use crate::log::{LogRecord, LogSender};
use crate::tasks::Expert;

/// The policy acting now: an enum at the edge, no `dyn` on the control path.
pub(super) enum ActivePolicy {
    Hold,
    Random(RandomPolicy),
    Expert(Box<Expert>),
    Actor(Box<Actor>),
}

impl ActivePolicy {
    pub(super) fn act(&mut self, obs: &[f64], action: &mut [f64]) {
        match self {
            Self::Hold => action.fill(0.0),
            Self::Random(p) => p.act(obs, action),
            Self::Expert(p) => p.act(obs, action),
            Self::Actor(p) => p.act(obs, action),
        }
    }
}

/// Validates blobs off the control path; the loop only receives ready actors.
pub(super) fn spawn_policy_intake(
    run: String,
    obs_dim: usize,
    act_dim: usize,
    log: LogSender,
    stop: Arc<AtomicBool>,
    driver_time: Arc<AtomicU64>,
) -> Result<(Receiver<Box<Actor>>, Sender<ActivePolicy>), ControlError> {
    let inbox = PolicyInbox::create(&run)?;
    drop(inbox); // the service exists now; the thread opens its own ports
    let (ready_tx, ready_rx) = crossbeam_channel::bounded::<Box<Actor>>(4);
    let (dispose_tx, dispose_rx) = crossbeam_channel::bounded::<ActivePolicy>(16);
    std::thread::Builder::new()
        .name("advice-policy-intake".into())
        .spawn(move || {
            crate::rt::helper_thread();
            let Ok(inbox) = PolicyInbox::create(&run) else {
                return;
            };
            let mut newest = 0u64;
            while !stop.load(Ordering::Relaxed) {
                while dispose_rx.try_recv().is_ok() {}
                match inbox.latest() {
                    Ok(Some(blob)) => {
                        let result = Actor::from_blob(&blob)
                            .and_then(|a| a.check_dims(obs_dim, act_dim).map(|_| a));
                        let (version, accepted, reason) = match result {
                            Ok(actor) if actor.version() > newest => {
                                newest = actor.version();
                                let v = actor.version();
                                let _ = ready_tx.try_send(Box::new(actor));
                                (v, true, String::new())
                            }
                            Ok(actor) => (
                                actor.version(),
                                false,
                                format!("version {} is not newer than {newest}", actor.version()),
                            ),
                            Err(e) => (0, false, e.to_string()),
                        };
                        if !accepted {
                            tracing::warn!(
                                "refused weights: {reason}; the current policy keeps acting"
                            );
                        }
                        let time = f64::from_bits(driver_time.load(Ordering::Relaxed));
                        log.send(LogRecord::Policy {
                            time,
                            version,
                            accepted,
                            reason,
                        });
                    }
                    Ok(None) => std::thread::sleep(Duration::from_millis(1)),
                    Err(e) => {
                        tracing::warn!("policy intake: {e}");
                        std::thread::sleep(Duration::from_millis(100));
                    }
                }
            }
        })
        .expect("spawn policy intake");
    Ok((ready_rx, dispose_tx))
}
