//! Reviewing a log: `advice log plot` (time series of logged fields, drawn with plotters, one
//! line per field, episode starts marked) and `advice log export` (one CSV row per message).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};

use crate::cli::plot::{Panel, Series, save_png};
use crate::log::{EpisodeRow, episode_row, is_episode_topic, read_log_with};

/// Which stretch of the log to draw.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Window {
    /// The whole log.
    All,
    /// Training episode N.
    Episode(u64),
    /// Every evaluation episode.
    Eval,
}

/// The value at `path` (`ee_position.2`, `obs.0`, `return`) in `v`.
fn field(v: &serde_json::Value, path: &str) -> Option<f64> {
    path.split('.')
        .try_fold(v, |v, key| match key.parse::<usize>() {
            Ok(i) => v.get(i),
            Err(_) => v.get(key),
        })
        .and_then(serde_json::Value::as_f64)
}

/// Draws `fields` of `topic` over `window` of the log in `files` into `out` (written beside
/// it and renamed, so a failed plot leaves no file).
pub fn plot(
    files: &[PathBuf],
    topic: &str,
    fields: &[String],
    window: Window,
    out: &Path,
) -> Result<usize> {
    // One pass over the files: the episodes (for the window) and the topic's messages.
    let (mut rows, mut messages, mut seen_topic) = (Vec::new(), Vec::new(), false);
    for file in files {
        let info = read_log_with(file, |t| t == topic || is_episode_topic(t))?;
        seen_topic |= info.counts.contains_key(topic);
        for (t, time, v) in info.messages {
            if t == topic {
                messages.push((time, v));
            } else if let Some(r) = episode_row(&t, time, &v) {
                rows.push(r);
            }
        }
    }
    rows.sort_by(|a, b| a.end.total_cmp(&b.end));
    let spans: Vec<&EpisodeRow> = match window {
        Window::All => rows.iter().collect(),
        Window::Episode(n) => rows
            .iter()
            .filter(|r| r.kind == "train" && r.episode == n)
            .collect(),
        Window::Eval => rows.iter().filter(|r| r.kind == "eval").collect(),
    };
    if spans.is_empty() && window != Window::All {
        bail!(
            "no {} in the log ({} training and {} evaluation episodes)",
            match window {
                Window::Episode(n) => format!("training episode {n}"),
                _ => "evaluation episode".into(),
            },
            rows.iter().filter(|r| r.kind == "train").count(),
            rows.iter().filter(|r| r.kind == "eval").count()
        );
    }
    let (t0, t1) = match window {
        Window::All => (f64::NEG_INFINITY, f64::INFINITY),
        _ => (
            spans.iter().map(|r| r.start).fold(f64::INFINITY, f64::min) - 1e-9,
            spans
                .iter()
                .map(|r| r.end)
                .fold(f64::NEG_INFINITY, f64::max)
                + 1e-9,
        ),
    };
    let mut series: Vec<Series> = fields
        .iter()
        .map(|f| Series {
            label: f.clone(),
            ..Series::default()
        })
        .collect();
    for (t, v) in messages.iter().filter(|(t, _)| *t >= t0 && *t <= t1) {
        for (s, f) in series.iter_mut().zip(fields) {
            if let Some(y) = field(v, f) {
                s.x.push(*t);
                s.y.push(y);
            }
        }
    }
    if !seen_topic {
        bail!("the log has no topic `{topic}` (`advice log info` lists its channels)");
    }
    if let Some(s) = series.iter().find(|s| s.x.is_empty()) {
        bail!(
            "`{topic}` has no number at `{}` in this window (a field path: `ee_position.2`, `obs.0`)",
            s.label
        );
    }
    // The episode boundaries: a thin vertical line at each start.
    let (lo, hi) = series
        .iter()
        .flat_map(|s| s.y.iter())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &y| {
            (a.min(y), b.max(y))
        });
    for r in spans.iter().filter(|r| r.start >= t0 && r.start <= t1) {
        series.push(Series {
            label: String::new(),
            x: vec![r.start, r.start],
            y: vec![lo, hi],
            spread: None,
        });
    }
    let points = series.iter().map(|s| s.x.len()).sum();
    let title = match window {
        Window::All => topic.to_string(),
        Window::Episode(n) => format!("{topic}, training episode {n}"),
        Window::Eval => format!("{topic}, evaluation episodes"),
    };
    let panel = Panel {
        title,
        x_label: "driver time (s)".into(),
        y_label: fields.join(", "),
        series,
        y_range: None,
    };
    let name = out
        .file_name()
        .context("--out needs a file name")?
        .to_string_lossy();
    let part = out.with_file_name(format!("{name}.part"));
    save_png(&part, &[panel]).with_context(|| format!("writing {}", out.display()))?;
    std::fs::rename(&part, out).with_context(|| format!("writing {}", out.display()))?;
    Ok(points)
}

