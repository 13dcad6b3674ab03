//! The `advice` command line.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::{Args, Parser, Subcommand};

use advice_runtime::config::{self, ExpertKind};
use advice_runtime::{bench, demo};

/// Real-time robot learning with demonstrations as advice: TD3 on rewards shaped by a
/// generative model of imperfect demonstrations, on a simulated or real Franka arm.
#[derive(Parser)]
#[command(name = "advice", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// Options every command takes.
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
    fn load(&self, extra: &[String]) -> Result<config::Config> {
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

#[derive(Subcommand)]
enum BenchCommand {
    /// Physics steps per second (free motion, peg contact) and whole-episode time.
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
enum ConfigCommand {
    /// Print the resolved config as TOML (a file `--config` reads back).
    Show {
        #[command(flatten)]
        config: ConfigArgs,
    },
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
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
            let task = advice_runtime::task::Task::new(cfg.task.clone());
            println!(
                "recording {episodes} {:?} demonstrations of {} (seed {seed})",
                cfg.expert.kind,
                task.name()
            );
            let report = demo::record(&cfg, episodes, seed, out.as_deref(), |e| {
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
                advice_runtime::task::Task::new(cfg.task.clone()).name(),
                sim_seconds,
                sim_seconds / e50
            );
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
