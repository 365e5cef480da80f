//! Stage 2 (in progress): the tri-modal generator with the tactile history, trained on chunks of
//! episodes with the Stage 1 modules frozen (SPEC 4.5). Built so far: the chunk geometry and the
//! training variants, the latent cache and the frozen-encoder shard builder; the loader and loop
//! come next.

pub mod cache;
pub mod chunk;
pub mod data;
pub mod encode;
pub mod objective;
pub mod variant;

pub use cache::{CacheStatus, LatentCache, Shard};
pub use chunk::{ChunkGeometry, ChunkIndices};
pub use variant::{LossSet, Stage2Variant};
