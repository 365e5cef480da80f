//! Architecture configs with the named presets (`paper`: the paper's Table `tab:arch_dims`; `tiny`: CPU tests and benchmarks) and a constructor
//! for FastWAM's own config dictionaries (the parity fixture's).

/// One expert's widths.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct ExpertConfig {
    /// Hidden width `D`.
    pub hidden: usize,
    /// FFN inner width.
    pub ffn: usize,
    /// Input/output channels: latent channels (video), 7 (action), 128 (tactile).
    pub io_dim: usize,
}

/// The whole generator. Every expert shares layers, heads and head_dim; attention width is
/// `heads * head_dim` for all of them, whatever their hidden width. Serializable (JSON, TOML)
/// so that files holding weights can say which architecture they are for.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotConfig {
    /// Video expert (Wan2.2 DiT shape).
    pub video: ExpertConfig,
    /// Tactile expert (ActionDiT shape on tactile latents); `None` for video + action models.
    pub tactile: Option<ExpertConfig>,
    /// Action expert (ActionDiT).
    pub action: ExpertConfig,
    /// Transformer blocks per expert.
    pub layers: usize,
    /// Attention heads.
    pub heads: usize,
    /// Width of one head.
    pub head_dim: usize,
    /// Text embedding width (context tokens).
    pub text_dim: usize,
    /// Sinusoidal timestep feature width (256).
    pub freq_dim: usize,
    /// LayerNorm / RMSNorm epsilon (1e-6).
    pub eps: f64,
    /// Video patch (frames, rows, columns): (1, 2, 2).
    pub patch: [usize; 3],
    /// Proprioception width (7).
    pub proprio_dim: usize,
    /// Width of the history context `c_tac` feeding the tactile modulation (256).
    pub history_dim: usize,
}

impl MotConfig {
    /// Paper Table `tab:arch_dims`: video 3072 / 14336, tactile and action 1024 / 4096, 30 layers,
    /// 24 heads x 128, text 4096.
    pub fn paper() -> Self {
        Self {
            video: ExpertConfig { hidden: 3072, ffn: 14336, io_dim: 48 },
            tactile: Some(ExpertConfig { hidden: 1024, ffn: 4096, io_dim: 128 }),
            action: ExpertConfig { hidden: 1024, ffn: 4096, io_dim: 7 },
            layers: 30,
            heads: 24,
            head_dim: 128,
            text_dim: 4096,
            freq_dim: 256,
            eps: 1e-6,
            patch: [1, 2, 2],
            proprio_dim: 7,
            history_dim: 256,
        }
    }

    /// The `tiny` preset: video 128 / 256, tactile and action 64 / 128, 4 layers, 4 heads x 32, text 64.
    pub fn tiny() -> Self {
        Self {
            video: ExpertConfig { hidden: 128, ffn: 256, io_dim: 48 },
            tactile: Some(ExpertConfig { hidden: 64, ffn: 128, io_dim: 128 }),
            action: ExpertConfig { hidden: 64, ffn: 128, io_dim: 7 },
            layers: 4,
            heads: 4,
            head_dim: 32,
            text_dim: 64,
            ..Self::paper()
        }
    }

    /// The `small` preset, for experiments on one GPU: video 1024 / 4096, tactile and action
    /// 512 / 2048, 12 layers, 8 heads x 128, text 1024 (371 M parameters with touch).
    pub fn small() -> Self {
        Self {
            video: ExpertConfig { hidden: 1024, ffn: 4096, io_dim: 48 },
            tactile: Some(ExpertConfig { hidden: 512, ffn: 2048, io_dim: 128 }),
            action: ExpertConfig { hidden: 512, ffn: 2048, io_dim: 7 },
            layers: 12,
            heads: 8,
            head_dim: 128,
            text_dim: 1024,
            ..Self::paper()
        }
    }

    /// A preset by name (`paper`, `small`, `tiny`).
    pub fn preset(name: &str) -> Option<Self> {
        match name {
            "paper" => Some(Self::paper()),
            "small" => Some(Self::small()),
            "tiny" => Some(Self::tiny()),
            _ => None,
        }
    }

    /// The same model without the tactile stream (FastWAM's video + action MoT, the `fast_wam`
    /// and `vla` baselines).
    pub fn without_tactile(mut self) -> Self {
        self.tactile = None;
        self
    }

    /// Attention width `heads * head_dim`.
    pub fn attention_width(&self) -> usize {
        self.heads * self.head_dim
    }

    /// Tokens per latent video frame for a latent grid of `rows x cols`.
    pub fn tokens_per_frame(&self, rows: usize, cols: usize) -> usize {
        (rows / self.patch[1]) * (cols / self.patch[2])
    }

