//! Shared-memory services between `advice control` and a learner (iceoryx2, zero-copy).
//!
//! Under `advice/<run>/`:
//! | service | pattern | payload | rate |
//! |---|---|---|---|
//! | `state` | publish-subscribe | [`StateMsg`] | every tick |
//! | `transitions` | publish-subscribe | [`TransitionMsg`] | every policy step |
//! | `episodes` | publish-subscribe | [`EpisodeMsg`] | every episode |
//! | `policy` | publish-subscribe | `[u8]` (a weight blob, see `advice_policy::actor`) | when the learner publishes |
//! | `wake` | event | - | after each transition and episode, so a learner blocks instead of polling |
//!
//! Every message carries a sequence number per stream and the id of the control process that
//! sent it (`control.actor_id`: several control processes may feed one learner); a subscriber
//! that falls behind loses the oldest samples (the publisher never blocks), and [`SeqTracker`]
//! counts what it missed, per actor. Two live control processes of one run cannot share an
//! actor id: the second is refused ([`ControlLink::create`]).
//! The payload types are `#[repr(C)]` with explicit type names, defined here once for both
//! processes.

use std::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;

use advice_drivers::RobotState;

/// Largest observation a transition carries.
pub const MAX_OBS: usize = 32;
/// Largest action a transition carries.
pub const MAX_ACT: usize = 8;
/// Samples a transition subscriber buffers before the oldest are overwritten.
pub const TRANSITION_BUFFER: usize = 4096;
/// Control processes (actors) one run's services take.
pub const MAX_ACTORS: usize = 8;
/// Largest weight blob (bytes) the policy service carries.
pub const MAX_BLOB: usize = 8 << 20;

/// Why a service or port could not be set up, or a message not sent.
#[derive(Debug, thiserror::Error)]
#[error("iceoryx2: {what}: {message}")]
pub struct IpcError {
    /// What was being done.
    pub what: String,
    /// iceoryx2's error.
    pub message: String,
}

fn err<E: std::fmt::Debug>(what: impl Into<String>) -> impl FnOnce(E) -> IpcError {
    let what = what.into();
    move |e| IpcError {
        what,
        message: format!("{e:?}"),
    }
}

/// One robot state sample.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("advice.StateMsg")]
pub struct StateMsg {
    /// Sequence number on this stream (from 1).
    pub seq: u64,
    /// The control process that sent it (`control.actor_id`).
    pub actor: u32,
    /// Control tick.
    pub tick: u64,
    /// Driver time (s).
    pub time: f64,
    /// Joint positions.
    pub q: [f64; 7],
    /// Joint velocities.
    pub dq: [f64; 7],
    /// Joint torques (estimated in sim).
    pub tau: [f64; 7],
    /// TCP position.
    pub ee_position: [f64; 3],
    /// TCP orientation (x, y, z, w).
    pub ee_orientation: [f64; 4],
    /// TCP twist.
    pub ee_velocity: [f64; 6],
    /// Gripper width.
    pub gripper_width: f64,
}

impl StateMsg {
    /// The message of `state` at `tick`.
    pub fn new(seq: u64, tick: u64, s: &RobotState) -> Self {
        Self {
            seq,
            actor: 0,
            tick,
            time: s.time,
            q: s.q,
            dq: s.dq,
            tau: s.tau,
            ee_position: s.ee_position,
            ee_orientation: s.ee_orientation,
            ee_velocity: s.ee_velocity,
            gripper_width: s.gripper_width,
        }
    }
}

