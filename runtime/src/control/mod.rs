//! `advice control`: the real-time process. A fixed-rate loop runs the current policy on the
//! arm through the safety filter, streams state and transitions over iceoryx2, swaps in new
//! weights at tick boundaries, and logs to MCAP through the writer thread.
//!
//! | file | what |
//! |---|---|
//! | [`tick`] | the loop core: one tick (read, swap weights, act, filter, command, publish, timing) |
//! | [`schedule`] | the episode, evaluation, lockstep and stopping schedule: a plain state machine |
//! | `intake` | weight blobs validated off the control thread |
//! | `report` | evaluation results to stdout and files, off the control thread |
//!
//! Nothing on the tick allocates, locks, or waits for the learner (lockstep waiting, sim
//! clock only, happens at an episode boundary and is not counted as tick work).

mod explore;
mod intake;
mod report;
pub mod schedule;
mod setup;
mod summary;
pub mod tick;

pub use setup::{ClockKind, ControlConfig, ControlSetup, DriverConfig, DriverKind, InitialPolicy};
pub use summary::{ControlError, ControlSummary};

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use advice_drivers::{ArmDriver, FciArm, SimArm};
use advice_urdf::{Chain, PANDA_BASE, PANDA_TCP, RobotModel};

use crate::ipc::{ControlLink, MAX_ACT, MAX_OBS};
use crate::log::{LogSender, LogWriter};
use crate::rt::{Clock, RobotClock, SimClock, WallClock, apply_realtime};
use crate::tasks::{Scenario, Task};
use intake::ActivePolicy;

/// Runs `advice control` with `setup` until its episode or time limit, or a signal.
pub fn run(setup: &ControlSetup<'_>) -> Result<ControlSummary, ControlError> {
    let task = Task::new(setup.task.clone());
    let (obs_dim, act_dim) = (task.obs_dim(), task.act_dim());
    if obs_dim > MAX_OBS || act_dim > MAX_ACT {
        return Err(ControlError::TooBig(obs_dim, act_dim));
    }
    // Before any thread starts: the helper threads keep off the loop's CPU.
    crate::rt::reserve_loop_cpu(setup.realtime.cpu);
    // The services first: a control process whose actor id is taken stops before it touches
    // an arm or a log.
    let c = setup.control;
    // The policy that acts first: a bad actor file is refused before anything is made (the
    // arm, a service, a log).
    let first = tick::initial_policy(setup, &task)?;
    if setup.log.enabled && setup.resume.is_none() {
        refuse_an_earlier_log(Path::new(&c.log_dir))?;
    }
    let link = if c.ipc {
        Some(ControlLink::create(&c.run, c.actor_id)?)
    } else {
        None
    };
    match setup.driver.kind {
        DriverKind::Sim => {
            let arm = SimArm::from_config(setup.sim.clone(), task.scene())?;
            let chain = arm.chain().clone();
            match setup.control.clock {
                ClockKind::Wall => {
                    let clock = WallClock::with_spin(setup.realtime.spin_us as f64 * 1e-6);
                    run_with(setup, task, arm, chain, clock, link, first)
                }
                ClockKind::Sim => {
                    run_with(setup, task, arm, chain, SimClock::default(), link, first)
                }
            }
        }
        DriverKind::Fci => {
            let model = RobotModel::from_setting(&setup.sim.urdf)
                .map_err(advice_drivers::SimError::from)?;
            let chain = model
                .chain(PANDA_BASE, PANDA_TCP)
                .map_err(advice_drivers::SimError::from)?;
            let arm = FciArm::connect(setup.driver.fci.clone(), chain.clone())?;
            tracing::info!(
                "connected to the robot at {} ({})",
                setup.driver.fci.address,
                arm.version().robot()
            );
            // The robot's state stream is the clock: read() waits for it.
            run_with(setup, task, arm, chain, RobotClock::start(), link, first)
        }
    }
}

/// A new run never writes over a log already in its folder, nor leaves one there for a
/// reader to take as part of its own (an older run's `control.3.mcap` after a new run's
/// `control.2.mcap`).
fn refuse_an_earlier_log(dir: &Path) -> Result<(), ControlError> {
    // The files a control process writes there: `control.mcap`, its rotations and resumptions.
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            let name = p.file_name().and_then(|n| n.to_str()).unwrap_or("");
            name.starts_with("control.") && name.ends_with(".mcap") && p.is_file()
        })
        .collect();
    if files.is_empty() {
        return Ok(());
    }
    // `control.mcap`, `control.1.mcap`, ..., `control.10.mcap` in that order.
    files.sort_by_key(|p| (p.as_os_str().len(), p.clone()));
    let names: Vec<String> = files
        .iter()
        .filter_map(|f| f.file_name().map(|n| n.to_string_lossy().into_owned()))
        .collect();
    let files = match names.as_slice() {
        [one] => one.clone(),
        [first, .., last] => format!("{} files, {first} to {last}", names.len()),
        [] => unreachable!("not empty"),
    };
    Err(ControlError::LogExists {
        dir: dir.display().to_string(),
        files,
    })
}

fn run_with<D: ArmDriver + Scenario, C: Clock>(
    setup: &ControlSetup<'_>,
    task: Task,
    arm: D,
    chain: Chain,
    clock: C,
    link: Option<ControlLink>,
    first: (ActivePolicy, u64),
) -> Result<ControlSummary, ControlError> {
    let (obs_dim, act_dim) = (task.obs_dim(), task.act_dim());
    let c = setup.control;
    let (log, writer) = if setup.log.enabled {
        std::fs::create_dir_all(&c.log_dir).map_err(|e| crate::log::LogError::Io {
            path: PathBuf::from(&c.log_dir),
            message: e.to_string(),
        })?;
        let urdf = if setup.sim.urdf.is_empty() {
            advice_urdf::PANDA_URDF.to_string()
        } else {
            std::fs::read_to_string(&setup.sim.urdf).unwrap_or_default()
        };
        let header =
            crate::log::FileHeader::for_task(&task, &c.run, setup.snapshot.clone(), urdf, &chain);
        let mut base = Path::new(&c.log_dir).join("control.mcap");
        if let Some(point) = &setup.resume {
            // A resumed run adds its own file; the earlier ones stay as they are.
            base = crate::log::resumed_base(&base, point.segments);
        }
        let (tx, w) = LogWriter::start(&base, setup.log, header, chain)?;
        (tx, Some(w))
    } else {
        (LogSender::disabled(), None)
    };
    for warning in apply_realtime(setup.realtime) {
        tracing::warn!("{warning}");
    }
    let stop_intake = Arc::new(AtomicBool::new(false));
    // The loop publishes its driver time here so the intake thread can time-stamp its records.
    let driver_time = Arc::new(AtomicU64::new(0.0f64.to_bits()));
    let intake = if c.ipc {
        let intake = intake::spawn_policy_intake(
            c.run.clone(),
            obs_dim,
            act_dim,
            log.clone(),
            stop_intake.clone(),
            driver_time.clone(),
        )?;
        Some(intake)
    } else {
        None
    };
    let mut control = tick::Loop::new(setup, task, arm, clock, link, log.clone(), intake, first)?;
    control.shared_time = Some(driver_time);
    let mut summary = control.run();
    stop_intake.store(true, Ordering::Relaxed);
    drop(control);
    summary.log_dropped = log.dropped();
    drop(log);
    if let Some(w) = writer {
        let written = w.finish();
        summary.log_files = written.files;
        summary.log_lost = written.lost;
        if let Some(f) = written.failure {
            summary.log_error = f.to_string();
        }
    }
    Ok(summary)
}
