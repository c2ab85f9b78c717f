//! `rally doctor`: shows that libtorch loads, which one, and what it can use.

use crate::say;
use anyhow::Result;
use std::path::{Path, PathBuf};

#[derive(clap::Args)]
pub struct Args {}

pub fn run(_args: Args) -> Result<()> {
    // Computing first makes sure libtorch is loaded before we look for it in our own mappings.
    let x = tch::Tensor::from_slice(&[1.0f32, 2.0, 3.0]);
    let sum = x.sum(tch::Kind::Float).double_value(&[]);
    match loaded_libtorch() {
        Some(lib) => {
            let version = torch_version(&lib).unwrap_or_else(|| "unknown".into());
            say!("libtorch version: {version}");
            say!("libtorch loaded:  {}", lib.display());
        }
        None => {
            say!("libtorch version: unknown (libtorch_cpu not found among the mapped libraries)")
        }
    }
    say!("libtorch threads: {}", tch::get_num_threads());
    say!(
        "devices:          {}",
        rally_agent::device::describe_devices()
    );
    anyhow::ensure!(sum == 6.0, "libtorch computed 1+2+3 = {sum}");
    say!("libtorch works:   1+2+3 = {sum}");
    Ok(())
}

/// The libtorch_cpu shared library this process has mapped (Linux: /proc/self/maps).
fn loaded_libtorch() -> Option<PathBuf> {
    let maps = std::fs::read_to_string("/proc/self/maps").ok()?;
    maps.lines()
        .filter_map(|line| line.split_whitespace().nth(5))
        .find(|path| {
            Path::new(path)
                .file_name()
                .and_then(|name| name.to_str())
                .is_some_and(|name| name.starts_with("libtorch_cpu."))
        })
        .map(PathBuf::from)
}

/// The version of the PyTorch package the library belongs to (`torch/lib/libtorch_cpu.so` next
/// to `torch/version.py`), or of a standalone libtorch (its `build-version` file).
fn torch_version(lib: &Path) -> Option<String> {
    let root = lib.parent()?.parent()?;
    if let Ok(text) = std::fs::read_to_string(root.join("version.py")) {
        let line = text.lines().find(|l| l.starts_with("__version__"))?;
        return Some(
            line.split('=')
                .nth(1)?
                .trim()
                .trim_matches(['\'', '"'])
                .to_string(),
        );
    }
    let text = std::fs::read_to_string(root.join("build-version")).ok()?;
    Some(text.trim().to_string())
}
