//! The tri-modal Mixture-of-Transformers: per-expert blocks joined by one masked attention over
//! `[V0 | V1:F | T0 | T1:H | A]`, with the anchor cache of the action-only fast path.
//!
//! Attention is computed per query segment over only the key segments it may read (blocked
//! segment pairs are skipped, not masked), with a mask only where a segment pair is partially
//! visible (per-frame causal video). Anchors (`V0`, `T0`) therefore see exactly the same keys in
//! the joint pass as in the anchor prefill, which makes the fast path equal the joint sampler.

use std::ops::Range;

use agt_mask::{Geometry, Reach, Segment, Stream, TokenLayout, Variant, VideoMode, Visibility, attention_mask};
use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::module::attention;
use burn::tensor::ops::AttentionModuleOptions;
use burn::tensor::{Bool, DType, Device, Tensor};

use crate::block::{CrossKv, Mods, Qkv, merge_heads};
use crate::config::MotConfig;
use crate::expert::{Expert, SeqExpert, VideoExpert};
use crate::nn::{Mlp2, RopeTables, cast_to, dense, sinusoid};

/// Why a forward pass cannot run.
#[derive(Debug, thiserror::Error)]
pub enum MotError {
    /// Inputs do not fit the model or each other.
    #[error("{0}")]
    Input(String),
    /// The inputs' geometry gives no token layout.
    #[error("token layout: {0}")]
    Layout(#[from] agt_mask::LayoutError),
    /// The prompts could not be encoded.
    #[error(transparent)]
    Text(#[from] crate::text::TextError),
    /// The variant cannot run this way (e.g. the fast path when actions read future tokens).
    #[error("variant {variant}: {detail}")]
    Variant {
        /// The variant.
        variant: Variant,
        /// Why.
        detail: String,
    },
}

/// Which streams and mask a pass uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Mixing {
    /// The attention variant (paper, "Anchor-Guided Tri-Modal (AGT) Attention").
    pub variant: Variant,
    /// How video tokens read each other.
    pub video_mode: VideoMode,
}

impl Mixing {
    /// `variant` under FastWAM's default video mode (first-frame causal).
    pub fn new(variant: Variant) -> Self {
        Self { variant, video_mode: VideoMode::default() }
    }
}

/// One joint forward pass's inputs.
#[derive(Clone, Debug)]
pub struct JointInput {
    /// Noisy video latents `[B, C, F, H, W]` with frame 0 the clean anchor.
    pub video: Tensor<5>,
    /// Per-sample timestep (0..1000) of frames `1:` (frame 0 is always at 0).
    pub video_t: Vec<f32>,
    /// Tactile latents `[B, 1 + H, 128]`, index 0 the clean anchor `T0`; `None` without touch.
    pub tactile: Option<Tensor<3>>,
    /// Per-sample timestep of `T1:H`.
    pub tactile_t: Vec<f32>,
    /// Noisy actions `[B, H, 7]`.
    pub action: Tensor<3>,
    /// Per-sample action timestep.
    pub action_t: Vec<f32>,
    /// Text embeddings `[B, L, text_dim]` (the proprio token is appended inside).
    pub context: Tensor<3>,
    /// Proprioception `[B, 7]`.
    pub proprio: Tensor<2>,
    /// History context `c_tac` `[B, 256]`; `None` means `c_tac = 0` (the w/o History ablation).
    pub history: Option<Tensor<2>>,
}

impl JointInput {
    /// Standard-normal inputs of the shapes `cfg` takes, for benchmarks and device checks:
    /// `batch` samples of `frames` video latents of `latent_hw` (48 channels), 33 tactile tokens
    /// (with touch), 32 actions, 16 context tokens and the history context; timesteps 700
    /// (video), 400 (touch) and 300 (actions).
    pub fn random(cfg: &MotConfig, batch: usize, frames: usize, latent_hw: [usize; 2], device: &Device) -> Self {
        use burn::tensor::Distribution::Normal;
        let n3 = |s: [usize; 3]| Tensor::<3>::random(s, Normal(0.0, 1.0), device);
        let n2 = |s: [usize; 2]| Tensor::<2>::random(s, Normal(0.0, 1.0), device);
        let [h, w] = latent_hw;
        Self {
            video: Tensor::random([batch, 48, frames, h, w], Normal(0.0, 1.0), device),
            video_t: vec![700.0; batch],
            tactile: cfg.tactile.map(|t| n3([batch, 33, t.io_dim])),
            tactile_t: vec![400.0; batch],
            action: n3([batch, 32, cfg.action.io_dim]),
            action_t: vec![300.0; batch],
            context: n3([batch, 16, cfg.text_dim]),
            proprio: n2([batch, cfg.proprio_dim]),
            history: cfg.tactile.map(|_| n2([batch, cfg.history_dim])),
        }
    }
}

/// Velocities predicted by a joint pass (anchor positions included, as FastWAM returns them).
#[derive(Clone, Debug)]
pub struct JointOutput {
    /// `[B, C, F, H, W]`.
    pub video: Tensor<5>,
    /// `[B, 1 + H, 128]`.
    pub tactile: Option<Tensor<3>>,
    /// `[B, H, 7]`.
    pub action: Tensor<3>,
}

/// The generator.
#[derive(Module, Debug)]
pub struct MotModel {
    /// Video expert (`mixtures.video`).
    pub video: VideoExpert,
    /// Tactile expert (`mixtures.tactile`).
    pub tactile: Option<SeqExpert>,
    /// Action expert (`mixtures.action`).
    pub action: SeqExpert,
    /// `Linear(7 -> text_dim)` making the proprioception context token.
    pub proprio_encoder: Linear,
    /// `c_tac -> D -> 6D` added to the future tactile tokens' modulation (paper, "Adaptive Normalization for History Modulation").
    pub history_modulation: Option<Mlp2>,
    #[module(skip)]
    config: MotConfig,
}

/// A stream during a pass.
struct Slot {
    stream: Stream,
    x: Tensor<3>,
    /// `[B, S, 6, D]`, `[B, 1, 6, D]`, or with `spread` the two per-sample values (anchor, rest).
    t_mod: Tensor<4>,
    /// `(anchor tokens, all tokens)` when `t_mod` holds two values per sample: the modulation
    /// chunks are spread over the tokens after the table is added (cheaper than per-token
    /// `[B, S, 6, D]` tensors, whose narrowing costs a full-size zero-padded gradient each).
    spread: Option<(usize, usize)>,
    t_emb: Option<Tensor<3>>,
    rope: RopeTables,
    cross: Vec<CrossKv>,
}

/// One query segment's attention: which rows of its stream, which global key ranges, and a
/// mask when the pair is only partly visible.
#[derive(Clone, Debug)]
struct SegmentPlan {
    stream: Stream,
    rows: Range<usize>,
    keys: Vec<Range<usize>>,
    mask: Option<Tensor<4, Bool>>,
}

fn plan(vis: &Visibility, layout: &TokenLayout, device: &Device) -> Vec<SegmentPlan> {
    let mut out = Vec::new();
    for q in layout.spans() {
        let stream = q.segment.stream();
        let start = layout.stream_range(stream).map_or(0, |r| r.start);
        let keys = vis.segment_keys(q.segment);
        let cols: usize = keys.iter().map(|r| r.len()).sum();
        let sub = vis.submatrix(q.range.clone(), &keys);
        let mask = (!sub.iter().all(|&m| m)).then(|| attention_mask(&sub, q.range.len(), cols, device));
        out.push(SegmentPlan { stream, rows: q.range.start - start..q.range.end - start, keys, mask });
    }
    out
}

/// `[B, 2, ...]` per-sample (anchor, rest) values -> `[B, n, ...]`: the first `anchor` tokens
/// take index 0, the others index 1.
fn spread<const D: usize>(two: Tensor<D>, anchor: usize, n: usize) -> Tensor<D> {
    let mut dims = two.dims();
    let first = two.clone().narrow(1, 0, 1);
    if n <= anchor {
        dims[1] = n;
        return first.expand(dims);
    }
    dims[1] = anchor;
    let a = first.expand(dims);
    dims[1] = n - anchor;
    let r = two.narrow(1, 1, 1).expand(dims);
    Tensor::cat(vec![a, r], 1)
}

fn gather(x: &Tensor<4>, ranges: &[Range<usize>]) -> Tensor<4> {
    if ranges.len() == 1 {
        return x.clone().narrow(2, ranges[0].start, ranges[0].len());
    }
    Tensor::cat(ranges.iter().map(|r| x.clone().narrow(2, r.start, r.len())).collect(), 2)
}

/// Per-layer anchor keys/values from the prefill, in layout order (`V0` then `T0`),
/// `[B, H, S_anchor, hd]`.
#[derive(Clone, Debug)]
pub struct AnchorCache {
    /// Keys per layer.
    pub k: Vec<Tensor<4>>,
    /// Values per layer.
    pub v: Vec<Tensor<4>>,
    /// The action expert's cross-attention keys/values per layer.
    pub action_cross: Vec<CrossKv>,
}

impl MotModel {
    /// Random weights with `cfg`'s widths (tests, fresh training).
    pub fn new(cfg: MotConfig, device: &Device) -> Self {
        Self {
            video: VideoExpert::new(&cfg, device),
            tactile: cfg.tactile.map(|t| SeqExpert::new(t, &cfg, device)),
            action: SeqExpert::new(cfg.action, &cfg, device),
            proprio_encoder: LinearConfig::new(cfg.proprio_dim, cfg.text_dim).init(device),
            history_modulation: cfg.tactile.map(|t| Mlp2::new(cfg.history_dim, t.hidden, 6 * t.hidden, device)),
            config: cfg,
        }
    }

