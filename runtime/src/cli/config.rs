//! Configuration: TOML into typed structs, `--set key.path=value` overrides, validation.
//!
//! Every run starts from the embedded config of its task (`configs/<task>.toml`, all fields
//! written out), merges the user's file over it, then applies `--set` overrides in order. A key
//! that the embedded config does not have is refused, naming the key, where it came from and
//! the keys that do exist; a value of the wrong type or out of range is refused with the
//! allowed range.

use std::path::{Path, PathBuf};

use advice_drivers::{SimConfig, SimRobotConfig};
use serde::{Deserialize, Serialize};
use toml::{Table, Value};

use super::train::settings::TrainConfig;
use crate::bridge::{BridgeConfig, BridgeSetup, Side};
use crate::control::{ClockKind, ControlConfig, ControlSetup, DriverConfig, DriverKind};
use crate::learn::potential::{PotentialConfig, PotentialSetup};
use crate::learn::{LearnConfig, LearnSetup};
use crate::log::LogConfig;
use crate::rt::{RealtimeConfig, SafetyConfig};
use crate::tasks::demo::DemoSetup;
use crate::tasks::{ExpertConfig, ExpertKind, RewardKind, TaskConfig, TaskKind};

/// Tasks with an embedded default config: (name, TOML).
pub const TASKS: [(&str, &str); 4] = [
    (
        "peg_insertion",
        include_str!("../../../configs/peg_insertion.toml"),
    ),
    (
        "pick_and_place",
        include_str!("../../../configs/pick_and_place.toml"),
    ),
    ("peg2d", include_str!("../../../configs/peg2d.toml")),
    (
        "peg_insertion_real",
        include_str!("../../../configs/peg_insertion_real.toml"),
    ),
];

/// What went wrong with a config.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The config file could not be read.
    #[error("cannot read config {path}: {error}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        error: std::io::Error,
    },
    /// The file is not valid TOML.
    #[error("{origin}: not valid TOML: {message}")]
    Toml {
        /// File name or `--set ...`.
        origin: String,
        /// Parser message, with line and column.
        message: String,
    },
    /// No embedded config has this task name.
    #[error(
        "unknown task `{0}` (known tasks: peg_insertion, pick_and_place, peg2d, peg_insertion_real)"
    )]
    UnknownTask(String),
    /// A key that no config field has.
    #[error("{origin}: unknown key `{key}` (known keys here: {known})")]
    UnknownKey {
        /// File name or `--set ...`.
        origin: String,
        /// Full dotted key.
        key: String,
        /// The keys at that level.
        known: String,
    },
    /// A value of the wrong type.
    #[error("{origin}: `{key}` must be {expected}, got `{found}`")]
    Type {
        /// File name or `--set ...`.
        origin: String,
        /// Full dotted key.
        key: String,
        /// The type the field has.
        expected: &'static str,
        /// The value given.
        found: String,
    },
    /// A `--set` argument without `=`.
    #[error("--set `{0}`: expected key.path=value")]
    BadSet(String),
    /// A value outside its allowed range.
    #[error("config field `{key}` = {value} is out of range: allowed {allowed}")]
    OutOfRange {
        /// Full dotted key.
        key: &'static str,
        /// The value.
        value: String,
        /// The allowed range.
        allowed: String,
    },
    /// Values that are each fine but do not fit together, or fail to deserialize.
    #[error("config: {0}")]
    Invalid(String),
}

/// A whole run configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// The task: observation, action, reward, resets.
    pub task: TaskConfig,
    /// The simulated arm.
    pub sim: SimConfig,
    /// The scripted demonstrator.
    pub expert: ExpertConfig,
    /// The control process.
    pub control: ControlConfig,
    /// The safety filter.
    pub safety: SafetyConfig,
    /// Real-time scheduling of the control thread.
    pub realtime: RealtimeConfig,
    /// Which arm the control process drives.
    pub driver: DriverConfig,
    /// `advice sim-robot`: the sim arm served behind FCI.
    pub sim_robot: SimRobotConfig,
    /// The run log.
    pub log: LogConfig,
    /// The learner.
    pub learn: LearnConfig,
    /// `advice bridge`: the run's streams between hosts over Zenoh.
    pub bridge: BridgeConfig,
    /// Training of shaping potentials (`advice potential`).
    pub potential: PotentialConfig,
    /// One training run (`advice train`).
    pub train: TrainConfig,
}

