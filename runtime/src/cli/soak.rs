//! `advice soak`: `advice control` at its wall-clock rate with `advice learn` for many minutes,
//! watched from outside: the resident memory, open files and threads of both processes, the
//! shared-memory segments, the log's size, and the loop's tick statistics minute by minute
//! (from the control log's `/control/timing` windows). Each sample is appended to
//! `soak.jsonl` as it is taken; at the end `soak.md` holds the table and `soak.json` the verdict.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use serde::Serialize;

use crate::cli::config::Config;
use crate::cli::train::{interrupt, spawn, wait_timeout};
use crate::control::ClockKind;

/// One look at both processes and the machine's shared memory.
#[derive(Debug, Clone, Default, Serialize, serde::Deserialize)]
#[serde(default)]
pub struct Sample {
    /// Seconds since the control process started.
    pub seconds: f64,
    /// Resident memory of the control process (KiB).
    pub control_rss_kib: u64,
    /// Resident memory of the learner (KiB).
    pub learn_rss_kib: u64,
    /// Open file descriptors of the control process.
    pub control_fds: u64,
    /// Open file descriptors of the learner.
    pub learn_fds: u64,
    /// Threads of the control process.
    pub control_threads: u64,
    /// Threads of the learner.
    pub learn_threads: u64,
    /// Shared-memory segments (files under `/dev/shm`, where iceoryx2 keeps them) mapped by
    /// the control process.
    pub control_shm: u64,
    /// The same for the learner.
    pub learn_shm: u64,
    /// Entries in `/dev/shm` (the whole machine's).
    pub shm_entries: u64,
    /// Bytes in `/dev/shm`.
    pub shm_bytes: u64,
    /// Bytes of the control log so far.
    pub log_bytes: u64,
    /// CPU time the hypervisor gave to other guests while this machine's CPUs wanted to run
    /// (`steal` in `/proc/stat`, all CPUs, ms since boot): the time a virtual machine's loop
    /// can lose whatever its own scheduling.
    pub steal_ms: u64,
    /// CPU time of the learner so far (user + system, ms).
    pub learn_cpu_ms: u64,
}

/// One minute of the loop, from a `/control/timing` record's window.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Minute {
    /// Minute of the run (1 = the first).
    pub minute: u64,
    /// Ticks in the minute.
    pub ticks: u64,
    /// Missed deadlines in the minute.
    pub missed: u64,
    /// Tick-start jitter p99 (us).
    pub jitter_p99_us: f64,
    /// Tick-start jitter p99.9 (us).
    pub jitter_p999_us: f64,
    /// Largest tick-start jitter (us).
    pub jitter_max_us: f64,
    /// Compute time p99 (us).
    pub compute_p99_us: f64,
    /// Log records dropped since the start.
    pub log_dropped: u64,
    /// Steal time in the minute, all CPUs (ms; see [`Sample::steal_ms`]).
    pub steal_ms: u64,
    /// CPU time the learner used in the minute (ms).
    pub learn_cpu_ms: u64,
    /// The sample taken closest to the minute's end.
    pub sample: Sample,
}

/// The minutes whose steal time fell in one band.
#[derive(Debug, Clone, Default, Serialize)]
pub struct StealBand {
    /// Lower and upper bound of the band, in % of the CPUs' time in the minute.
    pub steal_percent: (f64, f64),
    /// Minutes in the band.
    pub minutes: u64,
    /// Jitter p99 of those minutes: smallest, median, largest (us).
    pub jitter_p99_us: (f64, f64, f64),
    /// Missed deadlines in those minutes.
    pub missed: u64,
}

/// Bounds of the steal bands, % of the CPUs' time.
const STEAL_BANDS: [f64; 7] = [0.0, 0.25, 0.5, 1.0, 2.5, 5.0, 100.0];

