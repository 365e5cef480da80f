//! What RDP's training and deployment must agree on: the [`RdpSpec`] an RDP checkpoint carries
//! (both levels' sizes, the tactile PCA and range normalizers, the latent normalizer, the action
//! encoding, the window alignment and rates) and the one definition of its inputs.
//!
//! Inputs, per frame:
//! - cameras: the camera pair's pooled pixel unshuffle (the latents Stage 2's cache holds, 4 x 4
//!   average pool then space-to-depth, `[48, H/16, 2W/16]`) put back to space
//!   ([`camera_images`]): each view the 4 x 4-pooled RGB image `[3, H/4, W/4]`, scaled to
//!   `[-1, 1]` (RDP's range normalizer on images). Both methods so see the same pixels.
//! - tactile ([`RdpSpec::tactile`]): per pad the tangential mesh flow `(u_x, u_y)` (normalized
//!   with the dataset statistics) through its PCA, then RDP's range normalizer (or the two
//!   wrenches, [`TactileInput::Wrench`]);
//! - low-dimensional keys ([`RdpSpec::low_dim`]): the normalized joints, the tactile signal, and
//!   the task one-hot of the episode's prompt ([`RdpSpec::task`]; the paper gives every baseline
//!   task conditioning, where RDP's own code trains one policy per task).
//!
//! The window (RDP's `real_image_tactile_dataset`): a 32-frame window starting `lead` = 3 frames
//! before "now"; the slow policy sees the frames `now - 2` and `now`; the tokenizer's chunk and
//! tactile signal span the whole window; the actions are encoded relative to the joints at "now"
//! (RDP's relative actions: the chunk in the current pose's frame).

use rdp::{LdpConfig, PcaEmbedding, RangeNormalizer, TactileInput, TokenizerConfig};
use serde::{Deserialize, Serialize};

use crate::ActionEncoding;
use crate::features::CELLS;

/// The key of the spec in an RDP checkpoint's `info.json` extra.
pub const EXTRA_KEY: &str = "rdp";

/// The tokenizer's weights inside an RDP policy checkpoint (`files/`).
pub const TOKENIZER_FILE: &str = "rdp_tokenizer.safetensors";

/// Everything an RDP policy needs besides its weights.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RdpSpec {
    /// The fast policy's sizes.
    pub tokenizer: TokenizerConfig,
    /// The slow policy's sizes.
    pub ldp: LdpConfig,
    /// Which tactile signal.
    pub tactile_input: TactileInput,
    /// One PCA per pad (empty for the wrench).
    pub pca: Vec<PcaEmbedding>,
    /// The tactile signal's range normalizer.
    pub tactile_range: RangeNormalizer,
    /// The latent's range normalizer, per channel (`embed_channels`).
    pub latent_range: RangeNormalizer,
    /// The action encoding (relative to the joints at "now").
    pub actions: ActionEncoding,
    /// The cache's camera-pair latent per frame, `[C, h, 2w]`.
    pub video_dims: [usize; 3],
    /// The pixel unshuffle's average pool (4).
    pub video_pool: usize,
    /// Frames of the window before "now" (3).
    pub lead: usize,
    /// Frames back of each observation step, oldest first (`[2, 0]`).
    pub obs_lags: Vec<usize>,
    /// RDP's latency matching: rows dropped from the front of each chunk (RDP: 4 on its robot;
    /// 0 where commands act on the tick they are sent, as in the simulator).
    pub latency_steps: usize,
    /// Control ticks between slow-policy chunks (RDP: 16).
    pub action_steps: usize,
    /// The training episodes' prompts, sorted: the latent policy's task conditioning, a one-hot
    /// of the episode's prompt at the end of every observation step's low-dimensional vector
    /// (the paper gives every baseline task conditioning). Empty: none (a single-task policy,
    /// or a checkpoint from before it).
    #[serde(default)]
    pub prompts: Vec<String>,
}