/// One transition `(obs, action, reward, next_obs, done)`.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("advice.TransitionMsg")]
pub struct TransitionMsg {
    /// Sequence number on this stream (from 1), per actor.
    pub seq: u64,
    /// The control process that sent it (`control.actor_id`).
    pub actor: u32,
    /// Episode index.
    pub episode: u64,
    /// Version of the policy that chose the action (0: the initial random or scripted one).
    pub policy_version: u64,
    /// Driver time (s) when the step ended.
    pub time: f64,
    /// Step within the episode.
    pub step: u32,
    /// Used length of `obs` and `next_obs`.
    pub obs_dim: u32,
    /// Used length of `action`.
    pub act_dim: u32,
    /// 1 on the last step of the episode.
    pub done: u8,
    /// 1 if the success test held after the step.
    pub success: u8,
    /// Reward after the step.
    pub reward: f64,
    /// Observation.
    pub obs: [f64; MAX_OBS],
    /// Action in [-1, 1].
    pub action: [f64; MAX_ACT],
    /// Next observation.
    pub next_obs: [f64; MAX_OBS],
}

impl Default for TransitionMsg {
    fn default() -> Self {
        Self {
            seq: 0,
            actor: 0,
            episode: 0,
            policy_version: 0,
            time: 0.0,
            step: 0,
            obs_dim: 0,
            act_dim: 0,
            done: 0,
            success: 0,
            reward: 0.0,
            obs: [0.0; MAX_OBS],
            action: [0.0; MAX_ACT],
            next_obs: [0.0; MAX_OBS],
        }
    }
}

impl TransitionMsg {
    /// The used part of `obs`.
    pub fn obs(&self) -> &[f64] {
        &self.obs[..self.obs_dim as usize]
    }
    /// The used part of `action`.
    pub fn action(&self) -> &[f64] {
        &self.action[..self.act_dim as usize]
    }
    /// The used part of `next_obs`.
    pub fn next_obs(&self) -> &[f64] {
        &self.next_obs[..self.obs_dim as usize]
    }
}

/// One finished episode.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("advice.EpisodeMsg")]
pub struct EpisodeMsg {
    /// Sequence number on this stream (from 1), per actor.
    pub seq: u64,
    /// The control process that sent it (`control.actor_id`).
    pub actor: u32,
    /// Episode index.
    pub episode: u64,
    /// Policy version that ran it.
    pub policy_version: u64,
    /// Sum of rewards.
    pub ret: f64,
    /// Steps.
    pub length: u32,
    /// First successful step, or -1.
    pub first_success: i32,
    /// 1 if successful at the end.
    pub success: u8,
}

/// The service name `advice/<run>/<leaf>`.
pub fn service_name(run: &str, leaf: &str) -> Result<ServiceName, IpcError> {
    let name = format!("advice/{run}/{leaf}");
    ServiceName::new(&name).map_err(err(format!("service name {name}")))
}

/// A node that leaves SIGINT/SIGTERM to the process.
pub fn node(name: &str) -> Result<Node<ipc::Service>, IpcError> {
    set_log_level(LogLevel::Error);
    let node_name = NodeName::new(name).map_err(err(format!("node name {name}")))?;
    NodeBuilder::new()
        .name(&node_name)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(err("creating node"))
}

fn open_pubsub<T: std::fmt::Debug + ZeroCopySend>(
    node: &Node<ipc::Service>,
    run: &str,
    leaf: &str,
) -> Result<
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>,
    IpcError,
> {
    node.service_builder(&service_name(run, leaf)?)
        .publish_subscribe::<T>()
        .subscriber_max_buffer_size(TRANSITION_BUFFER)
        .max_subscribers(8)
        .max_publishers(MAX_ACTORS)
        .history_size(0)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(err(format!("opening service advice/{run}/{leaf}")))
}

fn open_blobs(
    node: &Node<ipc::Service>,
    run: &str,
) -> Result<
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, [u8], ()>,
    IpcError,
> {
    node.service_builder(&service_name(run, "policy")?)
        .publish_subscribe::<[u8]>()
        .subscriber_max_buffer_size(2)
        .max_subscribers(MAX_ACTORS + 4)
        .max_publishers(4)
        .history_size(1)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(err(format!("opening service advice/{run}/policy")))
}

