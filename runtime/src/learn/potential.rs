//! `advice potential`: trains a shaping potential offline from a demonstration MCAP.

use std::borrow::Cow;
use std::path::Path;

use advice_policy::flow::FlowPotential;
use advice_policy::gan::GanPotential;
use advice_policy::td3::Potential;
use anyhow::{Context, Result, bail};

use advice_drivers::SimConfig;
use serde::{Deserialize, Serialize};

use crate::tasks::{TaskConfig, demo};

/// The `[potential]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PotentialConfig {
    /// Members of the ensemble: K potentials of the same kind trained with seeds `seed`,
    /// `seed + 1`, ...; `Phi` is their mean. 1: a single potential.
    #[serde(default = "one")]
    pub ensemble: usize,
    /// WGAN-GP settings.
    pub gan: advice_policy::gan::GanConfig,
    /// Masked autoregressive flow settings.
    pub flow: advice_policy::flow::FlowConfig,
    /// Steps of each demonstration kept after its first successful step
    /// ([`demo::Demos::rest_trimmed`]): the expert at rest at the goal is otherwise most of the
    /// pairs the potential is fitted to (on `peg_insertion_real` 94 of every 100). -1: every
    /// step.
    #[serde(default = "every_step")]
    pub rest_steps: i64,
    /// The observation components (indices) the potential sees; empty: every one. A
    /// demonstrator that acts on positions alone moves on with the velocity it has, so a
    /// potential that also sees the velocity can learn "go on as you move" from it, and advise
    /// a policy at rest to stay at rest (docs/learning.md).
    #[serde(default)]
    pub observation: Vec<usize>,
    /// Fit the potential to the demonstrations that reach the goal only
    /// ([`demo::Demos::successful`]); the file must hold at least one. false: every one, as
    /// the paper.
    #[serde(default)]
    pub successful_only: bool,
    /// The least share of the fitted pairs that the demonstrations reaching the goal make:
    /// their pairs are repeated a whole number of times until they do
    /// ([`demo::Demos::successful_weighted`], after `rest_steps`). 0: each pair once, as the
    /// paper. Between every demonstration and the successful ones only: the failed ones keep
    /// the potential's support, the successful ones its highest density.
    #[serde(default)]
    pub successful_share: f64,
}

fn one() -> usize {
    1
}

/// `rest_steps` that keeps every step.
pub fn every_step() -> i64 {
    -1
}

/// A `rest_steps` setting as a count; `None` for -1, every step (the config's validation
/// refuses anything below -1).
fn rest_count(rest_steps: i64) -> Option<usize> {
    usize::try_from(rest_steps).ok()
}

/// What a potential is trained and rolled out with: the task, the simulated arm (rollouts),
/// the `[potential]` section, and the whole config as text (written beside the weights).
#[derive(Debug, Clone)]
pub struct PotentialSetup<'a> {
    /// The task.
    pub task: &'a TaskConfig,
    /// The simulated arm.
    pub sim: &'a SimConfig,
    /// The potential's section.
    pub potential: &'a PotentialConfig,
    /// The resolved config as TOML.
    pub snapshot: String,
}

/// The file of a potential's folder that lists the observation components it sees (absent:
/// every one).
pub const OBSERVATION_FILE: &str = "observation.json";

/// The `columns` of row-major rows `n` wide.
pub fn select_columns(rows: &[f32], n: usize, columns: &[usize]) -> Vec<f32> {
    rows.chunks(n)
        .flat_map(|r| columns.iter().map(move |&c| r[c]))
        .collect()
}

/// Observations and actions of a demonstration file, row-major, with their widths.
pub fn demo_arrays(path: &Path) -> Result<(Vec<f32>, Vec<f32>, usize, usize)> {
    Ok(arrays(&demo::read(path)?))
}

/// The steps a `rest_steps` setting keeps ([`demo::Demos::rest_trimmed`]); -1 borrows every
/// step.
pub fn kept(demos: &demo::Demos, rest_steps: i64) -> Cow<'_, demo::Demos> {
    match rest_count(rest_steps) {
        Some(rest) => Cow::Owned(demos.rest_trimmed(rest)),
        None => Cow::Borrowed(demos),
    }
}

