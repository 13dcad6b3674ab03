//! Reporting evaluations: one JSON line on stdout, a line appended to `control.eval_file`,
//! and the actor of the best evaluation so far in `control.eval_best_file`. Files are
//! written by a thread of their own (started on first use), never by the control thread.

use advice_policy::Actor;
use crossbeam_channel::Sender;

use crate::tasks::EvalResult;

/// Where evaluations go, and the thread that writes the files.
pub(super) struct EvalReporter {
    eval_file: String,
    best_file: String,
    files: Option<(Sender<FileJob>, std::thread::JoinHandle<()>)>,
}

impl EvalReporter {
    /// Reports to `eval_file` and `best_file` (empty: none).
    pub(super) fn new(eval_file: &str, best_file: &str) -> Self {
        Self {
            eval_file: eval_file.to_string(),
            best_file: best_file.to_string(),
            files: None,
        }
    }

    /// Reports `r`, and keeps `actor` as the best if `r` beats every one of `earlier`
    /// (success rate, then return): written beside the file and renamed over it, so the
    /// file always holds a whole blob.
    pub(super) fn report(&mut self, r: &EvalResult, actor: Option<&Actor>, earlier: &[EvalResult]) {
        if let Ok(line) = serde_json::to_string(&serde_json::json!({ "eval": r })) {
            crate::say!("{line}");
        }
        if !self.eval_file.is_empty() {
            let line = serde_json::to_string(r).unwrap_or_default();
            let path = self.eval_file.clone();
            self.write(FileJob::Append { path, line });
        }
        if let Some(actor) = actor
            && !self.best_file.is_empty()
            && earlier.iter().all(|e| r.beats(e))
        {
            let path = self.best_file.clone();
            self.write(FileJob::Replace {
                path,
                bytes: actor.weights().to_blob(),
            });
        }
    }

    /// Waits until every file job is done.
    pub(super) fn finish(&mut self) {
        if let Some((tx, thread)) = self.files.take() {
            drop(tx);
            let _ = thread.join();
        }
    }

    fn write(&mut self, job: FileJob) {
        let (tx, _) = self.files.get_or_insert_with(spawn_file_writer);
        let _ = tx.send(job);
    }
}

/// A write to an evaluation file, done off the control thread.
enum FileJob {
    /// Append one line.
    Append { path: String, line: String },
    /// Replace the file's content: written beside it, then renamed over it.
    Replace { path: String, bytes: Vec<u8> },
}

/// Starts the thread that performs [`FileJob`]s in order, warning on stderr when one fails.
fn spawn_file_writer() -> (Sender<FileJob>, std::thread::JoinHandle<()>) {
    let (tx, rx) = crossbeam_channel::unbounded::<FileJob>();
    let thread = std::thread::Builder::new()
        .name("advice-eval-files".into())
        .spawn(move || {
            crate::rt::helper_thread();
            use std::io::Write;
            for job in rx {
                let (path, result) = match job {
                    FileJob::Append { path, line } => {
                        let r = std::fs::OpenOptions::new()
                            .create(true)
                            .append(true)
                            .open(&path)
                            .and_then(|mut f| writeln!(f, "{line}"));
                        (path, r)
                    }
                    FileJob::Replace { path, bytes } => {
                        let tmp = format!("{path}.part");
                        let r =
                            std::fs::write(&tmp, bytes).and_then(|()| std::fs::rename(&tmp, &path));
                        (path, r)
                    }
                };
                if let Err(e) = result {
                    tracing::warn!("cannot write {path}: {e}");
                }
            }
        })
        .expect("spawn the evaluation file writer");
    (tx, thread)
}