    /// The architecture.
    pub fn config(&self) -> &MotConfig {
        &self.config
    }

    fn device(&self) -> Device {
        self.proprio_encoder.weight.val().device()
    }

    /// The compute precision: the parameters' float dtype (f32, or bf16 for a cast replica).
    /// Inputs are cast to it and tables built in it, so outputs come back in it.
    pub fn dtype(&self) -> DType {
        self.proprio_encoder.weight.val().dtype()
    }

    fn own<const D: usize>(&self, x: Tensor<D>) -> Tensor<D> {
        cast_to(x, self.dtype())
    }

    /// Text context plus the proprio token, `[B, L + 1, text_dim]`.
    pub fn context_with_proprio(&self, context: Tensor<3>, proprio: Tensor<2>) -> Tensor<3> {
        Tensor::cat(vec![self.own(context), dense(&self.proprio_encoder, self.own(proprio)).unsqueeze_dim::<3>(1)], 1)
    }

    fn cross_kvs<E: Expert>(&self, e: &E, ctx: Tensor<3>) -> Vec<CrossKv> {
        let (h, eps) = (self.config.heads, self.config.eps);
        let emb = e.text_embedding().forward_gelu(ctx);
        e.blocks().iter().map(|b| b.cross_kv(emb.clone(), h, eps)).collect()
    }

