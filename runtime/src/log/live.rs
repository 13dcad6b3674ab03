//! The live view: a Foxglove WebSocket server (the Foxglove SDK's) that streams the log's
//! channels while the run goes on.
//!
//! The log writer hands it encoded messages through a bounded channel with `try_send`, so
//! neither the loop nor the writer ever waits for it: a slow, stalled or dead viewer costs
//! them nothing, and what does not fit in the queue it misses (the file has it). The robot state and `/tf` go out
//! at `log.live_hz`; the policy-rate and episode topics go out whole. The URDF and the scene
//! are sent again every two seconds, so a viewer that connects late draws the arm.

use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::{Duration, Instant};

use crossbeam_channel::{Receiver, Sender};

use super::channel::LogError;
use super::writer::ChannelSpec;

/// `host:port` as the live view binds it (`[::1]:8765` too; port 0 takes a free one).
pub fn parse_live_address(address: &str) -> Result<(String, u16), String> {
    address
        .rsplit_once(':')
        .map(|(h, p)| (h.trim_matches(['[', ']']), p))
        .filter(|(h, _)| !h.is_empty())
        .and_then(|(h, p)| Some((h.to_string(), p.parse().ok()?)))
        .ok_or_else(|| "not host:port (e.g. 127.0.0.1:8765)".to_string())
}

/// One message for the viewer: its topic, log time (ns) and bytes.
pub(crate) type LiveMessage = (&'static str, u64, Vec<u8>);

/// The writer's end of the live view.
pub(crate) struct Live {
    /// To the feed thread; taken (closed) when the view stops.
    tx: Option<Sender<LiveMessage>>,
    /// Seconds between two states (and `/tf`) sent.
    period: f64,
    /// Log time the next state is due at (s).
    next_state: f64,
    thread: Option<std::thread::JoinHandle<()>>,
    /// The port it listens on (the configured one, or the one the OS chose for port 0).
    pub port: u16,
}

impl Live {
    /// Binds `address` ([`parse_live_address`]) and starts the server with `channels` and the
    /// messages to repeat for late viewers.
    pub(crate) fn start(
        address: &str,
        hz: f64,
        channels: Vec<ChannelSpec>,
        repeat: Vec<LiveMessage>,
    ) -> Result<Self, LogError> {
        let err = |message: String| LogError::Io {
            path: format!("log.live = \"{address}\"").into(),
            message,
        };
        let (host, port) = parse_live_address(address).map_err(err)?;
        if !(hz.is_finite() && hz > 0.0) {
            return Err(err(format!("log.live_hz = {hz}: must be above 0")));
        }
        // One worker thread: the viewer's work stays off the second core the learner uses.
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .thread_name("advice-live")
            .on_thread_start(crate::rt::helper_thread)
            .enable_all()
            .build()
            .map_err(|e| err(format!("starting its runtime: {e}")))?;
        let ctx = foxglove::Context::new();
        let server = foxglove::WebSocketServer::new()
            .name("advice")
            .context(&ctx)
            .bind(host, port)
            .tokio_runtime(runtime.handle())
            .start_blocking()
            .map_err(|e| err(format!("binding the Foxglove WebSocket server: {e}")))?;
        let port = server.port();
        let mut raw = BTreeMap::new();
        for c in channels {
            let channel = ctx
                .channel_builder(c.topic)
                .message_encoding(c.message_encoding)
                .schema(foxglove::Schema::new(
                    c.schema_name,
                    c.schema_encoding,
                    c.schema,
                ))
                .build_raw()
                .map_err(|e| err(format!("channel {}: {e}", c.topic)))?;
            raw.insert(c.topic, channel);
        }
        let (tx, rx) = crossbeam_channel::bounded::<LiveMessage>(1024);
        let thread = std::thread::Builder::new()
            .name("advice-live-feed".into())
            .spawn(move || {
                crate::rt::helper_thread();
                // The context owns the channels: it lives as long as the feed.
                let _ctx = ctx;
                feed(rx, raw, repeat, server, runtime)
            })
            .map_err(|e| err(format!("starting its thread: {e}")))?;
        Ok(Self {
            tx: Some(tx),
            period: 1.0 / hz,
            next_state: f64::NEG_INFINITY,
            thread: Some(thread),
            port,
        })
    }

    /// Offers one message; never waits (a full queue drops it for the viewer).
    pub(crate) fn offer(&self, topic: &'static str, time: f64, bytes: &[u8]) {
        let t = (time.max(0.0) * 1e9) as u64;
        if let Some(tx) = &self.tx {
            let _ = tx.try_send((topic, t, bytes.to_vec()));
        }
    }

    /// Whether a state at log time `time` is due (and if so, counts it as sent): on a grid of
    /// `period`, so the rate is `live_hz` on average at any tick rate.
    pub(crate) fn state_due(&mut self, time: f64) -> bool {
        let tolerance = 1e-9;
        if time + tolerance >= self.next_state {
            self.next_state += self.period;
            if self.next_state <= time {
                // The first state, or after a pause: start the grid here.
                self.next_state = time + self.period;
            }
            return true;
        }
        if time < self.next_state - 2.0 * self.period {
            // A clock that started over (a resumed run's new file): start the grid there.
            self.next_state = time + self.period;
            return true;
        }
        false
    }
}

impl Drop for Live {
    fn drop(&mut self) {
        // Closing the channel ends the feed thread, which stops the server.
        drop(self.tx.take());
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn feed(
    rx: Receiver<LiveMessage>,
    channels: BTreeMap<&'static str, Arc<foxglove::RawChannel>>,
    repeat: Vec<LiveMessage>,
    server: foxglove::WebSocketServerHandle,
    runtime: tokio::runtime::Runtime,
) {
    let every = Duration::from_secs(2);
    let mut last_repeat: Option<Instant> = None;
    let mut now_ns = 0u64;
    loop {
        if last_repeat.is_none_or(|t| t.elapsed() >= every) {
            for (topic, _, bytes) in &repeat {
                if let Some(c) = channels.get(topic) {
                    c.log_with_meta(bytes, foxglove::PartialMetadata::with_log_time(now_ns));
                }
            }
            last_repeat = Some(Instant::now());
        }
        match rx.recv_timeout(every) {
            Ok((topic, t, bytes)) => {
                now_ns = t;
                if let Some(c) = channels.get(topic) {
                    c.log_with_meta(&bytes, foxglove::PartialMetadata::with_log_time(t));
                }
            }
            Err(crossbeam_channel::RecvTimeoutError::Timeout) => {}
            Err(crossbeam_channel::RecvTimeoutError::Disconnected) => break,
        }
    }
    let _ = server.stop();
    runtime.shutdown_timeout(Duration::from_secs(1));
}
