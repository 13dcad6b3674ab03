//! `advice bench sim`: physics steps per second in free motion and in peg contact, and
//! whole-episode time.

use std::time::Instant;

use advice_drivers::{ArmCommand, ArmDriver, Scene, SimArm};
use advice_policy::Rng;

use crate::cli::config::Config;
use crate::tasks::{EpisodeRunner, Expert, Scenario, Task};

/// Timings of one benchmark run.
#[derive(Debug, Clone)]
pub struct SimBench {
    /// Microseconds per physics step, arm moving in free space.
    pub free_us: Vec<f64>,
    /// Microseconds per physics step, peg pressed into the hole (in contact).
    pub contact_us: Vec<f64>,
    /// Seconds per whole expert episode of the configured task.
    pub episode_s: Vec<f64>,
}

fn percentile(v: &[f64], p: f64) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    s[((s.len() - 1) as f64 * p).round() as usize]
}

/// Median and 99th percentile of `v`.
pub fn median_p99(v: &[f64]) -> (f64, f64) {
    (percentile(v, 0.5), percentile(v, 0.99))
}

fn time_steps(arm: &mut SimArm, steps: usize, command: impl Fn(usize) -> ArmCommand) -> Vec<f64> {
    (0..steps)
        .map(|i| {
            let c = command(i);
            let t = Instant::now();
            arm.command(&c).expect("sim command");
            t.elapsed().as_secs_f64() * 1e6
        })
        .collect()
}

/// Runs the benchmark with `config` (its `sim` settings and task), `steps` steps per phase.
pub fn run(config: &Config, steps: usize, episodes: usize) -> SimBench {
    let peg = Config::embedded("peg_insertion").expect("embedded config");
    let task = Task::new(peg.task.clone());
    let mut arm = SimArm::from_config(config.sim.clone(), Scene::Empty).expect("sim arm");
    arm.start().expect("start");
    let free_us = time_steps(&mut arm, steps, |i| {
        let s = (i as f64 * 0.002).sin();
        ArmCommand::CartesianVelocity([0.1 * s, 0.1 * s, 0.05 * s, 0.0, 0.0, 0.0])
    });
    // Peg in the hole, pressed down and wiggled sideways against the walls.
    let mut arm = SimArm::from_config(config.sim.clone(), task.scene()).expect("sim arm");
    let hole = peg.task.peg.hole_top;
    arm.reset_tcp(
        [
            hole[0],
            hole[1],
            hole[2] - 0.03 + peg.task.peg.peg_protrusion,
        ],
        0.02,
    )
    .expect("reset into the hole");
    arm.start().expect("start");
    let contact_us = time_steps(&mut arm, steps, |i| {
        let s = (i as f64 * 0.01).sin();
        ArmCommand::CartesianVelocity([0.02 * s, 0.02 * s, -0.05, 0.0, 0.0, 0.0])
    });
    let task = Task::new(config.task.clone());
    let arm = SimArm::from_config(config.sim.clone(), task.scene()).expect("sim arm");
    let mut runner = EpisodeRunner::new(arm, task.clone()).expect("runner");
    let mut expert = Expert::new(task, config.expert.clone(), 0);
    let episode_s = (0..episodes as u64)
        .map(|e| {
            let t = Instant::now();
            runner
                .run(e, &mut expert, &mut Rng::new(e), |_| {})
                .expect("episode");
            t.elapsed().as_secs_f64()
        })
        .collect();
    SimBench {
        free_us,
        contact_us,
        episode_s,
    }
}