/// The leaves of `v` as (column, value): `q.0`, `ee_position.2`, `desired.5`, `reason`.
fn flatten(v: &serde_json::Value, prefix: &str, out: &mut Vec<(String, serde_json::Value)>) {
    let name = |k: &str| {
        if prefix.is_empty() {
            k.to_string()
        } else {
            format!("{prefix}.{k}")
        }
    };
    match v {
        serde_json::Value::Object(m) => m.iter().for_each(|(k, v)| flatten(v, &name(k), out)),
        serde_json::Value::Array(a) => a
            .iter()
            .enumerate()
            .for_each(|(i, v)| flatten(v, &name(&i.to_string()), out)),
        leaf => out.push((prefix.to_string(), leaf.clone())),
    }
}

/// `s` as one CSV field (quoted when it holds a comma, a quote or a line break).
fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// A topic as a table: one row per message, `log_time` (s) first, then every leaf
/// of the message (a field a message lacks is empty in its row).
#[derive(Debug, Clone, Default)]
pub struct Table {
    /// Column names in order of first appearance.
    pub columns: Vec<String>,
    /// Rows: one value per column (null where the message had none).
    pub rows: Vec<Vec<serde_json::Value>>,
}

impl Table {
    /// Every message of `topic` in the log `files`.
    pub fn of_topic(files: &[PathBuf], topic: &str) -> Result<Self> {
        let mut table = Self::default();
        let mut index = std::collections::HashMap::new();
        let mut seen = false;
        for file in files {
            let info = read_log_with(file, |t| t == topic)?;
            seen |= info.counts.contains_key(topic);
            for (_, t, v) in &info.messages {
                let mut leaves = vec![("log_time".to_string(), serde_json::Value::from(*t))];
                flatten(v, "", &mut leaves);
                let mut row = vec![serde_json::Value::Null; table.columns.len()];
                for (c, value) in leaves {
                    let k = *index.entry(c.clone()).or_insert_with(|| {
                        table.columns.push(c);
                        table.columns.len() - 1
                    });
                    if k >= row.len() {
                        row.resize(k + 1, serde_json::Value::Null);
                    }
                    row[k] = value;
                }
                table.rows.push(row);
            }
        }
        if !seen {
            bail!("the log has no topic `{topic}` (`advice log info` lists its channels)");
        }
        let n = table.columns.len();
        for row in &mut table.rows {
            row.resize(n, serde_json::Value::Null);
        }
        Ok(table)
    }

    fn write_csv(&self, path: &Path) -> std::io::Result<()> {
        use std::io::Write;
        let mut w = std::io::BufWriter::new(std::fs::File::create(path)?);
        writeln!(w, "{}", self.columns.join(","))?;
        for row in &self.rows {
            let line: Vec<String> = row
                .iter()
                .map(|v| match v {
                    serde_json::Value::Null => String::new(),
                    serde_json::Value::String(s) => csv_field(s),
                    other => other.to_string(),
                })
                .collect();
            writeln!(w, "{}", line.join(","))?;
        }
        w.flush()
    }

