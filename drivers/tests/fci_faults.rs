//! Faults and bad input on the FCI path: `FciArm` against `SimRobot` over loopback, and raw
//! sockets where a client would misbehave. Each fault either keeps the motion going or ends
//! it with the robot's own reason on both sides; nothing crashes.

use std::io::{Read, Write};
use std::net::{TcpStream, UdpSocket};
use std::time::Duration;

use advice_drivers::fci::wire::{self, Command, Header, MoveRequest, MoveStatus, Version};
use advice_drivers::fci::{Faults, RobotThread};
use advice_drivers::{
    ArmCommand, ArmDriver, DriverError, FciArm, FciConfig, Scene, SimArm, SimConfig, SimRobot,
    SimRobotConfig,
};
use advice_urdf::{PANDA_BASE, PANDA_TCP, PANDA_URDF, RobotModel};

fn robot(version: u16, faults: Faults) -> RobotThread {
    let sim = SimArm::panda(SimConfig::default(), Scene::Empty).unwrap();
    let config = SimRobotConfig {
        port: 0,
        gripper_port: 0,
        gripper: false,
        version,
        faults,
        ..SimRobotConfig::default()
    };
    RobotThread::spawn(SimRobot::new(sim, config, PANDA_URDF.to_string()).unwrap()).unwrap()
}

fn arm(robot: &RobotThread) -> FciArm {
    let chain = RobotModel::panda().chain(PANDA_BASE, PANDA_TCP).unwrap();
    FciArm::connect(
        FciConfig {
            address: robot.address.to_string(),
            gripper: false,
            ..FciConfig::default()
        },
        chain,
    )
    .unwrap()
}

/// Runs a slow twist for `periods` robot cycles, or until the driver fails.
fn drive(arm: &mut FciArm, periods: usize) -> Result<(), DriverError> {
    for _ in 0..periods {
        arm.read()?;
        arm.command(&ArmCommand::CartesianVelocity([
            0.0, 0.0, 0.02, 0.0, 0.0, 0.0,
        ]))?;
    }
    Ok(())
}

/// One robot-and-client pair at a time (each test holds this): two 1 kHz wall-clock loops
/// per test, and many of them on two cores lose commands the faults did not inject.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

#[test]
fn random_command_loss_keeps_the_motion_and_shows_in_the_success_rate() {
    let _serial = serial();
    let robot = robot(
        10,
        Faults {
            command_loss: 0.05,
            seed: 3,
            ..Faults::default()
        },
    );
    let mut arm = arm(&robot);
    arm.start().unwrap();
    drive(&mut arm, 1500).expect("5 % loss does not stop the motion");
    let rate = arm.read().unwrap().command_success_rate;
    // 5 % lost by the fault, and on a busy two-core machine some late ones besides (both count
    // in the robot's rate; 0.84 seen with the test suite running beside it, lower with training
    // runs too): the upper side is the fault's, the lower only a loose floor (the robot's own
    // count below is the load-free check).
    assert!(
        (0.5..=0.99).contains(&rate),
        "success rate {rate}, about 0.95 expected"
    );
    arm.stop().unwrap();
    let served = robot.stop().unwrap();
    assert!(served.reflexes.is_empty(), "{:?}", served.reflexes);
    // The robot's own count, which the host's load does not move: about 5 % of the commands it
    // received were dropped by the fault.
    let share = served.commands_dropped as f64 / served.commands as f64;
    assert!(
        (0.03..=0.07).contains(&share),
        "{share} of {} commands dropped",
        served.commands
    );
}

