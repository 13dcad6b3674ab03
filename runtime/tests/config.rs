//! Config resolution: embedded defaults, files, `--set`, and the errors for bad input.

use advice_runtime::cli::config::{ConfigError, load};
use advice_runtime::tasks::TaskKind;

fn sets(s: &[&str]) -> Vec<String> {
    s.iter().map(|x| x.to_string()).collect()
}

#[test]
fn every_embedded_config_loads_and_round_trips() {
    for (name, _) in advice_runtime::cli::config::TASKS {
        let c = load(Some(name), None, &[]).unwrap();
        let file =
            std::env::temp_dir().join(format!("advice-config-{name}-{}.toml", std::process::id()));
        std::fs::write(&file, format!("preset = \"{name}\"\n{}", c.to_toml())).unwrap();
        assert_eq!(load(None, Some(&file), &[]).unwrap(), c, "{name}");
    }
}

#[test]
fn set_overrides_nested_fields_with_type_coercion() {
    let c = load(
        Some("peg2d"),
        None,
        &sets(&[
            "task.max_speed=1",
            "task.peg.hole_top=[0.5, 0.1, 0.2]",
            "expert.kind=suboptimal",
        ]),
    )
    .unwrap();
    assert_eq!(c.task.kind, TaskKind::Peg2d);
    assert_eq!(c.task.max_speed, 1.0);
    assert_eq!(c.task.peg.hole_top, [0.5, 0.1, 0.2]);
}

#[test]
fn unknown_keys_are_refused_with_the_known_ones() {
    let err = load(None, None, &sets(&["task.pegg.clearance=0.1"])).unwrap_err();
    let msg = err.to_string();
    assert!(
        matches!(err, ConfigError::UnknownKey { ref key, .. } if key == "task.pegg"),
        "{msg}"
    );
    assert!(
        msg.contains("peg") && msg.contains("episode_steps"),
        "{msg}"
    );
    let file = std::env::temp_dir().join(format!("advice-config-bad-{}.toml", std::process::id()));
    std::fs::write(&file, "[sim]\ndtt = 0.002\n").unwrap();
    let msg = load(None, Some(&file), &[]).unwrap_err().to_string();
    assert!(
        msg.contains(&file.display().to_string()) && msg.contains("sim.dtt"),
        "{msg}"
    );
}

#[test]
fn out_of_range_values_name_the_field_and_the_range() {
    for (set, key) in [
        ("task.episode_steps=0", "task.episode_steps"),
        ("sim.dt=1.0", "sim.dt"),
        ("task.max_speed=5", "task.max_speed"),
        ("expert.noise=-1", "expert.noise"),
        ("realtime.spin_us=1000", "realtime.spin_us"),
    ] {
        let msg = load(None, None, &sets(&[set])).unwrap_err().to_string();
        assert!(
            msg.contains(key) && msg.contains("allowed ["),
            "{set}: {msg}"
        );
    }
}