    /// The Parquet type of column `k`: booleans, integers (u64 as INT64 with an unsigned
    /// annotation), doubles, or text for anything else (a column that mixes kinds).
    fn kind(&self, k: usize) -> Kind {
        let mut kind = None;
        for row in &self.rows {
            let this = match &row[k] {
                serde_json::Value::Null => continue,
                serde_json::Value::Bool(_) => Kind::Bool,
                serde_json::Value::Number(n) if n.is_u64() => Kind::U64,
                serde_json::Value::Number(n) if n.is_i64() => Kind::I64,
                serde_json::Value::Number(_) => Kind::F64,
                _ => Kind::Text,
            };
            kind = Some(match (kind, this) {
                (None, t) => t,
                (Some(a), b) if a == b => a,
                (Some(Kind::U64 | Kind::I64 | Kind::F64), Kind::U64 | Kind::I64 | Kind::F64) => {
                    Kind::F64
                }
                _ => Kind::Text,
            });
        }
        kind.unwrap_or(Kind::F64)
    }

    fn write_parquet(&self, path: &Path) -> std::result::Result<(), String> {
        use parquet::basic::{Compression, LogicalType, Repetition, Type as Physical, ZstdLevel};
        use parquet::data_type::{BoolType, ByteArray, ByteArrayType, DoubleType, Int64Type};
        use parquet::file::properties::WriterProperties;
        use parquet::file::writer::SerializedFileWriter;
        use parquet::schema::types::Type;
        use std::sync::Arc;
        let e = |e: parquet::errors::ParquetError| e.to_string();
        let kinds: Vec<Kind> = (0..self.columns.len()).map(|k| self.kind(k)).collect();
        let fields = self
            .columns
            .iter()
            .zip(&kinds)
            .map(|(name, kind)| {
                let (physical, logical) = match kind {
                    Kind::Bool => (Physical::BOOLEAN, None),
                    Kind::U64 => (
                        Physical::INT64,
                        Some(LogicalType::Integer(parquet::basic::IntType {
                            bit_width: 64,
                            is_signed: false,
                        })),
                    ),
                    Kind::I64 => (Physical::INT64, None),
                    Kind::F64 => (Physical::DOUBLE, None),
                    Kind::Text => (Physical::BYTE_ARRAY, Some(LogicalType::String)),
                };
                Type::primitive_type_builder(name, physical)
                    .with_repetition(Repetition::OPTIONAL)
                    .with_logical_type(logical)
                    .build()
                    .map(Arc::new)
            })
            .collect::<std::result::Result<Vec<_>, _>>()
            .map_err(e)?;
        let schema = Type::group_type_builder("schema")
            .with_fields(fields)
            .build()
            .map_err(e)?;
        let props = WriterProperties::builder()
            .set_compression(Compression::ZSTD(ZstdLevel::default()))
            .build();
        let file = std::fs::File::create(path).map_err(|e| e.to_string())?;
        let mut writer =
            SerializedFileWriter::new(file, Arc::new(schema), Arc::new(props)).map_err(e)?;
        for rows in self.rows.chunks(65_536) {
            let mut group = writer.next_row_group().map_err(e)?;
            let mut k = 0;
            while let Some(mut column) = group.next_column().map_err(e)? {
                let cells = rows.iter().map(|r| &r[k]);
                let levels: Vec<i16> = cells.clone().map(|v| i16::from(!v.is_null())).collect();
                let present = cells.filter(|v| !v.is_null());
                match kinds[k] {
                    Kind::Bool => {
                        let v: Vec<bool> = present.map(|v| v.as_bool().unwrap_or(false)).collect();
                        column
                            .typed::<BoolType>()
                            .write_batch(&v, Some(&levels), None)
                    }
                    Kind::U64 => {
                        // Stored as the same 64 bits (the column is annotated unsigned).
                        let v: Vec<i64> = present
                            .map(|v| v.as_u64().unwrap_or(0).cast_signed())
                            .collect();
                        column
                            .typed::<Int64Type>()
                            .write_batch(&v, Some(&levels), None)
                    }
                    Kind::I64 => {
                        let v: Vec<i64> = present.map(|v| v.as_i64().unwrap_or(0)).collect();
                        column
                            .typed::<Int64Type>()
                            .write_batch(&v, Some(&levels), None)
                    }
                    Kind::F64 => {
                        let v: Vec<f64> = present.map(|v| v.as_f64().unwrap_or(f64::NAN)).collect();
                        column
                            .typed::<DoubleType>()
                            .write_batch(&v, Some(&levels), None)
                    }
                    Kind::Text => {
                        let v: Vec<ByteArray> = present
                            .map(|v| match v {
                                serde_json::Value::String(s) => ByteArray::from(s.as_str()),
                                other => ByteArray::from(other.to_string().as_str()),
                            })
                            .collect();
                        column
                            .typed::<ByteArrayType>()
                            .write_batch(&v, Some(&levels), None)
                    }
                }
                .map_err(e)?;
                column.close().map_err(e)?;
                k += 1;
            }
            group.close().map_err(e)?;
        }
        writer.close().map_err(e)?;
        Ok(())
    }
}

