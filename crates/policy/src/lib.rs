//! `policy`: the assembled TacWAM network and everything training and deployment must agree on
//! about it, below both `trainer` and `deploy` (`docs/ARCHITECTURE.md`).
//!
//! - [`actions`]: [`ActionEncoding`], how a chunk of joint targets becomes the action stream's
//!   targets (absolute, or relative to the joints observed at the chunk's start) and back.
//! - [`chunk`]: the chunk geometry (9 video frames at stride 4, 32 tactile futures, 32 actions,
//!   a 32-frame history) and its padding at episode edges.
//! - [`variant`]: TacWAM, the paper's staged ablations and the baselines, each as a mask, a
//!   history switch, a stream set and a loss set.
//! - [`model`]: [`Stage2Model`], the generator with its history encoder and prompt table, the
//!   unit a Stage 2 checkpoint stores.
//! - [`features`]: how payloads become network inputs (camera pair side by side, normalized
//!   tactile fields in channel-first layout, normalized joints), used by the latent cache at
//!   training time and by the runtime on the robot, so the two can never drift apart.
//! - [`proprio`]: [`ProprioEncoding`], what the proprio context token reads: the joints (the
//!   paper) and optionally their displacement over the last few frames.
//! - [`video`]: [`VideoNorm`], the per-channel z-score of the video latents (the role of
//!   Wan2.2's latent mean and std for the parameter-free encoder).
//! - [`spec`]: [`PolicySpec`], the description a Stage 2 checkpoint carries of how to rebuild
//!   its network and which frozen Stage 1 checkpoint it was trained against.
//!
//! Main design decision: one definition of every payload-to-tensor conversion. A policy is only
//! as good as the agreement between the tensors it was trained on and the tensors it sees, so
//! the trainer and the runtime call the same functions here rather than each having its own.
//!
//! ```
//! use policy::{Stage2Variant, features::camera_pair};
//! use tactile_io::payload::RgbImage;
//!
//! let v: Stage2Variant = "tacwam".parse().unwrap();
//! assert!(v.fast_path() && v.uses_history());
//! let (a, b) = (RgbImage::filled(4, 2, [255, 0, 0]).unwrap(), RgbImage::filled(4, 2, [0, 0, 255]).unwrap());
//! let mut pixels = Vec::new();
//! assert_eq!(camera_pair(&a, &b, &mut pixels).unwrap(), [2, 8], "two 4 x 2 views side by side");
//! assert_eq!((pixels[0], pixels[4]), (1.0, 0.0), "red channel: overhead left, wrist right");
//! ```

pub mod actions;
pub mod chunk;
pub mod features;
pub mod model;
pub mod proprio;
pub mod rdp;
pub mod spec;
pub mod variant;
pub mod video;

pub use actions::ActionEncoding;
pub use chunk::ChunkGeometry;
pub use model::{Stage2Model, TEXT_VOCAB};
pub use proprio::ProprioEncoding;
pub use spec::{PolicySpec, SafWidths, SpecError};
pub use variant::{LossSet, Stage2Variant, UnknownVariant};
pub use video::VideoNorm;

/// Statistics of three frames of the synthetic tiny demo, for the unit tests.
#[cfg(test)]
pub(crate) fn test_stats() -> tactile_io::stats::DatasetStats {
    let mut acc = tactile_io::stats::StatsAccumulator::default();
    for frame in tactile_io::demo::DemoConfig::tiny().frames().take(3) {
        acc.add_frame(&frame);
    }
    acc.finish(tactile_io::stats::DatasetStats::DEFAULT_CLIP_SIGMA).unwrap()
}
