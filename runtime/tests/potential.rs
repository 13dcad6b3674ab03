//! The GAN potential trained on recorded demonstrations ranks demonstrated (s, a) pairs above
//! the same states with other actions; checkpoints round-trip and bad files are refused.

use std::path::PathBuf;

use advice_policy::Rng;
use advice_policy::checkpoint::CheckpointError;
use advice_policy::gan::{GanConfig, GanPotential};
use advice_runtime::cli::config::Config;
use advice_runtime::tasks::demo::Demos;

fn temp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("advice-potential-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

fn demos(task: &str, expert: &str, file: &std::path::Path) -> DemoRows {
    let sets = vec![
        format!("expert.kind=\"{expert}\""),
        "expert.noise=0.05".to_string(),
    ];
    let config: Config = advice_runtime::cli::config::load(Some(task), None, &sets).unwrap();
    advice_runtime::tasks::demo::record(&config.demo_setup(), 10, 3, Some(file), |_| {}).unwrap();
    advice_runtime::learn::potential::demo_arrays(file).unwrap()
}

/// The peg2d config with `sets` applied.
fn peg2d_config(sets: &[&str]) -> Config {
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    advice_runtime::cli::config::load(Some("peg2d"), None, &sets).unwrap()
}

/// Records `episodes` peg2d demonstrations with `sets` and seed `seed` to `file`, and reads
/// them back.
fn record_peg2d(sets: &[&str], episodes: usize, seed: u64, file: &std::path::Path) -> Demos {
    let config = peg2d_config(sets);
    advice_runtime::tasks::demo::record(&config.demo_setup(), episodes, seed, Some(file), |_| {})
        .unwrap();
    advice_runtime::tasks::demo::read(file).unwrap()
}

/// Trains a peg2d potential of `kind` on `file` into a fresh temporary folder `dir` with
/// `sets`: the config it was trained with, and the folder.
fn train(kind: &str, file: &std::path::Path, dir: &str, sets: &[&str]) -> (Config, PathBuf) {
    let config = peg2d_config(sets);
    let dir = temp(dir);
    let _ = std::fs::remove_dir_all(&dir);
    advice_runtime::learn::potential::run(&config.potential_setup(), kind, file, &dir).unwrap();
    (config, dir)
}

/// [`train`] of a GAN potential.
fn train_gan(file: &std::path::Path, dir: &str, sets: &[&str]) -> (Config, PathBuf) {
    train("gan", file, dir, sets)
}

/// Demonstration rows as `demos` returns them: observations, actions, and their widths.
type DemoRows = (Vec<f32>, Vec<f32>, usize, usize);

/// A small flow trained on 10 optimal peg2d demonstrations recorded to `file`: the flow, its
/// NLL curve, and the demonstrations.
fn small_flow(file: &str) -> (advice_policy::flow::FlowPotential, Vec<f32>, DemoRows) {
    use advice_policy::flow::{FlowConfig, FlowPotential};
    let (obs, actions, n, m) = demos("peg2d", "optimal", &temp(file));
    let config = FlowConfig {
        hidden: 32,
        steps: 150,
        lr: 1e-3,
        ..Default::default()
    };
    let (flow, fit) = FlowPotential::train(&config, &obs, &actions, n, m, |_, _| {});
    (flow, fit.nll, (obs, actions, n, m))
}

/// P(Phi(s, a_demo) > Phi(s, a_other)) over demonstration states, with 5 uniformly random
/// other actions per state: the AUC of telling the demonstrated action from another one at the
/// same state.
fn auc(p: &GanPotential, obs: &[f32], actions: &[f32], n: usize, m: usize) -> f64 {
    let rows = obs.len() / n;
    let mut rng = Rng::new(8);
    let good = p.values(obs, actions, m);
    let (mut wins, mut total) = (0.0, 0.0);
    for _ in 0..5 {
        let random: Vec<f32> = (0..rows * m).map(|_| rng.range(-1.0, 1.0) as f32).collect();
        let bad = p.values(obs, &random, m);
        for (g, b) in good.iter().zip(&bad) {
            wins += if g > b {
                1.0
            } else if g == b {
                0.5
            } else {
                0.0
            };
            total += 1.0;
        }
    }
    wins / total
}

#[test]
fn gan_potential_ranks_demonstrated_actions_above_other_actions() {
    let file = temp("peg2d-sub.mcap");
    let (obs, actions, n, m) = demos("peg2d", "suboptimal", &file);
    let config = GanConfig {
        hidden: vec![128, 128],
        steps: 400,
        lr: 1e-3,
        ..Default::default()
    };
    let (potential, history) = GanPotential::train(&config, &obs, &actions, n, m, |_, _| {});
    assert_eq!(history.critic_loss.len(), config.steps);
    let score = auc(&potential, &obs, &actions, n, m);
    eprintln!("AUC demo vs random actions: {score:.3}");
    assert!(score >= 0.9, "AUC {score}");

    // The soft floor: Phi = eta * (logaddexp(z, -floor) + floor) of the unbounded eta * z, so
    // never below 0, about the unbounded potential plus eta * floor well above the floor and
    // about 0 well below it.
    let path = temp("phi.safetensors");
    potential.save(&path, &config, m).unwrap();
    let mut floored = GanPotential::load(&path, n, m).unwrap();
    floored.floor = 1.0;
    let mut rng = Rng::new(9);
    let random: Vec<f32> = (0..obs.len() / n * m)
        .map(|_| rng.range(-1.0, 1.0) as f32)
        .collect();
    let eta = potential.eta;
    let (mut above, mut below) = (0, 0);
    for acts in [&actions, &random] {
        let unbounded = potential.values(&obs, acts, m);
        let bounded = floored.values(&obs, acts, m);
        for (&u, &v) in unbounded.iter().zip(&bounded) {
            let z = u as f64 / eta;
            let expected = eta * ((z.exp() + (-1.0f64).exp()).ln() + 1.0);
            assert!(v >= 0.0, "floored Phi {v} < 0 (unbounded {u})");
            assert!(
                (v as f64 - expected).abs() < 1e-3 * eta,
                "{u} -> {v}, not {expected}"
            );
            if z > 1.0 {
                above += 1;
                assert!(
                    (v as f64 - (u as f64 + eta)).abs() < 0.13 * eta,
                    "{u} -> {v}"
                );
            } else if z < -3.0 {
                below += 1;
                assert!((v as f64) < 0.13 * eta, "{u} -> {v}");
            }
        }
        // Monotone: in order of the unbounded potential, the floored one never falls.
        let mut pairs: Vec<(f32, f32)> = unbounded.into_iter().zip(bounded).collect();
        pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
        for w in pairs.windows(2) {
            assert!(
                w[1].1 >= w[0].1 - 1e-4,
                "not monotone: {:?} then {:?}",
                w[0],
                w[1]
            );
        }
    }
    assert!(
        above > 0 && below > 0,
        "{above} above, {below} far below the floor"
    );

    // Round trip through safetensors: the same values, the floor kept.
    let floored_path = temp("phi-floored.safetensors");
    floored.save(&floored_path, &config, m).unwrap();
    let loaded = GanPotential::load(&floored_path, n, m).unwrap();
    assert_eq!(loaded.floor, 1.0);
    assert_eq!(
        loaded.values(&obs[..40], &random[..20], m),
        floored.values(&obs[..40], &random[..20], m)
    );
    let loaded = GanPotential::load(&path, n, m).unwrap();
    assert_eq!(
        loaded.values(&obs[..40], &actions[..20], m),
        potential.values(&obs[..40], &actions[..20], m)
    );
    // Another architecture, a corrupt file, a missing file: clear errors.
    assert!(matches!(
        GanPotential::load(&path, n + 1, m),
        Err(CheckpointError::Shape { .. })
    ));
    let corrupt = temp("corrupt.safetensors");
    std::fs::write(&corrupt, b"\x10\x00\x00\x00\x00\x00\x00\x00{not json}").unwrap();
    assert!(matches!(
        GanPotential::load(&corrupt, n, m),
        Err(CheckpointError::Format { .. })
    ));
    assert!(matches!(
        GanPotential::load(&temp("none.safetensors"), n, m),
        Err(CheckpointError::Io { .. })
    ));
}

#[test]
fn bad_demonstration_files_are_refused() {
    let file = temp("good.mcap");
    demos("peg2d", "optimal", &file);
    let bytes = std::fs::read(&file).unwrap();
    let truncated = temp("truncated.mcap");
    std::fs::write(&truncated, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let err = advice_runtime::learn::potential::demo_arrays(&truncated)
        .unwrap_err()
        .to_string();
    assert!(err.contains("truncated.mcap"), "{err}");
    // A log without demonstration steps.
    let empty = temp("no-episodes.mcap");
    let config = peg2d_config(&[]);
    advice_runtime::tasks::demo::record(&config.demo_setup(), 0, 1, Some(&empty), |_| {}).unwrap();
    let err = format!(
        "{:#}",
        advice_runtime::learn::potential::demo_arrays(&empty).unwrap_err()
    );
    assert!(err.contains("no demonstration steps"), "{err}");
}

#[test]
fn flow_potential_round_trips_and_loads_by_kind() {
    use advice_runtime::learn::potential::LoadedPotential;
    let (flow, nll, (obs, actions, n, m)) = small_flow("peg2d-flow.mcap");
    assert!(
        nll.last().unwrap() < &nll[0],
        "NLL did not fall: {} -> {}",
        nll[0],
        nll.last().unwrap()
    );
    let dir = temp("phi-flow");
    std::fs::create_dir_all(&dir).unwrap();
    flow.save(&dir.join("potential.safetensors"), m).unwrap();
    let LoadedPotential::Flow(loaded) = LoadedPotential::load(&dir, n, m).unwrap() else {
        panic!("not loaded as a flow")
    };
    assert_eq!(
        loaded.values(&obs[..40], &actions[..20], m),
        flow.values(&obs[..40], &actions[..20], m)
    );
    assert!(LoadedPotential::load(&dir, n, m + 1).is_err());
    // A flow file read as a GAN potential is refused, naming what it holds.
    let err = GanPotential::load(&dir.join("potential.safetensors"), n, m)
        .err()
        .unwrap()
        .to_string();
    assert!(
        err.contains("kind = gan") && err.contains("`flow`"),
        "{err}"
    );
    // Bounded form: Phi never goes below 0, however unlikely the pair (p -> 0 gives 0).
    let mut rng = Rng::new(1);
    let far: Vec<f32> = obs
        .iter()
        .map(|x| x + 50.0 * rng.range(-1.0, 1.0) as f32)
        .collect();
    let phis: Vec<f32> = flow
        .values(&far, &actions, m)
        .into_iter()
        .chain(flow.values(&obs, &actions, m))
        .collect();
    let low = phis.iter().copied().fold(f32::INFINITY, f32::min);
    assert!(
        phis.iter().all(|&p| p >= -1e-5),
        "Phi down to {low} (or NaN)"
    );
}

#[test]
fn the_profile_reads_the_flow_density_that_phi_is_made_of_and_ranks_demonstrations_first() {
    use advice_runtime::learn::potential::{LoadedPotential, Profile, Quantiles};
    let (flow, _, (obs, actions, n, m)) = small_flow("peg2d-profile.mcap");
    // Phi is the bounded form of the log density the profile reports, row by row.
    let lp = flow.log_prob_of_rows(&obs, &actions, m);
    let phi = flow.values(&obs, &actions, m);
    let k = flow.bounded_k;
    for (l, p) in lp.iter().zip(&phi) {
        let expected =
            flow.scale * ((*l as f64).max(-k) + (-((*l as f64) + k).abs()).exp().ln_1p() + k) / k;
        assert!(
            (expected - *p as f64).abs() < 1e-3 * expected.abs().max(1.0),
            "log p {l}: Phi {p}, expected {expected}"
        );
    }
    let dir = temp("phi-flow-profile");
    std::fs::create_dir_all(&dir).unwrap();
    flow.save(&dir.join("potential.safetensors"), m).unwrap();
    let loaded = LoadedPotential::load(&dir, n, m).unwrap();
    let profile = Profile::measure(&loaded, &obs, &actions, n, m, 3);
    let (demo_lp, random_lp) = (
        profile.log_p_demos.clone().unwrap(),
        profile.log_p_random_actions.clone().unwrap(),
    );
    assert_eq!(demo_lp, Quantiles::of(&lp));
    assert!(demo_lp.p50 > random_lp.p50, "{profile:?}");
    assert!(
        profile.phi_demos.p50 > profile.phi_random_actions.p50,
        "{profile:?}"
    );
    assert!((0.0..=1.0).contains(&profile.flat_share), "{profile:?}");
    // The same seed draws the same random actions.
    assert_eq!(profile, Profile::measure(&loaded, &obs, &actions, n, m, 3));
}

#[test]
fn quantiles_skip_values_that_are_not_finite() {
    use advice_runtime::learn::potential::Quantiles;
    let mut v: Vec<f32> = (1..=11).map(|x| x as f32).collect();
    v.push(f32::NAN);
    v.push(f32::NEG_INFINITY);
    let q = Quantiles::of(&v);
    assert_eq!(
        (q.p10, q.p25, q.p50, q.p75, q.p90, q.mean),
        (2.0, 4.0, 6.0, 9.0, 10.0, 6.0)
    );
    assert!(Quantiles::of(&[f32::NAN]).p50.is_nan());
}

#[test]
fn a_demonstration_with_a_nan_is_refused_naming_the_step() {
    // JSON has no NaN: a NaN observation is written as null, or as a string by other tools.
    let file = temp("nan.mcap");
    let mut w = mcap::WriteOptions::new()
        .create(std::io::BufWriter::new(
            std::fs::File::create(&file).unwrap(),
        ))
        .unwrap();
    let schema = w
        .add_schema("advice.DemoStep", "jsonschema", b"{}")
        .unwrap();
    let channel = w
        .add_channel(
            schema,
            advice_runtime::tasks::demo::STEP_TOPIC,
            "json",
            &Default::default(),
        )
        .unwrap();
    let meta = std::collections::BTreeMap::from([("task".to_string(), "peg2d".to_string())]);
    w.write_metadata(&mcap::records::Metadata {
        name: advice_runtime::tasks::demo::META_NAME.into(),
        metadata: meta,
    })
    .unwrap();
    let good = r#"{"episode":0,"step":0,"time":0.0,"obs":[0.1,0.2,0.3,0.4],"action":[0.5,0.5],"reward":-1.0,"next_obs":[0.1,0.2,0.3,0.4],"done":false,"success":false}"#;
    let bad = good
        .replacen("0.3,", "null,", 1)
        .replacen("\"step\":0", "\"step\":1", 1);
    for (i, data) in [good.to_string(), bad].iter().enumerate() {
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: i as u32 + 1,
            log_time: i as u64,
            publish_time: i as u64,
        };
        w.write_to_known_channel(&header, data.as_bytes()).unwrap();
    }
    w.finish().unwrap();
    drop(w);
    let err = format!(
        "{:#}",
        advice_runtime::learn::potential::demo_arrays(&file).unwrap_err()
    );
    assert!(
        err.contains("nan.mcap") && err.contains("message 2"),
        "{err}"
    );
}

#[test]
fn an_ensemble_is_the_mean_of_its_members_and_a_trained_folder_is_kept() {
    use advice_policy::td3::Potential;
    use advice_runtime::learn::potential::LoadedPotential;
    let file = temp("peg2d-ensemble.mcap");
    let (obs, actions, n, m) = demos("peg2d", "optimal", &file);
    let (config, dir) = train_gan(
        &file,
        "phi-ensemble",
        &[
            "potential.ensemble=3",
            "potential.gan.hidden=[32, 32]",
            "potential.gan.steps=30",
        ],
    );
    for k in 0..3 {
        assert!(dir.join(format!("potential-{k}.safetensors")).is_file());
        assert!(dir.join(format!("losses-{k}.csv")).is_file());
    }
    assert!(!dir.join("potential.safetensors").exists());
    let ensemble = LoadedPotential::load(&dir, n, m).unwrap();
    assert_eq!(ensemble.members(), 3);
    // Each member has its own seed, so they differ, and Phi is their mean.
    let (o, a) = (&obs[..20 * n], &actions[..20 * m]);
    let each: Vec<Vec<f32>> = (0..3)
        .map(|k| {
            GanPotential::load(&dir.join(format!("potential-{k}.safetensors")), n, m)
                .unwrap()
                .values(o, a, m)
        })
        .collect();
    assert_ne!(each[0], each[1]);
    let phi = ensemble.values(o, a, n, m);
    for (i, v) in phi.iter().enumerate() {
        let mean = (each[0][i] + each[1][i] + each[2][i]) / 3.0;
        assert!(
            (v - mean).abs() < 1e-5,
            "row {i}: {v} against the mean {mean}"
        );
    }
    // Training again into the folder is refused and leaves the members as they were.
    let before = std::fs::read(dir.join("potential-0.safetensors")).unwrap();
    let err = format!(
        "{:#}",
        advice_runtime::learn::potential::run(&config.potential_setup(), "gan", &file, &dir)
            .unwrap_err()
    );
    assert!(err.contains("already holds a potential"), "{err}");
    assert_eq!(
        std::fs::read(dir.join("potential-0.safetensors")).unwrap(),
        before
    );
    // A gap in the numbering is refused, naming the folder.
    std::fs::rename(
        dir.join("potential-1.safetensors"),
        dir.join("potential-7.safetensors"),
    )
    .unwrap();
    let err = format!("{:#}", LoadedPotential::load(&dir, n, m).err().unwrap());
    assert!(err.contains("without a gap"), "{err}");
}

#[test]
fn rest_trimming_keeps_each_demonstration_up_to_its_success_and_the_failed_ones_whole() {
    let file = temp("peg2d-rest.mcap");
    // Noisy suboptimal demonstrations: some episodes succeed late or not at all.
    let all = record_peg2d(
        &["expert.kind=\"suboptimal\"", "expert.noise=0.2"],
        12,
        5,
        &file,
    );
    let rest = 3;
    let trimmed = all.rest_trimmed(rest);
    assert_eq!(trimmed.episodes, all.episodes);
    let mut some_trimmed = false;
    for e in &all.episodes {
        let kept: Vec<usize> = trimmed
            .steps
            .iter()
            .filter(|s| s.episode == e.episode)
            .map(|s| s.step)
            .collect();
        match e.first_success {
            // Steps 0..=first + rest, in order, or the whole episode if it is shorter.
            Some(first) => {
                let expect: Vec<usize> = (0..e.length.min(first + rest + 1)).collect();
                assert_eq!(kept, expect, "episode {}", e.episode);
                some_trimmed |= e.length > first + rest + 1;
            }
            None => assert_eq!(
                kept,
                (0..e.length).collect::<Vec<_>>(),
                "episode {}",
                e.episode
            ),
        }
    }
    assert!(
        some_trimmed,
        "no episode had steps after its success to trim"
    );
    // The same steps, not copies that moved: each kept step equals the file's.
    for s in &trimmed.steps {
        assert!(all.steps.contains(s));
    }
    // A potential trains with the setting, and its config snapshot records it.
    let (config, dir) = train_gan(
        &file,
        "phi-rest",
        &[
            "potential.rest_steps=3",
            "potential.gan.hidden=[16, 16]",
            "potential.gan.steps=5",
        ],
    );
    assert_eq!(config.potential.rest_steps, 3);
    assert!(dir.join("potential.safetensors").is_file());
    let snapshot = std::fs::read_to_string(dir.join("config.toml")).unwrap();
    assert!(snapshot.contains("rest_steps = 3"), "{snapshot}");
}

#[test]
fn a_potential_on_some_observation_components_ignores_the_others_and_bad_lists_are_refused() {
    use advice_policy::td3::Potential;
    use advice_runtime::learn::potential::{LoadedPotential, OBSERVATION_FILE, select_columns};
    let file = temp("columns-demos.mcap");
    let (obs, actions, n, m) = demos("peg2d", "optimal", &file);
    assert_eq!(n, 4, "peg2d: the tip's x and z, then their velocities");
    let (_, dir) = train_gan(
        &file,
        "columns-gan",
        &[
            "potential.gan.steps=40",
            "potential.gan.hidden=[16, 16]",
            "potential.observation=[0, 1]",
        ],
    );
    assert_eq!(
        std::fs::read_to_string(dir.join(OBSERVATION_FILE))
            .unwrap()
            .trim(),
        "[0,1]"
    );
    let phi = LoadedPotential::load(&dir, n, m).unwrap();
    assert!(matches!(&phi, LoadedPotential::Columns { columns, .. } if columns == &[0, 1]));
    // The same network on the two components alone, loaded without the list, gives the same
    // values on the selected columns.
    let inner_dir = temp("columns-inner");
    let _ = std::fs::remove_dir_all(&inner_dir);
    std::fs::create_dir_all(&inner_dir).unwrap();
    std::fs::copy(
        dir.join("potential.safetensors"),
        inner_dir.join("potential.safetensors"),
    )
    .unwrap();
    let inner = LoadedPotential::load(&inner_dir, 2, m).unwrap();
    assert!(
        LoadedPotential::load(&inner_dir, n, m).is_err(),
        "a two-wide potential on four"
    );
    let values = phi.values(&obs, &actions, n, m);
    assert_eq!(
        values,
        inner.values(&select_columns(&obs, n, &[0, 1]), &actions, 2, m)
    );
    // The tensor path (the burn learner's) takes the same columns.
    let device = burn::tensor::Device::flex().autodiff();
    let rows = obs.len() / n;
    let tensors = phi.phi(
        advice_policy::nets::tensor2(obs.clone(), rows, n, &device),
        advice_policy::nets::tensor2(actions.clone(), rows, m, &device),
    );
    for (t, v) in advice_policy::nets::values(&tensors).iter().zip(&values) {
        assert!(
            (t - v).abs() <= 1e-4 * v.abs().max(1.0),
            "tensor {t} against rows {v}"
        );
    }
    // Velocities changed: the same values and gradients; a position changed: other values.
    let mut moved = obs.clone();
    for row in moved.chunks_mut(n) {
        row[2] += 0.5;
        row[3] -= 0.5;
    }
    assert_eq!(
        phi.phi_and_grad(&moved, &actions, n, m, false),
        phi.phi_and_grad(&obs, &actions, n, m, false)
    );
    let mut shifted = obs.clone();
    for row in shifted.chunks_mut(n) {
        row[0] += 0.05;
    }
    assert_ne!(phi.values(&shifted, &actions, n, m), values);
    // The profile measures the potential on what it sees.
    let profile: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("profile.json")).unwrap()).unwrap();
    assert!(
        profile["phi_demos"]["p50"].as_f64().unwrap().is_finite(),
        "{profile}"
    );
    // A list the task cannot have is refused when the config loads, naming the key.
    for bad in ["[0, 4]", "[1, 1]"] {
        let set = format!("potential.observation={bad}");
        let err = advice_runtime::cli::config::load(Some("peg2d"), None, &[set])
            .unwrap_err()
            .to_string();
        assert!(err.contains("potential.observation"), "{bad}: {err}");
    }
    // A damaged list in a potential's folder: refused, naming the file.
    std::fs::write(dir.join(OBSERVATION_FILE), "[0, \"x\"]").unwrap();
    let err = format!("{:#}", LoadedPotential::load(&dir, n, m).err().unwrap());
    assert!(err.contains(OBSERVATION_FILE), "{err}");
    std::fs::write(dir.join(OBSERVATION_FILE), "[0, 9]").unwrap();
    let err = format!("{:#}", LoadedPotential::load(&dir, n, m).err().unwrap());
    assert!(err.contains("component 9"), "{err}");
}