    fn time_features(&self, ts: &[f64], b: usize, s: usize) -> Tensor<3> {
        self.own(sinusoid(ts, self.config.freq_dim, &self.device()).reshape([b, s, self.config.freq_dim]))
    }

    fn video_slot(&self, video: Tensor<5>, video_t: &[f32], ctx: Tensor<3>) -> Slot {
        let [b, _, f, h, w] = video.dims();
        let [_, ph, pw] = self.config.patch;
        let (gh, gw) = (h / ph, w / pw);
        let tpf = gh * gw;
        let s = f * tpf;
        // Two timesteps per sample (anchor frame at 0, the rest at t): embed those two, then
        // spread them over the tokens (per-token values, as FastWAM's per-token timesteps).
        let ts: Vec<f64> = video_t.iter().flat_map(|&t| [0.0, f64::from(t)]).collect();
        let (e2, m2) = self.video.time(self.time_features(&ts, b, 2));
        let t_emb = spread(e2, tpf, s);
        let t_mod = m2;
        Slot {
            stream: Stream::Video,
            x: self.video.patch_embedding.forward(self.own(video)),
            t_mod,
            spread: Some((tpf, s)),
            t_emb: Some(t_emb),
            rope: RopeTables::video_3d([f, gh, gw], self.config.video_rope_split(), &self.device()).cast(self.dtype()),
            cross: self.cross_kvs(&self.video, ctx),
        }
    }