impl Config {
    /// The embedded config of `task`.
    pub fn embedded(task: &str) -> Result<Self, ConfigError> {
        load(Some(task), None, &[])
    }

    /// The config as TOML text (a snapshot that `--config` reads back).
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("config serializes")
    }

    /// The sections the control process runs on, with this config as the log's snapshot.
    pub fn control_setup(&self) -> ControlSetup<'_> {
        ControlSetup {
            task: &self.task,
            sim: &self.sim,
            driver: &self.driver,
            expert: &self.expert,
            control: &self.control,
            safety: &self.safety,
            realtime: &self.realtime,
            log: &self.log,
            snapshot: self.to_toml(),
            resume: None,
        }
    }

    /// The sections the learner runs on.
    pub fn learn_setup(&self) -> LearnSetup<'_> {
        LearnSetup {
            task: &self.task,
            learn: &self.learn,
            run: &self.control.run,
            loop_cpu: self.realtime.cpu,
        }
    }

    /// The sections `advice bridge` runs on.
    pub fn bridge_setup(&self, side: Side) -> BridgeSetup<'_> {
        BridgeSetup {
            bridge: &self.bridge,
            run: &self.control.run,
            side,
        }
    }

    /// The sections demonstrations are recorded with.
    pub fn demo_setup(&self) -> DemoSetup<'_> {
        DemoSetup {
            task: &self.task,
            sim: &self.sim,
            expert: &self.expert,
            snapshot: self.to_toml(),
        }
    }

    /// The sections a potential is trained (and rolled out) with.
    pub fn potential_setup(&self) -> PotentialSetup<'_> {
        PotentialSetup {
            task: &self.task,
            sim: &self.sim,
            potential: &self.potential,
            snapshot: self.to_toml(),
        }
    }
}

fn embedded_table(task: &str) -> Result<Table, ConfigError> {
    let (_, text) = TASKS
        .iter()
        .find(|(n, _)| *n == task)
        .ok_or_else(|| ConfigError::UnknownTask(task.to_string()))?;
    text.parse::<Table>().map_err(|e| ConfigError::Toml {
        origin: format!("configs/{task}.toml"),
        message: e.to_string(),
    })
}

/// The `--set`s that derive every seed of a run from one number `seed`: the initial states and
/// exploration (`control.seed`, which also seeds recorded demonstrations), the learner
/// (`learn.td3.seed`), and both potentials. `advice experiment` seeds its runs the same way.
pub fn seed_sets(seed: u64) -> Vec<String> {
    vec![
        format!("control.seed={seed}"),
        format!("learn.td3.seed={seed}"),
        format!("potential.gan.seed={seed}"),
        format!("potential.flow.seed={seed}"),
    ]
}

/// Resolves a config: the embedded one of `task` (or of the file's `preset`, default
/// `peg_insertion`), the file merged over it, then each `key.path=value` of `sets`.
/// A config written by an earlier build (a log's or a run folder's snapshot, as text) over
/// `task`'s embedded config: settings added since take their defaults.
pub fn from_snapshot(task: &str, text: &str, origin: &str) -> Result<Config, ConfigError> {
    let mut table = text.parse::<Table>().map_err(|e| ConfigError::Toml {
        origin: origin.to_string(),
        message: e.to_string(),
    })?;
    table.remove("preset");
    let mut merged = embedded_table(task)?;
    merge(&mut merged, table, "", origin)?;
    resolve(&merged, &format!("the config of {origin}"))
}

/// The config a merged table holds, validated. Deserialised from the table's text so that an
/// error shows the offending line; `what` names it in the error.
fn resolve(merged: &Table, what: &str) -> Result<Config, ConfigError> {
    let text = toml::to_string(merged).expect("a TOML table serializes");
    let config: Config = toml::from_str(&text)
        .map_err(|e: toml::de::Error| ConfigError::Invalid(format!("in {what}: {e}")))?;
    config.validate()?;
    Ok(config)
}

