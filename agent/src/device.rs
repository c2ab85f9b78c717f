//! Where a network runs (`--device auto|cpu|cuda`): the learner's and each actor worker's.

use strum::VariantNames;

use crate::error::AgentError;

/// Which device to build networks on.
#[derive(
    Clone,
    Copy,
    Debug,
    Default,
    PartialEq,
    Eq,
    serde::Serialize,
    serde::Deserialize,
    strum::Display,
    strum::EnumString,
    strum::VariantNames,
)]
#[serde(rename_all = "lowercase")]
#[strum(
    serialize_all = "lowercase",
    parse_err_ty = AgentError,
    parse_err_fn = DeviceChoice::unknown
)]
pub enum DeviceChoice {
    /// The first CUDA device when libtorch sees one, else the CPU.
    #[default]
    Auto,
    Cpu,
    /// The first CUDA device; an error when there is none.
    Cuda,
}

impl DeviceChoice {
    /// The device this choice means on this machine.
    pub fn resolve(self) -> Result<tch::Device, AgentError> {
        let cuda = tch::Cuda::is_available();
        match self {
            DeviceChoice::Cpu => Ok(tch::Device::Cpu),
            DeviceChoice::Auto if cuda => Ok(tch::Device::Cuda(0)),
            DeviceChoice::Auto => Ok(tch::Device::Cpu),
            DeviceChoice::Cuda if cuda => Ok(tch::Device::Cuda(0)),
            DeviceChoice::Cuda => Err(AgentError::Input(
                "device cuda: libtorch sees no CUDA device (a CPU-only libtorch, no driver, or \
                 CUDA_VISIBLE_DEVICES empty); use --device cpu or auto"
                    .into(),
            )),
        }
    }

    fn unknown(name: &str) -> AgentError {
        AgentError::UnknownName {
            what: "device",
            value: name.to_string(),
            expected: Self::VARIANTS,
        }
    }
}

/// A one-line description of what `auto` picks here, for `rally doctor`.
pub fn describe_devices() -> String {
    if tch::Cuda::is_available() {
        format!(
            "CUDA available ({} device(s), cuDNN {}): --device auto uses cuda:0",
            tch::Cuda::device_count(),
            if tch::Cuda::cudnn_is_available() {
                "available"
            } else {
                "missing"
            }
        )
    } else {
        "no CUDA device visible to libtorch: --device auto uses the CPU".into()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_parse_and_cpu_always_resolves() {
        assert_eq!("cuda".parse::<DeviceChoice>().unwrap(), DeviceChoice::Cuda);
        assert_eq!(DeviceChoice::Cpu.resolve().unwrap(), tch::Device::Cpu);
        let err = "gpu".parse::<DeviceChoice>().unwrap_err().to_string();
        assert!(err.contains("gpu") && err.contains("cuda"), "{err}");
        // Auto never fails; cuda fails exactly where auto falls back to the CPU.
        let auto = DeviceChoice::Auto.resolve().unwrap();
        assert_eq!(
            DeviceChoice::Cuda.resolve().is_ok(),
            auto != tch::Device::Cpu
        );
    }
}