    fn tactile_slot(
        &self,
        tactile: Tensor<3>,
        tactile_t: &[f32],
        history: Option<Tensor<2>>,
        ctx: Tensor<3>,
    ) -> Option<Slot> {
        let (e, hm) = (self.tactile.as_ref()?, self.history_modulation.as_ref()?);
        let [b, n, _] = tactile.dims();
        let ts: Vec<f64> = tactile_t.iter().flat_map(|&t| [0.0, f64::from(t)]).collect();
        let (_, m2) = e.time(self.time_features(&ts, b, 2));
        let d = e.encoder.weight.dims()[1];
        // History modulation on the future tactile tokens only, never T0 (this project's reading:
        // the paper's action equation has no `c_tac`, and under AGT actions read T0, so modulating T0
        // would leak the history into the action stream),
        // added to the second of the two per-sample values.
        let t_mod = if n > 1 {
            let c = self.own(history.unwrap_or_else(|| Tensor::zeros([b, self.config.history_dim], &self.device())));
            let h = hm.forward_silu(c).reshape([b, 1, 6, d]);
            Tensor::cat(vec![m2.clone().narrow(1, 0, 1), m2.narrow(1, 1, 1) + h], 1)
        } else {
            m2
        };
        Some(Slot {
            stream: Stream::Tactile,
            x: dense(&e.encoder, self.own(tactile)),
            t_mod,
            spread: Some((1, n)),
            t_emb: None,
            rope: RopeTables::positions_1d(n, self.config.head_dim, &self.device()).cast(self.dtype()),
            cross: self.cross_kvs(e, ctx),
        })
    }

    /// Action-stream timestep modulation for per-sample timesteps: `[B, 1, 6, D]`.
    pub fn action_t_mod(&self, action_t: &[f32]) -> Tensor<4> {
        let ts: Vec<f64> = action_t.iter().map(|&t| f64::from(t)).collect();
        self.action.time(self.time_features(&ts, ts.len(), 1)).1
    }

    fn action_slot(&self, action: Tensor<3>, t_mod: Tensor<4>, cross: Vec<CrossKv>) -> Slot {
        let n = action.dims()[1];
        Slot {
            stream: Stream::Action,
            x: dense(&self.action.encoder, self.own(action)),
            t_mod,
            spread: None,
            t_emb: None,
            rope: RopeTables::positions_1d(n, self.config.head_dim, &self.device()).cast(self.dtype()),
            cross,
        }
    }

    fn expert_blocks(&self, stream: Stream) -> &[crate::block::Block] {
        match stream {
            Stream::Video => self.video.blocks(),
            Stream::Tactile => self.tactile.as_ref().map_or(&[], |t| t.blocks()),
            Stream::Action => self.action.blocks(),
        }
    }

    /// Runs every layer over `slots` (in layout order) under `plans`. With `capture`, each
    /// layer's concatenated keys and values are pushed there.
    fn run_layers(
        &self,
        slots: &mut [Slot],
        plans: &[SegmentPlan],
        mut capture: Option<&mut (Vec<Tensor<4>>, Vec<Tensor<4>>)>,
    ) {
        let (heads, eps) = (self.config.heads, self.config.eps);
        for l in 0..self.config.layers {
            let mut mods: Vec<Mods> = Vec::with_capacity(slots.len());
            let mut qkvs: Vec<Qkv> = Vec::with_capacity(slots.len());
            for s in slots.iter() {
                let block = &self.expert_blocks(s.stream)[l];
                let mut m = block.mods(s.t_mod.clone());
                if let Some((anchor, n)) = s.spread {
                    m = m.map(|c| spread(c, anchor, n));
                }
                qkvs.push(block.qkv(s.x.clone(), &m, &s.rope, heads, eps));
                mods.push(m);
            }
            let k_all = Tensor::cat(qkvs.iter().map(|q| q.k.clone()).collect(), 2);
            let v_all = Tensor::cat(qkvs.iter().map(|q| q.v.clone()).collect(), 2);
            if let Some(c) = capture.as_deref_mut() {
                c.0.push(k_all.clone());
                c.1.push(v_all.clone());
            }
            for (i, s) in slots.iter_mut().enumerate() {
                let parts: Vec<Tensor<4>> = plans
                    .iter()
                    .filter(|p| p.stream == s.stream)
                    .map(|p| {
                        let q = qkvs[i].q.clone().narrow(2, p.rows.start, p.rows.len());
                        attention(
                            q,
                            gather(&k_all, &p.keys),
                            gather(&v_all, &p.keys),
                            p.mask.clone(),
                            None,
                            AttentionModuleOptions::default(),
                        )
                    })
                    .collect();
                let out = Tensor::cat(parts, 2);
                let block = &self.expert_blocks(s.stream)[l];
                s.x = block.finish(s.x.clone(), merge_heads(out), &mods[i], &s.cross[l], heads, eps);
            }
        }
    }

