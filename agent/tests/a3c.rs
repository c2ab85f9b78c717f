//! The A3C update's behaviour around the loss (the loss itself is checked against PyTorch in
//! pytorch_reference.rs): state carrying, clipping, errors, a few learning steps.

use rally_agent::a3c::{
    compute_batch_gradients, compute_gradients, A3cConfig, Rollout, RolloutStep,
};
use rally_agent::model::{ActorCritic, EncoderKind, HeadKind, ModelConfig, PolicyInput, Sampling};
use rally_agent::optim::{RmsProp, RmsPropConfig};
use rally_agent::Action;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tch::Device;

fn observation(cfg: &ModelConfig, rng: &mut ChaCha8Rng, prev: Option<Action>) -> PolicyInput {
    PolicyInput {
        image: (0..cfg.image_bytes()).map(|_| rng.random()).collect(),
        speed_mps: rng.random_range(0.0..30.0),
        prev_action: prev,
    }
}

/// Stepping with `act` and recomputing in `compute_gradients` agree on the values and on the
/// state carried into the next rollout, which then works without touching the old graph.
#[test]
fn act_and_the_loss_see_the_same_network() {
    tch::manual_seed(5);
    for head in [HeadKind::Discrete, HeadKind::Continuous] {
        let cfg = ModelConfig::new(EncoderKind::Mnih, head);
        let mut model = ActorCritic::new(&cfg, Device::Cpu);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut state = model.initial_state();
        let mut prev = None;
        for _rollout in 0..2 {
            let initial_state = state.clone();
            let mut steps = Vec::new();
            let mut values = Vec::new();
            for _ in 0..5 {
                let obs = observation(&cfg, &mut rng, prev);
                let (action, value, next) =
                    model.act(&obs, &state, Sampling::Sample, &mut rng).unwrap();
                values.push(value);
                steps.push(RolloutStep {
                    observation: obs,
                    action,
                    reward: 0.5,
                });
                state = next;
                prev = Some(action);
            }
            let rollout = Rollout {
                initial_state,
                steps,
                bootstrap: Some(observation(&cfg, &mut rng, prev)),
            };
            // The batched unroll (the loss's path) gives the values act gave step by step.
            let obs: Vec<&PolicyInput> = rollout.steps.iter().map(|s| &s.observation).collect();
            let unrolled = tch::no_grad(|| model.unroll(&obs, &rollout.initial_state)).unwrap();
            let batched = Vec::<f32>::try_from(unrolled.values).unwrap();
            for (a, b) in values.iter().zip(&batched) {
                assert!(
                    (a - b).abs() < 1e-5 * (1.0 + b.abs()),
                    "{head}: value {a} vs {b}"
                );
            }
            // The shared features' health, from the same unroll: per step, the share of the
            // encoder's outputs at 0 and of the LSTM's outputs beyond 0.95, summed.
            let per_step = |mask: tch::Tensor| {
                Vec::<f64>::try_from(mask.to_kind(tch::Kind::Double).mean_dim(
                    1,
                    false,
                    tch::Kind::Double,
                ))
                .unwrap()
                .iter()
                .sum::<f64>()
            };
            let zero = per_step(unrolled.features.eq(0.0));
            let saturated = per_step(unrolled.hidden.abs().gt(0.95));
            let features_abs = per_step(unrolled.features.abs());
            let hidden_abs = per_step(unrolled.hidden.abs());
            let (grads, stats, final_state) =
                compute_gradients(&mut model, &rollout, &A3cConfig::default()).unwrap();
            assert_eq!(stats.steps, 5);
            assert!((stats.features_zero_sum - zero).abs() < 1e-9, "{head}");
            assert!(
                (stats.lstm_saturated_sum - saturated).abs() < 1e-9,
                "{head}"
            );
            assert!(
                (stats.features_abs_sum - features_abs).abs() < 1e-6,
                "{head}"
            );
            assert!((stats.hidden_abs_sum - hidden_abs).abs() < 1e-6, "{head}");
            assert!(hidden_abs > 0.0 && hidden_abs < 5.0, "{head}: {hidden_abs}");
            // A fresh ReLU layer has units at 0 and units above it.
            assert!(zero > 0.0 && zero < 5.0, "{head}: {zero}");
            assert!(grads.all_finite() && stats.grad_norm > 0.0);
            let diff = (&final_state.h - &state.h).abs().max().double_value(&[]);
            assert!(diff < 1e-5, "{head}: carried state differs by {diff}");
            assert!(!final_state.h.requires_grad());
            // The model's own gradients are left zeroed.
            let g = model.parameter("value.bias").unwrap().grad();
            assert!(!g.defined() || g.abs().sum(tch::Kind::Float).double_value(&[]) == 0.0);
            state = final_state;
        }
    }
}

