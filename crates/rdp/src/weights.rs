//! The tokenizer's weights under RDP's own state-dict names, so a checkpoint moves between this
//! crate and RDP's PyTorch code: RDP's `VAE.state_dict()` is the dict `{encoder, decoder, quant,
//! post_quant}` of its modules' state dicts; flattened with dots its keys are
//! `encoder.encoder.{0,2}.{weight,bias}`, `quant.*`, `post_quant.*`,
//! `decoder.rnn.{weight_ih_l0, weight_hh_l0, bias_ih_l0, bias_hh_l0}` and `decoder.fc.*`.
//! Convolution weights have PyTorch's layout (`[out, in, k]`) in burn too; linear weights are
//! transposed (burn stores `[in, out]`); the GRU's three gates are stacked in PyTorch's order
//! (reset, update, new) along the first axis.
//!
//! The latent diffusion policy's weights go through burn-store (safetensors, its PyTorch
//! adapters, a key remapping): its denoiser under Diffusion Policy's `ConditionalUnet1D` names,
//! as RDP's policy holds it (see `LDP_RULES`).

use burn::module::Param;
use burn::nn::conv::Conv1d;
use burn::nn::{GateController, Linear};
use burn::store::{
    ApplyError, BurnToPyTorchAdapter, KeyRemapper, ModuleSnapshot, PyTorchToBurnAdapter, SafetensorsStore,
};
use burn::tensor::{Tensor, TensorData};

use crate::RdpError;
use crate::ldp::LatentDiffusionPolicy;
use crate::tokenizer::Tokenizer;

/// One tensor under its reference name, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct NamedTensor {
    /// The reference key.
    pub name: String,
    /// PyTorch's shape.
    pub shape: Vec<usize>,
    /// Values.
    pub values: Vec<f32>,
}

fn host<const D: usize>(t: Tensor<D>, name: &str) -> Result<(Vec<usize>, Vec<f32>), RdpError> {
    let shape = t.dims().to_vec();
    let values = t
        .into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .map_err(|e| RdpError::Shape(format!("{name}: reading values back: {e:?}")))?;
    Ok((shape, values))
}

struct Writer(Vec<NamedTensor>);

impl Writer {
    fn put(&mut self, name: &str, shape: Vec<usize>, values: Vec<f32>) {
        self.0.push(NamedTensor { name: name.into(), shape, values });
    }

    fn conv(&mut self, prefix: &str, c: &Conv1d) -> Result<(), RdpError> {
        let (s, v) = host(c.weight.val(), prefix)?;
        self.put(&format!("{prefix}.weight"), s, v);
        if let Some(b) = &c.bias {
            let (s, v) = host(b.val(), prefix)?;
            self.put(&format!("{prefix}.bias"), s, v);
        }
        Ok(())
    }

    fn linear(&mut self, prefix: &str, l: &Linear) -> Result<(), RdpError> {
        let (s, v) = host(l.weight.val(), prefix)?;
        self.put(&format!("{prefix}.weight"), vec![s[1], s[0]], tensor_values::transposed(&v, s[0], s[1]));
        if let Some(b) = &l.bias {
            let (s, v) = host(b.val(), prefix)?;
            self.put(&format!("{prefix}.bias"), s, v);
        }
        Ok(())
    }
}

/// PyTorch's gate order in a GRU's stacked tensors.
fn gates(gru: &burn::nn::Gru) -> [&GateController; 3] {
    [&gru.reset_gate, &gru.update_gate, &gru.new_gate]
}

fn gates_mut(gru: &mut burn::nn::Gru) -> [&mut GateController; 3] {
    [&mut gru.reset_gate, &mut gru.update_gate, &mut gru.new_gate]
}

