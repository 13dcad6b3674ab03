//! `advice learn` beside `advice control`: lockstep training, and a learner crash survived by
//! both processes (the restarted learner rebuilds its replay buffer from the control log).

mod common;

use std::process::{Child, Command, Stdio};
use std::time::Duration;

use common::{binary, summary, temp, text};

fn advice_spawn(args: &[&str]) -> Child {
    Command::new(binary())
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn advice")
}

fn metrics(stdout: &str) -> Vec<serde_json::Value> {
    stdout
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|v| v.get("episode").is_some())
        .collect()
}

const SMALL: [&str; 6] = [
    "--set",
    "learn.td3.hidden=[32, 32]",
    "--set",
    "learn.warmup=60",
    "--set",
    "learn.updates_per_episode=10",
];

/// `advice learn` on peg2d with the small networks, on `run`, writing its metrics to
/// `metrics`, expecting `episodes` episodes, with more `--set`s.
fn spawn_learner(run: &str, metrics: &std::path::Path, episodes: u64, sets: &[&str]) -> Child {
    let mut args = vec![
        "learn".to_string(),
        "--task".into(),
        "peg2d".into(),
        "--set".into(),
        format!("control.run=\"{run}\""),
        "--set".into(),
        format!("learn.log_file=\"{}\"", metrics.display()),
        "--set".into(),
        format!("learn.episodes={episodes}"),
    ];
    for s in SMALL.iter().skip(1).step_by(2).chain(sets) {
        args.extend(["--set".to_string(), s.to_string()]);
    }
    advice_spawn(&args.iter().map(String::as_str).collect::<Vec<_>>())
}

/// `advice control` on peg2d for 4 episodes in lockstep with a learner on `run`, its log in
/// `dir`, with more `--set`s; waits for it and returns its summary.
fn lockstep_control(run: &str, dir: &std::path::Path, sets: &[&str]) -> serde_json::Value {
    let mut args = vec![
        "control".to_string(),
        "--task".into(),
        "peg2d".into(),
        "--set".into(),
        format!("control.run=\"{run}\""),
        "--set".into(),
        format!("control.log_dir=\"{}\"", dir.display()),
    ];
    for s in [
        "control.episodes=4",
        "control.lockstep_episodes=1",
        "control.eval_every=0",
    ]
    .iter()
    .chain(sets)
    {
        args.extend(["--set".to_string(), s.to_string()]);
    }
    let control = advice_spawn(&args.iter().map(String::as_str).collect::<Vec<_>>());
    let c = control.wait_with_output().unwrap();
    assert!(c.status.success(), "{}", text(&c));
    summary(&String::from_utf8_lossy(&c.stdout))
}

#[test]
fn control_and_learner_train_in_lockstep() {
    let run = format!("t{}-lockstep-learn", std::process::id());
    let dir = temp("lockstep-learn");
    let metrics_file = dir.join("learn.mcap");
    let learner = spawn_learner(&run, &metrics_file, 4, &["learn.idle_timeout=20"]);
    std::thread::sleep(Duration::from_millis(300));
    let s = lockstep_control(&run, &dir, &[]);
    assert_eq!(s["episodes"], 4);
    assert_eq!(
        s["policy_version"], 3,
        "control took a new policy after each of its first 3 episodes"
    );
    let l = learner.wait_with_output().unwrap();
    assert!(l.status.success(), "{}", text(&l));
    let m = metrics(&String::from_utf8_lossy(&l.stdout));
    assert_eq!(m.len(), 4, "{}", text(&l));
    assert_eq!(m[3]["charts/replay"], 160);
    assert_eq!(m[3]["charts/transitions_missed"], 0);
    assert!(
        m[3]["charts/updates"].as_u64().unwrap() >= 10,
        "the learner never updated: {}",
        m[3]
    );
    assert!(m[3]["losses/critic"].as_f64().unwrap().is_finite());
    let log = advice_runtime::log::read_log(&metrics_file, true).unwrap();
    assert!(log.complete);
    assert_eq!(log.counts["/learn/metrics"], 4);
    // The metrics line as an `advice.LearnMetrics`: the same numbers, nested by group.
    let logged = &log.messages[3].2;
    assert_eq!(logged["charts"]["replay"], 160);
    assert_eq!(logged["episode"], m[3]["episode"]);
    assert_eq!(logged["charts"]["updates"], m[3]["charts/updates"]);
    assert_eq!(logged["losses"]["critic"], m[3]["losses/critic"]);
    assert_eq!(logged["charts"]["transitions_by_actor"][0]["received"], 160);
    // And the Python mcap reader decodes it against the schema in the file.
    let report = common::check_mcap(&metrics_file);
    assert_eq!(report["topics"]["/learn/metrics"], 4, "{report}");
    assert_eq!(report["schemas"]["/learn/metrics"], "advice.LearnMetrics");
    let first = &report["first"]["/learn/metrics"][0];
    assert_eq!(
        first["charts"]["replay"],
        log.messages[0].2["charts"]["replay"]
    );
    assert_eq!(
        first["losses"]["actor"],
        log.messages[0].2["losses"]["actor"]
    );
}