#[test]
fn lost_states_are_cycles_the_client_cannot_answer() {
    let _serial = serial();
    let robot = robot(
        10,
        Faults {
            state_loss: 0.05,
            seed: 5,
            ..Faults::default()
        },
    );
    let mut arm = arm(&robot);
    arm.start().unwrap();
    let t0 = arm.read().unwrap().time;
    drive(&mut arm, 1000).expect("5 % lost states do not stop the motion");
    let s = arm.read().unwrap();
    // About one cycle in 20 had no state: the 1000 commands took about 1050 robot cycles, and
    // the robot counts the unanswered ones as lost. (On a loaded host the client misses
    // cycles of its own besides, which the robot counts alike: no upper bound here.)
    let cycles = ((s.time - t0) / 0.001).round();
    assert!(cycles >= 1020.0, "{cycles} cycles for 1000 commands");
    // The rate over the robot's last 100 cycles shows the loss. Its lower side is the host's:
    // 0.83 seen with four training runs on the two cores, so only a loose floor here, and the
    // load-free checks on the robot's own counts below.
    assert!(
        (0.5..=0.99).contains(&s.command_success_rate),
        "{}",
        s.command_success_rate
    );
    arm.stop().unwrap();
    // The robot's own count: about 5 % of the states it owed the client were withheld, and no
    // command answered one of them (every command answers a state sent), so at least that share
    // of the owed cycles went unanswered.
    let served = robot.stop().unwrap();
    let owed = (served.states + served.states_withheld) as f64;
    let share = served.states_withheld as f64 / owed;
    assert!(
        (0.03..=0.07).contains(&share),
        "{share} of {owed} states withheld"
    );
    assert!(
        served.commands <= served.states,
        "{} commands answered {} states",
        served.commands,
        served.states
    );
}

#[test]
fn twenty_lost_commands_stop_the_motion_with_the_communication_reflex_then_recovery_works() {
    let _serial = serial();
    let faults = Faults {
        burst_at: 0.3,
        burst_length: 25,
        ..Faults::default()
    };
    let robot = robot(10, faults);
    let mut arm = arm(&robot);
    arm.start().unwrap();
    let err = drive(&mut arm, 3000).expect_err("the burst ends the motion");
    let text = err.to_string();
    assert!(matches!(err, DriverError::Reflex(_)), "{err:?}");
    assert!(
        text.contains("communication_constraints_violation"),
        "{text}"
    );
    assert!(
        text.contains("ReflexAborted"),
        "the Move's final status: {text}"
    );
    let s = arm.read().unwrap();
    assert_eq!(s.robot_mode, 4, "reflex mode");
    assert!(s.errors & (1 << wire::COMMUNICATION_CONSTRAINTS_VIOLATION) != 0);
    // A new motion is refused until the error is recovered; then it runs.
    let refused = arm.command(&ArmCommand::Hold).unwrap_err();
    assert!(
        refused.to_string().contains("CommandNotPossibleRejected"),
        "{refused}"
    );
    arm.recover().unwrap();
    assert_eq!(arm.read().unwrap().robot_mode, 1, "idle after recovery");
    drive(&mut arm, 200).expect("a motion after recovery");
    arm.stop().unwrap();
    let served = robot.stop().unwrap();
    assert_eq!(
        served.reflexes,
        vec!["communication_constraints_violation".to_string()]
    );
}

#[test]
fn a_user_stop_and_a_collision_end_the_motion_with_their_reason() {
    let _serial = serial();
    let robot_u = robot(
        5,
        Faults {
            user_stop_at: 0.2,
            ..Faults::default()
        },
    );
    let mut a = arm(&robot_u);
    assert_eq!(
        a.version(),
        Version::V5,
        "negotiated down to the Panda's version"
    );
    a.start().unwrap();
    let e = drive(&mut a, 2000).unwrap_err().to_string();
    assert!(
        e.contains("user stopped") && e.contains("InputErrorAborted"),
        "{e}"
    );
    let robot_c = robot(
        10,
        Faults {
            collision_at: 0.2,
            ..Faults::default()
        },
    );
    let mut b = arm(&robot_c);
    b.start().unwrap();
    let e = drive(&mut b, 2000).unwrap_err().to_string();
    assert!(
        e.contains("cartesian_reflex") && e.contains("reflex"),
        "{e}"
    );
    b.recover().unwrap();
    drive(&mut b, 100).expect("moves again after recovery");
}

