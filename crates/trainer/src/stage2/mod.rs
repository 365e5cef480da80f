//! Stage 2: the tri-modal generator with the tactile history, trained on chunks of episodes with
//! the Stage 1 modules frozen (paper, "TacWAM Training with Frozen Tactile Representation"): chunk geometry, training variants, the latent cache and
//! its frozen-encoder shard builder, batches, the objective and the loop.

pub mod cache;
mod config;
pub mod data;
pub mod encode;
pub mod objective;
mod train;

pub use cache::{CacheStatus, LatentCache, Shard};
pub use config::{Stage2Config, Stage2Data, Stage2Loop, Stage2Loss, Stage2Model as Stage2ModelConfig};
/// The chunk geometry (it lives in `policy`, shared with the runtime).
pub use policy::chunk;
pub use policy::chunk::{ChunkGeometry, ChunkIndices};
/// The variants (they live in `policy`, below the trainer and the runtime).
pub use policy::variant;
pub use policy::{LossSet, Stage2Variant};
pub(crate) use train::{FrozenStage1, episode_latents, file_names, fit_actions_named};
pub use train::{Stage2Report, Terms, action_gradients, batch_gradients, held_out_terms, train, write_figures};
