//! Policies from run folders: a checkpoint (a folder's best or newest) as a network, the
//! action repeat it was trained with, and the run folder a checkpoint belongs to.

use crate::StudyError;
use rally_agent::{checkpoint, ActorCritic};
use rally_cluster::ClusterError;
use rally_cluster::RunConfig;
use std::io::Read;
use std::path::{Path, PathBuf};

/// Which checkpoint of a run folder: the evaluator's best (held-out mean) or the newest.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Which {
    /// `checkpoints/best.safetensors`, kept by the evaluator during training.
    Best,
    /// The learner's newest `checkpoints/ckpt-<N>.safetensors`.
    Newest,
}

impl Which {
    pub fn name(self) -> &'static str {
        match self {
            Which::Best => "best",
            Which::Newest => "newest",
        }
    }
}

/// The evaluator's best checkpoint of a run folder.
pub fn best_checkpoint(run_dir: &Path) -> PathBuf {
    run_dir.join("checkpoints").join("best.safetensors")
}

/// A checkpoint file picked for a path: the file itself, or one of a run folder's.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Picked {
    pub file: PathBuf,
    /// Which one of a run folder's was taken; `None` when the path named a file.
    pub which: Option<Which>,
}

/// The checkpoint `path` names: a file as it is; in a run folder the `which` one, by default
/// the best where the folder has one, else the newest.
pub fn pick_checkpoint(path: &Path, which: Option<Which>) -> Result<Picked, StudyError> {
    if !path.is_dir() {
        if which.is_some() {
            return Err(StudyError::Config(format!(
                "--which picks among a run folder's checkpoints, but {} is a file",
                path.display()
            )));
        }
        if !path.exists() {
            return Err(StudyError::Config(format!(
                "{} does not exist: give a checkpoint file or a run folder",
                path.display()
            )));
        }
        return Ok(Picked {
            file: path.to_path_buf(),
            which: None,
        });
    }
    let best = best_checkpoint(path);
    let which = which.unwrap_or(if best.is_file() {
        Which::Best
    } else {
        Which::Newest
    });
    let file = match which {
        Which::Best if best.is_file() => best,
        Which::Best => {
            return Err(StudyError::Config(format!(
                "{} has no best checkpoint ({} is written by the evaluator during training); \
                 --which newest takes the newest",
                path.display(),
                best.display()
            )))
        }
        Which::Newest => match rally_learner::latest_checkpoint(path) {
            Some((_, file)) => file,
            None => {
                return Err(StudyError::Config(format!(
                    "{} holds no checkpoint",
                    path.display()
                )))
            }
        },
    };
    Ok(Picked {
        file,
        which: Some(which),
    })
}

/// A file that is no safetensors file at all (a config.toml, a picture) is named as such
/// instead of by the parser's reading of its first bytes as a header length.
fn check_is_a_checkpoint(file: &Path) -> Result<(), StudyError> {
    let not_one = || {
        StudyError::Config(format!(
            "{} is not a checkpoint: give a .safetensors file of a run's checkpoints/ or the run folder",
            file.display()
        ))
    };
    let mut head = [0u8; 9];
    let len = std::fs::metadata(file)
        .map_err(ClusterError::io("cannot read the checkpoint", file))?
        .len();
    std::fs::File::open(file)
        .and_then(|mut f| f.read_exact(&mut head))
        .map_err(|_| not_one())?;
    let header = u64::from_le_bytes(head[..8].try_into().expect("8 bytes"));
    if head[8] != b'{' || header.checked_add(8).is_none_or(|end| end > len) {
        return Err(not_one());
    }
    Ok(())
}

/// A network loaded from a checkpoint.
pub struct Policy {
    pub model: ActorCritic,
    /// Its weights version (0 for an untrained network).
    pub version: u64,
    /// The checkpoint file used.
    pub file: PathBuf,
}