/// `advice bench loop`: the control loop at 1 / sim.dt in wall time for `seconds`, acting with
/// a random actor of `hidden` widths (published over iceoryx2 once a second, so weight swaps
/// happen during the run), then actor inference timing. With `fci`, the loop drives the arm
/// over FCI through a `SimRobot` served on a thread of this process (free loopback ports),
/// paced by the robot's states.
pub fn run_loop(
    config: &Config,
    seconds: f64,
    hidden: &[usize],
    fci: bool,
    log: bool,
) -> anyhow::Result<()> {
    use advice_policy::{Actor, ActorWeights};
    let task = Task::new(config.task.clone());
    let mut sizes = vec![task.obs_dim()];
    sizes.extend_from_slice(hidden);
    sizes.push(task.act_dim());
    let run = format!("bench-{}", std::process::id());
    let mut cfg = config.clone();
    cfg.control.clock = crate::control::ClockKind::Wall;
    cfg.control.run = run.clone();
    cfg.control.episodes = 0;
    cfg.control.duration = seconds;
    cfg.control.ipc = true;
    cfg.log.enabled = log;
    let log_dir = std::env::temp_dir().join(format!("advice-bench-loop-{}", std::process::id()));
    cfg.control.log_dir = log_dir.display().to_string();
    let _robot = if fci {
        let arm = SimArm::from_config(cfg.sim.clone(), task.scene())?;
        let robot_cfg = advice_drivers::SimRobotConfig {
            port: 0,
            gripper_port: 0,
            ..cfg.sim_robot.clone()
        };
        let robot = advice_drivers::SimRobot::new(arm, robot_cfg, advice_urdf::PANDA_URDF.into())?;
        let thread = advice_drivers::fci::RobotThread::spawn(robot)?;
        cfg.driver.kind = crate::control::DriverKind::Fci;
        cfg.driver.fci.address = thread.address.to_string();
        cfg.driver.fci.gripper_port = thread.gripper.map_or(0, |g| g.port());
        Some(thread)
    } else {
        None
    };
    let publisher = {
        let (run, sizes) = (run.clone(), sizes.clone());
        std::thread::spawn(move || {
            let client = crate::ipc::LearnerClient::attach(&run).expect("attach");
            let start = Instant::now();
            let mut version = 0;
            while start.elapsed().as_secs_f64() < seconds {
                version += 1;
                client
                    .publish_blob(&ActorWeights::random(&sizes, version, version).to_blob())
                    .expect("publish");
                std::thread::sleep(std::time::Duration::from_secs(1));
            }
        })
    };
    let summary = crate::control::run(&cfg.control_setup());
    let _ = publisher.join();
    let logged = dir_size(&log_dir);
    let _ = std::fs::remove_dir_all(&log_dir);
    let summary = summary?;
    let [j50, j99, j999, jmax] = summary.jitter_us;
    let [i50, i99, imax] = summary.interval_us;
    let [c50, c99, cmax] = summary.compute_us;
    println!(
        "control loop, {} at {:.0} Hz for {seconds} s, actor {sizes:?}, task {}",
        if fci {
            "paced by the robot's states (FCI to sim-robot on loopback)"
        } else {
            "wall clock, sim arm in-process"
        },
        1.0 / cfg.sim.dt,
        task.name()
    );
    if log {
        println!(
            "  log writer on: {:.1} MB written, {} records dropped",
            logged as f64 / 1e6,
            summary.log_dropped
        );
    } else {
        println!("  log writer off");
    }
    println!(
        "  ticks {}, missed deadlines {} (worst run {}), weight swaps {}",
        summary.ticks,
        summary.missed_deadlines,
        summary.worst_consecutive_missed,
        summary.policies_accepted
    );
    println!("  tick-start jitter  p50 {j50} us, p99 {j99} us, p99.9 {j999} us, max {jmax} us");
    println!("  tick interval      p50 {i50} us, p99 {i99} us, max {imax} us");
    println!("  compute per tick   p50 {c50} us, p99 {c99} us, max {cmax} us");
    if fci {
        println!(
            "  robot's command success rate (mean over the run) {:.4}",
            summary.command_success_rate
        );
    }
    for sizes in [sizes.clone(), vec![30, 256, 256, 4]] {
        let mut actor = Actor::from_blob(&ActorWeights::random(&sizes, 1, 1).to_blob())?;
        let obs: Vec<f64> = (0..sizes[0]).map(|i| (i as f64 * 0.37).sin()).collect();
        let mut action = vec![0.0; *sizes.last().expect("sizes")];
        let mut times = Vec::with_capacity(20_000);
        for _ in 0..20_000 {
            let t = Instant::now();
            actor.forward(&obs, &mut action);
            times.push(t.elapsed().as_secs_f64() * 1e6);
        }
        let (m, p99) = median_p99(&times);
        println!("  actor {sizes:?} forward: median {m:.2} us, p99 {p99:.2} us");
    }
    Ok(())
}

