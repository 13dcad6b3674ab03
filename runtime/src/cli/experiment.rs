//! `advice experiment FILE`: every (method, seed) of a study as an `advice train` run, two at
//! a time by default, resuming what already finished (a finished run whose settings differ
//! from the study's now, recorded in its `settings.toml`, is set aside and run again); then `results.md` (final success rate
//! and return, mean and std over seeds, episodes to 90% success), `results.json` and one
//! figure per study like the paper's: mean and one standard deviation over seeds of the
//! evaluation success rate against training episodes, one curve per method.
//!
//! The study file (`configs/experiments/*.toml`):
//!
//! ```toml
//! name = "peg2d_suboptimal"
//! title = "2-D peg insertion, suboptimal demonstrations"
//! task = "peg2d"                  # the embedded config every run starts from
//! seeds = [1, 2, 3, 4, 5]
//! parallel = 2                    # runs at a time
//! set = ["train.episodes=300"]    # overrides for every run
//! quick = ["train.episodes=4"]    # added with --quick: a tiny budget for tests
//!
//! [[methods]]
//! key = "gan"                     # folder name
//! label = "GAN shaping"           # legend
//! set = ["train.method=\"gan\""]
//! ```

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use indicatif::{MultiProgress, ProgressBar, ProgressStyle};
use serde::{Deserialize, Serialize};

use crate::cli::train::Summary;
use crate::mean_std;

/// One method of a study.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MethodSpec {
    /// Folder name of its runs.
    pub key: String,
    /// Legend and table label.
    pub label: String,
    /// Config overrides of this method.
    #[serde(default)]
    pub set: Vec<String>,
}

/// A study file.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Study {
    /// Short name (default output folder `runs/experiments/<name>`).
    pub name: String,
    /// Figure title.
    pub title: String,
    /// Embedded task config every run starts from.
    pub task: String,
    /// Seeds (each run sets `control.seed`, `learn.td3.seed` and the potentials' seeds).
    pub seeds: Vec<u64>,
    /// Runs at a time.
    #[serde(default = "two")]
    pub parallel: usize,
    /// Overrides for every run.
    #[serde(default)]
    pub set: Vec<String>,
    /// Overrides added by `--quick`.
    #[serde(default)]
    pub quick: Vec<String>,
    /// The methods.
    pub methods: Vec<MethodSpec>,
}

fn two() -> usize {
    2
}

impl Study {
    /// Reads and checks a study file.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("reading the study {}", path.display()))?;
        let study: Study = toml::from_str(&text)
            .with_context(|| format!("{}: not a valid study", path.display()))?;
        if study.methods.is_empty() || study.seeds.is_empty() {
            bail!(
                "{}: a study needs at least one method and one seed",
                path.display()
            );
        }
        for m in &study.methods {
            if m.key.is_empty()
                || !m
                    .key
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_' || c == '.')
            {
                bail!(
                    "{}: method key `{}` must be letters, digits, '-', '_' or '.'",
                    path.display(),
                    m.key
                );
            }
        }
        Ok(study)
    }

    /// Keeps only the methods with these keys, in the file's order; an unknown key is an
    /// error naming the file's keys.
    pub fn keep_methods(&mut self, keys: &[String]) -> Result<()> {
        let known: Vec<&str> = self.methods.iter().map(|m| m.key.as_str()).collect();
        if let Some(unknown) = keys.iter().find(|k| !known.contains(&k.as_str())) {
            bail!(
                "study `{}` has no method `{unknown}` (its methods: {})",
                self.name,
                known.join(", ")
            );
        }
        self.methods.retain(|m| keys.contains(&m.key));
        Ok(())
    }
}

/// One run of a study.
#[derive(Debug, Clone)]
struct RunSpec {
    method: usize,
    seed: u64,
    dir: PathBuf,
    args: Vec<String>,
    /// The run's config before `advice train` resolves it, written to `SETTINGS` when the
    /// run finished.
    settings: String,
    /// Its training episodes (the length of its progress bar).
    episodes: u64,
    /// It goes on with an unfinished run (`advice train --resume`).
    resume: bool,
}

