//! Weights and gradients through the bus messages, and checkpoints on disk.

use std::path::{Path, PathBuf};
use std::process::Command;

use rally_agent::a3c::{compute_gradients, A3cConfig, Rollout, RolloutStep};
use rally_agent::checkpoint::{self, Counters};
use rally_agent::codec::{
    decode_gradients, encode_gradients, encode_weights, load_weights, CodecError, GradientsMeta,
};
use rally_agent::model::{ActorCritic, EncoderKind, HeadKind, ModelConfig, PolicyInput};
use rally_agent::optim::{RmsProp, RmsPropConfig};
use rally_agent::{Action, Dtype, Gradients};
use tch::{Device, Kind, Tensor};

fn mnih() -> ModelConfig {
    ModelConfig::new(EncoderKind::Mnih, HeadKind::Discrete)
}

fn flat(t: &Tensor) -> Vec<f32> {
    Vec::<f32>::try_from(t.flatten(0, -1)).unwrap()
}

fn same_parameters(a: &ActorCritic, b: &ActorCritic) -> bool {
    a.parameters()
        .iter()
        .zip(b.parameters())
        .all(|((n, x), (m, y))| n == m && x.equal(y))
}

/// Gradients of a real rollout (so that every tensor has non-zero entries).
fn some_gradients(model: &mut ActorCritic) -> Gradients {
    let obs = |k: u8| PolicyInput {
        image: (0..model.config().image_bytes())
            .map(|i| (i as u8).wrapping_mul(k))
            .collect(),
        speed_mps: 12.0,
        prev_action: Some(Action::Class(k as u32)),
    };
    let rollout = Rollout {
        initial_state: model.initial_state(),
        steps: (1..4)
            .map(|k| RolloutStep {
                observation: obs(k),
                action: Action::Class(k as u32 * 3),
                reward: 1.0,
            })
            .collect(),
        bootstrap: Some(obs(7)),
    };
    compute_gradients(model, &rollout, &A3cConfig::default())
        .unwrap()
        .0
}

#[test]
fn weights_round_trip_in_f32_exactly_and_bf16_closely() {
    tch::manual_seed(1);
    let a = ActorCritic::new(&mnih(), Device::Cpu);
    let mut b = ActorCritic::new(&mnih(), Device::Cpu);
    assert!(!same_parameters(&a, &b));

    let msg = encode_weights(&a, 7, 1234, Dtype::F32);
    assert_eq!(
        (msg.version, msg.env_steps, msg.model.as_str()),
        (7, 1234, "mnih/discrete")
    );
    let names: Vec<&str> = msg.tensors.iter().map(|t| t.name.as_str()).collect();
    let mut sorted = names.clone();
    sorted.sort();
    assert_eq!(names, sorted, "tensors are sorted by name");
    assert_eq!(
        msg.tensors.iter().map(|t| t.data.len()).sum::<usize>(),
        4 * a.num_parameters()
    );
    load_weights(&mut b, &msg).unwrap();
    assert!(same_parameters(&a, &b));

    // The message is a snapshot: changing the model afterwards does not change it.
    tch::no_grad(|| {
        let _ = a
            .parameter("value.bias")
            .unwrap()
            .shallow_clone()
            .fill_(42.0);
    });
    assert_ne!(
        &msg.tensors
            .iter()
            .find(|t| t.name == "value.bias")
            .unwrap()
            .data[..],
        &42f32.to_le_bytes()[..]
    );

    let half = encode_weights(&a, 8, 0, Dtype::Bf16);
    assert_eq!(
        half.tensors.iter().map(|t| t.data.len()).sum::<usize>(),
        2 * a.num_parameters()
    );
    load_weights(&mut b, &half).unwrap();
    for ((name, x), (_, y)) in a.parameters().iter().zip(b.parameters()) {
        let (x, y) = (flat(x), flat(y));
        for (p, q) in x.iter().zip(&y) {
            assert!((p - q).abs() <= p.abs() / 256.0, "{name}: {p} vs {q}");
        }
    }
    assert_eq!(b.parameter("value.bias").unwrap().double_value(&[0]), 42.0);
}

#[test]
fn gradients_round_trip() {
    tch::manual_seed(2);
    let mut model = ActorCritic::new(&mnih(), Device::Cpu);
    let grads = some_gradients(&mut model);
    assert!(grads.global_norm() > 0.0);
    let meta = GradientsMeta {
        base_version: 3,
        actor: "a".into(),
        worker: 2,
        model: model.id(),
        env_steps: 3,
        rollouts: 1,
        ..Default::default()
    };
    for dtype in [Dtype::F32, Dtype::Bf16] {
        let msg = encode_gradients(&grads, dtype, &meta);
        assert_eq!((msg.base_version, msg.worker, msg.env_steps), (3, 2, 3));
        let back = decode_gradients(&model, &msg).unwrap();
        assert_eq!(back.names(), grads.names());
        for ((name, g), (_, h)) in grads.iter().zip(back.iter()) {
            if dtype == Dtype::F32 {
                assert!(g.equal(h), "{name}");
            } else {
                let diff = (g - h).abs().max().double_value(&[]);
                let size = g.abs().max().double_value(&[]);
                assert!(diff <= size / 256.0, "{name}: {diff} vs {size}");
            }
        }
    }
}

