//! `advice train`: one training run, start to finish. Records demonstrations (or takes a
//! file), trains the shaping potential if the method needs one (or takes a trained one), then
//! runs `advice control` and `advice learn` as child processes on a config snapshot, shows
//! one progress line, restarts the learner if it dies (from its checkpoint, with the replay
//! buffer rebuilt from the control log), stops both cleanly on Ctrl-C, and leaves a run folder:
//!
//! | file | what |
//! |---|---|
//! | `config.toml` | the resolved config both processes ran (`advice control --config` reruns it) |
//! | `demos.mcap` | the recorded demonstrations (unless `train.demos` named a file) |
//! | `potential/` | the trained potential (`potential.safetensors`, `losses.csv`, `config.toml`) |
//! | `log/control.mcap` | the control log: states, commands, transitions, episodes, evaluations |
//! | `learn.mcap`, `learn.jsonl` | the learner's metrics (MCAP and its stdout) |
//! | `learn.safetensors` | the TD3 checkpoint (actor, critics, targets, statistics) |
//! | `actor.advw` | the final actor as a real-time weight blob |
//! | `actor_best.advw` | the actor of the best evaluation (success rate, then return) |
//! | `eval.jsonl` | one line per evaluation |
//! | `control.txt` | the control process's output |
//! | `summary.json`, `curve.png` | the result |

use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};

mod progress;
pub mod settings;
mod summary;

pub use settings::{Method, TrainConfig};
pub use summary::{EvalCurve, LoopTiming, Summary, draw_curve, read_evals};

use progress::{Progress, show_progress};

use crate::cli::config::Config;
use crate::control::{ClockKind, DriverKind};
use crate::tasks::{EvalResult, RewardKind, Task};

/// The learner's idle timeout and the control process's lockstep timeout at least, seconds,
/// in a run in simulated time: an hour.
const LOCKSTEP_IDLE_TIMEOUT: f64 = 3600.0;

/// The run folder for `config` when `--out` is not given.
pub fn default_out(config: &Config) -> PathBuf {
    let task = Task::new(config.task.clone());
    PathBuf::from(format!(
        "runs/{}-{}-seed{}",
        task.name(),
        config.train.method.name(),
        config.control.seed
    ))
}

fn absolute(p: &Path) -> Result<PathBuf> {
    if p.is_absolute() {
        Ok(p.to_path_buf())
    } else {
        Ok(std::env::current_dir()?.join(p))
    }
}

fn quoted(p: &Path) -> String {
    p.display().to_string()
}

/// The iceoryx2 run name of this supervisor's processes for the run in `out`.
fn run_name(out: &Path) -> String {
    format!(
        "train-{}-{}",
        std::process::id(),
        out.file_name()
            .and_then(|n| n.to_str())
            .unwrap_or("run")
            .chars()
            .filter(|ch| ch.is_ascii_alphanumeric() || *ch == '-' || *ch == '_')
            .take(40)
            .collect::<String>()
    )
}

/// Training episodes of actor `k` of `actors` in a budget of `episodes` (the first ones take
/// the remainder).
pub fn actor_share(episodes: u64, actors: u32, k: u32) -> u64 {
    let n = actors.max(1) as u64;
    episodes / n + u64::from((k as u64) < episodes % n)
}

/// `control.seed` of actor `k` of a run seeded `seed` (actor 0 keeps the run's).
pub fn actor_seed(seed: u64, k: u32) -> u64 {
    seed.wrapping_add(1_000_003 * k as u64)
}

/// The `--set` overrides that make the run's config that of actor `k >= 1`: its id, seed, log
/// folder and share of the episodes, no evaluations (the first actor runs them).
fn actor_sets(snap: &Config, out: &Path, k: u32) -> Vec<String> {
    let t = &snap.train;
    vec![
        format!("control.actor_id={k}"),
        format!("control.seed={}", actor_seed(snap.control.seed, k)),
        format!(
            "control.log_dir=\"{}\"",
            out.join(format!("log-actor{k}")).display()
        ),
        format!("control.episodes={}", actor_share(t.episodes, t.actors, k)),
        "control.eval_every=0".into(),
        "control.eval_file=\"\"".into(),
        "control.eval_best_file=\"\"".into(),
    ]
}

