//! `advice bridge`: a run's streams between hosts over Eclipse Zenoh.
//!
//! Two processes, one on each host, beside the run's own processes there:
//! - the **robot side** (next to `advice control`) reads the control processes' transitions,
//!   episodes and state (the state at `bridge.state_hz`) from iceoryx2 as a learner would, and
//!   puts them on Zenoh; it takes the learner's weight blobs from Zenoh and publishes them on
//!   iceoryx2, where the control processes load (and check) them;
//! - the **learner side** (next to `advice learn`) republishes those frames on its host's
//!   iceoryx2 services, each message as it was sent (actor id and sequence number kept, so the
//!   learner counts per actor what the way lost), and sends the learner's blobs the other way.
//!
//! Keys under `bridge.key` (default `advice/<control.run>`): `transitions`, `episodes`,
//! `state`, `heartbeat` (robot to learner), `policy` (learner to robot; also a queryable on
//! the learner side, so a robot side that starts late gets the newest weights), and a
//! liveliness token `bridge/<source>` per robot side. The frames are [`wire`]'s.
//!
//! The control loop never waits for the network: it writes to iceoryx2 only, which never blocks
//! it, and keeps acting on its last policy whatever the bridge does. An actor id is carried by
//! one robot side at a time: frames of a second bridge for an actor that another live bridge
//! carries, or that a control process on the learner's host is, are refused and counted.

use std::collections::{BTreeMap, BTreeSet};
use std::time::{Duration, Instant};

use anyhow::Result;
use serde::{Deserialize, Serialize};
use zenoh::Wait;
use zenoh::handlers::FifoChannel;
use zenoh::qos::CongestionControl;
use zenoh::sample::SampleKind;

pub mod wire;

use crate::ipc::{self, LearnerClient, PolicyInbox, RelayLink, StateTap};
use wire::Frame;

/// The `[bridge]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BridgeConfig {
    /// Zenoh key prefix of the run's streams; both sides must use the same. Empty:
    /// `advice/<control.run>`.
    pub key: String,
    /// Zenoh mode: `peer` (connect to or listen for the other side directly) or `client`
    /// (through a Zenoh router).
    pub mode: String,
    /// Endpoints this side listens on, e.g. `["tcp/0.0.0.0:7447"]`. Empty: none.
    pub listen: Vec<String>,
    /// Endpoints this side connects to, e.g. `["tcp/192.168.1.20:7447"]`. Empty: none.
    pub connect: Vec<String>,
    /// Seconds to reach a `connect` endpoint at start before giving up with an error.
    pub connect_timeout: f64,
    /// Zenoh's multicast scouting (finding peers on the LAN by itself). Off: only the
    /// configured endpoints are used.
    pub multicast: bool,
    /// Robot states forwarded per second and actor (the rest stay on the robot's host).
    pub state_hz: f64,
    /// A Zenoh configuration file (json5) to start from, for TLS, authentication or access
    /// control; the settings above are applied over it. Empty: Zenoh's defaults.
    pub zenoh_config: String,
}

impl BridgeConfig {
    /// Checks the values that Zenoh would only refuse later, naming the field.
    pub fn validate(&self) -> std::result::Result<(), String> {
        if !matches!(self.mode.as_str(), "peer" | "client") {
            return Err(format!(
                "bridge.mode = \"{}\": expected \"peer\" or \"client\"",
                self.mode
            ));
        }
        if !(self.connect_timeout > 0.0 && self.connect_timeout <= 3600.0) {
            return Err(format!(
                "bridge.connect_timeout = {}: allowed (0, 3600] s",
                self.connect_timeout
            ));
        }
        if !(self.state_hz >= 0.0 && self.state_hz <= 1000.0) {
            return Err(format!(
                "bridge.state_hz = {}: allowed [0, 1000]",
                self.state_hz
            ));
        }
        for (field, list) in [("listen", &self.listen), ("connect", &self.connect)] {
            for e in list {
                if !e.contains('/') {
                    return Err(format!(
                        "bridge.{field}: `{e}` is not a Zenoh endpoint (expected e.g. \"tcp/127.0.0.1:7447\")"
                    ));
                }
            }
        }
        if self.mode == "client" && self.connect.is_empty() {
            return Err("bridge.mode = \"client\" needs bridge.connect (a router)".into());
        }
        Ok(())
    }

    /// The key prefix for run `run`.
    pub fn prefix(&self, run: &str) -> String {
        if self.key.is_empty() {
            format!("advice/{run}")
        } else {
            self.key.trim_end_matches('/').to_string()
        }
    }

