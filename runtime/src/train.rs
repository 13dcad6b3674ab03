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
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};

use crate::config::{ClockKind, Config};
use crate::control::EvalResult;
use crate::task::Task;

/// Which learning method a run trains with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// TD3 shaped by the WGAN-GP potential (the paper's method).
    Gan,
    /// TD3 shaped by the normalizing-flow potential (the paper's method).
    Flow,
    /// TD3 alone on the sparse reward.
    Td3,
    /// Behaviour cloning of the demonstrations.
    Bc,
    /// lambda-TD3+BC (`learn.td3.bc_lambda`, `learn.td3.q_filter`).
    Td3Bc,
    /// GAIL: TD3 on a discriminator's reward (`[learn.gail]`).
    Gail,
}

impl Method {
    fn name(self) -> &'static str {
        match self {
            Self::Gan => "gan",
            Self::Flow => "flow",
            Self::Td3 => "td3",
            Self::Bc => "bc",
            Self::Td3Bc => "td3_bc",
            Self::Gail => "gail",
        }
    }

    fn needs_demos(self) -> bool {
        self != Self::Td3
    }

    fn potential(self) -> Option<&'static str> {
        match self {
            Self::Gan => Some("gan"),
            Self::Flow => Some("flow"),
            _ => None,
        }
    }
}

/// The `[train]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// gan | flow | td3 | bc | td3_bc | gail.
    pub method: Method,
    /// Training episodes.
    pub episodes: u64,
    /// A demonstration MCAP to use; empty: record `demo_episodes` with `[expert]`.
    pub demos: String,
    /// Demonstrations to record.
    pub demo_episodes: usize,
    /// A trained potential folder to use; empty: train one (`[potential]`) if the method needs it.
    pub potential: String,
    /// How many times a learner that died is restarted before the run gives up.
    pub learner_restarts: u32,
}

/// What a run came to: `summary.json`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Summary {
    /// Task name.
    pub task: String,
    /// Method.
    pub method: String,
    /// `control.seed` (initial states and exploration; the learner's seed is `learn.td3.seed`).
    pub seed: u64,
    /// Training episodes run.
    pub episodes: u64,
    /// Training environment (policy) steps.
    pub env_steps: u64,
    /// TD3 updates.
    pub updates: u64,
    /// Successful training episodes (with exploration noise).
    pub train_successes: u64,
    /// The last evaluation's success rate.
    pub success_rate: f64,
    /// The last evaluation's mean return.
    pub return_mean: f64,
    /// Training episodes at the first evaluation with success rate >= 0.9 (null: never).
    pub episodes_to_90: Option<u64>,
    /// Training episodes at the best evaluation (highest success rate, then highest return;
    /// the first of equals): the actor in `actor_best.advw` (null: no evaluation).
    #[serde(default)]
    pub best_eval_episodes: Option<u64>,
    /// The evaluation curve.
    pub eval: EvalCurve,
    /// Learners restarted after dying.
    pub learner_restarts: u32,
    /// Why the control process stopped.
    pub stop_reason: String,
    /// Whether the run went through all its episodes and the last evaluation (false after a
    /// Ctrl-C or a lost learner: the summary of what ran; `advice experiment` reruns it).
    #[serde(default)]
    pub complete: bool,
    /// Wall time of the whole run, s (the only field that differs between identical runs).
    pub wall_seconds: f64,
}

impl Summary {
    /// Whether the run went through all its episodes and the last evaluation: `complete`, or,
    /// in a summary written before that field existed, the control process's stop reason and
    /// an evaluation at the last episode.
    pub fn finished(&self) -> bool {
        self.complete
            || (self.stop_reason == "episode count reached"
                && self.eval.episodes.last() == Some(&self.episodes))
    }
}

/// Evaluations as arrays.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct EvalCurve {
    /// Training episodes before each evaluation.
    pub episodes: Vec<u64>,
    /// Training environment steps before each evaluation.
    pub env_steps: Vec<u64>,
    /// Success rate.
    pub success_rate: Vec<f64>,
    /// Mean return.
    pub return_mean: Vec<f64>,
    /// Standard deviation of the return.
    pub return_std: Vec<f64>,
}

impl EvalCurve {
    fn from_results(results: &[EvalResult]) -> Self {
        Self {
            episodes: results.iter().map(|r| r.train_episodes).collect(),
            env_steps: results.iter().map(|r| r.env_steps).collect(),
            success_rate: results.iter().map(|r| r.success_rate).collect(),
            return_mean: results.iter().map(|r| r.return_mean).collect(),
            return_std: results.iter().map(|r| r.return_std).collect(),
        }
    }
}