fn open_wake(
    node: &Node<ipc::Service>,
    run: &str,
) -> Result<iceoryx2::service::port_factory::event::PortFactory<ipc::Service>, IpcError> {
    node.service_builder(&service_name(run, "wake")?)
        .event()
        .max_listeners(8)
        .max_notifiers(MAX_ACTORS)
        .open_or_create()
        .map_err(err(format!("opening event advice/{run}/wake")))
}

/// Counts messages missed on a stream from the gaps in its sequence numbers.
#[derive(Debug, Clone, Copy, Default)]
pub struct SeqTracker {
    last: u64,
    /// Messages received.
    pub received: u64,
    /// Messages missed (sequence gaps).
    pub missed: u64,
}

impl SeqTracker {
    /// Takes note of message `seq`; returns how many were missed just before it.
    pub fn see(&mut self, seq: u64) -> u64 {
        let gap = if self.last == 0 || seq <= self.last {
            0
        } else {
            seq - self.last - 1
        };
        self.received += 1;
        self.missed += gap;
        self.last = seq;
        gap
    }

    /// Adds one message received after `gap` missed ones (for totals over several streams).
    pub fn add(&mut self, gap: u64) {
        self.received += 1;
        self.missed += gap;
    }
}

/// Live iceoryx2 nodes named `name` (of any process).
fn live_nodes_named(name: &str) -> Result<usize, IpcError> {
    use iceoryx2::node::NodeView;
    let mut count = 0;
    Node::<ipc::Service>::list(Config::global_config(), |state| {
        if let NodeState::Alive(view) = &state
            && view
                .details()
                .as_ref()
                .is_some_and(|d| d.name().as_str() == name)
        {
            count += 1;
        }
        CallbackProgression::Continue
    })
    .map_err(err("listing the nodes"))?;
    Ok(count)
}

/// The control process's side: publishes state, transitions and episodes; wakes learners.
pub struct ControlLink {
    _node: Node<ipc::Service>,
    actor: u32,
    state: Publisher<ipc::Service, StateMsg, ()>,
    transitions: Publisher<ipc::Service, TransitionMsg, ()>,
    episodes: Publisher<ipc::Service, EpisodeMsg, ()>,
    wake: Notifier<ipc::Service>,
    seq: [u64; 3],
    /// Send failures (never blocking; counted).
    pub send_errors: u64,
}

impl ControlLink {
    /// Creates (or joins) the services of run `run` as actor `actor`. Refused if another live
    /// control process of the run is that actor.
    pub fn create(run: &str, actor: u32) -> Result<Self, IpcError> {
        if actor as usize >= MAX_ACTORS {
            return Err(IpcError {
                what: "control.actor_id".into(),
                message: format!(
                    "{actor} is out of range: a run takes actors 0-{}",
                    MAX_ACTORS - 1
                ),
            });
        }
        let name = format!("advice-control-{run}-{actor}");
        // Our node first, then the count: of two started at the same moment both see two and
        // both stop (nothing runs twice); one started later sees the running one and stops.
        let node = node(&name)?;
        if live_nodes_named(&name)? > 1 {
            return Err(IpcError {
                what: "control.actor_id".into(),
                message: format!(
                    "actor {actor} of run `{run}` is already running in another process: give each control process of a run its own control.actor_id"
                ),
            });
        }
        let state = open_pubsub::<StateMsg>(&node, run, "state")?
            .publisher_builder()
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
            .map_err(err("state publisher"))?;
        let transitions = open_pubsub::<TransitionMsg>(&node, run, "transitions")?
            .publisher_builder()
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
            .map_err(err("transition publisher"))?;
        let episodes = open_pubsub::<EpisodeMsg>(&node, run, "episodes")?
            .publisher_builder()
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
            .map_err(err("episode publisher"))?;
        let wake = open_wake(&node, run)?
            .notifier_builder()
            .create()
            .map_err(err("wake notifier"))?;
        // Make sure the policy service exists so a learner can publish before we subscribe.
        open_blobs(&node, run)?;
        Ok(Self {
            _node: node,
            actor,
            state,
            transitions,
            episodes,
            wake,
            seq: [0; 3],
            send_errors: 0,
        })
    }