    fn check(&self, input: &JointInput, mixing: Mixing) -> Result<Geometry, MotError> {
        let [b, c, f, h, w] = input.video.dims();
        let bad = |s: String| Err(MotError::Input(s));
        if c != self.config.video.io_dim {
            return bad(format!("video has {c} channels, the model {}", self.config.video.io_dim));
        }
        let [_, ph, pw] = self.config.patch;
        if !h.is_multiple_of(ph) || !w.is_multiple_of(pw) {
            return bad(format!("video latent grid {h} x {w} is not a multiple of the patch {ph} x {pw}"));
        }
        let [ba, ha, da] = input.action.dims();
        if ba != b || da != self.config.action.io_dim {
            return bad(format!(
                "actions {:?} do not fit batch {b} and action width {}",
                input.action.dims(),
                self.config.action.io_dim
            ));
        }
        for (what, v) in [("video_t", &input.video_t), ("action_t", &input.action_t)] {
            if v.len() != b {
                return bad(format!("{what} has {} values for batch {b}", v.len()));
            }
        }
        let variant = mixing.variant;
        let tactile_h = match (&input.tactile, variant.has_tactile(), self.tactile.is_some()) {
            (Some(t), true, true) => {
                let [bt, n, dt] = t.dims();
                if bt != b || n < 1 || Some(dt) != self.config.tactile.map(|t| t.io_dim) || input.tactile_t.len() != b {
                    return bad(format!(
                        "tactile input {:?} / tactile_t {} do not fit the model",
                        t.dims(),
                        input.tactile_t.len()
                    ));
                }
                n - 1
            }
            (None, false, _) => 0,
            (_, true, false) => {
                return Err(MotError::Variant { variant, detail: "the model has no tactile expert".into() });
            }
            (None, true, true) => return Err(MotError::Variant { variant, detail: "needs tactile input".into() }),
            (Some(_), false, _) => {
                return Err(MotError::Variant { variant, detail: "has no tactile stream; pass tactile: None".into() });
            }
        };
        if !variant.has_video_future() && f != 1 {
            return Err(MotError::Variant {
                variant,
                detail: format!("predicts no video: pass the anchor frame only, got {f} frames"),
            });
        }
        if variant.has_tactile() && tactile_h == 0 {
            return Err(MotError::Variant { variant, detail: "needs at least one future tactile token".into() });
        }
        Ok(Geometry {
            video_frames: f,
            tokens_per_frame: self.config.tokens_per_frame(h, w),
            tactile_horizon: tactile_h,
            action_horizon: ha,
        })
    }

    /// The joint pass: every stream's velocity under `mixing`.
    pub fn forward(&self, input: JointInput, mixing: Mixing) -> Result<JointOutput, MotError> {
        let g = self.check(&input, mixing)?;
        let layout = mixing.variant.layout(g)?;
        let vis = mixing.variant.visibility_with(&layout, mixing.video_mode);
        let plans = plan(&vis, &layout, &self.device());
        let ctx = self.context_with_proprio(input.context, input.proprio);
        let [_, _, f, h, w] = input.video.dims();
        let [_, ph, pw] = self.config.patch;
        let mut slots = vec![self.video_slot(input.video, &input.video_t, ctx.clone())];
        if let Some(t) = input.tactile {
            slots.extend(self.tactile_slot(t, &input.tactile_t, input.history, ctx.clone()));
        }
        let a_mod = self.action_t_mod(&input.action_t);
        let a_cross = self.cross_kvs(&self.action, ctx);
        slots.push(self.action_slot(input.action, a_mod, a_cross));
        self.run_layers(&mut slots, &plans, None);
        let mut out_video = None;
        let mut out_tactile = None;
        let mut out_action = None;
        for s in slots {
            match s.stream {
                Stream::Video => {
                    out_video = s
                        .t_emb
                        .map(|t_emb| self.video.unpatchify_head(s.x, t_emb, [f, h / ph, w / pw], self.config.eps));
                }
                Stream::Tactile => out_tactile = self.tactile.as_ref().map(|e| dense(&e.head, s.x)),
                Stream::Action => out_action = Some(dense(&self.action.head, s.x)),
            }
        }
        match (out_video, out_action) {
            (Some(video), Some(action)) => Ok(JointOutput { video, tactile: out_tactile, action }),
            _ => Err(MotError::Input("internal: a stream produced no output".into())),
        }
    }