#[test]
fn a_robot_that_stops_sending_is_lost_within_the_bound() {
    let _serial = serial();
    let robot = robot(10, Faults::default());
    let mut arm = arm(&robot);
    arm.start().unwrap();
    drive(&mut arm, 100).unwrap();
    drop(robot); // switched off
    let t0 = std::time::Instant::now();
    let e = drive(&mut arm, 10_000).unwrap_err();
    let waited = t0.elapsed();
    eprintln!("the lost robot was reported after {waited:?}");
    assert!(matches!(e, DriverError::Lost(_)), "{e:?}");
    assert!(
        e.to_string().contains("no state from the robot for 80 ms"),
        "{e}"
    );
    assert!(waited < Duration::from_secs(2), "noticed after {waited:?}");
}

#[test]
fn the_model_is_the_bundled_urdf_on_fci_10_and_refused_on_fci_5() {
    let _serial = serial();
    let r10 = robot(10, Faults::default());
    let mut a = arm(&r10);
    let urdf = a.robot_model().unwrap();
    assert_eq!(urdf, advice_drivers::fci::with_fci_limits(PANDA_URDF));
    assert_eq!(urdf.matches("<position_based_velocity_limits").count(), 7);
    assert!(
        !urdf.contains("finger_joint") && !urdf.contains("<link name=\"panda_leftfinger"),
        "the fingers are not in the robot's model"
    );
    // Still the bundled arm: the same chain to the TCP.
    let served = RobotModel::from_str(&urdf, "served.urdf").unwrap();
    let chain = served.chain(PANDA_BASE, PANDA_TCP).unwrap();
    let bundled = RobotModel::panda().chain(PANDA_BASE, PANDA_TCP).unwrap();
    let q = [0.1, -0.5, 0.2, -2.0, 0.3, 1.6, 0.7];
    assert_eq!(chain.forward_kinematics(&q), bundled.forward_kinematics(&q));
    let r5 = robot(5, Faults::default());
    let mut b = arm(&r5);
    assert!(b.robot_model().is_err());
    let (status, _) = b.call(Command::LoadModelLibrary, &[0, 0]).unwrap();
    assert_ne!(
        status, 0,
        "a v5 client's model-library request gets the robot's refusal"
    );
}

/// A raw client: Connect as `version`, return the stream and the UDP socket.
fn raw_connect(robot: &RobotThread, version: u16) -> (TcpStream, UdpSocket, Vec<u8>) {
    let mut tcp = TcpStream::connect(robot.address).unwrap();
    tcp.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
    let udp = UdpSocket::bind("127.0.0.1:0").unwrap();
    udp.set_read_timeout(Some(Duration::from_secs(1))).unwrap();
    let mut msg = [0u8; 16];
    Header {
        command: 0,
        command_id: 1,
        size: 16,
    }
    .encode(&mut msg);
    msg[12..14].copy_from_slice(&version.to_le_bytes());
    msg[14..16].copy_from_slice(&udp.local_addr().unwrap().port().to_le_bytes());
    tcp.write_all(&msg).unwrap();
    let mut resp = [0u8; 15];
    tcp.read_exact(&mut resp).unwrap();
    (tcp, udp, resp[12..].to_vec())
}