pub fn load(
    task: Option<&str>,
    file: Option<&Path>,
    sets: &[String],
) -> Result<Config, ConfigError> {
    let user = match file {
        Some(path) => {
            let text = std::fs::read_to_string(path).map_err(|error| ConfigError::Io {
                path: path.to_path_buf(),
                error,
            })?;
            let table = text.parse::<Table>().map_err(|e| ConfigError::Toml {
                origin: path.display().to_string(),
                message: e.to_string(),
            })?;
            Some((path.display().to_string(), table))
        }
        None => None,
    };
    let preset = user
        .as_ref()
        .and_then(|(_, t)| t.get("preset"))
        .map(|v| v.as_str().map(str::to_string));
    let name = match (task, preset) {
        (_, Some(None)) => {
            return Err(ConfigError::Invalid(
                "`preset` must be a task name string".into(),
            ));
        }
        (Some(t), Some(Some(p))) if t != p => {
            return Err(ConfigError::Invalid(format!(
                "--task {t} conflicts with preset = \"{p}\" in the config file"
            )));
        }
        (Some(t), _) => t.to_string(),
        (None, Some(Some(p))) => p,
        (None, None) => "peg_insertion".to_string(),
    };
    let mut merged = embedded_table(&name)?;
    if let Some((origin, mut table)) = user {
        table.remove("preset");
        merge(&mut merged, table, "", &origin)?;
    }
    for set in sets {
        apply_set(&mut merged, set)?;
    }
    resolve(&merged, "the resolved config")
}

fn type_name(v: &Value) -> &'static str {
    match v {
        Value::String(_) => "a string",
        Value::Integer(_) => "an integer",
        Value::Float(_) => "a number",
        Value::Boolean(_) => "true or false",
        Value::Datetime(_) => "a date",
        Value::Array(_) => "an array",
        Value::Table(_) => "a table",
    }
}

/// `new` converted to the type of `old`, if they are compatible.
fn coerce(old: &Value, new: Value) -> Option<Value> {
    match (old, new) {
        (Value::Float(_), Value::Integer(i)) => Some(Value::Float(i as f64)),
        (Value::Array(o), Value::Array(n)) if o.len() == n.len() => o
            .iter()
            .zip(n)
            .map(|(o, n)| coerce(o, n))
            .collect::<Option<Vec<_>>>()
            .map(Value::Array),
        // A list of another length (e.g. hidden layer widths): every item must fit the type
        // of the items there; fixed-size fields refuse a wrong length when deserialised.
        (Value::Array(o), Value::Array(n)) if !o.is_empty() => n
            .into_iter()
            .map(|n| coerce(&o[0], n))
            .collect::<Option<Vec<_>>>()
            .map(Value::Array),
        // An empty list (e.g. endpoints) takes any list; its items' type is checked when
        // deserialised.
        (Value::Array(o), Value::Array(n)) if o.is_empty() => Some(Value::Array(n)),
        (Value::Array(_), _) | (Value::Table(_), _) => None,
        (o, n) if std::mem::discriminant(o) == std::mem::discriminant(&n) => Some(n),
        _ => None,
    }
}

fn known_keys(table: &Table) -> String {
    table
        .keys()
        .map(String::as_str)
        .collect::<Vec<_>>()
        .join(", ")
}

fn merge(base: &mut Table, user: Table, prefix: &str, origin: &str) -> Result<(), ConfigError> {
    for (key, value) in user {
        let full = if prefix.is_empty() {
            key.clone()
        } else {
            format!("{prefix}.{key}")
        };
        let known = known_keys(base);
        let Some(slot) = base.get_mut(&key) else {
            return Err(ConfigError::UnknownKey {
                origin: origin.to_string(),
                key: full,
                known,
            });
        };
        match (slot, value) {
            (Value::Table(b), Value::Table(u)) => merge(b, u, &full, origin)?,
            (slot, value) => {
                let found = value.to_string();
                *slot = coerce(slot, value).ok_or_else(|| ConfigError::Type {
                    origin: origin.to_string(),
                    key: full,
                    expected: type_name(slot),
                    found,
                })?;
            }
        }
    }
    Ok(())
}

fn apply_set(table: &mut Table, set: &str) -> Result<(), ConfigError> {
    let (key, raw) = set
        .split_once('=')
        .ok_or_else(|| ConfigError::BadSet(set.to_string()))?;
    let key = key.trim();
    let origin = format!("--set {set}");
    // A TOML value, or else a bare word taken as a string.
    let value = format!("v = {raw}")
        .parse::<Table>()
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| Value::String(raw.trim().to_string()));
    let mut nested = Table::new();
    let mut parts: Vec<&str> = key.split('.').collect();
    let last = parts.pop().unwrap_or_default();
    let mut leaf = Table::new();
    leaf.insert(last.to_string(), value);
    let mut value = Value::Table(leaf);
    while let Some(part) = parts.pop() {
        let mut t = Table::new();
        t.insert(part.to_string(), value);
        value = Value::Table(t);
    }
    if let Value::Table(t) = value {
        nested = t;
    }
    merge(table, nested, "", &origin)
}

