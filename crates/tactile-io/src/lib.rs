//! `tactile-io`: the bottom layer of TacWAM. Payload types every other crate uses, MCAP episode
//! files (writer, a validating reader that holds the file in memory, 30 Hz synchronization,
//! index), and dataset statistics, the `TactileSource` trait and the synthetic visuotactile
//! sensor, the `Robot` trait, the task vocabulary ([`tasks`]), and the hardware layer: the Piper over CAN ([`piper`]: protocol,
//! SocketCAN, driver, simulated firmware, leader/follower listener, `PiperRobot`), the Xense SDK
//! bridge ([`xense`]), V4L2 cameras ([`camera`]) and the demonstration recorder ([`recorder`]).
//!
//! Main design decision: **validate at the boundary, once.** Every payload type checks shape and
//! finiteness in its constructor, the writer refuses what the reader would refuse, and the
//! reader checks checksums, channel layout, schemas and every decoded value, returning an
//! [`episode::EpisodeError`] that names the file, the channel and the frame. Nothing downstream
//! re-checks, and nothing here panics on external input. Episodes use Foxglove's well-known
//! `RawImage` for images and small embedded protobuf schemas for the rest, so a recording opens
//! in Foxglove as it is (see `docs/data-format.md`).
//!
//! ```
//! use tactile_io::demo::DemoConfig;
//! use tactile_io::episode::{EpisodeReader, EpisodeWriter, SyncConfig, WriterConfig};
//! use tactile_io::payload::EpisodeOutcome;
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let demo = DemoConfig { n_frames: 10, ..DemoConfig::tiny() };
//! let dir = tempfile::tempdir()?;
//! let path = dir.path().join("episode.mcap");
//! let mut writer = EpisodeWriter::create(&path, demo.meta(), &WriterConfig::default())?;
//! for frame in demo.frames() {
//!     writer.write_frame(&frame)?;
//! }
//! writer.finish(&EpisodeOutcome { success: Some(true), failure_reason: None })?;
//!
//! let reader = EpisodeReader::open(&path)?;
//! assert_eq!(reader.index().meta.task, "format_demo");
//! let frames: Vec<_> = reader.frames(SyncConfig::default())?.collect::<Result<_, _>>()?;
//! assert_eq!(frames.len(), 10);
//! assert_eq!(frames[3], demo.frame(3));
//! # Ok(()) }
//! ```

pub mod camera;
pub mod corpus;
pub mod demo;
pub mod episode;
pub mod kinematics;
pub mod payload;
pub mod piper;
#[cfg(unix)]
pub mod recorder;
pub mod robot;
pub mod schema;
pub mod source;
pub mod stats;
pub mod synthetic;
pub mod tasks;
#[cfg(unix)]
pub mod xense;

/// Locks `m`, taking the data even if a thread panicked while holding it: the driver and
/// recorder threads share plain state caches that stay valid whatever a writer was doing.
pub(crate) fn lock<T>(m: &std::sync::Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}