    /// The Zenoh configuration: the file's (if any) with this section over it.
    pub fn zenoh(&self) -> Result<zenoh::Config> {
        let mut c = if self.zenoh_config.is_empty() {
            zenoh::Config::default()
        } else {
            zenoh::Config::from_file(&self.zenoh_config)
                .map_err(|e| anyhow::anyhow!("bridge.zenoh_config `{}`: {e}", self.zenoh_config))?
        };
        let mut set = |key: &str, value: String| {
            c.insert_json5(key, &value)
                .map_err(|e| anyhow::anyhow!("Zenoh setting {key} = {value}: {e}"))
        };
        set("mode", json(&self.mode))?;
        set("listen/endpoints", json(&self.listen))?;
        set("connect/endpoints", json(&self.connect))?;
        set("scouting/multicast/enabled", json(&self.multicast))?;
        if !self.connect.is_empty() {
            let ms = (self.connect_timeout * 1000.0).round() as i64;
            set("connect/timeout_ms", ms.to_string())?;
            set("connect/exit_on_failure", "true".into())?;
        }
        Ok(c)
    }
}

fn json<T: Serialize + ?Sized>(value: &T) -> String {
    serde_json::to_string(value).expect("serializes")
}

/// Which host a bridge runs on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Side {
    /// Next to the control processes.
    Robot,
    /// Next to the learner.
    Learner,
}

/// What a bridge is set up with.
#[derive(Debug, Clone, Copy)]
pub struct BridgeSetup<'a> {
    /// The `[bridge]` section.
    pub bridge: &'a BridgeConfig,
    /// The run whose iceoryx2 services it joins on this host (`control.run`).
    pub run: &'a str,
    /// Which side.
    pub side: Side,
}

/// What a bridge did, printed as JSON when it stops.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct BridgeSummary {
    /// `robot` or `learner`.
    pub side: String,
    /// The Zenoh key prefix.
    pub key: String,
    /// This bridge's source id (hex), as frames and liveliness tokens carry it.
    pub source: String,
    /// Transitions forwarded.
    pub transitions: u64,
    /// Episode records forwarded.
    pub episodes: u64,
    /// State samples forwarded.
    pub states: u64,
    /// Weight blobs forwarded.
    pub blobs: u64,
    /// Samples that were not frames of this format (learner side), or blobs iceoryx2 refused
    /// (robot side).
    pub refused_frames: u64,
    /// Frames refused because their actor id was carried by another bridge or a local control
    /// process (learner side).
    pub refused_duplicate: u64,
    /// Why frames were refused, each reason once.
    pub refusals: Vec<String>,
    /// Robot side: messages the bridge itself missed from the control processes (sequence
    /// gaps on iceoryx2), per stream.
    pub upstream_missed: [u64; 2],
    /// Failed sends (Zenoh puts or iceoryx2 publications).
    pub send_errors: u64,
}