/// Bytes of the files directly in `dir` (0 if it does not exist).
fn dir_size(dir: &std::path::Path) -> u64 {
    std::fs::read_dir(dir).map_or(0, |entries| {
        entries
            .filter_map(|e| e.ok()?.metadata().ok())
            .map(|m| m.len())
            .sum()
    })
}

/// Multiply-add FLOPs (2 per multiply-add) of one forward pass of an MLP of `sizes` on `rows`.
fn mlp_flops(sizes: &[usize], rows: usize) -> f64 {
    sizes
        .windows(2)
        .map(|w| 2.0 * (rows * w[0] * w[1]) as f64)
        .sum()
}

/// TD3 updates per second of the hand-written learner (`advice`) and of the same update in
/// burn's autodiff (`burn`), each `[without shaping, with the GAN potential]`.
#[derive(Debug, Clone, Copy)]
pub struct LearnRates {
    /// `advice_policy::td3::Td3`.
    pub advice: [f64; 2],
    /// `advice_policy::td3_burn::BurnTd3`.
    pub burn: [f64; 2],
    /// `Td3` shaped by the flow potential, its `Phi` hand-written.
    pub flow: f64,
}

/// `advice bench learn`: TD3 updates per second at the given sizes, with and without the
/// shaping potential, for both learners, and the matmul FLOP rate they reach.
pub fn run_learn(
    hidden: &[usize],
    batch: usize,
    obs_dim: usize,
    act_dim: usize,
    updates: usize,
) -> LearnRates {
    use advice_policy::gan::GanPotential;
    use advice_policy::replay::ReplayBuffer;
    use advice_policy::td3::{Potential, Td3, Td3Config};
    use advice_policy::td3_burn::BurnTd3;
    let mut buffer = ReplayBuffer::new(obs_dim, act_dim, 10_000);
    let mut rng = Rng::new(1);
    for i in 0..10_000 {
        let o: Vec<f64> = (0..obs_dim).map(|_| rng.normal()).collect();
        let a: Vec<f64> = (0..act_dim).map(|_| rng.range(-1.0, 1.0)).collect();
        let n: Vec<f64> = (0..obs_dim).map(|_| rng.normal()).collect();
        buffer.push(&o, &a, -1.0, &n, i % 40 == 39);
    }
    let demo = advice_policy::td3::Demos {
        obs: (0..1000 * obs_dim).map(|_| rng.normal() as f32).collect(),
        actions: (0..1000 * act_dim)
            .map(|_| rng.range(-1.0, 1.0) as f32)
            .collect(),
    };
    let potential = GanPotential::untrained(obs_dim, act_dim, hidden, 1.0, 2);
    let sizes = |i: usize, o: usize| {
        let mut s = vec![i];
        s.extend(hidden);
        s.push(o);
        s
    };
    let (actor, critic) = (sizes(obs_dim, act_dim), sizes(obs_dim + act_dim, 1));
    let available = std::thread::available_parallelism().map_or(1, |n| n.get());
    println!(
        "TD3 update, hidden {hidden:?}, batch {batch}, obs {obs_dim}, act {act_dim}, policy delay 2, {available} thread(s) available"
    );
    product_rates(hidden.iter().copied().max().unwrap_or(256), batch);
    // The update runs on at most two threads (the twin critics, or each batch's two halves).
    let cores = available.min(2);
    let peak = advice_policy::dense::fma_peak(4e9).map(|(rate, width)| {
        let peak = rate * cores as f64;
        println!(
            "  this core's f32 peak ({width}, twelve FMA chains): {rate:.1} GFLOP/s, {peak:.1} on {cores} core(s)"
        );
        peak
    });
    let mut rates = LearnRates {
        advice: [0.0; 2],
        burn: [0.0; 2],
        flow: 0.0,
    };
    for learner in ["advice", "burn"] {
        for shaped in [false, true] {
            let config = Td3Config {
                hidden: hidden.to_vec(),
                batch_size: batch,
                demo_batch_size: if shaped { batch / 2 } else { 0 },
                ..Default::default()
            };
            let p: Option<&dyn Potential> = if shaped { Some(&potential) } else { None };
            let d = if shaped { Some(&demo) } else { None };
            let mut update: Box<dyn FnMut(&advice_policy::replay::Batch)> = if learner == "advice" {
                let mut td3 = Td3::new(config, obs_dim, act_dim);
                Box::new(move |b| {
                    td3.update(b, p, d);
                })
            } else {
                let mut td3 = BurnTd3::new(config, obs_dim, act_dim);
                Box::new(move |b| {
                    td3.update(b, p, d);
                })
            };
            for _ in 0..10 {
                update(&buffer.sample(batch, &mut rng));
            }
            let start = Instant::now();
            for _ in 0..updates {
                update(&buffer.sample(batch, &mut rng));
            }
            let secs = start.elapsed().as_secs_f64();
            // Forward passes of one critic step (target actor, 2 target critics, 2 critics with
            // a backward of about twice the forward), plus half an actor step (actor and critic
            // forward and backward on batch + demo rows), plus the potential's two forwards and
            // its backward in the actor step.
            let actor_rows = batch + if shaped { batch / 2 } else { 0 };
            let mut flops = mlp_flops(&actor, batch)
                + 2.0 * mlp_flops(&critic, batch)
                + 2.0 * 3.0 * mlp_flops(&critic, batch);
            flops += 0.5 * 3.0 * (mlp_flops(&actor, actor_rows) + mlp_flops(&critic, actor_rows));
            if shaped {
                flops +=
                    2.0 * mlp_flops(&critic, batch) + 0.5 * 3.0 * mlp_flops(&critic, actor_rows);
            }
            let rate = updates as f64 / secs;
            let slot = if learner == "advice" {
                &mut rates.advice
            } else {
                &mut rates.burn
            };
            slot[usize::from(shaped)] = rate;
            let gflops = rate * flops / 1e9;
            println!(
                "  {learner:6} {}: {rate:.1} updates/s ({:.2} ms each), about {gflops:.1} GFLOP/s in matmuls{}",
                if shaped {
                    "with the GAN potential and demo states"
                } else {
                    "without shaping"
                },
                1e3 / rate,
                peak.map_or(String::new(), |p| format!(
                    ", {:.0} % of the peak",
                    100.0 * gflops / p
                ))
            );
        }
    }
    rates.flow = flow_rates(
        &buffer,
        &demo,
        (obs_dim, act_dim),
        hidden,
        (batch, updates),
        &mut rng,
    );
    rates
}

