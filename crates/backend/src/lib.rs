//! Compute-device selection for every TacWAM binary, in one place.
//!
//! burn 0.22 has no backend type parameter: a tensor's backend is chosen at run time by the
//! [`Device`] it lives on. This crate owns that choice. Binaries parse `--device cpu|wgpu|cuda`
//! into a [`DeviceChoice`] and call [`DeviceChoice::device`]; library crates only ever receive a
//! `&Device`.
//!
//! Main design decision: the CPU backend is burn's **flex** backend (pure Rust, rayon + gemm),
//! not ndarray. burn 0.22 deprecates ndarray, and neither ndarray nor wgpu implements the
//! backward pass of bilinear interpolation, which the SAF encoder needs; flex does (see
//! `docs/ARCHITECTURE.md`). GPU backends are cargo features of this crate (`gpu` for wgpu,
//! `cuda` for CUDA), so the rest of the workspace never names a backend.
//!
//! ```
//! use backend::DeviceChoice;
//! let choice: DeviceChoice = "cpu".parse().unwrap();
//! let device = choice.device().unwrap();
//! let x = burn::tensor::Tensor::<1>::from_floats([1.0, 2.0, 3.0], &device);
//! assert_eq!(x.sum().into_scalar::<f32>(), 6.0);
//! ```

use std::fmt;
use std::str::FromStr;

pub use burn::tensor::Device;

/// Which compute device a run uses, as named on the command line (`--device`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum DeviceChoice {
    /// burn's flex CPU backend (the default; what tests and CI use).
    #[default]
    Cpu,
    /// wgpu's default adapter (needs the `gpu` feature).
    Wgpu,
    /// CUDA device 0 (needs the `cuda` feature).
    Cuda,
}

/// Why a device could not be provided.
#[derive(Debug, thiserror::Error)]
pub enum DeviceError {
    /// The name given to `--device` is not one we know.
    #[error("unknown device `{given}`: expected one of cpu, wgpu, cuda")]
    UnknownName {
        /// What the user typed.
        given: String,
    },
    /// The device exists in principle but this binary was built without its cargo feature.
    #[error("device `{choice}` is not compiled into this binary: rebuild with `--features {feature}`")]
    NotCompiled {
        /// The requested device.
        choice: DeviceChoice,
        /// The cargo feature that enables it.
        feature: &'static str,
    },
}

/// The CPU device (flex), which every build has: for tests, examples and CPU-only tools.
pub fn cpu() -> Device {
    Device::flex()
}

impl DeviceChoice {
    /// All choices, in the order the help text lists them.
    pub const ALL: [DeviceChoice; 3] = [DeviceChoice::Cpu, DeviceChoice::Wgpu, DeviceChoice::Cuda];

    /// Whether this binary was compiled with support for this device.
    pub fn is_compiled(self) -> bool {
        match self {
            DeviceChoice::Cpu => true,
            DeviceChoice::Wgpu => cfg!(feature = "gpu"),
            DeviceChoice::Cuda => cfg!(feature = "cuda"),
        }
    }

    /// The inference device for this choice (no autodiff). Call `.autodiff()` on it for training.
    pub fn device(self) -> Result<Device, DeviceError> {
        match self {
            DeviceChoice::Cpu => Ok(cpu()),
            DeviceChoice::Wgpu => wgpu_device(),
            DeviceChoice::Cuda => cuda_device(),
        }
    }
}

#[cfg(feature = "gpu")]
fn wgpu_device() -> Result<Device, DeviceError> {
    Ok(Device::wgpu(burn::tensor::DeviceKind::DefaultDevice))
}

#[cfg(not(feature = "gpu"))]
fn wgpu_device() -> Result<Device, DeviceError> {
    Err(DeviceError::NotCompiled { choice: DeviceChoice::Wgpu, feature: "gpu" })
}

#[cfg(feature = "cuda")]
fn cuda_device() -> Result<Device, DeviceError> {
    Ok(Device::cuda(0))
}

#[cfg(not(feature = "cuda"))]
fn cuda_device() -> Result<Device, DeviceError> {
    Err(DeviceError::NotCompiled { choice: DeviceChoice::Cuda, feature: "cuda" })
}

impl fmt::Display for DeviceChoice {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            DeviceChoice::Cpu => "cpu",
            DeviceChoice::Wgpu => "wgpu",
            DeviceChoice::Cuda => "cuda",
        })
    }
}

impl FromStr for DeviceChoice {
    type Err = DeviceError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim().to_ascii_lowercase().as_str() {
            "cpu" | "flex" => Ok(DeviceChoice::Cpu),
            "wgpu" | "gpu" => Ok(DeviceChoice::Wgpu),
            "cuda" => Ok(DeviceChoice::Cuda),
            _ => Err(DeviceError::UnknownName { given: s.to_owned() }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Tensor;

    #[test]
    fn names_round_trip() {
        for choice in DeviceChoice::ALL {
            assert_eq!(choice.to_string().parse::<DeviceChoice>().unwrap(), choice);
        }
    }

    #[test]
    fn unknown_name_is_an_error_naming_it() {
        let err = "tpu".parse::<DeviceChoice>().unwrap_err();
        assert!(err.to_string().contains("`tpu`"), "{err}");
    }

    #[test]
    fn every_device_is_either_compiled_in_or_names_its_feature() {
        // Whatever features this build has, each choice holds one of the two: compiled in (a
        // device comes back; computing on a GPU is `cargo xtask gpu-check`'s job, not a unit
        // test's) or refused with the feature to build with.
        for (choice, feature) in [(DeviceChoice::Cpu, ""), (DeviceChoice::Wgpu, "gpu"), (DeviceChoice::Cuda, "cuda")] {
            match (choice.is_compiled(), choice.device()) {
                (true, Ok(_)) => {}
                (true, Err(e)) => panic!("{choice} is compiled in but refused: {e}"),
                (false, Ok(_)) => panic!("{choice} is not compiled in but a device came back"),
                (false, Err(e)) => {
                    let text = e.to_string();
                    assert!(text.contains(&format!("--features {feature}")), "{choice}: {text}");
                    assert!(matches!(e, DeviceError::NotCompiled { choice: c, .. } if c == choice), "{choice}: {e:?}");
                }
            }
        }
        assert_eq!(DeviceChoice::Wgpu.is_compiled(), cfg!(feature = "gpu"));
        assert_eq!(DeviceChoice::Cuda.is_compiled(), cfg!(feature = "cuda"));
    }

    #[test]
    fn cpu_device_computes_and_differentiates() {
        let device = DeviceChoice::Cpu.device().unwrap().autodiff();
        let x = Tensor::<1>::from_floats([1.0, -2.0, 3.0], &device).require_grad();
        let loss = (x.clone() * x.clone()).sum();
        let grads = loss.backward();
        let g = x.grad(&grads).expect("x is a leaf that requires grad");
        let g: Vec<f32> = g.into_data().try_to_vec::<f32>().unwrap();
        assert_eq!(g, vec![2.0, -4.0, 6.0]);
    }
}
