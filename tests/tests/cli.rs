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
    let report = common::check_mcap(&out);
    assert_eq!(report["topics"]["/demo/step"], 80);
    assert_eq!(report["topics"]["/demo/episode"], 2);
    assert_eq!(report["metadata"][0], "advice.demo");
    assert_eq!(report["schemas"]["/demo/step"], "advice.DemoStep");
    assert_eq!(report["schemas"]["/demo/episode"], "advice.Episode");
    // And the Rust reader agrees.
    let demos = advice_runtime::tasks::demo::read(&out).unwrap();
    assert_eq!(demos.steps.len(), 80);
    assert_eq!(demos.meta["task"], "pick_and_place");
    assert_eq!(demos.steps[0].obs.len(), 16);
    let first = &report["first"]["/demo/step"][0];
    assert_eq!(
        serde_json::to_value(&demos.steps[0]).unwrap(),
        *first,
        "Python and Rust decode the first step differently"
    );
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

/// Three episodes of `task` by the expert, logged to `name` in files of 64 kB, with `sets`.
fn rotated_expert_log(name: &str, task: &str, sets: &[&str]) -> std::path::PathBuf {
    let dir = temp(name);
    let log_dir = format!("control.log_dir=\"{}\"", dir.display());
    let mut args = vec!["control", "--task", task];
    for set in [
        "control.initial_policy=expert",
        "control.episodes=3",
        "control.ipc=false",
        &log_dir,
        "log.rotate_bytes=65536",
        "log.flush_seconds=0.01",
    ]
    .iter()
    .chain(sets)
    {
        args.extend(["--set", set]);
    }
    let o = advice(&args);
    assert!(o.status.success(), "{}", text(&o));
    dir
}

