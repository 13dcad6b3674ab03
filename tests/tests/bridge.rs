//! `advice bridge` over Zenoh on loopback: the learner on "another host" (another run's
//! iceoryx2 services, reached only through a robot-side and a learner-side bridge).

mod common;

use std::net::TcpListener;
use std::process::{Child, Command, Output, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use common::{binary, summary, temp, text};

/// Wall-clock runs one at a time: four or five processes each already share two cores.
fn serial() -> std::sync::MutexGuard<'static, ()> {
    static LOCK: Mutex<()> = Mutex::new(());
    LOCK.lock().unwrap_or_else(|e| e.into_inner())
}

fn spawn(args: &[String]) -> Child {
    Command::new(binary())
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn advice")
}

fn args(head: &[&str], sets: &[String]) -> Vec<String> {
    let mut v: Vec<String> = head.iter().map(|s| s.to_string()).collect();
    v.extend(["--task".into(), "peg2d".into()]);
    for s in sets {
        v.push("--set".into());
        v.push(s.clone());
    }
    v
}

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn terminate(child: &Child) {
    // SAFETY: plain kill(2) on our own child's pid.
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
}

/// Stops a bridge with SIGTERM and returns its output and `bridge summary: {...}`.
fn stop_bridge(child: Child) -> (Output, serde_json::Value) {
    terminate(&child);
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "{}", text(&out));
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    let line = stdout
        .lines()
        .find_map(|l| l.strip_prefix("bridge summary: "))
        .unwrap_or_else(|| panic!("no bridge summary in {}", text(&out)));
    let s = serde_json::from_str(line).unwrap();
    (out, s)
}

fn metrics(stdout: &str) -> Vec<serde_json::Value> {
    stdout
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|v| v.get("episode").is_some())
        .collect()
}

/// The names of one loopback rehearsal: the robot host's run, the learner host's run, the
/// Zenoh key both bridges use, and the learner side's port.
struct Hosts {
    robot: String,
    learner: String,
    key: String,
    port: u16,
}

impl Hosts {
    fn new(name: &str) -> Self {
        let id = format!("t{}-{name}", std::process::id());
        Self {
            robot: format!("{id}-robot"),
            learner: format!("{id}-learner"),
            key: format!("advice/{id}"),
            port: free_port(),
        }
    }
    fn learner_bridge(&self) -> Child {
        spawn(&args(
            &["bridge", "learner"],
            &[
                format!("control.run=\"{}\"", self.learner),
                format!("bridge.key=\"{}\"", self.key),
                format!("bridge.listen=[\"tcp/127.0.0.1:{}\"]", self.port),
            ],
        ))
    }
    fn robot_bridge(&self, run: &str) -> Child {
        spawn(&args(
            &["bridge", "robot"],
            &[
                format!("control.run=\"{run}\""),
                format!("bridge.key=\"{}\"", self.key),
                format!("bridge.connect=[\"tcp/127.0.0.1:{}\"]", self.port),
            ],
        ))
    }
}

const SMALL: [&str; 3] = [
    "learn.td3.hidden=[32, 32]",
    "learn.warmup=60",
    "learn.updates_per_episode=10",
];

fn learner(run: &str, extra: &[&str]) -> Child {
    let mut sets = vec![format!("control.run=\"{run}\"")];
    sets.extend(SMALL.iter().chain(extra).map(|s| s.to_string()));
    spawn(&args(&["learn"], &sets))
}