/// The config both child processes run, with every path inside `out`.
fn snapshot(config: &Config, out: &Path, demos: Option<&Path>, potential: Option<&Path>) -> Config {
    let mut c = config.clone();
    let t = &config.train;
    c.control.run = run_name(out);
    c.control.episodes = t.episodes;
    c.control.log_dir = quoted(&out.join("log"));
    c.control.eval_file = quoted(&out.join("eval.jsonl"));
    c.control.eval_best_file = quoted(&out.join("actor_best.advw"));
    if c.control.eval_every == 0 {
        c.control.eval_every = (t.episodes / 10).max(1);
    }
    if t.actors > 1 {
        // The first actor's share of the budget, and its evaluations at about the same total
        // episode counts as one actor's would be.
        c.control.episodes = actor_share(t.episodes, t.actors, 0);
        c.control.eval_every = (c.control.eval_every / t.actors as u64).max(1);
    }
    if t.hil {
        // The robot runs in real time: no lockstep, the learner keeps up as it can.
        c.control.clock = ClockKind::Wall;
        c.control.lockstep_episodes = 0;
        c.driver.kind = DriverKind::Fci;
        c.sim_robot.port = 0;
        c.sim_robot.gripper_port = 0;
    }
    if c.control.clock == ClockKind::Sim && c.control.lockstep_episodes == 0 {
        c.control.lockstep_episodes = 1;
    }
    // No transition arrives while an evaluation runs, and a learner that took that for the
    // end of the run would end it (the control process then waits for weights in vain). Here
    // this process stops the learner when the run ends, so its idle timeout only has to
    // outlast the longest quiet span.
    if c.control.clock == ClockKind::Wall {
        // In real time: an evaluation (its episodes and the motions between them: a minute at
        // the real-robot study's 3 x 20 s), twice, and a minute.
        let episode = c.task.episode_steps as f64 * c.task.policy_period as f64 * c.sim.dt;
        let evaluation = c.control.eval_episodes as f64 * episode;
        c.learn.idle_timeout = c.learn.idle_timeout.max(2.0 * evaluation + 60.0);
    } else {
        // In simulated time an evaluation's wall time is the machine's: a 20-episode peg
        // insertion evaluation beside eight other runs on two cores outlasted 30 s.
        c.learn.idle_timeout = c.learn.idle_timeout.max(LOCKSTEP_IDLE_TIMEOUT);
        // The same holds for the control process's wait for the learner's weights after each
        // episode (an episode's updates, or a restarted learner's replay of the logs). This
        // process watches the learner and stops the run if it fails for good, so the wait
        // need not be the safety net.
        c.control.lockstep_timeout = c.control.lockstep_timeout.max(LOCKSTEP_IDLE_TIMEOUT);
    }
    c.learn.episodes = t.episodes;
    c.learn.log_file = quoted(&out.join("learn.mcap"));
    c.learn.checkpoint = quoted(&out.join("learn.safetensors"));
    c.learn.potential = potential.map(quoted).unwrap_or_default();
    c.learn.demos = demos.map(quoted).unwrap_or_default();
    c.learn.gail.enabled = t.method == Method::Gail;
    c.learn.td3.objective = match t.method {
        Method::Bc => advice_policy::td3::Objective::Bc,
        Method::Td3Bc => advice_policy::td3::Objective::Td3Bc,
        _ => advice_policy::td3::Objective::Td3,
    };
    c
}