/// Beside a run's folder: the settings it was started with (to tell whether an unfinished run
/// can be resumed as the study now asks).
fn started_settings(dir: &Path) -> PathBuf {
    PathBuf::from(format!("{}.settings.toml", dir.display()))
}

/// Follows a running run's progress from its `learn.jsonl` (one line per episode the learner
/// took), reading only what was appended since the last look.
struct RunWatch {
    path: PathBuf,
    offset: u64,
    episodes: u64,
}

impl RunWatch {
    fn new(dir: &Path) -> Self {
        Self {
            path: dir.join("learn.jsonl"),
            offset: 0,
            episodes: 0,
        }
    }

    /// Episodes so far.
    fn poll(&mut self) -> u64 {
        use std::io::{Read, Seek, SeekFrom};
        let Ok(mut f) = std::fs::File::open(&self.path) else {
            return self.episodes;
        };
        let mut text = String::new();
        if f.seek(SeekFrom::Start(self.offset)).is_ok() && f.read_to_string(&mut text).is_ok() {
            // Only whole lines count; a partial last line is read again next time.
            let whole = text.rfind('\n').map_or(0, |i| i + 1);
            self.episodes += text[..whole].matches("\"episode\":").count() as u64;
            self.offset += whole as u64;
        }
        self.episodes
    }
}

/// The file in a finished run's folder that records the config it ran with (the task's
/// config with the study's, the method's and the seed's overrides, as TOML).
pub const SETTINGS: &str = "settings.toml";

/// The overrides of one run: the study's, `--quick`'s, the method's, the seed's.
fn run_sets(study: &Study, method: &MethodSpec, seed: u64, quick: bool) -> Vec<String> {
    let seeds = crate::cli::config::seed_sets(seed);
    let quick_sets: &[String] = if quick { &study.quick } else { &[] };
    study
        .set
        .iter()
        .chain(quick_sets)
        .chain(&method.set)
        .chain(&seeds)
        .cloned()
        .collect()
}

fn run_args(study: &Study, sets: &[String], dir: &Path) -> Vec<String> {
    let mut args = vec!["train".to_string(), "--task".into(), study.task.clone()];
    for s in sets {
        args.push("--set".into());
        args.push(s.clone());
    }
    args.push("--out".into());
    args.push(dir.display().to_string());
    args
}

/// Moves a run folder aside (`<dir>.<why>-<n>`, `why` being `incomplete` or `stale`), so
/// nothing is lost.
fn set_aside(dir: &Path, why: &str) -> Result<()> {
    if !dir.exists() {
        return Ok(());
    }
    let aside = (1..)
        .map(|n| PathBuf::from(format!("{}.{why}-{n}", dir.display())))
        .find(|p| !p.exists())
        .expect("a free name");
    std::fs::rename(dir, &aside)
        .with_context(|| format!("moving {} to {}", dir.display(), aside.display()))?;
    let was = match why {
        "stale" => "ran with other settings than the study's now",
        _ => "was unfinished",
    };
    eprintln!(
        "advice experiment: {} {was}; kept as {}",
        dir.display(),
        aside.display()
    );
    Ok(())
}

/// The first line where two settings files differ, for the log.
/// The first setting a finished run recorded (`old`) that the study would now run
/// differently (`new`), as `key: old -> new`; `None` when every recorded setting is the same.
/// Settings the run's build did not have yet (keys only in `new`) are not differences: a new
/// setting comes with a default that does what the build before it did.
fn first_difference(old: &str, new: &str) -> Option<String> {
    fn walk(old: &toml::Table, new: &toml::Table, prefix: &str) -> Option<String> {
        for (key, a) in old {
            let path = if prefix.is_empty() {
                key.clone()
            } else {
                format!("{prefix}.{key}")
            };
            match (a, new.get(key)) {
                (toml::Value::Table(a), Some(toml::Value::Table(b))) => {
                    if let Some(d) = walk(a, b, &path) {
                        return Some(d);
                    }
                }
                (a, Some(b)) if a == b => {}
                (a, Some(b)) => return Some(format!("`{path}` = {a} is now {b}")),
                (_, None) => return Some(format!("`{path}` is no longer a setting")),
            }
        }
        None
    }
    match (old.parse::<toml::Table>(), new.parse::<toml::Table>()) {
        (Ok(a), Ok(b)) => walk(&a, &b, ""),
        _ => (old != new).then(|| "the recorded settings are not TOML".to_string()),
    }
}