/// Why RDP inputs cannot be built.
#[derive(Debug, thiserror::Error)]
pub enum RdpFeatureError {
    /// A value array of the wrong size.
    #[error("rdp input {what}: {got} values, expected {want}")]
    Size {
        /// Which input.
        what: &'static str,
        /// Values given.
        got: usize,
        /// Values expected.
        want: usize,
    },
    /// The model's own error.
    #[error("rdp input: {0}")]
    Model(#[from] rdp::RdpError),
    /// A prompt the policy was not trained on.
    #[error("rdp task prompt {prompt:?}: not one the policy was trained on ({known:?})")]
    Prompt {
        /// The prompt given.
        prompt: String,
        /// The training prompts.
        known: Vec<String>,
    },
}

/// Per pad, the tangential flow components of a normalized `[2, 3, 35, 20]` flow field:
/// `[2][2 * 700]` (u_x then u_y).
pub fn tangential_flow(flow: &[f32]) -> Result<[Vec<f32>; 2], RdpFeatureError> {
    let field = 3 * CELLS;
    if flow.len() != 2 * field {
        return Err(RdpFeatureError::Size { what: "flow field", got: flow.len(), want: 2 * field });
    }
    Ok(std::array::from_fn(|pad| flow[pad * field..pad * field + 2 * CELLS].to_vec()))
}

/// The two views of a camera-pair latent `[C, h, 2w]` (`C = 3 * s * s`, `s = 16 / pool`) back
/// in space: `[2][3 * (h * s) * (w * s)]`, each the pooled RGB image scaled from `[0, 1]` to
/// `[-1, 1]`.
pub fn camera_images(latent: &[f32], dims: [usize; 3], pool: usize) -> Result<[Vec<f32>; 2], RdpFeatureError> {
    let [c, h, w2] = dims;
    let s = 16 / pool.max(1);
    let want = c * h * w2;
    if latent.len() != want || c != 3 * s * s || w2 % 2 != 0 {
        return Err(RdpFeatureError::Size { what: "camera-pair latent", got: latent.len(), want });
    }
    let w = w2 / 2;
    let (hh, ww) = (h * s, w * s);
    Ok(std::array::from_fn(|view| {
        let mut img = vec![0f32; 3 * hh * ww];
        for ch in 0..3 {
            for dy in 0..s {
                for dx in 0..s {
                    let plane = ((ch * s + dy) * s + dx) * h * w2;
                    for y in 0..h {
                        for x in 0..w {
                            let v = latent[plane + y * w2 + view * w + x];
                            img[(ch * hh + y * s + dy) * ww + x * s + dx] = 2.0 * v - 1.0;
                        }
                    }
                }
            }
        }
        img
    }))
}

impl RdpSpec {
    /// The tactile signal of one frame (normalized flow `[2, 3, 35, 20]` and wrench `[12]`),
    /// range-normalized: `tokenizer.tactile_dim` values.
    pub fn tactile(&self, flow: &[f32], wrench: &[f32]) -> Result<Vec<f32>, RdpFeatureError> {
        let mut x = raw_tactile(self.tactile_input, &self.pca, flow, wrench)?;
        if x.len() != self.tokenizer.tactile_dim {
            return Err(RdpFeatureError::Size {
                what: "tactile signal",
                got: x.len(),
                want: self.tokenizer.tactile_dim,
            });
        }
        self.tactile_range.apply(&mut x);
        Ok(x)
    }

    /// One observation step's low-dimensional keys: the normalized joints, the tactile signal
    /// ([`RdpSpec::tactile`]), the task one-hot ([`RdpSpec::task`]).
    pub fn low_dim(joints: &[f32], tactile: &[f32], task: &[f32]) -> Vec<f32> {
        joints.iter().chain(tactile).chain(task).copied().collect()
    }

    /// The low-dimensional vector's width: the joints, the tactile signal, the task one-hot.
    pub fn low_dim_width(&self) -> usize {
        7 + self.tokenizer.tactile_dim + self.prompts.len()
    }

    /// The task one-hot of `prompt` over [`RdpSpec::prompts`] (empty without task conditioning).
    pub fn task(&self, prompt: &str) -> Result<Vec<f32>, RdpFeatureError> {
        if self.prompts.is_empty() {
            return Ok(Vec::new());
        }
        let i = self
            .prompts
            .iter()
            .position(|p| p == prompt)
            .ok_or_else(|| RdpFeatureError::Prompt { prompt: prompt.to_string(), known: self.prompts.clone() })?;
        Ok((0..self.prompts.len()).map(|k| if k == i { 1.0 } else { 0.0 }).collect())
    }