#[test]
fn decoding_refuses_bad_messages_and_names_the_problem() {
    tch::manual_seed(3);
    let mut model = ActorCritic::new(&mnih(), Device::Cpu);
    let before = encode_weights(&model, 0, 0, Dtype::F32);
    let good = encode_weights(&ActorCritic::new(&mnih(), Device::Cpu), 1, 0, Dtype::F32);
    let refuse = |model: &mut ActorCritic, change: &dyn Fn(&mut rally_proto::bus::Weights)| {
        let mut w = good.clone();
        change(&mut w);
        let e = load_weights(model, &w).unwrap_err();
        // Nothing was loaded.
        assert_eq!(encode_weights(model, 0, 0, Dtype::F32), before);
        e
    };
    let e = refuse(&mut model, &|w| w.model = "paper/discrete".into());
    assert!(matches!(e, CodecError::Model { .. }));
    assert!(e.to_string().contains("paper/discrete"), "{e}");

    let e = refuse(&mut model, &|w| {
        w.tensors.remove(3);
    });
    assert_eq!(e, CodecError::Missing(good.tensors[3].name.clone()));

    let e = refuse(&mut model, &|w| {
        let mut extra = w.tensors[0].clone();
        extra.name = "conv9.weight".into();
        w.tensors.push(extra);
    });
    assert_eq!(
        e.to_string(),
        "tensor conv9.weight: not a parameter of this model"
    );

    let e = refuse(&mut model, &|w| {
        let dup = w.tensors[2].clone();
        w.tensors.push(dup);
    });
    assert_eq!(e, CodecError::Duplicate(good.tensors[2].name.clone()));

    let e = refuse(&mut model, &|w| {
        let t = w
            .tensors
            .iter_mut()
            .find(|t| t.name == "conv2.weight")
            .unwrap();
        t.shape = vec![32, 16, 2, 8];
    });
    assert_eq!(
        e.to_string(),
        "tensor conv2.weight: shape [32, 16, 2, 8], expected [32, 16, 4, 4]"
    );

    let e = refuse(&mut model, &|w| {
        w.tensors[1].data.pop();
    });
    assert!(matches!(e, CodecError::DataSize { .. }), "{e}");
    assert!(e.to_string().contains(&good.tensors[1].name), "{e}");

    let e = refuse(&mut model, &|w| {
        w.tensors[1].dtype = Dtype::Unspecified as i32
    });
    assert!(matches!(e, CodecError::Dtype { .. }), "{e}");
    let e = refuse(&mut model, &|w| w.tensors[1].dtype = 99);
    assert!(matches!(e, CodecError::Dtype { dtype: 99, .. }), "{e}");

    let e = refuse(&mut model, &|w| {
        let t = w
            .tensors
            .iter_mut()
            .find(|t| t.name == "fc.weight")
            .unwrap();
        t.data[40..44].copy_from_slice(&f32::NAN.to_le_bytes());
    });
    assert!(
        matches!(e, CodecError::NonFinite { ref name, index: 10, .. } if name == "fc.weight"),
        "{e}"
    );

    // Infinity in bf16 (0x7f80), in a gradients message.
    let grads = some_gradients(&mut model);
    let meta = GradientsMeta {
        model: model.id(),
        ..Default::default()
    };
    let mut msg = encode_gradients(&grads, Dtype::Bf16, &meta);
    msg.tensors[5].data[2..4].copy_from_slice(&0x7f80u16.to_le_bytes());
    let e = decode_gradients(&model, &msg).unwrap_err();
    assert!(
        matches!(e, CodecError::NonFinite { index: 1, value, .. } if value.is_infinite()),
        "{e}"
    );
    assert!(
        e.to_string()
            .starts_with(&format!("tensor {}:", msg.tensors[5].name)),
        "{e}"
    );
    let mut msg = encode_gradients(&grads, Dtype::F32, &meta);
    msg.model = "paper/continuous".into();
    assert!(matches!(
        decode_gradients(&model, &msg),
        Err(CodecError::Model { .. })
    ));

    // Order does not matter for decoding.
    let mut shuffled = good.clone();
    shuffled.tensors.reverse();
    load_weights(&mut model, &shuffled).unwrap();
    assert_eq!(encode_weights(&model, 1, 0, Dtype::F32), good);
}