/// The summary of a complete run in `dir` (an interrupted run's summary does not count).
fn read_summary(dir: &Path) -> Option<Summary> {
    let text = std::fs::read_to_string(dir.join("summary.json")).ok()?;
    serde_json::from_str::<Summary>(&text)
        .ok()
        .filter(Summary::finished)
}

/// Runs (or resumes) `study` into `out`, then writes the results there.
pub fn run(
    study: &Study,
    out: &Path,
    seeds: Option<Vec<u64>>,
    quick: bool,
    parallel: Option<usize>,
    exe: &Path,
) -> Result<()> {
    let seeds = seeds.unwrap_or_else(|| study.seeds.clone());
    let parallel = parallel.unwrap_or(study.parallel).max(1);
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let mut pending = Vec::new();
    for seed in &seeds {
        for (k, m) in study.methods.iter().enumerate() {
            let dir = out.join(&m.key).join(format!("seed{seed}"));
            let sets = run_sets(study, m, *seed, quick);
            let resolved = crate::cli::config::load(Some(&study.task), None, &sets)
                .with_context(|| format!("method {} seed {seed}", m.key))?;
            let settings = resolved.to_toml();
            if read_summary(&dir).is_some() {
                // Runs finished before settings were recorded count as they are.
                let changed = std::fs::read_to_string(dir.join(SETTINGS))
                    .ok()
                    .and_then(|old| first_difference(&old, &settings));
                match changed {
                    Some(why) => {
                        eprintln!("advice experiment: {} seed {seed}: {why}", m.key);
                        set_aside(&dir, "stale")?;
                    }
                    None => continue,
                }
            }
            // An unfinished run started with these very settings goes on where it stopped.
            let resumable = dir.join("config.toml").exists()
                && std::fs::read_to_string(started_settings(&dir))
                    .ok()
                    .as_deref()
                    == Some(settings.as_str());
            let args = if resumable {
                vec![
                    "train".to_string(),
                    "--resume".into(),
                    dir.display().to_string(),
                ]
            } else {
                run_args(study, &sets, &dir)
            };
            pending.push(RunSpec {
                method: k,
                seed: *seed,
                args,
                resume: resumable,
                dir,
                settings,
                episodes: resolved.train.episodes,
            });
        }
    }
    let total = seeds.len() * study.methods.len();
    eprintln!(
        "advice experiment {}: {} runs, {} done, {} to run, {parallel} at a time -> {}",
        study.name,
        total,
        total - pending.len(),
        pending.len(),
        out.display()
    );
    crate::rt::install_signal_handlers();
    let started = Instant::now();
    // One bar per running run, on a terminal only.
    let bars = MultiProgress::new();
    let say = |line: String| bars.suspend(|| eprintln!("{line}"));
    let mut running: Vec<(RunSpec, Child, Instant, ProgressBar, RunWatch)> = Vec::new();
    let mut failed = Vec::new();
    pending.reverse();
    loop {
        while running.len() < parallel
            && !crate::rt::terminate_requested()
            && let Some(spec) = pending.pop()
        {
            if !spec.resume {
                set_aside(&spec.dir, "incomplete")?;
            }
            std::fs::create_dir_all(spec.dir.parent().expect("run dirs have a parent"))?;
            std::fs::write(started_settings(&spec.dir), &spec.settings)?;
            let log_path = PathBuf::from(format!("{}.log", spec.dir.display()));
            let log = std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(&log_path)
                .with_context(|| format!("opening {}", log_path.display()))?;
            let child = Command::new(exe)
                .args(&spec.args)
                .stdout(log.try_clone()?)
                .stderr(log)
                .stdin(Stdio::null())
                .spawn()
                .with_context(|| format!("starting {}", exe.display()))?;
            let key = &study.methods[spec.method].key;
            say(format!(
                "  {}  {key} seed {} ({})",
                if spec.resume { "resume" } else { "start " },
                spec.seed,
                log_path.display()
            ));
            let bar = bars.add(ProgressBar::new(spec.episodes));
            bar.set_style(
                ProgressStyle::with_template("{prefix:>20} [{bar:30}] {pos}/{len} {elapsed}")
                    .expect("a valid template")
                    .progress_chars("=> "),
            );
            bar.set_prefix(format!("{key} seed {}", spec.seed));
            let watch = RunWatch::new(&spec.dir);
            running.push((spec, child, Instant::now(), bar, watch));
        }
        if running.is_empty() {
            break;
        }
        std::thread::sleep(Duration::from_millis(250));
        for (_, _, _, bar, watch) in &mut running {
            bar.set_position(watch.poll());
        }
        let mut k = 0;
        while k < running.len() {
            if let Some(status) = running[k].1.try_wait()? {
                let (spec, _, t0, bar, _) = running.remove(k);
                bar.finish_and_clear();
                let key = &study.methods[spec.method].key;
                let finished = read_summary(&spec.dir).filter(|_| status.success());
                if finished.is_some() {
                    std::fs::write(spec.dir.join(SETTINGS), &spec.settings).with_context(|| {
                        format!("writing {}", spec.dir.join(SETTINGS).display())
                    })?;
                }
                match finished {
                    Some(s) => say(format!(
                        "  done   {key} seed {}: success {:.0}%, return {:.1}, {:.0} s  [{:.0} s total]",
                        spec.seed,
                        100.0 * s.success_rate,
                        s.return_mean,
                        t0.elapsed().as_secs_f64(),
                        started.elapsed().as_secs_f64()
                    )),
                    _ => {
                        say(format!(
                            "  FAILED {key} seed {} ({status}); see {}.log",
                            spec.seed,
                            spec.dir.display()
                        ));
                        failed.push(format!("{key} seed {}", spec.seed));
                    }
                }
            } else {
                k += 1;
            }
        }
        if crate::rt::terminate_requested() {
            // The children got the same Ctrl-C; wait for them to stop.
            for (_, child, _, _, _) in &mut running {
                let _ = child.wait();
            }
            running.clear();
            break;
        }
    }
    write_results(study, out, &seeds)?;
    if !failed.is_empty() {
        bail!("{} runs failed: {}", failed.len(), failed.join(", "));
    }
    Ok(())
}