/// [`arrays`] of the steps a `rest_steps` setting keeps ([`kept`]).
pub fn kept_arrays(demos: &demo::Demos, rest_steps: i64) -> (Vec<f32>, Vec<f32>, usize, usize) {
    arrays(&kept(demos, rest_steps))
}

/// Observations and actions of read demonstrations, row-major, with their widths.
pub fn arrays(demos: &demo::Demos) -> (Vec<f32>, Vec<f32>, usize, usize) {
    let (n, m) = (demos.steps[0].obs.len(), demos.steps[0].action.len());
    let obs = demos
        .steps
        .iter()
        .flat_map(|s| s.obs.iter().map(|&x| x as f32))
        .collect();
    let actions = demos
        .steps
        .iter()
        .flat_map(|s| s.action.iter().map(|&x| x as f32))
        .collect();
    (obs, actions, n, m)
}

/// Trains the potential of `kind` on `demos` and writes `out/potential.safetensors`,
/// `out/config.toml` and `out/losses.csv` (an ensemble: `potential-<k>.safetensors` and
/// `losses-<k>.csv` for each member). A folder that already holds a potential is refused.
pub fn run(config: &PotentialSetup<'_>, kind: &str, demos: &Path, out: &Path) -> Result<()> {
    if kind != "gan" && kind != "flow" {
        bail!("unknown potential kind `{kind}` (gan or flow)");
    }
    let mut read =
        demo::read(demos).with_context(|| format!("reading demonstrations {}", demos.display()))?;
    if config.potential.successful_only {
        let all = read.episodes.len();
        read = read.successful();
        if read.steps.is_empty() {
            bail!(
                "{}: potential.successful_only = true, but none of its {all} demonstrations reaches the goal",
                demos.display()
            );
        }
        println!(
            "potential.successful_only: {} of {all} demonstrations reach the goal and are kept",
            read.episodes.len()
        );
    }
    let rest_steps = config.potential.rest_steps;
    let trimmed = kept(&read, rest_steps);
    if let Cow::Owned(trimmed) = &trimmed {
        println!(
            "potential.rest_steps = {rest_steps}: {} of {} demonstration pairs kept",
            trimmed.steps.len(),
            read.steps.len()
        );
    }
    let share = config.potential.successful_share;
    let weighted = if share > 0.0 {
        let (weighted, repeat) = trimmed.successful_weighted(share);
        println!(
            "potential.successful_share = {share}: the successful demonstrations' pairs taken {repeat} times, {} pairs in all (from {})",
            weighted.steps.len(),
            trimmed.steps.len()
        );
        Cow::Owned(weighted)
    } else {
        trimmed
    };
    let (obs, actions, n, m) = arrays(&weighted);
    let task = crate::tasks::Task::new(config.task.clone());
    if (n, m) != (task.obs_dim(), task.act_dim()) {
        bail!(
            "{}: demonstrations are {n} -> {m}, task {} needs {} -> {}",
            demos.display(),
            task.name(),
            task.obs_dim(),
            task.act_dim()
        );
    }
    // The config's validation has checked the columns against the task's observation.
    let columns = &config.potential.observation;
    let (seen, seen_dim) = if columns.is_empty() {
        (Cow::Borrowed(obs.as_slice()), n)
    } else {
        println!(
            "potential.observation = {columns:?}: the potential sees {} of the {n} observation components",
            columns.len()
        );
        (select_columns(&obs, n, columns).into(), columns.len())
    };
    if let Some(parent) = out.parent().filter(|p| !p.as_os_str().is_empty())
        && !parent.is_dir()
    {
        bail!("output directory {} does not exist", parent.display());
    }
    if let Some(old) = std::fs::read_dir(out).into_iter().flatten().find_map(|e| {
        let name = e.ok()?.file_name().into_string().ok()?;
        (name.starts_with("potential") && name.ends_with(".safetensors")).then_some(name)
    }) {
        bail!(
            "{} already holds a potential ({old}); it is kept: train into another folder",
            out.display()
        );
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    if !columns.is_empty() {
        std::fs::write(
            out.join(OBSERVATION_FILE),
            format!("{}\n", serde_json::to_string(columns)?),
        )?;
    }
    let members = config.potential.ensemble;
    for k in 0..members {
        let (file, losses) = member_files(members, k);
        let mut member = config.potential.clone();
        member.gan.seed += k as u64;
        member.flow.seed += k as u64;
        if members > 1 {
            println!("ensemble member {}/{members}", k + 1);
        }
        let csv = train_one(
            &member,
            kind,
            &seen,
            &actions,
            seen_dim,
            m,
            &out.join(&file),
        )?;
        std::fs::write(out.join(losses), csv)?;
        println!("wrote {}", out.join(&file).display());
    }
    let loaded = LoadedPotential::load(out, n, m)?;
    let seed = if kind == "gan" {
        config.potential.gan.seed
    } else {
        config.potential.flow.seed
    };
    let profile = Profile::measure(&loaded, &obs, &actions, n, m, seed);
    let json = serde_json::to_string(&profile)?;
    std::fs::write(out.join("profile.json"), format!("{json}\n"))?;
    println!("{json}");
    std::fs::write(out.join("config.toml"), &config.snapshot)?;
    Ok(())
}

/// Five quantiles (10, 25, 50, 75, 90 %) and the mean of a sample.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Quantiles {
    /// 10th percentile.
    pub p10: f64,
    /// 25th percentile.
    pub p25: f64,
    /// Median.
    pub p50: f64,
    /// 75th percentile.
    pub p75: f64,
    /// 90th percentile.
    pub p90: f64,
    /// Mean.
    pub mean: f64,
}

