//! `rdp`: the Reactive Diffusion Policy baseline (Xue et al., RSS 2025; public code
//! `xiaoxiaoxh/reactive_diffusion_policy`), model code only: tensors in, tensors out, like the
//! other model crates.
//!
//! RDP is slow-fast:
//! - the **fast policy**, the asymmetric tokenizer ([`tokenizer`]): a VAE over 32-step action
//!   chunks whose causal GRU decoder reads the newest tactile signal at every control tick;
//!   trained first, on its own (L1 reconstruction + 1e-6 KL);
//! - the **slow policy**, the latent diffusion policy ([`ldp`]): a FiLM-conditioned 1-D UNet
//!   ([`unet`]) that generates the frozen tokenizer's normalized latent with DDIM ([`ddim`]) from
//!   two observation steps (cameras, proprioception, tactile), at the slow rate;
//! - at deployment the slow policy's latent becomes the tokenizer's global code, and the fast
//!   decoder turns it into one action per tick from the tactile frames since the chunk's start.
//!
//! Tactile input ([`tactile`]): RDP's marker offsets through a 15-component PCA per pad; here the
//! pads' tangential mesh flow (the marker-offset analogue) through the same PCA, fitted on data
//! held out from the demonstrations, 30-d for the two pads; or RDP's force variant, the two
//! 6-D wrenches (12-d). See the module for why.
//!
//! The tokenizer's weights read and write under RDP's state-dict names ([`weights`]).
//!
//! Sizes: the tokenizer is RDP's exactly (about 10k parameters, already CPU-sized). The slow
//! policy is shrunk for a 2-core CPU the way `RdpConfig::cpu` records: UNet levels 64 / 128 / 256
//! (RDP: 512 / 1024 / 2048) with a 64-wide step embedding (RDP: 128), and a four-stage residual
//! GroupNorm CNN per camera (RDP: ResNet-18 from scratch with GroupNorm). `RdpConfig::paper` has
//! RDP's UNet and step embedding.
//!
//! Deviation: the actions are this project's normalized joint targets (six joints and the
//! gripper, the same encoding every other variant trains on), not RDP's relative TCP pose and
//! gripper width; so the action width is 7 and `n_latent_dims` 8 (RDP uses 8 for its 8- and
//! 10-wide actions).
//!
//! ```
//! use burn::tensor::{Device, Distribution, Tensor};
//! let device = Device::flex();
//! let cfg = rdp::RdpConfig::cpu(7, 30, 2, 37);
//! let at = cfg.tokenizer.init(&device).unwrap();
//! let a = Tensor::<3>::random([2, 32, 7], Distribution::Uniform(-1.0, 1.0), &device);
//! let tactile = Tensor::<3>::random([2, 32, 30], Distribution::Normal(0.0, 1.0), &device);
//! let post = at.encode(a);
//! assert_eq!(post.mean.dims(), [2, 16, 8]);
//! let code = at.code(post.mean);
//! assert_eq!(code.dims(), [2, 64]);
//! assert_eq!(at.decode(code, tactile).dims(), [2, 32, 7]);
//! ```

pub mod ddim;
pub mod ldp;
pub mod tactile;
pub mod tokenizer;
pub mod unet;
pub mod weights;

pub use ddim::Ddim;
pub use ldp::{CameraEncoderConfig, LatentDiffusionPolicy, LdpConfig};
pub use tactile::{PcaEmbedding, RangeNormalizer, TactileInput};
pub use tokenizer::{Tokenizer, TokenizerConfig};
pub use weights::NamedTensor;

/// Why an RDP model cannot be built or run.
#[derive(Debug, thiserror::Error)]
pub enum RdpError {
    /// Sizes that do not fit together.
    #[error("rdp: {0}")]
    Config(String),
    /// An input of the wrong shape.
    #[error("rdp: {0}")]
    Shape(String),
}

/// Both levels' sizes.
#[derive(Clone, Debug, PartialEq)]
pub struct RdpConfig {
    /// The fast policy.
    pub tokenizer: TokenizerConfig,
    /// The slow policy.
    pub ldp: LdpConfig,
}

impl RdpConfig {
    /// The CPU preset: RDP's tokenizer, the shrunk slow policy (see the crate docs), for
    /// `action_dim`-wide actions, a `tactile_dim`-wide tactile signal, `cameras` cameras and
    /// `low_dim` low-dimensional values per observation step.
    pub fn cpu(action_dim: usize, tactile_dim: usize, cameras: usize, low_dim: usize) -> Self {
        let tokenizer = TokenizerConfig::new(action_dim, tactile_dim);
        let ldp = LdpConfig::new(
            cameras,
            CameraEncoderConfig::new(vec![16, 32, 64, 128]),
            low_dim,
            tokenizer.latent_steps(),
            tokenizer.embed_channels,
            vec![64, 128, 256],
        );
        Self { tokenizer, ldp }
    }

    /// RDP's own UNet (levels 512 / 1024 / 2048, step embedding 128; about 188 M parameters);
    /// the camera encoder stays the CPU preset's.
    pub fn paper(action_dim: usize, tactile_dim: usize, cameras: usize, low_dim: usize) -> Self {
        let mut c = Self::cpu(action_dim, tactile_dim, cameras, low_dim);
        c.ldp.down_dims = vec![512, 1024, 2048];
        c.ldp.step_embed_dim = 128;
        c
    }
}
