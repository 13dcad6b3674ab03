//! The `advice` binary end to end: demonstration files, their independent decoding, and the
//! errors for bad input.

mod common;

use std::process::Command;

use common::{advice, binary, python, temp, text, workspace};

#[test]
fn same_seed_gives_identical_demonstration_files() {
    let (a, b, c) = (temp("a.mcap"), temp("b.mcap"), temp("c.mcap"));
    for (out, seed) in [(&a, "3"), (&b, "3"), (&c, "4")] {
        let o = advice(&[
            "demo",
            "--task",
            "peg2d",
            "--expert",
            "suboptimal",
            "--noise",
            "0.1",
            "--episodes",
            "4",
            "--seed",
            seed,
            "--out",
            out.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", text(&o));
        assert!(text(&o).contains("success rate"));
    }
    let (a, b, c) = (
        std::fs::read(a).unwrap(),
        std::fs::read(b).unwrap(),
        std::fs::read(c).unwrap(),
    );
    assert!(a == b, "same seed, different files");
    assert!(a != c, "different seeds, same file");
}

#[test]
fn demonstration_file_decodes_with_the_python_mcap_reader() {
    let out = temp("pick.mcap");
    let o = advice(&[
        "demo",
        "--task",
        "pick_and_place",
        "--episodes",
        "2",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let check = Command::new(python())
        .arg(workspace().join("tests/python/check_mcap.py"))
        .arg(&out)
        .output()
        .expect("run python");
    assert!(check.status.success(), "{}", text(&check));
    let report: serde_json::Value = serde_json::from_slice(&check.stdout).unwrap();
    assert_eq!(report["topics"]["/demo/step"], 80);
    assert_eq!(report["topics"]["/demo/episode"], 2);
    assert_eq!(report["metadata"][0], "advice.demo");
    // And the Rust reader agrees.
    let demos = advice_runtime::tasks::demo::read(&out).unwrap();
    assert_eq!(demos.steps.len(), 80);
    assert_eq!(demos.meta["task"], "pick_and_place");
    assert_eq!(demos.steps[0].obs.len(), 16);
}

#[test]
fn bad_input_is_a_clear_error_with_a_non_zero_exit() {
    let bad_urdf = temp("bad.urdf");
    std::fs::write(
        &bad_urdf,
        advice_urdf::PANDA_URDF.replacen(
            "<parent link=\"panda_link3\"/>",
            "<parent link=\"nowhere\"/>",
            1,
        ),
    )
    .unwrap();
    let urdf_set = format!("sim.urdf={}", bad_urdf.display());
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (
            vec!["demo", "--episodes", "1", "--set", &urdf_set],
            "unknown parent link `nowhere`",
        ),
        (vec!["demo", "--task", "peg3d"], "unknown task `peg3d`"),
        (
            vec!["demo", "--set", "task.speed=1"],
            "unknown key `task.speed`",
        ),
        (
            vec!["demo", "--set", "task.episode_steps=0"],
            "allowed [1, 100000]",
        ),
        (
            vec!["demo", "--set", "sim.dt=0.5"],
            "`sim.dt` = 0.5 is out of range",
        ),
        (
            vec![
                "demo",
                "--episodes",
                "1",
                "--out",
                "/nonexistent/dir/demos.mcap",
            ],
            "output directory /nonexistent/dir does not exist",
        ),
        (
            vec!["demo", "--task", "peg_insertion", "--expert", "suboptimal"],
            "suboptimal",
        ),
    ];
    for (args, expected) in cases {
        let o = advice(&args);
        let t = text(&o);
        assert!(!o.status.success(), "{args:?} succeeded");
        assert!(
            t.contains(expected),
            "{args:?}: expected `{expected}` in\n{t}"
        );
        assert!(!t.contains("panicked"), "{args:?} panicked:\n{t}");
    }
}

#[test]
fn a_failed_recording_leaves_an_existing_file_untouched() {
    let out = temp("keep.mcap");
    std::fs::write(&out, b"precious").unwrap();
    let bad = format!("sim.urdf={}", temp("missing.urdf").display());
    let o = advice(&[
        "demo",
        "--episodes",
        "1",
        "--set",
        &bad,
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert_eq!(std::fs::read(&out).unwrap(), b"precious");
}

#[test]
fn demo_reader_refuses_truncated_and_foreign_files() {
    let out = temp("trunc.mcap");
    let o = advice(&[
        "demo",
        "--task",
        "peg2d",
        "--episodes",
        "1",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let bytes = std::fs::read(&out).unwrap();
    std::fs::write(&out, &bytes[..bytes.len() / 2]).unwrap();
    assert!(advice_runtime::tasks::demo::read(&out).is_err());
    std::fs::write(&out, b"not an mcap file").unwrap();
    let err = advice_runtime::tasks::demo::read(&out)
        .unwrap_err()
        .to_string();
    assert!(err.contains(out.to_str().unwrap()), "{err}");
}

#[test]
fn help_documents_every_option() {
    let t = text(&advice(&["demo", "--help"]));
    for option in [
        "--task",
        "--config",
        "--set",
        "--expert",
        "--noise",
        "--episodes",
        "--seed",
        "--out",
    ] {
        assert!(t.contains(option), "demo --help lacks {option}");
    }
}

#[test]
fn bench_learn_runs_the_pytorch_update_beside_its_own_or_says_why_not() {
    let bench = |python: &str| {
        advice(&[
            "bench",
            "learn",
            "--hidden",
            "8,8",
            "--batch",
            "16",
            "--updates",
            "3",
            "--torch",
            python,
        ])
    };
    // A Python that is not there: the burn numbers, then an error naming it.
    let o = bench("/nonexistent/python3");
    assert!(!o.status.success());
    assert!(text(&o).contains("without shaping:"), "{}", text(&o));
    assert!(
        text(&o).contains("cannot run /nonexistent/python3"),
        "{}",
        text(&o)
    );
    // The tests' Python: it has torch, and the ratio is printed, or it has not, and the error
    // says so.
    let py = python();
    let has_torch = Command::new(&py)
        .args(["-c", "import torch"])
        .output()
        .is_ok_and(|o| o.status.success());
    let o = bench(py.to_str().unwrap());
    if has_torch {
        assert!(o.status.success(), "{}", text(&o));
        assert!(text(&o).contains("advice / PyTorch:"), "{}", text(&o));
    } else {
        assert!(!o.status.success());
        assert!(text(&o).contains("needs torch"), "{}", text(&o));
    }
    // Both learners are timed, and their ratio printed, before any reference.
    assert!(text(&o).contains("advice / burn:"), "{}", text(&o));
}

#[test]
fn bench_compare_tables_what_it_can_and_says_what_is_missing() {
    let o = Command::new(binary())
        .args(["bench", "compare", "--python", "/nonexistent/python3"])
        .args(["--updates", "2", "--episodes", "1"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o));
    let out = text(&o);
    // The burn pairs need no Python: four rows (two sizes, with and without shaping).
    let burn_rows = out
        .lines()
        .filter(|l| l.starts_with("| TD3 update") && l.contains("burn 0.22"))
        .count();
    assert_eq!(burn_rows, 4, "{out}");
    for missing in ["PyTorch", "JAX", "MuJoCo Fetch", "pinocchio"] {
        assert!(
            out.lines()
                .any(|l| l.starts_with("- ") && l.contains(missing) && l.contains("pip install")),
            "{missing} not listed as missing with how to install it:\n{out}"
        );
    }
    assert!(
        !out.contains("| Panda FK"),
        "no pinocchio, no kinematics row:\n{out}"
    );
}

/// The subcommands listed under `Commands:` in a help page.
fn subcommands(help: &str) -> Vec<(String, String)> {
    help.lines()
        .skip_while(|l| !l.starts_with("Commands:"))
        .skip(1)
        .take_while(|l| l.starts_with("  "))
        .filter_map(|l| {
            let l = l.trim();
            let (name, about) = l.split_once(' ')?;
            (name != "help").then(|| (name.to_string(), about.trim().to_string()))
        })
        .collect()
}

#[test]
fn every_help_page_describes_its_own_command() {
    let mut pending = vec![Vec::<String>::new()];
    let mut pages = 0;
    while let Some(path) = pending.pop() {
        let mut args: Vec<&str> = path.iter().map(String::as_str).collect();
        args.push("--help");
        let o = advice(&args);
        assert!(
            o.status.success(),
            "advice {}: {}",
            args.join(" "),
            text(&o)
        );
        let help = String::from_utf8_lossy(&o.stdout).to_string();
        pages += 1;
        let subs = subcommands(&help);
        let mut abouts: Vec<&str> = subs.iter().map(|(_, a)| a.as_str()).collect();
        abouts.sort();
        abouts.dedup();
        assert_eq!(
            abouts.len(),
            subs.len(),
            "two subcommands of `advice {}` share a text: {subs:?}",
            path.join(" ")
        );
        for (name, about) in subs {
            let mut sub = path.clone();
            sub.push(name.clone());
            let o = advice(
                &[
                    sub.iter().map(String::as_str).collect::<Vec<_>>(),
                    vec!["--help"],
                ]
                .concat(),
            );
            let page = String::from_utf8_lossy(&o.stdout).to_string();
            let first = page.lines().next().unwrap_or_default();
            // The page opens with the text its parent lists for it, not another's.
            let listed: String = about.chars().take(40).collect();
            assert!(
                first.starts_with(&listed),
                "`advice {}` --help opens with {first:?}, its parent lists {about:?}",
                sub.join(" ")
            );
            assert!(
                !first.to_lowercase().contains("options every command"),
                "{first}"
            );
            pending.push(sub);
        }
    }
    assert!(pages > 15, "only {pages} help pages found");
}

#[test]
fn a_bad_actor_file_is_refused_naming_it() {
    let bad = temp("bad.advw");
    std::fs::write(&bad, b"ADVW not really").unwrap();
    let set = format!("control.actor=\"{}\"", bad.display());
    let o = advice(&[
        "control",
        "--task",
        "peg2d",
        "--set",
        &set,
        "--set",
        "control.ipc=false",
        "--set",
        "control.episodes=1",
    ]);
    assert!(!o.status.success());
    let t = text(&o);
    assert!(
        t.contains(&format!("control.actor = {}", bad.display())),
        "{t}"
    );
    let missing = format!("control.actor=\"{}\"", temp("none.advw").display());
    let o = advice(&[
        "control",
        "--task",
        "peg2d",
        "--set",
        &missing,
        "--set",
        "control.ipc=false",
    ]);
    assert!(
        !o.status.success() && text(&o).contains("none.advw"),
        "{}",
        text(&o)
    );
}

#[test]
fn log_review_reads_a_rotated_set_as_one_log_with_every_episode() {
    let dir = temp("review-log");
    let o = advice(&[
        "control",
        "--task",
        "peg2d",
        "--set",
        "control.initial_policy=expert",
        "--set",
        "control.episodes=3",
        "--set",
        "control.eval_every=3",
        "--set",
        "control.eval_episodes=2",
        "--set",
        "control.ipc=false",
        "--set",
        &format!("control.log_dir=\"{}\"", dir.display()),
        "--set",
        "log.rotate_bytes=65536",
        "--set",
        "log.flush_seconds=0.01",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(dir.join("control.2.mcap").exists(), "the log rotated");
    // Every episode, training and evaluation, in order, from the folder or the first file.
    for path in [dir.clone(), dir.join("control.mcap")] {
        let o = advice(&["log", "episodes", path.to_str().unwrap(), "--json"]);
        assert!(o.status.success(), "{}", text(&o));
        let rows: Vec<serde_json::Value> = String::from_utf8_lossy(&o.stdout)
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        let kinds: Vec<&str> = rows.iter().map(|r| r["kind"].as_str().unwrap()).collect();
        assert_eq!(kinds, ["train", "train", "train", "eval", "eval"]);
        let index: Vec<u64> = rows
            .iter()
            .map(|r| r["episode"].as_u64().unwrap())
            .collect();
        assert_eq!(index, [0, 1, 2, 0, 1]);
        assert!(
            rows.iter()
                .all(|r| r["steps"] == 40 && r["success"] == true)
        );
        let starts: Vec<f64> = rows.iter().map(|r| r["start"].as_f64().unwrap()).collect();
        assert!(starts.windows(2).all(|w| w[1] > w[0]), "{starts:?}");
        assert!(
            rows.iter()
                .all(|r| r["end"].as_f64().unwrap() > r["start"].as_f64().unwrap())
        );
    }
    let o = advice(&["log", "info", dir.to_str().unwrap()]);
    let t = text(&o);
    assert!(o.status.success(), "{t}");
    assert!(
        t.contains("episodes: 3, success rate 100.0%"),
        "every file's episodes: {t}"
    );
    assert!(
        t.contains("/control/eval_episode          2 messages"),
        "{t}"
    );
}