/// A rollout of `len` steps from a state one random step away from zeros (so that rollouts
/// start from different states), bootstrapped unless `ended`.
fn random_rollout(model: &ActorCritic, rng: &mut ChaCha8Rng, len: usize, ended: bool) -> Rollout {
    let cfg = model.config().clone();
    let warm_up = observation(&cfg, rng, None);
    let (_, _, initial_state) = model
        .act(&warm_up, &model.initial_state(), Sampling::Sample, rng)
        .unwrap();
    let steps = (0..len)
        .map(|_| {
            let prev = Action::Class(rng.random_range(0..32));
            RolloutStep {
                observation: observation(&cfg, rng, Some(prev)),
                action: Action::Class(rng.random_range(0..32)),
                reward: rng.random_range(-1.0..1.0),
            }
        })
        .collect();
    let bootstrap = (!ended).then(|| observation(&cfg, rng, None));
    Rollout {
        initial_state,
        steps,
        bootstrap,
    }
}

/// A batch of rollouts is one update whose gradient is the sum of theirs: rollouts of equal
/// length share the LSTM batch, others go alone; ended and bootstrapped ones mix.
#[test]
fn a_batch_of_rollouts_is_the_sum_of_its_rollouts() {
    tch::manual_seed(8);
    let cfg = ModelConfig::new(EncoderKind::Mnih, HeadKind::Discrete);
    let mut model = ActorCritic::new(&cfg, Device::Cpu);
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let rollouts = vec![
        random_rollout(&model, &mut rng, 5, false),
        random_rollout(&model, &mut rng, 5, true),
        random_rollout(&model, &mut rng, 2, false),
        random_rollout(&model, &mut rng, 1, false),
        random_rollout(&model, &mut rng, 5, false),
    ];
    let unclipped = A3cConfig {
        max_grad_norm: 1e9,
        ..Default::default()
    };
    let (batch, stats, states) =
        compute_batch_gradients(&mut model, &rollouts, &unclipped).unwrap();
    assert_eq!(stats.steps, 18);
    assert_eq!(states.len(), rollouts.len());
    let mut sum = None;
    let mut total = 0.0;
    for (rollout, state) in rollouts.iter().zip(&states) {
        let (grads, one, alone) = compute_gradients(&mut model, rollout, &unclipped).unwrap();
        total += f64::from(one.total);
        let diff = (&alone.h - &state.h).abs().max().double_value(&[]);
        assert!(diff < 1e-5, "state after the rollout differs by {diff}");
        match &mut sum {
            None => sum = Some(grads),
            Some(sum) => sum.add_(&grads).unwrap(),
        }
    }
    let sum = sum.unwrap();
    assert!((f64::from(stats.total) - total).abs() < 1e-4 * (1.0 + total.abs()));
    for ((name, a), (_, b)) in batch.iter().zip(sum.iter()) {
        let scale = b.abs().max().double_value(&[]) + 1e-6;
        let diff = (a - b).abs().max().double_value(&[]);
        assert!(
            diff <= 1e-4 * scale,
            "{name}: differs by {diff} (max {scale})"
        );
    }
    // Clipped once, as one update.
    let (clipped, _, _) = compute_batch_gradients(
        &mut model,
        &rollouts,
        &A3cConfig {
            max_grad_norm: 0.5,
            ..Default::default()
        },
    )
    .unwrap();
    assert!((clipped.global_norm() - 0.5).abs() < 1e-4);
    assert!(compute_batch_gradients(&mut model, &[], &unclipped).is_err());
}