/// What the soak found.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Verdict {
    /// Minutes run.
    pub minutes: u64,
    /// RSS growth of the control process from the end of minute 1 to the end (%).
    pub control_rss_growth_percent: f64,
    /// RSS growth of the learner from the end of minute 1 to the end (%).
    pub learn_rss_growth_percent: f64,
    /// `/dev/shm` entries before the processes started, at the end of minute 1, at the last
    /// sample, and after both ended.
    pub shm_entries: [u64; 4],
    /// Change of the shared-memory segments the two processes map, from minute 1 to the end.
    pub shm_segments_change: i64,
    /// Change of the control process's open files from minute 1 to the end.
    pub control_fds_change: i64,
    /// Change of the learner's open files from minute 1 to the end.
    pub learn_fds_change: i64,
    /// Log records dropped in the whole run.
    pub log_dropped: u64,
    /// Missed deadlines in the whole run.
    pub missed: u64,
    /// Jitter p99 per minute: smallest and largest (us).
    pub jitter_p99_range_us: (f64, f64),
    /// Steal time over the run, all CPUs (ms): time the hypervisor ran other guests while this
    /// machine's CPUs had work.
    pub steal_ms: u64,
    /// The minutes grouped by their steal time, with the loop's jitter p99 in each group: the
    /// loop's own behaviour (the quietest band) apart from the host's.
    pub by_steal: Vec<StealBand>,
    /// Pearson correlation between a minute's steal and its jitter p99.
    pub steal_jitter_correlation: f64,
    /// The control process's summary line.
    pub control_summary: serde_json::Value,
}

fn proc_status(pid: u32) -> (u64, u64) {
    let text = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap_or_default();
    let field = |name: &str| {
        text.lines()
            .find_map(|l| l.strip_prefix(name))
            .and_then(|v| v.split_whitespace().next()?.parse().ok())
            .unwrap_or(0)
    };
    (field("VmRSS:"), field("Threads:"))
}

/// Steal time of all CPUs since boot (ms), from the first line of `/proc/stat`.
fn steal_ms() -> u64 {
    let text = std::fs::read_to_string("/proc/stat").unwrap_or_default();
    let jiffies: u64 = text
        .lines()
        .next()
        .and_then(|l| l.split_whitespace().nth(8)?.parse().ok())
        .unwrap_or(0);
    jiffies * 1000 / clock_ticks()
}

fn clock_ticks() -> u64 {
    // SAFETY: sysconf has no preconditions.
    (unsafe { libc::sysconf(libc::_SC_CLK_TCK) }).max(1) as u64
}

/// User + system CPU time of process `pid` (ms), from `/proc/PID/stat`.
fn cpu_ms(pid: u32) -> u64 {
    let text = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    // The fields after the command name (which may hold spaces) start after its last ')'.
    let rest = text.rsplit_once(')').map_or("", |(_, r)| r);
    let f: Vec<u64> = rest
        .split_whitespace()
        .skip(11)
        .take(2)
        .filter_map(|v| v.parse().ok())
        .collect();
    f.iter().sum::<u64>() * 1000 / clock_ticks()
}

fn count_dir(dir: &Path) -> (u64, u64) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return (0, 0);
    };
    entries
        .filter_map(|e| e.ok()?.metadata().ok())
        .fold((0, 0), |(n, b), m| (n + 1, b + m.len()))
}

/// Distinct files under `/dev/shm` that process `pid` maps.
fn shm_segments(pid: u32) -> u64 {
    let maps = std::fs::read_to_string(format!("/proc/{pid}/maps")).unwrap_or_default();
    let files: std::collections::BTreeSet<&str> = maps
        .lines()
        .filter_map(|l| l.split_whitespace().nth(5))
        .filter(|p| p.starts_with("/dev/shm/"))
        .collect();
    files.len() as u64
}

fn sample(seconds: f64, control: &Child, learn: &Child, log_dir: &Path) -> Sample {
    let (control_rss_kib, control_threads) = proc_status(control.id());
    let (learn_rss_kib, learn_threads) = proc_status(learn.id());
    let fds = |pid: u32| count_dir(Path::new(&format!("/proc/{pid}/fd"))).0;
    let (shm_entries, shm_bytes) = count_dir(Path::new("/dev/shm"));
    Sample {
        seconds,
        control_rss_kib,
        learn_rss_kib,
        control_fds: fds(control.id()),
        learn_fds: fds(learn.id()),
        control_threads,
        learn_threads,
        control_shm: shm_segments(control.id()),
        learn_shm: shm_segments(learn.id()),
        shm_entries,
        shm_bytes,
        log_bytes: count_dir(log_dir).1,
        steal_ms: steal_ms(),
        learn_cpu_ms: cpu_ms(learn.id()),
    }
}