fn write_config(config: &Config, path: &Path) -> Result<()> {
    let task = Task::new(config.task.clone());
    let preset = match task.name() {
        "peg_insertion" if config.task.reward == RewardKind::Real => "peg_insertion_real",
        n => n,
    };
    let text = format!(
        "# The resolved config of this run: `advice control --config {0}` and\n# `advice learn --config {0}` run exactly this.\npreset = \"{preset}\"\n\n{1}",
        path.display(),
        config.to_toml()
    );
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

/// Starts `exe args`; the child is sent SIGTERM if this process dies (even by SIGKILL), so a
/// killed supervisor leaves no control process driving the arm on its own: it stops the arm,
/// closes its log, and the run can be resumed.
pub(crate) fn spawn(exe: &Path, args: &[&str], stdout: Stdio) -> Result<Child> {
    use std::os::unix::process::CommandExt;
    let parent = std::process::id() as libc::pid_t;
    let mut command = Command::new(exe);
    command.args(args).stdout(stdout).stderr(Stdio::inherit());
    // SAFETY: prctl and getppid are async-signal-safe; nothing else runs between fork and exec.
    unsafe {
        command.pre_exec(move || {
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            // The parent may have died before prctl took effect.
            if libc::getppid() != parent {
                libc::raise(libc::SIGTERM);
            }
            Ok(())
        });
    }
    command
        .spawn()
        .with_context(|| format!("starting {} {}", exe.display(), args.join(" ")))
}

/// Starts the bridge pair of a run whose learner is on "another host" (`train.bridge`): the
/// learner side on `far_set`'s run, listening on a free loopback port, and the robot side on
/// the run's own, connected to it. Their output goes to `bridge-learner.txt` and
/// `bridge-robot.txt`.
fn start_bridges(
    exe: &Path,
    config: &str,
    snap: &Config,
    far_set: &str,
    out: &Path,
) -> Result<[Child; 2]> {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .context("finding a free loopback port for the bridge")?
        .port();
    let key = format!("bridge.key=\"{}\"", snap.bridge.prefix(&snap.control.run));
    let listen = format!("bridge.listen=[\"tcp/127.0.0.1:{port}\"]");
    let connect = format!("bridge.connect=[\"tcp/127.0.0.1:{port}\"]");
    let file = |name: &str| -> Result<Stdio> {
        let path = out.join(name);
        Ok(std::fs::File::create(&path)
            .with_context(|| format!("creating {}", path.display()))?
            .into())
    };
    let far = spawn(
        exe,
        &[
            "bridge", "learner", "--config", config, "--set", far_set, "--set", &key, "--set",
            &listen,
        ],
        file("bridge-learner.txt")?,
    )?;
    std::thread::sleep(Duration::from_millis(300));
    let near = spawn(
        exe,
        &[
            "bridge", "robot", "--config", config, "--set", &key, "--set", &connect,
        ],
        file("bridge-robot.txt")?,
    )?;
    // The robot side's start: its Zenoh session and iceoryx2 ports, before the control
    // process publishes its first transition.
    std::thread::sleep(Duration::from_millis(700));
    eprintln!("advice train: the learner is behind a Zenoh bridge on tcp/127.0.0.1:{port}");
    Ok([far, near])
}

/// Starts `advice sim-robot` on the run's config (free ports) and reads where it listens;
/// the rest of its output goes to `log`.
fn start_sim_robot(exe: &Path, config: &str, log: &Path) -> Result<(Child, String, u16)> {
    let mut child = spawn(exe, &["sim-robot", "--config", config], Stdio::piped())?;
    let stdout = child.stdout.take().context("sim-robot stdout")?;
    let mut lines = BufReader::new(stdout).lines();
    let first = lines
        .next()
        .and_then(Result::ok)
        .context("sim-robot ended before it listened")?;
    let after = |key: &str| -> Option<String> {
        let rest = &first[first.find(key)? + key.len()..];
        rest.split([',', ' ']).next().map(str::to_string)
    };
    let address = after(" on ").with_context(|| format!("sim-robot said {first:?}"))?;
    let gripper = after("gripper on ")
        .and_then(|g| g.rsplit(':').next().and_then(|p| p.parse().ok()))
        .unwrap_or(0);
    let mut out =
        std::fs::File::create(log).with_context(|| format!("creating {}", log.display()))?;
    let _ = writeln!(out, "{first}");
    std::thread::spawn(move || {
        for line in lines.map_while(Result::ok) {
            let _ = writeln!(out, "{line}");
        }
    });
    Ok((child, address, gripper))
}

/// Copies the learner's stdout to `learn.jsonl` and reads its metrics into `progress`; the
/// thread ends when the learner's stdout closes.
fn follow_learner(
    child: &mut Child,
    file: &Path,
    progress: Arc<Progress>,
) -> Result<std::thread::JoinHandle<()>> {
    let stdout = child.stdout.take().context("learner stdout")?;
    let mut out = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(file)
        .with_context(|| format!("opening {}", file.display()))?;
    Ok(std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            let _ = writeln!(out, "{line}");
            if let Ok(v) = serde_json::from_str::<serde_json::Value>(&line) {
                if let Some(u) = v["charts/updates"].as_u64() {
                    progress.updates.fetch_max(u, Ordering::Relaxed);
                }
                if v.get("charts/episodes_replayed").is_some()
                    || v.get("charts/episodes_loaded").is_some()
                {
                    progress.learner_ready.store(true, Ordering::Relaxed);
                }
                if let Some(r) = v["charts/updates_per_s"].as_f64() {
                    progress
                        .rate_milli
                        .store((r * 1000.0) as u64, Ordering::Relaxed);
                }
                if v.get("episode").is_some() {
                    progress.episodes.fetch_add(1, Ordering::Relaxed);
                    if v["charts/success"].as_u64() == Some(1) {
                        progress.successes.fetch_add(1, Ordering::Relaxed);
                    }
                }
            }
        }
    }))
}