fn python() -> PathBuf {
    std::env::var_os("RALLY_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../.venv/bin/python"))
}

#[test]
fn checkpoints_round_trip_and_load_in_pytorch() {
    tch::manual_seed(4);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("sub/ckpt.safetensors");
    let cfg = ModelConfig::new(EncoderKind::Mnih, HeadKind::Continuous);
    let mut model = ActorCritic::new(&cfg, Device::Cpu);
    let mut opt = RmsProp::new(
        &model,
        RmsPropConfig {
            anneal_env_steps: 1000,
            ..Default::default()
        },
    );
    let grads = Gradients::zeros_like(&model);
    for (_, g) in grads.iter() {
        let _ = g.shallow_clone().fill_(0.5);
    }
    opt.apply(&mut model, &grads, 10).unwrap();
    let counters = Counters {
        version: 1,
        env_steps: 10,
        updates: 1,
        train_ms: 61_500,
    };
    checkpoint::save(&path, &model, Some(&opt), counters).unwrap();
    // Only the checkpoint is left: the temporary file was renamed.
    let files: Vec<_> = std::fs::read_dir(path.parent().unwrap())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(files, vec![std::ffi::OsString::from("ckpt.safetensors")]);

    let info = checkpoint::info(&path).unwrap();
    assert_eq!(info.config, cfg);
    assert_eq!(info.counters, counters);
    assert_eq!(info.optimizer.unwrap().anneal_env_steps, 1000);

    let mut other = ActorCritic::new(&cfg, Device::Cpu);
    let mut other_opt = RmsProp::new(&other, RmsPropConfig::default());
    assert!(!same_parameters(&model, &other));
    assert_eq!(
        checkpoint::load(&path, &mut other, Some(&mut other_opt)).unwrap(),
        counters
    );
    assert!(same_parameters(&model, &other));
    for ((n, a), (m, b)) in opt.state().zip(other_opt.state()) {
        assert_eq!(n, m);
        assert!(a.equal(b), "{n}");
        assert!((a.mean(Kind::Float).double_value(&[]) - 0.01 * 0.25).abs() < 1e-7);
    }
    // Overwriting works (rename over an existing file).
    checkpoint::save(
        &path,
        &model,
        None,
        Counters {
            version: 2,
            ..counters
        },
    )
    .unwrap();
    assert_eq!(
        checkpoint::load(&path, &mut other, None).unwrap().version,
        2
    );
    // A checkpoint without optimizer state cannot restore an optimizer.
    assert!(checkpoint::load(&path, &mut other, Some(&mut other_opt)).is_err());

    let mut wrong = ActorCritic::new(&mnih(), Device::Cpu);
    let e = checkpoint::load(&path, &mut wrong, None).unwrap_err();
    assert!(e.to_string().contains("mnih/continuous"), "{e}");
    assert!(checkpoint::load(dir.path().join("none.safetensors"), &mut other, None).is_err());
    std::fs::write(dir.path().join("junk.safetensors"), b"not a checkpoint").unwrap();
    assert!(checkpoint::info(dir.path().join("junk.safetensors")).is_err());

    // PyTorch reads it.
    checkpoint::save(&path, &model, Some(&opt), counters).unwrap();
    let python = python();
    if !python.exists() || std::env::var_os("RALLY_SKIP_PYTORCH").is_some() {
        eprintln!("no {}: skipping the PyTorch load", python.display());
        return;
    }
    let script = r#"
import sys, json
from safetensors import safe_open
from safetensors.torch import load_file
d = load_file(sys.argv[1])
with safe_open(sys.argv[1], framework="pt") as f:
    meta = f.metadata()
params = sorted(k for k in d if not k.startswith(("rmsprop.", "counters.")))
assert all("rmsprop." + k in d for k in params), "optimizer state for every parameter"
print(json.dumps({"params": params, "version": int(d["counters.version"]), "env_steps": int(d["counters.env_steps"]),
                  "model": meta["model"], "log_std": d["policy.log_std"].tolist()}))
"#;
    let out = Command::new(&python)
        .arg("-c")
        .arg(script)
        .arg(&path)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let names: Vec<String> = model.parameters().iter().map(|(n, _)| n.clone()).collect();
    assert_eq!(v["params"], serde_json::json!(names));
    assert_eq!(
        (v["version"].as_u64(), v["env_steps"].as_u64()),
        (Some(1), Some(10))
    );
    assert_eq!(v["model"], "mnih/continuous");
    let log_std = flat(model.parameter("policy.log_std").unwrap());
    for (a, b) in log_std.iter().zip(v["log_std"].as_array().unwrap()) {
        assert_eq!(*a as f64, b.as_f64().unwrap());
    }
}