impl Quantiles {
    /// Of the finite values of `values` (NaN everywhere if none is finite).
    pub fn of(values: &[f32]) -> Self {
        let mut v: Vec<f64> = values
            .iter()
            .filter(|x| x.is_finite())
            .map(|&x| x as f64)
            .collect();
        v.sort_by(f64::total_cmp);
        let at = |q: f64| {
            if v.is_empty() {
                f64::NAN
            } else {
                v[((v.len() - 1) as f64 * q).round() as usize]
            }
        };
        let mean = if v.is_empty() {
            f64::NAN
        } else {
            v.iter().sum::<f64>() / v.len() as f64
        };
        Self {
            p10: at(0.1),
            p25: at(0.25),
            p50: at(0.5),
            p75: at(0.75),
            p90: at(0.9),
            mean,
        }
    }
}

/// How a trained potential varies where the actor will ask it: on the demonstrated pairs, and
/// on the demonstrated states with uniformly random actions (the actions an untrained or
/// exploring policy takes there). A potential whose random-action pairs are mostly `flat`
/// gives the actor no direction off the demonstrations: shaping is then TD3 with a
/// pretrained start. Written to `profile.json` by `advice potential`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Profile {
    /// `Phi` on the demonstrated pairs.
    pub phi_demos: Quantiles,
    /// `Phi` on the demonstrated states with uniformly random actions.
    pub phi_random_actions: Quantiles,
    /// `||grad_a Phi||` on the random-action pairs.
    pub grad_random_actions: Quantiles,
    /// Share of the random-action pairs whose action gradient is below 1% of the potential's
    /// spread (`phi_demos.p50 - phi_random_actions.p10`) per unit of action.
    pub flat_share: f64,
    /// The flow's `log p` on the demonstrated pairs (flow potentials only).
    pub log_p_demos: Option<Quantiles>,
    /// The flow's `log p` on the random-action pairs (flow potentials only).
    pub log_p_random_actions: Option<Quantiles>,
}