#[test]
fn a_learner_behind_the_zenoh_bridge_trains_in_lockstep_on_every_transition() {
    let _one = serial();
    let hosts = Hosts::new("zlock");
    let far = hosts.learner_bridge();
    let learn = learner(
        &hosts.learner,
        &["learn.episodes=4", "learn.idle_timeout=30"],
    );
    let near = hosts.robot_bridge(&hosts.robot);
    std::thread::sleep(Duration::from_millis(1500));
    let dir = temp("zlock");
    let c = Command::new(binary())
        .args(args(
            &["control"],
            &[
                format!("control.run=\"{}\"", hosts.robot),
                format!("control.log_dir=\"{}\"", dir.display()),
                "control.episodes=4".into(),
                "control.lockstep_episodes=1".into(),
                "control.lockstep_timeout=60".into(),
                "control.eval_every=0".into(),
            ],
        ))
        .output()
        .unwrap();
    assert!(c.status.success(), "{}", text(&c));
    let s = summary(&String::from_utf8_lossy(&c.stdout));
    assert_eq!(s["episodes"], 4);
    assert_eq!(
        s["policy_version"], 3,
        "control took the far learner's policy after each of its first 3 episodes: {s}"
    );
    let l = learn.wait_with_output().unwrap();
    assert!(l.status.success(), "{}", text(&l));
    let m = metrics(&String::from_utf8_lossy(&l.stdout));
    assert_eq!(m.len(), 4, "{}", text(&l));
    assert_eq!(m[3]["charts/replay"], 160);
    assert_eq!(m[3]["charts/transitions_missed"], 0);
    assert_eq!(m[3]["charts/transitions_by_actor"]["0"], 160);
    assert_eq!(m[3]["charts/transitions_missed_by_actor"]["0"], 0);
    let (_, near_summary) = stop_bridge(near);
    let (_, far_summary) = stop_bridge(far);
    assert_eq!(near_summary["transitions"], 160, "{near_summary}");
    assert_eq!(near_summary["episodes"], 4);
    assert_eq!(near_summary["upstream_missed"], serde_json::json!([0, 0]));
    assert!(
        near_summary["blobs"].as_u64().unwrap() >= 3,
        "{near_summary}"
    );
    assert!(near_summary["states"].as_u64().unwrap() > 0);
    assert_eq!(far_summary["transitions"], 160, "{far_summary}");
    assert_eq!(far_summary["refused_frames"], 0);
    assert_eq!(far_summary["refused_duplicate"], 0);
    assert_eq!(far_summary["source"].as_str().unwrap().len(), 16);
}

#[test]
fn a_killed_robot_bridge_shows_as_counted_gaps_and_a_corrupted_blob_is_refused() {
    let _one = serial();
    let hosts = Hosts::new("zkill");
    let far = hosts.learner_bridge();
    let learn = learner(&hosts.learner, &["learn.idle_timeout=4"]);
    let mut near = hosts.robot_bridge(&hosts.robot);
    std::thread::sleep(Duration::from_millis(1500));
    let dir = temp("zkill");
    let control = spawn(&args(
        &["control"],
        &[
            format!("control.run=\"{}\"", hosts.robot),
            format!("control.log_dir=\"{}\"", dir.display()),
            "control.clock=\"wall\"".into(),
            "control.max_consecutive_misses=1000".into(),
            "control.episodes=14".into(),
            "control.eval_every=0".into(),
            "task.policy_period=20".into(),
            "log.flush_seconds=0.2".into(),
        ],
    ));
    std::thread::sleep(Duration::from_secs(4));
    near.kill().unwrap(); // SIGKILL mid-run
    near.wait().unwrap();
    std::thread::sleep(Duration::from_secs(1));
    let near = hosts.robot_bridge(&hosts.robot);
    std::thread::sleep(Duration::from_secs(2));
    // A corrupted weight blob put on the Zenoh side, by Zenoh's own Python binding: one byte
    // of the newest blob flipped.
    let inject = Command::new(common::python())
        .arg(common::workspace().join("tests/python/zenoh_inject.py"))
        .arg(format!("tcp/127.0.0.1:{}", hosts.port))
        .arg(format!("{}/policy", hosts.key))
        .output()
        .unwrap();
    assert!(inject.status.success(), "{}", text(&inject));
    let c = control.wait_with_output().unwrap();
    assert!(c.status.success(), "{}", text(&c));
    let s = summary(&String::from_utf8_lossy(&c.stdout));
    assert_eq!(s["episodes"], 14, "{s}");
    let published = s["transitions_published"].as_u64().unwrap();
    let l = learn.wait_with_output().unwrap();
    assert!(l.status.success(), "{}", text(&l));
    let m = metrics(&String::from_utf8_lossy(&l.stdout));
    let last = m.last().unwrap_or_else(|| panic!("{}", text(&l)));
    let (received, missed) = (
        last["charts/transitions_by_actor"]["0"].as_u64().unwrap(),
        last["charts/transitions_missed_by_actor"]["0"]
            .as_u64()
            .unwrap(),
    );
    eprintln!("published {published}, received {received}, missed {missed}");
    assert!(missed > 0, "no gap while the bridge was down: {last}");
    assert_eq!(
        received + missed,
        published,
        "every transition the control process sent is received or counted as missed"
    );
    assert!(last["episode"].as_u64().unwrap() >= 12, "{last}");
    // The control process refused the corrupted blob, named why, and kept acting.
    let log = advice_runtime::log::read_log(&dir.join("control.mcap"), true).unwrap();
    let refused: Vec<&serde_json::Value> = log
        .messages
        .iter()
        .filter(|(topic, _, v)| topic == "/control/policy" && v["accepted"] == false)
        .map(|(_, _, v)| v)
        .collect();
    assert!(
        refused
            .iter()
            .any(|v| v["reason"].as_str().unwrap().contains("checksum mismatch")),
        "{refused:?}"
    );
    assert!(s["policies_accepted"].as_u64().unwrap() >= 2, "{s}");
    let (_, near_summary) = stop_bridge(near);
    let (_, far_summary) = stop_bridge(far);
    assert!(
        near_summary["blobs"].as_u64().unwrap() >= 1,
        "{near_summary}"
    );
    assert_eq!(far_summary["refused_frames"], 0, "{far_summary}");
    assert_eq!(far_summary["refused_duplicate"], 0, "{far_summary}");
}

