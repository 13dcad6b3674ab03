//! `advice train` and `advice experiment` end to end, on tiny budgets: the run folder, the
//! same summary from the same seed (lockstep), a learner killed mid-run, a run folder that is
//! not overwritten, and a study that resumes.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::{binary, summary_json as summary, temp, text, tiny, train};

/// The learner's loss values, in order.
fn losses(dir: &Path) -> Vec<f64> {
    std::fs::read_to_string(dir.join("learn.jsonl"))
        .unwrap()
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter_map(|v| v["losses/critic"].as_f64())
        .collect()
}

#[test]
fn train_leaves_a_complete_run_folder_and_the_same_seed_gives_the_same_summary() {
    let (a, b, c) = (temp("train-a"), temp("train-b"), temp("train-c"));
    let mut args = tiny("gan", 4, &[]);
    args.extend(["--seed".to_string(), "7".into()]);
    for dir in [&a, &b] {
        let o = train(&args, dir);
        assert!(o.status.success(), "{}", text(&o));
    }
    for f in [
        "config.toml",
        "demos.mcap",
        "potential/potential.safetensors",
        "log/control.mcap",
        "learn.mcap",
        "learn.jsonl",
        "learn.safetensors",
        "actor.advw",
        "actor_best.advw",
        "eval.jsonl",
        "summary.json",
        "curve.png",
    ] {
        assert!(a.join(f).exists(), "{f} missing in the run folder");
    }
    let png = std::fs::read(a.join("curve.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    let (sa, sb) = (summary(&a), summary(&b));
    assert_eq!(sa["task"], "peg2d");
    assert_eq!(sa["method"], "gan");
    assert_eq!(sa["episodes"], 4);
    assert_eq!(sa["env_steps"], 160);
    assert_eq!(sa["eval"]["episodes"], serde_json::json!([2, 4]));
    assert!(sa["updates"].as_u64().unwrap() > 0, "{sa}");
    assert_eq!(sa["stop_reason"], "episode count reached");
    assert_eq!(sa["complete"], true);
    // actor_best.advw is the actor of the best evaluation (success, then return; the first
    // of equals), the one summary.json names.
    let evals: Vec<serde_json::Value> = std::fs::read_to_string(a.join("eval.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let key = |e: &serde_json::Value| {
        (
            e["success_rate"].as_f64().unwrap(),
            e["return_mean"].as_f64().unwrap(),
        )
    };
    let best = evals
        .iter()
        .reduce(|b, e| if key(e) > key(b) { e } else { b })
        .unwrap();
    assert_eq!(sa["best_eval_episodes"], best["train_episodes"], "{sa}");
    let blob = std::fs::read(a.join("actor_best.advw")).unwrap();
    let actor = advice_policy::actor::Actor::from_blob(&blob).unwrap();
    assert_eq!(
        actor.version(),
        best["policy_version"].as_u64().unwrap(),
        "actor_best.advw is not the evaluated policy"
    );
    // On the simulated clock the loop waits for no time: no timing in the summary.
    assert!(sa.get("timing").is_none(), "{sa}");
    let strip = |mut v: serde_json::Value| {
        v.as_object_mut().unwrap().remove("wall_seconds");
        v
    };
    assert_eq!(strip(sa.clone()), strip(sb), "same seed, different summary");
    // Not only the summary: every loss the learner logged is the same.
    let la = losses(&a);
    assert!(!la.is_empty());
    assert_eq!(la, losses(&b));
    assert_eq!(sa["seed"], 7);
    // And the comparison can tell runs apart: `--seed 8` trains differently.
    let mut other = tiny("gan", 4, &[]);
    other.extend(["--seed".to_string(), "8".into()]);
    let o = train(&other, &c);
    assert!(o.status.success(), "{}", text(&o));
    assert_ne!(la, losses(&c));
    assert_ne!(strip(summary(&c)), strip(summary(&a)));
    // The potential of the run drives the greedy-Phi rollout, on its own task only.
    let phi = a.join("potential");
    let o = common::advice(&[
        "rollout",
        "--task",
        "peg2d",
        "--potential",
        phi.to_str().unwrap(),
        "--episodes",
        "1",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let line = String::from_utf8_lossy(&o.stdout);
    let r: serde_json::Value = serde_json::from_str(line.trim()).unwrap();
    let rate = r["success_rate"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&rate), "{r}");
    assert!(text(&o).contains("episode 0: (-0.150"), "{}", text(&o));
    let o = common::advice(&[
        "rollout",
        "--task",
        "peg_insertion",
        "--potential",
        phi.to_str().unwrap(),
    ]);
    assert!(!o.status.success(), "a peg2d potential on peg_insertion");
    assert!(text(&o).contains("potential.safetensors"), "{}", text(&o));
    // `advice values`: the run's critic and potential along its actor's own episodes.
    let csv = a.join("values.csv");
    let o = common::advice(&[
        "values",
        "--run",
        a.to_str().unwrap(),
        "--episodes",
        "2",
        "--out",
        csv.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let lines: Vec<serde_json::Value> = String::from_utf8_lossy(&o.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 2);
    let table = std::fs::read_to_string(&csv).unwrap();
    let mut rows = table.lines();
    let head: Vec<&str> = rows.next().unwrap().split(',').collect();
    let rows: Vec<Vec<f64>> = rows
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect();
    assert_eq!(rows.len(), 2 * 40, "two peg2d episodes of 40 steps");
    let col = |name: &str| head.iter().position(|h| *h == name).unwrap();
    let (obs, act) = (col("obs.0"), col("action.0"));
    let (n, m) = (act - obs, 2);
    // The actions are those of the run's published actor (the real-time network, not the
    // learner's), and Phi is the potential's own value at the pair.
    let mut actor =
        advice_policy::actor::Actor::from_blob(&std::fs::read(a.join("actor.advw")).unwrap())
            .unwrap();
    let phi_net = advice_runtime::learn::potential::LoadedPotential::load(&phi, n, m).unwrap();
    for r in &rows {
        let mut expect = [0.0; 2];
        actor.forward(&r[obs..obs + n], &mut expect);
        for k in 0..m {
            assert!(
                (r[act + k] - expect[k]).abs() < 1e-4,
                "action {k}: {} against the actor's {}",
                r[act + k],
                expect[k]
            );
        }
        let o: Vec<f32> = r[obs..obs + n].iter().map(|&v| v as f32).collect();
        let x: Vec<f32> = r[act..act + m].iter().map(|&v| v as f32).collect();
        let p = advice_policy::td3::Potential::values(&phi_net, &o, &x, n, m)[0] as f64;
        assert!(
            (r[col("phi")] - p).abs() < 1e-3 * p.abs().max(1.0),
            "phi {} against {p}",
            r[col("phi")]
        );
        // Without a fade the critic's weight is 1: U = Q1 + Phi.
        assert!((r[col("u")] - r[col("q1")] - r[col("phi")]).abs() < 1e-3);
    }
    for (e, line) in lines.iter().enumerate() {
        let last = &rows[40 * e + 39];
        assert_eq!(line["episode"], e as u64);
        assert!(
            (line["last"]["q1"].as_f64().unwrap() - last[col("q1")]).abs() < 1e-4,
            "{line}"
        );
        let scan = line["scan"].as_array().unwrap();
        assert_eq!(scan.len(), m);
        for axis in scan {
            // The actor's own value is one of the candidates: the best gains nothing or more.
            assert!(axis["u_gain"].as_f64().unwrap() >= 0.0, "{axis}");
            assert!(axis["best_u"].as_f64().unwrap().abs() <= 1.0, "{axis}");
        }
    }
    // A folder that is not a run: refused, naming what is missing.
    let o = common::advice(&["values", "--run", c.join("potential").to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(text(&o).contains("learn.safetensors"), "{}", text(&o));
    // The snapshot reruns as a config: `advice config show` accepts it.
    let o = common::advice(&[
        "config",
        "show",
        "--config",
        a.join("config.toml").to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
}

#[test]
fn train_refuses_a_folder_that_holds_a_run() {
    let dir = temp("train-occupied");
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("summary.json"), "precious").unwrap();
    let o = train(&tiny("td3", 2, &[]), &dir);
    assert!(!o.status.success());
    assert!(text(&o).contains("already holds a run"), "{}", text(&o));
    assert_eq!(
        std::fs::read_to_string(dir.join("summary.json")).unwrap(),
        "precious"
    );
}

/// Pids of processes whose command line contains all of `parts`.
fn pids_with(parts: &[&str]) -> Vec<i32> {
    let mut pids = Vec::new();
    for entry in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<i32>() else {
            continue;
        };
        let Ok(cmd) = std::fs::read(entry.path().join("cmdline")) else {
            continue;
        };
        let cmd = String::from_utf8_lossy(&cmd).replace('\0', " ");
        if parts.iter().all(|p| cmd.contains(p)) {
            pids.push(pid);
        }
    }
    pids
}

#[test]
fn train_finishes_when_the_learner_is_killed_mid_run() {
    let dir = temp("train-kill");
    let child = Command::new(binary())
        .args(tiny("td3", 16, &["control.eval_every=4"]))
        .arg("--out")
        .arg(&dir)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let config = dir.join("config.toml").display().to_string();
    // Wait for a few episodes of training, then kill the learner with SIGKILL.
    let start = Instant::now();
    let killed = loop {
        let episodes = std::fs::read_to_string(dir.join("learn.jsonl"))
            .map(|t| t.lines().filter(|l| l.contains("\"episode\"")).count())
            .unwrap_or(0);
        if episodes >= 5 {
            let pids = pids_with(&["learn", "--config", &config]);
            assert_eq!(pids.len(), 1, "one learner expected: {pids:?}");
            // SAFETY: kill(2) on a pid read from /proc.
            assert_eq!(unsafe { libc_kill(pids[0], 9) }, 0);
            break pids[0];
        }
        assert!(
            start.elapsed() < Duration::from_secs(120),
            "the run did not start training"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    let o = child.wait_with_output().unwrap();
    assert!(o.status.success(), "{}", text(&o));
    let s = summary(&dir);
    assert_eq!(s["learner_restarts"], 1, "{s}");
    assert_eq!(s["episodes"], 16, "{s}");
    assert_eq!(s["eval"]["episodes"], serde_json::json!([4, 8, 12, 16]));
    assert!(text(&o).contains("restarting it"), "{}", text(&o));
    // The second learner resumed: it loaded the logged transitions and the checkpoint.
    let log = std::fs::read_to_string(dir.join("learn.jsonl")).unwrap();
    assert!(log.contains("charts/replay_loaded"), "{log}");
    assert!(pids_with(&["learn", "--config", &config]).is_empty());
    let _ = killed;
}

/// Per training episode, what the learner printed: (return, critic loss, Q mean, updates).
fn learner_lines(dir: &Path) -> std::collections::BTreeMap<u64, (f64, f64, f64, u64)> {
    std::fs::read_to_string(dir.join("learn.jsonl"))
        .unwrap()
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter_map(|v| {
            Some((
                v["episode"].as_u64()?,
                (
                    v["charts/return"].as_f64()?,
                    v["losses/critic"].as_f64().unwrap_or(f64::NAN),
                    v["charts/q_mean"].as_f64().unwrap_or(f64::NAN),
                    v["charts/updates"].as_u64()?,
                ),
            ))
        })
        .collect()
}

/// The summary without the fields a resumption changes by design.
fn comparable(mut s: serde_json::Value) -> serde_json::Value {
    let o = s.as_object_mut().unwrap();
    for k in ["wall_seconds", "resumed", "resumed_how"] {
        o.remove(k);
    }
    s
}

#[test]
fn a_run_killed_three_ways_resumes_to_the_unbroken_runs_result() {
    let root = temp("train-resume");
    std::fs::create_dir_all(&root).unwrap();
    // The log flushed every 0.1 s: the runs are killed a few episodes in, well under a
    // second, and the default 1 s could leave a killed run's log without one finished episode
    // (a case of its own: `Schedule::resumed` with none starts over).
    let args = tiny(
        "td3",
        12,
        &[
            "control.eval_every=4",
            "learn.updates_per_episode=8",
            "log.flush_seconds=0.1",
        ],
    );
    let unbroken = root.join("unbroken");
    let o = train(&args, &unbroken);
    assert!(o.status.success(), "{}", text(&o));
    let reference = summary(&unbroken);
    assert_eq!(reference["episodes"], 12);
    let reference_lines = learner_lines(&unbroken);
    assert_eq!(reference_lines.len(), 12);
    // (name, what is killed, signal, after how many episodes the learner printed)
    for (name, target, signal, at) in [
        ("control", "control", 9, 5),
        ("supervisor", "supervisor", 9, 6),
        ("interrupt", "supervisor", 2, 7),
    ] {
        let dir = root.join(name);
        let stderr = std::fs::File::create(root.join(format!("{name}.txt"))).unwrap();
        let mut child = Command::new(binary())
            .args(&args)
            .arg("--out")
            .arg(&dir)
            .stdout(Stdio::null())
            .stderr(stderr)
            .spawn()
            .unwrap();
        let config = dir.join("config.toml").display().to_string();
        let start = Instant::now();
        loop {
            let episodes = std::fs::read_to_string(dir.join("learn.jsonl"))
                .map(|t| t.lines().filter(|l| l.contains("\"episode\"")).count())
                .unwrap_or(0);
            if episodes >= at {
                break;
            }
            assert!(
                start.elapsed() < Duration::from_secs(180),
                "{name}: the run did not get to episode {at}"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
        let pid = if target == "control" {
            let pids = pids_with(&[&format!(" control --config {config}")]);
            assert_eq!(
                pids.len(),
                1,
                "{name}: one control process expected: {pids:?}"
            );
            pids[0]
        } else {
            child.id() as i32
        };
        // SAFETY: kill(2) on a pid of this test's own processes.
        assert_eq!(unsafe { libc_kill(pid, signal) }, 0);
        let status = child.wait().unwrap();
        // Whatever died, nothing of the run goes on by itself (the children of a killed
        // supervisor get SIGTERM and stop).
        let gone = Instant::now();
        while !pids_with(&["--config", &config]).is_empty() {
            assert!(
                gone.elapsed() < Duration::from_secs(60),
                "{name}: processes of the run outlived it: {:?}",
                pids_with(&["--config", &config])
            );
            std::thread::sleep(Duration::from_millis(50));
        }
        let first = std::fs::read_to_string(root.join(format!("{name}.txt"))).unwrap();
        assert!(
            !first.contains("panicked"),
            "{name}: a process panicked ({status}): {first}"
        );
        let o = Command::new(binary())
            .args(["train", "--resume"])
            .arg(&dir)
            .output()
            .unwrap();
        assert!(o.status.success(), "{name}: {}", text(&o));
        assert!(text(&o).contains("resuming"), "{name}: {}", text(&o));
        let resumed = summary(&dir);
        // Lockstep simulation: the learner replayed every finished episode and the control
        // process continued the noise streams, so only the resumption's own fields differ.
        assert_eq!(
            comparable(resumed.clone()),
            comparable(reference.clone()),
            "{name}: the resumed run's summary"
        );
        assert_eq!(resumed["resumed_how"], "exact", "{name}");
        let at_episode = resumed["resumed"][0].as_u64().unwrap();
        assert!(
            (1..12).contains(&at_episode),
            "{name}: resumed after {at_episode} episodes"
        );
        assert_eq!(
            std::fs::read_to_string(dir.join("eval.jsonl")).unwrap(),
            std::fs::read_to_string(unbroken.join("eval.jsonl")).unwrap(),
            "{name}: evaluations"
        );
        // Every learner line both runs printed is the same, bit for bit (a killed supervisor
        // may not have copied the last lines its learner printed).
        let lines = learner_lines(&dir);
        assert!(lines.len() >= 10, "{name}: {} learner lines", lines.len());
        for (episode, values) in &lines {
            assert_eq!(
                Some(values),
                reference_lines.get(episode),
                "{name}: the learner after episode {episode}"
            );
        }
        // The log holds every training episode once, across the two processes' files.
        let o = Command::new(binary())
            .args(["log", "episodes", "--json"])
            .arg(dir.join("log"))
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", text(&o));
        let train: Vec<u64> = String::from_utf8_lossy(&o.stdout)
            .lines()
            .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
            .filter(|v| v["kind"] == "train")
            .filter_map(|v| v["episode"].as_u64())
            .collect();
        assert_eq!(train, (0..12).collect::<Vec<u64>>(), "{name}");
        assert!(dir.join("log/control.r1.mcap").exists(), "{name}");
    }
    // A finished run has nothing to resume.
    let o = Command::new(binary())
        .args(["train", "--resume"])
        .arg(&unbroken)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("nothing to resume"), "{}", text(&o));
    assert_eq!(summary(&unbroken), reference);
}

unsafe extern "C" {
    #[link_name = "kill"]
    fn libc_kill(pid: i32, sig: i32) -> i32;
}

fn study_file(dir: &Path) -> PathBuf {
    let path = dir.join("study.toml");
    std::fs::create_dir_all(dir).unwrap();
    std::fs::write(
        &path,
        r#"
name = "tiny"
title = "tiny study"
task = "peg2d"
seeds = [1, 2]
parallel = 2
set = ["train.episodes=2", "train.demo_episodes=3", "control.eval_every=1",
       "control.eval_episodes=2", "learn.warmup=40", "learn.updates_per_episode=3",
       "learn.td3.hidden=[16, 16]", "learn.td3.pretrain_steps=5", "log.state_every=50"]
quick = ["potential.flow.hidden=16", "potential.flow.layers=2", "potential.flow.steps=10"]

[[methods]]
key = "td3"
label = "TD3"
set = ['train.method="td3"']

[[methods]]
key = "flow"
label = "flow shaping"
set = ['train.method="flow"']
"#,
    )
    .unwrap();
    path
}

#[test]
fn experiment_runs_every_method_and_seed_then_resumes() {
    let dir = temp("experiment");
    let study = study_file(&dir);
    let out = dir.join("out");
    // An unfinished run folder is set aside, not overwritten.
    std::fs::create_dir_all(out.join("td3/seed2")).unwrap();
    std::fs::write(out.join("td3/seed2/partial.txt"), "keep me").unwrap();
    let run = || {
        Command::new(binary())
            .args(["experiment", study.to_str().unwrap(), "--quick", "--out"])
            .arg(&out)
            .output()
            .unwrap()
    };
    let o = run();
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("4 to run"), "{}", text(&o));
    for m in ["td3", "flow"] {
        for s in [1, 2] {
            let sm = summary(&out.join(m).join(format!("seed{s}")));
            assert_eq!(sm["seed"], s);
            assert_eq!(sm["eval"]["episodes"], serde_json::json!([1, 2]));
        }
    }
    assert_eq!(
        std::fs::read_to_string(out.join("td3/seed2.incomplete-1/partial.txt")).unwrap(),
        "keep me"
    );
    let md = std::fs::read_to_string(out.join("results.md")).unwrap();
    assert!(md.contains("| TD3 | 2 |"), "{md}");
    assert!(md.contains("| flow shaping | 2 |"), "{md}");
    assert!(out.join("tiny.png").exists());
    let results: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap()).unwrap();
    assert_eq!(results[0]["seeds"], serde_json::json!([1, 2]));
    // Everything finished: a second call runs nothing and rewrites the same table.
    let o = run();
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("0 to run"), "{}", text(&o));
    assert_eq!(std::fs::read_to_string(out.join("results.md")).unwrap(), md);
    // A method whose settings changed since it ran is run again; the old runs are kept.
    let old = std::fs::read_to_string(&study).unwrap();
    std::fs::write(
        &study,
        old.replace(
            "set = ['train.method=\"flow\"']",
            "set = ['train.method=\"flow\"', \"potential.flow.scale=2\"]",
        ),
    )
    .unwrap();
    let o = run();
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("2 to run"), "{}", text(&o));
    assert!(
        text(&o).contains("flow seed 1: `potential.flow.scale` = 3.0 is now 2.0"),
        "{}",
        text(&o)
    );
    for s in [1, 2] {
        let stale = out.join(format!("flow/seed{s}.stale-1"));
        assert_eq!(summary(&stale)["seed"], s);
        let settings = std::fs::read_to_string(out.join(format!("flow/seed{s}/settings.toml")));
        assert!(settings.unwrap().contains("scale = 2.0"));
    }
    assert!(!out.join("td3/seed1.stale-1").exists());
    // An unfinished run that started with the study's settings is resumed, not run again.
    let before = summary(&out.join("td3/seed1"));
    std::fs::remove_file(out.join("td3/seed1/summary.json")).unwrap();
    let o = run();
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("1 to run"), "{}", text(&o));
    assert!(text(&o).contains("resume  td3 seed 1"), "{}", text(&o));
    assert!(!out.join("td3/seed1.incomplete-1").exists());
    let after = summary(&out.join("td3/seed1"));
    assert_eq!(after["resumed"], serde_json::json!([2]), "{after}");
    assert_eq!(comparable(after), comparable(before));
}

#[test]
fn experiment_refuses_a_malformed_study_naming_the_file() {
    let dir = temp("experiment-bad");
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("bad.toml");
    std::fs::write(
        &path,
        "name = \"x\"\ntitle = \"x\"\ntask = \"peg2d\"\nseeds = []\nmethods = []\n",
    )
    .unwrap();
    let o = common::advice(&["experiment", path.to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(text(&o).contains("bad.toml"), "{}", text(&o));
    assert!(text(&o).contains("at least one method"), "{}", text(&o));
}

#[test]
fn gail_trains_a_discriminator_and_the_policy_on_its_reward() {
    let dir = temp("train-gail");
    let o = train(&tiny("gail", 3, &["control.eval_every=3"]), &dir);
    assert!(o.status.success(), "{}", text(&o));
    let metrics: Vec<serde_json::Value> = std::fs::read_to_string(dir.join("learn.jsonl"))
        .unwrap()
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .filter(|v: &serde_json::Value| v.get("episode").is_some())
        .collect();
    let trained: Vec<f64> = metrics
        .iter()
        .filter_map(|v| v["losses/discriminator"].as_f64())
        .collect();
    assert!(!trained.is_empty(), "no discriminator steps: {metrics:?}");
    assert!(trained.iter().all(|l| l.is_finite() && *l > 0.0));
    // The reward the critic saw is the discriminator's (positive), not the task's (-1 or 0).
    let reward = metrics
        .iter()
        .rev()
        .find_map(|v| v["charts/gail_reward_mean"].as_f64())
        .unwrap();
    assert!(reward > 0.0, "{reward}");
    assert_eq!(summary(&dir)["method"], "gail");
}

#[test]
fn every_study_of_the_repository_resolves_to_valid_configs() {
    let dir = common::workspace().join("configs/experiments");
    let mut studies = 0;
    for entry in std::fs::read_dir(&dir).unwrap().flatten() {
        let study = advice_runtime::cli::experiment::Study::load(&entry.path()).unwrap();
        for quick in [false, true] {
            for m in &study.methods {
                let mut sets = study.set.clone();
                if quick {
                    sets.extend(study.quick.iter().cloned());
                }
                sets.extend(m.set.iter().cloned());
                advice_runtime::cli::config::load(Some(&study.task), None, &sets).unwrap_or_else(
                    |e| panic!("{}: method {}: {e}", entry.path().display(), m.key),
                );
            }
        }
        studies += 1;
    }
    assert!(studies >= 4, "{studies} studies in {}", dir.display());
}

/// The learner's metric lines (those of an episode).
fn metric_lines(dir: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(dir.join("learn.jsonl"))
        .unwrap()
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|v| v.get("episode").is_some())
        .collect()
}

/// The `summary:` line a control process printed into `file`.
fn control_summary(file: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(file).unwrap();
    let line = text
        .lines()
        .rev()
        .find_map(|l| l.strip_prefix("summary: "))
        .unwrap_or_else(|| panic!("no summary in {}:\n{text}", file.display()));
    serde_json::from_str(line).unwrap()
}

#[test]
fn four_control_processes_feed_one_learner_and_follow_its_policy() {
    four_actors(false);
}

#[test]
fn four_control_processes_feed_one_learner_behind_the_zenoh_bridge() {
    four_actors(true);
}

/// Four actors and one learner, over iceoryx2 or (`bridge`) with the learner behind the Zenoh
/// bridge pair on loopback.
fn four_actors(bridge: bool) {
    let dir = temp(if bridge {
        "train-actors-bridge"
    } else {
        "train-actors"
    });
    let mut args = tiny("td3", 12, &[]);
    args.extend(["--actors".to_string(), "4".into()]);
    if bridge {
        args.push("--bridge".into());
    }
    let o = train(&args, &dir);
    assert!(o.status.success(), "{}", text(&o));
    let s = summary(&dir);
    assert_eq!(s["actors"], 4);
    assert_eq!(s["episodes"], 12);
    assert_eq!(s["complete"], true, "{s}");
    // Every actor ran its share and published every transition; the learner received every
    // one of them, per actor, with no gaps.
    let steps = 40; // peg2d's episode length
    let metrics = metric_lines(&dir);
    assert_eq!(
        metrics.len(),
        12,
        "one learner line per episode of every actor"
    );
    let last = metrics.last().unwrap();
    assert_eq!(last["charts/actors"], 4);
    assert_eq!(last["charts/transitions_missed"], 0);
    assert_eq!(last["charts/transitions_refused"], 0);
    let mut seen_actors = std::collections::BTreeSet::new();
    for m in &metrics {
        seen_actors.insert(m["charts/actor"].as_u64().unwrap());
    }
    assert_eq!(seen_actors.len(), 4, "episodes of every actor trained");
    let mut published = 0;
    let mut newest = 0;
    for k in 0..4u64 {
        let file = if k == 0 {
            dir.join("control.txt")
        } else {
            dir.join(format!("control-actor{k}.txt"))
        };
        let c = control_summary(&file);
        assert_eq!(c["actor_id"], k);
        assert_eq!(c["episodes"], 3, "actor {k} ran its share");
        assert_eq!(
            last["charts/transitions_by_actor"][k.to_string()],
            3 * steps,
            "actor {k}'s transitions, all received"
        );
        assert_eq!(last["charts/transitions_missed_by_actor"][k.to_string()], 0);
        published += c["transitions_published"].as_u64().unwrap();
        // Each followed the one policy stream: it took weights, of versions the learner sent.
        assert!(
            c["policies_accepted"].as_u64().unwrap() > 0,
            "actor {k}: {c}"
        );
        let version = c["policy_version"].as_u64().unwrap();
        assert!(version <= last["charts/policy_version"].as_u64().unwrap());
        newest = newest.max(version);
        if k > 0 {
            assert!(
                dir.join(format!("log-actor{k}/control.mcap")).exists(),
                "actor {k}'s own log"
            );
        }
    }
    assert_eq!(published, 12 * steps);
    assert_eq!(last["charts/replay"], 12 * steps);
    // The first actor waited for a newer version after each of its three episodes and before
    // its last evaluation: its versions came from the learner's stream over all actors.
    assert!(
        newest >= 4,
        "the actors ended on the learner's versions: {newest}"
    );
    // Evaluations ran on the first actor only, at the learner's episode counts.
    let evals: Vec<serde_json::Value> = std::fs::read_to_string(dir.join("eval.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert!(!evals.is_empty());
    let curve = s["eval"]["episodes"].as_array().unwrap();
    assert_eq!(curve.len(), evals.len());
    for (x, e) in curve.iter().zip(&evals) {
        assert_eq!(x, &e["policy_version"]);
    }
    if bridge {
        for side in ["robot", "learner"] {
            let log = std::fs::read_to_string(dir.join(format!("bridge-{side}.txt"))).unwrap();
            let line = log
                .lines()
                .find_map(|l| l.strip_prefix("bridge summary: "))
                .unwrap_or_else(|| panic!("{log}"));
            let b: serde_json::Value = serde_json::from_str(line).unwrap();
            assert_eq!(b["transitions"], 12 * steps, "{side}: {b}");
            assert_eq!(b["episodes"], 12, "{side}: {b}");
            assert_eq!(b["refused_duplicate"], 0, "{side}: {b}");
            assert_eq!(
                b["upstream_missed"],
                serde_json::json!([0, 0]),
                "{side}: {b}"
            );
        }
    }
}

#[test]
fn a_second_control_process_with_the_same_actor_id_is_refused() {
    let run = format!("dup-actor-{}", std::process::id());
    let start = |log: &str| {
        Command::new(binary())
            .args(["control", "--task", "peg2d"])
            .args(["--set", &format!("control.run=\"{run}\"")])
            .args(["--set", "control.clock=\"wall\""])
            .args(["--set", "control.duration=8.0"])
            .args(["--set", "control.actor_id=2"])
            .args([
                "--set",
                &format!("control.log_dir=\"{}\"", temp(log).display()),
            ])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    };
    let first = start("dup-a");
    // The second starts once the first runs (its log file exists: it has its services).
    let started = Instant::now();
    while !temp("dup-a").join("control.mcap").exists() {
        assert!(
            started.elapsed() < Duration::from_secs(60),
            "the first never started"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let second = start("dup-b").wait_with_output().unwrap();
    let first = first.wait_with_output().unwrap();
    assert!(first.status.success(), "{}", text(&first));
    assert!(
        !second.status.success(),
        "the duplicate ran: {}",
        text(&second)
    );
    let err = text(&second);
    assert!(
        err.contains("control.actor_id") && err.contains("actor 2"),
        "{err}"
    );
    assert!(
        !temp("dup-b").join("control.mcap").exists(),
        "the refused process wrote no log"
    );
}