impl Profile {
    /// Measures `potential` on the demonstrations `obs` (`n` wide) and `actions` (`m`
    /// wide), with one uniformly random action per demonstrated state drawn from `seed`.
    pub fn measure(
        potential: &LoadedPotential,
        obs: &[f32],
        actions: &[f32],
        n: usize,
        m: usize,
        seed: u64,
    ) -> Self {
        if let LoadedPotential::Columns { columns, inner } = potential {
            let seen = select_columns(obs, n, columns);
            return Self::measure(inner, &seen, actions, columns.len(), m, seed);
        }
        let mut rng = advice_policy::Rng::new(seed ^ 0x5072_6f66);
        let random: Vec<f32> = (0..actions.len())
            .map(|_| rng.range(-1.0, 1.0) as f32)
            .collect();
        let phi_demos = Quantiles::of(&potential.values(obs, actions, n, m));
        let (phi_random, grad) = potential.phi_and_grad(obs, &random, n, m, false);
        let norms: Vec<f32> = grad
            .chunks(m)
            .map(|g| g.iter().map(|x| x * x).sum::<f32>().sqrt())
            .collect();
        let phi_random_actions = Quantiles::of(&phi_random);
        let spread = (phi_demos.p50 - phi_random_actions.p10).abs().max(1e-12);
        let flat = norms
            .iter()
            .filter(|g| !g.is_finite() || (**g as f64) < 0.01 * spread)
            .count();
        let flow = match potential {
            LoadedPotential::Flow(f) => Some(f),
            _ => None,
        };
        Self {
            phi_demos,
            phi_random_actions,
            grad_random_actions: Quantiles::of(&norms),
            flat_share: flat as f64 / norms.len().max(1) as f64,
            log_p_demos: flow.map(|f| Quantiles::of(&f.log_prob_of_rows(obs, actions, m))),
            log_p_random_actions: flow.map(|f| Quantiles::of(&f.log_prob_of_rows(obs, &random, m))),
        }
    }
}

/// The weight and loss file names of member `k` of an ensemble of `members`:
/// `potential.safetensors` and `losses.csv` alone, `potential-<k>.safetensors` and
/// `losses-<k>.csv` in an ensemble.
fn member_files(members: usize, k: usize) -> (String, String) {
    if members == 1 {
        ("potential.safetensors".into(), "losses.csv".into())
    } else {
        (
            format!("potential-{k}.safetensors"),
            format!("losses-{k}.csv"),
        )
    }
}

/// Trains one potential of `kind`, saves it to `file` and returns its loss curve as CSV.
fn train_one(
    config: &PotentialConfig,
    kind: &str,
    obs: &[f32],
    actions: &[f32],
    n: usize,
    m: usize,
    file: &Path,
) -> Result<String> {
    let mut csv = String::new();
    if kind == "gan" {
        let gan = &config.gan;
        println!(
            "training a GAN potential on {} demonstration pairs ({n} obs, {m} actions), {} steps",
            obs.len() / n,
            gan.steps
        );
        let (potential, history) = GanPotential::train(gan, obs, actions, n, m, |step, loss| {
            if step % 100 == 0 || step + 1 == gan.steps {
                eprintln!(
                    "step {:>6}/{}  losses/critic {loss:.4}",
                    step + 1,
                    gan.steps
                );
            }
        });
        potential.save(file, gan, m)?;
        csv.push_str("step,losses/critic,losses/generator,losses/gradient_penalty\n");
        for i in 0..history.critic_loss.len() {
            csv.push_str(&format!(
                "{i},{},{},{}\n",
                history.critic_loss[i], history.generator_loss[i], history.penalty[i]
            ));
        }
    } else {
        let flow = &config.flow;
        println!(
            "training a flow potential on {} demonstration pairs ({n} obs, {m} actions), {} steps",
            obs.len() / n,
            flow.steps
        );
        let (potential, fit) = FlowPotential::train(flow, obs, actions, n, m, |step, loss| {
            if step % 100 == 0 || step + 1 == flow.steps {
                eprintln!("step {:>6}/{}  losses/nll {loss:.4}", step + 1, flow.steps);
            }
        });
        if let Some(&(_, loss)) = fit.checkpoints.iter().find(|(s, _)| *s == fit.kept_step) {
            println!(
                "kept the flow of step {} of {} (loss on all {} pairs {loss:.4}; at the last step {:.4})",
                fit.kept_step + 1,
                flow.steps,
                obs.len() / n,
                fit.checkpoints.last().map_or(f32::NAN, |c| c.1)
            );
        }
        potential.save(file, m)?;
        // losses/full_data: the loss on all pairs, at keep_best_every's checkpoints only (the
        // column only when there are checkpoints).
        let full_data = !fit.checkpoints.is_empty();
        csv.push_str(if full_data {
            "step,losses/nll,losses/full_data\n"
        } else {
            "step,losses/nll\n"
        });
        let mut checkpoints = fit.checkpoints.iter().peekable();
        for (i, v) in fit.nll.iter().enumerate() {
            csv.push_str(&format!("{i},{v}"));
            if full_data {
                csv.push(',');
                if let Some((_, full)) = checkpoints.next_if(|(s, _)| *s == i) {
                    csv.push_str(&full.to_string());
                }
            }
            csv.push('\n');
        }
    }
    Ok(csv)
}