/// Checks `lo <= value <= hi`.
/// Hidden layer widths: one or more, each in [1, 4096].
fn widths(key: &str, hidden: &[usize]) -> Result<(), ConfigError> {
    if hidden.is_empty() || hidden.iter().any(|&h| h == 0 || h > 4096) {
        return Err(ConfigError::Invalid(format!(
            "`{key}` = {hidden:?}: one or more widths in [1, 4096]"
        )));
    }
    Ok(())
}

fn range<T: PartialOrd + std::fmt::Display>(
    key: &'static str,
    value: T,
    lo: T,
    hi: T,
) -> Result<(), ConfigError> {
    if value >= lo && value <= hi {
        Ok(())
    } else {
        Err(ConfigError::OutOfRange {
            key,
            value: value.to_string(),
            allowed: format!("[{lo}, {hi}]"),
        })
    }
}

fn ordered(key: &str, low: &[f64], high: &[f64]) -> Result<(), ConfigError> {
    if low.iter().zip(high).all(|(l, h)| l <= h) {
        Ok(())
    } else {
        Err(ConfigError::Invalid(format!(
            "`{key}`: every low corner must be <= the high corner ({low:?} vs {high:?})"
        )))
    }
}

/// A demonstrations' box `key` (`expert.start_low/start_high` or `expert.object_low/...`):
/// both corners empty (the task's box), or both of the task's dimension, ordered, inside the
/// task's box `within`.
fn demo_box(
    key: &str,
    low: &[f64],
    high: &[f64],
    within: (&[f64], &[f64]),
) -> Result<(), ConfigError> {
    if low.is_empty() && high.is_empty() {
        return Ok(());
    }
    let n = within.0.len();
    if low.len() != n || high.len() != n {
        return Err(ConfigError::Invalid(format!(
            "`{key}` = {low:?} / {high:?}: want both corners with {n} numbers, or both empty (the task's box)"
        )));
    }
    ordered(key, low, high)?;
    let inside = (0..n).all(|i| low[i] >= within.0[i] && high[i] <= within.1[i]);
    if !inside {
        return Err(ConfigError::Invalid(format!(
            "`{key}` = {low:?} / {high:?}: the demonstrations' box must lie inside the task's ({:?} / {:?})",
            within.0, within.1
        )));
    }
    Ok(())
}