#[test]
fn bad_input_is_refused_and_nothing_crashes() {
    let _serial = serial();
    let robot = robot(10, Faults::default());
    // A wrong version: refused with the robot's own version.
    let (_, _, body) = raw_connect(&robot, 7);
    assert_eq!(body, vec![1, 10, 0], "incompatible, the robot speaks 10");
    // Garbage on TCP: the connection is closed.
    let (mut tcp, udp, body) = raw_connect(&robot, 10);
    assert_eq!(body[0], 0);
    // A second client while one is connected is refused.
    let mut second = TcpStream::connect(robot.address).unwrap();
    second
        .set_read_timeout(Some(Duration::from_secs(2)))
        .unwrap();
    let mut buf = [0u8; 16];
    assert!(
        matches!(second.read(&mut buf), Ok(0) | Err(_)),
        "the second client is closed"
    );
    // A Move for a mode this robot does not run: refused with InvalidArgumentRejected.
    let mut msg = vec![0u8; 12 + 113];
    Header {
        command: 1,
        command_id: 2,
        size: msg.len() as u32,
    }
    .encode(&mut msg);
    MoveRequest {
        controller_mode: 0,
        motion_mode: 0, // joint position
        path_deviation: [0.0; 3],
        goal_deviation: [0.0; 3],
    }
    .encode(Version::V10, &mut msg[12..]);
    tcp.write_all(&msg).unwrap();
    let mut resp = [0u8; 13];
    tcp.read_exact(&mut resp).unwrap();
    assert_eq!(Header::decode(&resp).command_id, 2);
    assert_eq!(
        MoveStatus::from_code(resp[12], Version::V10),
        Some(MoveStatus::InvalidArgumentRejected)
    );
    // Datagrams of the wrong size are dropped; states keep coming.
    let mut state = [0u8; 2048];
    let (n, from) = udp.recv_from(&mut state).unwrap();
    assert_eq!(n, 1377);
    udp.send_to(&[0u8; 99], from).unwrap();
    let (n, _) = udp.recv_from(&mut state).unwrap();
    assert_eq!(n, 1377, "still streaming");
    // Garbage on TCP: a header claiming 3 bytes; the robot closes the connection.
    tcp.write_all(&[0xff; 12]).unwrap();
    let mut rest = [0u8; 64];
    let closed = (0..20).any(|_| matches!(tcp.read(&mut rest), Ok(0) | Err(_)));
    assert!(closed, "the connection was closed");
    let served = robot.stop().unwrap();
    let refused = served.refused.join("\n");
    assert!(refused.contains("client speaks FCI 7"), "{refused}");
    assert!(refused.contains("refused a second client"), "{refused}");
    assert!(
        refused.contains("Move (controller 0, motion 0) refused"),
        "{refused}"
    );
    assert!(refused.contains("99 bytes, expected 371"), "{refused}");
    assert!(refused.contains("garbage"), "{refused}");
}

#[test]
fn the_driver_refuses_datagrams_of_the_wrong_size() {
    let _serial = serial();
    // A fake robot that sends one state of the wrong size, then proper ones.
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap();
    let server = std::thread::spawn(move || {
        let (mut s, peer) = listener.accept().unwrap();
        let mut req = [0u8; 16];
        s.read_exact(&mut req).unwrap();
        let port = u16::from_le_bytes([req[14], req[15]]);
        let mut resp = [0u8; 15];
        Header {
            command: 0,
            command_id: 1,
            size: 15,
        }
        .encode(&mut resp);
        resp[13..15].copy_from_slice(&10u16.to_le_bytes());
        s.write_all(&resp).unwrap();
        let udp = UdpSocket::bind("127.0.0.1:0").unwrap();
        let to = std::net::SocketAddr::new(peer.ip(), port);
        udp.send_to(&[1u8; 1000], to).unwrap();
        let mut b = vec![0u8; 1377];
        for id in 1..50u64 {
            let st = wire::WireState {
                message_id: id,
                ..wire::WireState::default()
            };
            st.encode(Version::V10, &mut b);
            udp.send_to(&b, to).unwrap();
            std::thread::sleep(Duration::from_millis(1));
        }
        s
    });
    let chain = RobotModel::panda().chain(PANDA_BASE, PANDA_TCP).unwrap();
    let cfg = FciConfig {
        address: addr.to_string(),
        gripper: false,
        version: 10,
        ..FciConfig::default()
    };
    let mut arm = FciArm::connect(cfg, chain).unwrap();
    let _ = arm.read();
    assert!(
        arm.protocol_errors >= 1,
        "the 1000-byte datagram was counted and skipped"
    );
    drop(server.join());
}