/// A potential loaded from a folder written by `advice potential`, of whichever kind its
/// files hold.
pub enum LoadedPotential {
    /// WGAN-GP critic.
    Gan(GanPotential),
    /// Masked autoregressive flow.
    Flow(FlowPotential),
    /// The mean of several potentials (`potential.ensemble`).
    Ensemble(Vec<LoadedPotential>),
    /// A potential that sees some of the observation's components (`potential.observation`).
    Columns {
        /// The components, in the order the potential takes them.
        columns: Vec<usize>,
        /// The potential on those components.
        inner: Box<LoadedPotential>,
    },
}

impl LoadedPotential {
    /// Loads `dir/potential.safetensors`, or the ensemble `dir/potential-0.safetensors`,
    /// `potential-1`, ... (all of one kind, numbered without gaps), for `obs_dim` observations
    /// and `act_dim` actions.
    pub fn load(dir: &Path, obs_dim: usize, act_dim: usize) -> Result<Self> {
        let listed = dir.join(OBSERVATION_FILE);
        if listed.exists() {
            let text = std::fs::read_to_string(&listed)?;
            let columns: Vec<usize> = serde_json::from_str(&text).with_context(|| {
                format!("{}: not a list of observation indices", listed.display())
            })?;
            check_columns(&columns, obs_dim).with_context(|| format!("{}", listed.display()))?;
            let inner = Self::load_members(dir, columns.len(), act_dim)?;
            return Ok(Self::Columns {
                columns,
                inner: Box::new(inner),
            });
        }
        Self::load_members(dir, obs_dim, act_dim)
    }

    /// The potential file or the ensemble's files of `dir`, for `obs_dim` observations.
    fn load_members(dir: &Path, obs_dim: usize, act_dim: usize) -> Result<Self> {
        let single = dir.join("potential.safetensors");
        if single.exists() || !dir.join("potential-0.safetensors").exists() {
            return Self::load_file(&single, obs_dim, act_dim);
        }
        let mut members: Vec<Self> = Vec::new();
        let mut kind = None;
        for k in 0.. {
            let file = dir.join(format!("potential-{k}.safetensors"));
            if !file.exists() {
                break;
            }
            let member = Self::load_file(&file, obs_dim, act_dim)?;
            let this = std::mem::discriminant(&member);
            if kind.is_some_and(|first| first != this) {
                bail!(
                    "{}: an ensemble member of another kind than potential-0",
                    file.display()
                );
            }
            kind = Some(this);
            members.push(member);
        }
        let stray = std::fs::read_dir(dir)?
            .filter_map(|e| e.ok()?.file_name().into_string().ok())
            .filter(|f| f.starts_with("potential-") && f.ends_with(".safetensors"))
            .count();
        if stray != members.len() {
            bail!(
                "{}: {stray} ensemble files, but potential-0 .. potential-{} are only {} without a gap",
                dir.display(),
                members.len() - 1,
                members.len()
            );
        }
        Ok(Self::Ensemble(members))
    }

    /// Members: one, or the ensemble's.
    pub fn members(&self) -> usize {
        match self {
            Self::Ensemble(m) => m.len(),
            Self::Columns { inner, .. } => inner.members(),
            _ => 1,
        }
    }

    /// Loads one potential file of either kind.
    fn load_file(file: &Path, obs_dim: usize, act_dim: usize) -> Result<Self> {
        let kind = advice_policy::checkpoint::Checkpoint::open(file)?.meta("kind")?;
        Ok(match kind.as_str() {
            "gan" => Self::Gan(GanPotential::load(file, obs_dim, act_dim)?),
            "flow" => Self::Flow(FlowPotential::load(file, obs_dim, act_dim)?),
            other => bail!("{}: unknown potential kind `{other}`", file.display()),
        })
    }
}

