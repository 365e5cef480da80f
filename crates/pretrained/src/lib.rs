//! `pretrained`: the paper's own starting point. Imports published checkpoints into this
//! project's files: the video expert from a Wan2.2-TI2V-5B DiT, the action expert from a
//! FastWAM ActionDiT backbone (or a FastWAM run), the tactile expert from the same action
//! weights, and the Wan2.2 VAE's encoder; then loads such an import where training starts.
//!
//! - [`tensors`]: lazy tensors of safetensors files (single or sharded with an index json)
//!   and PyTorch `.pt` / `.pth` files (burn-store's reader), any float dtype read as f32.
//! - [`plan`]: the key mapping, fresh parts and every missing, unexpected or mis-shaped key.
//! - [`folder`]: the import folder (`generator.safetensors`, `vae.safetensors`,
//!   `import.json`), and [`folder::ImportedGenerator`] that training loads.
//! - `torch_file` (feature `test-support`): writes small PyTorch checkpoints for tests.
//!
//! Main design decision: parts no published checkpoint has (the action and tactile encoders
//! and heads after a backbone import, the history modulation, an absent expert) are not
//! invented here. They are listed in the file as `fresh` and the training run initializes
//! them with its own seeded initialization, so an import is exactly the published numbers.
//!
//! ```
//! use pretrained::plan::{ImportPlan, Sources};
//! use pretrained::torch_file::{self, Value};
//! use mot_generator::config::MotConfig;
//!
//! let dir = tempfile::tempdir().unwrap();
//! // A "VAE" checkpoint with one tensor is refused with every missing key named.
//! let vae = dir.path().join("Wan2.2_VAE.pth");
//! let conv1 = torch_file::tensor(&[8, 12, 3, 3, 3], vec![0.0; 8 * 12 * 27]);
//! torch_file::write(&vae, &Value::StateDict(vec![("encoder.conv1.weight".into(), conv1)])).unwrap();
//! let sources = Sources { vae: Some(vae), ..Default::default() };
//! let plan = ImportPlan::new(&sources, "tiny", MotConfig::tiny()).unwrap();
//! assert!(plan.problems.iter().any(|p| p.starts_with("missing vae:encoder.conv1.bias")));
//! assert!(plan.check().is_err());
//! ```
//!
//! May depend on: `burn`, `mot-generator`, `saf`. Must not depend on: `trainer`, `deploy`.

use std::path::{Path, PathBuf};

pub mod folder;
pub mod plan;
pub mod tensors;
#[cfg(feature = "test-support")]
pub mod torch_file;

/// Why an import failed.
#[derive(Debug, thiserror::Error)]
pub enum ImportError {
    /// A file operation failed.
    #[error("{}: {op}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// What we were doing.
        op: &'static str,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// A file is not what it should be.
    #[error("{}: {detail}", path.display())]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong, naming the key where there is one.
        detail: String,
    },
    /// burn-store's PyTorch reader refused a file.
    #[error("{}: not a PyTorch checkpoint that can be read: {source}", path.display())]
    Pytorch {
        /// The file.
        path: PathBuf,
        /// The reader's error.
        #[source]
        source: burn::store::pytorch_reader::PytorchError,
    },
    /// The checkpoints do not fit the generator.
    #[error("the checkpoints do not fit the {preset} generator ({} problems):\n  {}", problems.len(), first_lines(problems))]
    Mismatch {
        /// The preset imported into.
        preset: String,
        /// One line per key.
        problems: Vec<String>,
    },
    /// The output folder exists.
    #[error("{}: exists; an import never replaces an earlier one (choose another --out or remove it)", .0.display())]
    Exists(PathBuf),
    /// Writing a safetensors file failed.
    #[error("writing {}: {source}", path.display())]
    Write {
        /// The file.
        path: PathBuf,
        /// The writer's error.
        #[source]
        source: safetensors::SafeTensorError,
    },
    /// The request itself is wrong.
    #[error("{0}")]
    Usage(String),
    /// Loading into the generator failed.
    #[error(transparent)]
    Weights(#[from] mot_generator::weights::WeightsError),
    /// Loading the VAE encoder failed.
    #[error(transparent)]
    Vae(#[from] saf::wan_vae::WanVaeError),
}

/// The first 20 lines, and how many more there are.
fn first_lines(lines: &[String]) -> String {
    let mut s = lines.iter().take(20).cloned().collect::<Vec<_>>().join("\n  ");
    if lines.len() > 20 {
        s.push_str(&format!("\n  ... and {} more (`--dry-run` lists them all)", lines.len() - 20));
    }
    s
}

pub(crate) fn io<'a>(path: &'a Path, op: &'static str) -> impl FnOnce(std::io::Error) -> ImportError + 'a {
    move |source| ImportError::Io { path: path.into(), op, source }
}
