//! `advice control` as a real process beside a real learner-side client (this test process, or
//! `advice probe`), over iceoryx2 shared memory, with its MCAP log.

mod common;

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use advice_policy::ActorWeights;
use advice_runtime::ipc::{EpisodeMsg, LearnerClient, TransitionMsg};
use common::{advice, binary, python, summary, temp, text, workspace};

fn run_name(test: &str) -> String {
    format!("t{}-{test}", std::process::id())
}

/// `advice control` on peg2d with `sets` (each `key=value`), stdout piped.
fn spawn_control(run: &str, log_dir: &str, sets: &[&str]) -> Child {
    let mut cmd = Command::new(binary());
    cmd.args([
        "control",
        "--task",
        "peg2d",
        "--set",
        &format!("control.run=\"{run}\""),
        "--set",
        &format!("control.log_dir=\"{log_dir}\""),
        // A stall of the shared test machine must not stop the arm in tests about something
        // else; the deadline test sets the real bound again.
        "--set",
        "control.max_consecutive_misses=1000",
    ]);
    for s in sets {
        cmd.args(["--set", s]);
    }
    cmd.stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn advice control")
}

fn finish(child: Child) -> (serde_json::Value, String) {
    let out = child.wait_with_output().unwrap();
    let t = text(&out);
    assert!(out.status.success(), "advice control failed:\n{t}");
    (summary(&String::from_utf8_lossy(&out.stdout)), t)
}

fn running(child: &mut Child) -> bool {
    child.try_wait().unwrap().is_none()
}

#[test]
fn every_transition_crosses_and_weights_come_back() {
    let run = run_name("cross");
    let dir = temp("cross");
    let mut client = LearnerClient::attach(&run).unwrap();
    let mut control = spawn_control(
        &run,
        dir.to_str().unwrap(),
        &[
            "control.clock=\"wall\"",
            "control.episodes=4",
            "task.policy_period=20",
        ],
    );
    let (mut got, mut episodes) = (Vec::<TransitionMsg>::new(), Vec::<EpisodeMsg>::new());
    let start = Instant::now();
    let mut published = false;
    while running(&mut control) {
        client.wait(Duration::from_millis(20)).unwrap();
        client.recv_transitions(&mut got).unwrap();
        client.recv_episodes(&mut episodes).unwrap();
        // The weights go out once the first ten transitions are in (a slow start of the
        // control process must not let them arrive before those), and not before 800 ms.
        if !published && got.len() >= 10 && start.elapsed() > Duration::from_millis(800) {
            client
                .publish_blob(&ActorWeights::random(&[4, 32, 2], 1, 5).to_blob())
                .unwrap();
            published = true;
        }
    }
    client.recv_transitions(&mut got).unwrap();
    client.recv_episodes(&mut episodes).unwrap();
    let (s, log) = finish(control);
    let sent = s["transitions_published"].as_u64().unwrap();
    assert_eq!(sent, 160, "{log}");
    assert_eq!(got.len() as u64, sent, "received {} of {sent}", got.len());
    assert_eq!(client.transition_seq.missed, 0);
    assert!(
        got.windows(2).all(|w| w[1].seq == w[0].seq + 1),
        "sequence gaps"
    );
    assert_eq!(episodes.len(), 4);
    assert_eq!(s["policies_accepted"], 1, "{log}");
    assert!(
        got.iter().any(|t| t.policy_version == 1),
        "no transition was made with the learner's weights"
    );
    assert!(got.iter().take(10).all(|t| t.policy_version == 0));
    assert_eq!(got[0].obs().len(), 4);
}