/// The shaped update with the flow potential (4 MADE blocks as wide as the networks' widest
/// layer, the tasks' flow), its `Phi` and action gradient by the flow's hand-written passes
/// and by burn's autodiff; returns the first.
fn flow_rates(
    buffer: &advice_policy::replay::ReplayBuffer,
    demo: &advice_policy::td3::Demos,
    (obs_dim, act_dim): (usize, usize),
    hidden: &[usize],
    (batch, updates): (usize, usize),
    rng: &mut Rng,
) -> f64 {
    use advice_policy::flow::{FlowConfig, FlowPotential};
    use advice_policy::td3::{Potential, Td3, Td3Config};
    let config = FlowConfig {
        hidden: hidden.iter().copied().max().unwrap_or(256),
        steps: 20,
        ..Default::default()
    };
    let (flow, _) = FlowPotential::train(
        &config,
        &demo.obs,
        &demo.actions,
        obs_dim,
        act_dim,
        |_, _| {},
    );
    let through_burn = advice_policy::td3::Autodiff(&flow);
    let mut rates = Vec::with_capacity(2);
    for (label, p) in [
        ("hand-written", &flow as &dyn Potential),
        ("through burn's autodiff", &through_burn),
    ] {
        let mut td3 = Td3::new(
            Td3Config {
                hidden: hidden.to_vec(),
                batch_size: batch,
                demo_batch_size: batch / 2,
                ..Default::default()
            },
            obs_dim,
            act_dim,
        );
        for _ in 0..10 {
            td3.update(&buffer.sample(batch, rng), Some(p), Some(demo));
        }
        let start = Instant::now();
        for _ in 0..updates {
            td3.update(&buffer.sample(batch, rng), Some(p), Some(demo));
        }
        let rate = updates as f64 / start.elapsed().as_secs_f64();
        rates.push(rate);
        println!(
            "  advice with the flow potential ({} blocks of {}), its Phi {label}: {rate:.1} updates/s ({:.2} ms each)",
            config.layers,
            config.hidden,
            1e3 / rate
        );
    }
    rates[0]
}

