//! Reading a log back, also one whose writer was killed.

use std::collections::BTreeMap;
use std::path::Path;

use super::channel::LogError;

/// What a log file holds, recovered or not.
#[derive(Debug, Clone, Default)]
pub struct LogInfo {
    /// Messages by topic.
    pub counts: BTreeMap<String, u64>,
    /// First and last log time (s).
    pub span: Option<(f64, f64)>,
    /// Whether the file ended cleanly (summary and end magic present).
    pub complete: bool,
    /// Episodes: (return, success, length).
    pub episodes: Vec<(f64, bool, u64)>,
    /// The `advice.run` metadata.
    pub meta: BTreeMap<String, String>,
    /// Why reading stopped early, for a recovered file.
    pub stopped_at: Option<String>,
    /// Messages decoded, per topic, in order of log time: the JSON values (only if asked).
    pub messages: Vec<(String, f64, serde_json::Value)>,
}

/// Reads every complete chunk of `path`; a file whose writer was killed gives what was
/// flushed before it died.
pub fn read_log(path: &Path, keep_messages: bool) -> Result<LogInfo, LogError> {
    let bytes = std::fs::read(path).map_err(|e| LogError::Io {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    if bytes.len() < 8 || &bytes[..8] != mcap::MAGIC {
        return Err(LogError::Io {
            path: path.to_path_buf(),
            message: "not an MCAP file (no MCAP magic at its start)".into(),
        });
    }
    let mut info = LogInfo {
        complete: matches!(mcap::Summary::read(&bytes), Ok(Some(_))),
        ..Default::default()
    };
    let stream = mcap::MessageStream::new_with_options(
        &bytes,
        enumset::EnumSet::only(mcap::read::Options::IgnoreEndMagic),
    )
    .map_err(|e| LogError::Io {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    for message in stream {
        let message = match message {
            Ok(m) => m,
            Err(e) => {
                info.stopped_at = Some(e.to_string());
                break;
            }
        };
        let t = message.log_time as f64 * 1e-9;
        info.span = Some(info.span.map_or((t, t), |(a, b)| (a.min(t), b.max(t))));
        let topic = message.channel.topic.clone();
        *info.counts.entry(topic.clone()).or_default() += 1;
        if topic == "/control/episode"
            && let Ok(v) = serde_json::from_slice::<serde_json::Value>(&message.data)
        {
            info.episodes.push((
                v["return"].as_f64().unwrap_or(f64::NAN),
                v["success"].as_bool().unwrap_or(false),
                v["length"].as_u64().unwrap_or(0),
            ));
        }
        if keep_messages {
            let value = serde_json::from_slice(&message.data).unwrap_or(serde_json::Value::Null);
            info.messages.push((topic, t, value));
        }
    }
    if let Ok(end) = mcap::read::LinearReader::new_with_options(
        &bytes,
        enumset::EnumSet::only(mcap::read::Options::IgnoreEndMagic),
    ) {
        for record in end.map_while(Result::ok) {
            if let mcap::records::Record::Metadata(m) = record
                && m.name == "advice.run"
            {
                info.meta = m.metadata;
            }
        }
    }
    Ok(info)
}

/// Prints `info` for a person.
pub fn print_info(path: &Path, info: &LogInfo) {
    println!(
        "{}: {}",
        path.display(),
        if info.complete {
            "complete"
        } else {
            "recovered (the writer did not finish; every complete chunk read)"
        }
    );
    if let Some(reason) = &info.stopped_at {
        println!("  reading stopped at: {reason}");
    }
    if let Some((a, b)) = info.span {
        println!("  time span: {a:.3} s .. {b:.3} s ({:.3} s)", b - a);
    }
    if let Some(task) = info.meta.get("task") {
        println!(
            "  task: {task}, run: {}",
            info.meta.get("run").map_or("?", |s| s.as_str())
        );
    }
    println!("  channels:");
    for (topic, n) in &info.counts {
        println!("    {topic:<22} {n:>9} messages");
    }
    let n = info.episodes.len();
    if n > 0 {
        let successes = info.episodes.iter().filter(|e| e.1).count();
        let mean = info.episodes.iter().map(|e| e.0).sum::<f64>() / n as f64;
        println!(
            "  episodes: {n}, success rate {:.1}%, mean return {mean:.2}",
            100.0 * successes as f64 / n as f64
        );
    } else {
        println!("  episodes: 0");
    }
}
