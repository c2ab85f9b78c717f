//! Checkpoints as safetensors files that PyTorch loads with `safetensors.torch.load_file`:
//!
//! - every parameter under its own name (`conv1.weight`, ...), f32;
//! - the RMSProp mean squares as `rmsprop.<name>`, f32 (when an optimizer is saved);
//! - the counters as int64 scalars `counters.version`, `counters.env_steps`, `counters.updates`;
//! - metadata (strings): `format` = `rally-agent/1`, `model` = the model id, `config` = the
//!   [`ModelConfig`] as JSON, `optimizer` = the [`RmsPropConfig`] as JSON, the counters again,
//!   and `train_ms` (the learner's training time over the run's sessions).
//!
//! [`save`] writes a temporary file beside the target, syncs it and renames it over the target,
//! so a reader never sees half a checkpoint.

use std::collections::HashMap;
use std::io::Write;
use std::path::Path;

use safetensors::tensor::{Dtype as StDtype, SafeTensorError, SafeTensors, TensorView};
use tch::{Device, Kind, Tensor};

use crate::error::AgentError;
use crate::model::{ActorCritic, ModelConfig};
use crate::optim::{RmsProp, RmsPropConfig};

pub const FORMAT: &str = "rally-agent/1";
pub const OPTIMIZER_PREFIX: &str = "rmsprop.";
pub const COUNTER_PREFIX: &str = "counters.";

/// Training progress saved with the weights.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Counters {
    /// Weights version (gradients applied).
    pub version: u64,
    pub env_steps: u64,
    /// Optimizer updates (equal to `version` unless the run was restarted differently).
    pub updates: u64,
    /// Milliseconds the learner trained, over every session of the run: a resumed run's
    /// time budget and its learning-rate schedule go on from here. Metadata only (`train_ms`);
    /// 0 in checkpoints written before it was kept.
    pub train_ms: u64,
}

fn err(path: &Path, message: impl Into<String>) -> AgentError {
    AgentError::Checkpoint {
        path: path.display().to_string(),
        message: message.into(),
    }
}

fn io_err(path: &Path, source: std::io::Error) -> AgentError {
    AgentError::Io {
        path: path.display().to_string(),
        source,
    }
}

fn f32_bytes(t: &Tensor) -> Vec<u8> {
    let t = t
        .detach()
        .to_device(Device::Cpu)
        .to_kind(Kind::Float)
        .contiguous();
    let n = t.numel();
    let mut v = vec![0f32; n];
    t.copy_data(&mut v, n);
    let mut out = Vec::with_capacity(n * 4);
    for x in v {
        out.extend_from_slice(&x.to_le_bytes());
    }
    out
}

/// Writes `model` (and `optimizer`, when given) with `counters` to `path`, atomically.
pub fn save(
    path: impl AsRef<Path>,
    model: &ActorCritic,
    optimizer: Option<&RmsProp>,
    counters: Counters,
) -> Result<(), AgentError> {
    let path = path.as_ref();
    let mut entries: Vec<(String, StDtype, Vec<usize>, Vec<u8>)> = Vec::new();
    for (name, t) in model.parameters() {
        let shape = t.size().iter().map(|&d| d as usize).collect();
        entries.push((name.clone(), StDtype::F32, shape, f32_bytes(t)));
    }
    if let Some(o) = optimizer {
        for (name, t) in o.state() {
            let shape = t.size().iter().map(|&d| d as usize).collect();
            entries.push((
                format!("{OPTIMIZER_PREFIX}{name}"),
                StDtype::F32,
                shape,
                f32_bytes(t),
            ));
        }
    }
    for (name, v) in [
        ("version", counters.version),
        ("env_steps", counters.env_steps),
        ("updates", counters.updates),
    ] {
        entries.push((
            format!("{COUNTER_PREFIX}{name}"),
            StDtype::I64,
            vec![],
            (v as i64).to_le_bytes().to_vec(),
        ));
    }
    let mut metadata = HashMap::new();
    metadata.insert("format".to_string(), FORMAT.to_string());
    metadata.insert("model".to_string(), model.id());
    metadata.insert(
        "config".to_string(),
        serde_json::to_string(model.config()).expect("config serialises"),
    );
    if let Some(o) = optimizer {
        metadata.insert(
            "optimizer".to_string(),
            serde_json::to_string(o.config()).expect("config serialises"),
        );
    }
    metadata.insert("version".to_string(), counters.version.to_string());
    metadata.insert("env_steps".to_string(), counters.env_steps.to_string());
    metadata.insert("updates".to_string(), counters.updates.to_string());
    metadata.insert("train_ms".to_string(), counters.train_ms.to_string());

    let views = entries
        .iter()
        .map(|(n, dt, shape, data)| {
            TensorView::new(*dt, shape.clone(), data).map(|v| (n.clone(), v))
        })
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| err(path, e.to_string()))?;
    let bytes =
        safetensors::serialize(views, Some(metadata)).map_err(|e| err(path, e.to_string()))?;

    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).map_err(|e| io_err(dir, e))?;
    let file_name = path
        .file_name()
        .ok_or_else(|| err(path, "not a file path"))?;
    let tmp = dir.join(format!(
        ".{}.tmp.{}",
        file_name.to_string_lossy(),
        std::process::id()
    ));
    let write = || -> std::io::Result<()> {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(&bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    };
    write().map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        io_err(path, e)
    })
}

