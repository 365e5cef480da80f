//! The Stage 2 chunk geometry (paper, "Action/State Representation and Chunked Inference"): which frames of an episode one training sample
//! reads, and how it is padded at the episode's edges.
//!
//! For a chunk starting at frame `t0` of an `n`-frame episode:
//! - video: frames `t0, t0 + 4, ..., t0 + 32` (33 frames subsampled by 4 -> 9), frame 0 the anchor;
//!   a causal video encoder (the Wan2.2 VAE) reads the whole clip `t0 ..= t0 + 32` instead
//!   ([`ChunkGeometry::clip`]) and maps it to the same 9 latents;
//! - tactile: `t0 .. t0 + 32` (33 steps: the anchor `T0` and 32 futures);
//! - actions: `t0 .. t0 + 31` (32 steps) with `is_pad` set past the episode's end;
//! - history: the 32 frames `t0 - 31 ..= t0` (the current one last);
//! - proprio: the joints at `t0`.
//!
//! **Decision:** frames past the episode end repeat the last frame (video and tactile targets
//! then show the arm at rest, which is what happens after a recording stops); padded actions
//! repeat the last action and are masked out of the loss (FastWAM's `action_is_pad`). At the
//! episode start the history repeats frame 0.

/// Why a chunk geometry cannot be used.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum GeometryError {
    /// A length is zero.
    #[error("chunk geometry: {name} is 0 (every length must be at least 1)")]
    ZeroLength {
        /// The field.
        name: &'static str,
    },
}

/// Chunk lengths (paper: 9 video frames at stride 4, 32 tactile futures, 32 actions, 32 history).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct ChunkGeometry {
    /// Video frames including the anchor.
    pub video_frames: usize,
    /// Frames between two video frames.
    pub video_stride: usize,
    /// Tactile futures after the anchor.
    pub tactile_horizon: usize,
    /// Actions.
    pub action_horizon: usize,
    /// History window length.
    pub history: usize,
}

impl ChunkGeometry {
    /// The paper's (and both presets') chunk.
    pub fn paper() -> Self {
        Self { video_frames: 9, video_stride: 4, tactile_horizon: 32, action_horizon: 32, history: 32 }
    }

    /// Checks that every length is at least 1, naming the first that is not.
    pub fn validate(&self) -> Result<(), GeometryError> {
        let lengths = [
            ("video_frames", self.video_frames),
            ("video_stride", self.video_stride),
            ("tactile_horizon", self.tactile_horizon),
            ("action_horizon", self.action_horizon),
            ("history", self.history),
        ];
        match lengths.iter().find(|(_, v)| *v == 0) {
            Some((name, _)) => Err(GeometryError::ZeroLength { name }),
            None => Ok(()),
        }
    }
}

/// The frame indices one chunk reads (all valid indices into the episode).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ChunkIndices {
    /// Chunk start.
    pub t0: usize,
    /// Video frames, anchor first.
    pub video: Vec<usize>,
    /// Tactile steps, anchor first (`1 + tactile_horizon`).
    pub tactile: Vec<usize>,
    /// Action steps.
    pub action: Vec<usize>,
    /// `true` where the action step lies past the episode end.
    pub action_is_pad: Vec<bool>,
    /// History frames, oldest first, the current frame last.
    pub history: Vec<usize>,
}

impl ChunkGeometry {
    /// Indices of the chunk starting at `t0` in an episode of `n` frames, or `None` when
    /// `t0 >= n` or the episode is empty.
    pub fn indices(&self, t0: usize, n: usize) -> Option<ChunkIndices> {
        if n == 0 || t0 >= n {
            return None;
        }
        let last = n - 1;
        let clamp = |i: usize| i.min(last);
        Some(ChunkIndices {
            t0,
            video: (0..self.video_frames).map(|k| clamp(t0 + k * self.video_stride)).collect(),
            tactile: (0..=self.tactile_horizon).map(|k| clamp(t0 + k)).collect(),
            action: (0..self.action_horizon).map(|k| clamp(t0 + k)).collect(),
            action_is_pad: (0..self.action_horizon).map(|k| t0 + k > last).collect(),
            history: history::window_indices(t0, self.history),
        })
    }

