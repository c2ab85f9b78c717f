//! Policies from run folders: a checkpoint (or a folder's newest) as a network, the action
//! repeat it was trained with, and the run folder a checkpoint belongs to.

use crate::{ClusterError, RunConfig};
use rally_agent::{checkpoint, ActorCritic};
use std::path::{Path, PathBuf};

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
pub fn load_policy(path: &Path, untrained: bool, seed: u64) -> Result<Policy, ClusterError> {
    let file = if path.is_dir() {
        match rally_learner::latest_checkpoint(path) {
            Some((_, file)) => file,
            None => {
                return Err(ClusterError::Config(format!(
                    "{} holds no checkpoint",
                    path.display()
                )))
            }
        }
    } else {
        path.to_path_buf()
    };
    let agent = |what: &str| {
        let context = format!("cannot {what} the checkpoint {}", file.display());
        move |err: rally_agent::AgentError| ClusterError::Agent {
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
pub fn trained_action_repeat(checkpoint: &Path) -> Result<u32, ClusterError> {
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
}