/// The config both processes run: wall clock, no episode limit, `minutes` long, a timing
/// record a minute, every file inside `out`.
fn snapshot(config: &Config, out: &Path, minutes: f64) -> Config {
    let mut c = config.clone();
    c.control.clock = ClockKind::Wall;
    c.control.run = format!("soak-{}", std::process::id());
    c.control.episodes = 0;
    c.control.duration = minutes * 60.0;
    c.control.lockstep_episodes = 0;
    c.control.log_dir = out.join("log").display().to_string();
    c.control.eval_file = out.join("eval.jsonl").display().to_string();
    c.control.eval_best_file = String::new();
    c.log.enabled = true;
    c.log.timing_every = (60.0 / config.sim.dt.max(1e-6)).round() as u64;
    c.learn.episodes = 0;
    c.learn.idle_timeout = 600.0;
    c.learn.log_file = out.join("learn.mcap").display().to_string();
    c.learn.checkpoint = out.join("learn.safetensors").display().to_string();
    c
}

/// Runs the soak into `out` with the `advice` binary `exe`; returns the minutes and verdict.
pub fn run(
    config: &Config,
    minutes: f64,
    every: f64,
    out: &Path,
    exe: &Path,
) -> Result<(Vec<Minute>, Verdict)> {
    if minutes <= 0.0 {
        bail!("--minutes must be positive");
    }
    if out.exists() && std::fs::read_dir(out)?.next().is_some() {
        bail!(
            "{} is not empty: pick another --out (nothing was changed)",
            out.display()
        );
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let out = std::path::absolute(out)?;
    let snap = snapshot(config, &out, minutes);
    let config_path = out.join("config.toml");
    std::fs::write(&config_path, snap.to_toml())
        .with_context(|| format!("writing {}", config_path.display()))?;
    let cfg = config_path.display().to_string();
    crate::rt::install_signal_handlers();
    let shm_before = count_dir(Path::new("/dev/shm")).0;
    let learn_out = std::fs::File::create(out.join("learn.jsonl"))?;
    let mut learn = spawn(exe, &["learn", "--config", &cfg], Stdio::from(learn_out))?;
    std::thread::sleep(Duration::from_millis(300));
    let control_out = std::fs::File::create(out.join("control.txt"))?;
    let mut control = spawn(
        exe,
        &["control", "--config", &cfg],
        Stdio::from(control_out),
    )?;
    let started = Instant::now();
    eprintln!(
        "advice soak: {minutes} min of {} at 1 kHz wall clock with the learner -> {}",
        crate::tasks::Task::new(config.task.clone()).name(),
        out.display()
    );
    let mut samples_file = std::fs::File::create(out.join("soak.jsonl"))?;
    let mut samples = Vec::new();
    let log_dir = out.join("log");
    let mut next = 0.0;
    let status = loop {
        if let Some(s) = control.try_wait()? {
            break s;
        }
        if crate::rt::terminate_requested() {
            interrupt(&control);
        }
        let t = started.elapsed().as_secs_f64();
        if t >= next {
            let s = sample(t, &control, &learn, &log_dir);
            writeln!(samples_file, "{}", serde_json::to_string(&s)?)?;
            samples.push(s);
            next += every;
            if samples.len() % ((60.0 / every).round().max(1.0) as usize) == 1 {
                let s = samples.last().expect("just pushed");
                eprintln!(
                    "advice soak: {:5.1} min: RSS control {} KiB, learner {} KiB; /dev/shm {} entries; log {:.1} MB",
                    t / 60.0,
                    s.control_rss_kib,
                    s.learn_rss_kib,
                    s.shm_entries,
                    s.log_bytes as f64 / 1e6
                );
            }
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    interrupt(&learn);
    if wait_timeout(&mut learn, Duration::from_secs(30))?.is_none() {
        let _ = learn.kill();
    }
    let _ = learn.wait();
    let shm_after = count_dir(Path::new("/dev/shm")).0;
    let control_summary = control_summary(&out).unwrap_or_default();
    if !status.success() {
        bail!(
            "the control process failed ({status}); see {}",
            out.join("control.txt").display()
        );
    }
    let minutes_rows = read_minutes(&log_dir, &samples, snap.log.timing_every)?;
    let mut verdict = verdict(&minutes_rows, &samples, control_summary);
    verdict.shm_entries[0] = shm_before;
    verdict.shm_entries[3] = shm_after;
    let md = table(&minutes_rows, &verdict, config, minutes);
    std::fs::write(out.join("soak.md"), &md)?;
    std::fs::write(
        out.join("soak.json"),
        serde_json::to_string_pretty(
            &serde_json::json!({"verdict": verdict, "minutes": minutes_rows}),
        )?,
    )?;
    print!("{md}");
    Ok((minutes_rows, verdict))
}

/// The control process's `summary:` line in `dir/control.txt`, if it printed one.
fn control_summary(dir: &Path) -> Option<serde_json::Value> {
    let text = std::fs::read_to_string(dir.join("control.txt")).ok()?;
    text.lines()
        .find_map(|l| l.strip_prefix("summary: "))
        .and_then(|s| serde_json::from_str(s).ok())
}

/// Rewrites `soak.md` and `soak.json` of a finished soak in `dir` from what it left there
/// (`config.toml`, `soak.jsonl`, `control.txt`, the log; the `/dev/shm` counts before and
/// after from the old `soak.json`), with this build's table and verdict. Returns the table.
pub fn report(dir: &Path) -> Result<String> {
    let config_path = dir.join("config.toml");
    let config = crate::cli::config::load(None, Some(&config_path), &[])
        .with_context(|| format!("reading {}", config_path.display()))?;
    let samples_path = dir.join("soak.jsonl");
    let text = std::fs::read_to_string(&samples_path)
        .with_context(|| format!("reading {}", samples_path.display()))?;
    let samples = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            serde_json::from_str::<Sample>(l)
                .with_context(|| format!("{}:{}: not a sample", samples_path.display(), i + 1))
        })
        .collect::<Result<Vec<_>>>()?;
    let control_summary = control_summary(dir)
        .with_context(|| format!("no summary line in {}", dir.join("control.txt").display()))?;
    let rows = read_minutes(&dir.join("log"), &samples, config.log.timing_every)?;
    let mut verdict = verdict(&rows, &samples, control_summary);
    let old: serde_json::Value = std::fs::read_to_string(dir.join("soak.json"))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or_default();
    for i in [0, 3] {
        verdict.shm_entries[i] = old["verdict"]["shm_entries"][i].as_u64().unwrap_or(0);
    }
    let minutes = config.control.duration / 60.0;
    let md = table(&rows, &verdict, &config, minutes);
    std::fs::write(dir.join("soak.md"), &md)?;
    std::fs::write(
        dir.join("soak.json"),
        serde_json::to_string_pretty(&serde_json::json!({"verdict": verdict, "minutes": rows}))?,
    )?;
    Ok(md)
}

/// The minute rows: each `/control/timing` record's window, with the sample closest to it (the
/// record the loop writes as it stops covers less than a minute and is left out).
fn read_minutes(log_dir: &Path, samples: &[Sample], full: u64) -> Result<Vec<Minute>> {
    let files = crate::log::log_files(log_dir)?;
    let mut rows = Vec::new();
    for file in files {
        let info = crate::log::read_log_with(&file, |t| t == "/control/timing")?;
        for (_, time, v) in info.messages {
            let w = &v["window"];
            if w["ticks"].as_u64().unwrap_or(0) < full {
                continue;
            }
            let f = |k: &str| w[k].as_f64().unwrap_or(0.0);
            let near = samples
                .iter()
                .min_by(|a, b| {
                    (a.seconds - time)
                        .abs()
                        .total_cmp(&(b.seconds - time).abs())
                })
                .cloned()
                .unwrap_or_default();
            rows.push(Minute {
                minute: rows.len() as u64 + 1,
                ticks: w["ticks"].as_u64().unwrap_or(0),
                missed: w["missed"].as_u64().unwrap_or(0),
                jitter_p99_us: f("jitter_p99_us"),
                jitter_p999_us: f("jitter_p999_us"),
                jitter_max_us: f("jitter_max_us"),
                compute_p99_us: f("compute_p99_us"),
                log_dropped: v["log_dropped"].as_u64().unwrap_or(0),
                steal_ms: 0,
                learn_cpu_ms: 0,
                sample: near,
            });
        }
    }
    // Per-minute differences of the cumulative counters (minute 1 from the first sample).
    let mut prev = samples.first().cloned().unwrap_or_default();
    for r in &mut rows {
        r.steal_ms = r.sample.steal_ms.saturating_sub(prev.steal_ms);
        r.learn_cpu_ms = r.sample.learn_cpu_ms.saturating_sub(prev.learn_cpu_ms);
        prev = r.sample.clone();
    }
    Ok(rows)
}

fn growth(first: u64, last: u64) -> f64 {
    if first == 0 {
        return 0.0;
    }
    100.0 * (last as f64 - first as f64) / first as f64
}

/// Pearson correlation of two equally long series (0 if either is constant).
fn correlation(x: &[f64], y: &[f64]) -> f64 {
    let n = x.len().min(y.len()) as f64;
    if n < 2.0 {
        return 0.0;
    }
    let (mx, my) = (x.iter().sum::<f64>() / n, y.iter().sum::<f64>() / n);
    let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
    for (a, b) in x.iter().zip(y) {
        sxy += (a - mx) * (b - my);
        sxx += (a - mx) * (a - mx);
        syy += (b - my) * (b - my);
    }
    if sxx == 0.0 || syy == 0.0 {
        0.0
    } else {
        sxy / (sxx * syy).sqrt()
    }
}

fn range(v: impl Iterator<Item = f64>) -> (f64, f64) {
    v.fold((f64::INFINITY, 0.0_f64), |(lo, hi), x| {
        (lo.min(x), hi.max(x))
    })
}

fn verdict(rows: &[Minute], samples: &[Sample], control_summary: serde_json::Value) -> Verdict {
    // Minute 1 is the warm-up (buffers, caches, the first networks); growth counts after it.
    let base = rows.first().map(|r| r.sample.clone()).unwrap_or_default();
    let last = samples.last().cloned().unwrap_or_default();
    let p99: Vec<f64> = rows.iter().map(|r| r.jitter_p99_us).collect();
    let steal: Vec<f64> = rows.iter().map(|r| r.steal_ms as f64).collect();
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get()) as f64;
    // A minute's steal in % of the CPUs' time in it.
    let percent = |r: &Minute| r.steal_ms as f64 / (600.0 * cpus);
    let by_steal = STEAL_BANDS
        .windows(2)
        .filter_map(|b| {
            let mut v: Vec<&Minute> = rows
                .iter()
                .filter(|r| percent(r) >= b[0] && percent(r) < b[1])
                .collect();
            if v.is_empty() {
                return None;
            }
            v.sort_by(|x, y| x.jitter_p99_us.total_cmp(&y.jitter_p99_us));
            Some(StealBand {
                steal_percent: (b[0], b[1]),
                minutes: v.len() as u64,
                jitter_p99_us: (
                    v[0].jitter_p99_us,
                    v[v.len() / 2].jitter_p99_us,
                    v[v.len() - 1].jitter_p99_us,
                ),
                missed: v.iter().map(|r| r.missed).sum(),
            })
        })
        .collect();
    Verdict {
        minutes: rows.len() as u64,
        control_rss_growth_percent: growth(base.control_rss_kib, last.control_rss_kib),
        learn_rss_growth_percent: growth(base.learn_rss_kib, last.learn_rss_kib),
        shm_entries: [0, base.shm_entries, last.shm_entries, 0],
        shm_segments_change: (last.control_shm + last.learn_shm) as i64
            - (base.control_shm + base.learn_shm) as i64,
        control_fds_change: last.control_fds as i64 - base.control_fds as i64,
        learn_fds_change: last.learn_fds as i64 - base.learn_fds as i64,
        log_dropped: control_summary["log_dropped"].as_u64().unwrap_or(0),
        missed: control_summary["missed_deadlines"].as_u64().unwrap_or(0),
        jitter_p99_range_us: range(p99.iter().copied()),
        steal_ms: last
            .steal_ms
            .saturating_sub(samples.first().map_or(0, |s| s.steal_ms)),
        by_steal,
        steal_jitter_correlation: correlation(&steal, &p99),
        control_summary,
    }
}