impl Tokenizer {
    /// The weights under RDP's names and shapes, in its state dict's order.
    pub fn reference_tensors(&self) -> Result<Vec<NamedTensor>, RdpError> {
        let mut w = Writer(Vec::new());
        w.conv("encoder.encoder.0", &self.encoder.conv_in)?;
        w.conv("encoder.encoder.2", &self.encoder.conv_out)?;
        let gru = &self.decoder.gru;
        let mut biases = Vec::new();
        for (kind, pick) in [("ih", true), ("hh", false)] {
            let mut weight = Vec::new();
            let mut bias = Vec::new();
            let mut rows = 0;
            let mut cols = 0;
            for g in gates(gru) {
                let l = if pick { &g.input_transform } else { &g.hidden_transform };
                let (s, v) = host(l.weight.val(), "decoder.rnn")?;
                weight.extend(tensor_values::transposed(&v, s[0], s[1]));
                (rows, cols) = (rows + s[1], s[0]);
                match &l.bias {
                    Some(b) => bias.extend(host(b.val(), "decoder.rnn")?.1),
                    None => bias.extend(std::iter::repeat_n(0.0, s[1])),
                }
            }
            w.put(&format!("decoder.rnn.weight_{kind}_l0"), vec![rows, cols], weight);
            biases.push((format!("decoder.rnn.bias_{kind}_l0"), rows, bias));
        }
        // PyTorch's order: both weights, then both biases.
        for (name, rows, bias) in biases {
            w.put(&name, vec![rows], bias);
        }
        w.linear("decoder.fc", &self.decoder.out)?;
        w.conv("quant", &self.quant)?;
        w.conv("post_quant", &self.post_quant)?;
        // RDP's order: encoder, decoder, quant, post_quant.
        Ok(w.0)
    }

    /// This tokenizer with the weights `tensors` (RDP's names and shapes; every key must be
    /// present with its shape, and no other).
    pub fn load_reference(mut self, tensors: &[NamedTensor]) -> Result<Self, RdpError> {
        let want = self.reference_tensors()?;
        if let Some(extra) = tensors.iter().find(|t| !want.iter().any(|w| w.name == t.name)) {
            return Err(RdpError::Shape(format!("weights: unexpected key {}", extra.name)));
        }
        let get = |name: &str| -> Result<&NamedTensor, RdpError> {
            let w = want.iter().find(|w| w.name == name).ok_or_else(|| RdpError::Shape(format!("{name}: unknown")))?;
            let t = tensors
                .iter()
                .find(|t| t.name == name)
                .ok_or_else(|| RdpError::Shape(format!("weights: missing key {name}")))?;
            if t.shape != w.shape || t.values.len() != w.values.len() {
                return Err(RdpError::Shape(format!(
                    "weights: {name} has shape {:?} ({} values), the tokenizer's is {:?}",
                    t.shape,
                    t.values.len(),
                    w.shape
                )));
            }
            Ok(t)
        };
        let device = self.quant.weight.val().device();
        let tensor = |v: &[f32], shape: &[usize]| -> Tensor<1> {
            Tensor::<1>::from_data(TensorData::new(v.to_vec(), [v.len()]), &device)
                .reshape([shape.iter().product::<usize>()])
        };
        let conv = |c: &mut Conv1d, prefix: &str| -> Result<(), RdpError> {
            let w = get(&format!("{prefix}.weight"))?;
            let [o, i, k] = [w.shape[0], w.shape[1], w.shape[2]];
            c.weight = Param::from_tensor(tensor(&w.values, &w.shape).reshape([o, i, k]));
            if c.bias.is_some() {
                let b = get(&format!("{prefix}.bias"))?;
                c.bias = Some(Param::from_tensor(tensor(&b.values, &b.shape)));
            }
            Ok(())
        };
        let linear = |l: &mut Linear, w: &[f32], rows: usize, cols: usize, bias: Option<&[f32]>| {
            // Reference [rows = out, cols = in] -> burn [in, out].
            l.weight = Param::from_tensor(
                tensor(&tensor_values::transposed(w, rows, cols), &[cols, rows]).reshape([cols, rows]),
            );
            if let (Some(b), true) = (bias, l.bias.is_some()) {
                l.bias = Some(Param::from_tensor(tensor(b, &[b.len()])));
            }
        };
        conv(&mut self.encoder.conv_in, "encoder.encoder.0")?;
        conv(&mut self.encoder.conv_out, "encoder.encoder.2")?;
        conv(&mut self.quant, "quant")?;
        conv(&mut self.post_quant, "post_quant")?;
        for (kind, pick) in [("ih", true), ("hh", false)] {
            let w = get(&format!("decoder.rnn.weight_{kind}_l0"))?;
            let b = get(&format!("decoder.rnn.bias_{kind}_l0"))?;
            let (rows, cols) = (w.shape[0] / 3, w.shape[1]);
            for (g, gate) in gates_mut(&mut self.decoder.gru).into_iter().enumerate() {
                let l = if pick { &mut gate.input_transform } else { &mut gate.hidden_transform };
                let part = &w.values[g * rows * cols..(g + 1) * rows * cols];
                linear(l, part, rows, cols, Some(&b.values[g * rows..(g + 1) * rows]));
            }
        }
        let w = get("decoder.fc.weight")?;
        let b = get("decoder.fc.bias")?;
        linear(&mut self.decoder.out, &w.values, w.shape[0], w.shape[1], Some(&b.values));
        Ok(self)
    }
}