    /// Checks the constraints the formulas rely on.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if !self.head_dim.is_multiple_of(2) {
            return Err(ConfigError::OddHeadDim { head_dim: self.head_dim });
        }
        let split = self.video_rope_split();
        if split.iter().any(|d| !d.is_multiple_of(2) || *d == 0) {
            return Err(ConfigError::RopeSplit { head_dim: self.head_dim, split });
        }
        if self.patch[0] != 1 {
            return Err(ConfigError::TemporalPatch { patch: self.patch });
        }
        if self.layers == 0 || self.heads == 0 {
            return Err(ConfigError::Empty { layers: self.layers, heads: self.heads });
        }
        Ok(())
    }

    /// Real dims of head_dim given to frame, row and column in the video RoPE:
    /// `[d - 2 floor(d/3), floor(d/3), floor(d/3)]` (FastWAM).
    pub fn video_rope_split(&self) -> [usize; 3] {
        let d = self.head_dim;
        [d - 2 * (d / 3), d / 3, d / 3]
    }
}

/// A generator config that breaks a constraint of the formulas.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum ConfigError {
    /// RoPE rotates pairs of dims.
    #[error("head_dim {head_dim} must be even (RoPE rotates pairs of dims)")]
    OddHeadDim {
        /// The head width.
        head_dim: usize,
    },
    /// FastWAM's split of head_dim over frame, row and column has an odd or empty part.
    #[error("head_dim {head_dim} gives an odd or empty video RoPE split {split:?} (frame, row, column)")]
    RopeSplit {
        /// The head width.
        head_dim: usize,
        /// Dims given to frame, row and column.
        split: [usize; 3],
    },
    /// Only FastWAM's temporal patch 1 is built.
    #[error("patch {patch:?}: only temporal patch 1 is supported (FastWAM's (1, 2, 2))")]
    TemporalPatch {
        /// The (frame, row, column) patch.
        patch: [usize; 3],
    },
    /// A model with no layer or no head.
    #[error("layers {layers} and heads {heads} must both be at least 1")]
    Empty {
        /// Transformer blocks.
        layers: usize,
        /// Attention heads.
        heads: usize,
    },
}

/// Parameter counts of a generator, per part.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ParamCounts {
    /// Video expert.
    pub video: usize,
    /// Tactile expert plus the history modulation MLP.
    pub tactile: usize,
    /// Action expert.
    pub action: usize,
    /// Proprioception encoder.
    pub proprio: usize,
}

impl ParamCounts {
    /// All parameters.
    pub fn total(&self) -> usize {
        self.video + self.tactile + self.action + self.proprio
    }
}

impl MotConfig {
    /// Parameters of one expert's shared parts (text and time embeddings, time projection,
    /// blocks) for hidden `d` and FFN `ffn`.
    fn trunk_params(&self, d: usize, ffn: usize) -> usize {
        let a = self.attention_width();
        let lin = |i: usize, o: usize| i * o + o;
        let attn = 3 * lin(d, a) + lin(a, d) + 2 * a; // q, k, v, o, norm_q, norm_k
        let block = 6 * d + 2 * attn + 2 * d + lin(d, ffn) + lin(ffn, d);
        lin(self.text_dim, d) + lin(d, d) + lin(self.freq_dim, d) + lin(d, d) + lin(d, 6 * d) + self.layers * block
    }

    /// Parameter counts from the formulas (no allocation; the `paper` model has about 7.05 B: video 5.0 B, tactile and action 1.0 B each).
    pub fn param_counts(&self) -> ParamCounts {
        let lin = |i: usize, o: usize| i * o + o;
        let v = self.video;
        let patch: usize = self.patch.iter().product();
        let video = self.trunk_params(v.hidden, v.ffn)
            + v.hidden * v.io_dim * patch
            + v.hidden
            + 2 * v.hidden
            + lin(v.hidden, patch * v.io_dim);
        let seq =
            |e: ExpertConfig| self.trunk_params(e.hidden, e.ffn) + lin(e.io_dim, e.hidden) + lin(e.hidden, e.io_dim);
        let tactile =
            self.tactile.map_or(0, |t| seq(t) + lin(self.history_dim, t.hidden) + lin(t.hidden, 6 * t.hidden));
        ParamCounts { video, tactile, action: seq(self.action), proprio: lin(self.proprio_dim, self.text_dim) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_match_spec_8() {
        let t = MotConfig::tiny();
        assert_eq!(
            (t.video.hidden, t.video.ffn, t.action.hidden, t.layers, t.heads, t.head_dim),
            (128, 256, 64, 4, 4, 32)
        );
        assert_eq!(t.tokens_per_frame(4, 8), 8, "64 x 128 video -> 4 x 8 latent -> 8 tokens per frame");
        let p = MotConfig::paper();
        assert_eq!((p.video.hidden, p.action.hidden, p.layers, p.attention_width()), (3072, 1024, 30, 3072));
        assert_eq!(p.tokens_per_frame(14, 28), 98, "224 x 448 video -> 98 tokens per frame");
        assert_eq!(t.video_rope_split(), [12, 10, 10]);
        assert_eq!(p.video_rope_split(), [44, 42, 42]);
        t.validate().unwrap();
        p.validate().unwrap();
    }
}