/// Means and standard deviations, point by point.
pub type MeanStd = (Vec<f64>, Vec<f64>);

/// One method's aggregate.
#[derive(Debug, Clone, Serialize)]
pub struct MethodResult {
    /// Method key.
    pub key: String,
    /// Label.
    pub label: String,
    /// Seeds finished.
    pub seeds: Vec<u64>,
    /// Final evaluation success rate per seed.
    pub success_rate: Vec<f64>,
    /// Final evaluation mean return per seed.
    pub return_mean: Vec<f64>,
    /// Mean success rate of the last three evaluations per seed (a steadier figure).
    pub success_last3: Vec<f64>,
    /// Best evaluation success rate per seed (the run's `actor_best.advw`).
    pub success_best: Vec<f64>,
    /// Episodes to 90% evaluation success per seed (None: never).
    pub episodes_to_90: Vec<Option<u64>>,
    /// Wall seconds per run.
    pub wall_seconds: Vec<f64>,
    /// Evaluation points (training episodes), from the first seed.
    pub curve_episodes: Vec<u64>,
    /// Mean and std over seeds of the success rate at each evaluation point.
    pub curve_success: MeanStd,
    /// Mean and std over seeds of the mean return at each evaluation point.
    pub curve_return: MeanStd,
}

/// Aggregates the finished runs of `study` in `out` into `results.md`, `results.json` and
/// `<name>.png`.
pub fn write_results(study: &Study, out: &Path, seeds: &[u64]) -> Result<Vec<MethodResult>> {
    use crate::cli::plot::{Panel, Series};
    let mut results = Vec::new();
    for m in &study.methods {
        let runs: Vec<(u64, Summary)> = seeds
            .iter()
            .filter_map(|s| {
                read_summary(&out.join(&m.key).join(format!("seed{s}"))).map(|x| (*s, x))
            })
            .collect();
        if runs.is_empty() {
            continue;
        }
        let points = runs
            .iter()
            .map(|(_, s)| s.eval.episodes.len())
            .min()
            .unwrap_or(0);
        let at = |f: &dyn Fn(&Summary) -> &Vec<f64>| -> MeanStd {
            (0..points)
                .map(|i| mean_std(&runs.iter().map(|(_, s)| f(s)[i]).collect::<Vec<_>>()))
                .unzip()
        };
        results.push(MethodResult {
            key: m.key.clone(),
            label: m.label.clone(),
            seeds: runs.iter().map(|(s, _)| *s).collect(),
            success_rate: runs.iter().map(|(_, s)| s.success_rate).collect(),
            return_mean: runs.iter().map(|(_, s)| s.return_mean).collect(),
            success_last3: runs
                .iter()
                .map(|(_, s)| {
                    let v = &s.eval.success_rate;
                    let tail = &v[v.len().saturating_sub(3)..];
                    tail.iter().sum::<f64>() / tail.len().max(1) as f64
                })
                .collect(),
            success_best: runs
                .iter()
                .map(|(_, s)| s.eval.success_rate.iter().copied().fold(0.0, f64::max))
                .collect(),
            episodes_to_90: runs.iter().map(|(_, s)| s.episodes_to_90).collect(),
            wall_seconds: runs.iter().map(|(_, s)| s.wall_seconds).collect(),
            curve_episodes: runs[0].1.eval.episodes[..points].to_vec(),
            curve_success: at(&|s| &s.eval.success_rate),
            curve_return: at(&|s| &s.eval.return_mean),
        });
    }
    let mut md = format!(
        "# {}\n\nStudy `{}` (task `{}`), seeds {:?}. Each cell: mean ± std over the seeds that \
         finished. Success rate and return are the last evaluation's (its episodes with \
         `control.eval_noise`), episodes to 90% is the first evaluation at >= 90% success (mean \
         over the seeds that got there); best is each run's best evaluation (its \
         `actor_best.advw`).\n\n\
         | method | seeds | final success rate | success, last 3 evaluations | best evaluation | final return | episodes to 90% | wall s per run |\n|---|---|---|---|---|---|---|---|\n",
        study.title, study.name, study.task, seeds,
    );
    for r in &results {
        let (sm, ss) = mean_std(&r.success_rate);
        let (rm, rs) = mean_std(&r.return_mean);
        let reached: Vec<f64> = r
            .episodes_to_90
            .iter()
            .flatten()
            .map(|&e| e as f64)
            .collect();
        let to90 = if reached.is_empty() {
            format!("never (0/{})", r.seeds.len())
        } else {
            let (m, s) = mean_std(&reached);
            format!("{m:.0} ± {s:.0} ({}/{})", reached.len(), r.seeds.len())
        };
        let (wm, _) = mean_std(&r.wall_seconds);
        let (lm, ls) = mean_std(&r.success_last3);
        let (bm, bs) = mean_std(&r.success_best);
        md.push_str(&format!(
            "| {} | {} | {:.2} ± {:.2} | {:.2} ± {:.2} | {:.2} ± {:.2} | {:.1} ± {:.1} | {} | {:.0} |\n",
            r.label,
            r.seeds.len(),
            sm,
            ss,
            lm,
            ls,
            bm,
            bs,
            rm,
            rs,
            to90,
            wm
        ));
    }
    md.push_str(&format!(
        "\n![success rate]({}.png)\n\nPer seed (final success rate): \n\n",
        study.name
    ));
    for r in &results {
        let per: Vec<String> = r
            .seeds
            .iter()
            .zip(&r.success_rate)
            .map(|(s, v)| format!("seed {s}: {v:.2}"))
            .collect();
        md.push_str(&format!("- {}: {}\n", r.label, per.join(", ")));
    }
    // Runs on the wall clock (HIL, a robot): the loop and the robot's link beside the result.
    let us = |v: &[f64]| {
        v.iter()
            .map(|x| format!("{x:.0}"))
            .collect::<Vec<_>>()
            .join(" / ")
    };
    let mut timing = String::new();
    for m in &study.methods {
        for s in seeds {
            let Some(t) =
                read_summary(&out.join(&m.key).join(format!("seed{s}"))).and_then(|x| x.timing)
            else {
                continue;
            };
            timing.push_str(&format!(
                "| {} | {s} | {} | {} | {} | {} ({}) | {:.4} |\n",
                m.label,
                t.ticks,
                us(&t.jitter_us),
                us(&t.interval_us),
                t.missed_deadlines,
                t.worst_consecutive_missed,
                t.command_success_rate
            ));
        }
    }
    if !timing.is_empty() {
        md.push_str(concat!(
            "\nThe control loop over each run (its last part if resumed). Over FCI the robot's ",
            "state paces the loop, so the tick-start jitter is 0 by construction and the ",
            "interval between ticks (the robot's states as the loop got them) is the figure:\n\n",
            "| method | seed | ticks | jitter p50 / p99 / p99.9 / max (us) | ",
            "interval p50 / p99 / max (us) | missed deadlines (longest run) | ",
            "command success rate |\n",
            "|---|---|---|---|---|---|---|\n",
        ));
        md.push_str(&timing);
    }
    std::fs::write(out.join("results.md"), md)?;
    std::fs::write(
        out.join("results.json"),
        serde_json::to_string_pretty(&results)? + "\n",
    )?;
    let series = |f: &dyn Fn(&MethodResult) -> &MeanStd| -> Vec<Series> {
        results
            .iter()
            .map(|r| Series {
                label: r.label.clone(),
                x: r.curve_episodes.iter().map(|&e| e as f64).collect(),
                y: f(r).0.clone(),
                spread: Some(f(r).1.clone()),
            })
            .collect()
    };
    crate::cli::plot::save_png(
        &out.join(format!("{}.png", study.name)),
        &[
            Panel {
                title: study.title.chars().take(34).collect(),
                x_label: "training episodes".into(),
                y_label: "eval success rate (mean, +-1 std over seeds)".into(),
                series: series(&|r| &r.curve_success),
                y_range: Some((-0.02, 1.02)),
            },
            Panel {
                title: "eval return".into(),
                x_label: "training episodes".into(),
                y_label: "eval return (mean, +-1 std over seeds)".into(),
                series: series(&|r| &r.curve_return),
                y_range: None,
            },
        ],
    )?;
    Ok(results)
}

