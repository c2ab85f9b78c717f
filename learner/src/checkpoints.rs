//! The run folder's checkpoints: where they are, resuming the newest readable one, and saving
//! so that the newest is never a torn file.
//!
//! `checkpoints/ckpt-<version, 12 digits>.safetensors`; the agent's checkpoint writer puts a
//! temporary file beside the target, syncs it and renames it over the target; here the folder
//! is synced too, so the rename survives a power cut, and a temporary file left by a killed
//! learner is removed.

use crate::trainer::Trainer;
use crate::LearnerError;
use rally_agent::{ModelConfig, RmsPropConfig};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// The checkpoint folder of a run folder.
pub fn checkpoint_dir(run_dir: &Path) -> PathBuf {
    run_dir.join("checkpoints")
}

/// The file name of the checkpoint at `version`; zero-padded so names sort like versions.
pub fn checkpoint_path(run_dir: &Path, version: u64) -> PathBuf {
    checkpoint_dir(run_dir).join(format!("ckpt-{version:012}.safetensors"))
}

/// The version in a checkpoint's file name, if it is one.
fn version_of(path: &Path) -> Option<u64> {
    path.file_name()?
        .to_str()?
        .strip_prefix("ckpt-")?
        .strip_suffix(".safetensors")?
        .parse()
        .ok()
}

/// The run folder's checkpoints, newest (highest version) first.
pub fn checkpoints_newest_first(run_dir: &Path) -> Vec<(u64, PathBuf)> {
    let Ok(entries) = std::fs::read_dir(checkpoint_dir(run_dir)) else {
        return Vec::new();
    };
    let mut found: Vec<(u64, PathBuf)> = entries
        .filter_map(|entry| {
            let path = entry.ok()?.path();
            Some((version_of(&path)?, path))
        })
        .collect();
    found.sort_by_key(|b| std::cmp::Reverse(b.0));
    found
}

/// The checkpoint with the highest version in the run folder, if any.
pub fn latest_checkpoint(run_dir: &Path) -> Option<(u64, PathBuf)> {
    checkpoints_newest_first(run_dir).into_iter().next()
}

/// Removes all but the `keep` newest checkpoints.
pub fn prune_checkpoints(run_dir: &Path, keep: usize) -> std::io::Result<()> {
    for (_, path) in checkpoints_newest_first(run_dir).into_iter().skip(keep) {
        std::fs::remove_file(path)?;
    }
    Ok(())
}

/// The trainer of the newest checkpoint that loads, or `None` when the run folder has none.
///
/// A newest checkpoint that does not load while an older one does is set aside as
/// `<name>.unreadable` (with a warning), so that pruning and `rally eval` never pick it. When
/// none loads, nothing is moved (the cause is then likely the configuration, not the files)
/// and the newest one's error is returned.
pub fn resume_newest(
    model_cfg: &ModelConfig,
    optim_cfg: &RmsPropConfig,
    device: tch::Device,
    run_dir: &Path,
) -> Result<Option<Trainer>, LearnerError> {
    remove_leftover_temp_files(run_dir);
    let mut unreadable: Vec<(PathBuf, String)> = Vec::new();
    for (_, path) in checkpoints_newest_first(run_dir) {
        match Trainer::resume(model_cfg, optim_cfg, device, &path) {
            Ok(trainer) => {
                for (bad, reason) in &unreadable {
                    set_aside(bad, reason);
                }
                tracing::info!(
                    version = trainer.version(),
                    env_steps = trainer.env_steps(),
                    "resumed from {}",
                    path.display()
                );
                return Ok(Some(trainer));
            }
            Err(err) => {
                tracing::warn!("cannot read checkpoint {}: {err}", path.display());
                unreadable.push((path, err.to_string()));
            }
        }
    }
    match unreadable.into_iter().next() {
        Some((path, reason)) => Err(LearnerError::Checkpoint { path, reason }),
        None => Ok(None),
    }
}

fn set_aside(path: &Path, reason: &str) {
    let mut aside = path.as_os_str().to_owned();
    aside.push(".unreadable");
    let aside = PathBuf::from(aside);
    match std::fs::rename(path, &aside) {
        Ok(()) => tracing::warn!(
            "skipped the unreadable checkpoint {} ({reason}); moved it to {}",
            path.display(),
            aside.display()
        ),
        Err(err) => tracing::warn!(
            "skipped the unreadable checkpoint {} ({reason}); cannot move it aside: {err}",
            path.display()
        ),
    }
}

/// Temporary files of the agent's checkpoint writer (`.<name>.tmp.<pid>`) that a killed learner
/// left behind.
fn remove_leftover_temp_files(run_dir: &Path) {
    let Ok(entries) = std::fs::read_dir(checkpoint_dir(run_dir)) else {
        return;
    };
    for entry in entries.flatten() {
        let name = entry.file_name();
        let name = name.to_string_lossy();
        if name.starts_with(".ckpt-") && name.contains(".safetensors.tmp") {
            if let Err(err) = std::fs::remove_file(entry.path()) {
                tracing::warn!("cannot remove {}: {err}", entry.path().display());
            }
        }
    }
}