fn source_id() -> u64 {
    let t = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap_or_default()
        .as_nanos() as u64;
    let mut x = t ^ (u64::from(std::process::id()) << 32) ^ 0x9e37_79b9_7f4a_7c15;
    // splitmix64's finaliser: distinct starts give unrelated ids.
    x = (x ^ (x >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    x ^ (x >> 31)
}

/// Runs a bridge until SIGINT/SIGTERM.
pub fn run(setup: &BridgeSetup<'_>) -> Result<BridgeSummary> {
    setup
        .bridge
        .validate()
        .map_err(|e| anyhow::anyhow!("config: {e}"))?;
    let prefix = setup.bridge.prefix(setup.run);
    let config = setup.bridge.zenoh()?;
    let session = zenoh::open(config).wait().map_err(|e| {
        anyhow::anyhow!(
            "cannot open the Zenoh session (bridge.connect = {:?}, bridge.listen = {:?}, mode {}): {e}",
            setup.bridge.connect,
            setup.bridge.listen,
            setup.bridge.mode
        )
    })?;
    let source = source_id();
    let mut summary = BridgeSummary {
        side: format!("{:?}", setup.side).to_lowercase(),
        key: prefix.clone(),
        source: format!("{source:016x}"),
        ..Default::default()
    };
    tracing::info!(
        "bridge ({}) on Zenoh {} under `{prefix}/`, run `{}` on this host",
        summary.side,
        session.zid(),
        setup.run
    );
    let result = match setup.side {
        Side::Robot => robot(setup, &session, &prefix, source, &mut summary),
        Side::Learner => learner(setup, &session, &prefix, &mut summary),
    };
    let _ = session.close().wait();
    result.map(|()| summary)
}

fn zerr(what: String) -> impl FnOnce(zenoh::Error) -> anyhow::Error {
    move |e| anyhow::anyhow!("Zenoh: {what}: {e}")
}

fn refuse(summary: &mut BridgeSummary, reason: String) {
    if !summary.refusals.contains(&reason) {
        tracing::warn!("{reason}");
        if summary.refusals.len() < 32 {
            summary.refusals.push(reason);
        }
    }
}

fn robot(
    setup: &BridgeSetup<'_>,
    session: &zenoh::Session,
    prefix: &str,
    source: u64,
    summary: &mut BridgeSummary,
) -> Result<()> {
    let run = setup.run;
    let mut link = LearnerClient::attach_as(run, &format!("advice-bridge-{run}"))?;
    let tap = StateTap::attach(run)?;
    let key = |leaf: &str| format!("{prefix}/{leaf}");
    let publisher = |leaf: &str, congestion| {
        session
            .declare_publisher(key(leaf))
            .congestion_control(congestion)
            .wait()
            .map_err(zerr(format!("publisher {}", key(leaf))))
    };
    // Transitions and episodes are never dropped on the way (Zenoh blocks the bridge, not the
    // loop; what iceoryx2 then overwrites shows as sequence gaps); states may be.
    let transitions = publisher("transitions", CongestionControl::Block)?;
    let episodes = publisher("episodes", CongestionControl::Block)?;
    let states = publisher("state", CongestionControl::Drop)?;
    let heartbeat = publisher("heartbeat", CongestionControl::Drop)?;
    let _token = session
        .liveliness()
        .declare_token(key(&format!("bridge/{source:016x}")))
        .wait()
        .map_err(zerr("liveliness token".into()))?;
    let policy = session
        .declare_subscriber(key("policy"))
        .with(FifoChannel::new(16))
        .wait()
        .map_err(zerr(format!("subscriber {}", key("policy"))))?;
    // The newest weights, if the learner side already has some (a robot side that starts late).
    let replies = session
        .get(key("policy"))
        .timeout(Duration::from_secs(2))
        .wait()
        .map_err(zerr(format!("query {}", key("policy"))))?;
    let mut newest = None;
    while let Ok(reply) = replies.recv() {
        if let Ok(sample) = reply.result() {
            newest = Some(sample.payload().to_bytes().into_owned());
        }
    }
    if let Some(blob) = newest {
        forward_blob(&link, &blob, summary);
    }

    let state_period = if setup.bridge.state_hz > 0.0 {
        1.0 / setup.bridge.state_hz
    } else {
        f64::INFINITY
    };
    let mut next_state: BTreeMap<u32, f64> = BTreeMap::new();
    let mut actors = BTreeSet::new();
    let mut last_heartbeat = Instant::now() - Duration::from_secs(1);
    let (mut ts, mut es, mut frames) = (Vec::new(), Vec::new(), Vec::new());
    let put = |p: &zenoh::pubsub::Publisher<'_>, frame: Vec<u8>, errors: &mut u64| {
        *errors += u64::from(p.put(frame).wait().is_err());
    };
    while !crate::rt::terminate_requested() {
        link.wait(Duration::from_millis(10))?;
        ts.clear();
        link.recv_transitions(&mut ts)?;
        for t in &ts {
            actors.insert(t.actor);
            put(
                &transitions,
                wire::transition(source, t),
                &mut summary.send_errors,
            );
        }
        summary.transitions += ts.len() as u64;
        es.clear();
        link.recv_episodes(&mut es)?;
        for e in &es {
            actors.insert(e.actor);
            put(
                &episodes,
                wire::episode(source, e),
                &mut summary.send_errors,
            );
        }
        summary.episodes += es.len() as u64;
        frames.clear();
        tap.recv(|s| {
            let next = next_state.entry(s.actor).or_insert(f64::NEG_INFINITY);
            if s.time >= *next {
                *next = if next.is_finite() && s.time - *next < state_period {
                    *next + state_period
                } else {
                    s.time + state_period
                };
                frames.push(wire::state(source, s));
            }
        })?;
        summary.states += frames.len() as u64;
        for f in frames.drain(..) {
            put(&states, f, &mut summary.send_errors);
        }
        while let Ok(Some(sample)) = policy.try_recv() {
            forward_blob(&link, &sample.payload().to_bytes(), summary);
        }
        if last_heartbeat.elapsed() >= Duration::from_millis(500) {
            last_heartbeat = Instant::now();
            let list: Vec<u32> = actors.iter().copied().collect();
            put(
                &heartbeat,
                wire::heartbeat(source, &list),
                &mut summary.send_errors,
            );
        }
    }
    summary.upstream_missed = [link.transition_seq.missed, link.episode_seq.missed];
    Ok(())
}

fn forward_blob(link: &LearnerClient, blob: &[u8], summary: &mut BridgeSummary) {
    match link.publish_blob(blob) {
        Ok(()) => summary.blobs += 1,
        Err(e) => {
            summary.refused_frames += 1;
            refuse(
                summary,
                format!("a weight blob from Zenoh was not published: {e}"),
            );
        }
    }
}

/// Which bridge carries each actor id (learner side).
struct Claims {
    run: String,
    held: BTreeMap<u32, (u64, Instant)>,
    /// Bridges whose liveliness token is gone: their claims end.
    gone: BTreeSet<u64>,
}

/// A claim lapses when its bridge's token goes, or after this long without a frame from it.
const CLAIM_HOLD: Duration = Duration::from_secs(10);

impl Claims {
    /// Whether `source` may carry `actor`; a refused data frame is counted (`count`), a
    /// refused heartbeat only named.
    fn take(&mut self, actor: u32, source: u64, count: bool, summary: &mut BridgeSummary) -> bool {
        let now = Instant::now();
        if let Some((holder, seen)) = self.held.get_mut(&actor) {
            if *holder == source {
                *seen = now;
                return true;
            }
            if !self.gone.contains(holder) && now.duration_since(*seen) < CLAIM_HOLD {
                summary.refused_duplicate += u64::from(count);
                let reason = format!(
                    "actor {actor} is carried by bridge {holder:016x}: the frames of bridge {source:016x} for actor {actor} are refused (give each control process of a run its own control.actor_id)"
                );
                refuse(summary, reason);
                return false;
            }
        }
        if ipc::actor_running(&self.run, actor).unwrap_or(false) {
            summary.refused_duplicate += u64::from(count);
            refuse(
                summary,
                format!(
                    "actor {actor} is a control process on this host (run `{}`): the frames of bridge {source:016x} for actor {actor} are refused (give each control process of a run its own control.actor_id)",
                    self.run
                ),
            );
            return false;
        }
        if self.held.insert(actor, (source, now)).is_some() {
            tracing::info!("actor {actor} now comes through bridge {source:016x}");
        }
        true
    }
}

fn learner(
    setup: &BridgeSetup<'_>,
    session: &zenoh::Session,
    prefix: &str,
    summary: &mut BridgeSummary,
) -> Result<()> {
    let run = setup.run;
    let mut relay = RelayLink::create(run)?;
    let inbox = PolicyInbox::create(run)?;
    let key = |leaf: &str| format!("{prefix}/{leaf}");
    let subscriber = |leaf: &str| {
        session
            .declare_subscriber(key(leaf))
            .with(FifoChannel::new(1 << 16))
            .wait()
            .map_err(zerr(format!("subscriber {}", key(leaf))))
    };
    let streams = [
        subscriber("transitions")?,
        subscriber("episodes")?,
        subscriber("state")?,
        subscriber("heartbeat")?,
    ];
    let bridges = session
        .liveliness()
        .declare_subscriber(key("bridge/*"))
        .wait()
        .map_err(zerr("liveliness subscriber".into()))?;
    let policy = session
        .declare_publisher(key("policy"))
        .congestion_control(CongestionControl::Block)
        .wait()
        .map_err(zerr(format!("publisher {}", key("policy"))))?;
    let queries = session
        .declare_queryable(key("policy"))
        .wait()
        .map_err(zerr(format!("queryable {}", key("policy"))))?;
    let mut claims = Claims {
        run: run.to_string(),
        held: BTreeMap::new(),
        gone: BTreeSet::new(),
    };
    let mut newest: Option<Vec<u8>> = None;
    while !crate::rt::terminate_requested() {
        let mut received = 0usize;
        for stream in &streams {
            while let Ok(Some(sample)) = stream.try_recv() {
                received += 1;
                let bytes = sample.payload().to_bytes();
                match wire::decode(&bytes) {
                    Err(e) => {
                        summary.refused_frames += 1;
                        refuse(
                            summary,
                            format!("a sample on {} is refused: {e}", sample.key_expr()),
                        );
                    }
                    Ok((source, frame)) => {
                        relay_frame(source, frame, &mut claims, &mut relay, summary)
                    }
                }
            }
        }
        while let Ok(Some(sample)) = bridges.try_recv() {
            let id = sample.key_expr().as_str().rsplit('/').next().unwrap_or("");
            if let Ok(id) = u64::from_str_radix(id, 16) {
                if sample.kind() == SampleKind::Delete {
                    tracing::info!("bridge {id:016x} left");
                    claims.gone.insert(id);
                } else {
                    claims.gone.remove(&id);
                }
            }
        }
        if received > 0 {
            relay.wake();
        }
        if let Some(blob) = inbox.latest()? {
            summary.send_errors += u64::from(policy.put(blob.clone()).wait().is_err());
            summary.blobs += 1;
            newest = Some(blob);
        }
        while let Ok(Some(query)) = queries.try_recv() {
            if let Some(blob) = &newest {
                let sent = query.reply(key("policy"), blob.clone()).wait();
                summary.send_errors += u64::from(sent.is_err());
            }
        }
        if received == 0 {
            std::thread::sleep(Duration::from_millis(1));
        }
    }
    summary.send_errors += relay.send_errors;
    Ok(())
}

fn relay_frame(
    source: u64,
    frame: Frame,
    claims: &mut Claims,
    relay: &mut RelayLink,
    summary: &mut BridgeSummary,
) {
    match frame {
        Frame::Heartbeat(actors) => {
            for a in actors {
                claims.take(a, source, false, summary);
            }
        }
        Frame::Transition(t) => {
            if claims.take(t.actor, source, true, summary) {
                relay.transition(&t);
                summary.transitions += 1;
            }
        }
        Frame::Episode(e) => {
            if claims.take(e.actor, source, true, summary) {
                relay.episode(&e);
                summary.episodes += 1;
            }
        }
        Frame::State(s) => {
            if claims.take(s.actor, source, true, summary) {
                relay.state(&s);
                summary.states += 1;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config() -> BridgeConfig {
        BridgeConfig {
            key: String::new(),
            mode: "peer".into(),
            listen: vec![],
            connect: vec![],
            connect_timeout: 10.0,
            multicast: false,
            state_hz: 10.0,
            zenoh_config: String::new(),
        }
    }

    #[test]
    fn the_section_is_refused_where_zenoh_would_fail_later() {
        assert_eq!(config().validate(), Ok(()));
        let with = |f: &dyn Fn(&mut BridgeConfig)| {
            let mut c = config();
            f(&mut c);
            c.validate().unwrap_err()
        };
        assert!(with(&|c| c.mode = "router".into()).contains("bridge.mode"));
        assert!(with(&|c| c.connect_timeout = 0.0).contains("bridge.connect_timeout"));
        assert!(with(&|c| c.state_hz = -1.0).contains("bridge.state_hz"));
        assert!(
            with(&|c| c.listen = vec!["0.0.0.0:7447".into()])
                .contains("bridge.listen: `0.0.0.0:7447` is not a Zenoh endpoint")
        );
        assert!(with(&|c| c.mode = "client".into()).contains("needs bridge.connect"));
    }

    #[test]
    fn the_zenoh_configuration_is_the_sections() {
        let mut c = config();
        assert_eq!(c.prefix("r1"), "advice/r1");
        c.key = "lab/arm2/".into();
        assert_eq!(c.prefix("r1"), "lab/arm2");
        c.connect = vec!["tcp/10.0.0.2:7447".into()];
        c.connect_timeout = 2.5;
        let z = c.zenoh().unwrap();
        assert_eq!(z.get_json("mode").unwrap(), "\"peer\"");
        assert_eq!(z.get_json("scouting/multicast/enabled").unwrap(), "false");
        assert_eq!(z.get_json("connect/timeout_ms").unwrap(), "2500");
        assert!(
            z.get_json("connect/endpoints")
                .unwrap()
                .contains("tcp/10.0.0.2:7447")
        );
        assert_eq!(z.get_json("listen/endpoints").unwrap(), "[]");
        // A Zenoh file that is not there is named.
        c.zenoh_config = "/nonexistent/zenoh.json5".into();
        assert!(
            c.zenoh()
                .unwrap_err()
                .to_string()
                .contains("bridge.zenoh_config `/nonexistent/zenoh.json5`")
        );
    }
}