#[test]
fn measured_torques_are_the_models_inverse_dynamics() {
    let _serial = serial();
    let robot = robot(10, Faults::default());
    let mut arm = arm(&robot);
    let dynamics = RobotModel::panda().dynamics(PANDA_BASE, PANDA_TCP).unwrap();
    let _ = arm.read().unwrap();
    let w = *arm.wire_state();
    let mut g = [0.0; 7];
    dynamics.gravity(&w.q, &mut g);
    // At rest: gravity (f32 on the wire); not zeros.
    assert!(g.iter().map(|x| x.abs()).sum::<f64>() > 10.0, "{g:?}");
    for i in 0..7 {
        assert!(
            (w.tau_j[i] - g[i]).abs() < 0.05,
            "joint {i}: tau_J {} vs gravity {}",
            w.tau_j[i],
            g[i]
        );
    }
    // Moving: the inertial and Coriolis terms show.
    arm.start().unwrap();
    let mut moved = 0.0f64;
    for _ in 0..300 {
        arm.read().unwrap();
        arm.command(&ArmCommand::JointVelocity([
            0.0, 0.0, 0.0, 0.5, 0.0, 0.0, 0.0,
        ]))
        .unwrap();
        let w = arm.wire_state();
        dynamics.gravity(&w.q, &mut g);
        moved = moved.max(
            (0..7)
                .map(|i| (w.tau_j[i] - g[i]).abs())
                .fold(0.0, f64::max),
        );
    }
    assert!(
        moved > 0.05,
        "tau_J differs from gravity while accelerating: {moved}"
    );
}

#[test]
fn a_twist_beyond_the_robots_limit_is_a_reflex_unless_the_driver_limits_it() {
    let _serial = serial();
    let drive_fast = |rate_limit: bool| -> Result<(), DriverError> {
        let robot = robot(5, Faults::default());
        let chain = RobotModel::panda().chain(PANDA_BASE, PANDA_TCP).unwrap();
        let config = FciConfig {
            address: robot.address.to_string(),
            gripper: false,
            rate_limit,
            cutoff_frequency: 1000.0,
            ..FciConfig::default()
        };
        let mut arm = FciArm::connect(config, chain).unwrap();
        arm.start().unwrap();
        for _ in 0..50 {
            arm.read()?;
            arm.command(&ArmCommand::CartesianVelocity([
                0.0, 0.0, 2.5, 0.0, 0.0, 0.0,
            ]))?;
        }
        Ok(())
    };
    let e = drive_fast(false).unwrap_err().to_string();
    assert!(e.contains("cartesian_velocity_violation"), "{e}");
    // The Panda's limits (1.7 m/s, 13 m/s^2) keep 50 ms of the same command far below it.
    drive_fast(true).expect("the rate limiter keeps the twist within the Panda's limits");
}

