//! The FastWAM parity check: computes every output of a parity case (`case.safetensors` of
//! `fixtures/fastwam-parity`) with weights loaded by reference names, and compares each
//! with the stored reference. Sizes, timesteps and the sampler's step count come from the case.

use std::collections::HashMap;

use agt_mask::{Geometry, Variant, VideoMode};
use burn::tensor::{Device, Tensor, TensorData};
use losses::flow::{FlowMatching, add_noise, velocity_target};
use losses::objective::{action_flow_loss, video_flow_loss};
use safetensors::{Dtype, SafeTensors};

use crate::model::{JointInput, Mixing, MotModel};
use crate::nn::RopeTables;
use crate::sampler::{ActionQuery, sample_actions_with};
use crate::weights::{WeightsError, config_from_reference, load_reference};

/// One compared output.
#[derive(Clone, Debug, PartialEq)]
pub struct Comparison {
    /// Output name (the case's key).
    pub name: String,
    /// Largest absolute difference.
    pub max_abs: f64,
    /// `max_abs` relative to the reference's largest magnitude.
    pub max_rel: f64,
    /// The tolerance this output must meet.
    pub tolerance: f64,
}

impl Comparison {
    /// Whether the output is within its tolerance.
    pub fn passes(&self) -> bool {
        self.max_abs <= self.tolerance
    }
}