/// What a checkpoint says about itself, without loading it into a model.
#[derive(Clone, Debug, PartialEq)]
pub struct CheckpointInfo {
    pub config: ModelConfig,
    pub optimizer: Option<RmsPropConfig>,
    pub counters: Counters,
}

fn read_info(
    path: &Path,
    st: &SafeTensors,
    meta: &HashMap<String, String>,
) -> Result<CheckpointInfo, AgentError> {
    match meta.get("format") {
        Some(format) if format == FORMAT => {}
        Some(format) => {
            return Err(err(
                path,
                format!("a safetensors file of format {format:?}, not a {FORMAT} checkpoint"),
            ))
        }
        None => {
            return Err(err(
                path,
                format!("a safetensors file without a format, not a {FORMAT} checkpoint"),
            ))
        }
    }
    let config: ModelConfig = serde_json::from_str(
        meta.get("config")
            .ok_or_else(|| err(path, "no model config"))?,
    )
    .map_err(|e| err(path, format!("model config: {e}")))?;
    let optimizer = match meta.get("optimizer") {
        None => None,
        Some(s) => {
            Some(serde_json::from_str(s).map_err(|e| err(path, format!("optimizer config: {e}")))?)
        }
    };
    let counter = |name: &str| -> Result<u64, AgentError> {
        let full = format!("{COUNTER_PREFIX}{name}");
        let t = st
            .tensor(&full)
            .map_err(|_| err(path, format!("missing tensor {full}")))?;
        if t.dtype() != StDtype::I64 || t.data().len() != 8 {
            return Err(err(path, format!("{full} is not an int64 scalar")));
        }
        Ok(i64::from_le_bytes(t.data().try_into().expect("8 bytes")) as u64)
    };
    let counters = Counters {
        version: counter("version")?,
        env_steps: counter("env_steps")?,
        updates: counter("updates")?,
        train_ms: match meta.get("train_ms") {
            None => 0,
            Some(ms) => ms
                .parse()
                .map_err(|_| err(path, format!("train_ms {ms:?} is not a whole number")))?,
        },
    };
    Ok(CheckpointInfo {
        config,
        optimizer,
        counters,
    })
}

fn read_file(path: &Path) -> Result<Vec<u8>, AgentError> {
    std::fs::read(path).map_err(|e| io_err(path, e))
}

/// The safetensors view of a checkpoint file's bytes and its metadata, or an error that says
/// what is wrong with the file (safetensors' own errors are terse: "header too small").
fn parse<'a>(
    path: &Path,
    bytes: &'a [u8],
) -> Result<(SafeTensors<'a>, HashMap<String, String>), AgentError> {
    let (_, meta) =
        SafeTensors::read_metadata(bytes).map_err(|e| err(path, why_unreadable(bytes, e)))?;
    let st = SafeTensors::deserialize(bytes).map_err(|e| err(path, why_unreadable(bytes, e)))?;
    Ok((st, meta.metadata().clone().unwrap_or_default()))
}

/// Says what is wrong with a file safetensors refused: not a safetensors file at all, cut short,
/// or a header that contradicts itself.
fn why_unreadable(bytes: &[u8], e: SafeTensorError) -> String {
    use SafeTensorError as E;
    let size = bytes.len();
    let header_len = bytes
        .get(..8)
        .map(|b| u64::from_le_bytes(b.try_into().expect("8 bytes")));
    match e {
        E::HeaderTooSmall if size == 0 => "empty file, not a safetensors checkpoint".to_string(),
        E::HeaderTooSmall => {
            format!("not a safetensors file, or truncated: {size} bytes, shorter than the 8-byte header length")
        }
        E::HeaderTooLarge => format!(
            "not a safetensors file: its first 8 bytes announce a {} byte header",
            header_len.unwrap_or_default()
        ),
        E::InvalidHeaderLength => format!(
            "truncated, or not a safetensors file: the header is announced as {} bytes but the \
             file has {size} bytes",
            header_len.unwrap_or_default()
        ),
        E::InvalidHeader(_) | E::InvalidHeaderDeserialization(_) => {
            format!("not a safetensors file: the header is not safetensors JSON ({e})")
        }
        E::MetadataIncompleteBuffer => match expected_size(bytes) {
            Some(expected) if expected > size => {
                format!("truncated: {size} of {expected} bytes")
            }
            Some(expected) => {
                format!("{size} bytes, but the header accounts for {expected}: trailing data")
            }
            None => format!("the tensor data does not match the header ({size} bytes)"),
        },
        E::InvalidOffset(name) => format!("corrupt header: invalid data offsets for tensor {name}"),
        other => format!("corrupt safetensors file: {other}"),
    }
}

