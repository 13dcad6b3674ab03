//! Hardware in the loop: `advice control` driving `advice sim-robot` over the Franka Control
//! Interface, both as real processes on loopback; faults on the robot side end runs with the
//! robot's reason, and a robot that dies is noticed, the arm stopped and the log closed.

mod common;

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};

use common::{advice, binary, summary, temp, text};

/// A running `advice sim-robot`, and the thread that collects its stdout.
struct Robot {
    child: Child,
    out: std::thread::JoinHandle<String>,
}

/// `advice sim-robot` on free ports with `sets`; returns it, its address and gripper port.
fn sim_robot(sets: &[&str]) -> (Robot, String, String) {
    let mut cmd = Command::new(binary());
    cmd.args(["sim-robot", "--task", "peg2d", "--seconds", "120"]);
    for s in ["sim_robot.port=0", "sim_robot.gripper_port=0"]
        .iter()
        .chain(sets)
    {
        cmd.args(["--set", s]);
    }
    let mut child = cmd
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut out = BufReader::new(child.stdout.take().unwrap());
    let mut line = String::new();
    out.read_line(&mut line).unwrap();
    // "sim-robot: FR3 (FCI 10) on 127.0.0.1:PORT, gripper on 127.0.0.1:PORT, task peg2d"
    let addr = |after: &str| -> String {
        let rest = &line[line.find(after).unwrap_or_else(|| panic!("{line}")) + after.len()..];
        rest.split([',', ' ']).next().unwrap().to_string()
    };
    let (robot, gripper) = (addr(" on "), addr("gripper on "));
    let port = gripper.rsplit(':').next().unwrap().to_string();
    // Keep draining its stdout so it never blocks on a full pipe.
    let out = std::thread::spawn(move || {
        out.lines()
            .map_while(Result::ok)
            .collect::<Vec<_>>()
            .join("\n")
    });
    (Robot { child, out }, robot, port)
}

/// `advice control` over FCI on peg2d, the scripted expert acting.
fn control(robot: &str, gripper_port: &str, log: &str, extra: &[&str]) -> std::process::Output {
    let mut args = vec!["control".to_string(), "--task".into(), "peg2d".into()];
    let sets = [
        "driver.kind=fci".to_string(),
        format!("driver.fci.address=\"{robot}\""),
        format!("driver.fci.gripper_port={gripper_port}"),
        "control.clock=wall".into(),
        "control.ipc=false".into(),
        "control.initial_policy=expert".into(),
        "control.eval_every=0".into(),
        format!("control.log_dir=\"{log}\""),
        "control.max_consecutive_misses=1000".into(),
    ];
    for s in sets.iter().map(String::as_str).chain(extra.iter().copied()) {
        args.push("--set".into());
        args.push(s.to_string());
    }
    Command::new(binary()).args(&args).output().unwrap()
}

/// Ctrl-C to the robot; returns what it printed.
fn stop(robot: Robot) -> String {
    let _ = Command::new("kill")
        .args(["-INT", &robot.child.id().to_string()])
        .status();
    let out = robot.child.wait_with_output().unwrap();
    format!("{}{}", robot.out.join().unwrap(), text(&out))
}

/// One robot-and-client pair at a time (each test holds this): a 1 kHz robot and a 1 kHz
/// client per test, and several on two cores lose the cycles the tests count.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

#[test]
fn the_control_process_runs_the_task_through_fci_as_on_the_sim_arm() {
    let _serial = serial();
    let (robot, addr, gport) = sim_robot(&[]);
    let log = temp("hil-log");
    let out = control(
        &addr,
        &gport,
        log.to_str().unwrap(),
        &["control.episodes=2"],
    );
    let t = text(&out);
    assert!(out.status.success(), "{t}");
    let s = summary(&String::from_utf8_lossy(&out.stdout));
    assert_eq!(s["stop_reason"], "episode count reached", "{t}");
    assert_eq!(s["episodes"], 2);
    assert_eq!(
        s["successes"], 2,
        "the expert inserts the peg over FCI too: {t}"
    );
    // Most cycles were answered. The rate's lower side is the host's (0.88 seen beside two
    // training runs on the two cores), so only a loose floor; what load cannot move is checked
    // besides: both episodes succeeded over FCI, and the robot fired no reflex.
    assert!(s["command_success_rate"].as_f64().unwrap() > 0.5, "{s}");
    let served = stop(robot);
    assert!(served.contains("reflexes: []"), "{served}");
    // The log is whole.
    let info = advice(&["log", "info", log.join("control.mcap").to_str().unwrap()]);
    assert!(text(&info).contains("episodes: 2"), "{}", text(&info));
}

#[test]
fn twenty_lost_commands_stop_the_run_with_the_reflex_on_both_sides() {
    let _serial = serial();
    let (robot, addr, gport) = sim_robot(&[
        "sim_robot.faults.burst_at=1.0",
        "sim_robot.faults.burst_length=30",
    ]);
    let log = temp("burst-log");
    let out = control(
        &addr,
        &gport,
        log.to_str().unwrap(),
        &["control.episodes=5"],
    );
    let t = text(&out);
    assert!(out.status.success(), "{t}");
    let s = summary(&String::from_utf8_lossy(&out.stdout));
    let reason = s["stop_reason"].as_str().unwrap();
    assert!(
        reason.contains("communication_constraints_violation"),
        "{reason}"
    );
    let served = stop(robot);
    assert!(
        served.contains("reflexes: [communication_constraints_violation]"),
        "{served}"
    );
}