/// Copies the control process's stdout to `control.txt`; returns its `summary:` line later.
fn follow_control(
    child: &mut Child,
    file: &Path,
    progress: Arc<Progress>,
) -> Result<std::thread::JoinHandle<Option<serde_json::Value>>> {
    let stdout = child.stdout.take().context("control stdout")?;
    // A resumed run's control process adds to what the earlier ones printed.
    let mut out = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(file)
        .with_context(|| format!("opening {}", file.display()))?;
    Ok(std::thread::spawn(move || {
        let mut summary = None;
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            let _ = writeln!(out, "{line}");
            if let Some(s) = line.strip_prefix("summary: ") {
                summary = serde_json::from_str(s).ok();
            } else if let Ok(v) = serde_json::from_str::<serde_json::Value>(&line)
                && let Ok(e) = serde_json::from_value::<EvalResult>(v["eval"].clone())
                && let Ok(mut last) = progress.last_eval.lock()
            {
                *last = Some((e.train_episodes, e.success_rate));
            }
        }
        summary
    }))
}

pub(crate) fn interrupt(child: &Child) {
    // SAFETY: kill(2) on our own child's pid, no memory involved.
    unsafe {
        libc::kill(child.id() as libc::pid_t, libc::SIGINT);
    }
}

pub(crate) fn wait_timeout(child: &mut Child, timeout: Duration) -> Result<Option<ExitStatus>> {
    let start = Instant::now();
    loop {
        if let Some(s) = child.try_wait()? {
            return Ok(Some(s));
        }
        if start.elapsed() > timeout {
            return Ok(None);
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Runs one training run into `out`. `exe` is the `advice` binary for the child processes.
pub fn run(config: &Config, out: &Path, exe: &Path) -> Result<Summary> {
    let started = Instant::now();
    let t = config.train.clone();
    if t.episodes == 0 {
        bail!("`train.episodes` must be at least 1");
    }
    if t.actors > 1 && t.hil {
        bail!(
            "`train.actors = {}` with `train.hil`: several actors run on simulated arms in-process; hardware in the loop takes one",
            t.actors
        );
    }
    if t.actors as u64 > t.episodes {
        bail!(
            "`train.actors = {}` is more than `train.episodes = {}`: every actor needs an episode",
            t.actors,
            t.episodes
        );
    }
    if out.exists() && std::fs::read_dir(out)?.next().is_some() {
        bail!(
            "{} already holds a run: pick another --out, or remove it (nothing was changed)",
            out.display()
        );
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let out = absolute(out)?;
    let task = Task::new(config.task.clone());
    eprintln!(
        "advice train: {} with {} (seed {}), {} episodes -> {}",
        task.name(),
        t.method.name(),
        config.control.seed,
        t.episodes,
        out.display()
    );

    // Demonstrations.
    let demos = if !t.method.needs_demos() {
        None
    } else if !t.demos.is_empty() {
        let p = absolute(Path::new(&t.demos))?;
        crate::tasks::demo::read(&p).with_context(|| format!("train.demos = {}", t.demos))?;
        Some(p)
    } else {
        let p = out.join("demos.mcap");
        let report = crate::tasks::demo::record(
            &config.demo_setup(),
            t.demo_episodes,
            config.control.seed,
            Some(&p),
            |_| {},
        )
        .context("recording demonstrations")?;
        eprintln!(
            "recorded {} {:?} demonstrations: success rate {:.0}%, mean return {:.1}",
            t.demo_episodes,
            config.expert.kind,
            100.0 * report.success_rate(),
            report.mean_return()
        );
        Some(p)
    };

    // Potential.
    let potential = match (t.method.potential(), t.potential.is_empty()) {
        (None, _) => None,
        (Some(_), false) => Some(absolute(Path::new(&t.potential))?),
        (Some(kind), true) => {
            let dir = out.join("potential");
            let demo_file = demos.as_deref().expect("shaping methods have demos");
            crate::learn::potential::run(&config.potential_setup(), kind, demo_file, &dir)?;
            Some(dir)
        }
    };

    let snap = snapshot(config, &out, demos.as_deref(), potential.as_deref());
    write_config(&snap, &out.join("config.toml"))?;
    supervise(snap, &out, exe, started, None)
}

/// How a resumed run goes on.
struct Resumption {
    /// Where the log says the run stands.
    point: crate::log::ResumePoint,
    /// Training episodes at each earlier resumption, and this one's last.
    resumed: Vec<u64>,
    /// "exact" or "checkpoint".
    how: &'static str,
}

/// Goes on with the interrupted run in `out` (its control process, learner, supervisor or
/// machine died, or it was stopped): the learner rebuilt from the control log, the control
/// process from its next episode, with the episode budget, the evaluations and the best actor
/// kept. In lockstep simulation the learner replays every finished episode, so the run ends
/// exactly as an unbroken one would; on a wall clock it starts from its checkpoint.
pub fn resume(out: &Path, exe: &Path) -> Result<Summary> {
    let started = Instant::now();
    let out = absolute(out)?;
    let config_path = out.join("config.toml");
    if !config_path.exists() {
        bail!(
            "{} holds no run to resume (no config.toml): start one with `advice train --out`",
            out.display()
        );
    }
    if let Ok(text) = std::fs::read_to_string(out.join("summary.json"))
        && let Ok(done) = serde_json::from_str::<Summary>(&text)
        && done.finished()
    {
        eprintln!(
            "advice train: {} finished already ({} episodes); nothing to resume",
            out.display(),
            done.episodes
        );
        return Ok(done);
    }
    let mut snap = crate::cli::config::load(None, Some(&config_path), &[])
        .with_context(|| format!("reading the run's config {}", config_path.display()))?;
    if snap.train.bridge {
        bail!(
            "{} ran its learner behind a Zenoh bridge (train.bridge): resuming such a run is not supported yet",
            out.display()
        );
    }
    if snap.train.actors > 1 {
        bail!(
            "{} ran {} actors: resuming a run of several actors is not supported yet (rerun it; the log folders log/ and log-actor*/ hold what ran)",
            out.display(),
            snap.train.actors
        );
    }
    snap.control.run = run_name(&out);
    let log_dir = out.join("log");
    let (point, _) = crate::log::read_resume(&log_dir, false)
        .with_context(|| format!("reading where the run stands in {}", log_dir.display()))?;
    // The log is the record: evaluations it does not hold (their writer outlived the log's)
    // are dropped from eval.jsonl, so the resumed run repeats them.
    let eval_file = out.join("eval.jsonl");
    let mut lines = String::new();
    for e in &point.evaluations {
        lines += &serde_json::to_string(&e.result)?;
        lines.push('\n');
    }
    let before = read_evals(&eval_file).map(|e| e.len()).unwrap_or(0);
    std::fs::write(&eval_file, lines)
        .with_context(|| format!("writing {}", eval_file.display()))?;
    if before > point.evaluations.len() {
        eprintln!(
            "advice train: eval.jsonl held {before} evaluations, the log {}: kept the log's",
            point.evaluations.len()
        );
    }
    let lockstep = snap.control.clock == ClockKind::Sim && snap.control.lockstep_episodes == 1;
    let how = if lockstep { "exact" } else { "checkpoint" };
    if !lockstep {
        // The control process starts with the checkpoint's actor, not random actions.
        let ckpt = out.join("learn.safetensors");
        let task = Task::new(snap.task.clone());
        let mut td3 =
            advice_policy::td3::Td3::new(snap.learn.td3.clone(), task.obs_dim(), task.act_dim());
        if ckpt.exists() && td3.restore(&ckpt).is_ok() {
            let actor = out.join("resume_actor.advw");
            std::fs::write(&actor, td3.actor_blob(0))?;
            snap.control.actor = quoted(&actor);
        }
    }
    let resumes_file = out.join("resumes.json");
    let mut resumed: Vec<u64> = std::fs::read_to_string(&resumes_file)
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or_default();
    resumed.push(point.trained);
    std::fs::write(&resumes_file, serde_json::to_string(&resumed)?)?;
    write_config(&snap, &config_path)?;
    eprintln!(
        "advice train: resuming {} after {} of {} training episodes and {} evaluations ({})",
        out.display(),
        point.trained,
        snap.train.episodes,
        point.evaluations.len(),
        if lockstep {
            "lockstep: the learner replays every finished episode"
        } else {
            "wall clock: the learner from its checkpoint"
        }
    );
    supervise(
        snap,
        &out,
        exe,
        started,
        Some(Resumption {
            point,
            resumed,
            how,
        }),
    )
}

/// Runs the child processes of the run in `out` on `snap` (written to `config.toml`) to the
/// end, then writes the summary.
fn supervise(
    mut snap: Config,
    out: &Path,
    exe: &Path,
    started: Instant,
    resumption: Option<Resumption>,
) -> Result<Summary> {
    let t = snap.train.clone();
    let task = Task::new(snap.task.clone());
    let config_path = out.join("config.toml");
    let cfg_arg = config_path.display().to_string();
    let log_dir = out.join("log");
    let logs = log_dir.display().to_string();

    crate::rt::install_signal_handlers();
    // Hardware in the loop: the robot first; the others are pointed at where it listens.
    let robot = if t.hil {
        let (child, address, gripper) = start_sim_robot(exe, &cfg_arg, &out.join("robot.txt"))?;
        snap.driver.fci.address = address;
        snap.driver.fci.gripper_port = gripper;
        write_config(&snap, &config_path)?;
        eprintln!(
            "advice train: hardware in the loop: sim-robot on {} (see robot.txt)",
            snap.driver.fci.address
        );
        Some(child)
    } else {
        None
    };
    // The learner behind Zenoh: its own run name, reached only through the bridge pair.
    let far_set = format!("control.run=\"{}-far\"", snap.control.run);
    let bridges = if t.bridge {
        Some(start_bridges(exe, &cfg_arg, &snap, &far_set, out)?)
    } else {
        None
    };
    let progress = Arc::new(Progress::default());
    let mut learn_args = vec!["learn", "--config", &cfg_arg];
    if t.bridge {
        learn_args.extend(["--set", &far_set]);
    }
    let mut control_args = vec!["control", "--config", &cfg_arg];
    if let Some(r) = &resumption {
        progress.episodes.store(r.point.trained, Ordering::Relaxed);
        progress
            .successes
            .store(r.point.successes, Ordering::Relaxed);
        learn_args.extend(["--from-logs", &logs]);
        if r.how == "exact" {
            learn_args.push("--replay");
        } else if out.join("learn.safetensors").exists() {
            learn_args.push("--resume");
        }
        control_args.push("--resume");
    }
    let bar = progress::bar(t.episodes);
    let mut learner = spawn(exe, &learn_args, Stdio::piped())?;
    let mut followers = vec![follow_learner(
        &mut learner,
        &out.join("learn.jsonl"),
        progress.clone(),
    )?];
    if resumption.is_some() {
        // The learner rebuilds itself from the log first (a replay can outlast the control
        // process's lockstep timeout).
        while !progress.learner_ready.load(Ordering::Relaxed) {
            if let Some(status) = learner.try_wait()? {
                bail!("the learner ended ({status}) before it had rebuilt the run from its log");
            }
            if crate::rt::terminate_requested() {
                interrupt(&learner);
                bail!("stopped by a signal while the learner rebuilt the run");
            }
            std::thread::sleep(Duration::from_millis(100));
        }
    } else {
        std::thread::sleep(Duration::from_millis(300));
    }
    let mut control = spawn(exe, &control_args, Stdio::piped())?;
    let control_out = follow_control(&mut control, &out.join("control.txt"), progress.clone())?;
    // More actors: the same config with their own id, seed, log folder and share.
    let mut others = Vec::new();
    for k in 1..t.actors {
        let sets = actor_sets(&snap, out, k);
        let mut args: Vec<&str> = vec!["control", "--config", &cfg_arg];
        for set in &sets {
            args.extend(["--set", set]);
        }
        let mut child = spawn(exe, &args, Stdio::piped())?;
        let follower = follow_control(
            &mut child,
            &out.join(format!("control-actor{k}.txt")),
            progress.clone(),
        )?;
        others.push((child, follower, None::<ExitStatus>));
    }

    let mut restarts = 0u32;
    let mut interrupted = false;
    let mut learner_done = false;
    let control_status = loop {
        std::thread::sleep(Duration::from_millis(200));
        show_progress(&bar, &progress);
        if crate::rt::terminate_requested() && !interrupted {
            interrupted = true;
            interrupt(&control);
            for (child, _, _) in &others {
                interrupt(child);
            }
            interrupt(&learner);
        }
        for (child, _, status) in others.iter_mut() {
            if status.is_none() {
                *status = child.try_wait()?;
            }
        }
        if others.iter().all(|(_, _, status)| status.is_some())
            && let Some(s) = control.try_wait()?
        {
            break s;
        }
        if !learner_done && let Some(status) = learner.try_wait()? {
            // A learner that exits by itself (its episode count, or no data) is done; one
            // that fails or is killed is restarted.
            if status.success() || interrupted {
                learner_done = true;
                continue;
            }
            if restarts >= t.learner_restarts {
                bar.suspend(|| {
                    eprintln!(
                        "advice train: the learner stopped ({status}) and has been restarted {restarts} times: stopping"
                    )
                });
                interrupt(&control);
                for (child, _, _) in &others {
                    interrupt(child);
                }
                learner_done = true;
                continue;
            }
            restarts += 1;
            bar.suspend(|| {
                eprintln!(
                    "advice train: the learner stopped ({status}); restarting it ({restarts}/{}) from its checkpoint and the control log",
                    t.learner_restarts
                )
            });
            // Let the control log's writer flush what the learner missed.
            std::thread::sleep(Duration::from_secs_f64(snap.log.flush_seconds + 0.5));
            let mut args = vec!["learn", "--config", &cfg_arg];
            if t.bridge {
                args.extend(["--set", &far_set]);
            }
            args.extend(["--from-logs", &logs]);
            if out.join("learn.safetensors").exists() {
                args.push("--resume");
            }
            learner = spawn(exe, &args, Stdio::piped())?;
            followers.push(follow_learner(
                &mut learner,
                &out.join("learn.jsonl"),
                progress.clone(),
            )?);
        }
    };
    show_progress(&bar, &progress);
    bar.finish();
    if let Some(mut robot) = robot {
        interrupt(&robot);
        if wait_timeout(&mut robot, Duration::from_secs(5))?.is_none() {
            let _ = robot.kill();
        }
        let _ = robot.wait();
    }
    // A learner that replayed the whole budget waits to be stopped.
    let replayed_all = resumption
        .as_ref()
        .is_some_and(|r| r.how == "exact" && r.point.trained >= t.episodes);
    if !learner_done && replayed_all {
        interrupt(&learner);
    }
    if !learner_done && wait_timeout(&mut learner, Duration::from_secs(30))?.is_none() {
        interrupt(&learner);
        if wait_timeout(&mut learner, Duration::from_secs(10))?.is_none() {
            let _ = learner.kill();
        }
    }
    let _ = learner.wait();
    for mut bridge in bridges.into_iter().flatten() {
        interrupt(&bridge);
        if wait_timeout(&mut bridge, Duration::from_secs(5))?.is_none() {
            let _ = bridge.kill();
        }
        let _ = bridge.wait();
    }
    // Every line the learners printed is in learn.jsonl and in `progress` from here on.
    for f in followers {
        let _ = f.join();
    }
    let control_summary = control_out.join().ok().flatten().unwrap_or_default();
    let other_summaries: Vec<serde_json::Value> = others
        .into_iter()
        .map(|(_, follower, _)| follower.join().ok().flatten().unwrap_or_default())
        .collect();
    if !control_status.success() && control_summary.is_null() {
        bail!(
            "the control process failed ({control_status}); see {}",
            out.join("control.txt").display()
        );
    }

    let mut evals = read_evals(&out.join("eval.jsonl"))?;
    let evaluated_all = evals
        .last()
        .is_some_and(|e| e.train_episodes >= snap.control.episodes);
    if t.actors > 1 {
        // The first actor's evaluations at the episodes the learner had trained on (its
        // policy version: one per episode received), over all actors.
        for e in &mut evals {
            e.train_episodes = e.policy_version;
        }
    }
    let last = evals.last().cloned().unwrap_or_default();
    let (before, successes_before) = resumption
        .as_ref()
        .map_or((0, 0), |r| (r.point.trained, r.point.successes));
    let count = |key: &str| -> u64 {
        std::iter::once(&control_summary)
            .chain(&other_summaries)
            .map(|s| s[key].as_u64().unwrap_or(0))
            .sum()
    };
    let episodes = before + count("episodes");
    let updates = progress.updates.load(Ordering::Relaxed);
    let summary = Summary {
        task: task.name().to_string(),
        method: t.method.name().to_string(),
        seed: snap.control.seed,
        episodes,
        env_steps: episodes * snap.control.episode_steps(snap.task.episode_steps, false) as u64,
        updates,
        train_successes: successes_before + count("successes"),
        success_rate: last.success_rate,
        return_mean: last.return_mean,
        episodes_to_90: evals
            .iter()
            .find(|e| e.success_rate >= 0.9)
            .map(|e| e.train_episodes),
        best_eval_episodes: evals
            .iter()
            .fold(None::<&EvalResult>, |best, e| match best {
                Some(b) if !e.beats(b) => Some(b),
                _ => Some(e),
            })
            .map(|e| e.train_episodes),
        eval: EvalCurve::from_results(&evals),
        learner_restarts: restarts,
        stop_reason: control_summary["stop_reason"]
            .as_str()
            .unwrap_or("unknown")
            .to_string(),
        complete: !interrupted && episodes >= t.episodes && evaluated_all,
        actors: t.actors,
        log_error: control_summary["log_error"]
            .as_str()
            .unwrap_or_default()
            .to_string(),
        resumed: resumption
            .as_ref()
            .map(|r| r.resumed.clone())
            .unwrap_or_default(),
        resumed_how: resumption
            .as_ref()
            .map(|r| r.how.to_string())
            .unwrap_or_default(),
        timing: (snap.control.clock != ClockKind::Sim)
            .then(|| LoopTiming::from_control_summary(&control_summary))
            .flatten(),
        wall_seconds: (started.elapsed().as_secs_f64() * 10.0).round() / 10.0,
    };
    if let Ok(ckpt) = advice_policy::checkpoint::Checkpoint::open(&out.join("learn.safetensors"))
        && ckpt.meta("kind").is_ok()
    {
        let mut td3 =
            advice_policy::td3::Td3::new(snap.learn.td3.clone(), task.obs_dim(), task.act_dim());
        if td3.restore(&out.join("learn.safetensors")).is_ok() {
            std::fs::write(out.join("actor.advw"), td3.actor_blob(0))?;
        }
    }
    let json = serde_json::to_string_pretty(&summary)?;
    std::fs::write(out.join("summary.json"), format!("{json}\n"))?;
    draw_curve(
        &summary,
        snap.control.episode_steps(snap.task.episode_steps, false) as u64,
        &out.join("curve.png"),
    )?;
    eprintln!(
        "advice train: {} episodes, {} updates, final evaluation: success {:.0}%, return {:.1}; {:.0} s\n  {}\n  {}",
        summary.episodes,
        summary.updates,
        100.0 * summary.success_rate,
        summary.return_mean,
        summary.wall_seconds,
        out.join("summary.json").display(),
        out.join("curve.png").display()
    );
    if interrupted {
        eprintln!("advice train: stopped by a signal before the end");
    }
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::{LOCKSTEP_IDLE_TIMEOUT, snapshot};
    use crate::cli::config::Config;
    use std::path::Path;

    #[test]
    fn a_learner_and_a_lockstep_wait_outlast_a_loaded_machine_in_simulated_time() {
        let mut config = Config::embedded("peg_insertion_real").unwrap();
        config.train.hil = true;
        config.control.eval_episodes = 3;
        let c = snapshot(&config, Path::new("/tmp/run"), None, None);
        // 3 episodes of 100 steps at 200 ms: a minute without a transition.
        let evaluation = 3.0 * 100.0 * 200.0 * 0.001;
        assert!(
            c.learn.idle_timeout > evaluation,
            "the learner would stop at the first evaluation: {} s",
            c.learn.idle_timeout
        );
        // In simulated time the span depends on the machine's load, not on the config.
        let sim = Config::embedded("peg2d").unwrap();
        let s = snapshot(&sim, Path::new("/tmp/run"), None, None);
        assert!(sim.learn.idle_timeout < LOCKSTEP_IDLE_TIMEOUT);
        assert_eq!(s.learn.idle_timeout, LOCKSTEP_IDLE_TIMEOUT);
        assert!(sim.control.lockstep_timeout < LOCKSTEP_IDLE_TIMEOUT);
        assert_eq!(s.control.lockstep_timeout, LOCKSTEP_IDLE_TIMEOUT);
        // In wall time the control process keeps its own bound.
        assert_eq!(c.control.lockstep_timeout, config.control.lockstep_timeout);
    }
}
