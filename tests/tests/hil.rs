//! A hardware-in-the-loop training run through FCI, in wall time: a test binary of its own,
//! so that it does not share the two cores with the parallel training tests (the robot's
//! 20-lost-commands rule would end a starved run, as a real robot would).

mod common;

use common::{summary_json as summary, temp, text, tiny, train};

#[test]
fn a_hardware_in_the_loop_run_trains_through_fci() {
    let out = temp("hil-run");
    let mut args = tiny(
        "gan",
        2,
        // The control loop and the sim-robot at SCHED_FIFO where the host allows it, as on a
        // real rig (elsewhere both warn and run with the default scheduler).
        &[
            "control.eval_every=1",
            "control.eval_episodes=1",
            "realtime.fifo_priority=80",
        ],
    );
    args.push("--hil".into());
    let o = train(&args, &out);
    let t = text(&o);
    assert!(o.status.success(), "{t}");
    let s = summary(&out);
    assert_eq!(s["episodes"], 2, "{t}");
    assert_eq!(s["stop_reason"], "episode count reached", "{t}");
    assert_eq!(s["eval"]["episodes"], serde_json::json!([1, 2]));
    // The control process drove the sim-robot over FCI, in wall time.
    let config = std::fs::read_to_string(out.join("config.toml")).unwrap();
    assert!(
        config.contains("kind = \"fci\"") && config.contains("clock = \"wall\""),
        "{config}"
    );
    let control = std::fs::read_to_string(out.join("control.txt")).unwrap();
    let cs: serde_json::Value = serde_json::from_str(
        control
            .lines()
            .find_map(|l| l.strip_prefix("summary: "))
            .unwrap(),
    )
    .unwrap();
    assert!(cs["command_success_rate"].as_f64().unwrap() > 0.8, "{cs}");
    // The run's summary carries the loop's timing and the link's success rate beside the
    // result, the control process's figures.
    let timing = &s["timing"];
    assert_eq!(timing["ticks"], cs["ticks"], "{s}");
    assert_eq!(timing["missed_deadlines"], cs["missed_deadlines"], "{s}");
    assert_eq!(timing["jitter_us"], cs["jitter_us"], "{s}");
    assert_eq!(timing["interval_us"], cs["interval_us"], "{s}");
    assert_eq!(
        timing["command_success_rate"], cs["command_success_rate"],
        "{s}"
    );
    assert!(timing["ticks"].as_u64().unwrap() > 1000, "{s}");
    let robot = std::fs::read_to_string(out.join("robot.txt")).unwrap();
    assert!(
        robot.contains("sim-robot: FR3 (FCI 10) on 127.0.0.1:"),
        "{robot}"
    );
    assert!(
        robot.contains("reflexes: []"),
        "the robot stopped cleanly: {robot}"
    );
}