impl Potential for LoadedPotential {
    fn phi(
        &self,
        obs: burn::tensor::Tensor<2>,
        action: burn::tensor::Tensor<2>,
    ) -> burn::tensor::Tensor<2> {
        match self {
            Self::Gan(p) => p.phi(obs, action),
            Self::Flow(p) => p.phi(obs, action),
            Self::Ensemble(members) => mean(members, |p| p.phi(obs.clone(), action.clone())),
            Self::Columns { columns, inner } => inner.phi(narrow_columns(obs, columns), action),
        }
    }

    fn ascent(
        &self,
        obs: burn::tensor::Tensor<2>,
        action: burn::tensor::Tensor<2>,
    ) -> burn::tensor::Tensor<2> {
        match self {
            Self::Gan(p) => p.ascent(obs, action),
            Self::Flow(p) => p.ascent(obs, action),
            Self::Ensemble(members) => mean(members, |p| p.ascent(obs.clone(), action.clone())),
            Self::Columns { columns, inner } => inner.ascent(narrow_columns(obs, columns), action),
        }
    }

    fn values(&self, obs: &[f32], actions: &[f32], obs_dim: usize, act_dim: usize) -> Vec<f32> {
        match self {
            Self::Gan(p) => Potential::values(p, obs, actions, obs_dim, act_dim),
            Self::Flow(p) => Potential::values(p, obs, actions, obs_dim, act_dim),
            Self::Ensemble(members) => {
                let mut sum = vec![0.0; obs.len() / obs_dim];
                for p in members {
                    for (s, v) in sum.iter_mut().zip(p.values(obs, actions, obs_dim, act_dim)) {
                        *s += v;
                    }
                }
                sum.iter().map(|s| s / members.len() as f32).collect()
            }
            Self::Columns { columns, inner } => inner.values(
                &select_columns(obs, obs_dim, columns),
                actions,
                columns.len(),
                act_dim,
            ),
        }
    }

    fn phi_and_grad(
        &self,
        obs: &[f32],
        actions: &[f32],
        obs_dim: usize,
        act_dim: usize,
        ascent: bool,
    ) -> (Vec<f32>, Vec<f32>) {
        match self {
            Self::Gan(p) => p.phi_and_grad(obs, actions, obs_dim, act_dim, ascent),
            Self::Flow(p) => p.phi_and_grad(obs, actions, obs_dim, act_dim, ascent),
            Self::Ensemble(members) => {
                let k = members.len() as f32;
                let (mut value, mut grad) = (Vec::new(), Vec::new());
                for p in members {
                    let (v, g) = p.phi_and_grad(obs, actions, obs_dim, act_dim, ascent);
                    if value.is_empty() {
                        (value, grad) = (vec![0.0; v.len()], vec![0.0; g.len()]);
                    }
                    value.iter_mut().zip(&v).for_each(|(s, x)| *s += x / k);
                    grad.iter_mut().zip(&g).for_each(|(s, x)| *s += x / k);
                }
                (value, grad)
            }
            Self::Columns { columns, inner } => inner.phi_and_grad(
                &select_columns(obs, obs_dim, columns),
                actions,
                columns.len(),
                act_dim,
                ascent,
            ),
        }
    }
}

/// Refuses an empty, repeating or out-of-range list of observation components.
pub fn check_columns(columns: &[usize], obs_dim: usize) -> Result<()> {
    if columns.is_empty() {
        bail!("an empty list of observation components");
    }
    if let Some(&c) = columns.iter().find(|&&c| c >= obs_dim) {
        bail!("observation component {c} of an observation of {obs_dim}");
    }
    let mut sorted = columns.to_vec();
    sorted.sort_unstable();
    sorted.dedup();
    if sorted.len() != columns.len() {
        bail!("observation components listed twice: {columns:?}");
    }
    Ok(())
}

/// The `columns` of a `[rows, n]` tensor, in their order.
fn narrow_columns(obs: burn::tensor::Tensor<2>, columns: &[usize]) -> burn::tensor::Tensor<2> {
    burn::tensor::Tensor::cat(
        columns
            .iter()
            .map(|&c| obs.clone().narrow(1, c, 1))
            .collect(),
        1,
    )
}