#[test]
fn the_gripper_answers_a_move_it_cannot_do_with_fail() {
    let _serial = serial();
    use advice_drivers::fci::wire::{GRIPPER_VERSION, GripperHeader, put_f64s};
    let sim = SimArm::panda(SimConfig::default(), Scene::Empty).unwrap();
    let config = SimRobotConfig {
        port: 0,
        gripper_port: 0,
        ..SimRobotConfig::default()
    };
    let robot =
        RobotThread::spawn(SimRobot::new(sim, config, PANDA_URDF.to_string()).unwrap()).unwrap();
    let mut tcp = TcpStream::connect(robot.gripper.unwrap()).unwrap();
    tcp.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
    let mut msg = [0u8; 14];
    GripperHeader {
        command: 0,
        command_id: 1,
        size: 14,
    }
    .encode(&mut msg);
    msg[10..12].copy_from_slice(&GRIPPER_VERSION.to_le_bytes());
    tcp.write_all(&msg).unwrap();
    let mut resp = [0u8; 14];
    tcp.read_exact(&mut resp).unwrap();
    assert_eq!(u16::from_le_bytes([resp[10], resp[11]]), 0, "connected");
    let mut mv = [0u8; 26];
    GripperHeader {
        command: 3,
        command_id: 2,
        size: 26,
    }
    .encode(&mut mv);
    put_f64s(&mut mv, 10, &[0.5, 0.1]); // wider than the hand opens
    tcp.write_all(&mv).unwrap();
    let mut resp = [0u8; 12];
    tcp.read_exact(&mut resp).unwrap();
    let h = GripperHeader::decode(&resp);
    assert_eq!((h.command, h.command_id), (3, 2));
    assert_eq!(u16::from_le_bytes([resp[10], resp[11]]), 1, "Fail");
}

#[test]
fn a_robot_is_not_served_from_an_arm_that_is_not_one() {
    for (sim, says) in [
        (
            SimConfig {
                dt: 0.002,
                ..SimConfig::default()
            },
            "1 kHz",
        ),
        (
            SimConfig {
                rigid_fingers: true,
                ..SimConfig::default()
            },
            "sim.rigid_fingers",
        ),
    ] {
        let arm = SimArm::panda(sim, Scene::Empty).unwrap();
        let refused = SimRobot::new(arm, SimRobotConfig::default(), PANDA_URDF.to_string());
        let message = refused.err().expect("refused").to_string();
        assert!(message.contains(says), "{message}");
    }
}

#[test]
fn the_start_motion_brings_a_wandered_elbow_back_to_the_start_configuration() {
    let _serial = serial();
    let robot = robot(10, Faults::default());
    let mut arm = arm(&robot);
    arm.start().unwrap();
    let chain = RobotModel::panda().chain(PANDA_BASE, PANDA_TCP).unwrap();
    let start = [0.42, -0.1, 0.3];
    let home = advice_drivers::sim::ik_down(&chain, start).unwrap();
    let apart = |q: &[f64; 7]| {
        q.iter()
            .zip(&home)
            .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()))
    };
    // The elbow swung round its redundant axis, as Cartesian motions let it wander: the first
    // and third joints turned against each other.
    let mut wandered = home;
    wandered[0] -= 0.8;
    wandered[2] += 0.8;
    arm.move_joints_to(&wandered, 0.5, 30.0).unwrap();
    let s = arm.read().unwrap();
    let off =
        s.q.iter()
            .zip(&wandered)
            .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
    assert!(off < 2e-3, "the joint motion ended {off} rad from its goal");
    // A Cartesian motion back puts the TCP at the start and leaves the elbow where it was.
    arm.move_tcp_to(start, 0.1, 10.0).unwrap();
    let s = arm.read().unwrap();
    let tcp = (0..3)
        .map(|i| (s.ee_position[i] - start[i]).powi(2))
        .sum::<f64>()
        .sqrt();
    assert!(
        tcp < 1e-2,
        "the Cartesian motion ended {tcp} m from the start"
    );
    assert!(
        apart(&s.q) > 0.3,
        "the Cartesian motion also undid the elbow's swing: {:.3?}",
        s.q
    );
    // The start motion puts both the TCP and the joints where an episode starts.
    arm.move_to_start(start, 0.1).unwrap();
    let s = arm.read().unwrap();
    let tcp = (0..3)
        .map(|i| (s.ee_position[i] - start[i]).powi(2))
        .sum::<f64>()
        .sqrt();
    assert!(tcp < 1e-2, "the start motion ended {tcp} m from the start");
    assert!(
        apart(&s.q) < 2e-2,
        "the start motion left the joints at {:.3?}, not {home:.3?}",
        s.q
    );
}