#[test]
fn log_review_reads_a_rotated_set_as_one_log_with_every_episode() {
    let dir = rotated_expert_log(
        "review-log",
        "peg2d",
        &["control.eval_every=3", "control.eval_episodes=2"],
    );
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
        assert!(
            rows.iter().all(|r| r.get("object_start").is_none()),
            "peg2d has no object"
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

#[test]
fn log_episodes_say_where_the_object_lay_at_each_start() {
    let dir = rotated_expert_log("review-object", "pick_and_place", &[]);
    // Episodes that begin in one file of the rotated set and end in the next.
    assert!(dir.join("control.3.mcap").exists(), "the log rotated");
    let o = advice(&["log", "episodes", dir.to_str().unwrap(), "--json"]);
    assert!(o.status.success(), "{}", text(&o));
    let starts: Vec<[f64; 2]> = String::from_utf8_lossy(&o.stdout)
        .lines()
        .map(|l| {
            let r: serde_json::Value = serde_json::from_str(l).unwrap();
            let p = &r["object_start"];
            [p[0].as_f64().unwrap(), p[1].as_f64().unwrap()]
        })
        .collect();
    assert_eq!(starts.len(), 3);
    // The same place as the first transition of each episode: the TCP plus the object's
    // offset from it (observation columns 0-1 and 7-8).
    let csv = dir.join("transitions.csv");
    let o = advice(&[
        "log",
        "export",
        dir.to_str().unwrap(),
        "--topic",
        "/control/transition",
        "--out",
        csv.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let table = std::fs::read_to_string(&csv).unwrap();
    let mut lines = table.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let (step, obs) = (
        col("step"),
        [col("obs.0"), col("obs.1"), col("obs.7"), col("obs.8")],
    );
    let firsts: Vec<[f64; 2]> = lines
        .map(|l| l.split(',').collect::<Vec<_>>())
        .filter(|f| f[step] == "0")
        .map(|f| {
            let v = obs.map(|i| f[i].parse::<f64>().unwrap());
            [v[0] + v[2], v[1] + v[3]]
        })
        .collect();
    assert_eq!(firsts.len(), 3);
    for (logged, seen) in starts.iter().zip(&firsts) {
        for k in 0..2 {
            assert!(
                (logged[k] - seen[k]).abs() < 1e-3,
                "{starts:?} vs {firsts:?}"
            );
        }
    }
    assert!(
        starts[0] != starts[1] && starts[1] != starts[2],
        "{starts:?}"
    );
    let o = advice(&["log", "episodes", dir.to_str().unwrap()]);
    assert!(text(&o).contains("object x, y (m)"), "{}", text(&o));
}

/// A short peg2d run by the expert, logged (a training episode and an evaluation).
fn expert_log(name: &str) -> std::path::PathBuf {
    let dir = temp(name);
    let o = expert_run(&dir);
    assert!(o.status.success(), "{}", text(&o));
    dir
}

/// `advice control` on peg2d by the expert for two episodes and an evaluation, logged to `dir`.
fn expert_run(dir: &std::path::Path) -> std::process::Output {
    advice(&[
        "control",
        "--task",
        "peg2d",
        "--set",
        "control.initial_policy=expert",
        "--set",
        "control.episodes=2",
        "--set",
        "control.eval_every=2",
        "--set",
        "control.eval_episodes=1",
        "--set",
        "control.ipc=false",
        "--set",
        &format!("control.log_dir=\"{}\"", dir.display()),
    ])
}

#[test]
fn a_new_run_refuses_a_folder_that_holds_a_log_and_leaves_it_as_it_was() {
    let dir = expert_log("log-twice");
    let before: Vec<(std::path::PathBuf, Vec<u8>)> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| {
            let p = e.unwrap().path();
            (p.clone(), std::fs::read(&p).unwrap())
        })
        .collect();
    assert!(!before.is_empty());
    let o = expert_run(&dir);
    assert!(!o.status.success(), "{}", text(&o));
    let t = text(&o);
    assert!(
        t.contains("already holds a log")
            && t.contains("control.mcap")
            && t.contains(&dir.display().to_string()),
        "{t}"
    );
    for (path, bytes) in &before {
        assert_eq!(&std::fs::read(path).unwrap(), bytes, "{}", path.display());
    }
    assert_eq!(std::fs::read_dir(&dir).unwrap().count(), before.len());
}

#[test]
fn a_parquet_export_reads_back_in_pyarrow_with_the_values_the_rust_reader_decodes() {
    let dir = expert_log("export-parquet");
    let file = dir.join("control.mcap");
    for topic in ["/control/transition", "/robot/state", "/control/timing"] {
        let out = temp(&format!("{}.parquet", topic.replace('/', "_")));
        let o = advice(&[
            "log",
            "export",
            dir.to_str().unwrap(),
            "--topic",
            topic,
            "--format",
            "parquet",
            "--out",
            out.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", text(&o));
        let script = "import json, sys, pyarrow.parquet as pq\n\
            t = pq.read_table(sys.argv[1])\n\
            rows = t.to_pylist()\n\
            n = len(rows)\n\
            print(json.dumps({'rows': n, 'columns': t.column_names, 'types': [str(f.type) for f in t.schema], 'sample': {k: rows[k] for k in (0, n // 2, n - 1)}}))";
        let check = Command::new(python())
            .args(["-c", script])
            .arg(&out)
            .output()
            .unwrap();
        assert!(check.status.success(), "{}", text(&check));
        let report: serde_json::Value = serde_json::from_slice(&check.stdout).unwrap();
        let messages = advice_runtime::log::read_log_with(&file, |t| t == topic)
            .unwrap()
            .messages;
        let n = messages.len();
        assert!(n > 1, "{topic}");
        assert_eq!(report["rows"], n, "{topic}: {report}");
        let columns: Vec<&str> = report["columns"]
            .as_array()
            .unwrap()
            .iter()
            .map(|c| c.as_str().unwrap())
            .collect();
        assert_eq!(columns[0], "log_time");
        for k in [0, n / 2, n - 1] {
            let (_, time, v) = &messages[k];
            let row = &report["sample"][k.to_string()];
            assert_eq!(row["log_time"].as_f64().unwrap(), *time, "{topic} row {k}");
            // Every flattened field of the message, in its column.
            let mut checked = 0;
            for c in &columns[1..] {
                let value = c
                    .split('.')
                    .try_fold(v, |v, key| match key.parse::<usize>() {
                        Ok(i) => v.get(i),
                        Err(_) => v.get(key),
                    });
                let value = value.unwrap_or_else(|| panic!("{topic}: no {c} in {v}"));
                assert_eq!(&row[*c], value, "{topic} row {k} column {c}");
                checked += 1;
            }
            assert!(checked >= 5, "{topic}: {columns:?}");
        }
        if topic == "/robot/state" {
            let types = report["types"].as_array().unwrap();
            let tick = columns.iter().position(|c| *c == "tick").unwrap();
            assert_eq!(types[tick], "uint64", "{report}");
            let q0 = columns.iter().position(|c| *c == "q.0").unwrap();
            assert_eq!(types[q0], "double", "{report}");
        }
    }
}

#[test]
fn log_review_commands_refuse_bad_input_and_leave_no_partial_output() {
    let dir = expert_log("review-bad");
    let file = dir.join("control.mcap");
    let f = file.to_str().unwrap();
    let out = temp("bad-export.parquet");
    let o = |args: &[&str]| {
        let o = advice(args);
        assert!(!o.status.success(), "{args:?} succeeded: {}", text(&o));
        text(&o)
    };
    let o_str = out.to_str().unwrap();
    let t = o(&["log", "export", f, "--topic", "/nope", "--out", o_str]);
    assert!(t.contains("no topic `/nope`"), "{t}");
    let t = o(&[
        "log",
        "export",
        f,
        "--topic",
        "/robot/state",
        "--format",
        "xls",
        "--out",
        o_str,
    ]);
    assert!(t.contains("--format xls"), "{t}");
    let t = o(&[
        "log",
        "export",
        f,
        "--topic",
        "/robot/state",
        "--format",
        "parquet",
        "--out",
        "/proc/nowhere/x.parquet",
    ]);
    assert!(t.contains("/proc/nowhere/x.parquet"), "{t}");
    assert!(!out.exists() && !out.with_file_name("bad-export.parquet.part").exists());
    let png = temp("bad.png");
    let p = png.to_str().unwrap();
    let t = o(&[
        "log",
        "plot",
        f,
        "--topic",
        "/robot/state",
        "--field",
        "nope.3",
        "--out",
        p,
    ]);
    assert!(t.contains("nope.3"), "{t}");
    let t = o(&["log", "replay", f, "--episode", "99"]);
    assert!(t.contains("episode 99"), "{t}");
    assert!(!png.exists());
    // A truncated file reads as far as its complete chunks; a foreign file is refused.
    let bytes = std::fs::read(&file).unwrap();
    let cut = temp("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let info = advice(&["log", "info", cut.to_str().unwrap()]);
    assert!(info.status.success(), "{}", text(&info));
    assert!(text(&info).contains("recovered"), "{}", text(&info));
    let foreign = temp("foreign.mcap");
    std::fs::write(&foreign, b"PK\x03\x04 not an mcap").unwrap();
    let t = o(&["log", "info", foreign.to_str().unwrap()]);
    assert!(t.contains("not an MCAP file"), "{t}");
    // A message that does not decode against its schema is skipped and counted.
    let body = b"\x1a\x28\x00"; // field 3 says 40 bytes follow; one does
    let bad = temp("bad-message.mcap");
    {
        let mut w = mcap::Writer::new(std::io::BufWriter::new(
            std::fs::File::create(&bad).unwrap(),
        ))
        .unwrap();
        let schema = w
            .add_schema(
                "advice.RobotState",
                "protobuf",
                &advice_runtime::proto::descriptor_set(),
            )
            .unwrap();
        let channel = w
            .add_channel(schema, "/robot/state", "protobuf", &Default::default())
            .unwrap();
        for (seq, data) in [(1u32, &b"\x08\x05"[..]), (2, &body[..])] {
            let header = mcap::records::MessageHeader {
                channel_id: channel,
                sequence: seq,
                log_time: u64::from(seq),
                publish_time: u64::from(seq),
            };
            w.write_to_known_channel(&header, data).unwrap();
        }
        w.finish().unwrap();
    }
    let info = advice(&["log", "info", bad.to_str().unwrap()]);
    let t = text(&info);
    assert!(info.status.success(), "{t}");
    assert!(t.contains("did not decode against their schema: 1"), "{t}");
    assert!(t.contains("message 2 on /robot/state"), "{t}");
}

#[test]
fn every_topic_and_field_of_the_foxglove_layout_is_in_a_log() {
    let dir = expert_log("layout");
    let layout: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(workspace().join("configs/foxglove/advice.json")).unwrap(),
    )
    .unwrap();
    let panels = layout["configById"].as_object().unwrap();
    let mut paths = Vec::new();
    let mut topics = Vec::new();
    for (id, panel) in panels {
        if id.starts_with("Plot!") {
            for p in panel["paths"].as_array().unwrap() {
                paths.push(p["value"].as_str().unwrap().to_string());
            }
        } else if id.starts_with("3D!") {
            topics.extend(panel["topics"].as_object().unwrap().keys().cloned());
            for layer in panel["layers"].as_object().unwrap().values() {
                if let Some(t) = layer["topic"].as_str() {
                    topics.push(t.to_string());
                }
            }
        }
    }
    assert!(paths.len() >= 15, "{paths:?}");
    let info = advice_runtime::log::read_log(&dir.join("control.mcap"), true).unwrap();
    for topic in &topics {
        assert!(
            info.counts.contains_key(topic),
            "3D topic {topic} not in the log"
        );
    }
    // Foxglove's message paths (`/robot/state.ee_position[0]`) resolve in a logged message.
    for path in &paths {
        let (topic, fields) = path.split_once('.').unwrap();
        let fields = fields.replace('[', ".").replace(']', "");
        let message = info
            .messages
            .iter()
            .find(|(t, _, _)| t == topic)
            .unwrap_or_else(|| panic!("{path}: no {topic} in the log"));
        let value = fields
            .split('.')
            .try_fold(&message.2, |v, key| match key.parse::<usize>() {
                Ok(i) => v.get(i),
                Err(_) => v.get(key),
            });
        assert!(
            value.is_some_and(|v| v.is_number()),
            "{path}: no number in {}",
            message.2
        );
    }
}

/// `advice control --task TASK` with `sets` (each `key=value`), no iceoryx2, logged to a fresh
/// folder `temp(name)`: the log it left, every message kept.
fn logged_control_run(name: &str, task: &str, sets: &[&str]) -> advice_runtime::log::LogInfo {
    let dir = temp(name);
    let log_dir = format!("control.log_dir=\"{}\"", dir.display());
    let mut args = vec!["control", "--task", task, "--set", "control.ipc=false"];
    args.extend(["--set", log_dir.as_str()]);
    for set in sets {
        args.extend(["--set", set]);
    }
    let o = advice(&args);
    assert!(o.status.success(), "{}", text(&o));
    advice_runtime::log::read_log(&dir.join("control.mcap"), true).unwrap()
}

#[test]
fn the_object_to_pick_is_drawn_where_it_is_at_every_policy_step() {
    let info = logged_control_run(
        "pick-scene",
        "pick_and_place",
        &["control.initial_policy=expert", "control.episodes=1"],
    );
    let scenes: Vec<_> = info.on("/scene").map(|(_, v)| v).collect();
    let ids: Vec<&str> = scenes[0]["entities"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["id"].as_str().unwrap())
        .collect();
    assert_eq!(ids, ["table", "goal"]);
    let at: Vec<[f64; 3]> = scenes[1..]
        .iter()
        .map(|s| {
            let e = &s["entities"][0];
            assert_eq!(e["id"], "object");
            let p = &e["cubes"][0]["pose"]["position"];
            ["x", "y", "z"].map(|c| p[c].as_f64().unwrap())
        })
        .collect();
    assert_eq!(
        at.len() as u64,
        info.counts["/control/command"],
        "one per policy step"
    );
    let moved = (0..3)
        .map(|i| (at[0][i] - at[at.len() - 1][i]).powi(2))
        .sum::<f64>()
        .sqrt();
    assert!(moved > 0.05, "the expert carried it {moved} m");
    assert!(info.episodes[0].1, "the expert placed it");
}

#[test]
fn a_quiet_training_episode_acts_as_an_evaluation_and_its_transitions_are_logged() {
    // Every other training episode is quiet: with no evaluation noise its actions are the
    // actor's own; the others here are all random actions.
    let weights = advice_policy::ActorWeights::random(&[4, 16, 2], 1, 5);
    let blob = temp("quiet-actor.advw");
    std::fs::write(&blob, weights.to_blob()).unwrap();
    let info = logged_control_run(
        "quiet-log",
        "peg2d",
        &[
            &format!("control.actor=\"{}\"", blob.display()),
            "control.episodes=4",
            "control.eval_every=0",
            "control.quiet_every=2",
            "control.eval_noise=0",
            "control.random_action_probability=1",
        ],
    );
    let mut actor = advice_policy::Actor::from_blob(&weights.to_blob()).unwrap();
    let mut seen = [0usize; 4];
    for (_, t) in info.on("/control/transition") {
        let episode = t["episode"].as_u64().unwrap() as usize;
        let numbers = |key: &str| -> Vec<f64> {
            t[key]
                .as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap())
                .collect()
        };
        let (obs, logged) = (numbers("obs"), numbers("action"));
        let mut own = [0.0; 2];
        actor.forward(&obs[..4], &mut own);
        let gap = own
            .iter()
            .zip(&logged)
            .map(|(a, b)| (a.clamp(-1.0, 1.0) - b).abs())
            .fold(0.0, f64::max);
        if episode % 2 == 1 {
            assert!(
                gap < 1e-9,
                "quiet episode {episode}: {logged:?} against the actor's {own:?}"
            );
        } else {
            assert!(gap > 1e-3, "episode {episode} explored nothing: {logged:?}");
        }
        seen[episode] += 1;
    }
    assert_eq!(
        seen, [40; 4],
        "every step of every training episode is logged"
    );
}

#[test]
fn training_episodes_can_be_longer_than_the_tasks_and_evaluations_keep_its_length() {
    // peg2d's episodes are 40 steps; training episodes of 55 here, then one evaluation.
    let info = logged_control_run(
        "train-steps",
        "peg2d",
        &[
            "control.episodes=2",
            "control.eval_every=2",
            "control.eval_episodes=1",
            "control.train_episode_steps=55",
        ],
    );
    let lengths: Vec<u64> = info.episodes.iter().map(|e| e.2).collect();
    assert_eq!(lengths, [55, 55], "training episodes");
    let mut per_episode = [0u64; 2];
    for (_, t) in info.on("/control/transition") {
        per_episode[t["episode"].as_u64().unwrap() as usize] += 1;
    }
    assert_eq!(
        per_episode,
        [55, 55],
        "transitions of each training episode"
    );
    let eval: Vec<_> = info.on("/control/eval_episode").map(|(_, v)| v).collect();
    assert_eq!(eval.len(), 1);
    assert_eq!(
        eval[0]["length"], 40,
        "the evaluation keeps the task's length"
    );
    assert_eq!(
        info.counts["/control/command"],
        2 * 55 + 40,
        "one command per policy step"
    );
    let (_, result) = info.on("/control/eval").next().unwrap();
    assert_eq!(
        result["env_steps"], 110,
        "environment steps of the training episodes"
    );
}
