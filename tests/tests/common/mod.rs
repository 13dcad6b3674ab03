//! Helpers shared by the end-to-end tests.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The `advice` binary built beside this test (`cargo test --workspace` builds it), or
/// `$ADVICE_BIN`.
pub fn binary() -> PathBuf {
    if let Some(bin) = std::env::var_os("ADVICE_BIN") {
        return bin.into();
    }
    let exe = std::env::current_exe().unwrap();
    let bin = exe.parent().and_then(Path::parent).unwrap().join("advice");
    assert!(
        bin.exists(),
        "{} is missing: run `cargo test --workspace` (or set ADVICE_BIN)",
        bin.display()
    );
    bin
}

/// Runs `advice args...` to completion.
pub fn advice(args: &[&str]) -> Output {
    Command::new(binary())
        .args(args)
        .output()
        .expect("run advice")
}

/// The workspace root.
pub fn workspace() -> PathBuf {
    // Cargo sets CARGO_MANIFEST_DIR for the test process too; prefer it to the compile-time
    // value, which is stale when a target directory is shared between two checkouts.
    std::env::var_os("CARGO_MANIFEST_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")))
        .parent()
        .unwrap()
        .to_path_buf()
}

/// The Python with pinocchio and mcap (`.ci/test` sets `ADVICE_PYTHON`).
pub fn python() -> PathBuf {
    std::env::var_os("ADVICE_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| workspace().join(".venv/bin/python"))
}

/// `tests/python/check_mcap.py FILE`: the Python `mcap` reader's report on every message of
/// the file (it fails the test if any does not decode against its schema).
pub fn check_mcap(file: &Path) -> serde_json::Value {
    let check = Command::new(python())
        .arg(workspace().join("tests/python/check_mcap.py"))
        .arg(file)
        .output()
        .expect("run python");
    assert!(check.status.success(), "{}", text(&check));
    serde_json::from_slice(&check.stdout).unwrap()
}

/// The `ws://...` address in a line the live view prints at start.
pub fn ws_url(line: &str) -> Option<String> {
    let at = line.find("ws://")?;
    line[at..].split_whitespace().next().map(str::to_string)
}

/// A path in this test process's temporary folder (the same one for the same name). The folder
/// starts empty: what an earlier process of the same id left there is removed first.
pub fn temp(name: &str) -> PathBuf {
    static FRESH: std::sync::Once = std::sync::Once::new();
    let dir = std::env::temp_dir().join(format!("advice-e2e-{}", std::process::id()));
    FRESH.call_once(|| {
        let _ = std::fs::remove_dir_all(&dir);
    });
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

/// Stdout and stderr of a finished command.
pub fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// The `summary: {...}` line `advice control` prints at the end.
pub fn summary(stdout: &str) -> serde_json::Value {
    let line = stdout
        .lines()
        .find_map(|l| l.strip_prefix("summary: "))
        .unwrap_or_else(|| panic!("no summary in\n{stdout}"));
    serde_json::from_str(line).unwrap()
}

/// A tiny peg2d run: small networks, few steps; `extra` are more `--set`s.
pub fn tiny(method: &str, episodes: u64, extra: &[&str]) -> Vec<String> {
    let mut sets = vec![
        format!("train.method=\"{method}\""),
        format!("train.episodes={episodes}"),
        "train.demo_episodes=3".into(),
        "control.eval_every=2".into(),
        "control.eval_episodes=2".into(),
        "learn.warmup=40".into(),
        "learn.updates_per_episode=5".into(),
        "learn.td3.hidden=[16, 16]".into(),
        "learn.td3.pretrain_steps=10".into(),
        "potential.gan.hidden=[16, 16]".into(),
        "potential.gan.steps=10".into(),
        "potential.flow.hidden=16".into(),
        "potential.flow.layers=2".into(),
        "potential.flow.steps=10".into(),
        "log.state_every=20".into(),
    ];
    sets.extend(extra.iter().map(|s| s.to_string()));
    let mut args = vec!["train".to_string(), "--task".into(), "peg2d".into()];
    for s in sets {
        args.push("--set".into());
        args.push(s);
    }
    args
}

/// `advice ARGS --out OUT` to completion.
pub fn train(args: &[String], out: &Path) -> std::process::Output {
    Command::new(binary())
        .args(args)
        .arg("--out")
        .arg(out)
        .output()
        .expect("run advice train")
}

/// A run folder's `summary.json`.
pub fn summary_json(dir: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(dir.join("summary.json"))
        .unwrap_or_else(|e| panic!("{}: {e}", dir.join("summary.json").display()));
    serde_json::from_str(&text).unwrap()
}

/// The CPUs of a `Cpus_allowed_list` ("0", "0-3", "0,2-3").
pub fn cpu_list(list: &str) -> Vec<usize> {
    list.split(',')
        .filter(|p| !p.is_empty())
        .flat_map(|p| match p.split_once('-') {
            Some((a, b)) => (a.parse().unwrap()..=b.parse().unwrap()).collect::<Vec<usize>>(),
            None => vec![p.parse().unwrap()],
        })
        .collect()
}

/// Each thread of process `pid`: its name, its scheduling policy (`/proc/.../sched`: "0"
/// normal, "1" `SCHED_FIFO`) and the CPUs it may run on.
pub fn threads(pid: u32) -> Vec<(String, String, Vec<usize>)> {
    let mut threads = Vec::new();
    for task in std::fs::read_dir(format!("/proc/{pid}/task")).unwrap() {
        let task = task.unwrap().path();
        let read = |f: &str| std::fs::read_to_string(task.join(f)).unwrap_or_default();
        let policy = read("sched")
            .lines()
            .find(|l| l.starts_with("policy"))
            .and_then(|l| l.split(':').nth(1))
            .map(|p| p.trim().to_string())
            .unwrap_or_default();
        let allowed = read("status")
            .lines()
            .find_map(|l| l.strip_prefix("Cpus_allowed_list:"))
            .map(|l| cpu_list(l.trim()))
            .unwrap_or_default();
        threads.push((read("comm").trim().to_string(), policy, allowed));
    }
    threads
}