/// A small flow on the peg's position fitted to `file` in `dir` with one more `key` setting;
/// its folder.
fn fit_small_flow(file: &std::path::Path, dir: &str, key: &str) -> PathBuf {
    let sets = [
        "potential.flow.hidden=32",
        "potential.flow.steps=300",
        "potential.flow.lr=0.001",
        "potential.observation=[0, 1]",
        key,
    ];
    train("flow", file, dir, &sets).1
}

/// Mean `Phi` of each demonstrated pair, split by whether its episode reached the goal:
/// (successful episodes, failed ones).
fn phi_by_outcome(dir: &std::path::Path, demos: &Demos) -> (f64, f64) {
    use advice_policy::td3::Potential;
    let (obs, actions, n, m) = advice_runtime::learn::potential::arrays(demos);
    let phi = advice_runtime::learn::potential::LoadedPotential::load(dir, n, m)
        .unwrap()
        .values(&obs, &actions, n, m);
    let good = demos.successful();
    let (mut sums, mut counts) = ([0.0f64; 2], [0usize; 2]);
    for (s, v) in demos.steps.iter().zip(&phi) {
        let k = usize::from(!good.episodes.iter().any(|e| e.episode == s.episode));
        sums[k] += f64::from(*v);
        counts[k] += 1;
    }
    assert!(counts[0] > 0 && counts[1] > 0, "{counts:?}");
    (sums[0] / counts[0] as f64, sums[1] / counts[1] as f64)
}

