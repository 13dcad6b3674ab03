//! `advice potential`: trains a shaping potential offline from a demonstration MCAP.

use std::path::Path;

use advice_policy::flow::FlowPotential;
use advice_policy::gan::GanPotential;
use advice_policy::td3::Potential;
use anyhow::{Context, Result, bail};

use crate::config::Config;
use crate::demo;

/// Observations and actions of a demonstration file, row-major, with their widths.
pub fn demo_arrays(path: &Path) -> Result<(Vec<f32>, Vec<f32>, usize, usize)> {
    let demos = demo::read(path)?;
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
    Ok((obs, actions, n, m))
}

/// Trains the potential of `kind` on `demos` and writes `out/potential.safetensors`,
/// `out/config.toml` and `out/losses.csv`.
pub fn run(config: &Config, kind: &str, demos: &Path, out: &Path) -> Result<()> {
    if kind != "gan" && kind != "flow" {
        bail!("unknown potential kind `{kind}` (gan or flow)");
    }
    let (obs, actions, n, m) = demo_arrays(demos)
        .with_context(|| format!("reading demonstrations {}", demos.display()))?;
    let task = crate::task::Task::new(config.task.clone());
    if (n, m) != (task.obs_dim(), task.act_dim()) {
        bail!(
            "{}: demonstrations are {n} -> {m}, task {} needs {} -> {}",
            demos.display(),
            task.name(),
            task.obs_dim(),
            task.act_dim()
        );
    }
    if let Some(parent) = out.parent().filter(|p| !p.as_os_str().is_empty())
        && !parent.is_dir()
    {
        bail!("output directory {} does not exist", parent.display());
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let file = out.join("potential.safetensors");
    let mut csv = String::new();
    if kind == "gan" {
        let gan = &config.potential.gan;
        println!(
            "training a GAN potential on {} demonstration pairs ({n} obs, {m} actions), {} steps",
            obs.len() / n,
            gan.steps
        );
        let (potential, history) = GanPotential::train(gan, &obs, &actions, n, m, |step, loss| {
            if step % 100 == 0 || step + 1 == gan.steps {
                eprintln!(
                    "step {:>6}/{}  losses/critic {loss:.4}",
                    step + 1,
                    gan.steps
                );
            }
        });
        potential.save(&file, gan, m)?;
        csv.push_str("step,losses/critic,losses/generator,losses/gradient_penalty\n");
        for i in 0..history.critic_loss.len() {
            csv.push_str(&format!(
                "{i},{},{},{}\n",
                history.critic_loss[i], history.generator_loss[i], history.penalty[i]
            ));
        }
    } else {
        let flow = &config.potential.flow;
        println!(
            "training a flow potential on {} demonstration pairs ({n} obs, {m} actions), {} steps",
            obs.len() / n,
            flow.steps
        );
        let (potential, nll) = FlowPotential::train(flow, &obs, &actions, n, m, |step, loss| {
            if step % 100 == 0 || step + 1 == flow.steps {
                eprintln!("step {:>6}/{}  losses/nll {loss:.4}", step + 1, flow.steps);
            }
        });
        potential.save(&file, m)?;
        csv.push_str("step,losses/nll\n");
        for (i, v) in nll.iter().enumerate() {
            csv.push_str(&format!("{i},{v}\n"));
        }
    }
    std::fs::write(out.join("config.toml"), config.to_toml())?;
    std::fs::write(out.join("losses.csv"), csv)?;
    println!("wrote {}", out.join("potential.safetensors").display());
    Ok(())
}

/// A potential loaded from `potential.safetensors`, of whichever kind the file holds.
pub enum LoadedPotential {
    /// WGAN-GP critic.
    Gan(GanPotential),
    /// Masked autoregressive flow.
    Flow(FlowPotential),
}

impl LoadedPotential {
    /// Loads `dir/potential.safetensors` for `obs_dim` observations and `act_dim` actions.
    pub fn load(dir: &Path, obs_dim: usize, act_dim: usize) -> Result<Self> {
        let file = dir.join("potential.safetensors");
        let kind = advice_policy::checkpoint::Checkpoint::open(&file)?.meta("kind")?;
        Ok(match kind.as_str() {
            "gan" => Self::Gan(GanPotential::load(&file, obs_dim, act_dim)?),
            "flow" => Self::Flow(FlowPotential::load(&file, obs_dim, act_dim)?),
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
        }
    }
}
