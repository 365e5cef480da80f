//! [`PolicySpec`]: what a Stage 2 checkpoint says about rebuilding its network. The trainer
//! writes it into `checkpoint.json` (`extra.policy`); the runtime reads it back, so a robot
//! computer needs no training config to load a policy.

use serde::{Deserialize, Serialize};

/// Key of the spec inside a checkpoint's `extra` object.
pub const EXTRA_KEY: &str = "policy";

/// The frozen Stage 1 weights (E_SAF and R_tac) a policy checkpoint carries among its attached
/// files (`checkpoint::save_with_files`), so it loads wherever it is copied; their FNV-1a 64 is
/// [`PolicySpec::stage1_weights_fnv64`].
pub const STAGE1_WEIGHTS_FILE: &str = "stage1.safetensors";

/// The frozen appearance encoder's weights (the Wan2.2 VAE encoder, safetensors under its
/// reference names) that a Stage 1 checkpoint with `model.appearance = "wan_vae"` carries among
/// its attached files, and every policy checkpoint trained on it too: training, the latent
/// cache and the deployed runtime all encode tactile images with these bytes. Absent for the
/// parameter-free `pixel_unshuffle`.
pub const APPEARANCE_FILE: &str = "appearance.safetensors";

/// The camera pair's video encoder weights (the Wan2.2 VAE, safetensors under its reference
/// names) that a policy checkpoint trained with `model.video_encoder = "wan_vae"` carries among
/// its attached files: the latent cache and the deployed runtime encode camera images with these
/// bytes. Absent for the parameter-free `pixel_unshuffle`.
pub const VIDEO_ENCODER_FILE: &str = "video_encoder.safetensors";

/// The file attached to a policy checkpoint that holds its trained weights when the main
/// weights are their moving average (the trainer's `train.ema_decay`); `--resume` trains on it.
pub const RAW_WEIGHTS_FILE: &str = "raw_weights.safetensors";

/// Widths of the frozen SAF encoder and reconstructor (mirrors `saf::network::SafConfig`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SafWidths {
    /// Force and flow branch channels.
    pub grid_channels: usize,
    /// Per-side fused channels.
    pub side_channels: usize,
    /// `z_tac` width.
    pub latent_dim: usize,
    /// Reconstructor trunk width.
    pub trunk: usize,
    /// Channels of the decoder's 7 x 5 grid.
    pub decoder_channels: usize,
}

impl SafWidths {
    /// The widths of `cfg`.
    pub fn of(cfg: &saf::network::SafConfig) -> Self {
        Self {
            grid_channels: cfg.grid_channels,
            side_channels: cfg.side_channels,
            latent_dim: cfg.latent_dim,
            trunk: cfg.trunk,
            decoder_channels: cfg.decoder_channels,
        }
    }

    /// The SAF config with these widths.
    pub fn config(&self) -> saf::network::SafConfig {
        saf::network::SafConfig::new()
            .with_grid_channels(self.grid_channels)
            .with_side_channels(self.side_channels)
            .with_latent_dim(self.latent_dim)
            .with_trunk(self.trunk)
            .with_decoder_channels(self.decoder_channels)
    }
}