#[test]
fn a_stalled_consumer_does_not_slow_the_loop_and_its_gaps_are_counted() {
    let run = run_name("stall");
    let dir = temp("stall");
    let mut client = LearnerClient::attach(&run).unwrap();
    // A transition every tick (1 kHz), long episodes so resets are rare.
    let mut control = spawn_control(
        &run,
        dir.to_str().unwrap(),
        &[
            "control.clock=\"wall\"",
            "control.episodes=0",
            "control.duration=7",
            "task.policy_period=1",
            "task.episode_steps=3500",
            "log.enabled=false",
        ],
    );
    let mut got = Vec::new();
    let start = Instant::now();
    while running(&mut control) {
        let t = start.elapsed();
        if t < Duration::from_millis(500) || t > Duration::from_secs(5) {
            client.wait(Duration::from_millis(5)).unwrap();
            client.recv_transitions(&mut got).unwrap();
        } else {
            std::thread::sleep(Duration::from_millis(10));
        }
    }
    client.recv_transitions(&mut got).unwrap();
    let (s, log) = finish(control);
    let sent = s["transitions_published"].as_u64().unwrap();
    let seq = client.transition_seq;
    assert!(
        seq.missed > 0,
        "a 4.5 s stall at 1 kHz must overflow the {} buffer",
        advice_runtime::ipc::TRANSITION_BUFFER
    );
    assert_eq!(
        seq.received + seq.missed,
        got.last().unwrap().seq,
        "every sequence number is either received or counted missed"
    );
    assert!(got.last().unwrap().seq >= sent - 1, "{log}");
    let interval = s["interval_us"][0].as_f64().unwrap();
    assert!(
        (interval - 1000.0).abs() < 50.0,
        "median tick interval {interval} us while the consumer stalled"
    );
}

#[test]
fn a_killed_consumer_leaves_the_loop_running_and_a_new_one_attaches() {
    let run = run_name("kill-consumer");
    let dir = temp("kill-consumer");
    let mut control = spawn_control(
        &run,
        dir.to_str().unwrap(),
        &[
            "control.clock=\"wall\"",
            "control.episodes=0",
            "control.duration=9",
            "task.policy_period=10",
            "log.enabled=false",
        ],
    );
    std::thread::sleep(Duration::from_millis(500));
    let mut probe = Command::new(binary())
        .args([
            "probe",
            "--run",
            &run,
            "--seconds",
            "30",
            "--publish",
            "4,32,2",
            "--publish-every",
            "0.3",
        ])
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_secs(2));
    probe.kill().unwrap(); // SIGKILL
    probe.wait().unwrap();
    assert!(
        running(&mut control),
        "advice control died with its consumer"
    );
    std::thread::sleep(Duration::from_millis(500));
    let second = advice(&["probe", "--run", &run, "--seconds", "2"]);
    assert!(second.status.success(), "{}", text(&second));
    let last = String::from_utf8_lossy(&second.stdout)
        .lines()
        .last()
        .unwrap()
        .to_string();
    let report: serde_json::Value = serde_json::from_str(&last).unwrap();
    assert!(
        report["received"].as_u64().unwrap() > 50,
        "new consumer got {report}"
    );
    assert_eq!(report["missed"], 0);
    assert!(
        report["last_policy_version"].as_u64().unwrap() >= 1,
        "the loop must keep the killed learner's last policy: {report}"
    );
    let (s, log) = finish(control);
    assert_eq!(s["stop_reason"], "duration reached", "{log}");
    assert!(s["policy_version"].as_u64().unwrap() >= 1);
}