/// What the learner's products reach on their own: a `[batch, width] x [width, width]` product
/// (a hidden layer's forward) on one thread and on two, the ceiling the update's matrix work
/// is measured against.
fn product_rates(width: usize, batch: usize) {
    let a = vec![0.5f32; batch * width];
    let b = vec![0.25f32; width * width];
    let mut c = vec![0.0f32; batch * width];
    let mut line = format!("  one [{batch} x {width}] x [{width} x {width}] product:");
    for threads in [1, 2] {
        let run = |c: &mut [f32], n: usize| {
            for _ in 0..n {
                advice_policy::dense::matmul(
                    (batch, width, width),
                    c,
                    false,
                    &a,
                    false,
                    &b,
                    false,
                    threads,
                );
            }
        };
        run(&mut c, 20);
        let n = 400;
        let start = Instant::now();
        run(&mut c, n);
        let secs = start.elapsed().as_secs_f64();
        let flops = 2.0 * (batch * width * width) as f64 * n as f64;
        line += &format!(" {:.1} GFLOP/s on {threads} thread(s);", flops / secs / 1e9);
    }
    println!("{}", line.trim_end_matches(';'));
}

/// A reference implementation run by a Python: its script (carried in the binary, fed to
/// `python -` on stdin) and the modules it needs.
#[derive(Debug, Clone, Copy)]
pub struct Reference {
    /// What it is, for messages.
    pub name: &'static str,
    /// The script.
    pub script: &'static str,
    /// Modules that must import.
    pub modules: &'static [&'static str],
    /// How to get them.
    pub install: &'static str,
}

/// The TD3 update in PyTorch (`policy/bench/td3_torch.py`).
pub const TORCH: Reference = Reference {
    name: "PyTorch",
    script: include_str!("../../../policy/bench/td3_torch.py"),
    modules: &["torch"],
    install: "pip install torch",
};

/// The TD3 update in JAX, jit-compiled (`policy/bench/td3_jax.py`).
pub const JAX: Reference = Reference {
    name: "JAX",
    script: include_str!("../../../policy/bench/td3_jax.py"),
    modules: &["jax"],
    install: "pip install jax",
};

/// MuJoCo's FetchPickAndPlace-v4 (`drivers/bench/fetch_mujoco.py`).
pub const FETCH: Reference = Reference {
    name: "MuJoCo Fetch",
    script: include_str!("../../../drivers/bench/fetch_mujoco.py"),
    modules: &["gymnasium_robotics", "mujoco"],
    install: "pip install gymnasium-robotics \"mujoco<3.4\" (gymnasium-robotics 1.4 does not run on mujoco 3.4 and later)",
};

/// pinocchio's FK + Jacobian from Python (`urdf/bench/fk_pinocchio.py`).
pub const PINOCCHIO: Reference = Reference {
    name: "pinocchio",
    script: include_str!("../../../urdf/bench/fk_pinocchio.py"),
    modules: &["pinocchio"],
    install: "pip install pin",
};

impl Reference {
    /// Whether `python` imports every module this needs.
    pub fn available(&self, python: &std::path::Path) -> bool {
        let imports = self.modules.join(", ");
        std::process::Command::new(python)
            .args(["-c", &format!("import {imports}")])
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .status()
            .is_ok_and(|s| s.success())
    }

    /// Runs the script with `args`; prints its stdout as it ends and returns it.
    pub fn run(&self, python: &std::path::Path, args: &[String]) -> anyhow::Result<String> {
        use std::io::Write;
        use std::process::{Command, Stdio};
        let mut child = Command::new(python)
            .arg("-")
            .args(args)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| anyhow::anyhow!("cannot run {}: {e}", python.display()))?;
        child
            .stdin
            .take()
            .expect("piped stdin")
            .write_all(self.script.as_bytes())?;
        let out = child.wait_with_output()?;
        let text = String::from_utf8_lossy(&out.stdout).to_string();
        print!("{text}");
        if !out.status.success() {
            let err = String::from_utf8_lossy(&out.stderr);
            let last = err.lines().last().unwrap_or("");
            anyhow::bail!(
                "the {} benchmark failed ({}) in {}: {last} (needs {}: {})",
                self.name,
                out.status,
                python.display(),
                self.modules.join(", "),
                self.install
            );
        }
        Ok(text)
    }
}

