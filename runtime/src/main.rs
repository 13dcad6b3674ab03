//! The `advice` command line.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::{Args, Parser, Subcommand};

use advice_runtime::bridge;
use advice_runtime::cli::config::{self, Config};
use advice_runtime::cli::{bench, experiment, probe, train, values};
use advice_runtime::control::{self, ControlSummary};
use advice_runtime::learn::{self, potential};
use advice_runtime::tasks::{ExpertKind, Task, demo};

/// Real-time robot learning with demonstrations as advice: TD3 on rewards shaped by a
/// generative model of imperfect demonstrations, on a simulated or real Franka arm.
#[derive(Parser)]
#[command(name = "advice", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

// The options every command that loads a config takes (a plain comment: a doc comment here
// would become the help text of a subcommand that has none of its own).
#[derive(Args, Clone)]
struct ConfigArgs {
    /// Task whose embedded config to start from: peg_insertion, pick_and_place, peg2d,
    /// peg_insertion_real [default: the config file's `preset`, else peg_insertion].
    #[arg(long)]
    task: Option<String>,
    /// TOML config merged over the task's embedded config (`advice config show` prints one).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Override one config field, e.g. `--set task.max_speed=0.1`; repeatable, applied in order.
    #[arg(long = "set", value_name = "KEY.PATH=VALUE")]
    sets: Vec<String>,
}

impl ConfigArgs {
    fn load(&self, extra: &[String]) -> Result<Config> {
        let mut sets = extra.to_vec();
        sets.extend(self.sets.iter().cloned());
        Ok(config::load(
            self.task.as_deref(),
            self.config.as_deref(),
            &sets,
        )?)
    }
}