/// A Parquet column's type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Bool,
    U64,
    I64,
    F64,
    Text,
}

/// The formats `advice log export` writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// Comma-separated text, a header line first.
    Csv,
    /// Apache Parquet (zstd), one typed column per field.
    Parquet,
}

impl std::str::FromStr for Format {
    type Err = anyhow::Error;

    fn from_str(s: &str) -> Result<Self> {
        match s {
            "csv" => Ok(Self::Csv),
            "parquet" => Ok(Self::Parquet),
            other => bail!("--format {other}: the formats are csv and parquet"),
        }
    }
}

/// Writes every message of `topic` as one row (`log_time` first, then the message's fields
/// flattened: `q.0` ... `q.6`), so pandas and polars read it directly. Written beside `out`
/// and renamed: a failure leaves no partial file. Returns the rows written.
pub fn export(files: &[PathBuf], topic: &str, format: Format, out: &Path) -> Result<usize> {
    let table = Table::of_topic(files, topic)?;
    let name = out
        .file_name()
        .context("--out needs a file name")?
        .to_string_lossy();
    let part = out.with_file_name(format!("{name}.part"));
    let written = match format {
        Format::Csv => table.write_csv(&part).map_err(|e| e.to_string()),
        Format::Parquet => table.write_parquet(&part),
    };
    if let Err(e) = written.and_then(|()| std::fs::rename(&part, out).map_err(|e| e.to_string())) {
        let _ = std::fs::remove_file(&part);
        bail!("writing {}: {e}", out.display());
    }
    Ok(table.rows.len())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn field_paths_reach_into_objects_and_arrays() {
        let v = serde_json::json!({"ee_position": [0.1, 0.2, 0.3], "return": -3.0, "a": {"b": [1, [2, 5]]}});
        assert_eq!(field(&v, "ee_position.2"), Some(0.3));
        assert_eq!(field(&v, "return"), Some(-3.0));
        assert_eq!(field(&v, "a.b.1.1"), Some(5.0));
        assert_eq!(field(&v, "ee_position.7"), None);
        assert_eq!(field(&v, "nope"), None);
    }

    #[test]
    fn messages_flatten_to_columns() {
        let v =
            serde_json::json!({"q": [1.0, 2.5], "reason": "a, \"b\"", "first": null, "ok": true});
        let mut out = Vec::new();
        flatten(&v, "", &mut out);
        let get = |k: &str| out.iter().find(|(c, _)| c == k).map(|(_, v)| v.clone());
        assert_eq!(get("q.1"), Some(serde_json::json!(2.5)));
        assert_eq!(get("reason"), Some(serde_json::json!("a, \"b\"")));
        assert_eq!(get("first"), Some(serde_json::Value::Null));
        assert_eq!(get("ok"), Some(serde_json::json!(true)));
        assert_eq!(csv_field("a, \"b\""), "\"a, \"\"b\"\"\"");
    }
}