    fn next(&mut self, stream: usize) -> u64 {
        self.seq[stream] += 1;
        self.seq[stream]
    }

    /// Publishes one state sample. Real-time: in place, no allocation, never blocks.
    pub fn publish_state(&mut self, tick: u64, state: &RobotState) {
        let mut msg = StateMsg::new(self.next(0), tick, state);
        msg.actor = self.actor;
        let sent = self
            .state
            .loan_uninit()
            .map(|s| s.write_payload(msg))
            .map_err(|_| ())
            .and_then(|s| s.send().map_err(|_| ()));
        self.send_errors += u64::from(sent.is_err());
    }

    /// Publishes a transition (its `seq` is set here) and wakes the learners. Real-time.
    pub fn publish_transition(&mut self, fill: impl FnOnce(&mut TransitionMsg)) -> u64 {
        let seq = self.next(1);
        let sent = match self.transitions.loan_uninit() {
            Ok(mut sample) => {
                // Written in place: the payload is ~600 bytes.
                let payload = sample.payload_mut().write(TransitionMsg::default());
                fill(payload);
                payload.seq = seq;
                payload.actor = self.actor;
                // SAFETY: the payload was fully initialised by `write` above.
                unsafe { sample.assume_init() }.send().is_ok()
            }
            Err(_) => false,
        };
        self.send_errors += u64::from(!sent);
        let _ = self.wake.notify();
        seq
    }

    /// Publishes an episode record and wakes the learners.
    pub fn publish_episode(&mut self, mut msg: EpisodeMsg) {
        msg.seq = self.next(2);
        msg.actor = self.actor;
        let sent = self
            .episodes
            .loan_uninit()
            .map(|s| s.write_payload(msg))
            .map_err(|_| ())
            .and_then(|s| s.send().map_err(|_| ()));
        self.send_errors += u64::from(sent.is_err());
        let _ = self.wake.notify();
    }

    /// Transitions published so far.
    pub fn transitions_published(&self) -> u64 {
        self.seq[1]
    }
}

/// Receives weight blobs published on `advice/<run>/policy`.
pub struct PolicyInbox {
    _node: Node<ipc::Service>,
    subscriber: Subscriber<ipc::Service, [u8], ()>,
}

impl PolicyInbox {
    /// Subscribes to the policy service of `run`.
    pub fn create(run: &str) -> Result<Self, IpcError> {
        let node = node(&format!("advice-policy-inbox-{run}"))?;
        let subscriber = open_blobs(&node, run)?
            .subscriber_builder()
            .create()
            .map_err(err("policy subscriber"))?;
        Ok(Self {
            _node: node,
            subscriber,
        })
    }

    /// The newest blob received since the last call, if any (copied out).
    pub fn latest(&self) -> Result<Option<Vec<u8>>, IpcError> {
        let mut latest = None;
        while let Some(sample) = self
            .subscriber
            .receive()
            .map_err(err("receiving a weight blob"))?
        {
            latest = Some(sample.payload().to_vec());
        }
        Ok(latest)
    }
}

/// The learner's side: receives transitions and episodes, publishes weight blobs.
pub struct LearnerClient {
    node: Node<ipc::Service>,
    transitions: Subscriber<ipc::Service, TransitionMsg, ()>,
    episodes: Subscriber<ipc::Service, EpisodeMsg, ()>,
    policy: Publisher<ipc::Service, [u8], ()>,
    wake: Listener<ipc::Service>,
    /// Transition stream accounting, over all actors.
    pub transition_seq: SeqTracker,
    /// Episode stream accounting, over all actors.
    pub episode_seq: SeqTracker,
    /// Per actor id: its transition and episode streams.
    pub actors: std::collections::BTreeMap<u32, [SeqTracker; 2]>,
}

impl LearnerClient {
    /// Attaches to (or creates) the services of run `run`.
    pub fn attach(run: &str) -> Result<Self, IpcError> {
        Self::attach_as(run, &format!("advice-learner-{run}"))
    }