#[cfg(test)]
mod settings_tests {
    use super::first_difference;

    #[test]
    fn a_setting_added_since_is_no_difference_a_changed_one_is() {
        let old = "[control]\nseed = 1\n\n[learn.td3]\ngamma = 0.99\n";
        let grown = "[control]\nseed = 1\nactor = \"\"\n\n[driver]\nkind = \"sim\"\n\n[learn.td3]\ngamma = 0.99\n";
        assert_eq!(first_difference(old, grown), None);
        let changed = grown.replace("gamma = 0.99", "gamma = 0.9");
        assert_eq!(
            first_difference(old, &changed).as_deref(),
            Some("`learn.td3.gamma` = 0.99 is now 0.9")
        );
        let dropped = "[control]\nseed = 1\n";
        assert!(first_difference(old, dropped).unwrap().contains("learn"));
    }
}

#[cfg(test)]
mod method_filter_tests {
    use super::Study;

    fn study() -> Study {
        toml::from_str(
            "name = \"s\"\ntitle = \"s\"\ntask = \"peg2d\"\nseeds = [1]\n\
             [[methods]]\nkey = \"gan\"\nlabel = \"GAN\"\n\
             [[methods]]\nkey = \"flow\"\nlabel = \"flow\"\n\
             [[methods]]\nkey = \"td3\"\nlabel = \"TD3\"\n",
        )
        .unwrap()
    }

    #[test]
    fn only_the_named_methods_stay_in_the_files_order_and_an_unknown_one_is_refused() {
        let mut s = study();
        s.keep_methods(&["td3".into(), "gan".into()]).unwrap();
        let keys: Vec<&str> = s.methods.iter().map(|m| m.key.as_str()).collect();
        assert_eq!(keys, ["gan", "td3"]);
        let mut s = study();
        let e = s.keep_methods(&["gan".into(), "bc".into()]).unwrap_err();
        assert!(
            e.to_string().contains("no method `bc`") && e.to_string().contains("gan, flow, td3"),
            "{e}"
        );
        assert_eq!(s.methods.len(), 3, "a refused filter changed the study");
    }
}
