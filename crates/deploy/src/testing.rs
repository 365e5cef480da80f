//! Random-weight policy checkpoints for tests, examples and benchmarks: a Stage 1 checkpoint
//! and a Stage 2 checkpoint that names it and carries its weights, in the exact format training
//! writes, so loading is tested without any pretrained weights.

use std::path::{Path, PathBuf};

use burn::tensor::Device;
use checkpoint::CheckpointInfo;
use mot_generator::config::MotConfig;
use policy::{PolicySpec, SafWidths, Stage2Model, Stage2Variant};
use tactile_io::stats::DatasetStats;

use crate::DeployError;

/// Writes `<dir>/stage1` and `<dir>/stage2` (random weights, `preset` generator widths; the
/// `paper` SAF widths) and returns the Stage 2 folder.
pub fn write_untrained_policy(
    dir: &Path,
    variant: Stage2Variant,
    mot: MotConfig,
    preset: &str,
    stats: &DatasetStats,
    device: &Device,
) -> Result<PathBuf, DeployError> {
    let saf_cfg = saf::network::SafConfig::paper();
    let s1_dir = dir.join("stage1");
    let saf = saf_cfg.init_autoencoder(device);
    checkpoint::save(&s1_dir, &CheckpointInfo::new("stage1", 0, 0), &saf, "", stats, None)?;
    let s1 = checkpoint::Checkpoint::open(&s1_dir)?;
    let spec = PolicySpec {
        variant: variant.name().into(),
        preset: preset.into(),
        layers: mot.layers,
        text_len: 16,
        contact_threshold_n: 0.3,
        appearance: "pixel_unshuffle".into(),
        saf: SafWidths::of(&saf_cfg),
        stage1_checkpoint: s1_dir.display().to_string(),
        stage1_weights_fnv64: s1.info.weights_fnv64,
        // The tiny simulator's camera pair (two 64 px views): 48 x 4 x 8.
        video_latent: Some([48, 4, 8]),
        actions: policy::ActionEncoding::Absolute,
        proprio: policy::ProprioEncoding::position(),
        recorded_on: None,
        action_width: None,
        video_norm: policy::VideoNorm::identity(),
        geometry: policy::ChunkGeometry::paper(),
        video_pool: 4,
        video_encoder: "pixel_unshuffle".into(),
    };
    let model = Stage2Model::new(mot, variant, spec.text_len, device);
    let mut info = CheckpointInfo::new("stage2", 0, 0);
    info.extra = serde_json::json!({ policy::spec::EXTRA_KEY: spec });
    let s2_dir = dir.join("stage2");
    // As training writes it: the frozen Stage 1 weights travel inside the policy.
    let s1_weights_path = s1_dir.join(checkpoint::WEIGHTS_FILE);
    let s1_weights = std::fs::read(&s1_weights_path)
        .map_err(|source| DeployError::Read { path: s1_weights_path.clone(), source })?;
    let files: [(&str, &[u8]); 1] = [(policy::spec::STAGE1_WEIGHTS_FILE, &s1_weights)];
    checkpoint::save_with_files(&s2_dir, &info, &model, "", stats, None, &files)?;
    Ok(s2_dir)
}