    /// The chunk rows the fast level decodes, one per control tick from "now": row
    /// `lead + latency_steps + i` at tick `i`, decoded over its first `row + 1` tactile frames.
    pub fn row(&self, tick: usize) -> Option<usize> {
        let r = self.lead + self.latency_steps + tick;
        (r < self.tokenizer.horizon).then_some(r)
    }
}

/// The tactile signal before range normalization: the PCA embeddings of both pads'
/// tangential flow, or the two wrenches.
pub fn raw_tactile(
    input: TactileInput,
    pca: &[PcaEmbedding],
    flow: &[f32],
    wrench: &[f32],
) -> Result<Vec<f32>, RdpFeatureError> {
    match input {
        TactileInput::Wrench => {
            if wrench.len() != 12 {
                return Err(RdpFeatureError::Size { what: "wrench", got: wrench.len(), want: 12 });
            }
            Ok(wrench.to_vec())
        }
        TactileInput::FlowPca => {
            if pca.len() != 2 {
                return Err(RdpFeatureError::Size { what: "pad PCAs", got: pca.len(), want: 2 });
            }
            let pads = tangential_flow(flow)?;
            let mut out = Vec::new();
            for (p, x) in pca.iter().zip(&pads) {
                out.extend(p.embed(x)?);
            }
            Ok(out)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(prompts: &[&str]) -> RdpSpec {
        let sizes = rdp::RdpConfig::cpu(7, 12, 2, 19 + prompts.len());
        RdpSpec {
            tokenizer: sizes.tokenizer,
            ldp: sizes.ldp,
            tactile_input: TactileInput::Wrench,
            pca: Vec::new(),
            tactile_range: RangeNormalizer { min: vec![0.0; 12], max: vec![1.0; 12] },
            latent_range: RangeNormalizer { min: Vec::new(), max: Vec::new() },
            actions: ActionEncoding::Absolute,
            video_dims: [48, 4, 8],
            video_pool: 4,
            lead: 3,
            obs_lags: vec![2, 0],
            latency_steps: 0,
            action_steps: 16,
            prompts: prompts.iter().map(|p| p.to_string()).collect(),
        }
    }

    #[test]
    fn the_task_one_hot_follows_the_training_prompts_and_refuses_others() {
        let s = spec(&["grasp the chip", "wipe the board"]);
        assert_eq!(s.task("wipe the board").unwrap(), [0.0, 1.0]);
        assert_eq!(s.task("grasp the chip").unwrap(), [1.0, 0.0]);
        assert_eq!(s.low_dim_width(), 7 + 12 + 2);
        let low = RdpSpec::low_dim(&[0.5; 7], &[0.25; 12], &s.task("wipe the board").unwrap());
        assert_eq!(low.len(), s.low_dim_width());
        assert_eq!((low[6], low[7], low[19], low[20]), (0.5, 0.25, 0.0, 1.0));
        let e = s.task("twirl the pens").unwrap_err().to_string();
        assert!(e.contains("twirl the pens") && e.contains("wipe the board"), "{e}");
        // Without task conditioning every prompt is accepted and adds nothing.
        let none = spec(&[]);
        assert!(none.task("anything").unwrap().is_empty());
        assert_eq!(none.low_dim_width(), 19);
        // A spec written before task conditioning reads as one without it.
        let mut v = serde_json::to_value(&none).unwrap();
        v.as_object_mut().unwrap().remove("prompts");
        assert_eq!(serde_json::from_value::<RdpSpec>(v).unwrap(), none);
    }

    #[test]
    fn camera_images_invert_the_pooled_pixel_unshuffle() {
        use burn::tensor::{Device, Distribution, Tensor};
        use saf::appearance::{AppearanceEncoder, PooledUnshuffle};
        let device = Device::flex();
        // Two 32 x 48 views side by side, in [0, 1].
        let pair = Tensor::<4>::random([1, 3, 32, 96], Distribution::Uniform(0.0, 1.0), &device);
        let latent = PooledUnshuffle::new(4).unwrap().encode(pair.clone());
        let dims: [usize; 4] = latent.dims();
        let values = latent.into_data().try_into_vec::<f32>().unwrap();
        let [left, right] = camera_images(&values, [dims[1], dims[2], dims[3]], 4).unwrap();
        assert_eq!(left.len(), 3 * 8 * 12);
        // The 4 x 4 average pool of each view, scaled to [-1, 1].
        let options = burn::tensor::ops::AvgPoolOptions {
            kernel_size: [4, 4],
            stride: [4, 4],
            padding: [(0, 0), (0, 0)],
            count_include_pad: true,
            ceil_mode: false,
        };
        let pooled = burn::tensor::module::avg_pool2d(pair, options);
        let p = pooled.into_data().try_into_vec::<f32>().unwrap(); // [3, 8, 24]
        for ch in 0..3 {
            for y in 0..8 {
                for x in 0..12 {
                    let l = left[(ch * 8 + y) * 12 + x];
                    let r = right[(ch * 8 + y) * 12 + x];
                    assert!((l - (2.0 * p[(ch * 8 + y) * 24 + x] - 1.0)).abs() < 1e-5);
                    assert!((r - (2.0 * p[(ch * 8 + y) * 24 + 12 + x] - 1.0)).abs() < 1e-5);
                }
            }
        }
        assert!(camera_images(&values[1..], [dims[1], dims[2], dims[3]], 4).is_err());
    }

    #[test]
    fn the_tangential_flow_is_each_pads_first_two_channels() {
        let flow: Vec<f32> = (0..2 * 3 * CELLS).map(|i| i as f32).collect();
        let [a, b] = tangential_flow(&flow).unwrap();
        assert_eq!(a.len(), 2 * CELLS);
        assert_eq!(a[0], 0.0);
        assert_eq!(a[2 * CELLS - 1], (2 * CELLS - 1) as f32);
        assert_eq!(b[0], (3 * CELLS) as f32);
        assert!(tangential_flow(&flow[1..]).is_err());
    }
}