#[test]
fn clipping_and_errors() {
    tch::manual_seed(6);
    let cfg = ModelConfig::new(EncoderKind::Mnih, HeadKind::Discrete);
    let mut model = ActorCritic::new(&cfg, Device::Cpu);
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let step = |rng: &mut ChaCha8Rng, r: f32| RolloutStep {
        observation: observation(&cfg, rng, None),
        action: Action::Class(3),
        reward: r,
    };
    let rollout = Rollout {
        initial_state: model.initial_state(),
        steps: vec![step(&mut rng, 50.0)],
        bootstrap: None,
    };
    let tight = A3cConfig {
        max_grad_norm: 0.25,
        ..Default::default()
    };
    let (grads, stats, _) = compute_gradients(&mut model, &rollout, &tight).unwrap();
    assert!(stats.grad_norm > 0.25);
    assert!(
        (grads.global_norm() - 0.25).abs() < 1e-4,
        "{}",
        grads.global_norm()
    );
    let loose = A3cConfig {
        max_grad_norm: 1e9,
        ..Default::default()
    };
    let (mut sum, _, _) = compute_gradients(&mut model, &rollout, &loose).unwrap();
    let norm = sum.global_norm();
    assert!((norm - stats.grad_norm as f64).abs() < 1e-3 * norm);
    // max_grad_norm 0: not clipped at all (not scaled to nothing).
    let off = A3cConfig {
        max_grad_norm: 0.0,
        ..Default::default()
    };
    let (whole, whole_stats, _) = compute_gradients(&mut model, &rollout, &off).unwrap();
    assert!((whole.global_norm() - norm).abs() < 1e-3 * norm);
    assert!(!whole_stats.clipped && stats.clipped);
    sum.add_(&grads).unwrap();
    assert!(sum.global_norm() > norm);

    let empty = Rollout {
        initial_state: model.initial_state(),
        steps: vec![],
        bootstrap: None,
    };
    assert!(compute_gradients(&mut model, &empty, &A3cConfig::default()).is_err());
    let mut bad = rollout.clone();
    bad.steps[0].observation.image.truncate(100);
    let e = compute_gradients(&mut model, &bad, &A3cConfig::default()).unwrap_err();
    assert!(e.to_string().contains("bytes"), "{e}");
    let mut nan = rollout.clone();
    nan.steps[0].reward = f32::NAN;
    assert!(compute_gradients(&mut model, &nan, &A3cConfig::default()).is_err());
}

/// A few hundred updates (with a large learning rate) on a bandit (the same frame; class 7 pays 1, the others 0) raise the
/// probability of class 7: loss, optimizer and sampling pull the right way.
#[test]
fn learns_a_bandit() {
    tch::manual_seed(7);
    tch::set_num_threads(1);
    let cfg = ModelConfig {
        image_width: 36,
        image_height: 36,
        lstm_size: 32,
        ..ModelConfig::new(EncoderKind::Mnih, HeadKind::Discrete)
    };
    let mut model = ActorCritic::new(&cfg, Device::Cpu);
    let mut opt = RmsProp::new(
        &model,
        RmsPropConfig {
            lr: 0.03,
            eps: 0.1, // the paper's (configs/paper.toml): steps of a size this test was tuned for
            ..Default::default()
        },
    );
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let obs = observation(&cfg, &mut rng, None);
    let p7 = |m: &ActorCritic| m.policy_and_value(&obs, &m.initial_state()).unwrap().0[7];
    let before = p7(&model);
    for _ in 0..400 {
        let (action, _, _) = model
            .act(&obs, &model.initial_state(), Sampling::Sample, &mut rng)
            .unwrap();
        let reward = if action == Action::Class(7) { 1.0 } else { 0.0 };
        let rollout = Rollout {
            initial_state: model.initial_state(),
            steps: vec![RolloutStep {
                observation: obs.clone(),
                action,
                reward,
            }],
            bootstrap: None,
        };
        let (grads, _, _) = compute_gradients(&mut model, &rollout, &A3cConfig::default()).unwrap();
        opt.apply(&mut model, &grads, 0).unwrap();
    }
    let after = p7(&model);
    assert!(
        after > 0.5 && after > 10.0 * before,
        "p(7) {before} -> {after}"
    );
}