#[test]
fn a_potential_fitted_to_the_successful_demonstrations_leaves_the_failed_ones_out() {
    // Half of the demonstrators aim 40 mm beside the hole and push on the fixture.
    let file = temp("peg2d-missing.mcap");
    let all = record_peg2d(&["expert.fail_share=0.5"], 12, 3, &file);
    let good = all.successful();
    let failed = all.episodes.len() - good.episodes.len();
    assert!(failed > 0 && !good.episodes.is_empty(), "{failed} failed");
    assert!(good.episodes.iter().all(|e| e.first_success.is_some()));
    assert!(
        good.steps
            .iter()
            .all(|s| good.episodes.iter().any(|e| e.episode == s.episode))
    );
    let kept_steps: usize = good.episodes.iter().map(|e| e.length).sum();
    assert_eq!(good.steps.len(), kept_steps);
    // The same flow fitted to every demonstration and to the successful ones: the second
    // rates the failed demonstrators' pairs lower against the successful ones'.
    let every = fit_small_flow(&file, "phi-every", "potential.successful_only=false");
    let (every_good, every_failed) = phi_by_outcome(&every, &all);
    let only = fit_small_flow(&file, "phi-successful", "potential.successful_only=true");
    let (only_good, only_failed) = phi_by_outcome(&only, &all);
    assert!(
        only_good - only_failed > every_good - every_failed + 0.5,
        "successful only: {only_good:.3} vs {only_failed:.3}; every one: {every_good:.3} vs {every_failed:.3}"
    );
    // Demonstrations of which none reaches the goal are refused, and no potential is written.
    let none = temp("peg2d-all-missing.mcap");
    record_peg2d(&["expert.fail_share=1.0"], 3, 3, &none);
    let config = peg2d_config(&["potential.successful_only=true"]);
    let dir = temp("phi-none");
    let _ = std::fs::remove_dir_all(&dir);
    let err = format!(
        "{:#}",
        advice_runtime::learn::potential::run(&config.potential_setup(), "flow", &none, &dir)
            .unwrap_err()
    );
    assert!(
        err.contains("none of its 3 demonstrations reaches the goal")
            && err.contains("peg2d-all-missing.mcap"),
        "{err}"
    );
    assert!(!dir.join("potential.safetensors").exists());
}