#[test]
fn a_second_bridge_for_a_carried_actor_is_refused_and_the_first_loses_nothing() {
    let _one = serial();
    let hosts = Hosts::new("zdup");
    let far = hosts.learner_bridge();
    let learn = learner(&hosts.learner, &["learn.idle_timeout=4"]);
    let control = |run: &str, dir: &str| {
        spawn(&args(
            &["control"],
            &[
                format!("control.run=\"{run}\""),
                format!("control.log_dir=\"{}\"", temp(dir).display()),
                "control.clock=\"wall\"".into(),
                "control.max_consecutive_misses=1000".into(),
                "control.episodes=6".into(),
                "control.eval_every=0".into(),
                "task.policy_period=20".into(),
            ],
        ))
    };
    // Two robot hosts, each with a control process that is actor 0.
    let first = hosts.robot_bridge(&hosts.robot);
    let other_run = format!("{}-2", hosts.robot);
    std::thread::sleep(Duration::from_millis(1500));
    let c1 = control(&hosts.robot, "zdup1");
    std::thread::sleep(Duration::from_millis(1500));
    let second = hosts.robot_bridge(&other_run);
    let c2 = control(&other_run, "zdup2");
    let o1 = c1.wait_with_output().unwrap();
    let o2 = c2.wait_with_output().unwrap();
    assert!(o1.status.success(), "{}", text(&o1));
    assert!(o2.status.success(), "{}", text(&o2));
    let published = summary(&String::from_utf8_lossy(&o1.stdout))["transitions_published"]
        .as_u64()
        .unwrap();
    let l = learn.wait_with_output().unwrap();
    let m = metrics(&String::from_utf8_lossy(&l.stdout));
    let last = m.last().unwrap_or_else(|| panic!("{}", text(&l)));
    let by_actor = last["charts/transitions_by_actor"].as_object().unwrap();
    assert_eq!(by_actor.len(), 1, "{last}");
    assert_eq!(by_actor["0"], published, "{last}");
    assert_eq!(last["charts/transitions_missed_by_actor"]["0"], 0, "{last}");
    let (_, far_summary) = stop_bridge(far);
    assert!(
        far_summary["refused_duplicate"].as_u64().unwrap() > 0,
        "{far_summary}"
    );
    let reason = far_summary["refusals"][0].as_str().unwrap().to_string();
    assert!(
        reason.contains("actor 0 is carried by bridge") && reason.contains("control.actor_id"),
        "{reason}"
    );
    for b in [first, second] {
        stop_bridge(b);
    }
}

#[test]
fn an_unreachable_endpoint_is_a_clear_error() {
    let started = Instant::now();
    let port = free_port(); // nothing listens there
    let out = Command::new(binary())
        .args(args(
            &["bridge", "robot"],
            &[
                format!("control.run=\"t{}-zunreach\"", std::process::id()),
                format!("bridge.connect=[\"tcp/127.0.0.1:{port}\"]"),
                "bridge.connect_timeout=1".into(),
            ],
        ))
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = text(&out);
    assert!(
        err.contains("cannot open the Zenoh session")
            && err.contains("bridge.connect")
            && err.contains(&format!("tcp/127.0.0.1:{port}")),
        "{err}"
    );
    // It gave up after its timeout, not at once and not never.
    assert!(started.elapsed() >= Duration::from_millis(900));
    // A malformed endpoint is refused before anything starts, naming the field.
    let out = common::advice(&[
        "bridge",
        "robot",
        "--task",
        "peg2d",
        "--set",
        "bridge.connect=[\"127.0.0.1:7447\"]",
    ]);
    assert!(!out.status.success());
    assert!(
        text(&out).contains("bridge.connect: `127.0.0.1:7447` is not a Zenoh endpoint"),
        "{}",
        text(&out)
    );
}

