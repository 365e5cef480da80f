//! MCAP episodes: writer, a validating reader (the whole file in memory, its frames decoded one
//! at a time) with 30 Hz synchronization, and index.
//!
//! Layout and encodings: [`crate::schema`] and `docs/data-format.md`.

mod error;
mod index;
mod metadata;
mod reader;
mod writer;

pub use error::{EpisodeError, ErrorKind, Location};
pub use index::{EpisodeIndex, StreamIndex};
pub(crate) use metadata::to_record as metadata_record;
pub use reader::{EpisodeReader, Frames, Gap, GapPolicy, Sample, Samples, SyncConfig, SyncReport};
pub use writer::{Clock, EpisodeWriter, ExtraChannel, WriterConfig};