/// A checkpoint written, and what it cost.
#[derive(Debug, Clone, PartialEq)]
pub struct Saved {
    pub path: PathBuf,
    pub version: u64,
    pub bytes: u64,
    /// Serialising, writing, syncing and renaming, on the learner's model thread.
    pub took: Duration,
}

/// Writes the trainer's checkpoint atomically and durably, then prunes to the `keep` newest.
pub fn save(trainer: &Trainer, run_dir: &Path, keep: usize) -> Result<Saved, LearnerError> {
    let started = Instant::now();
    let path = checkpoint_path(run_dir, trainer.version());
    let dir = checkpoint_dir(run_dir);
    let io_error = |path: &Path| {
        let path = path.to_path_buf();
        move |source| LearnerError::Io { path, source }
    };
    std::fs::create_dir_all(&dir).map_err(io_error(&dir))?;
    trainer
        .save(&path)
        .map_err(|source| LearnerError::Checkpoint {
            path: path.clone(),
            reason: source.to_string(),
        })?;
    sync_dir(&dir).map_err(io_error(&dir))?;
    let took = started.elapsed();
    if let Err(err) = prune_checkpoints(run_dir, keep.max(1)) {
        tracing::warn!("cannot prune old checkpoints in {}: {err}", dir.display());
    }
    let bytes = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
    Ok(Saved {
        path,
        version: trainer.version(),
        bytes,
        took,
    })
}

/// Makes the folder's entries (the rename) durable.
fn sync_dir(dir: &Path) -> std::io::Result<()> {
    #[cfg(unix)]
    {
        std::fs::File::open(dir)?.sync_all()
    }
    #[cfg(not(unix))]
    {
        let _ = dir;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rally_agent::{EncoderKind, HeadKind};

    #[test]
    fn latest_checkpoint_is_the_highest_version_and_pruning_keeps_the_newest() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir_all(checkpoint_dir(dir.path())).unwrap();
        for version in [5, 120, 40] {
            std::fs::write(checkpoint_path(dir.path(), version), b"x").unwrap();
        }
        std::fs::write(checkpoint_dir(dir.path()).join("notes.txt"), b"x").unwrap();
        assert_eq!(latest_checkpoint(dir.path()).unwrap().0, 120);
        prune_checkpoints(dir.path(), 2).unwrap();
        assert!(!checkpoint_path(dir.path(), 5).exists());
        assert!(checkpoint_path(dir.path(), 40).exists());
        assert_eq!(latest_checkpoint(dir.path()).unwrap().0, 120);
    }

    #[test]
    fn an_empty_run_folder_has_no_checkpoint() {
        let dir = tempfile::tempdir().unwrap();
        assert!(latest_checkpoint(dir.path()).is_none());
        let (model, optim) = small();
        assert!(resume_newest(&model, &optim, tch::Device::Cpu, dir.path())
            .unwrap()
            .is_none());
    }

    fn small() -> (ModelConfig, RmsPropConfig) {
        let mut model = ModelConfig::new(EncoderKind::Mnih, HeadKind::Discrete);
        model.image_width = 32;
        model.image_height = 32;
        (model, RmsPropConfig::default())
    }

    #[test]
    fn a_torn_newest_checkpoint_is_skipped_and_set_aside() {
        let dir = tempfile::tempdir().unwrap();
        let (model, optim) = small();
        let trainer = Trainer::new(&model, &optim, tch::Device::Cpu).unwrap();
        let saved = save(&trainer, dir.path(), 3).unwrap();
        assert_eq!(saved.version, 0);
        assert!(saved.bytes > 0);
        // A newer checkpoint cut short, as a crash mid-write without the rename would leave it.
        let whole = std::fs::read(&saved.path).unwrap();
        let torn = checkpoint_path(dir.path(), 50);
        std::fs::write(&torn, &whole[..whole.len() / 2]).unwrap();
        let leftover = checkpoint_dir(dir.path()).join(".ckpt-000000000060.safetensors.tmp.77");
        std::fs::write(&leftover, b"half").unwrap();

        let resumed = resume_newest(&model, &optim, tch::Device::Cpu, dir.path())
            .unwrap()
            .unwrap();
        assert_eq!(resumed.version(), 0);
        assert!(
            !torn.exists(),
            "the torn checkpoint is still where eval would pick it"
        );
        assert!(dir
            .path()
            .join("checkpoints/ckpt-000000000050.safetensors.unreadable")
            .exists());
        assert!(!leftover.exists());
        assert_eq!(latest_checkpoint(dir.path()).unwrap().1, saved.path);
    }

    #[test]
    fn when_no_checkpoint_loads_nothing_is_moved_and_the_error_names_the_newest() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir_all(checkpoint_dir(dir.path())).unwrap();
        for version in [3, 9] {
            std::fs::write(checkpoint_path(dir.path(), version), b"header too small").unwrap();
        }
        let (model, optim) = small();
        let err = match resume_newest(&model, &optim, tch::Device::Cpu, dir.path()) {
            Err(err) => err,
            Ok(_) => panic!("garbage resumed"),
        };
        assert!(err.to_string().contains("ckpt-000000000009"), "{err}");
        assert!(checkpoint_path(dir.path(), 9).exists());
        assert!(checkpoint_path(dir.path(), 3).exists());
    }
}
