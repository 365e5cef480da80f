//! Stage 2: the tri-modal generator with the tactile history, trained on chunks of episodes with
//! the Stage 1 modules frozen (SPEC 4.5): chunk geometry, training variants, the latent cache and
//! its frozen-encoder shard builder, batches, the objective and the loop.

pub mod cache;
pub mod chunk;
mod config;
pub mod data;
pub mod encode;
pub mod objective;
mod train;
pub mod variant;

pub use cache::{CacheStatus, LatentCache, Shard};
pub use chunk::{ChunkGeometry, ChunkIndices};
pub use config::{Stage2Config, Stage2Data, Stage2Loop, Stage2Loss, Stage2Model as Stage2ModelConfig};
pub use train::{Stage2Report, Terms, held_out_terms, train, write_figures};
pub use variant::{LossSet, Stage2Variant};