    /// The anchor prefill of the fast path (FastWAM's action-only inference): runs the video expert on the clean frame 0
    /// and the tactile expert on `T0`, both at t = 0, and caches each layer's anchor keys and
    /// values and the action expert's context keys and values. Refused for variants whose
    /// actions read anything but the anchors and themselves.
    pub fn prefill(
        &self,
        video0: Tensor<5>,
        tactile0: Option<Tensor<3>>,
        context: Tensor<3>,
        proprio: Tensor<2>,
        mixing: Mixing,
        action_horizon: usize,
    ) -> Result<AnchorCache, MotError> {
        let variant = mixing.variant;
        let [b, _, f, h, w] = video0.dims();
        if f != 1 {
            return Err(MotError::Input(format!("the prefill takes the anchor frame only, got {f} frames")));
        }
        let g = Geometry {
            video_frames: 2,
            tokens_per_frame: self.config.tokens_per_frame(h, w),
            tactile_horizon: 1,
            action_horizon: action_horizon.max(1),
        };
        // Actions must read exactly the anchors and themselves.
        let full = variant.layout(g)?;
        let vis = variant.visibility_with(&full, mixing.video_mode);
        for k in full.spans() {
            let reach = vis.reach(Segment::A, k.segment).unwrap_or(Reach::None);
            let want = matches!(k.segment, Segment::V0 | Segment::T0 | Segment::A);
            if (reach != Reach::None) != want || (want && reach != Reach::All) {
                return Err(MotError::Variant {
                    variant,
                    detail: format!(
                        "actions read {} ({reach:?}): the action-only fast path needs actions to read only V0, T0 and themselves; use joint sampling",
                        k.segment.name()
                    ),
                });
            }
        }
        let anchors = TokenLayout::from_lengths(
            &[(Segment::V0, g.tokens_per_frame), (Segment::T0, usize::from(variant.has_tactile()))],
            g.tokens_per_frame,
        )?;
        let avis = Visibility::from_rules(&anchors, |q, k| variant.rule(q, k, mixing.video_mode));
        let plans = plan(&avis, &anchors, &self.device());
        let ctx = self.context_with_proprio(context, proprio);
        let mut slots = vec![self.video_slot(video0, &vec![0.0; b], ctx.clone())];
        match (tactile0, variant.has_tactile()) {
            (Some(t0), true) => {
                let t0 = t0.narrow(1, 0, 1);
                slots.extend(self.tactile_slot(t0, &vec![0.0; b], None, ctx.clone()));
            }
            (None, false) => {}
            _ => {
                return Err(MotError::Variant {
                    variant,
                    detail: "tactile anchor given for a variant without touch, or missing".into(),
                });
            }
        }
        let mut kv = (Vec::new(), Vec::new());
        self.run_layers(&mut slots, &plans, Some(&mut kv));
        Ok(AnchorCache { k: kv.0, v: kv.1, action_cross: self.cross_kvs(&self.action, ctx) })
    }

    /// One action-only denoising step on the anchor cache: the action velocity of `x` `[B, H, 7]`
    /// under a precomputed action modulation `t_mod` (see [`MotModel::action_t_mod`]).
    pub fn action_step(&self, cache: &AnchorCache, x: Tensor<3>, t_mod: Tensor<4>, rope: &RopeTables) -> Tensor<3> {
        let (heads, eps) = (self.config.heads, self.config.eps);
        let mut h = dense(&self.action.encoder, self.own(x));
        for (l, block) in self.action.blocks.iter().enumerate() {
            let m = block.mods(t_mod.clone());
            let qkv = block.qkv(h.clone(), &m, rope, heads, eps);
            let k = Tensor::cat(vec![cache.k[l].clone(), qkv.k], 2);
            let v = Tensor::cat(vec![cache.v[l].clone(), qkv.v], 2);
            let out = attention(qkv.q, k, v, None, None, AttentionModuleOptions::default());
            h = block.finish(h, merge_heads(out), &m, &cache.action_cross[l], heads, eps);
        }
        dense(&self.action.head, h)
    }

    /// RoPE tables of an action chunk of `len` steps.
    pub fn action_rope(&self, len: usize) -> RopeTables {
        RopeTables::positions_1d(len, self.config.head_dim, &self.device()).cast(self.dtype())
    }
}