/// The mean over `members` of `f`, a `[batch, 1]` tensor each.
fn mean(
    members: &[LoadedPotential],
    f: impl Fn(&LoadedPotential) -> burn::tensor::Tensor<2>,
) -> burn::tensor::Tensor<2> {
    let sum = members
        .iter()
        .map(f)
        .reduce(|a, b| a + b)
        .expect("an ensemble has members");
    sum.div_scalar(members.len() as f32)
}

/// The policy `argmax_a Phi(s, a)` over a fixed set of candidate actions: what an actor that
/// followed the advice alone would do. Its success rate says whether the potential carries the
/// demonstrator's behaviour precisely enough to be found by exploring around it.
pub struct GreedyPhi<'a> {
    potential: &'a dyn Potential,
    candidates: Vec<f32>,
    act_dim: usize,
}

impl<'a> GreedyPhi<'a> {
    /// Candidates: a grid of 21 values per axis for 1-2 action dimensions, else 2000 uniform
    /// random actions (seeded).
    pub fn new(potential: &'a dyn Potential, act_dim: usize) -> Self {
        let grid: Vec<f32> = (0..21).map(|k| -1.0 + k as f32 * 0.1).collect();
        let candidates = match act_dim {
            1 => grid.clone(),
            2 => grid
                .iter()
                .flat_map(|&x| grid.iter().flat_map(move |&y| [x, y]))
                .collect(),
            _ => {
                let mut rng = advice_policy::Rng::new(7);
                (0..2000 * act_dim)
                    .map(|_| rng.range(-1.0, 1.0) as f32)
                    .collect()
            }
        };
        Self {
            potential,
            candidates,
            act_dim,
        }
    }
}

impl advice_policy::Policy for GreedyPhi<'_> {
    fn act(&mut self, obs: &[f64], action: &mut [f64]) {
        let rows = self.candidates.len() / self.act_dim;
        let o: Vec<f32> = (0..rows)
            .flat_map(|_| obs.iter().map(|&v| v as f32))
            .collect();
        let phi = self
            .potential
            .values(&o, &self.candidates, obs.len(), self.act_dim);
        let best = phi
            .iter()
            .enumerate()
            .filter(|(_, v)| v.is_finite())
            .max_by(|a, b| a.1.total_cmp(b.1))
            .map_or(0, |(i, _)| i);
        for (a, c) in action
            .iter_mut()
            .zip(&self.candidates[best * self.act_dim..(best + 1) * self.act_dim])
        {
            *a = *c as f64;
        }
    }
}

/// What [`greedy_rollout`] saw.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Rollout {
    /// Fraction of episodes successful at their end.
    pub success_rate: f64,
    /// Mean return.
    pub return_mean: f64,
    /// Every episode's observations, step by step (the last one after the last action).
    pub observations: Vec<Vec<Vec<f64>>>,
}

/// Runs `episodes` episodes of [`GreedyPhi`] on the simulated task.
pub fn greedy_rollout(
    config: &PotentialSetup<'_>,
    potential: &dyn Potential,
    episodes: usize,
    seed: u64,
) -> Result<Rollout> {
    let task = crate::tasks::Task::new(config.task.clone());
    let arm = advice_drivers::sim::SimArm::from_config(config.sim.clone(), task.scene())?;
    let mut runner = crate::tasks::EpisodeRunner::new(arm, task.clone())?;
    let mut policy = GreedyPhi::new(potential, task.act_dim());
    let root = advice_policy::Rng::new(seed);
    let (mut successes, mut total) = (0usize, 0.0);
    let mut observations = Vec::new();
    for episode in 0..episodes as u64 {
        let mut seen = Vec::new();
        let s = runner.run(episode, &mut policy, &mut root.fork(episode), |step| {
            if seen.is_empty() {
                seen.push(step.obs.to_vec());
            }
            seen.push(step.next_obs.to_vec());
        })?;
        successes += usize::from(s.success);
        total += s.ret;
        observations.push(seen);
    }
    let n = episodes.max(1) as f64;
    Ok(Rollout {
        success_rate: successes as f64 / n,
        return_mean: total / n,
        observations,
    })
}