/// One policy step of a replayed episode.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ReplayStep {
    /// Policy step within the episode.
    pub step: u64,
    /// TCP distance between the log and the replay at the last logged tick of the step (m).
    pub distance: f64,
    /// Largest TCP distance over the logged ticks of the step (m).
    pub max_distance: f64,
}

/// `advice log replay`: re-runs the commands of training episode `episode` (or evaluation
/// episode `episode` of the first evaluation with `eval`) of the log in `files` on the
/// simulated arm, from the same start state (the episode's reset, from the run's own config
/// in the log), and compares the TCP with the logged one at every logged tick.
///
/// The actions of a training episode come from its transitions and go through the task's
/// command map and the safety filter as in the loop; an evaluation episode has no
/// transitions, so its logged desired twists are used (no gripper: pick and place evaluations
/// are not replayed exactly).
pub fn replay(files: &[PathBuf], episode: u64, eval: bool) -> Result<Vec<ReplayStep>> {
    use advice_drivers::{ArmCommand, ArmDriver, SimArm};
    use advice_policy::Rng;

    let topic = if eval {
        "/control/eval_episode"
    } else {
        "/control/episode"
    };
    // The file set (one process's) that holds the episode's record.
    let mut found = None;
    for file in files {
        let info = read_log_with(file, |t| t == topic)?;
        if let Some((_, end, v)) = info
            .messages
            .iter()
            .find(|(_, _, v)| v["episode"].as_u64() == Some(episode))
        {
            found = Some((file.clone(), info.meta.clone(), v.clone(), *end));
            break;
        }
    }
    let Some((file, meta, record, end)) = found else {
        bail!(
            "no {} episode {episode} in {}",
            if eval { "evaluation" } else { "training" },
            files
                .first()
                .map_or(String::new(), |f| f.display().to_string())
        );
    };
    let start = record["start"]
        .as_f64()
        .with_context(|| format!("{}: episode {episode} has no start time", file.display()))?;
    let text = meta
        .get("config")
        .with_context(|| format!("{}: the log carries no config", file.display()))?;
    let preset = meta.get("task").map_or("peg_insertion", String::as_str);
    let config =
        crate::cli::config::from_snapshot(preset, text, &format!("the log {}", file.display()))?;
    // That process's files: the base and its rotations (the record's file and its neighbours).
    let segment: Vec<PathBuf> = crate::log::log_segments(file.parent().unwrap_or(Path::new(".")))
        .ok()
        .and_then(|segments| segments.into_iter().find(|s| s.contains(&file)))
        .unwrap_or_else(|| vec![file.clone()]);
    let mut states = Vec::new();
    let mut actions = Vec::new();
    let mut desired = Vec::new();
    for f in &segment {
        let info = read_log_with(f, |t| {
            matches!(
                t,
                "/robot/state" | "/control/transition" | "/control/command"
            )
        })?;
        for (t, log_time, v) in info.messages {
            // The records' own times (the log time is truncated to nanoseconds); ticks are a
            // millisecond apart.
            let time = v["time"].as_f64().unwrap_or(log_time);
            let in_episode = time >= start - 1e-6 && time <= end + 1e-6;
            match t.as_str() {
                "/robot/state" if in_episode => {
                    let p = field_array(&v, "ee_position");
                    states.push((v["tick"].as_u64().unwrap_or(0), time, p));
                }
                "/control/transition" if !eval && v["episode"].as_u64() == Some(episode) => {
                    actions.push(field_vec(&v, "action"));
                }
                "/control/command" if eval && time >= start - 1e-6 && time < end - 1e-6 => {
                    desired.push(field_vec(&v, "desired"));
                }
                _ => {}
            }
        }
    }
    let task = crate::tasks::Task::new(config.task.clone());
    let steps = config
        .control
        .episode_steps(config.task.episode_steps, eval);
    let n = if eval { desired.len() } else { actions.len() };
    anyhow::ensure!(
        n == steps,
        "{}: episode {episode} has {n} logged steps, the task {steps} (a log whose writer died within the episode?)",
        file.display()
    );
    // The episode's first logged tick is the one its reset happened in (the state logged
    // there is the previous episode's last); replay tick k is logged tick first + k.
    let (first, _, reset_position) = *states
        .iter()
        .find(|(_, t, _)| (t - start).abs() < 1e-6)
        .with_context(|| {
            format!(
                "{}: no state at the start of episode {episode}",
                file.display()
            )
        })?;
    let logged: std::collections::BTreeMap<u64, [f64; 3]> =
        states.iter().map(|(k, _, p)| (k - first, *p)).collect();
    let mut arm = SimArm::from_config(config.sim.clone(), task.scene())?;
    let mut rng = if eval {
        Rng::new(config.control.seed ^ crate::control::tick::EVAL_STARTS_STREAM).fork(episode)
    } else {
        Rng::new(config.control.seed).fork(episode)
    };
    arm.start()?;
    task.reset(&mut arm, &mut rng)?;
    let mut safety = crate::rt::SafetyFilter::new(config.safety.clone(), arm.period());
    let period = config.task.policy_period as usize;
    let mut out = Vec::with_capacity(steps);
    let mut twist = [0.0; 6];
    let mut tick = 0u64;
    for step in 0..steps {
        let mut max_distance = 0.0f64;
        let mut last = None;
        for k in 0..period {
            let state = arm.read()?;
            if k == 0 {
                if eval {
                    let d = &desired[step];
                    twist = std::array::from_fn(|i| d.get(i).copied().unwrap_or(0.0));
                } else {
                    let (command, gripper) = task.command(&actions[step], &state);
                    if let ArmCommand::CartesianVelocity(t) = command {
                        twist = t;
                    }
                    if let Some(g) = gripper {
                        let _ = arm.gripper(&g);
                    }
                }
            }
            // In the reset tick the loop filters with the position it read before the reset.
            let position = if tick == 0 {
                reset_position
            } else {
                state.ee_position
            };
            let (filtered, _) = safety.filter(&twist, &position);
            arm.command(&ArmCommand::CartesianVelocity(filtered))?;
            tick += 1;
            if let Some(p) = logged.get(&tick) {
                // The log holds the TCP as f32 (a log from before the protobuf encoding: f64,
                // which rounding both sides alike leaves at 0 for an exact replay).
                let now = arm.read()?.ee_position.map(|x| f64::from(x as f32));
                let p = p.map(|x| f64::from(x as f32));
                let d = (0..3).map(|i| (now[i] - p[i]).powi(2)).sum::<f64>().sqrt();
                max_distance = max_distance.max(d);
                last = Some(d);
            }
        }
        out.push(ReplayStep {
            step: step as u64,
            distance: last.unwrap_or(f64::NAN),
            max_distance,
        });
    }
    Ok(out)
}

fn field_vec(v: &serde_json::Value, key: &str) -> Vec<f64> {
    v[key]
        .as_array()
        .map(|a| a.iter().map(|x| x.as_f64().unwrap_or(f64::NAN)).collect())
        .unwrap_or_default()
}

fn field_array(v: &serde_json::Value, key: &str) -> [f64; 3] {
    let x = field_vec(v, key);
    std::array::from_fn(|i| x.get(i).copied().unwrap_or(f64::NAN))
}