#[test]
fn a_killed_control_process_leaves_a_log_that_recovers_to_the_last_flush() {
    let run = run_name("kill-control");
    let dir = temp("kill-control");
    let mut client = LearnerClient::attach(&run).unwrap();
    let mut control = spawn_control(
        &run,
        dir.to_str().unwrap(),
        &[
            "control.clock=\"wall\"",
            "control.episodes=0",
            "control.duration=60",
            "task.policy_period=10",
            "log.flush_seconds=0.5",
        ],
    );
    let mut got = Vec::new();
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(4) {
        client.wait(Duration::from_millis(5)).unwrap();
        client.recv_transitions(&mut got).unwrap();
    }
    control.kill().unwrap(); // SIGKILL
    control.wait().unwrap();
    client.recv_transitions(&mut got).unwrap();
    let last_sent = got.last().expect("transitions before the kill").time;
    let file = dir.join("control.mcap");
    let info = advice_runtime::log::read_log(&file, true).unwrap();
    assert!(
        !info.complete,
        "a killed writer cannot have finished the file"
    );
    let logged: Vec<f64> = info
        .on("/control/transition")
        .map(|(_, v)| v["seq"].as_f64().unwrap())
        .collect();
    let last_logged_time = info
        .on("/control/transition")
        .map(|(time, _)| time)
        .fold(0.0, f64::max);
    assert!(!logged.is_empty());
    assert!(
        last_logged_time >= last_sent - 0.5 - 0.05,
        "log ends at {last_logged_time} s, the last transition sent was at {last_sent} s"
    );
    assert!(
        logged.windows(2).all(|w| w[1] == w[0] + 1.0),
        "recovered transitions have gaps"
    );
    let o = advice(&["log", "info", file.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("recovered") && text(&o).contains("/control/transition"));
    // A finished episode of the killed log replays on the simulated arm exactly.
    let o = advice(&[
        "log",
        "replay",
        file.to_str().unwrap(),
        "--episode",
        "1",
        "--json",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let worst = replay_worst(&o);
    assert!(worst < 1e-9, "replay of a killed log's episode: {worst} m");
}

/// The largest TCP distance in `advice log replay --json` output, and its step count.
fn replay_worst(o: &std::process::Output) -> f64 {
    let steps: Vec<serde_json::Value> = String::from_utf8_lossy(&o.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert!(!steps.is_empty(), "{}", text(o));
    steps
        .iter()
        .map(|s| s["max_distance"].as_f64().unwrap())
        .fold(0.0, f64::max)
}

#[test]
fn a_logged_episode_replays_on_the_sim_arm_to_the_same_tcp_at_every_tick() {
    // The scripted expert inserting the peg (contact with the hole), two episodes and an
    // evaluation, in simulated time.
    let run = run_name("replay");
    let dir = temp("replay");
    let mut cmd = Command::new(binary());
    cmd.args(["control", "--task", "peg_insertion"]);
    for s in [
        format!("control.run=\"{run}\""),
        format!("control.log_dir=\"{}\"", dir.display()),
        "control.initial_policy=\"expert\"".into(),
        "control.episodes=2".into(),
        "control.eval_every=2".into(),
        "control.eval_episodes=2".into(),
        "control.ipc=false".into(),
    ] {
        cmd.args(["--set", &s]);
    }
    let control = cmd
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let (s, out) = finish(control);
    assert_eq!(s["episodes"], 2, "{out}");
    let log = dir.display().to_string();
    for args in [
        ["--episode", "1", ""],
        ["--episode", "0", "--eval"],
        ["--episode", "1", "--eval"],
    ] {
        let mut a = vec!["log", "replay", &log, "--json"];
        a.extend(args.iter().filter(|x| !x.is_empty()));
        let o = advice(&a);
        assert!(o.status.success(), "{args:?}: {}", text(&o));
        let worst = replay_worst(&o);
        assert!(
            worst < 1e-9,
            "{args:?}: the replay is {worst} m from the log"
        );
    }
    // An episode the log does not hold is named.
    let o = advice(&["log", "replay", &log, "--episode", "7"]);
    assert!(!o.status.success());
    assert!(text(&o).contains("no training episode 7"), "{}", text(&o));
}

#[test]
fn bad_weight_blobs_are_refused_and_the_old_policy_keeps_acting() {
    let run = run_name("bad-blobs");
    let dir = temp("bad-blobs");
    let mut client = LearnerClient::attach(&run).unwrap();
    let control = spawn_control(
        &run,
        dir.to_str().unwrap(),
        &[
            "control.clock=\"wall\"",
            "control.episodes=0",
            "control.duration=4",
            "task.policy_period=10",
        ],
    );
    // The control process runs (and its policy intake listens) once transitions come.
    let (mut seen, start) = (Vec::new(), Instant::now());
    while client.recv_transitions(&mut seen).unwrap() == 0
        && start.elapsed() < Duration::from_secs(30)
    {
        client.wait(Duration::from_millis(20)).unwrap();
    }
    assert!(!seen.is_empty(), "the control process never streamed");
    std::thread::sleep(Duration::from_millis(700));
    client
        .publish_blob(&ActorWeights::random(&[4, 32, 2], 1, 1).to_blob())
        .unwrap();
    std::thread::sleep(Duration::from_millis(500));
    let mut nan = ActorWeights::random(&[4, 32, 2], 2, 2);
    nan.layers[0].0[3] = f32::NAN;
    let wrong = ActorWeights::random(&[5, 32, 2], 3, 3);
    let mut corrupt = ActorWeights::random(&[4, 32, 2], 4, 4).to_blob();
    corrupt[40] ^= 0x10;
    for blob in [nan.to_blob(), wrong.to_blob(), corrupt, b"garbage".to_vec()] {
        client.publish_blob(&blob).unwrap();
        std::thread::sleep(Duration::from_millis(200));
    }
    let (s, log) = finish(control);
    assert_eq!(s["policy_version"], 1, "{log}");
    assert_eq!(s["policies_accepted"], 1);
    for reason in [
        "non-finite",
        "the task needs 4 -> 2",
        "checksum",
        "not a weight blob",
    ] {
        assert!(
            log.contains(reason),
            "no refusal mentioning `{reason}` in\n{log}"
        );
    }
    let info = advice_runtime::log::read_log(&dir.join("control.mcap"), true).unwrap();
    let refused = info
        .messages
        .iter()
        .filter(|(t, _, v)| t == "/control/policy" && v["accepted"] == false)
        .count();
    assert_eq!(refused, 4, "refusals logged");
    // Each refusal is stamped with the driver time it happened at (the blobs came after 1.2 s).
    assert!(
        info.messages
            .iter()
            .filter(|(t, _, v)| t == "/control/policy" && v["accepted"] == false)
            .all(|(_, time, _)| *time > 1.0)
    );
    let late: Vec<u64> = info
        .messages
        .iter()
        .filter(|(t, time, _)| t == "/control/transition" && *time > 2.5)
        .map(|(_, _, v)| v["policy_version"].as_u64().unwrap())
        .collect();
    assert!(
        !late.is_empty() && late.iter().all(|&v| v == 1),
        "after the bad blobs the policy must still be version 1"
    );
}

#[test]
fn the_log_decodes_with_the_python_mcap_reader_and_lockstep_runs_repeat() {
    let transitions = |tag: &str| -> Vec<serde_json::Value> {
        let run = run_name(tag);
        let dir = temp(tag);
        let mut client = LearnerClient::attach(&run).unwrap();
        let mut control = spawn_control(
            &run,
            dir.to_str().unwrap(),
            &[
                "control.episodes=4",
                "control.lockstep_episodes=1",
                "control.lockstep_timeout=20",
                "log.state_every=10",
            ],
        );
        // A deterministic learner: after episode n it publishes version n + 1.
        let mut episodes = Vec::new();
        let mut ignored = Vec::new();
        while running(&mut control) {
            client.wait(Duration::from_millis(5)).unwrap();
            client.recv_transitions(&mut ignored).unwrap();
            let before = episodes.len();
            client.recv_episodes(&mut episodes).unwrap();
            for n in before..episodes.len() {
                let v = n as u64 + 1;
                client
                    .publish_blob(&ActorWeights::random(&[4, 16, 2], v, v).to_blob())
                    .unwrap();
            }
        }
        let (s, log) = finish(control);
        assert_eq!(s["episodes"], 4, "{log}");
        let file = dir.join("control.mcap");
        let report = common::check_mcap(&file);
        for topic in [
            "/robot/state",
            "/tf",
            "/control/transition",
            "/control/episode",
            "/control/policy",
            "/control/timing",
            "/control/command",
            "/robot_description",
            "/scene",
        ] {
            assert!(
                report["topics"][topic].as_u64().unwrap_or(0) > 0,
                "no {topic} in {report}"
            );
        }
        assert_eq!(
            report["attachments"]["robot_description.urdf"], "application/xml",
            "{report}"
        );
        let info = advice_runtime::log::read_log(&file, true).unwrap();
        // Foxglove's schemas where they exist, the advice ones for the rest; the Python
        // decoding of the first messages equals the Rust reader's.
        for (topic, schema) in [
            ("/robot/state", "advice.RobotState"),
            ("/tf", "foxglove.FrameTransforms"),
            ("/scene", "foxglove.SceneUpdate"),
            ("/control/transition", "advice.Transition"),
            ("/control/episode", "advice.EpisodeRecord"),
            ("/control/timing", "advice.LoopTiming"),
            ("/control/policy", "advice.PolicyEvent"),
        ] {
            assert_eq!(report["schemas"][topic], schema, "{topic}");
            let rust: Vec<&serde_json::Value> = info.on(topic).take(3).map(|(_, v)| v).collect();
            let python = report["first"][topic].as_array().unwrap();
            assert_eq!(python.len(), rust.len(), "{topic}");
            for (p, r) in python.iter().zip(rust) {
                assert_eq!(p, r, "{topic}: Python and Rust decode differently");
            }
        }
        // The arm travels in the file: its URDF (the same in the attachment, read by Python
        // above) parses to the Panda's chain, and the scene holds the peg fixture.
        let urdf = info
            .messages
            .iter()
            .find(|(t, _, _)| t == "/robot_description")
            .map(|(_, _, v)| v["data"].as_str().unwrap().to_string())
            .unwrap();
        let model = advice_urdf::RobotModel::from_str(&urdf, "/robot_description").unwrap();
        let chain = model
            .chain(advice_urdf::PANDA_BASE, advice_urdf::PANDA_TCP)
            .unwrap();
        assert_eq!(chain.joints.len(), 7);
        let scene = &info
            .messages
            .iter()
            .find(|(t, _, _)| t == "/scene")
            .unwrap()
            .2;
        let ids: Vec<&str> = scene["entities"]
            .as_array()
            .unwrap()
            .iter()
            .map(|e| e["id"].as_str().unwrap())
            .collect();
        assert_eq!(ids, ["table", "fixture", "peg"], "{scene}");
        info.messages
            .into_iter()
            .filter(|(t, _, _)| t == "/control/transition")
            .map(|(_, _, v)| v)
            .collect()
    };
    let (a, b) = (transitions("lockstep-a"), transitions("lockstep-b"));
    assert_eq!(a.len(), 160);
    assert_eq!(a, b, "two lockstep runs with the same seed differ");
    assert!(
        a.iter().any(|t| t["policy_version"] == 3),
        "weights were not swapped in"
    );
}

#[test]
fn sigterm_stops_with_a_ramp_and_closes_the_log() {
    let run = run_name("sigterm");
    let dir = temp("sigterm");
    let control = spawn_control(
        &run,
        dir.to_str().unwrap(),
        &[
            "control.clock=\"wall\"",
            "control.episodes=0",
            "control.duration=60",
            "task.policy_period=10",
        ],
    );
    std::thread::sleep(Duration::from_millis(1500));
    let killed = Command::new("kill")
        .args(["-TERM", &control.id().to_string()])
        .status()
        .unwrap();
    assert!(killed.success());
    let (s, log) = finish(control);
    assert_eq!(s["stop_reason"], "signal", "{log}");
    let info = advice_runtime::log::read_log(&dir.join("control.mcap"), true).unwrap();
    assert!(info.complete, "the log was not closed cleanly");
    // The last commanded twists ramp down to zero.
    let last = info
        .messages
        .iter()
        .rev()
        .find(|(t, _, _)| t == "/robot/state")
        .unwrap();
    let v = last.2["ee_velocity"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap().abs())
        .fold(0.0, f64::max);
    assert!(v < 0.02, "arm still moving at {v} m/s when the loop ended");
}

#[test]
fn the_log_rotates_at_its_size_bound_and_every_file_reads_back() {
    let run = run_name("rotate");
    let dir = temp("rotate");
    let control = spawn_control(
        &run,
        dir.to_str().unwrap(),
        &[
            "control.episodes=6",
            "log.rotate_bytes=65536",
            "log.flush_seconds=0.02",
            "control.ipc=false",
        ],
    );
    let (s, log) = finish(control);
    let files = s["log_files"].as_array().unwrap();
    assert!(files.len() > 1, "no rotation: {log}");
    let mut episodes = 0;
    for f in files {
        let info = advice_runtime::log::read_log(std::path::Path::new(f.as_str().unwrap()), false)
            .unwrap();
        assert!(info.complete, "{f} not closed");
        episodes += info.episodes.len();
    }
    assert_eq!(episodes, 6, "episodes across the rotated files");
}

#[test]
fn twenty_missed_deadlines_in_a_row_stop_the_arm() {
    // A 0.5 ms period with 50 solver iterations per physics step: every tick overruns.
    let run = run_name("overrun");
    let dir = temp("overrun");
    let control = spawn_control(
        &run,
        dir.to_str().unwrap(),
        &[
            "control.clock=\"wall\"",
            "control.episodes=0",
            "control.duration=30",
            "sim.dt=0.0005",
            "sim.solver_iterations=50",
            "log.enabled=false",
            "control.max_consecutive_misses=20",
        ],
    );
    let (s, log) = finish(control);
    assert_eq!(s["stop_reason"], "20 consecutive missed deadlines", "{log}");
    assert!(s["worst_consecutive_missed"].as_u64().unwrap() >= 20);
    assert!(
        s["driver_time"].as_f64().unwrap() < 5.0,
        "the loop ran on for {} s of driver time",
        s["driver_time"]
    );
}

/// `advice control` at 1 kHz wall clock whose files may not grow past `limit` bytes (the
/// kernel answers EFBIG, as a full disk answers ENOSPC).
fn spawn_control_with_file_limit(run: &str, log_dir: &str, sets: &[&str], limit: u64) -> Child {
    use std::os::unix::process::CommandExt;
    let mut cmd = Command::new(binary());
    cmd.args(["control", "--task", "peg2d"]);
    for s in [
        format!("control.run=\"{run}\""),
        format!("control.log_dir=\"{log_dir}\""),
        "control.max_consecutive_misses=1000".into(),
        "control.clock=\"wall\"".into(),
        "control.episodes=0".into(),
        "control.duration=8".into(),
        "control.ipc=false".into(),
        "log.flush_seconds=0.25".into(),
    ]
    .iter()
    .map(String::as_str)
    .chain(sets.iter().copied())
    {
        cmd.args(["--set", s]);
    }
    // SAFETY: setrlimit and signal are async-signal-safe; nothing else runs before exec.
    unsafe {
        cmd.pre_exec(move || {
            let rl = libc::rlimit {
                rlim_cur: limit,
                rlim_max: limit,
            };
            if libc::setrlimit(libc::RLIMIT_FSIZE, &rl) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            // A write past the limit fails with EFBIG instead of killing the process.
            libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
            Ok(())
        });
    }
    cmd.stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn advice control")
}

#[test]
fn a_log_that_cannot_be_written_stops_the_arm_or_is_left_behind_as_configured() {
    for on_error in ["stop", "continue"] {
        let run = run_name(&format!("full-{on_error}"));
        let dir = temp(&format!("full-disk-{on_error}"));
        let control = spawn_control_with_file_limit(
            &run,
            dir.to_str().unwrap(),
            &[&format!("log.on_error=\"{on_error}\"")],
            1_500_000,
        );
        let (s, out) = finish(control);
        let error = s["log_error"].as_str().unwrap();
        assert!(
            error.contains("File too large") && error.contains("control.mcap"),
            "{on_error}: {out}"
        );
        assert!(s["log_lost"].as_u64().unwrap() > 0, "{out}");
        // Where it stopped, from the summary: "logging stopped at T s".
        let at: f64 = error
            .strip_prefix("logging stopped at ")
            .and_then(|r| r.split(' ').next())
            .and_then(|t| t.parse().ok())
            .unwrap_or_else(|| panic!("no time in {error:?}"));
        let driver_time = s["driver_time"].as_f64().unwrap();
        if on_error == "stop" {
            // The arm ramped to rest (the stop ramp) and the run ended soon after.
            assert!(
                s["stop_reason"]
                    .as_str()
                    .unwrap()
                    .contains("log could not be written"),
                "{out}"
            );
            assert!(driver_time < at + 2.0 && driver_time < 8.0, "{out}");
        } else {
            // The loop kept going at its rate to the end of the run, without a log.
            assert_eq!(s["stop_reason"], "duration reached", "{out}");
            assert!(s["ticks"].as_u64().unwrap() >= 8000, "{out}");
        }
        // The log reads back to its last complete chunk, which ends at most a flush before
        // the failure.
        let o = advice(&["log", "info", dir.to_str().unwrap()]);
        assert!(o.status.success(), "{}", text(&o));
        let info = advice_runtime::log::merge_info(
            advice_runtime::log::log_files(&dir)
                .unwrap()
                .iter()
                .map(|f| advice_runtime::log::read_log(f, false).unwrap())
                .collect(),
        );
        let (_, last) = info.span.expect("some messages were written");
        assert!(
            last <= at + 1e-9 && last > at - 1.0,
            "{on_error}: the log ends at {last} s, the failure was at {at} s"
        );
        assert!(info.counts["/robot/state"] > 1000, "{:?}", info.counts);
    }
}

#[test]
fn the_live_view_streams_at_its_rate_and_a_stalled_or_killed_viewer_costs_the_file_log_nothing() {
    let run = run_name("live");
    let dir = temp("live");
    let mut control = spawn_control(
        &run,
        dir.to_str().unwrap(),
        &[
            "control.clock=\"wall\"",
            "control.ipc=false",
            "control.episodes=0",
            "control.duration=9",
            "control.initial_policy=\"expert\"",
            "log.live=\"127.0.0.1:0\"",
            "log.live_hz=50",
        ],
    );
    // The port the OS chose, from the line the control process prints at start.
    let stdout = control.stdout.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    let reader = std::thread::spawn(move || {
        let mut all = String::new();
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            let _ = tx.send(line.clone());
            all.push_str(&line);
            all.push('\n');
        }
        all
    });
    let url = loop {
        let line = rx
            .recv_timeout(Duration::from_secs(30))
            .expect("no live view line from advice control");
        if let Some(url) = common::ws_url(&line) {
            break url;
        }
    };
    let client = |args: &[&str]| {
        Command::new(python())
            .arg(workspace().join("tests/python/live_client.py"))
            .arg(&url)
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    };
    let viewer = client(&["--topics", "/robot/state", "/tf", "--seconds", "3"]);
    let stalled = client(&[
        "--topics",
        "/robot/state",
        "/tf",
        "--stall",
        "5",
        "--seconds",
        "0.5",
    ]);
    let mut killed = client(&["--topics", "/robot/state", "/tf", "--seconds", "30"]);
    std::thread::sleep(Duration::from_millis(2500));
    killed.kill().unwrap();
    let _ = killed.wait();
    let out = viewer.wait_with_output().unwrap();
    assert!(out.status.success(), "{}", text(&out));
    let got: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let stalled = stalled.wait_with_output().unwrap();
    assert!(stalled.status.success(), "{}", text(&stalled));
    let status = control.wait().unwrap();
    let all = reader.join().unwrap();
    assert!(status.success(), "{all}");
    let s = common::summary(&all);

    assert_eq!(
        got["advertised"]["/robot/state"], "advice.RobotState",
        "{got}"
    );
    assert_eq!(
        got["advertised"]["/tf"], "foxglove.FrameTransforms",
        "{got}"
    );
    assert_eq!(
        got["first"]["/tf"]["transforms"], 8,
        "the arm's eight frames: {got}"
    );
    // At 50 Hz of the 1 kHz loop's time: every 20th tick.
    let ticks: Vec<u64> = got["ticks"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t.as_u64().unwrap())
        .collect();
    assert!(ticks.len() >= 50, "{} states in 3 s", ticks.len());
    let mut gaps: Vec<u64> = ticks.windows(2).map(|w| w[1] - w[0]).collect();
    gaps.sort_unstable();
    assert_eq!(gaps[gaps.len() / 2], 20, "median tick gap: {gaps:?}");
    // A frame message with every state: the same stamps on both channels, but for the one
    // message the viewer's subscription or its own deadline may cut between the two of a
    // tick (at the start or at the end).
    let stamps = |topic: &str| -> Vec<u64> {
        got["stamps"][topic]
            .as_array()
            .unwrap()
            .iter()
            .map(|t| t.as_u64().unwrap())
            .collect()
    };
    let (mut state, mut tf) = (stamps("/robot/state"), stamps("/tf"));
    if let (Some(&s), Some(&t)) = (state.first(), tf.first()) {
        if s < t {
            state.remove(0);
        } else if t < s {
            tf.remove(0);
        }
    }
    let both = state.len().min(tf.len());
    assert!(both >= 50, "{got}");
    assert!(
        state.len().abs_diff(tf.len()) <= 1,
        "a frame message with every state: {got}"
    );
    assert_eq!(
        state[..both],
        tf[..both],
        "a frame message with every state: {got}"
    );
    // Nothing was dropped from the file log, which holds every tick, and what the viewer got
    // is what the file holds.
    assert_eq!(s["log_dropped"], 0, "{all}");
    let info =
        advice_runtime::log::read_log_with(&dir.join("control.mcap"), |t| t == "/robot/state")
            .unwrap();
    assert_eq!(
        info.counts["/robot/state"],
        s["ticks"].as_u64().unwrap(),
        "{all}"
    );
    let first = &got["first"]["/robot/state"];
    let logged = info
        .messages
        .iter()
        .find(|(_, _, v)| v["tick"] == first["tick"])
        .map(|(_, _, v)| v)
        .unwrap();
    for field in ["q", "dq", "ee_position", "tau"] {
        assert_eq!(logged[field], first[field], "{field}");
    }
}

#[test]
fn only_the_loop_runs_at_fifo_priority_on_its_cpu_and_its_helpers_keep_off_it() {
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    let run = run_name("helpers");
    let dir = temp("helpers");
    let control = spawn_control(
        &run,
        dir.to_str().unwrap(),
        &[
            "control.clock=\"wall\"",
            "control.episodes=0",
            "control.duration=4",
            "realtime.fifo_priority=10",
            "realtime.cpu=1",
            "log.live=\"127.0.0.1:0\"",
        ],
    );
    std::thread::sleep(Duration::from_millis(2000));
    let threads = common::threads(control.id());
    let (s, log) = finish(control);
    assert_eq!(s["stop_reason"], "duration reached", "{log}");
    if log.contains("SCHED_FIFO priority 10 refused") {
        eprintln!("SCHED_FIFO refused here: nothing to check ({threads:?})");
        return;
    }
    // The loop is the main thread (its comm is the binary's name); SCHED_FIFO is policy 1.
    let fifo: Vec<&str> = threads
        .iter()
        .filter(|(_, p, _)| p == "1")
        .map(|(c, _, _)| c.as_str())
        .collect();
    assert_eq!(fifo, ["advice"], "{threads:?}");
    // (A thread's name is cut to 15 characters: `advice-policy-i`.)
    for name in ["advice-log", "advice-policy-i", "advice-live"] {
        let helpers: Vec<_> = threads
            .iter()
            .filter(|(c, _, _)| c.starts_with(name))
            .collect();
        assert!(!helpers.is_empty(), "no {name} thread: {threads:?}");
        for (_, policy, allowed) in helpers {
            assert_eq!(policy, "0", "{name}: {threads:?}");
            if cpus > 1 {
                assert!(
                    !allowed.contains(&1),
                    "{name} may run on the loop's CPU: {threads:?}"
                );
            }
        }
    }
    let main = threads.iter().find(|(c, _, _)| c == "advice").unwrap();
    assert_eq!(main.2, [1], "{threads:?}");
}

#[test]
fn the_sim_robot_streams_its_state_to_a_live_viewer_and_logs_it() {
    let dir = temp("sim-robot-live");
    let mut robot = Command::new(binary())
        .args(["sim-robot", "--task", "peg_insertion", "--seconds", "6"])
        .args(["--address", "127.0.0.31", "--live", "127.0.0.1:0"])
        .arg("--set")
        .arg(format!("control.log_dir=\"{}\"", dir.display()))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stdout = BufReader::new(robot.stdout.take().unwrap());
    let mut line = String::new();
    let url = loop {
        line.clear();
        assert!(
            stdout.read_line(&mut line).unwrap() > 0,
            "no live view line"
        );
        if let Some(url) = common::ws_url(&line) {
            break url;
        }
    };
    let viewer = Command::new(python())
        .arg(workspace().join("tests/python/live_client.py"))
        .args([&url, "--topics", "/robot/state", "/tf", "--seconds", "2"])
        .output()
        .unwrap();
    assert!(viewer.status.success(), "{}", text(&viewer));
    let got: serde_json::Value = serde_json::from_slice(&viewer.stdout).unwrap();
    let mut rest = String::new();
    std::io::Read::read_to_string(&mut stdout, &mut rest).unwrap();
    assert!(robot.wait().unwrap().success(), "{rest}");
    // 30 Hz of the robot's 1 kHz cycles, for about 2 s.
    let states = got["received"]["/robot/state"].as_u64().unwrap();
    assert!((30..=90).contains(&states), "{states} states: {got}");
    let ticks = got["ticks"].as_array().unwrap();
    let gap = ticks[1].as_u64().unwrap() - ticks[0].as_u64().unwrap();
    assert!((33..=34).contains(&gap), "cycles between two states: {gap}");
    let log = dir.join("sim-robot/sim-robot.mcap");
    assert!(rest.contains(&log.display().to_string()), "{rest}");
    let info = advice_runtime::log::read_log(&log, false).unwrap();
    assert!(info.complete);
    assert!(info.counts["/robot/state"] > 5000, "{:?}", info.counts);
}