/// The network of a checkpoint (or a run folder's latest). With `untrained`, a fresh network
/// of the same architecture instead, seeded by `seed`.
pub fn load_policy(path: &Path, untrained: bool, seed: u64) -> Result<Policy, StudyError> {
    let file = if path.is_dir() {
        pick_checkpoint(path, Some(Which::Newest))?.file
    } else {
        pick_checkpoint(path, None)?.file
    };
    check_is_a_checkpoint(&file)?;
    let agent = |what: &str| {
        let context = format!("cannot {what} the checkpoint {}", file.display());
        move |err: rally_agent::AgentError| StudyError::Agent {
            context,
            message: err.to_string(),
        }
    };
    let info = checkpoint::info(&file).map_err(agent("read"))?;
    tch::manual_seed(seed as i64);
    let mut model = ActorCritic::try_new(&info.config, tch::Device::Cpu)
        .map_err(agent("build the network of"))?;
    if untrained {
        return Ok(Policy {
            model,
            version: 0,
            file,
        });
    }
    let counters = checkpoint::load(&file, &mut model, None).map_err(agent("load"))?;
    Ok(Policy {
        model,
        version: counters.version,
        file,
    })
}

/// The action repeat the checkpoint was trained with: its run folder's config.toml, else the
/// default.
pub fn trained_action_repeat(checkpoint: &Path) -> Result<u32, StudyError> {
    let config = run_folder_of(checkpoint).join("config.toml");
    if !config.is_file() {
        return Ok(rally_actor::ActorConfig::default().action_repeat);
    }
    Ok(RunConfig::load(Some(&config))?.actor.action_repeat)
}

/// `<run>/checkpoints/x.safetensors` -> `<run>`; any other file: its own folder.
pub fn run_folder_of(checkpoint: &Path) -> PathBuf {
    let dir = checkpoint.parent().unwrap_or(Path::new("."));
    if dir.file_name().is_some_and(|name| name == "checkpoints") {
        dir.parent().unwrap_or(dir).to_path_buf()
    } else {
        dir.to_path_buf()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn checkpoints_belong_to_their_run_folder() {
        let run = Path::new("runs/a");
        assert_eq!(run_folder_of(&run.join("checkpoints/v3.safetensors")), run);
        assert_eq!(run_folder_of(Path::new("x/v3.safetensors")), Path::new("x"));
    }

    #[test]
    fn a_run_folder_gives_its_best_checkpoint_when_it_has_one() {
        let dir = tempfile::tempdir().unwrap();
        let checkpoints = dir.path().join("checkpoints");
        std::fs::create_dir_all(&checkpoints).unwrap();
        std::fs::write(checkpoints.join("ckpt-7.safetensors"), b"x").unwrap();
        let newest = pick_checkpoint(dir.path(), None).unwrap();
        assert_eq!(newest.which, Some(Which::Newest));
        let err = pick_checkpoint(dir.path(), Some(Which::Best)).unwrap_err();
        assert!(err.to_string().contains("--which newest"), "{err}");
        std::fs::write(checkpoints.join("best.safetensors"), b"x").unwrap();
        let best = pick_checkpoint(dir.path(), None).unwrap();
        assert_eq!(
            (best.which, best.file),
            (Some(Which::Best), best_checkpoint(dir.path()))
        );
        let newest = pick_checkpoint(dir.path(), Some(Which::Newest)).unwrap();
        assert!(newest.file.ends_with("ckpt-7.safetensors"), "{newest:?}");
    }

    #[test]
    fn a_file_that_is_no_checkpoint_is_named_as_such() {
        let dir = tempfile::tempdir().unwrap();
        let config = dir.path().join("config.toml");
        std::fs::write(&config, "run = \"coast-1\"\n[model]\nencoder = \"mnih\"\n").unwrap();
        let err = load_policy(&config, false, 0).err().unwrap().to_string();
        assert!(err.contains("is not a checkpoint"), "{err}");
        assert!(!err.contains("byte header"), "{err}");
    }
}