#[test]
fn wrong_types_bad_syntax_and_conflicts_are_refused() {
    assert!(matches!(
        load(None, None, &sets(&["task.max_speed=fast"])),
        Err(ConfigError::Type { .. })
    ));
    let msg = load(None, None, &sets(&["task.start_low=[1, 2]"]))
        .unwrap_err()
        .to_string();
    assert!(
        msg.contains("start_low") && msg.contains("length 3"),
        "{msg}"
    );
    assert_eq!(
        load(None, None, &sets(&["learn.td3.hidden=[64, 32]"]))
            .unwrap()
            .learn
            .td3
            .hidden,
        vec![64, 32]
    );
    assert!(matches!(
        load(None, None, &sets(&["task.max_speed"])),
        Err(ConfigError::BadSet(_))
    ));
    // A demonstration trim below -1 (every step) is refused, naming the key.
    for key in ["potential.rest_steps", "learn.demo_rest_steps"] {
        let msg = load(None, None, &sets(&[&format!("{key}=-2")]))
            .unwrap_err()
            .to_string();
        assert!(msg.contains(key) && msg.contains("[-1, "), "{msg}");
    }
    // The solver's velocity passes per substep: at least one.
    let msg = load(None, None, &sets(&["sim.pgs_iterations=0"]))
        .unwrap_err()
        .to_string();
    assert!(msg.contains("sim.pgs_iterations"), "{msg}");
    assert_eq!(
        load(None, None, &sets(&["sim.pgs_iterations=2"]))
            .unwrap()
            .sim
            .pgs_iterations,
        2
    );
    // Correlated exploration noise: below 1, where the process would never move.
    let msg = load(None, None, &sets(&["control.noise_correlation=1.0"]))
        .unwrap_err()
        .to_string();
    assert!(msg.contains("control.noise_correlation"), "{msg}");
    // The actor's ascent form only with the advice in the actor alone.
    let msg = load(None, None, &sets(&["learn.td3.actor_ascent=true"]))
        .unwrap_err()
        .to_string();
    assert!(
        msg.contains("learn.td3.actor_ascent") && msg.contains("shaped_critic"),
        "{msg}"
    );
    assert!(
        load(
            None,
            None,
            &sets(&[
                "learn.td3.actor_ascent=true",
                "learn.td3.shaped_critic=false",
                "learn.td3.critic_fade=100",
            ])
        )
        .unwrap()
        .learn
        .td3
        .actor_ascent
    );
    // The pull towards the greedy action needs a fade to weigh it.
    let msg = load(None, None, &sets(&["learn.td3.greedy_candidates=16"]))
        .unwrap_err()
        .to_string();
    assert!(
        msg.contains("learn.td3.greedy_candidates") && msg.contains("critic_fade"),
        "{msg}"
    );
    let msg = load(
        None,
        None,
        &sets(&[
            "learn.td3.greedy_candidates=5000",
            "learn.td3.critic_fade=100",
        ]),
    )
    .unwrap_err()
    .to_string();
    assert!(msg.contains("learn.td3.greedy_candidates"), "{msg}");
    // The fade started by the first reward, and the fade capped by the evidence, need a fade.
    for (key, value) in [("fade_on_reward", "true"), ("fade_evidence", "50")] {
        let set = format!("learn.td3.{key}={value}");
        let msg = load(None, None, &sets(&[set.as_str()]))
            .unwrap_err()
            .to_string();
        assert!(
            msg.contains(&format!("learn.td3.{key}")) && msg.contains("critic_fade"),
            "{msg}"
        );
        let td3 = load(
            None,
            None,
            &sets(&[set.as_str(), "learn.td3.critic_fade=100"]),
        )
        .unwrap()
        .learn
        .td3;
        let got = match key {
            "fade_on_reward" => td3.fade_on_reward.to_string(),
            _ => td3.fade_evidence.to_string(),
        };
        assert_eq!(got, value, "learn.td3.{key} was not taken");
    }
    // The deadline is one for the fade that waits for a reward.
    let msg = load(
        None,
        None,
        &sets(&["learn.td3.fade_deadline=2000", "learn.td3.critic_fade=100"]),
    )
    .unwrap_err()
    .to_string();
    assert!(
        msg.contains("learn.td3.fade_deadline") && msg.contains("fade_on_reward"),
        "{msg}"
    );
    // Self-imitation: a finite weight of at least 0, a batch, and the method's objective.
    for (set, named) in [
        (
            &["learn.td3.self_imitation=-1"][..],
            "learn.td3.self_imitation",
        ),
        (
            &[
                "learn.td3.self_imitation=1",
                "learn.td3.self_imitation_batch=0",
            ][..],
            "learn.td3.self_imitation_batch",
        ),
        (
            &[
                "learn.td3.self_imitation=1",
                "learn.td3.objective=\"td3_bc\"",
            ][..],
            "learn.td3.objective",
        ),
        (
            &["learn.td3.self_imitation=1", "learn.gail.enabled=true"][..],
            "GAIL",
        ),
    ] {
        let msg = load(None, None, &sets(set)).unwrap_err().to_string();
        assert!(msg.contains(named), "{set:?}: {msg}");
    }
    let td3 = load(
        None,
        None,
        &sets(&[
            "learn.td3.self_imitation=0.5",
            "learn.td3.self_imitation_batch=16",
        ]),
    )
    .unwrap()
    .learn
    .td3;
    assert_eq!((td3.self_imitation, td3.self_imitation_batch), (0.5, 16));
    // The successful demonstrations' share: below 0.95, and not beside successful_only.
    for (set, named) in [
        (
            &["potential.successful_share=-0.1"][..],
            "potential.successful_share",
        ),
        (&["potential.successful_share=0.99"][..], "0.95"),
        (&["potential.successful_share=nan"][..], "successful_share"),
        (
            &[
                "potential.successful_share=0.5",
                "potential.successful_only=true",
            ][..],
            "successful_only",
        ),
    ] {
        let msg = load(None, None, &sets(set)).unwrap_err().to_string();
        assert!(msg.contains(named), "{set:?}: {msg}");
    }
    let potential = load(None, None, &sets(&["potential.successful_share=0.5"]))
        .unwrap()
        .potential;
    assert_eq!(potential.successful_share, 0.5);
    // The memory of the search and its gate need a search.
    for key in ["greedy_memory", "greedy_gate"] {
        let msg = load(
            None,
            None,
            &sets(&[
                format!("learn.td3.{key}=true").as_str(),
                "learn.td3.critic_fade=100",
            ]),
        )
        .unwrap_err()
        .to_string();
        assert!(
            msg.contains(&format!("learn.td3.{key}")) && msg.contains("greedy_candidates"),
            "{msg}"
        );
    }
    // The gate drops Phi's gradient, which the shaped critic's objective needs as part of Q.
    let gated = [
        "learn.td3.greedy_memory=true",
        "learn.td3.greedy_gate=true",
        "learn.td3.greedy_candidates=16",
        "learn.td3.critic_fade=100",
    ];
    let msg = load(None, None, &sets(&gated)).unwrap_err().to_string();
    assert!(
        msg.contains("learn.td3.greedy_gate") && msg.contains("shaped_critic"),
        "{msg}"
    );
    let td3 = load(
        None,
        None,
        &sets(&[&gated[..], &["learn.td3.shaped_critic=false"]].concat()),
    )
    .unwrap()
    .learn
    .td3;
    assert!(td3.greedy_memory && td3.greedy_gate);
    assert!(matches!(
        load(Some("peg3d"), None, &[]),
        Err(ConfigError::UnknownTask(_))
    ));
    assert!(
        load(None, None, &sets(&["task.kind=\"walk\""]))
            .unwrap_err()
            .to_string()
            .contains("walk")
    );
    assert!(
        load(
            Some("peg_insertion"),
            None,
            &sets(&["expert.kind=suboptimal"])
        )
        .is_err()
    );
    let msg = load(
        Some("pick_and_place"),
        None,
        &sets(&["sim.rigid_fingers=true"]),
    )
    .unwrap_err()
    .to_string();
    assert!(
        msg.contains("sim.rigid_fingers") && msg.contains("pick and place"),
        "{msg}"
    );
    assert!(
        load(
            Some("peg_insertion"),
            None,
            &sets(&["sim.rigid_fingers=true"])
        )
        .is_ok()
    );
    // A lockstep wait with no iceoryx2 would wait for weights no learner can send.
    let msg = load(
        None,
        None,
        &sets(&["control.ipc=false", "control.lockstep_episodes=1"]),
    )
    .unwrap_err()
    .to_string();
    assert!(
        msg.contains("control.lockstep_episodes") && msg.contains("control.ipc"),
        "{msg}"
    );
    assert!(
        load(
            None,
            None,
            &sets(&["control.ipc=false", "control.lockstep_episodes=0"])
        )
        .is_ok()
    );
    let file = std::env::temp_dir().join(format!("advice-config-toml-{}.toml", std::process::id()));
    std::fs::write(&file, "[task\nkind = 1").unwrap();
    assert!(matches!(
        load(None, Some(&file), &[]),
        Err(ConfigError::Toml { .. })
    ));
    assert!(matches!(
        load(None, Some(std::path::Path::new("/no/such.toml")), &[]),
        Err(ConfigError::Io { .. })
    ));
}

#[test]
fn one_seed_sets_every_seed_of_a_run() {
    let c = load(
        Some("peg2d"),
        None,
        &advice_runtime::cli::config::seed_sets(7),
    )
    .unwrap();
    assert_eq!(
        (
            c.control.seed,
            c.learn.td3.seed,
            c.potential.gan.seed,
            c.potential.flow.seed
        ),
        (7, 7, 7, 7)
    );
    let d = load(Some("peg2d"), None, &[]).unwrap();
    assert_ne!(
        d.learn.td3.seed, 7,
        "the default is another seed, so the test means something"
    );
}