/// How to rebuild a trained policy.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolicySpec {
    /// The variant's name (`tacwam`, `wo_history`, `fast_wam`, ...).
    pub variant: String,
    /// The generator preset (`tiny`, `paper`).
    pub preset: String,
    /// Transformer layers (the preset's, unless the run changed them).
    pub layers: usize,
    /// Prompt length in tokens.
    pub text_len: usize,
    /// Contact threshold on `|F_resultant|`, N.
    pub contact_threshold_n: f32,
    /// The frozen appearance encoder (`pixel_unshuffle`).
    pub appearance: String,
    /// Widths of the frozen SAF modules.
    pub saf: SafWidths,
    /// The Stage 1 checkpoint folder the generator was trained against.
    pub stage1_checkpoint: String,
    /// FNV-1a 64 (hex) of that checkpoint's weights: a policy refuses any other encoder.
    pub stage1_weights_fnv64: String,
    /// The camera pair's video latent `[channels, rows, cols]` in the training data: a policy
    /// refuses cameras of another size (the token grid would differ). `None` in checkpoints
    /// written before it was recorded (not checked).
    #[serde(default)]
    pub video_latent: Option<[usize; 3]>,
    /// How the action stream encodes joint targets; `absolute` in checkpoints written before it
    /// was recorded.
    #[serde(default)]
    pub actions: crate::ActionEncoding,
    /// What the proprio token reads; the joints only in checkpoints written before it was
    /// recorded.
    #[serde(default)]
    pub proprio: crate::ProprioEncoding,
    /// The robot description of the training episodes (their metadata's `robot`), e.g. the
    /// simulator's camera setup; `None` in checkpoints written before it was recorded.
    #[serde(default)]
    pub recorded_on: Option<String>,
    /// The action expert's `[hidden, ffn]` widths where the run replaced the preset's; `None`:
    /// the preset's.
    #[serde(default)]
    pub action_width: Option<[usize; 2]>,
    /// The per-channel normalization of the video latents the generator was trained on; the
    /// identity in checkpoints written before it was recorded (and in runs without it).
    #[serde(default)]
    pub video_norm: crate::VideoNorm,
    /// The chunk the generator was trained on (video frames and stride, tactile and action
    /// horizons, history window); the paper's in checkpoints written before it was recorded.
    #[serde(default = "crate::ChunkGeometry::paper")]
    pub geometry: crate::ChunkGeometry,
    /// The average pool of the camera pair's appearance encoder
    /// ([`saf::appearance::PooledUnshuffle`]: 4, the default's 48 channels; 2: 192; 1: 768, lossless);
    /// 4 in checkpoints written before it was recorded. The tactile appearance branch keeps
    /// Stage 1's encoder whatever this is.
    #[serde(default = "default_video_pool")]
    pub video_pool: usize,
    /// The camera pair's video encoder ([`saf::appearance::VideoEncoder`]): `pixel_unshuffle`
    /// (frame by frame, with [`PolicySpec::video_pool`]) or `wan_vae` (the Wan2.2 VAE, causal
    /// over each chunk's 33 frames; its weights are [`VIDEO_ENCODER_FILE`]);
    /// `pixel_unshuffle` in checkpoints written before it was recorded.
    #[serde(default = "default_video_encoder")]
    pub video_encoder: String,
}

fn default_video_pool() -> usize {
    4
}

fn default_video_encoder() -> String {
    "pixel_unshuffle".into()
}

impl PolicySpec {
    /// Checks the recorded chunk geometry and the proprio encoding against its history window.
    pub fn validate(&self) -> Result<(), SpecError> {
        self.geometry.validate()?;
        self.proprio.validate(self.geometry.history)?;
        Ok(())
    }