/// The file size a safetensors header promises: 8 + header + the end of the last tensor.
fn expected_size(bytes: &[u8]) -> Option<usize> {
    let n = usize::try_from(u64::from_le_bytes(bytes.get(..8)?.try_into().ok()?)).ok()?;
    let header: HashMap<String, serde_json::Value> =
        serde_json::from_slice(bytes.get(8..8usize.checked_add(n)?)?).ok()?;
    let data_end = header
        .iter()
        .filter(|(name, _)| name.as_str() != "__metadata__")
        .filter_map(|(_, info)| info.get("data_offsets")?.get(1)?.as_u64())
        .max()
        .unwrap_or(0);
    8usize
        .checked_add(n)?
        .checked_add(usize::try_from(data_end).ok()?)
}

/// The model config, optimizer config and counters of a checkpoint (to build the model to load
/// it into).
pub fn info(path: impl AsRef<Path>) -> Result<CheckpointInfo, AgentError> {
    let path = path.as_ref();
    let bytes = read_file(path)?;
    let (st, meta) = parse(path, &bytes)?;
    read_info(path, &st, &meta)
}

fn view_to_tensor(
    path: &Path,
    name: &str,
    v: &TensorView,
    expected: &Tensor,
) -> Result<Tensor, AgentError> {
    let shape: Vec<i64> = v.shape().iter().map(|&d| d as i64).collect();
    if shape != expected.size() {
        return Err(err(
            path,
            format!(
                "shape mismatch for {name}: expected {:?}, got {shape:?}",
                expected.size()
            ),
        ));
    }
    if v.dtype() != StDtype::F32 {
        return Err(err(
            path,
            format!(
                "dtype mismatch for {name}: expected F32, got {:?}",
                v.dtype()
            ),
        ));
    }
    let t = Tensor::from_data_size(v.data(), &shape, Kind::Float);
    if t.isfinite().all().int64_value(&[]) == 0 {
        return Err(err(path, format!("{name}: non-finite values")));
    }
    Ok(t)
}

/// Loads a checkpoint into `model` (and `optimizer`, when given: its state must be in the file)
/// and returns the counters. The model's config must match the checkpoint's. Nothing is changed
/// unless everything checks.
pub fn load(
    path: impl AsRef<Path>,
    model: &mut ActorCritic,
    optimizer: Option<&mut RmsProp>,
) -> Result<Counters, AgentError> {
    let path = path.as_ref();
    let bytes = read_file(path)?;
    let (st, meta) = parse(path, &bytes)?;
    let info = read_info(path, &st, &meta)?;
    if &info.config != model.config() {
        return Err(err(
            path,
            format!(
                "checkpoint is for {}, model is {}",
                info.config.id(),
                model.id()
            ),
        ));
    }
    let mut params = Vec::new();
    for (name, p) in model.parameters() {
        let v = st
            .tensor(name)
            .map_err(|_| err(path, format!("missing tensor {name}")))?;
        params.push(view_to_tensor(path, name, &v, p)?);
    }
    for name in st.names() {
        let known = name.starts_with(COUNTER_PREFIX)
            || name.starts_with(OPTIMIZER_PREFIX)
            || model.parameter(name).is_some();
        if !known {
            return Err(err(path, format!("unexpected tensor {name}")));
        }
    }
    let mut states = Vec::new();
    if let Some(o) = &optimizer {
        for (name, s) in o.state() {
            let full = format!("{OPTIMIZER_PREFIX}{name}");
            let v = st
                .tensor(&full)
                .map_err(|_| err(path, format!("missing tensor {full} (optimizer state)")))?;
            states.push((name.to_string(), view_to_tensor(path, &full, &v, s)?));
        }
    }
    let device = model.device();
    tch::no_grad(|| {
        for ((_, p), v) in model.parameters().iter().zip(&params) {
            p.shallow_clone().copy_(&v.to_device(device));
        }
    });
    if let Some(o) = optimizer {
        for (name, s) in &states {
            o.set_state(name, &s.to_device(device))?;
        }
    }
    Ok(info.counters)
}
