//! `mot-generator`: the tri-modal Mixture-of-Transformers (video, tactile, action experts), exact
//! to FastWAM and Wan2.2, with the joint and action-only samplers (paper, "TacWAM Overview" and "Training and Inference").
//!
//! - [`config`]: architectures and the `paper` / `tiny` presets.
//! - [`model`]: the experts joined by one masked attention over `[V0 | V1:F | T0 | T1:H | A]`
//!   under any `agt-mask` variant; the anchor prefill and cached action step of the fast path.
//! - [`sampler`]: joint sampling and the action-only fast path.
//! - [`weights`]: FastWAM / Wan2.2 state-dict names (load, save, read the architecture).
//! - [`text`]: the text-encoder trait, precomputed embeddings and the built-in tokenizer + table.
//! - [`parity`]: every output of the FastWAM parity case, compared with the reference.
//!
//! Main design decision: attention runs per query segment over only the key segments that
//! segment may read, so blocked pairs cost nothing and anchors see the same keys in the joint pass
//! as in the prefill; the fast path therefore equals the joint sampler's actions.
//!
//! ```
//! use agt_mask::Variant;
//! use burn::tensor::{Device, Distribution, Tensor};
//! use mot_generator::config::MotConfig;
//! use mot_generator::model::{Mixing, MotModel};
//! use mot_generator::sampler::{ActionQuery, sample_actions};
//!
//! let device = Device::flex();
//! let mut cfg = MotConfig::tiny();
//! cfg.layers = 1;
//! let model = MotModel::new(cfg, &device);
//! let n = |s: [usize; 3]| Tensor::<3>::random(s, Distribution::Normal(0.0, 1.0), &device);
//! let query = ActionQuery {
//!     video0: Tensor::random([1, 48, 1, 4, 8], Distribution::Normal(0.0, 1.0), &device),
//!     tactile0: Some(n([1, 1, 128])),
//!     noise: n([1, 32, 7]),
//!     context: n([1, 16, 64]),
//!     proprio: Tensor::zeros([1, 7], &device),
//! };
//! let schedule = losses::flow::FlowMatching::default().inference_schedule(4);
//! let actions = sample_actions(&model, query, &schedule, Mixing::new(Variant::Agt)).unwrap();
//! assert_eq!(actions.dims(), [1, 32, 7]);
//! ```
//!
//! May depend on: `burn`, `agt-mask`, `losses`. Must not depend on: `tactile-io`, `sim`,
//! `trainer`, `deploy` (no file I/O: weights and cases come in as bytes).

pub mod block;
pub mod config;
pub mod expert;
pub mod model;
pub mod nn;
pub mod parity;
pub mod sampler;
pub mod text;
pub mod weights;