    /// Every chunk start of an `n`-frame episode taken every `stride` frames.
    pub fn starts(&self, n: usize, stride: usize) -> Vec<usize> {
        (0..n).step_by(stride.max(1)).collect()
    }

    /// [`Self::starts`] and, besides, every one of the first `dense` frames, ascending.
    pub fn starts_with_dense(&self, n: usize, stride: usize, dense: usize) -> Vec<usize> {
        let mut starts = self.starts(n, stride);
        starts.extend(0..dense.min(n));
        starts.sort_unstable();
        starts.dedup();
        starts
    }

    /// Frames of the clip `t0 ..= t0 + (video_frames - 1) video_stride` that a causal video
    /// encoder reads for the chunk at `t0` (past the episode end, the last frame repeats, as
    /// for the subsampled frames); empty when `t0 >= n`.
    pub fn clip(&self, t0: usize, n: usize) -> Vec<usize> {
        if t0 >= n {
            return Vec::new();
        }
        let len = (self.video_frames - 1) * self.video_stride + 1;
        (t0..t0 + len).map(|i| i.min(n - 1)).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_chunk_in_the_middle_reads_consecutive_frames() {
        let g = ChunkGeometry::paper();
        let c = g.indices(40, 200).unwrap();
        assert_eq!(c.video, vec![40, 44, 48, 52, 56, 60, 64, 68, 72]);
        assert_eq!(c.tactile, (40..=72).collect::<Vec<_>>());
        assert_eq!(c.action, (40..72).collect::<Vec<_>>());
        assert!(c.action_is_pad.iter().all(|p| !p));
        assert_eq!(c.history, (9..=40).collect::<Vec<_>>());
    }

    #[test]
    fn a_clip_holds_every_frame_the_subsampled_video_spans() {
        let g = ChunkGeometry::paper();
        let clip = g.clip(40, 200);
        assert_eq!(clip, (40..=72).collect::<Vec<_>>());
        let ix = g.indices(40, 200).unwrap();
        assert!(ix.video.iter().enumerate().all(|(k, &f)| clip[4 * k] == f), "every 4th clip frame is a video frame");
        let end = g.clip(90, 100);
        assert_eq!((end.len(), end[9], end[10], end[32]), (33, 99, 99, 99));
        assert!(g.clip(100, 100).is_empty());
        assert_eq!(g.starts_with_dense(20, 8, 3), [0, 1, 2, 8, 16]);
        assert_eq!(g.starts_with_dense(2, 8, 5), [0, 1]);
    }

    #[test]
    fn the_episode_end_pads_by_repeating_and_masks_actions() {
        let g = ChunkGeometry::paper();
        let c = g.indices(90, 100).unwrap();
        assert_eq!(c.video, vec![90, 94, 98, 99, 99, 99, 99, 99, 99]);
        assert_eq!(c.tactile[..10], [90, 91, 92, 93, 94, 95, 96, 97, 98, 99]);
        assert!(c.tactile[10..].iter().all(|&i| i == 99));
        assert_eq!(c.action[9..], [99; 23]);
        assert_eq!(c.action_is_pad.iter().filter(|p| **p).count(), 22, "steps 100..=121 are padding");
        assert!(!c.action_is_pad[9], "frame 99 is real");
        // The last frame as a start: one real action.
        let c = g.indices(99, 100).unwrap();
        assert_eq!(c.action_is_pad.iter().filter(|p| !**p).count(), 1);
        assert!(g.indices(100, 100).is_none());
        assert!(g.indices(0, 0).is_none());
    }

    #[test]
    fn the_episode_start_pads_the_history_with_frame_zero() {
        let g = ChunkGeometry::paper();
        let c = g.indices(3, 50).unwrap();
        assert_eq!(c.history.len(), 32);
        assert_eq!(c.history[..29], [0; 29]);
        assert_eq!(c.history[29..], [1, 2, 3]);
        assert_eq!(g.starts(10, 4), [0, 4, 8]);
    }
}