/// The number after `key` in `text` (the first whitespace-separated token after it, with a
/// trailing `x` allowed).
fn number_after(text: &str, key: &str) -> Option<f64> {
    let rest = &text[text.find(key)? + key.len()..];
    rest.split_whitespace()
        .next()?
        .trim_end_matches('x')
        .parse()
        .ok()
}

/// The same TD3 update in PyTorch or JAX (`reference`), with the same sizes and all cores.
/// Its lines are printed as they come; its rates without shaping, GAN-shaped and flow-shaped
/// (`NaN` where the reference has no flow) are returned.
pub fn run_learn_reference(
    reference: &Reference,
    python: &std::path::Path,
    hidden: &[usize],
    batch: usize,
    obs_dim: usize,
    act_dim: usize,
    updates: usize,
) -> anyhow::Result<[f64; 3]> {
    let widths: Vec<String> = hidden.iter().map(usize::to_string).collect();
    let args: Vec<String> = [
        "--hidden",
        &widths.join(","),
        "--batch",
        &batch.to_string(),
        "--obs",
        &obs_dim.to_string(),
        "--act",
        &act_dim.to_string(),
        "--updates",
        &updates.to_string(),
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    let text = reference.run(python, &args)?;
    match (
        number_after(&text, "without shaping:"),
        number_after(&text, "demo states:"),
    ) {
        (Some(without), Some(with)) => Ok([
            without,
            with,
            number_after(&text, "flow-shaped update:").unwrap_or(f64::NAN),
        ]),
        _ => anyhow::bail!(
            "the {} benchmark printed no two rates:\n{text}",
            reference.name
        ),
    }
}

/// FK + geometric Jacobian of the bundled Panda's TCP: microseconds per call (median of 20
/// rounds of `calls / 20` calls at random configurations).
pub fn fk_jacobian_us(calls: usize) -> f64 {
    use advice_urdf::{PANDA_BASE, PANDA_TCP, RobotModel};
    let chain = RobotModel::panda()
        .chain(PANDA_BASE, PANDA_TCP)
        .expect("the bundled Panda's chain");
    let mut rng = Rng::new(1);
    let qs: Vec<Vec<f64>> = (0..1000)
        .map(|_| (0..chain.dof()).map(|_| rng.range(-2.0, 2.0)).collect())
        .collect();
    let mut jac = nalgebra::Matrix6xX::zeros(chain.dof());
    let mut sink = 0.0;
    let per_round = (calls / 20).max(1);
    let mut rounds: Vec<f64> = (0..20)
        .map(|r| {
            let t = Instant::now();
            for i in 0..per_round {
                let pose = chain.jacobian(&qs[(r * per_round + i) % qs.len()], &mut jac);
                sink += pose.translation.vector[0] + jac[(0, 0)];
            }
            t.elapsed().as_secs_f64() * 1e6 / per_round as f64
        })
        .collect();
    std::hint::black_box(sink);
    rounds.sort_by(f64::total_cmp);
    rounds[rounds.len() / 2]
}

/// How much faster `ours` is than `theirs`, rounds paired: the median of the rounds' own ratios
/// (each side against the other within the same minute), with the least and the most of them
/// when there is more than one round.
fn paired_ratio(ours: &[f64], theirs: &[f64]) -> String {
    let ratios: Vec<f64> = ours.iter().zip(theirs).map(|(a, b)| a / b).collect();
    let [lo, median, hi] = [0.0, 0.5, 1.0].map(|p| percentile(&ratios, p));
    if ratios.len() > 1 {
        format!("{median:.2}x ({lo:.2}-{hi:.2})")
    } else {
        format!("{median:.2}x")
    }
}

/// `advice bench compare`: every side-by-side pair whose reference `python` can run, in this
/// one invocation, as a markdown table of ratios; the references it cannot run, with how to
/// install them.
pub fn run_compare(
    python: &std::path::Path,
    updates: usize,
    episodes: usize,
) -> anyhow::Result<()> {
    let (obs, act, batch) = (30, 4, 256);
    let mut rows: Vec<[String; 5]> = Vec::new();
    let mut missing: Vec<String> = Vec::new();
    let available: Vec<(&Reference, bool)> = [&TORCH, &JAX, &FETCH, &PINOCCHIO]
        .into_iter()
        .map(|r| (r, r.available(python)))
        .collect();
    for (r, ok) in &available {
        if !ok {
            missing.push(format!(
                "{} ({} in {}): {}",
                r.name,
                r.modules.join(", "),
                python.display(),
                r.install
            ));
        }
    }
    let has = |name: &str| available.iter().any(|(r, ok)| r.name == name && *ok);
    // This VM's speed drifts within minutes, so in each pair the sides alternate in rounds
    // (the learner: ours, then each reference; the simulator: MuJoCo, then each of ours).
    const ROUNDS: usize = 3;
    let references: Vec<&Reference> = [&TORCH, &JAX].into_iter().filter(|r| has(r.name)).collect();
    for hidden in [vec![256, 256, 256], vec![256, 256]] {
        let mut ours: Vec<LearnRates> = Vec::new();
        let mut theirs: Vec<Vec<[f64; 3]>> = vec![Vec::new(); references.len()];
        for round in 0..ROUNDS {
            println!("round {} of {ROUNDS}", round + 1);
            ours.push(run_learn(&hidden, batch, obs, act, updates));
            for (r, rates) in references.iter().zip(theirs.iter_mut()) {
                rates.push(run_learn_reference(
                    r, python, &hidden, batch, obs, act, updates,
                )?);
            }
        }
        // Per round: without shaping, GAN-shaped, flow-shaped (NaN where a side has none).
        let column = |rates: &[[f64; 3]], variant: usize| -> Vec<f64> {
            rates.iter().map(|r| r[variant]).collect()
        };
        let advice: Vec<[f64; 3]> = ours
            .iter()
            .map(|r| [r.advice[0], r.advice[1], r.flow])
            .collect();
        let burn: Vec<[f64; 3]> = ours
            .iter()
            .map(|r| [r.burn[0], r.burn[1], f64::NAN])
            .collect();
        let label = |variant: usize| {
            let shaping = match variant {
                0 => "no shaping".to_string(),
                1 => "GAN-shaped, 128 demo states".to_string(),
                _ => format!(
                    "flow-shaped (4 MADE blocks of {}), 128 demo states",
                    hidden[0]
                ),
            };
            format!(
                "TD3 update, {} x {}, batch {batch}, {shaping}",
                hidden.len(),
                hidden[0]
            )
        };
        let mut row = |variant: usize, reference: String, rates: &[[f64; 3]]| {
            let (a, b) = (column(&advice, variant), column(rates, variant));
            if b.iter().any(|r| !r.is_finite()) {
                return;
            }
            rows.push([
                label(variant),
                format!("{:.1} updates/s", median_p99(&a).0),
                reference,
                format!("{:.1}", median_p99(&b).0),
                paired_ratio(&a, &b),
            ]);
        };
        for variant in [0, 1] {
            row(
                variant,
                "burn 0.22 autodiff (the same Rust update)".into(),
                &burn,
            );
        }
        for (r, rates) in references.iter().zip(&theirs) {
            for variant in [0, 1, 2] {
                let name = if r.name == "JAX" {
                    "JAX (jit, CleanRL's style)"
                } else {
                    "PyTorch (eager)"
                };
                row(variant, name.into(), rates);
            }
        }
    }
    // The simulator: the project's contact tasks, as configured and with the faster physics
    // (docs/sim.md), against MuJoCo's Fetch.
    if has(FETCH.name) {
        let variants: Vec<(&str, bool)> = ["peg_insertion", "pick_and_place"]
            .into_iter()
            .flat_map(|task| [(task, false), (task, true)])
            .collect();
        let configs: Vec<Config> = variants
            .iter()
            .map(|&(task, fast)| {
                let mut config = Config::embedded(task).expect("embedded config");
                if fast {
                    config.use_fast_physics();
                }
                config
            })
            .collect();
        let (mut env, mut raw) = (Vec::new(), Vec::new());
        let mut ours: Vec<(Vec<f64>, Vec<f64>)> = vec![Default::default(); configs.len()];
        for _ in 0..ROUNDS {
            let text = FETCH.run(python, &["2000".to_string()])?;
            let (Some(e), Some(r)) = (number_after(&text, "env:"), number_after(&text, "mj_step:"))
            else {
                anyhow::bail!(
                    "the MuJoCo benchmark printed no `env:` and `mj_step:` rates: {text}"
                );
            };
            env.push(e);
            raw.push(r);
            for (config, (episode, physics)) in configs.iter().zip(ours.iter_mut()) {
                let sim = run(config, 5_000, episodes);
                let simulated = config.task.episode_steps as f64 * config.policy_dt();
                episode.push(simulated / median_p99(&sim.episode_s).0);
                physics.push(config.sim.dt / (median_p99(&sim.contact_us).0 * 1e-6));
            }
        }
        for (((task, _), config), (episode, physics)) in variants.iter().zip(&configs).zip(&ours) {
            let setting = format!(
                "dt {} ms{}{}{}",
                config.sim.dt * 1e3,
                if config.sim.solver_iterations > 1 {
                    format!(" of {} substeps", config.sim.solver_iterations)
                } else {
                    String::new()
                },
                if config.sim.merge_fixed_links {
                    ", hand in link7"
                } else {
                    ""
                },
                if config.sim.rigid_fingers {
                    ", rigid fingers"
                } else {
                    ""
                }
            );
            rows.push([
                "simulated s per wall s, manipulation with contact, one core".into(),
                format!(
                    "{:.1}x ({task}, scripted expert episodes, {setting})",
                    median_p99(episode).0
                ),
                "MuJoCo FetchPickAndPlace-v4 env (2 ms x 20 substeps)".into(),
                format!("{:.1}x", median_p99(&env).0),
                paired_ratio(episode, &env),
            ]);
            if *task == "peg_insertion" {
                rows.push([
                    "physics alone, simulated s per wall s".into(),
                    format!(
                        "{:.1}x (peg pressed into the hole, {setting})",
                        median_p99(physics).0
                    ),
                    "MuJoCo raw mj_step, Fetch model (dt 2 ms)".into(),
                    format!("{:.1}x", median_p99(&raw).0),
                    paired_ratio(physics, &raw),
                ]);
            }
        }
    }
    if has(PINOCCHIO.name) {
        let ours = fk_jacobian_us(200_000);
        let urdf = std::env::temp_dir().join(format!("advice-compare-{}.urdf", std::process::id()));
        std::fs::write(&urdf, advice_urdf::PANDA_URDF)?;
        let text = PINOCCHIO.run(
            python,
            &[
                urdf.display().to_string(),
                advice_urdf::PANDA_TCP.to_string(),
                "200000".into(),
            ],
        );
        let _ = std::fs::remove_file(&urdf);
        if let Some(theirs) = number_after(&text?, ": ") {
            rows.push([
                "Panda FK + geometric Jacobian, per call".into(),
                format!("{ours:.3} us"),
                "pinocchio from Python".into(),
                format!("{theirs:.3} us"),
                paired_ratio(&[theirs], &[ours]),
            ]);
        }
    }
    println!();
    println!("| measurement | advice | reference | reference's | advice's speed / reference's |");
    println!("|---|---|---|---|---|");
    for r in &rows {
        println!("| {} | {} | {} | {} | {} |", r[0], r[1], r[2], r[3], r[4]);
    }
    if !missing.is_empty() {
        println!();
        println!("Not compared (install into the Python given with --python):");
        for m in &missing {
            println!("- {m}");
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::paired_ratio;

    #[test]
    fn a_paired_ratio_is_the_median_of_the_rounds_own_ratios() {
        // Rounds of 2/1, 3/1 and 4/2: the ratios 2, 3, 2, whatever the medians of the sides
        // (3 and 1) would give.
        assert_eq!(
            paired_ratio(&[2.0, 3.0, 4.0], &[1.0, 1.0, 2.0]),
            "2.00x (2.00-3.00)"
        );
        assert_eq!(paired_ratio(&[1.5], &[1.0]), "1.50x");
    }
}