/// How a parameter path of [`LatentDiffusionPolicy`] becomes its key in RDP's
/// `LatentDiffusionUnetImagePolicy.state_dict()`, rule by rule in this order. The denoiser is
/// Diffusion Policy's `ConditionalUnet1D` under `model.`: `diffusion_step_encoder.{1,3}`,
/// `down_modules.<i>.{0,1}` (residual blocks) and `.2.conv` (the downsampling convolution),
/// `mid_modules.<i>`, `up_modules.<i>.{0,1}` and `.2.conv`, `final_conv.0` (a `Conv1dBlock`)
/// and `final_conv.1`; inside a residual block `blocks.{0,1}` (each `block.0` the convolution,
/// `block.1` the GroupNorm), `cond_encoder.1` (the FiLM linear) and `residual_conv`. The camera
/// encoders are this crate's own (RDP's are ResNet-18s), under `obs_encoder.cameras.<i>` with
/// their own names.
const LDP_RULES: &[(&str, &str)] = &[
    (r"^unet\.", "model."),
    (r"^cameras\.", "obs_encoder.cameras."),
    (r"^model\.step_in\.", "model.diffusion_step_encoder.1."),
    (r"^model\.step_out\.", "model.diffusion_step_encoder.3."),
    (r"^model\.(down|up)\.(\d+)\.res1\.", "model.${1}_modules.${2}.0."),
    (r"^model\.(down|up)\.(\d+)\.res2\.", "model.${1}_modules.${2}.1."),
    (r"^model\.(down|up)\.(\d+)\.(down|up)\.", "model.${1}_modules.${2}.2.conv."),
    (r"^model\.mid\.(\d+)\.", "model.mid_modules.${1}."),
    (r"^model\.final_conv\.", "model.final_conv.1."),
    (r"^model\.final_block\.", "model.final_conv.0."),
    (r"\.block1\.", ".blocks.0."),
    (r"\.block2\.", ".blocks.1."),
    (r"\.cond\.", ".cond_encoder.1."),
    (r"\.residual\.", ".residual_conv."),
    (r"^(model\..*(blocks\.\d|final_conv\.0))\.conv\.", "${1}.block.0."),
    (r"^(model\..*(blocks\.\d|final_conv\.0))\.norm\.", "${1}.block.1."),
    // PyTorch's names of a norm's parameters.
    (r"\.gamma$", ".weight"),
    (r"\.beta$", ".bias"),
];

fn store_error(what: &str) -> impl FnOnce(burn::store::SafetensorsStoreError) -> RdpError + '_ {
    move |e| RdpError::Shape(format!("{what}: {e}"))
}