/// Why the check could not run.
#[derive(Debug, thiserror::Error)]
pub enum ParityError {
    /// The weights do not load.
    #[error(transparent)]
    Weights(#[from] WeightsError),
    /// The case file is not valid safetensors.
    #[error("case: not a safetensors file: {0}")]
    CaseFile(#[source] safetensors::SafeTensorError),
    /// The case file lacks a tensor or holds one of the wrong kind.
    #[error("case: {0}")]
    Case(String),
    /// The case's geometry gives no token layout.
    #[error("case: {0}")]
    Layout(#[from] agt_mask::LayoutError),
    /// The model refused the inputs.
    #[error(transparent)]
    Model(#[from] crate::model::MotError),
    /// A result could not be read back from the device.
    #[error("reading back {what}: {source}")]
    ReadBack {
        /// The tensor.
        what: &'static str,
        /// Why burn could not hand over its values.
        #[source]
        source: burn::tensor::DataError,
    },
}

struct Case {
    map: HashMap<String, (Vec<usize>, Vec<f32>)>,
}

impl Case {
    fn parse(bytes: &[u8]) -> Result<Self, ParityError> {
        let st = SafeTensors::deserialize(bytes).map_err(ParityError::CaseFile)?;
        let mut map = HashMap::new();
        for (name, v) in st.tensors() {
            let data: Vec<f32> = match v.dtype() {
                Dtype::U8 => v.data().iter().map(|&b| f32::from(b)).collect(),
                other => tensor_values::f32_values(other, v.data())
                    .ok_or_else(|| ParityError::Case(format!("{name}: unsupported dtype {other:?}")))?,
            };
            map.insert(name, (v.shape().to_vec(), data));
        }
        Ok(Self { map })
    }

    fn get(&self, name: &str) -> Result<&(Vec<usize>, Vec<f32>), ParityError> {
        self.map.get(name).ok_or_else(|| ParityError::Case(format!("no tensor {name}")))
    }

    fn tensor<const D: usize>(&self, name: &str, device: &Device) -> Result<Tensor<D>, ParityError> {
        let (shape, data) = self.get(name)?;
        if shape.len() != D {
            return Err(ParityError::Case(format!("{name}: rank {} where {D} is needed", shape.len())));
        }
        Ok(Tensor::from_data(TensorData::new(data.clone(), shape.clone()), device))
    }

    fn scalar(&self, name: &str) -> Result<f32, ParityError> {
        self.get(name)?.1.first().copied().ok_or_else(|| ParityError::Case(format!("{name} is empty")))
    }
}

fn values<const D: usize>(t: Tensor<D>, what: &'static str) -> Result<Vec<f32>, ParityError> {
    t.into_data().convert::<f32>().try_into_vec::<f32>().map_err(|source| ParityError::ReadBack { what, source })
}

fn compare(name: &str, ours: &[f32], reference: &[f32], tolerance: f64) -> Comparison {
    let mut max_abs = if ours.len() == reference.len() { 0.0f64 } else { f64::INFINITY };
    let mut scale = 0.0f64;
    for (a, b) in ours.iter().zip(reference) {
        max_abs = max_abs.max(f64::from(a - b).abs());
        scale = scale.max(f64::from(*b).abs());
    }
    if ours.iter().any(|v| !v.is_finite()) {
        max_abs = f64::INFINITY;
    }
    Comparison { name: name.into(), max_abs, max_rel: max_abs / scale.max(1e-30), tolerance }
}

/// Output tolerance (max abs) of the fixture README.
pub const OUTPUT_TOLERANCE: f64 = 1e-4;
/// Tolerance of inputs, schedules and weights.
pub const EXACT_TOLERANCE: f64 = 1e-6;

/// The comparison of output `name` of the case with `ours`.
fn compared(c: &Case, name: &str, ours: Vec<f32>, tol: f64) -> Result<Comparison, ParityError> {
    Ok(compare(name, &ours, &c.get(name)?.1, tol))
}

/// The attention mask and the RoPE tables of a `[frames, height, width]` token grid and `ha`
/// actions (`ra`, the action table).
fn mask_and_rope(
    model: &MotModel,
    c: &Case,
    [f, gh, gw]: [usize; 3],
    ha: usize,
    ra: &RopeTables,
) -> Result<Vec<Comparison>, ParityError> {
    let g = Geometry { video_frames: f, tokens_per_frame: gh * gw, tactile_horizon: 0, action_horizon: ha };
    let layout = Variant::FastWam.layout(g)?;
    let vis = Variant::FastWam.visibility_with(&layout, VideoMode::FirstFrameCausal);
    let half = |t: &RopeTables, cos: bool| -> Result<Vec<f32>, ParityError> {
        let v = values(if cos { t.cos.clone() } else { t.sin.clone() }, "a RoPE table")?;
        Ok(v.chunks(2).map(|p| if cos { p[0] } else { p[1] }).collect())
    };
    let rv = RopeTables::video_3d([f, gh, gw], model.config().video_rope_split(), &ra.cos.device());
    Ok(vec![
        compared(c, "attn_mask", vis.as_slice().iter().map(|&m| f32::from(u8::from(m))).collect(), 0.0)?,
        compared(c, "rope_video_cos", half(&rv, true)?, EXACT_TOLERANCE)?,
        compared(c, "rope_video_sin", half(&rv, false)?, EXACT_TOLERANCE)?,
        compared(c, "rope_action_cos", half(ra, true)?, EXACT_TOLERANCE)?,
        compared(c, "rope_action_sin", half(ra, false)?, EXACT_TOLERANCE)?,
    ])
}

/// The Euler sampler from `query`, with the case's step count: its schedule, every state and
/// velocity, and the sample.
fn sampler(
    model: &MotModel,
    c: &Case,
    fm: &FlowMatching,
    query: ActionQuery,
    mixing: Mixing,
) -> Result<Vec<Comparison>, ParityError> {
    let mut out = Vec::new();
    let mut push = |name: &str, ours: Vec<f32>, tol: f64| -> Result<(), ParityError> {
        out.push(compared(c, name, ours, tol)?);
        Ok(())
    };
    let n_steps = c.get("sample_timesteps")?.1.len();
    let schedule = fm.inference_schedule(n_steps);
    push("sample_timesteps", schedule.timesteps.clone(), EXACT_TOLERANCE)?;
    push("sample_deltas", schedule.deltas.clone(), EXACT_TOLERANCE)?;
    let (mut states, mut vels) = (values(query.noise.clone(), "sample_noise")?, Vec::new());
    // The callback cannot return an error: the first read-back failure is kept and reported.
    let mut failed = None;
    let sample = sample_actions_with(model, query, &schedule, mixing, |k, x, v| {
        let mut read = |t: &Tensor<3>, what, into: &mut Vec<f32>| match values(t.clone(), what) {
            Ok(v) => into.extend(v),
            Err(e) => {
                failed.get_or_insert(e);
            }
        };
        if k > 0 {
            read(x, "a sampler state", &mut states);
        }
        read(v, "a sampler velocity", &mut vels);
    })?;
    if let Some(e) = failed {
        return Err(e);
    }
    states.extend(values(sample.clone(), "sample_out")?);
    push("sample_states", states, OUTPUT_TOLERANCE)?;
    push("sample_velocities", vels, OUTPUT_TOLERANCE)?;
    push("sample_out", values(sample, "sample_out")?, OUTPUT_TOLERANCE)?;

    Ok(out)
}

/// Runs the whole case and returns one comparison per checked output.
pub fn check(weights: &[u8], case: &[u8], device: &Device) -> Result<Vec<Comparison>, ParityError> {
    let cfg = config_from_reference(weights, "weights")?;
    let model = load_reference(MotModel::new(cfg, device), weights, "weights")?;
    let c = Case::parse(case)?;
    let fm = FlowMatching::default();
    let mut out = Vec::new();

    let x0_v: Tensor<5> = c.tensor("x0_video", device)?;
    let eps_v: Tensor<5> = c.tensor("noise_video", device)?;
    let x0_a: Tensor<3> = c.tensor("x0_action", device)?;
    let eps_a: Tensor<3> = c.tensor("noise_action", device)?;
    let context: Tensor<3> = c.tensor("context", device)?;
    let proprio: Tensor<2> = c.tensor("proprio", device)?;
    let (t_v, t_a) = (c.scalar("t_video")?, c.scalar("t_action")?);
    let [b, ch, f, h, w] = x0_v.dims();
    let scale = fm.num_train_timesteps as f32;

    // Noising, frame 0 clamped clean.
    let sv = Tensor::<1>::from_floats([t_v / scale], device);
    let x_t_v = add_noise(x0_v.clone(), eps_v.clone(), sv);
    let x_t_v = if f > 1 {
        Tensor::cat(vec![x0_v.clone().narrow(2, 0, 1), x_t_v.narrow(2, 1, f - 1)], 2)
    } else {
        x0_v.clone()
    };
    let x_t_a = add_noise(x0_a.clone(), eps_a.clone(), Tensor::<1>::from_floats([t_a / scale], device));
    out.push(compared(&c, "x_t_video", values(x_t_v.clone(), "x_t_video")?, EXACT_TOLERANCE)?);
    out.push(compared(&c, "x_t_action", values(x_t_a.clone(), "x_t_action")?, EXACT_TOLERANCE)?);
    out.push(compared(
        &c,
        "context_with_proprio",
        values(model.context_with_proprio(context.clone(), proprio.clone()), "context_with_proprio")?,
        EXACT_TOLERANCE,
    )?);

    // The mask and RoPE tables this geometry implies.
    let [_, ph, pw] = model.config().patch;
    let (gh, gw) = (h / ph, w / pw);
    let ha = x0_a.dims()[1];
    let ra = model.action_rope(ha);
    out.extend(mask_and_rope(&model, &c, [f, gh, gw], ha, &ra)?);

    // Joint forward.
    let mixing = Mixing { variant: Variant::FastWam, video_mode: VideoMode::FirstFrameCausal };
    let input = JointInput {
        video: x_t_v.clone(),
        video_t: vec![t_v; b],
        tactile: None,
        tactile_t: Vec::new(),
        action: x_t_a.clone(),
        action_t: vec![t_a; b],
        context: context.clone(),
        proprio: proprio.clone(),
        history: None,
    };
    let joint = model.forward(input, mixing)?;
    out.push(compared(&c, "pred_video", values(joint.video.clone(), "pred_video")?, OUTPUT_TOLERANCE)?);
    out.push(compared(&c, "pred_action", values(joint.action.clone(), "pred_action")?, OUTPUT_TOLERANCE)?);

    // Cached action path (video prefill of the clean frame 0).
    let video0 = x0_v.clone().narrow(2, 0, 1);
    let cache = model.prefill(video0.clone(), None, context.clone(), proprio.clone(), mixing, ha)?;
    let cached = model.action_step(&cache, x_t_a, model.action_t_mod(&vec![t_a; b]), &ra);
    let joint_vs_cached = compare(
        "joint vs cached action velocity (ours)",
        &values(cached.clone(), "pred_action_cached")?,
        &values(joint.action.clone(), "pred_action")?,
        EXACT_TOLERANCE,
    );
    out.push(compared(&c, "pred_action_cached", values(cached, "pred_action_cached")?, OUTPUT_TOLERANCE)?);
    let k0 = values(
        cache.k[0].clone().swap_dims(1, 2).reshape([b, gh * gw, model.config().attention_width()]),
        "dbg_cache_k_layer0",
    )?;
    let v0 = values(
        cache.v[0].clone().swap_dims(1, 2).reshape([b, gh * gw, model.config().attention_width()]),
        "dbg_cache_v_layer0",
    )?;
    out.push(compared(&c, "dbg_cache_k_layer0", k0, OUTPUT_TOLERANCE)?);
    out.push(compared(&c, "dbg_cache_v_layer0", v0, OUTPUT_TOLERANCE)?);

    // The Euler sampler, with the case's step count.
    let query = ActionQuery { video0, tactile0: None, noise: c.tensor("sample_noise", device)?, context, proprio };
    out.extend(sampler(&model, &c, &fm, query, mixing)?);

    // Schedules and weights.
    let s20 = fm.inference_schedule(20);
    out.push(compared(&c, "schedule_sigmas_20", s20.sigmas.clone(), EXACT_TOLERANCE)?);
    out.push(compared(&c, "schedule_timesteps_20", s20.timesteps.clone(), EXACT_TOLERANCE)?);
    out.push(compared(&c, "schedule_deltas_20", s20.deltas.clone(), EXACT_TOLERANCE)?);
    let u = c.get("shift_u")?.1.clone();
    out.push(compared(&c, "shift_phi", u.iter().map(|&u| fm.phi(f64::from(u)) as f32).collect(), EXACT_TOLERANCE)?);
    out.push(compared(&c, "weight_values", fm.weights(&c.get("weight_t")?.1), EXACT_TOLERANCE)?);

    // Training losses.
    let wv = fm.weights(&[t_v]);
    let wa = fm.weights(&[t_a]);
    out.push(compared(&c, "loss_weight_video", wv.clone(), EXACT_TOLERANCE)?);
    out.push(compared(&c, "loss_weight_action", wa.clone(), EXACT_TOLERANCE)?);
    let target_v = velocity_target(x0_v, eps_v);
    let target_a = velocity_target(x0_a, eps_a);
    out.push(compared(&c, "target_video", values(target_v.clone(), "target_video")?, EXACT_TOLERANCE)?);
    out.push(compared(&c, "target_action", values(target_a.clone(), "target_action")?, EXACT_TOLERANCE)?);
    let lv = video_flow_loss(joint.video, target_v, Tensor::from_floats(wv.as_slice(), device));
    let la = action_flow_loss(joint.action, target_a, Tensor::from_floats(wa.as_slice(), device), None);
    let (lv, la) = (values(lv, "loss_video")?, values(la, "loss_action")?);
    let total: Vec<f32> = vec![lv[0] + la[0]];
    out.push(compared(&c, "loss_video", lv, OUTPUT_TOLERANCE)?);
    out.push(compared(&c, "loss_action", la, OUTPUT_TOLERANCE)?);
    out.push(compared(&c, "loss_total", total, OUTPUT_TOLERANCE)?);
    let _ = ch;
    out.push(joint_vs_cached);
    Ok(out)
}