/// With the loop pinned (`realtime.cpu`), the learner on the same machine keeps every thread
/// off the loop's CPU, its update threads too (they start with the first update and inherit
/// the mask), so its bursts never share the loop's core.
#[test]
fn a_learner_keeps_its_threads_off_the_pinned_loops_cpu() {
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    if cpus < 2 {
        eprintln!("one CPU here: nothing to keep off");
        return;
    }
    let run = format!("t{}-learn-cpu", std::process::id());
    let dir = temp("learn-cpu");
    // Five episodes expected, four sent: after the fourth the learner has updated and waits.
    let sets = ["realtime.cpu=1", "learn.idle_timeout=30"];
    let mut learner = spawn_learner(&run, &dir.join("learn.mcap"), 5, &sets);
    std::thread::sleep(Duration::from_millis(300));
    let s = lockstep_control(&run, &dir, &["realtime.cpu=1"]);
    assert_eq!(s["policy_version"], 3, "the learner did not train: {s}");
    let threads = common::threads(learner.id());
    learner.kill().unwrap();
    learner.wait().unwrap();
    assert!(!threads.is_empty());
    for (name, _, allowed) in &threads {
        assert!(
            !allowed.is_empty() && !allowed.contains(&1),
            "learner thread {name} may run on the loop's CPU 1: {threads:?}"
        );
    }
}

#[test]
fn a_learner_crash_and_restart_is_survived_by_both() {
    let run = format!("t{}-crash-learn", std::process::id());
    let dir = temp("crash-learn");
    let run_set = format!("control.run=\"{run}\"");
    let log_set = format!("control.log_dir=\"{}\"", dir.display());
    let mut control = advice_spawn(&[
        "control",
        "--task",
        "peg2d",
        "--set",
        &run_set,
        "--set",
        &log_set,
        "--set",
        "control.clock=\"wall\"",
        // The learner's updates take both cores at times: a stall of the shared machine must
        // not stop the arm in a test about the learner's restart.
        "--set",
        "control.max_consecutive_misses=1000",
        "--set",
        "control.episodes=0",
        "--set",
        "control.duration=14",
        "--set",
        "task.policy_period=20",
        "--set",
        "log.flush_seconds=0.2",
    ]);
    let metrics_set = format!("learn.log_file=\"{}\"", dir.join("learn.mcap").display());
    let mut learn_args = vec![
        "learn",
        "--task",
        "peg2d",
        "--set",
        &run_set,
        "--set",
        "learn.idle_timeout=3",
        "--set",
        &metrics_set,
    ];
    learn_args.extend(SMALL);
    let mut first = advice_spawn(&learn_args);
    std::thread::sleep(Duration::from_secs(5));
    first.kill().unwrap(); // SIGKILL, mid-training
    first.wait().unwrap();
    assert!(
        control.try_wait().unwrap().is_none(),
        "advice control died with its learner"
    );
    let dir_arg = dir.display().to_string();
    let mut restart_args = learn_args.clone();
    restart_args.extend(["--from-logs", &dir_arg]);
    let second = advice_spawn(&restart_args);
    let c = control.wait_with_output().unwrap();
    assert!(c.status.success(), "{}", text(&c));
    let s = summary(&String::from_utf8_lossy(&c.stdout));
    assert_eq!(s["stop_reason"], "duration reached");
    let l = second.wait_with_output().unwrap();
    assert!(l.status.success(), "{}", text(&l));
    let out = String::from_utf8_lossy(&l.stdout);
    let resumed: serde_json::Value = serde_json::from_str(out.lines().next().unwrap()).unwrap();
    let loaded = resumed["charts/replay_loaded"].as_u64().unwrap();
    let before = resumed["charts/policy_version"].as_u64().unwrap();
    assert!(
        loaded > 100,
        "the restarted learner rebuilt only {loaded} transitions: {out}"
    );
    assert!(
        before >= 1,
        "no accepted version in the log before the crash"
    );
    let m = metrics(&out);
    assert!(
        !m.is_empty(),
        "the restarted learner published nothing: {}",
        text(&l)
    );
    assert!(m[0]["charts/replay"].as_u64().unwrap() > loaded);
    assert!(
        s["policy_version"].as_u64().unwrap() > before,
        "control did not take the restarted learner's weights: {s}"
    );
}