/// Live figures for the progress line.
#[derive(Default)]
struct Progress {
    episodes: AtomicU64,
    successes: AtomicU64,
    updates: AtomicU64,
    /// updates/s times 1000.
    rate_milli: AtomicU64,
    last_eval: Mutex<Option<(u64, f64)>>,
}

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

/// The config both child processes run, with every path inside `out`.
fn snapshot(config: &Config, out: &Path, demos: Option<&Path>, potential: Option<&Path>) -> Config {
    let mut c = config.clone();
    let t = &config.train;
    c.control.run = format!(
        "train-{}-{}",
        std::process::id(),
        out.file_name()
            .and_then(|n| n.to_str())
            .unwrap_or("run")
            .chars()
            .filter(|ch| ch.is_ascii_alphanumeric() || *ch == '-' || *ch == '_')
            .take(40)
            .collect::<String>()
    );
    c.control.episodes = t.episodes;
    c.control.log_dir = quoted(&out.join("log"));
    c.control.eval_file = quoted(&out.join("eval.jsonl"));
    c.control.eval_best_file = quoted(&out.join("actor_best.advw"));
    if c.control.eval_every == 0 {
        c.control.eval_every = (t.episodes / 10).max(1);
    }
    if c.control.clock == ClockKind::Sim && c.control.lockstep_episodes == 0 {
        c.control.lockstep_episodes = 1;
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
        "peg_insertion" if config.task.reward == crate::config::RewardKind::Real => {
            "peg_insertion_real"
        }
        n => n,
    };
    let text = format!(
        "# The resolved config of this run: `advice control --config {0}` and\n# `advice learn --config {0}` run exactly this.\npreset = \"{preset}\"\n\n{1}",
        path.display(),
        config.to_toml()
    );
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

fn spawn(exe: &Path, args: &[&str], stdout: Stdio) -> Result<Child> {
    Command::new(exe)
        .args(args)
        .stdout(stdout)
        .stderr(Stdio::inherit())
        .spawn()
        .with_context(|| format!("starting {} {}", exe.display(), args.join(" ")))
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
    let mut out =
        std::fs::File::create(file).with_context(|| format!("creating {}", file.display()))?;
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

fn show_progress(progress: &Progress, total: u64, started: Instant) {
    let done = progress.episodes.load(Ordering::Relaxed);
    let width = 30usize;
    let filled = ((done as f64 / total.max(1) as f64) * width as f64) as usize;
    let eval = progress
        .last_eval
        .lock()
        .ok()
        .and_then(|e| *e)
        .map_or("-".to_string(), |(ep, s)| {
            format!("{:.0}% @{ep}", 100.0 * s)
        });
    let succ = progress.successes.load(Ordering::Relaxed);
    eprint!(
        "\r[{}{}] {done}/{total} episodes  train success {:.0}%  eval {eval}  updates {} ({:.0}/s)  {:.0} s   ",
        "=".repeat(filled.min(width)),
        " ".repeat(width - filled.min(width)),
        100.0 * succ as f64 / done.max(1) as f64,
        progress.updates.load(Ordering::Relaxed),
        progress.rate_milli.load(Ordering::Relaxed) as f64 / 1000.0,
        started.elapsed().as_secs_f64(),
    );
}

fn interrupt(child: &Child) {
    // SAFETY: kill(2) on our own child's pid, no memory involved.
    unsafe {
        libc::kill(child.id() as libc::pid_t, libc::SIGINT);
    }
}

fn wait_timeout(child: &mut Child, timeout: Duration) -> Result<Option<ExitStatus>> {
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

/// Reads `eval.jsonl`.
pub fn read_evals(path: &Path) -> Result<Vec<EvalResult>> {
    if !path.exists() {
        return Ok(Vec::new());
    }
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            serde_json::from_str(l)
                .with_context(|| format!("{}:{}: not an evaluation", path.display(), i + 1))
        })
        .collect()
}

/// Draws `curve.png`: evaluation success rate and return against training episodes (and, in
/// the panel titles' axis labels, environment steps per episode).
pub fn draw_curve(summary: &Summary, steps_per_episode: u64, path: &Path) -> Result<()> {
    use crate::plot::{Panel, Series};
    let x: Vec<f64> = summary.eval.episodes.iter().map(|&e| e as f64).collect();
    let label = format!("training episodes (x {steps_per_episode} env steps)");
    let name = format!("{} seed {}", summary.method, summary.seed);
    crate::plot::save_png(
        path,
        &[
            Panel {
                title: format!("{}: eval success", summary.task),
                x_label: label.clone(),
                y_label: "success rate".into(),
                series: vec![Series {
                    label: name.clone(),
                    x: x.clone(),
                    y: summary.eval.success_rate.clone(),
                    spread: None,
                }],
                y_range: Some((-0.02, 1.02)),
            },
            Panel {
                title: format!("{}: eval return", summary.task),
                x_label: label,
                y_label: "return (mean, +-1 std over episodes)".into(),
                series: vec![Series {
                    label: name,
                    x,
                    y: summary.eval.return_mean.clone(),
                    spread: Some(summary.eval.return_std.clone()),
                }],
                y_range: None,
            },
        ],
    )
}

/// Runs one training run into `out`. `exe` is the `advice` binary for the child processes.
pub fn run(config: &Config, out: &Path, exe: &Path) -> Result<Summary> {
    let started = Instant::now();
    let t = config.train.clone();
    if t.episodes == 0 {
        bail!("`train.episodes` must be at least 1");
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
        crate::demo::read(&p).with_context(|| format!("train.demos = {}", t.demos))?;
        Some(p)
    } else {
        let p = out.join("demos.mcap");
        let report = crate::demo::record(
            config,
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
            crate::potential::run(config, kind, demo_file, &dir)?;
            Some(dir)
        }
    };

    let snap = snapshot(config, &out, demos.as_deref(), potential.as_deref());
    let config_path = out.join("config.toml");
    write_config(&snap, &config_path)?;
    let cfg_arg = config_path.display().to_string();
    let log_dir = out.join("log");

    crate::control::install_signal_handlers();
    let progress = Arc::new(Progress::default());
    let mut learner = spawn(exe, &["learn", "--config", &cfg_arg], Stdio::piped())?;
    let mut followers = vec![follow_learner(
        &mut learner,
        &out.join("learn.jsonl"),
        progress.clone(),
    )?];
    std::thread::sleep(Duration::from_millis(300));
    let mut control = spawn(exe, &["control", "--config", &cfg_arg], Stdio::piped())?;
    let control_out = follow_control(&mut control, &out.join("control.txt"), progress.clone())?;

    let mut restarts = 0u32;
    let mut interrupted = false;
    let mut learner_done = false;
    let control_status = loop {
        std::thread::sleep(Duration::from_millis(200));
        show_progress(&progress, t.episodes, started);
        if crate::control::terminate_requested() && !interrupted {
            interrupted = true;
            interrupt(&control);
            interrupt(&learner);
        }
        if let Some(s) = control.try_wait()? {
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
                eprintln!(
                    "\nadvice train: the learner stopped ({status}) and has been restarted {restarts} times: stopping"
                );
                interrupt(&control);
                learner_done = true;
                continue;
            }
            restarts += 1;
            eprintln!(
                "\nadvice train: the learner stopped ({status}); restarting it ({restarts}/{}) from its checkpoint and the control log",
                t.learner_restarts
            );
            // Let the control log's writer flush what the learner missed.
            std::thread::sleep(Duration::from_secs_f64(config.log.flush_seconds + 0.5));
            let mut args = vec!["learn", "--config", &cfg_arg];
            let logs = log_dir.display().to_string();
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
    show_progress(&progress, t.episodes, started);
    eprintln!();
    if !learner_done && wait_timeout(&mut learner, Duration::from_secs(30))?.is_none() {
        interrupt(&learner);
        if wait_timeout(&mut learner, Duration::from_secs(10))?.is_none() {
            let _ = learner.kill();
        }
    }
    let _ = learner.wait();
    // Every line the learners printed is in learn.jsonl and in `progress` from here on.
    for f in followers {
        let _ = f.join();
    }
    let control_summary = control_out.join().ok().flatten().unwrap_or_default();
    if !control_status.success() && control_summary.is_null() {
        bail!(
            "the control process failed ({control_status}); see {}",
            out.join("control.txt").display()
        );
    }

    let evals = read_evals(&out.join("eval.jsonl"))?;
    let last = evals.last().cloned().unwrap_or_default();
    let episodes = control_summary["episodes"].as_u64().unwrap_or(0);
    let updates = progress.updates.load(Ordering::Relaxed);
    let summary = Summary {
        task: task.name().to_string(),
        method: t.method.name().to_string(),
        seed: config.control.seed,
        episodes,
        env_steps: episodes * config.task.episode_steps as u64,
        updates,
        train_successes: control_summary["successes"].as_u64().unwrap_or(0),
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
        complete: !interrupted
            && episodes >= t.episodes
            && evals.last().is_some_and(|e| e.train_episodes >= t.episodes),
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
        config.task.episode_steps as u64,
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