fn table(rows: &[Minute], v: &Verdict, config: &Config, minutes: f64) -> String {
    let mut s = format!(
        "Soak: `advice soak --minutes {minutes} --task {}`: advice control at 1 kHz wall clock with advice learn.\n\n\
         | minute | ticks | missed | jitter p99 (us) | p99.9 (us) | max (us) | compute p99 (us) | control RSS (MiB) | learner RSS (MiB) | fds c/l | shm c/l | log (MB) | dropped | steal (ms) | learner CPU (s) |\n\
         |---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n",
        crate::tasks::Task::new(config.task.clone()).name()
    );
    for r in rows {
        let m = &r.sample;
        s += &format!(
            "| {} | {} | {} | {:.0} | {:.0} | {:.0} | {:.0} | {:.1} | {:.1} | {}/{} | {}/{} | {:.1} | {} | {} | {:.1} |\n",
            r.minute,
            r.ticks,
            r.missed,
            r.jitter_p99_us,
            r.jitter_p999_us,
            r.jitter_max_us,
            r.compute_p99_us,
            m.control_rss_kib as f64 / 1024.0,
            m.learn_rss_kib as f64 / 1024.0,
            m.control_fds,
            m.learn_fds,
            m.control_shm,
            m.learn_shm,
            m.log_bytes as f64 / 1e6,
            r.log_dropped,
            r.steal_ms,
            r.learn_cpu_ms as f64 / 1e3
        );
    }
    s += &format!(
        "\nAfter minute 1: control RSS {:+.2} %, learner RSS {:+.2} %; open files {:+} (control), {:+} (learner); shared-memory segments mapped {:+}; /dev/shm entries {} before the start, {} after minute 1, {} at the end, {} after both ended; jitter p99 per minute {:.0}-{:.0} us; {} missed deadlines; {} log records dropped. Steal time {:.1} s over the run; correlation of a minute's steal with its jitter p99 {:.2}.\n",
        v.control_rss_growth_percent,
        v.learn_rss_growth_percent,
        v.control_fds_change,
        v.learn_fds_change,
        v.shm_segments_change,
        v.shm_entries[0],
        v.shm_entries[1],
        v.shm_entries[2],
        v.shm_entries[3],
        v.jitter_p99_range_us.0,
        v.jitter_p99_range_us.1,
        v.missed,
        v.log_dropped,
        v.steal_ms as f64 / 1e3,
        v.steal_jitter_correlation
    );
    s += "\nThe minutes by their steal time (the host running other guests on this machine's CPUs):\n\n\
          | steal, % of the CPUs' time | minutes | jitter p99 min / median / max (us) | missed deadlines |\n\
          |---|---:|---|---:|\n";
    for b in &v.by_steal {
        s += &format!(
            "| {}-{} | {} | {:.0} / {:.0} / {:.0} | {} |\n",
            b.steal_percent.0,
            b.steal_percent.1,
            b.minutes,
            b.jitter_p99_us.0,
            b.jitter_p99_us.1,
            b.jitter_p99_us.2,
            b.missed
        );
    }
    s
}

/// The default output folder.
pub fn default_out() -> PathBuf {
    PathBuf::from(format!(
        "runs/soak-{}",
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0)
    ))
}

#[cfg(test)]
mod tests {
    use super::{correlation, range};

    #[test]
    fn steal_and_jitter_that_rise_together_correlate_and_a_flat_series_does_not() {
        let steal = [100.0, 7000.0, 8000.0, 300.0, 90.0];
        let p99 = [50.0, 1500.0, 1550.0, 80.0, 45.0];
        assert!(correlation(&steal, &p99) > 0.99);
        let reversed: Vec<f64> = p99.iter().rev().copied().collect();
        assert!(correlation(&steal, &reversed) < 0.5);
        assert_eq!(correlation(&steal, &[60.0; 5]), 0.0);
        assert_eq!(correlation(&[1.0], &[2.0]), 0.0);
        assert_eq!(range([3.0, 1.0, 2.0].into_iter()), (1.0, 3.0));
    }
}
