//! The progress bar of `advice train` (indicatif): drawn on a terminal, silent when stderr is
//! a file or a pipe, so a redirected run's output holds no redraws.

use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};

use indicatif::{ProgressBar, ProgressStyle};

/// Live figures the output followers fill in.
#[derive(Default)]
pub struct Progress {
    /// Training episodes the learner has seen.
    pub episodes: AtomicU64,
    /// Of them, successful.
    pub successes: AtomicU64,
    /// TD3 updates.
    pub updates: AtomicU64,
    /// Updates per second, times 1000.
    pub rate_milli: AtomicU64,
    /// The last evaluation: (training episodes, success rate).
    pub last_eval: Mutex<Option<(u64, f64)>>,
    /// The learner has rebuilt its state from the log (a resumed run) and published its actor.
    pub learner_ready: std::sync::atomic::AtomicBool,
}

/// A bar over `total` episodes.
pub fn bar(total: u64) -> ProgressBar {
    let bar = ProgressBar::new(total);
    bar.set_style(
        ProgressStyle::with_template("[{bar:30}] {pos}/{len} episodes  {msg}  {elapsed_precise}")
            .expect("a valid template")
            .progress_chars("=> "),
    );
    bar
}

/// Moves `bar` to what `progress` says now.
pub fn show_progress(bar: &ProgressBar, progress: &Progress) {
    let done = progress.episodes.load(Ordering::Relaxed);
    let eval = progress
        .last_eval
        .lock()
        .ok()
        .and_then(|e| *e)
        .map_or("-".to_string(), |(ep, s)| {
            format!("{:.0}% @{ep}", 100.0 * s)
        });
    let succ = progress.successes.load(Ordering::Relaxed);
    bar.set_position(done);
    bar.set_message(format!(
        "train success {:.0}%  eval {eval}  updates {} ({:.0}/s)",
        100.0 * succ as f64 / done.max(1) as f64,
        progress.updates.load(Ordering::Relaxed),
        progress.rate_milli.load(Ordering::Relaxed) as f64 / 1000.0,
    ));
}