impl Config {
    /// Checks every field against its allowed range, and fields against each other.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let t = &self.task;
        range("task.episode_steps", t.episode_steps, 1, 100_000)?;
        range("task.policy_period", t.policy_period, 1, 10_000)?;
        range("task.max_speed", t.max_speed, 0.001, 1.7)?;
        range("task.min_start_distance", t.min_start_distance, 0.0, 1.0)?;
        range("task.above_hole_height", t.above_hole_height, 0.0, 0.5)?;
        range("task.fine_offset", t.fine_offset, 0.0, 0.1)?;
        if t.fine_offset > 0.0 && t.kind == TaskKind::PickAndPlace {
            return Err(ConfigError::Invalid(
                "task.fine_offset with task.kind = \"pick_and_place\": it resolves the peg tip's offset from the hole; set it to 0".into(),
            ));
        }
        ordered("task.start_low/start_high", &t.start_low, &t.start_high)?;
        ordered(
            "task.workspace_low/workspace_high",
            &t.workspace_low,
            &t.workspace_high,
        )?;
        range("task.peg.peg_side", t.peg.peg_side, 0.005, 0.1)?;
        range("task.peg.peg_length", t.peg.peg_length, 0.01, 0.3)?;
        range(
            "task.peg.peg_protrusion",
            t.peg.peg_protrusion,
            0.0,
            t.peg.peg_length,
        )?;
        range("task.peg.clearance", t.peg.clearance, 0.0, 0.02)?;
        range("task.peg.hole_depth", t.peg.hole_depth, 0.005, 0.3)?;
        range(
            "task.peg.fixture_side",
            t.peg.fixture_side,
            2.0 * t.peg.hole_half() + 0.01,
            1.0,
        )?;
        range("task.peg.friction", t.peg.friction, 0.0, 2.0)?;
        range(
            "task.pick.success_distance",
            t.pick.success_distance,
            0.001,
            0.5,
        )?;
        range(
            "task.pick.min_goal_distance",
            t.pick.min_goal_distance,
            0.0,
            1.0,
        )?;
        ordered(
            "task.pick.object_low/object_high",
            &t.pick.object_low,
            &t.pick.object_high,
        )?;
        range(
            "task.pick.scene.object_side",
            t.pick.scene.object_side,
            0.01,
            0.075,
        )?;
        range(
            "task.pick.scene.object_mass",
            t.pick.scene.object_mass,
            0.001,
            3.0,
        )?;
        range("task.pick.scene.friction", t.pick.scene.friction, 0.0, 2.0)?;
        if t.reward == RewardKind::Real && t.kind == TaskKind::PickAndPlace {
            return Err(ConfigError::Invalid(
                "`task.reward = \"real\"` is defined for the peg tasks only".into(),
            ));
        }
        let s = &self.sim;
        range("sim.dt", s.dt, 1e-4, 0.01)?;
        range("sim.solver_iterations", s.solver_iterations, 1, 50)?;
        range(
            "sim.contact_natural_frequency",
            s.contact_natural_frequency,
            1.0,
            1000.0,
        )?;
        range(
            "sim.allowed_linear_error",
            s.allowed_linear_error,
            0.0,
            0.01,
        )?;
        range("sim.prediction_distance", s.prediction_distance, 0.0, 0.1)?;
        range(
            "sim.stabilization_iterations",
            s.stabilization_iterations,
            0,
            10,
        )?;
        range("sim.pgs_iterations", s.pgs_iterations, 1, 20)?;
        range("sim.motor_stiffness", s.motor_stiffness, 1.0, 1e10)?;
        range("sim.motor_damping", s.motor_damping, 0.0, 1e10)?;
        range("sim.max_joint_lag", s.max_joint_lag, 1e-4, 1.0)?;
        range("sim.cartesian_gain", s.cartesian_gain, 0.0, 1000.0)?;
        range("sim.ik_damping", s.ik_damping, 1e-6, 1.0)?;
        range("sim.posture_gain", s.posture_gain, 0.0, 100.0)?;
        range("sim.max_finger_force", s.max_finger_force, 0.0, 140.0)?;
        range("potential.ensemble", self.potential.ensemble, 1, 32)?;
        range(
            "potential.rest_steps",
            self.potential.rest_steps,
            -1,
            100_000,
        )?;
        range(
            "potential.successful_share",
            self.potential.successful_share,
            0.0,
            0.95,
        )?;
        if self.potential.successful_share > 0.0 && self.potential.successful_only {
            return Err(ConfigError::Invalid(
                "potential.successful_share weights the successful demonstrations among every one; with potential.successful_only = true there are no others: set one of the two".into(),
            ));
        }
        let columns = &self.potential.observation;
        if !columns.is_empty() {
            let obs_dim = crate::tasks::Task::new(self.task.clone()).obs_dim();
            crate::learn::potential::check_columns(columns, obs_dim)
                .map_err(|e| ConfigError::Invalid(format!("potential.observation: {e:#}")))?;
        }
        let e = &self.expert;
        range("expert.noise", e.noise, 0.0, 2.0)?;
        range("expert.gain", e.gain, 0.1, 100.0)?;
        range("expert.lift_height", e.lift_height, 0.0, 0.5)?;
        range("expert.push_away", e.push_away, 0.0, 1.0)?;
        range(
            "train.actors",
            self.train.actors,
            1,
            crate::ipc::MAX_ACTORS as u32,
        )?;
        range("expert.fail_share", e.fail_share, 0.0, 1.0)?;
        range("expert.miss_offset", e.miss_offset, 0.0, 0.2)?;
        range("expert.align_tolerance", e.align_tolerance, 0.0, 0.05)?;
        demo_box(
            "expert.start_low/start_high",
            &e.start_low,
            &e.start_high,
            (&t.start_low, &t.start_high),
        )?;
        demo_box(
            "expert.object_low/object_high",
            &e.object_low,
            &e.object_high,
            (&t.pick.object_low, &t.pick.object_high),
        )?;
        if !e.object_low.is_empty() && t.kind != TaskKind::PickAndPlace {
            return Err(ConfigError::Invalid(
                "`expert.object_low/object_high` with a peg task: only pick and place places an object; leave them empty".into(),
            ));
        }
        let c = &self.control;
        range(
            "control.actor_id",
            c.actor_id,
            0,
            crate::ipc::MAX_ACTORS as u32 - 1,
        )?;
        range("control.exploration_noise", c.exploration_noise, 0.0, 2.0)?;
        range(
            "control.train_episode_steps",
            c.train_episode_steps,
            0,
            100_000,
        )?;
        range("control.noise_correlation", c.noise_correlation, 0.0, 0.999)?;
        range(
            "control.exploration_after_success",
            c.exploration_after_success,
            0.0,
            1.0,
        )?;
        range(
            "control.random_action_probability",
            c.random_action_probability,
            0.0,
            1.0,
        )?;
        range(
            "control.lockstep_timeout",
            c.lockstep_timeout,
            0.001,
            86_400.0,
        )?;
        range(
            "control.max_consecutive_misses",
            c.max_consecutive_misses,
            1,
            1000,
        )?;
        range("control.duration", c.duration, 0.0, 1e7)?;
        range("control.eval_noise", c.eval_noise, 0.0, 2.0)?;
        if c.eval_every > 0 && c.eval_episodes == 0 {
            return Err(ConfigError::Invalid(
                "`control.eval_every` > 0 needs `control.eval_episodes` >= 1".into(),
            ));
        }
        if c.run.is_empty()
            || !c
                .run
                .chars()
                .all(|ch| ch.is_ascii_alphanumeric() || ch == '-' || ch == '_')
        {
            return Err(ConfigError::Invalid(format!(
                "`control.run` = \"{}\" must be a non-empty name of letters, digits, '-' and '_'",
                c.run
            )));
        }
        if c.lockstep_episodes > 0 && c.clock == ClockKind::Wall {
            return Err(ConfigError::Invalid("`control.lockstep_episodes` needs `control.clock = \"sim\"`: in wall time the loop never waits".into()));
        }
        if c.lockstep_episodes > 0 && !c.ipc {
            return Err(ConfigError::Invalid("`control.lockstep_episodes` needs `control.ipc = true`: without iceoryx2 no learner can send the weights the loop would wait for (set `control.lockstep_episodes = 0` to run an actor on its own)".into()));
        }
        self.safety.validate().map_err(ConfigError::Invalid)?;
        let f = &self.driver.fci;
        range("driver.fci.lost_after", f.lost_after, 0.002, 10.0)?;
        range("driver.fci.cutoff_frequency", f.cutoff_frequency, 1.0, 1e6)?;
        range("driver.fci.timeout", f.timeout, 0.01, 60.0)?;
        if ![0, 5, 10].contains(&f.version) {
            return Err(ConfigError::Invalid(format!(
                "`driver.fci.version` = {}: 10 (FR3), 5 (Panda) or 0 (ask the robot)",
                f.version
            )));
        }
        if self.driver.kind == DriverKind::Fci && c.clock != ClockKind::Wall {
            return Err(ConfigError::Invalid(
                "`driver.kind = \"fci\"` needs `control.clock = \"wall\"`: a robot runs in real time (its state stream paces the loop)".into(),
            ));
        }
        let r = &self.sim_robot;
        if ![5, 10].contains(&r.version) {
            return Err(ConfigError::Invalid(format!(
                "`sim_robot.version` = {}: 10 (an FR3) or 5 (a Panda)",
                r.version
            )));
        }
        range(
            "sim_robot.faults.command_loss",
            r.faults.command_loss,
            0.0,
            1.0,
        )?;
        range(
            "sim_robot.faults.state_delay_us",
            r.faults.state_delay_us,
            0,
            5_000,
        )?;
        range(
            "sim_robot.faults.state_jitter_us",
            r.faults.state_jitter_us,
            0,
            5_000,
        )?;
        range("realtime.fifo_priority", self.realtime.fifo_priority, 0, 99)?;
        range("realtime.cpu", self.realtime.cpu, -1, 1023)?;
        range("realtime.spin_us", self.realtime.spin_us, 0, 900)?;
        let l = &self.log;
        range("log.channel_capacity", l.channel_capacity, 16, 10_000_000)?;
        range("log.flush_seconds", l.flush_seconds, 0.01, 3600.0)?;
        range("log.rotate_bytes", l.rotate_bytes, 1 << 16, 1 << 40)?;
        range("log.state_every", l.state_every, 1, 1_000_000)?;
        range("log.tf_every", l.tf_every, 1, 1_000_000)?;
        range("log.timing_every", l.timing_every, 1, 100_000_000)?;
        range("log.live_hz", l.live_hz, 0.1, 1000.0)?;
        if !l.live.is_empty()
            && let Err(e) = crate::log::parse_live_address(&l.live)
        {
            return Err(ConfigError::Invalid(format!(
                "log.live = \"{}\": {e}",
                l.live
            )));
        }
        self.bridge.validate().map_err(ConfigError::Invalid)?;
        range(
            "learn.demo_rest_steps",
            self.learn.demo_rest_steps,
            -1,
            100_000,
        )?;
        let g = &self.learn.gail;
        widths("learn.gail.hidden", &g.hidden)?;
        range("learn.gail.lr", g.lr, 1e-7, 1.0)?;
        range("learn.gail.batch_size", g.batch_size, 1, 100_000)?;
        let td3 = &self.learn.td3;
        widths("learn.td3.hidden", &td3.hidden)?;
        range("learn.td3.actor_lr", td3.actor_lr, 1e-7, 1.0)?;
        range("learn.td3.critic_lr", td3.critic_lr, 1e-7, 1.0)?;
        range("learn.td3.batch_size", td3.batch_size, 1, 65_536)?;
        range("learn.td3.demo_batch_size", td3.demo_batch_size, 0, 65_536)?;
        range("learn.td3.gamma", td3.gamma, 0.0, 1.0)?;
        range("learn.td3.tau", td3.tau, 0.0, 1.0)?;
        range("learn.td3.policy_delay", td3.policy_delay, 1, 100)?;
        range("learn.td3.target_noise", td3.target_noise, 0.0, 2.0)?;
        range("learn.td3.noise_clip", td3.noise_clip, 0.0, 2.0)?;
        range("learn.td3.action_l2", td3.action_l2, 0.0, 100.0)?;
        range("learn.td3.n_step", td3.n_step, 1, 1000)?;
        let [lo, hi] = td3.reward_range;
        if !(lo.is_finite() && hi.is_finite() && lo <= hi) {
            return Err(ConfigError::Invalid(format!(
                "learn.td3.reward_range = [{lo}, {hi}]: want finite [lo, hi] with lo <= hi"
            )));
        }
        if td3.clip_targets && td3.gamma >= 1.0 {
            return Err(ConfigError::Invalid(
                "learn.td3.clip_targets with learn.td3.gamma = 1: the return has no bound; set gamma below 1".into(),
            ));
        }
        if !td3.shaped_critic && td3.critic_fade == 0 {
            return Err(ConfigError::Invalid(
                "learn.td3.shaped_critic = false with learn.td3.critic_fade = 0: the potential's weight 1 - w in the actor's objective is 0 from the first update, so it would only pretrain; set a fade".into(),
            ));
        }
        range(
            "learn.td3.greedy_candidates",
            td3.greedy_candidates,
            0,
            4096,
        )?;
        if td3.greedy_candidates > 0 && td3.critic_fade == 0 {
            return Err(ConfigError::Invalid(
                "learn.td3.greedy_candidates > 0 with learn.td3.critic_fade = 0: the pull towards the greedy action weighs 1 - w, which is 0 from the first update; set a fade".into(),
            ));
        }
        if td3.greedy_memory && td3.greedy_candidates == 0 {
            return Err(ConfigError::Invalid(
                "learn.td3.greedy_memory with learn.td3.greedy_candidates = 0: there is no search over actions to remember; set greedy_candidates".into(),
            ));
        }
        if td3.greedy_gate && td3.greedy_candidates == 0 {
            return Err(ConfigError::Invalid(
                "learn.td3.greedy_gate with learn.td3.greedy_candidates = 0: there is no search over actions to gate Phi's gradient by; set greedy_candidates".into(),
            ));
        }
        if td3.greedy_gate && td3.shaped_critic {
            return Err(ConfigError::Invalid(
                "learn.td3.greedy_gate with learn.td3.shaped_critic = true: the shaped critic's value is Q - Phi, so Phi in the actor's objective Q~ + Phi is part of Q, not advice beside it, and gating its gradient away leaves the actor climbing Q - Phi; set shaped_critic = false".into(),
            ));
        }
        if td3.fade_on_reward && td3.critic_fade == 0 {
            return Err(ConfigError::Invalid(
                "learn.td3.fade_on_reward with learn.td3.critic_fade = 0: there is no fade to start; set a fade".into(),
            ));
        }
        if td3.fade_deadline > 0 && !td3.fade_on_reward {
            return Err(ConfigError::Invalid(
                "learn.td3.fade_deadline without learn.td3.fade_on_reward: the fade already starts on its clock; set fade_on_reward = true".into(),
            ));
        }
        if td3.fade_evidence > 0 && td3.critic_fade == 0 {
            return Err(ConfigError::Invalid(
                "learn.td3.fade_evidence with learn.td3.critic_fade = 0: there is no fade to cap; set a fade".into(),
            ));
        }
        if !(td3.self_imitation.is_finite() && td3.self_imitation >= 0.0) {
            return Err(ConfigError::Invalid(format!(
                "learn.td3.self_imitation = {}: the weight of the actor's pull to its own rewarded actions must be a finite number >= 0 (0: off)",
                td3.self_imitation
            )));
        }
        if td3.self_imitation > 0.0 && td3.self_imitation_batch == 0 {
            return Err(ConfigError::Invalid(
                "learn.td3.self_imitation_batch = 0 with learn.td3.self_imitation > 0: no kept step would be drawn; set a batch of at least 1".into(),
            ));
        }
        if td3.self_imitation > 0.0 && td3.objective != advice_policy::td3::Objective::Td3 {
            return Err(ConfigError::Invalid(
                "learn.td3.self_imitation with a baseline objective (learn.td3.objective = \"bc\" or \"td3_bc\"): the pull joins the method's objective Q + Phi only; set objective = \"td3\" or self_imitation = 0".into(),
            ));
        }
        if td3.self_imitation > 0.0 && g.enabled {
            return Err(ConfigError::Invalid(
                "learn.td3.self_imitation with GAIL (train.method = \"gail\"): its steps' returns would be the task's while its critic learns the discriminator's; set self_imitation = 0".into(),
            ));
        }
        if td3.actor_ascent && td3.shaped_critic {
            return Err(ConfigError::Invalid(
                "learn.td3.actor_ascent with learn.td3.shaped_critic = true: the shaped critic's value carries -Phi, which only Phi itself cancels in the actor's objective; set shaped_critic = false".into(),
            ));
        }
        if td3.clip_targets && g.enabled {
            return Err(ConfigError::Invalid(
                "learn.td3.clip_targets with GAIL (train.method = \"gail\"): its discriminator's rewards are not the task's; set clip_targets = false".into(),
            ));
        }
        if td3.n_step > 1 && g.enabled {
            return Err(ConfigError::Invalid(
                "learn.td3.n_step > 1 with GAIL (train.method = \"gail\"): its discriminator rewards single steps; set n_step = 1".into(),
            ));
        }
        range(
            "learn.replay_capacity",
            self.learn.replay_capacity,
            1,
            100_000_000,
        )?;
        range("learn.idle_timeout", self.learn.idle_timeout, 0.1, 86_400.0)?;
        if self.learn.demo_replay && !self.train.method.needs_demos() {
            return Err(ConfigError::Invalid(format!(
                "`learn.demo_replay = true` with train.method = \"{}\", which records no demonstrations; set it false",
                self.train.method.name()
            )));
        }
        if self.sim.rigid_fingers && t.kind == TaskKind::PickAndPlace {
            return Err(ConfigError::Invalid(
                "`sim.rigid_fingers = true` with pick and place: the task grasps the cube with the fingers; set it false".into(),
            ));
        }
        if e.kind == ExpertKind::Suboptimal
            && !matches!(t.kind, TaskKind::Peg2d | TaskKind::PickAndPlace)
        {
            return Err(ConfigError::Invalid(
                "`expert.kind = \"suboptimal\"` is defined for peg2d and pick_and_place only"
                    .into(),
            ));
        }
        Ok(())
    }

    /// Seconds per policy step.
    pub fn policy_dt(&self) -> f64 {
        self.task.policy_period as f64 * self.sim.dt
    }

    /// The faster physics of docs/sim.md, at the same policy rate: 4 ms steps of four 1 ms
    /// solver substeps (the contact solver keeps its 1 ms; the arm's controller and the loop
    /// run at 250 Hz), the fixed links merged into their parents, and on the peg tasks rigid
    /// fingers. As settings, for a 10 Hz task: `sim.dt=0.004 sim.solver_iterations=4
    /// task.policy_period=25 sim.merge_fixed_links=true sim.rigid_fingers=true` (`false` on
    /// pick and place).
    pub fn use_fast_physics(&mut self) {
        let policy_dt = self.policy_dt();
        self.sim.dt = 0.004;
        self.sim.solver_iterations = 4;
        self.task.policy_period = (policy_dt / self.sim.dt).round().max(1.0) as usize;
        self.sim.merge_fixed_links = true;
        self.sim.rigid_fingers = self.task.kind != TaskKind::PickAndPlace;
    }
}