    /// The generator config: the preset with the recorded layer count and action widths,
    /// checked against the constraints of the generator's formulas.
    pub fn mot_config(&self) -> Result<mot_generator::config::MotConfig, SpecError> {
        let mut cfg = mot_generator::config::MotConfig::preset(&self.preset)
            .ok_or_else(|| SpecError::UnknownPreset(self.preset.clone()))?;
        cfg.layers = self.layers;
        if let Some([hidden, ffn]) = self.action_width {
            cfg.action.hidden = hidden;
            cfg.action.ffn = ffn;
        }
        cfg.proprio_dim = self.proprio.dim();
        cfg.video.io_dim = self.video_channels()?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Channels of the camera pair's video latent: the pool's for `pixel_unshuffle`, the VAE's
    /// 48 for `wan_vae`.
    pub fn video_channels(&self) -> Result<usize, SpecError> {
        use saf::appearance::AppearanceEncoder;
        match self.video_encoder.as_str() {
            "pixel_unshuffle" => saf::appearance::PooledUnshuffle::new(self.video_pool)
                .map(|p| p.channels())
                .ok_or(SpecError::VideoPool(self.video_pool)),
            "wan_vae" => Ok(saf::wan_vae::LATENT_MEAN.len()),
            other => Err(SpecError::VideoEncoder {
                name: other.into(),
                source: saf::wan_vae::WanVaeError::Config(format!(
                    "expected one of {}",
                    saf::appearance::VideoEncoder::NAMES.join(", ")
                )),
            }),
        }
    }

    /// The camera pair's video encoder ([`PolicySpec::video_encoder`], [`PolicySpec::video_pool`]);
    /// `weights` are the bytes of [`VIDEO_ENCODER_FILE`] where the checkpoint carries it, named
    /// `source` in errors.
    pub fn build_video_encoder(
        &self,
        weights: Option<&[u8]>,
        source: &str,
        device: &burn::tensor::Device,
    ) -> Result<saf::appearance::VideoEncoder, SpecError> {
        self.video_channels()?;
        saf::appearance::VideoEncoder::build(&self.video_encoder, self.video_pool, weights, source, device)
            .map_err(|source| SpecError::VideoEncoder { name: self.video_encoder.clone(), source })
    }

    /// The spec inside a checkpoint's `extra` object, or why it is not there.
    pub fn from_extra(extra: &serde_json::Value) -> Result<Self, SpecError> {
        let value = extra.get(EXTRA_KEY).ok_or(SpecError::Missing)?;
        serde_json::from_value(value.clone()).map_err(SpecError::Json)
    }
}

/// Why a checkpoint's spec does not describe a network that can be rebuilt.
#[derive(Debug, thiserror::Error)]
pub enum SpecError {
    /// The checkpoint has no spec.
    #[error(
        "no `extra.{}` entry: not a Stage 2 policy checkpoint (or written before policies carried one; retrain Stage 2)",
        EXTRA_KEY
    )]
    Missing,
    /// The spec is not the JSON this version reads.
    #[error("extra.{key}: {error}", key = EXTRA_KEY, error = .0)]
    Json(#[source] serde_json::Error),
    /// The spec names a generator preset this build does not know.
    #[error("unknown generator preset {0:?}")]
    UnknownPreset(String),
    /// The recorded widths break a constraint of the generator's formulas.
    #[error("generator: {0}")]
    Generator(#[from] mot_generator::config::ConfigError),
    /// The recorded chunk geometry is not one the data and the sampler can form.
    #[error("geometry: {0}")]
    Geometry(#[from] crate::chunk::GeometryError),
    /// The recorded proprio encoding does not fit the history window.
    #[error("proprio: {0}")]
    Proprio(#[from] crate::proprio::ProprioError),
    /// The recorded video pool is not one the appearance encoder has.
    #[error("video_pool {0}: expected 1, 2 or 4")]
    VideoPool(usize),
    /// The recorded video encoder cannot be built (an unknown name, or the VAE's weights missing
    /// or unreadable).
    #[error("video_encoder {name:?}: {source}")]
    VideoEncoder {
        /// The recorded name.
        name: String,
        /// Why.
        #[source]
        source: saf::wan_vae::WanVaeError,
    },
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_spec_round_trips_through_extra_and_names_what_is_missing() {
        let spec = PolicySpec {
            variant: "tacwam".into(),
            preset: "tiny".into(),
            layers: 4,
            text_len: 16,
            contact_threshold_n: 0.3,
            appearance: "pixel_unshuffle".into(),
            saf: SafWidths::of(&saf::network::SafConfig::paper()),
            stage1_checkpoint: "runs/stage1/checkpoints/000136".into(),
            stage1_weights_fnv64: "00ff".into(),
            video_latent: Some([48, 4, 8]),
            actions: crate::ActionEncoding::Relative { scale: vec![0.1; 7] },
            proprio: crate::ProprioEncoding { lags: vec![3], scale: vec![0.01; 7] },
            recorded_on: Some("sim-piper; cameras 64 px; overhead workspace".into()),
            action_width: Some([128, 256]),
            video_norm: crate::VideoNorm { mean: vec![0.4; 48], std: vec![0.2; 48] },
            geometry: crate::ChunkGeometry { action_horizon: 16, ..crate::ChunkGeometry::paper() },
            video_pool: 2,
            video_encoder: "pixel_unshuffle".into(),
        };
        let extra = serde_json::json!({ "variant": "tacwam", EXTRA_KEY: spec });
        assert_eq!(PolicySpec::from_extra(&extra).unwrap(), spec);
        // Checkpoints written before the latent size was recorded still load (unchecked).
        let mut old = serde_json::to_value(&spec).unwrap();
        old.as_object_mut().unwrap().remove("video_latent");
        old.as_object_mut().unwrap().remove("actions");
        old.as_object_mut().unwrap().remove("proprio");
        old.as_object_mut().unwrap().remove("action_width");
        old.as_object_mut().unwrap().remove("video_norm");
        old.as_object_mut().unwrap().remove("geometry");
        old.as_object_mut().unwrap().remove("video_pool");
        old.as_object_mut().unwrap().remove("video_encoder");
        let old = PolicySpec::from_extra(&serde_json::json!({ EXTRA_KEY: old })).unwrap();
        assert_eq!(old.video_latent, None);
        assert!(old.video_norm.is_identity(), "no recorded normalization: the latents as encoded");
        assert_eq!(old.geometry, crate::ChunkGeometry::paper(), "no recorded chunk: the paper's");
        assert_eq!(old.actions, crate::ActionEncoding::Absolute);
        assert_eq!(old.proprio, crate::ProprioEncoding::position());
        assert_eq!(old.mot_config().unwrap().action.hidden, 64, "no recorded widths: the preset's");
        assert_eq!(old.mot_config().unwrap().video.io_dim, 48, "no recorded pool: the default's 48 channels");
        assert_eq!(old.video_encoder, "pixel_unshuffle", "no recorded encoder: frame by frame");
        assert_eq!(spec.mot_config().unwrap().video.io_dim, 192, "a 2 x 2 pool: 192 channels");
        let vae = PolicySpec { video_encoder: "wan_vae".into(), ..spec.clone() };
        assert_eq!(vae.mot_config().unwrap().video.io_dim, 48, "the VAE's 48 channels, whatever the pool");
        let device = burn::tensor::Device::flex();
        let e = vae.build_video_encoder(None, "files/video_encoder.safetensors", &device).unwrap_err().to_string();
        assert!(e.contains("video_encoder.safetensors") && e.contains("wan_vae"), "{e}");
        let odd = PolicySpec { video_encoder: "vqgan".into(), ..spec.clone() };
        assert!(odd.mot_config().unwrap_err().to_string().contains("vqgan"));
        assert_eq!(spec.mot_config().unwrap().proprio_dim, 14);
        let action = spec.mot_config().unwrap().action;
        assert_eq!(
            (action.hidden, action.ffn, action.io_dim),
            (128, 256, 7),
            "the recorded widths replace the preset's"
        );
        assert_eq!(spec.saf.config().latent_dim, 128);
        let missing = PolicySpec::from_extra(&serde_json::json!({})).unwrap_err();
        assert!(matches!(missing, SpecError::Missing) && missing.to_string().contains("extra.policy"), "{missing}");
        let bad = serde_json::json!({ EXTRA_KEY: { "variant": "tacwam" } });
        let err = PolicySpec::from_extra(&bad).unwrap_err();
        assert!(matches!(err, SpecError::Json(_)) && err.to_string().contains("preset"), "{err}");
        // The serde error is the cause, not a copy of its text.
        assert!(std::error::Error::source(&err).is_some());
        let unknown = PolicySpec { preset: "huge".into(), ..spec.clone() };
        assert!(matches!(unknown.mot_config(), Err(SpecError::UnknownPreset(p)) if p == "huge"));
        let empty = PolicySpec { layers: 0, ..spec };
        assert!(
            matches!(
                empty.mot_config(),
                Err(SpecError::Generator(mot_generator::config::ConfigError::Empty { layers: 0, .. }))
            ),
            "a recorded layer count of 0 is refused, not built"
        );
    }
}
