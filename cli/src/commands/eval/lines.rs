//! The lines that say what an evaluation drives.

use rally_studies::policy::{Picked, Policy, Which};

/// Which checkpoint was taken, and why that one.
pub fn checkpoint_line(picked: &Picked, policy: &Policy, untrained: bool) -> String {
    let why = match picked.which {
        Some(Which::Best) => {
            "best: the evaluator's best held-out mean; --which newest for the newest"
        }
        Some(Which::Newest) => "newest",
        None => "the file given",
    };
    let version = if untrained {
        "only its architecture, --untrained".to_string()
    } else {
        format!("v{}", policy.version)
    };
    format!("checkpoint {} ({version}; {why})", picked.file.display())
}

/// The network an evaluation drives, as its first line names it: with `--untrained` a fresh
/// network of the checkpoint's architecture, not the checkpoint's weights.
pub fn describe(policy: &Policy, label: &str, untrained: bool, action_repeat: u32) -> String {
    let model = policy.model.id();
    if untrained {
        format!(
            "an untrained network shaped as {} ({model}, action repeat {action_repeat})",
            policy.file.display()
        )
    } else {
        format!(
            "{} ({label}, {model}, action repeat {action_repeat})",
            policy.file.display()
        )
    }
}