    /// [`attach`](Self::attach) with a node name of its own (the robot side of `advice bridge`
    /// stands in for the learner under another name).
    pub fn attach_as(run: &str, node_name: &str) -> Result<Self, IpcError> {
        let node = node(node_name)?;
        node.try_cleanup_dead_nodes();
        let transitions = open_pubsub::<TransitionMsg>(&node, run, "transitions")?
            .subscriber_builder()
            .buffer_size(TRANSITION_BUFFER)
            .create()
            .map_err(err("transition subscriber"))?;
        let episodes = open_pubsub::<EpisodeMsg>(&node, run, "episodes")?
            .subscriber_builder()
            .buffer_size(TRANSITION_BUFFER)
            .create()
            .map_err(err("episode subscriber"))?;
        let policy = open_blobs(&node, run)?
            .publisher_builder()
            .initial_max_slice_len(1 << 16)
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
            .map_err(err("policy publisher"))?;
        let wake = open_wake(&node, run)?
            .listener_builder()
            .create()
            .map_err(err("wake listener"))?;
        Ok(Self {
            node,
            transitions,
            episodes,
            policy,
            wake,
            transition_seq: SeqTracker::default(),
            episode_seq: SeqTracker::default(),
            actors: Default::default(),
        })
    }

    /// Blocks until the control process signals new data, `timeout` passes, or a signal
    /// arrives (the caller looks at `rt::terminate_requested`).
    pub fn wait(&self, timeout: Duration) -> Result<(), IpcError> {
        // A control process that attached since the last publication gets the newest actor
        // (the service's history) only when the publisher looks at its connections.
        use iceoryx2::port::update_connections::UpdateConnections;
        let _ = self.policy.update_connections();
        match self.wake.timed_wait(|_| {}, timeout) {
            Ok(_) | Err(iceoryx2::port::listener::ListenerWaitError::InterruptSignal) => Ok(()),
            Err(e) => Err(err("waiting for the control process")(e)),
        }
    }

    /// Appends every transition received since the last call to `out`; returns how many.
    pub fn recv_transitions(&mut self, out: &mut Vec<TransitionMsg>) -> Result<usize, IpcError> {
        let mut n = 0;
        while let Some(sample) = self
            .transitions
            .receive()
            .map_err(err("receiving transitions"))?
        {
            let gap = self.actors.entry(sample.actor).or_default()[0].see(sample.seq);
            self.transition_seq.add(gap);
            out.push(*sample.payload());
            n += 1;
        }
        Ok(n)
    }

    /// Appends every episode record received since the last call to `out`.
    pub fn recv_episodes(&mut self, out: &mut Vec<EpisodeMsg>) -> Result<usize, IpcError> {
        let mut n = 0;
        while let Some(sample) = self.episodes.receive().map_err(err("receiving episodes"))? {
            let gap = self.actors.entry(sample.actor).or_default()[1].see(sample.seq);
            self.episode_seq.add(gap);
            out.push(*sample.payload());
            n += 1;
        }
        Ok(n)
    }

    /// Publishes a weight blob (see `advice_policy::ActorWeights::to_blob`).
    pub fn publish_blob(&self, blob: &[u8]) -> Result<(), IpcError> {
        if blob.len() > MAX_BLOB {
            return Err(IpcError {
                what: "publishing weights".into(),
                message: format!("blob of {} bytes exceeds {MAX_BLOB}", blob.len()),
            });
        }
        let sample = self
            .policy
            .loan_slice_uninit(blob.len())
            .map_err(err("loaning a weight sample"))?;
        sample
            .write_from_slice(blob)
            .send()
            .map_err(err("sending weights"))?;
        Ok(())
    }

    /// Removes the resources of crashed peers so a restarted process can attach.
    pub fn cleanup_dead_peers(&self) {
        self.node.try_cleanup_dead_nodes();
    }
}

/// Whether a live control process of `run` is actor `actor` on this host.
pub fn actor_running(run: &str, actor: u32) -> Result<bool, IpcError> {
    Ok(live_nodes_named(&format!("advice-control-{run}-{actor}"))? > 0)
}

