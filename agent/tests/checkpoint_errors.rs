//! A checkpoint that cannot be loaded is refused with an error that names the file and says what
//! is wrong with it: not a safetensors file, truncated, a missing tensor, a shape mismatch.

use std::collections::HashMap;
use std::path::Path;

use rally_agent::checkpoint::{self, Counters};
use rally_agent::model::{ActorCritic, EncoderKind, HeadKind, ModelConfig};
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use tch::Device;

fn small() -> ModelConfig {
    ModelConfig {
        image_width: 36,
        image_height: 36,
        lstm_size: 8,
        ..ModelConfig::new(EncoderKind::Mnih, HeadKind::Discrete)
    }
}

/// The error loading `path` into a fresh model gives; it must name the file.
fn load_error(path: &Path) -> String {
    let mut model = ActorCritic::new(&small(), Device::Cpu);
    let err = checkpoint::load(path, &mut model, None)
        .expect_err("a bad checkpoint is refused")
        .to_string();
    assert!(
        err.contains(&path.display().to_string()),
        "does not name the file: {err}"
    );
    // What is wrong with the file itself, `info` says in the same words.
    if !err.contains("missing tensor") && !err.contains("mismatch") {
        let info_err = checkpoint::info(path).map(|_| ()).unwrap_err().to_string();
        assert_eq!(info_err, err, "info and load disagree");
    }
    err
}

/// A valid checkpoint's bytes.
fn valid_checkpoint(dir: &Path) -> Vec<u8> {
    let path = dir.join("valid.safetensors");
    let model = ActorCritic::new(&small(), Device::Cpu);
    checkpoint::save(&path, &model, None, Counters::default()).unwrap();
    std::fs::read(path).unwrap()
}

/// `bytes` rewritten with `edit` applied to the tensor list (same metadata).
fn rewrite(
    bytes: &[u8],
    edit: impl FnOnce(&mut Vec<(String, Dtype, Vec<usize>, Vec<u8>)>),
) -> Vec<u8> {
    let (_, meta) = SafeTensors::read_metadata(bytes).unwrap();
    let st = SafeTensors::deserialize(bytes).unwrap();
    let mut tensors: Vec<(String, Dtype, Vec<usize>, Vec<u8>)> = st
        .tensors()
        .into_iter()
        .map(|(name, view)| {
            (
                name,
                view.dtype(),
                view.shape().to_vec(),
                view.data().to_vec(),
            )
        })
        .collect();
    edit(&mut tensors);
    let views: Vec<(String, TensorView)> = tensors
        .iter()
        .map(|(n, dt, shape, data)| {
            (
                n.clone(),
                TensorView::new(*dt, shape.clone(), data).unwrap(),
            )
        })
        .collect();
    let metadata: Option<HashMap<String, String>> = meta.metadata().clone();
    safetensors::serialize(views, metadata).unwrap()
}

#[test]
fn files_that_are_not_checkpoints_say_so() {
    let dir = tempfile::tempdir().unwrap();
    let write = |name: &str, bytes: &[u8]| {
        let path = dir.path().join(name);
        std::fs::write(&path, bytes).unwrap();
        path
    };
    let err = load_error(&write("empty.safetensors", b""));
    assert!(err.contains("empty file"), "{err}");
    let err = load_error(&write("tiny.safetensors", b"abc"));
    assert!(
        err.contains("3 bytes") && err.contains("not a safetensors file"),
        "{err}"
    );
    let err = load_error(&write(
        "notes.safetensors",
        b"these are my notes, not a network\n",
    ));
    assert!(err.contains("not a safetensors file"), "{err}");
    // A JSON-looking header length but no JSON.
    let mut not_json = 10u64.to_le_bytes().to_vec();
    not_json.extend(b"0123456789");
    let err = load_error(&write("not-json.safetensors", &not_json));
    assert!(err.contains("not a safetensors file"), "{err}");
    // A safetensors file that some other program wrote.
    let other = safetensors::serialize(
        vec![(
            "x".to_string(),
            TensorView::new(Dtype::F32, vec![1], &[0, 0, 0, 0]).unwrap(),
        )],
        None,
    )
    .unwrap();
    let err = load_error(&write("other.safetensors", &other));
    assert!(err.contains("not a rally-agent/1 checkpoint"), "{err}");
}

#[test]
fn truncated_checkpoints_say_how_much_is_there() {
    let dir = tempfile::tempdir().unwrap();
    let bytes = valid_checkpoint(dir.path());
    let path = dir.path().join("cut.safetensors");
    // Cut in the tensor data (as a copy interrupted by a full disk would).
    let cut = bytes.len() - 1000;
    std::fs::write(&path, &bytes[..cut]).unwrap();
    let err = load_error(&path);
    assert!(
        err.contains(&format!("truncated: {cut} of {} bytes", bytes.len())),
        "{err}"
    );
    // Cut in the header.
    std::fs::write(&path, &bytes[..20]).unwrap();
    let err = load_error(&path);
    assert!(err.contains("truncated"), "{err}");
}

#[test]
fn missing_and_mis_shaped_tensors_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let bytes = valid_checkpoint(dir.path());
    let path = dir.path().join("edited.safetensors");

    std::fs::write(
        &path,
        rewrite(&bytes, |tensors| tensors.retain(|(n, ..)| n != "fc.bias")),
    )
    .unwrap();
    let err = load_error(&path);
    assert!(err.contains("missing tensor fc.bias"), "{err}");

    std::fs::write(
        &path,
        rewrite(&bytes, |tensors| {
            let fc_bias = tensors.iter_mut().find(|(n, ..)| n == "fc.bias").unwrap();
            fc_bias.2 = vec![2, 128];
        }),
    )
    .unwrap();
    let err = load_error(&path);
    assert!(
        err.contains("shape mismatch for fc.bias: expected [256], got [2, 128]"),
        "{err}"
    );
}