#[test]
fn a_potential_with_the_successful_share_weights_the_successes_and_keeps_the_failed_ones() {
    // Three demonstrators in four aim 40 mm beside the hole and push on the fixture.
    let file = temp("peg2d-missing-75.mcap");
    let all = record_peg2d(&["expert.fail_share=0.75"], 12, 5, &file);
    let good_steps = all.successful().steps.len();
    assert!(
        good_steps > 0 && good_steps < all.steps.len() / 2,
        "{good_steps} of {} steps successful",
        all.steps.len()
    );
    // The repeat is the least whole number that makes the successful steps half of all.
    let (weighted, repeat) = all.successful_weighted(0.5);
    let other = all.steps.len() - good_steps;
    assert!(repeat > 1 && repeat * good_steps >= other, "{repeat}");
    assert!((repeat - 1) * good_steps < other, "{repeat}");
    assert_eq!(weighted.steps.len(), other + repeat * good_steps);
    assert_eq!(weighted.episodes, all.episodes);
    // The originals come first, in order; the copies are the successful steps.
    assert_eq!(weighted.steps[..all.steps.len()], all.steps[..]);
    let good = all.successful();
    assert!(
        weighted.steps[all.steps.len()..]
            .chunks(good_steps)
            .all(|copy| copy == &good.steps[..])
    );
    // A share already met, and a file of which none succeeds: nothing repeated.
    assert_eq!(all.successful_weighted(0.1).1, 1);
    let none = temp("peg2d-none-75.mcap");
    let failed = record_peg2d(&["expert.fail_share=1.0"], 3, 3, &none);
    let (same, one) = failed.successful_weighted(0.5);
    assert_eq!((one, same.steps.len()), (1, failed.steps.len()));
    // The same flow fitted to every demonstration once and with the successful ones at half:
    // the second rates the failed demonstrators' pairs lower against the successful ones'.
    let every = fit_small_flow(&file, "phi-share-0", "potential.successful_share=0");
    let (every_good, every_failed) = phi_by_outcome(&every, &all);
    let half = fit_small_flow(&file, "phi-share-half", "potential.successful_share=0.5");
    let (half_good, half_failed) = phi_by_outcome(&half, &all);
    println!(
        "successful at half: {half_good:.3} vs {half_failed:.3}; each once: {every_good:.3} vs {every_failed:.3}"
    );
    assert!(
        half_good - half_failed > every_good - every_failed + 0.2,
        "successful at half: {half_good:.3} vs {half_failed:.3}; each once: {every_good:.3} vs {every_failed:.3}"
    );
}