#[derive(Subcommand)]
enum Command {
    /// A study: every (method, seed) of a `configs/experiments/*.toml` file as an `advice train`
    /// run (resuming finished ones), then `results.md`, `results.json` and a figure.
    Experiment {
        /// The study file.
        file: PathBuf,
        /// Seeds to run instead of the file's, e.g. `--seeds 1,2,3`.
        #[arg(long, value_delimiter = ',')]
        seeds: Option<Vec<u64>>,
        /// Only these methods of the file (their keys), e.g. `--methods gan,flow`; the
        /// results then list only them (`--report` without it lists every method's runs).
        #[arg(long, value_delimiter = ',')]
        methods: Option<Vec<String>>,
        /// Add the study's `quick` overrides: a tiny budget, for tests.
        #[arg(long)]
        quick: bool,
        /// Runs at a time [default: the file's `parallel`].
        #[arg(long)]
        parallel: Option<usize>,
        /// Output folder [default: runs/experiments/<name>].
        #[arg(long, value_name = "DIR")]
        out: Option<PathBuf>,
        /// Only (re)write the results from the runs already finished.
        #[arg(long)]
        report: bool,
    },
    /// One training run on the simulated arm, start to finish: demonstrations, potential,
    /// `advice control` and `advice learn` as supervised child processes, evaluations, and a
    /// run folder with `summary.json` and `curve.png`.
    Train {
        #[command(flatten)]
        config: ConfigArgs,
        /// Run folder [default: runs/<task>-<method>-seed<control.seed>]; must not hold a run.
        #[arg(long, value_name = "DIR")]
        out: Option<PathBuf>,
        /// Hardware in the loop: run `advice sim-robot` as a third process and drive it over
        /// FCI in wall time (`train.hil = true`).
        #[arg(long)]
        hil: bool,
        /// Control processes feeding the one learner (simulated arms with seeds of their own;
        /// evaluations on the first): `train.actors`.
        #[arg(long, value_name = "N")]
        actors: Option<u32>,
        /// The learner behind `advice bridge` over Zenoh on loopback, as if on another host
        /// (`train.bridge = true`).
        #[arg(long)]
        bridge: bool,
        /// One seed for the whole run: initial states, exploration, demonstrations, learner
        /// and potential (as `advice experiment` seeds its runs) [default: the config's].
        #[arg(long)]
        seed: Option<u64>,
        /// Go on with the interrupted run in DIR (its control process, learner, supervisor or
        /// machine died, or it was stopped) on the config it ran, to its episode budget; in
        /// lockstep simulation it ends exactly as an unbroken run would.
        #[arg(long, value_name = "DIR", conflicts_with_all = ["out", "hil", "actors", "bridge", "seed", "task", "config", "sets"])]
        resume: Option<PathBuf>,
    },
    /// Record scripted demonstrations to MCAP and print the demonstrator's success rate.
    Demo {
        #[command(flatten)]
        config: ConfigArgs,
        /// Which demonstrator (`suboptimal` exists for peg2d only) [default: expert.kind].
        #[arg(long, value_enum)]
        expert: Option<ExpertKind>,
        /// Action noise std [default: expert.noise].
        #[arg(long)]
        noise: Option<f64>,
        /// Number of episodes.
        #[arg(long, default_value_t = 40)]
        episodes: usize,
        /// Seed of the initial states and the noise.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Output MCAP file; without it nothing is written.
        #[arg(long, value_name = "FILE")]
        out: Option<PathBuf>,
    },
    /// The real-time control process: runs the task's episodes on the arm at a fixed rate with
    /// the current policy (the initial one until a learner sends weights), streams transitions
    /// over iceoryx2 and logs to MCAP, until the episode count, the duration, or Ctrl-C.
    Control {
        #[command(flatten)]
        config: ConfigArgs,
        /// Seed of initial states and exploration (`control.seed`) [default: the config's].
        #[arg(long)]
        seed: Option<u64>,
        /// Go on with the interrupted run whose log is in `control.log_dir`: from its next
        /// episode (or the evaluation it owes), its noise streams and evaluations continued,
        /// into a file of its own beside the earlier ones.
        #[arg(long)]
        resume: bool,
    },
    /// The learner process: trains TD3 on the transitions `advice control` streams (same
    /// `control.run`) and publishes the actor after every episode.
    Learn {
        #[command(flatten)]
        config: ConfigArgs,
        /// Rebuild the replay buffer from the transitions in the MCAP logs of this folder first.
        #[arg(long, value_name = "DIR")]
        from_logs: Option<PathBuf>,
        /// Start from the networks in `learn.checkpoint` (after a crash or a stop).
        #[arg(long)]
        resume: bool,
        /// With `--from-logs`: replay every finished episode of the log through the same
        /// updates from the same seeds instead of loading a checkpoint (exact for a lockstep run).
        #[arg(long, requires = "from_logs", conflicts_with = "resume")]
        replay: bool,
    },
    /// Carry a run's streams between hosts over Zenoh: `robot` beside the control processes,
    /// `learner` beside the learner (`[bridge]`: endpoints, key, mode; docs/bridge.md).
    Bridge {
        /// Which host this is: `robot` or `learner`.
        #[arg(value_enum)]
        side: BridgeSide,
        #[command(flatten)]
        config: ConfigArgs,
    },
    /// Train a shaping potential offline from a demonstration MCAP (`advice demo --out`).
    Potential {
        #[command(flatten)]
        config: ConfigArgs,
        /// Which potential: gan (WGAN-GP critic) or flow (masked autoregressive flow).
        #[arg(long, default_value = "gan")]
        kind: String,
        /// The demonstration file.
        #[arg(long, value_name = "FILE")]
        demos: PathBuf,
        /// Output folder (created; its parent must exist).
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
        /// Seed of the potential's training (both kinds) [default: the config's].
        #[arg(long)]
        seed: Option<u64>,
    },
    /// Roll out the policy that follows a trained potential alone (`argmax_a Phi(s, a)` over a
    /// grid of actions) on the simulated task: how much of the demonstrator the advice carries.
    Rollout {
        #[command(flatten)]
        config: ConfigArgs,
        /// Folder of the potential (`advice potential --out`).
        #[arg(long, value_name = "DIR")]
        potential: PathBuf,
        /// Number of episodes.
        #[arg(long, default_value_t = 10)]
        episodes: usize,
        /// Seed of the initial states.
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
    /// What a finished run's critic and potential tell its actor: the actor's own episodes on
    /// the simulated task, with `Q1`, `Phi`, the actor's objective and their action gradients
    /// at every step (`--out` CSV), and at each episode's last step the best action per
    /// component for the objective, `Q1` and `Phi` alone (one JSON line per episode).
    Values {
        /// A run folder of `advice train` (its `config.toml`, `learn.safetensors`, `potential/`).
        #[arg(long, value_name = "DIR")]
        run: PathBuf,
        /// Number of episodes.
        #[arg(long, default_value_t = 5)]
        episodes: usize,
        /// Seed of the initial states and the noise.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Gaussian action noise std on the actor's actions (0: the deterministic actor).
        #[arg(long, default_value_t = 0.0)]
        noise: f64,
        /// Write every step's row here (CSV).
        #[arg(long, value_name = "FILE")]
        out: Option<PathBuf>,
        /// Override one field of the run's config, e.g. `--set sim.dt=0.002`; repeatable.
        #[arg(long = "set", value_name = "KEY.PATH=VALUE")]
        sets: Vec<String>,
    },
    /// Attach to a running control process as a learner would: count transitions and gaps, and
    /// optionally publish random actor weights (a diagnostics tool, and the tests' consumer).
    Probe {
        /// Run name (`control.run` of the control process).
        #[arg(long, default_value = "default")]
        run: String,
        /// Stop after this many seconds.
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
        /// Publish random weights for an actor `obs_dim,hidden...,act_dim` (e.g. 6,64,64,3),
        /// versions 1, 2, ..., every `--publish-every` seconds.
        #[arg(long, value_delimiter = ',')]
        publish: Vec<usize>,
        /// Seconds between publications.
        #[arg(long, default_value_t = 1.0)]
        publish_every: f64,
        /// Stop reading (but stay attached) from this second on, to test a stalled consumer.
        #[arg(long)]
        stall_after: Option<f64>,
    },
    /// Serve the simulated arm (with the task's scene) behind the Franka Control Interface at
    /// 1 kHz wall clock, as an FR3 (FCI 10) or a Panda (FCI 5), for hardware-in-the-loop runs:
    /// `advice control --set driver.kind=\"fci\"` (or libfranka) drives it as a robot. Faults
    /// from `[sim_robot.faults]`. Until Ctrl-C.
    SimRobot {
        #[command(flatten)]
        config: ConfigArgs,
        /// 10 (FR3) or 5 (Panda) [default: sim_robot.version].
        #[arg(long)]
        fci_version: Option<u16>,
        /// Listen address [default: sim_robot.address, loopback].
        #[arg(long)]
        address: Option<String>,
        /// Stop after this many seconds (0: at Ctrl-C only).
        #[arg(long, default_value_t = 0.0)]
        seconds: f64,
        /// A live view of the robot side (`host:port`, e.g. 127.0.0.1:8766; port 0 picks one):
        /// a Foxglove WebSocket server streaming the state it serves at `log.live_hz`, also
        /// logged to `control.log_dir/sim-robot/sim-robot.mcap`.
        #[arg(long, value_name = "ADDRESS")]
        live: Option<String>,
    },
    /// `advice control` at 1 kHz wall clock with `advice learn` for many minutes, watched from
    /// outside: memory, open files and threads of both, /dev/shm, log size, and the loop's tick
    /// statistics per minute. Writes `soak.jsonl` (as it goes), `soak.md` and `soak.json`.
    Soak {
        #[command(flatten)]
        config: ConfigArgs,
        /// Minutes to run.
        #[arg(long, default_value_t = 60.0)]
        minutes: f64,
        /// Seconds between samples of the processes.
        #[arg(long, default_value_t = 10.0)]
        every: f64,
        /// Output folder [default: runs/soak-<unix time>].
        #[arg(long)]
        out: Option<PathBuf>,
        /// Only rewrite `soak.md` and `soak.json` of the finished soak in this folder, from
        /// what it left there (its samples, log and summary), with this build's table.
        #[arg(long, value_name = "DIR", conflicts_with = "out")]
        report: Option<PathBuf>,
    },
    /// MCAP logs.
    Log {
        #[command(subcommand)]
        what: LogCommand,
    },
    /// Benchmarks.
    Bench {
        #[command(subcommand)]
        what: BenchCommand,
    },
    /// Configs.
    Config {
        #[command(subcommand)]
        what: ConfigCommand,
    },
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum BridgeSide {
    Robot,
    Learner,
}

#[derive(Subcommand)]
enum BenchCommand {
    /// TD3 updates per second with and without the shaping potential (the hand-written
    /// learner, and the same update in burn), and optionally in PyTorch and JAX side by side.
    Learn {
        /// Hidden layer widths of actor, critics and potential.
        #[arg(long, value_delimiter = ',', default_value = "256,256,256")]
        hidden: Vec<usize>,
        /// Batch size.
        #[arg(long, default_value_t = 256)]
        batch: usize,
        /// Observation size.
        #[arg(long, default_value_t = 30)]
        obs: usize,
        /// Action size.
        #[arg(long, default_value_t = 4)]
        act: usize,
        /// Updates timed per variant.
        #[arg(long, default_value_t = 200)]
        updates: usize,
        /// Then time the same update in PyTorch with this Python (one that has `torch`), in
        /// the same run on the same threads, and print the ratio.
        #[arg(long, value_name = "PYTHON")]
        torch: Option<PathBuf>,
        /// Then time the same update in JAX, jit-compiled (a Python that has `jax`).
        #[arg(long, value_name = "PYTHON")]
        jax: Option<PathBuf>,
    },
    /// Every side-by-side pair whose reference the given Python can run, in one invocation:
    /// the TD3 update against burn, PyTorch and JAX (3 x 256 and 2 x 256, with and without
    /// shaping), the simulator against MuJoCo's FetchPickAndPlace-v4, the Panda's FK and
    /// Jacobian against pinocchio; a markdown table of ratios, and what is missing.
    Compare {
        /// A Python with the references (`torch`, `jax`, `gymnasium_robotics` with
        /// `mujoco<3.4`, `pin`); each one it lacks is skipped and listed.
        #[arg(long, value_name = "PYTHON", default_value = "python3")]
        python: PathBuf,
        /// TD3 updates timed per variant.
        #[arg(long, default_value_t = 200)]
        updates: usize,
        /// Scripted expert episodes timed on the simulator.
        #[arg(long, default_value_t = 10)]
        episodes: usize,
    },
    /// The control loop at its wall-clock rate with the sim arm and an actor (default
    /// 256x256): tick jitter, compute time, missed deadlines; and actor inference time.
    Loop {
        #[command(flatten)]
        config: ConfigArgs,
        /// Seconds to run.
        #[arg(long, default_value_t = 60.0)]
        seconds: f64,
        /// Hidden layer widths of the actor.
        #[arg(long, value_delimiter = ',', default_value = "256,256")]
        hidden: Vec<usize>,
        /// Drive the arm over FCI through a sim-robot on a thread of this process (the loop
        /// paced by the robot's states) instead of the in-process sim arm.
        #[arg(long)]
        fci: bool,
        /// With the MCAP log writer running (the config's `log` settings, into a temporary
        /// folder removed afterwards); without it by default.
        #[arg(long)]
        log: bool,
    },
    /// Physics steps per second (free motion, peg contact) and whole-episode time of the
    /// task's scripted expert.
    Sim {
        #[command(flatten)]
        config: ConfigArgs,
        /// Physics steps timed per phase.
        #[arg(long, default_value_t = 20_000)]
        steps: usize,
        /// Expert episodes timed.
        #[arg(long, default_value_t = 20)]
        episodes: usize,
    },
}

#[derive(Subcommand)]
enum LogCommand {
    /// Channels, message counts, time span and episode statistics of a log, also of one whose
    /// writer was killed (every complete chunk is recovered). A rotated log is one log.
    Info {
        /// An MCAP file (its rotations `NAME.1.mcap`, ... are read with it) or a folder of logs.
        file: PathBuf,
    },
    /// Time series of logged fields (one line per field, episode starts marked) as a PNG.
    Plot {
        /// An MCAP file (with its rotations) or a folder of logs.
        file: PathBuf,
        /// The topic, e.g. `/robot/state` (`advice log info` lists them).
        #[arg(long)]
        topic: String,
        /// A field path, e.g. `ee_position.2` or `reward`; repeatable.
        #[arg(long = "field", required = true)]
        fields: Vec<String>,
        /// Only training episode N.
        #[arg(long, conflicts_with = "eval")]
        episode: Option<u64>,
        /// Only the evaluation episodes.
        #[arg(long)]
        eval: bool,
        /// The PNG to write.
        #[arg(long, value_name = "FILE")]
        out: PathBuf,
    },
    /// One row per message of a topic (`log_time`, then the fields flattened: `q.0` ... `q.6`), as
    /// CSV or Parquet, for pandas or polars.
    Export {
        /// An MCAP file (with its rotations) or a folder of logs.
        file: PathBuf,
        /// The topic, e.g. `/control/transition`.
        #[arg(long)]
        topic: String,
        /// Output format: csv or parquet.
        #[arg(long, default_value = "csv")]
        format: String,
        /// The file to write.
        #[arg(long, value_name = "FILE")]
        out: PathBuf,
    },
    /// Re-run a logged episode's commands on the simulated arm from its start state and print
    /// the TCP distance between the log and the replay per policy step (a simulated run: 0; a
    /// HIL or robot run: the gap to the simulator).
    Replay {
        /// An MCAP file (with its rotations) or a folder of logs (a run's `log/`).
        file: PathBuf,
        /// The episode: a training episode's index, or with `--eval` an evaluation episode's
        /// index in the first evaluation.
        #[arg(long)]
        episode: u64,
        /// An evaluation episode.
        #[arg(long)]
        eval: bool,
        /// JSON lines instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// One row per episode, training and evaluation, in the order they ran: policy version,
    /// return, success, steps, first successful step, start time, and on pick and place where
    /// the object lay at the start.
    Episodes {
        /// An MCAP file (with its rotations) or a folder of logs (a run's `log/`).
        file: PathBuf,
        /// JSON lines instead of a table.
        #[arg(long)]
        json: bool,
    },
}

#[derive(Subcommand)]
enum ConfigCommand {
    /// Print the resolved config as TOML (a file `--config` reads back).
    Show {
        #[command(flatten)]
        config: ConfigArgs,
    },
}

fn main() -> ExitCode {
    // Diagnostics from the library go to stderr through one subscriber; `RUST_LOG` selects
    // (default: warnings and errors).
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_target(false)
        .without_time()
        .init();
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn print_summary(s: &ControlSummary) {
    advice_runtime::say!("stopped: {}", s.stop_reason);
    advice_runtime::say!(
        "episodes {} (success rate {:.1}%), ticks {}, driver time {:.3} s",
        s.episodes,
        if s.episodes > 0 {
            100.0 * s.successes as f64 / s.episodes as f64
        } else {
            0.0
        },
        s.ticks,
        s.driver_time
    );
    advice_runtime::say!(
        "missed deadlines {} (worst run {}), jitter p50/p99/p99.9/max {:?} us, compute p50/p99/max {:?} us",
        s.missed_deadlines,
        s.worst_consecutive_missed,
        s.jitter_us,
        s.compute_us
    );
    advice_runtime::say!(
        "transitions published {}, log records dropped {}, policy version {} ({} accepted)",
        s.transitions_published,
        s.log_dropped,
        s.policy_version,
        s.policies_accepted
    );
    for f in &s.log_files {
        advice_runtime::say!("log: {}", f.display());
    }
    if !s.log_error.is_empty() {
        advice_runtime::say!(
            "log: {} ({} records after it not written)",
            s.log_error,
            s.log_lost
        );
    }
    advice_runtime::say!(
        "summary: {}",
        serde_json::to_string(s).expect("summary serializes")
    );
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Experiment {
            file,
            seeds,
            methods,
            quick,
            parallel,
            out,
            report,
        } => {
            let mut study = experiment::Study::load(&file)?;
            if let Some(keys) = methods {
                study.keep_methods(&keys)?;
            }
            let out = out.unwrap_or_else(|| PathBuf::from("runs/experiments").join(&study.name));
            if report {
                let seeds = seeds.unwrap_or_else(|| study.seeds.clone());
                experiment::write_results(&study, &out, &seeds)?;
            } else {
                let exe = std::env::current_exe().context("locating the advice binary")?;
                experiment::run(&study, &out, seeds, quick, parallel, &exe)?;
            }
            println!("{}", out.join("results.md").display());
            Ok(())
        }
        Command::Train {
            resume: Some(dir), ..
        } => {
            let exe = std::env::current_exe().context("locating the advice binary")?;
            train::resume(&dir, &exe)?;
            Ok(())
        }
        Command::Train {
            config,
            out,
            hil,
            actors,
            bridge,
            seed,
            resume: None,
        } => {
            let mut extra: Vec<String> = seed.map(config::seed_sets).unwrap_or_default();
            if hil {
                extra.push("train.hil=true".into());
            }
            if let Some(n) = actors {
                extra.push(format!("train.actors={n}"));
            }
            if bridge {
                extra.push("train.bridge=true".into());
            }
            let cfg = config.load(&extra)?;
            let out = out.unwrap_or_else(|| train::default_out(&cfg));
            let exe = std::env::current_exe().context("locating the advice binary")?;
            train::run(&cfg, &out, &exe)?;
            Ok(())
        }
        Command::Demo {
            config,
            expert,
            noise,
            episodes,
            seed,
            out,
        } => {
            let mut extra = Vec::new();
            if let Some(e) = expert {
                extra.push(format!(
                    "expert.kind=\"{}\"",
                    format!("{e:?}").to_lowercase()
                ));
            }
            if let Some(n) = noise {
                extra.push(format!("expert.noise={n}"));
            }
            let cfg = config.load(&extra)?;
            let task = Task::new(cfg.task.clone());
            println!(
                "recording {episodes} {:?} demonstrations of {} (seed {seed})",
                cfg.expert.kind,
                task.name()
            );
            let report = demo::record(&cfg.demo_setup(), episodes, seed, out.as_deref(), |e| {
                eprint!(
                    "\repisode {:>4}  return {:>7.1}  {}",
                    e.episode + 1,
                    e.ret,
                    if e.success { "success" } else { "fail   " }
                );
            })
            .context("recording demonstrations")?;
            eprintln!();
            println!(
                "success rate {:.1}% ({}/{}), mean return {:.2}, mean steps to success {}",
                100.0 * report.success_rate(),
                report.episodes.iter().filter(|e| e.success).count(),
                report.episodes.len(),
                report.mean_return(),
                report
                    .mean_steps_to_success()
                    .map_or("-".to_string(), |s| format!("{s:.1}")),
            );
            if let Some(out) = out {
                println!("wrote {}", out.display());
            }
            Ok(())
        }
        Command::Bench {
            what:
                BenchCommand::Learn {
                    hidden,
                    batch,
                    obs,
                    act,
                    updates,
                    torch,
                    jax,
                },
        } => {
            let rates = bench::run_learn(&hidden, batch, obs, act, updates);
            println!(
                "advice / burn: {:.2}x without shaping, {:.2}x with shaping",
                rates.advice[0] / rates.burn[0],
                rates.advice[1] / rates.burn[1]
            );
            for (reference, python) in [(bench::TORCH, torch), (bench::JAX, jax)] {
                let Some(python) = python else { continue };
                let theirs = bench::run_learn_reference(
                    &reference, &python, &hidden, batch, obs, act, updates,
                )?;
                println!(
                    "advice / {}: {:.2}x without shaping, {:.2}x with shaping{}",
                    reference.name,
                    rates.advice[0] / theirs[0],
                    rates.advice[1] / theirs[1],
                    if theirs[2].is_finite() {
                        format!(", {:.2}x flow-shaped", rates.flow / theirs[2])
                    } else {
                        String::new()
                    }
                );
            }
            Ok(())
        }
        Command::Bench {
            what:
                BenchCommand::Compare {
                    python,
                    updates,
                    episodes,
                },
        } => bench::run_compare(&python, updates, episodes),
        Command::Bench {
            what:
                BenchCommand::Sim {
                    config,
                    steps,
                    episodes,
                },
        } => {
            let cfg = config.load(&[])?;
            let b = bench::run(&cfg, steps, episodes);
            let (f50, f99) = bench::median_p99(&b.free_us);
            let (c50, c99) = bench::median_p99(&b.contact_us);
            let (e50, e99) = bench::median_p99(&b.episode_s);
            println!(
                "sim dt {} s, {} solver iterations",
                cfg.sim.dt, cfg.sim.solver_iterations
            );
            println!(
                "free motion : {f50:7.1} us/step median, {f99:7.1} p99  -> {:8.0} steps/s",
                1e6 / f50
            );
            println!(
                "peg contact : {c50:7.1} us/step median, {c99:7.1} p99  -> {:8.0} steps/s",
                1e6 / c50
            );
            let sim_seconds = cfg.task.episode_steps as f64 * cfg.policy_dt();
            println!(
                "episode ({}, {:.1} s simulated): {e50:.3} s median, {e99:.3} s p99 -> {:.0}x real time",
                Task::new(cfg.task.clone()).name(),
                sim_seconds,
                sim_seconds / e50
            );
            Ok(())
        }
        Command::Control {
            config,
            seed,
            resume,
        } => {
            let extra: Vec<String> = seed
                .map(|s| format!("control.seed={s}"))
                .into_iter()
                .collect();
            let cfg = config.load(&extra)?;
            advice_runtime::rt::install_signal_handlers();
            let mut setup = cfg.control_setup();
            if resume {
                let dir = std::path::Path::new(&cfg.control.log_dir);
                let (point, _) =
                    advice_runtime::log::read_resume(dir, false).with_context(|| {
                        format!("reading where the run stands in {}", dir.display())
                    })?;
                eprintln!(
                    "advice control: resuming after {} training episodes and {} evaluations ({} earlier processes)",
                    point.trained,
                    point.evaluations.len(),
                    point.segments
                );
                setup.resume = Some(point);
            }
            let summary = control::run(&setup).context("advice control")?;
            print_summary(&summary);
            Ok(())
        }
        Command::Potential {
            config,
            kind,
            demos,
            out,
            seed,
        } => {
            let extra: Vec<String> = seed
                .map(|s| {
                    vec![
                        format!("potential.gan.seed={s}"),
                        format!("potential.flow.seed={s}"),
                    ]
                })
                .unwrap_or_default();
            let cfg = config.load(&extra)?;
            potential::run(&cfg.potential_setup(), &kind, &demos, &out)
        }
        Command::Values {
            run,
            episodes,
            seed,
            noise,
            out,
            sets,
        } => {
            let file = run.join("config.toml");
            let cfg = config::load(None, Some(&file), &sets)
                .with_context(|| format!("the run's config: {}", file.display()))?;
            let lines = values::run(&cfg, &run, episodes, seed, noise, out.as_deref())?;
            for l in &lines {
                println!("{}", serde_json::to_string(l)?);
            }
            if let Some(out) = out {
                eprintln!("wrote {}", out.display());
            }
            Ok(())
        }
        Command::Rollout {
            config,
            potential,
            episodes,
            seed,
        } => {
            let cfg = config.load(&[])?;
            let task = Task::new(cfg.task.clone());
            let phi = potential::LoadedPotential::load(&potential, task.obs_dim(), task.act_dim())?;
            let r = potential::greedy_rollout(&cfg.potential_setup(), &phi, episodes, seed)?;
            for (k, obs) in r.observations.iter().enumerate() {
                let path: Vec<String> = obs
                    .iter()
                    .step_by(5)
                    .chain(obs.last())
                    .map(|o| {
                        format!(
                            "({})",
                            o.iter()
                                .take(3)
                                .map(|x| format!("{x:+.3}"))
                                .collect::<Vec<_>>()
                                .join(" ")
                        )
                    })
                    .collect();
                eprintln!("episode {k}: {}", path.join(" "));
            }
            println!(
                "{}",
                serde_json::json!({"policy": "argmax Phi", "episodes": episodes, "success_rate": r.success_rate, "return_mean": r.return_mean})
            );
            Ok(())
        }
        Command::Learn {
            config,
            from_logs,
            resume,
            replay,
        } => {
            let cfg = config.load(&[])?;
            advice_runtime::rt::install_signal_handlers();
            let start = match from_logs.as_deref() {
                None if resume => learn::Start::Restart {
                    logs: std::path::Path::new(&cfg.control.log_dir),
                    checkpoint: true,
                },
                None => learn::Start::Fresh,
                Some(logs) if replay => learn::Start::Replay { logs },
                Some(logs) => learn::Start::Restart {
                    logs,
                    checkpoint: resume,
                },
            };
            learn::run(&cfg.learn_setup(), start)
        }
        Command::Bridge { side, config } => {
            let cfg = config.load(&[])?;
            advice_runtime::rt::install_signal_handlers();
            let side = match side {
                BridgeSide::Robot => bridge::Side::Robot,
                BridgeSide::Learner => bridge::Side::Learner,
            };
            let summary = bridge::run(&cfg.bridge_setup(side))?;
            advice_runtime::say!(
                "bridge summary: {}",
                serde_json::to_string(&summary).expect("serializes")
            );
            Ok(())
        }
        Command::Probe {
            run,
            seconds,
            publish,
            publish_every,
            stall_after,
        } => probe::run(&run, seconds, &publish, publish_every, stall_after),
        Command::Log {
            what: LogCommand::Info { file },
        } => {
            let files = advice_runtime::log::log_files(&file)?;
            let infos = files
                .iter()
                .map(|f| advice_runtime::log::check_log(f))
                .collect::<Result<Vec<_>, _>>()?;
            if let [first, .., last] = files.as_slice() {
                println!(
                    "{} files, {} .. {}",
                    files.len(),
                    first.display(),
                    last.display()
                );
            }
            let info = advice_runtime::log::merge_info(infos);
            advice_runtime::log::print_info(&file, &info);
            let bytes: u64 = files
                .iter()
                .filter_map(|f| std::fs::metadata(f).ok())
                .map(|m| m.len())
                .sum();
            let states = info.counts.get("/robot/state").copied().unwrap_or(0);
            println!(
                "  size: {:.1} MB{}",
                bytes as f64 / 1e6,
                if states > 0 {
                    format!(
                        ", {:.0} bytes per /robot/state message (the whole file over them)",
                        bytes as f64 / states as f64
                    )
                } else {
                    String::new()
                }
            );
            Ok(())
        }
        Command::Log {
            what:
                LogCommand::Plot {
                    file,
                    topic,
                    fields,
                    episode,
                    eval,
                    out,
                },
        } => {
            use advice_runtime::cli::review::{Window, plot};
            let files = advice_runtime::log::log_files(&file)?;
            let window = match (episode, eval) {
                (Some(n), _) => Window::Episode(n),
                (None, true) => Window::Eval,
                (None, false) => Window::All,
            };
            let points = plot(&files, &topic, &fields, window, &out)?;
            println!("wrote {} ({points} points)", out.display());
            Ok(())
        }
        Command::Log {
            what:
                LogCommand::Replay {
                    file,
                    episode,
                    eval,
                    json,
                },
        } => {
            let files = advice_runtime::log::log_files(&file)?;
            let steps = advice_runtime::cli::review::replay(&files, episode, eval)?;
            let worst = steps.iter().map(|s| s.max_distance).fold(0.0, f64::max);
            if json {
                for s in &steps {
                    println!("{}", serde_json::to_string(s)?);
                }
            } else {
                println!("{:>5} {:>14} {:>14}", "step", "distance (m)", "max in step");
                for s in &steps {
                    println!(
                        "{:>5} {:>14.3e} {:>14.3e}",
                        s.step, s.distance, s.max_distance
                    );
                }
            }
            eprintln!(
                "replayed {} steps of {} episode {episode}: largest TCP distance {worst:.3e} m",
                steps.len(),
                if eval { "evaluation" } else { "training" }
            );
            Ok(())
        }
        Command::Log {
            what:
                LogCommand::Export {
                    file,
                    topic,
                    format,
                    out,
                },
        } => {
            let format: advice_runtime::cli::review::Format = format.parse()?;
            let files = advice_runtime::log::log_files(&file)?;
            let rows = advice_runtime::cli::review::export(&files, &topic, format, &out)?;
            println!("wrote {} ({rows} rows)", out.display());
            Ok(())
        }
        Command::Log {
            what: LogCommand::Episodes { file, json },
        } => {
            let files = advice_runtime::log::log_files(&file)?;
            let rows = advice_runtime::log::episodes(&files)?;
            if json {
                for r in &rows {
                    println!("{}", serde_json::to_string(r)?);
                }
            } else {
                advice_runtime::log::print_episodes(&rows);
            }
            Ok(())
        }
        Command::Bench {
            what:
                BenchCommand::Loop {
                    config,
                    seconds,
                    hidden,
                    fci,
                    log,
                },
        } => {
            let cfg = config.load(&[])?;
            advice_runtime::rt::install_signal_handlers();
            bench::run_loop(&cfg, seconds, &hidden, fci, log)
        }
        Command::SimRobot {
            config,
            fci_version,
            address,
            seconds,
            live,
        } => {
            let mut extra = Vec::new();
            if let Some(v) = fci_version {
                extra.push(format!("sim_robot.version={v}"));
            }
            if let Some(a) = address {
                extra.push(format!("sim_robot.address=\"{a}\""));
            }
            let cfg = config.load(&extra)?;
            advice_runtime::rt::install_signal_handlers();
            sim_robot(&cfg, seconds, live)
        }
        Command::Soak {
            config,
            minutes,
            every,
            out,
            report,
        } => {
            if let Some(dir) = report {
                print!("{}", advice_runtime::cli::soak::report(&dir)?);
                return Ok(());
            }
            let cfg = config.load(&[])?;
            let out = out.unwrap_or_else(advice_runtime::cli::soak::default_out);
            let exe = std::env::current_exe().context("locating the advice binary")?;
            advice_runtime::cli::soak::run(&cfg, minutes, every, &out, &exe)?;
            Ok(())
        }
        Command::Config {
            what: ConfigCommand::Show { config },
        } => {
            print!("{}", config.load(&[])?.to_toml());
            Ok(())
        }
    }
}

/// `advice sim-robot`: serves until Ctrl-C (or `seconds`), then prints what it served.
fn sim_robot(cfg: &Config, seconds: f64, live: Option<String>) -> Result<()> {
    use std::sync::atomic::{AtomicBool, Ordering};
    let task = Task::new(cfg.task.clone());
    let arm = advice_drivers::SimArm::from_config(cfg.sim.clone(), task.scene())?;
    let urdf = if cfg.sim.urdf.is_empty() {
        advice_urdf::PANDA_URDF.to_string()
    } else {
        std::fs::read_to_string(&cfg.sim.urdf)
            .with_context(|| format!("reading {}", cfg.sim.urdf))?
    };
    let mut robot = advice_drivers::SimRobot::new(arm, cfg.sim_robot.clone(), urdf.clone())?;
    let writer = match live {
        Some(address) => {
            use advice_runtime::log;
            let mut config = cfg.log.clone();
            config.live = address;
            let dir = std::path::Path::new(&cfg.control.log_dir).join("sim-robot");
            std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
            let chain = advice_urdf::RobotModel::from_str(&urdf, "the served URDF")?
                .chain(advice_urdf::PANDA_BASE, advice_urdf::PANDA_TCP)?;
            let header = log::FileHeader::for_task(&task, "sim-robot", cfg.to_toml(), urdf, &chain);
            let (tx, w) =
                log::LogWriter::start(&dir.join("sim-robot.mcap"), &config, header, chain)?;
            robot.observe(move |cycle, state| {
                tx.send(log::LogRecord::State {
                    tick: cycle,
                    state: *state,
                })
            });
            Some(w)
        }
        None => None,
    };
    let stop = std::sync::Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    std::thread::spawn(move || {
        let start = std::time::Instant::now();
        while !advice_runtime::rt::terminate_requested()
            && (seconds <= 0.0 || start.elapsed().as_secs_f64() < seconds)
        {
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
        flag.store(true, Ordering::Relaxed);
    });
    // The robot it stands in for is a real-time controller: its loop (this thread) takes the
    // run's `[realtime]` settings, as the control loop does, so that a loaded host does not
    // starve it into a communication reflex the real robot would not have.
    for warning in advice_runtime::rt::apply_realtime(&cfg.realtime) {
        eprintln!("sim-robot: {warning}");
    }
    let version = cfg.sim_robot.version;
    let summary = robot.serve(&stop, |addr, gripper| {
        println!(
            "sim-robot: {} (FCI {version}) on {addr}{}, task {}",
            if version == 5 { "Panda" } else { "FR3" },
            gripper.map_or(String::new(), |g| format!(", gripper on {g}")),
            task.name()
        );
    })?;
    println!(
        "sim-robot: served {} states ({} withheld by the state_loss fault), {} commands received ({} dropped by the command faults), {} clients; its own stalls: {} ({} cycles skipped); reflexes: [{}]; settings taken: [{}]; refused: {}",
        summary.states,
        summary.states_withheld,
        summary.commands,
        summary.commands_dropped,
        summary.clients,
        summary.stalls,
        summary.cycles_skipped,
        summary.reflexes.join(", "),
        summary.settings.join(", "),
        summary.refused.len()
    );
    for r in &summary.refused {
        println!("sim-robot: refused: {r}");
    }
    // The observer holds the log's sender: the writer finishes once the robot is gone.
    drop(robot);
    if let Some(w) = writer {
        let written = w.finish();
        for f in &written.files {
            println!("sim-robot: log: {}", f.display());
        }
        if let Some(failure) = written.failure {
            println!("sim-robot: log: {failure}");
        }
    }
    Ok(())
}