#[test]
fn a_killed_robot_is_noticed_the_arm_stopped_and_the_log_complete() {
    let _serial = serial();
    let (robot, addr, gport) = sim_robot(&[]);
    let mut robot = robot.child;
    let log = temp("kill-log");
    let log_dir = log.to_str().unwrap().to_string();
    let control =
        std::thread::spawn(move || control(&addr, &gport, &log_dir, &["control.episodes=50"]));
    std::thread::sleep(std::time::Duration::from_secs(4));
    robot.kill().unwrap(); // SIGKILL mid-motion
    let _ = robot.wait();
    let out = control.join().unwrap();
    let t = text(&out);
    assert!(out.status.success(), "{t}");
    let s = summary(&String::from_utf8_lossy(&out.stdout));
    let reason = s["stop_reason"].as_str().unwrap();
    assert!(
        reason.contains("lost the robot: no state from the robot for 80 ms"),
        "{reason}"
    );
    let info = advice(&["log", "info", log.join("control.mcap").to_str().unwrap()]);
    let info = text(&info);
    assert!(
        info.contains(": complete"),
        "the log closed cleanly: {info}"
    );
}

/// Franka's own libfranka (`tests/python/libfranka_client.py`) against `advice sim-robot`:
/// what the client saw, and what the robot printed when stopped after it.
fn libfranka_against(client: &str, ip: &str, version: &str) -> (serde_json::Value, String) {
    let mut cmd = Command::new(binary());
    cmd.args([
        "sim-robot",
        "--task",
        "peg2d",
        "--seconds",
        "60",
        "--fci-version",
        version,
    ])
    .args(["--address", ip]);
    let mut robot = cmd
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut first = String::new();
    BufReader::new(robot.stdout.as_mut().unwrap())
        .read_line(&mut first)
        .unwrap();
    assert!(first.contains(&format!("{ip}:1337")), "{first}");
    let script = common::workspace().join("tests/python/libfranka_client.py");
    let out = Command::new(common::python())
        .arg(script)
        .args([client, ip])
        .output()
        .unwrap();
    // SAFETY: kill(2) on the robot process this test started.
    unsafe { libc::kill(robot.id() as i32, libc::SIGINT) };
    let served = robot.wait_with_output().unwrap();
    let line = String::from_utf8_lossy(&out.stdout).to_string();
    let seen = serde_json::from_str(line.trim()).unwrap_or_else(|e| panic!("{e}: {}", text(&out)));
    (seen, String::from_utf8_lossy(&served.stdout).to_string())
}

#[test]
fn official_libfranka_for_the_fr3_drives_the_sim_robot() {
    let _serial = serial();
    let (r, robot) = libfranka_against("pylibfranka", "127.0.0.21", "10");
    assert!(r.get("error").is_none(), "{r}");
    // The settings it sent were taken and reported.
    assert!(
        robot.contains("settings taken: [SetCollisionBehavior, SetJointImpedance]"),
        "{robot}"
    );
    assert_eq!(r["robot_mode_start"], "RobotMode.Idle");
    // The model came from GetRobotModel: libfranka computed gravity torques from it.
    let g: Vec<f64> = serde_json::from_value(r["gravity"].clone()).unwrap();
    assert!(g.iter().map(|x| x.abs()).sum::<f64>() > 1.0, "{g:?}");
    // 1 s of joint velocity control moved joint 7 (0.2 sin(pi t) rad/s: 0.127 rad), then 1 s
    // of zero torques; the robot is idle after each.
    // (A cycle whose state the shared machine delivered late counts 2 ms in libfranka's
    // clock: fewer cycles than 1000 when the two cores are busy, not a fault of the robot
    // side; the motion's size below checks the control itself.)
    assert!(r["velocity_cycles"].as_u64().unwrap() >= 950, "{r}");
    assert!(r["torque_cycles"].as_u64().unwrap() >= 950, "{r}");
    let (q0, q1) = (r["q"][6].as_f64().unwrap(), r["q_end"][6].as_f64().unwrap());
    assert!((q1 - q0 - 0.127).abs() < 0.03, "joint 7 moved {}", q1 - q0);
    assert_eq!(r["robot_mode_end"], "RobotMode.Idle");
}

#[test]
fn libfranka_0_9_for_the_panda_drives_the_sim_robot() {
    let _serial = serial();
    let (r, _) = libfranka_against("panda_py", "127.0.0.22", "5");
    assert!(r.get("error").is_none(), "{r}");
    assert_eq!(r["robot_mode_start"], "RobotMode.kIdle");
    let model = r["model"].as_str().unwrap();
    assert!(
        model.starts_with("refused"),
        "a v5 robot refuses LoadModelLibrary: {model}"
    );
    // 1 s of joint velocity control (FCI 5's motion generator) moved joint 7 by
    // 0.2 sin(pi t) rad/s integrated (0.127 rad), then 1 s of zero torques.
    // (Late states on busy cores: a few cycles fewer, as above.)
    assert!(r["velocity_cycles"].as_u64().unwrap() >= 950, "{r}");
    let moved = r["q7_moved"].as_f64().unwrap();
    assert!((moved - 0.127).abs() < 0.03, "joint 7 moved {moved}");
    assert!(r["torque_cycles"].as_u64().unwrap() >= 950, "{r}");
    assert_eq!(r["robot_mode_end"], "RobotMode.kIdle");
}