/// The robot state stream of a run, read by another process (the robot side of `advice
/// bridge`, which forwards it at a decimated rate).
pub struct StateTap {
    _node: Node<ipc::Service>,
    subscriber: Subscriber<ipc::Service, StateMsg, ()>,
}

impl StateTap {
    /// Subscribes to the state service of `run`.
    pub fn attach(run: &str) -> Result<Self, IpcError> {
        let node = node(&format!("advice-state-tap-{run}"))?;
        let subscriber = open_pubsub::<StateMsg>(&node, run, "state")?
            .subscriber_builder()
            .buffer_size(TRANSITION_BUFFER)
            .create()
            .map_err(err("state subscriber"))?;
        Ok(Self {
            _node: node,
            subscriber,
        })
    }

    /// Calls `each` on every state sample received since the last call; returns how many.
    pub fn recv(&self, mut each: impl FnMut(&StateMsg)) -> Result<usize, IpcError> {
        let mut n = 0;
        while let Some(sample) = self.subscriber.receive().map_err(err("receiving states"))? {
            each(sample.payload());
            n += 1;
        }
        Ok(n)
    }
}

/// Republishes the streams of control processes on another host (the learner side of `advice
/// bridge`): every message as it was sent, its actor id and sequence number kept, so the
/// learner here counts per actor what the way lost.
pub struct RelayLink {
    _node: Node<ipc::Service>,
    state: Publisher<ipc::Service, StateMsg, ()>,
    transitions: Publisher<ipc::Service, TransitionMsg, ()>,
    episodes: Publisher<ipc::Service, EpisodeMsg, ()>,
    wake: Notifier<ipc::Service>,
    /// Send failures (never blocking; counted).
    pub send_errors: u64,
}

fn send_copy<T: std::fmt::Debug + ZeroCopySend + Copy>(
    publisher: &Publisher<ipc::Service, T, ()>,
    msg: &T,
) -> bool {
    publisher
        .loan_uninit()
        .map(|s| s.write_payload(*msg))
        .map_err(|_| ())
        .and_then(|s| s.send().map_err(|_| ()))
        .is_ok()
}

impl RelayLink {
    /// Creates (or joins) the services of run `run` as their relay.
    pub fn create(run: &str) -> Result<Self, IpcError> {
        let node = node(&format!("advice-bridge-relay-{run}"))?;
        let publisher = |leaf: &'static str| err(format!("{leaf} relay publisher"));
        let state = open_pubsub::<StateMsg>(&node, run, "state")?
            .publisher_builder()
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
            .map_err(publisher("state"))?;
        let transitions = open_pubsub::<TransitionMsg>(&node, run, "transitions")?
            .publisher_builder()
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
            .map_err(publisher("transition"))?;
        let episodes = open_pubsub::<EpisodeMsg>(&node, run, "episodes")?
            .publisher_builder()
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
            .map_err(publisher("episode"))?;
        let wake = open_wake(&node, run)?
            .notifier_builder()
            .create()
            .map_err(err("wake notifier"))?;
        open_blobs(&node, run)?;
        Ok(Self {
            _node: node,
            state,
            transitions,
            episodes,
            wake,
            send_errors: 0,
        })
    }

    /// Republishes one state sample as it is.
    pub fn state(&mut self, msg: &StateMsg) {
        self.send_errors += u64::from(!send_copy(&self.state, msg));
    }

    /// Republishes one transition as it is.
    pub fn transition(&mut self, msg: &TransitionMsg) {
        self.send_errors += u64::from(!send_copy(&self.transitions, msg));
    }

    /// Republishes one episode record as it is.
    pub fn episode(&mut self, msg: &EpisodeMsg) {
        self.send_errors += u64::from(!send_copy(&self.episodes, msg));
    }

    /// Wakes the learners (after a batch).
    pub fn wake(&self) {
        let _ = self.wake.notify();
    }
}