#[test]
fn a_stream_of_another_task_is_refused_and_the_other_actor_trains_on() {
    let run = format!("t{}-mixed-tasks", std::process::id());
    let run_set = format!("control.run=\"{run}\"");
    let mut learn_args = vec![
        "learn",
        "--task",
        "peg2d",
        "--set",
        &run_set,
        "--set",
        "learn.episodes=2",
        "--set",
        "learn.idle_timeout=20",
    ];
    learn_args.extend(SMALL);
    let learner = advice_spawn(&learn_args);
    std::thread::sleep(Duration::from_millis(300));
    // A peg_insertion control process (6 observations, 3 actions) on the peg2d learner's run.
    let wrong_log = format!("control.log_dir=\"{}\"", temp("mixed-wrong").display());
    let wrong = advice_spawn(&[
        "control",
        "--task",
        "peg_insertion",
        "--set",
        &run_set,
        "--set",
        &wrong_log,
        "--set",
        "control.actor_id=1",
        "--set",
        "control.episodes=1",
        "--set",
        "control.lockstep_episodes=0",
        "--set",
        "control.eval_every=0",
    ])
    .wait_with_output()
    .unwrap();
    assert!(wrong.status.success(), "{}", text(&wrong));
    let right_log = format!("control.log_dir=\"{}\"", temp("mixed-right").display());
    let right = advice_spawn(&[
        "control",
        "--task",
        "peg2d",
        "--set",
        &run_set,
        "--set",
        &right_log,
        "--set",
        "control.episodes=2",
        "--set",
        "control.lockstep_episodes=1",
        "--set",
        "control.eval_every=0",
    ])
    .wait_with_output()
    .unwrap();
    assert!(right.status.success(), "{}", text(&right));
    let l = learner.wait_with_output().unwrap();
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
    let last = &m[1];
    assert_eq!(last["charts/transitions_refused"], 40);
    assert_eq!(last["charts/replay"], 80, "every peg2d transition taken");
    assert_eq!(last["charts/transitions_by_actor"]["0"], 80);
    assert_eq!(last["charts/transitions_missed"], 0);
}

/// `learn.demo_replay`: the demonstrations' transitions are in the replay buffer from the
/// start, beside every transition of the control process; without demonstrations the learner
/// refuses the setting.
#[test]
fn demonstrations_replayed_join_the_buffer_beside_the_actors_transitions() {
    let run = format!("t{}-demo-replay", std::process::id());
    let dir = temp("demo-replay");
    std::fs::create_dir_all(&dir).unwrap();
    let demos = dir.join("demos.mcap");
    let d = Command::new(binary())
        .args(["demo", "--task", "peg2d", "--episodes", "2", "--seed", "5"])
        .arg("--out")
        .arg(&demos)
        .output()
        .unwrap();
    assert!(d.status.success(), "{}", text(&d));
    let refused = Command::new(binary())
        .args([
            "learn",
            "--task",
            "peg2d",
            "--set",
            "learn.demo_replay=true",
        ])
        .output()
        .unwrap();
    assert!(!refused.status.success());
    assert!(
        text(&refused).contains("learn.demo_replay"),
        "{}",
        text(&refused)
    );
    let metrics_file = dir.join("learn.mcap");
    let demos_set = format!("learn.demos=\"{}\"", demos.display());
    let learner = spawn_learner(
        &run,
        &metrics_file,
        4,
        &[
            "learn.idle_timeout=20",
            &demos_set,
            "learn.demo_replay=true",
        ],
    );
    std::thread::sleep(Duration::from_millis(300));
    let s = lockstep_control(&run, &dir, &[]);
    assert_eq!(s["episodes"], 4);
    let l = learner.wait_with_output().unwrap();
    assert!(l.status.success(), "{}", text(&l));
    let stdout = String::from_utf8_lossy(&l.stdout);
    let loaded = stdout
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .find(|v| v.get("charts/demo_transitions").is_some())
        .unwrap_or_else(|| panic!("no demo_transitions line: {stdout}"));
    assert_eq!(
        loaded["charts/demo_transitions"], 80,
        "2 episodes of 40 steps"
    );
    let m = metrics(&stdout);
    assert_eq!(m[3]["charts/replay"], 160 + 80, "{}", m[3]);
    assert_eq!(m[3]["charts/transitions_by_actor"]["0"], 160);
}