impl LatentDiffusionPolicy {
    /// Every parameter as `(this crate's path, RDP's key)`, in module order. Norm parameters
    /// carry PyTorch's names (`weight`, `bias`) on both sides, as burn-store's PyTorch adapters
    /// match them.
    pub fn reference_names(&self) -> Result<Vec<(String, String)>, RdpError> {
        let rules = KeyRemapper::from_patterns(LDP_RULES.to_vec())
            .map_err(|e| RdpError::Shape(format!("the reference-name rules: {e}")))?
            .to_regex_pairs();
        let torch = |p: &str| p.strip_suffix(".gamma").map_or(p.to_string(), |s| format!("{s}.weight"));
        let torch = |p: &str| torch(p).strip_suffix(".beta").map_or(torch(p), |s| format!("{s}.bias"));
        Ok(self
            .collect(None, None, false)
            .into_iter()
            .map(|t| {
                let theirs =
                    rules.iter().fold(t.name.clone(), |s, (re, rep)| re.replace_all(&s, rep.as_str()).into_owned());
                (torch(&t.name), theirs)
            })
            .collect())
    }

    /// The weights as safetensors bytes under RDP's keys ([`Self::reference_names`]) in
    /// PyTorch's layouts (linear weights `[out, in]`).
    pub fn reference_safetensors(&self) -> Result<Vec<u8>, RdpError> {
        let mut store = SafetensorsStore::from_bytes(None)
            .with_to_adapter(BurnToPyTorchAdapter)
            .remap(remapper(&self.reference_names()?, false)?);
        self.save_into(&mut store).map_err(store_error("saving the reference weights"))?;
        store.get_bytes().map_err(store_error("the reference weights"))
    }

    /// This policy with the weights of `bytes` (safetensors under RDP's keys, PyTorch's
    /// layouts): every key must be present with its shape, and no other.
    pub fn load_reference_safetensors(mut self, bytes: &[u8]) -> Result<Self, RdpError> {
        let names = self.reference_names()?;
        let mut store = SafetensorsStore::from_bytes(Some(bytes.to_vec()))
            .with_from_adapter(PyTorchToBurnAdapter)
            .remap(remapper(&names, true)?)
            .validate(false);
        let theirs = |ours: &str| {
            let torch = ours.replace(".gamma", ".weight").replace(".beta", ".bias");
            names.iter().find(|(o, _)| *o == torch).map_or(ours.to_string(), |(_, t)| t.clone())
        };
        let r = self.load_from(&mut store).map_err(store_error("the reference weights"))?;
        if let Some(key) = r.unused.first() {
            return Err(RdpError::Shape(format!("reference weights: unexpected key {key}")));
        }
        if let Some((path, _)) = r.missing.first() {
            return Err(RdpError::Shape(format!("reference weights: missing key {}", theirs(path))));
        }
        if let Some(e) = r.errors.first() {
            let detail = match e {
                ApplyError::ShapeMismatch { path, expected, found } => {
                    format!(
                        "{} has shape {:?}, the policy's is {:?}",
                        theirs(path),
                        found.as_slice(),
                        expected.as_slice()
                    )
                }
                other => other.to_string(),
            };
            return Err(RdpError::Shape(format!("reference weights: {detail}")));
        }
        Ok(self)
    }
}

/// Exact renames between the two name sets of `names` (`(ours, RDP's)`): ours to RDP's
/// (`inverse`: RDP's to ours).
fn remapper(names: &[(String, String)], inverse: bool) -> Result<KeyRemapper, RdpError> {
    let escape = |s: &str| format!("^{}$", s.replace('.', r"\."));
    let pairs: Vec<(String, String)> = names
        .iter()
        .map(|(ours, theirs)| if inverse { (escape(theirs), ours.clone()) } else { (escape(ours), theirs.clone()) })
        .collect();
    KeyRemapper::from_patterns(pairs).map_err(|e| RdpError::Shape(format!("the reference-name rules: {e}")))
}