#[test]
fn a_lockstep_run_behind_the_bridge_ends_bit_for_bit_as_one_without() {
    let _one = serial();
    let run = |bridge: bool, name: &str| {
        let mut args = common::tiny("gan", 6, &["control.lockstep_timeout=60"]);
        args.extend(["--seed".into(), "3".into()]);
        if bridge {
            args.push("--bridge".into());
        }
        let out = temp(name);
        let o = common::train(&args, &out);
        assert!(o.status.success(), "{}", text(&o));
        out
    };
    let (plain, bridged) = (run(false, "zplain"), run(true, "zbridged"));
    let mut a = common::summary_json(&plain);
    let mut b = common::summary_json(&bridged);
    for s in [&mut a, &mut b] {
        s.as_object_mut().unwrap().remove("wall_seconds");
    }
    assert_eq!(a, b, "the summaries differ beyond wall_seconds");
    for file in ["eval.jsonl", "actor.advw", "actor_best.advw"] {
        assert_eq!(
            std::fs::read(plain.join(file)).unwrap(),
            std::fs::read(bridged.join(file)).unwrap(),
            "{file} differs"
        );
    }
    // It did go through Zenoh: both sides forwarded every transition and episode.
    for side in ["robot", "learner"] {
        let log = std::fs::read_to_string(bridged.join(format!("bridge-{side}.txt"))).unwrap();
        let line = log
            .lines()
            .find_map(|l| l.strip_prefix("bridge summary: "))
            .unwrap_or_else(|| panic!("{log}"));
        let s: serde_json::Value = serde_json::from_str(line).unwrap();
        assert_eq!(s["episodes"], a["episodes"], "{side}: {s}");
        assert_eq!(s["transitions"], a["env_steps"], "{side}: {s}");
        assert!(s["blobs"].as_u64().unwrap() >= 6, "{side}: {s}");
    }
}

#[test]
fn a_stream_of_another_task_through_the_bridge_is_refused_and_the_other_actor_trains_on() {
    let _one = serial();
    let hosts = Hosts::new("ztask");
    let far = hosts.learner_bridge();
    let learn = learner(
        &hosts.learner,
        &["learn.episodes=2", "learn.idle_timeout=30"],
    );
    let near = hosts.robot_bridge(&hosts.robot);
    std::thread::sleep(Duration::from_millis(1500));
    let control = |task: &str, sets: &[&str], dir: &str| {
        let mut v = vec![
            "control".to_string(),
            "--task".into(),
            task.into(),
            "--set".into(),
            format!("control.run=\"{}\"", hosts.robot),
            "--set".into(),
            format!("control.log_dir=\"{}\"", temp(dir).display()),
            "--set".into(),
            "control.eval_every=0".into(),
        ];
        for s in sets {
            v.extend(["--set".to_string(), s.to_string()]);
        }
        let o = Command::new(binary()).args(&v).output().unwrap();
        assert!(o.status.success(), "{}", text(&o));
    };
    // A peg_insertion control process (6 observations, 3 actions) on the peg2d run's robot host.
    control(
        "peg_insertion",
        &[
            "control.actor_id=1",
            "control.episodes=1",
            "control.lockstep_episodes=0",
        ],
        "ztask-wrong",
    );
    control(
        "peg2d",
        &[
            "control.episodes=2",
            "control.lockstep_episodes=1",
            "control.lockstep_timeout=60",
        ],
        "ztask-right",
    );
    let l = learn.wait_with_output().unwrap();
    assert!(l.status.success(), "{}", text(&l));
    let out = String::from_utf8_lossy(&l.stdout);
    let refusal = out
        .lines()
        .find(|line| line.contains("\"refused\""))
        .unwrap_or_else(|| panic!("no refusal printed:\n{out}"));
    assert!(
        refusal.contains("actor 1") && refusal.contains("6 observations"),
        "{refusal}"
    );
    let m = metrics(&out);
    assert_eq!(m.len(), 2, "only the peg2d actor's episodes trained: {out}");
    assert_eq!(m[1]["charts/transitions_refused"], 40);
    assert_eq!(m[1]["charts/transitions_by_actor"]["0"], 80);
    assert_eq!(m[1]["charts/transitions_missed"], 0);
    stop_bridge(near);
    stop_bridge(far);
}
