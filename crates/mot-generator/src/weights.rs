//! Weights under FastWAM / Wan2.2 state-dict names: the one mapping between this crate's
//! module paths and the reference keys, loading (strict: a missing, unknown or mis-shaped key is
//! an error naming it) and saving, through burn-store: the names by its key remapping (`RULES`),
//! the layouts by its PyTorch adapters, the values by `ModuleSnapshot::{collect, apply}`.
//! Shapes alone ([`reference_shapes`]) are read without burn-store, whose collection draws
//! every lazily initialized parameter (22 GB at the `paper` preset).
//!
//! | this crate | reference |
//! |---|---|
//! | `video.*`, `action.*`, `tactile.*` | `mixtures.video.*`, `mixtures.action.*`, `mixtures.tactile.*` |
//! | `*.fc0`, `*.fc2` (two-layer MLPs) | `*.0`, `*.2` (`nn.Sequential` indices) |
//! | `*.time_projection` | `*.time_projection.1` |
//! | `action.encoder` / `tactile.encoder` | `mixtures.action.action_encoder` / `mixtures.tactile.tactile_encoder` |
//! | Linear `weight` `[in, out]` | `weight` `[out, in]` (transposed) |
//!
//! `proprio_encoder.*` and `history_modulation.*` (this project's, `c_tac -> 6D`) stay top level.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::Path;
use std::sync::LazyLock;

use burn::module::{Module, ModuleVisitor, Param};
use burn::store::{BurnToPyTorchAdapter, KeyRemapper, ModuleSnapshot, PyTorchToBurnAdapter, bridge};
use burn::tensor::{Tensor, TensorData};
use safetensors::{Dtype, SafeTensors};

use crate::config::{ExpertConfig, MotConfig};
use crate::model::MotModel;

/// Why weights could not be loaded or saved.
#[derive(Debug, thiserror::Error)]
pub enum WeightsError {
    /// The file is not valid safetensors.
    #[error("{source_name}: not a safetensors file: {source}")]
    Format {
        /// The file.
        source_name: String,
        /// The safetensors parser's error.
        #[source]
        source: safetensors::SafeTensorError,
    },
    /// Keys or shapes do not match the model.
    #[error("{source_name}: weights do not match the model:\n  {}", problems.join("\n  "))]
    Mismatch {
        /// The file.
        source_name: String,
        /// One line per problem, each naming its key.
        problems: Vec<String>,
    },
    /// The architecture cannot be read from the file.
    #[error("{0}: {1}")]
    Config(String, String),
    /// Writing failed.
    #[error("writing {}: {source}", path.display())]
    Write {
        /// The file.
        path: std::path::PathBuf,
        /// The safetensors writer's error (I/O included).
        #[source]
        source: safetensors::SafeTensorError,
    },
    /// burn-store could not hand over a parameter's values.
    #[error("collecting {key}: {source}")]
    Collect {
        /// The parameter's reference key.
        key: String,
        /// burn-store's error.
        #[source]
        source: burn::store::burn_pack::Error,
    },
    /// A parameter's values could not be read back from the device.
    #[error("reading back {key}: {source}")]
    ReadBack {
        /// The parameter's reference key.
        key: String,
        /// Why burn could not hand over its values.
        #[source]
        source: burn::tensor::DataError,
    },
}

/// This crate's parameter paths to the reference keys, rule by rule in this order (burn-store's
/// key remapping; the table in the module docs).
const RULES: &[(&str, &str)] = &[
    (r"^(video|action|tactile)\.encoder\.", "mixtures.${1}.${1}_encoder."),
    (r"^(video|action|tactile)\.", "mixtures.${1}."),
    (r"(^|\.)fc0\.", "${1}0."),
    (r"(^|\.)fc2\.", "${1}2."),
    (r"(^|\.)time_projection\.", "${1}time_projection.1."),
];

static REMAPPER: LazyLock<KeyRemapper> = LazyLock::new(|| {
    KeyRemapper::from_patterns(RULES.to_vec()).unwrap_or_else(|e| unreachable!("the key rules are valid regexes: {e}"))
});

/// The reference key of a parameter path of [`MotModel`].
pub fn reference_key(path: &str) -> String {
    REMAPPER
        .to_regex_pairs()
        .iter()
        .fold(path.to_string(), |s, (re, rep)| re.replace_all(&s, rep.as_str()).into_owned())
}

struct Tensors {
    map: HashMap<String, (Vec<usize>, Vec<f32>)>,
}

/// The values of a safetensors tensor of a float dtype (f32, f64, f16, bf16) as f32; `None`
/// for other dtypes (`tensor_values::float_values`).
pub use tensor_values::float_values;

fn read(bytes: &[u8], source: &str) -> Result<Tensors, WeightsError> {
    let st =
        SafeTensors::deserialize(bytes).map_err(|e| WeightsError::Format { source_name: source.into(), source: e })?;
    let mut map = HashMap::new();
    let mut problems = Vec::new();
    for (name, view) in st.tensors() {
        match float_values(view.dtype(), view.data()) {
            Some(data) => {
                map.insert(name, (view.shape().to_vec(), data));
            }
            None => problems.push(format!("{name}: dtype {:?} is not a float type", view.dtype())),
        }
    }
    if !problems.is_empty() {
        return Err(WeightsError::Mismatch { source_name: source.into(), problems });
    }
    Ok(Tensors { map })
}

/// Loads reference-named weights into `model` (strict). Any float dtype is read as f32.
pub fn load_reference(model: MotModel, bytes: &[u8], source: &str) -> Result<MotModel, WeightsError> {
    let tensors = read(bytes, source)?;
    load_tensors(model, tensors, &BTreeSet::new(), source)
}

/// Loads reference-named tensors into `model`, strictly except for the keys in `fresh`, which
/// keep `model`'s own values when the tensors lack them (the parts an import initializes
/// afresh, such as the tactile expert's encoder and head). A key in neither is missing; a
/// tensor the model has no place for is unknown; a shape that differs is named. Tensors are
/// `(shape, values)` in reference layout (Linear weights `[out, in]`).
pub fn load_reference_tensors(
    model: MotModel,
    tensors: ReferenceTensors,
    fresh: &BTreeSet<String>,
    source: &str,
) -> Result<MotModel, WeightsError> {
    load_tensors(model, Tensors { map: tensors.into_iter().collect() }, fresh, source)
}

fn load_tensors(
    mut model: MotModel,
    mut tensors: Tensors,
    fresh: &BTreeSet<String>,
    source: &str,
) -> Result<MotModel, WeightsError> {
    let mut problems = Vec::new();
    let mut pack = Vec::new();
    for p in parameters(&model) {
        let key = reference_key(&p.path);
        let Some((shape, data)) = tensors.map.remove(&key) else {
            if !fresh.contains(&key) {
                problems.push(format!("missing {key} (shape {:?})", p.dims));
            }
            continue;
        };
        let expected = p.reference_dims();
        if shape != expected {
            problems.push(format!("{key}: file has shape {shape:?}, the model needs {expected:?}"));
            continue;
        }
        pack.push(bridge::from_data(TensorData::new(data, shape), p.path, None));
    }
    let mut unknown: Vec<String> = tensors.map.into_keys().collect();
    unknown.sort();
    problems.extend(unknown.into_iter().map(|k| format!("unknown key {k}")));
    if !problems.is_empty() {
        return Err(WeightsError::Mismatch { source_name: source.into(), problems });
    }
    // Every tensor has its place and its shape: what burn-store still refuses is named too.
    let applied = model.apply(pack, None, Some(Box::new(PyTorchToBurnAdapter)), false);
    let problems: Vec<String> = applied
        .errors
        .iter()
        .map(ToString::to_string)
        .chain(applied.unused.iter().map(|k| format!("unknown key {}", reference_key(k))))
        .collect();
    if problems.is_empty() { Ok(model) } else { Err(WeightsError::Mismatch { source_name: source.into(), problems }) }
}

/// One parameter of the model, read without drawing its values.
struct Parameter {
    /// This crate's path.
    path: String,
    /// Whether it is a Linear weight (`[in, out]` here, `[out, in]` in the reference).
    linear: bool,
    /// Its shape here.
    dims: Vec<usize>,
}

impl Parameter {
    fn reference_dims(&self) -> Vec<usize> {
        let mut d = self.dims.clone();
        if self.linear {
            d.reverse();
        }
        d
    }
}

#[derive(Default)]
struct Parameters {
    path: Vec<String>,
    containers: Vec<String>,
    out: Vec<Parameter>,
}

impl ModuleVisitor for Parameters {
    fn enter_module(&mut self, name: &str, container_type: &str) {
        self.path.push(name.to_string());
        self.containers.push(container_type.to_string());
    }

    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
        self.containers.pop();
    }

    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let linear = self.path.last().is_some_and(|n| n == "weight")
            && self.containers.last().is_some_and(|c| c == "Struct:Linear");
        let dims = param.lazy_shape().iter().copied().collect();
        self.out.push(Parameter { path: self.path.join("."), linear, dims });
    }
}

/// Every float parameter in module order, without drawing any values.
fn parameters(model: &MotModel) -> Vec<Parameter> {
    let mut v = Parameters::default();
    model.visit(&mut v);
    v.out
}

/// Every parameter's reference key and reference shape, without drawing any values (burn
/// initializes parameters lazily): what an importer checks a foreign checkpoint against,
/// cheap even at the `paper` preset's 5 billion parameters.
pub fn reference_shapes(model: &MotModel) -> BTreeMap<String, Vec<usize>> {
    parameters(model).into_iter().map(|p| (reference_key(&p.path), p.reference_dims())).collect()
}

/// Tensors by reference key: `(shape, values)`, sorted by key.
pub type ReferenceTensors = BTreeMap<String, (Vec<usize>, Vec<f32>)>;

/// Every parameter of `model` under its reference key, sorted, with reference shapes.
///
/// # Errors
/// [`WeightsError::ReadBack`] naming the first parameter burn could not hand back.
pub fn reference_tensors(model: &MotModel) -> Result<ReferenceTensors, WeightsError> {
    let (tensors, _) = REMAPPER.remap(model.collect(None, Some(Box::new(BurnToPyTorchAdapter)), false));
    tensors
        .into_iter()
        .map(|t| {
            let key = t.name.clone();
            let data = bridge::into_data(t).map_err(|e| WeightsError::Collect { key: key.clone(), source: e })?;
            let shape: Vec<usize> = data.shape().iter().copied().collect();
            let values = data
                .convert::<f32>()
                .try_into_vec::<f32>()
                .map_err(|source| WeightsError::ReadBack { key: key.clone(), source })?;
            Ok((key, (shape, values)))
        })
        .collect()
}

/// Writes `model` as reference-named safetensors.
pub fn save_reference(model: &MotModel, path: &Path) -> Result<(), WeightsError> {
    let tensors = reference_tensors(model)?;
    let bytes: Vec<(String, Vec<usize>, Vec<u8>)> = tensors
        .into_iter()
        .map(|(k, (shape, data))| (k, shape, data.iter().flat_map(|v| v.to_le_bytes()).collect()))
        .collect();
    let views: Vec<(String, safetensors::tensor::TensorView<'_>)> = bytes
        .iter()
        .map(|(k, shape, data)| {
            safetensors::tensor::TensorView::new(Dtype::F32, shape.clone(), data)
                .map(|v| (k.clone(), v))
                .map_err(|source| WeightsError::Write { path: path.to_path_buf(), source })
        })
        .collect::<Result<_, _>>()?;
    safetensors::serialize_to_file(views, None, path)
        .map_err(|source| WeightsError::Write { path: path.to_path_buf(), source })
}

/// Reads the architecture from a FastWAM checkpoint: widths from tensor shapes, heads and
/// head_dim from the `video_dit_config` metadata (shapes alone cannot split the attention width).
pub fn config_from_reference(bytes: &[u8], source: &str) -> Result<MotConfig, WeightsError> {
    let (_, meta) = SafeTensors::read_metadata(bytes)
        .map_err(|e| WeightsError::Format { source_name: source.into(), source: e })?;
    let tensors = read(bytes, source)?;
    let err = |m: String| WeightsError::Config(source.into(), m);
    let shape = |k: &str| tensors.map.get(k).map(|t| t.0.clone()).ok_or_else(|| err(format!("no {k}")));
    let video_cfg: serde_json::Value = meta
        .metadata()
        .as_ref()
        .and_then(|m| m.get("video_dit_config"))
        .and_then(|s| serde_json::from_str(s).ok())
        .ok_or_else(|| err("no video_dit_config metadata (num_heads, attn_head_dim)".into()))?;
    let get = |k: &str| {
        video_cfg
            .get(k)
            .and_then(|v| v.as_u64())
            .map(|v| v as usize)
            .ok_or_else(|| err(format!("video_dit_config has no {k}")))
    };
    let pe = shape("mixtures.video.patch_embedding.weight")?;
    let layers =
        (0..).take_while(|i| tensors.map.contains_key(&format!("mixtures.video.blocks.{i}.modulation"))).count();
    let expert = |name: &str, io: usize| -> Result<ExpertConfig, WeightsError> {
        let m = shape(&format!("mixtures.{name}.blocks.0.modulation"))?;
        let f = shape(&format!("mixtures.{name}.blocks.0.ffn.0.weight"))?;
        Ok(ExpertConfig { hidden: m[2], ffn: f[0], io_dim: io })
    };
    let action_io = shape("mixtures.action.action_encoder.weight")?[1];
    let tactile = match tensors.map.get("mixtures.tactile.tactile_encoder.weight") {
        Some((s, _)) => Some(expert("tactile", s[1])?),
        None => None,
    };
    let text = shape("mixtures.video.text_embedding.0.weight")?;
    let time = shape("mixtures.video.time_embedding.0.weight")?;
    let proprio = shape("proprio_encoder.weight")?;
    let history_dim = tensors.map.get("history_modulation.0.weight").map_or(256, |t| t.0[1]);
    Ok(MotConfig {
        video: ExpertConfig { hidden: pe[0], ffn: shape("mixtures.video.blocks.0.ffn.0.weight")?[0], io_dim: pe[1] },
        tactile,
        action: expert("action", action_io)?,
        layers,
        heads: get("num_heads")?,
        head_dim: get("attn_head_dim")?,
        text_dim: text[1],
        freq_dim: time[1],
        eps: video_cfg.get("eps").and_then(|v| v.as_f64()).unwrap_or(1e-6),
        patch: [pe[2], pe[3], pe[4]],
        proprio_dim: proprio[1],
        history_dim,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_follow_fastwam() {
        for (ours, theirs) in [
            ("video.patch_embedding.weight", "mixtures.video.patch_embedding.weight"),
            ("video.text_embedding.fc0.weight", "mixtures.video.text_embedding.0.weight"),
            ("action.time_embedding.fc2.bias", "mixtures.action.time_embedding.2.bias"),
            ("video.time_projection.weight", "mixtures.video.time_projection.1.weight"),
            ("video.blocks.1.self_attn.norm_q.weight", "mixtures.video.blocks.1.self_attn.norm_q.weight"),
            ("video.blocks.0.ffn.fc0.weight", "mixtures.video.blocks.0.ffn.0.weight"),
            ("action.encoder.weight", "mixtures.action.action_encoder.weight"),
            ("tactile.encoder.bias", "mixtures.tactile.tactile_encoder.bias"),
            ("video.head.head.weight", "mixtures.video.head.head.weight"),
            ("proprio_encoder.weight", "proprio_encoder.weight"),
            ("history_modulation.fc0.weight", "history_modulation.0.weight"),
        ] {
            assert_eq!(reference_key(ours), theirs);
        }
    }

    #[test]
    fn shapes_without_values_match_the_drawn_tensors_and_cost_nothing_at_the_paper_preset() {
        let device = burn::tensor::Device::flex();
        let model = MotModel::new(MotConfig::tiny(), &device);
        let shapes = reference_shapes(&model);
        let drawn: BTreeMap<String, Vec<usize>> =
            reference_tensors(&model).unwrap().into_iter().map(|(k, (s, _))| (k, s)).collect();
        assert_eq!(shapes, drawn);
        // 5.6 billion parameters would take 22 GB in f32 if they were drawn.
        let paper = reference_shapes(&MotModel::new(MotConfig::paper(), &device));
        let video: usize = paper
            .iter()
            .filter(|(k, _)| k.starts_with("mixtures.video."))
            .map(|(_, s)| s.iter().product::<usize>())
            .sum();
        assert!((4_900_000_000..5_100_000_000).contains(&video), "Wan2.2-TI2V-5B's DiT has about 5.0e9: {video}");
        assert_eq!(paper["mixtures.video.blocks.29.ffn.0.weight"], vec![14336, 3072]);
    }

    #[test]
    fn tensors_load_with_fresh_keys_kept_and_every_other_gap_named() {
        let device = burn::tensor::Device::flex();
        let mut cfg = MotConfig::tiny();
        cfg.layers = 1;
        let source = MotModel::new(cfg, &device);
        let mut tensors = reference_tensors(&source).unwrap();
        let head = tensors.remove("mixtures.action.head.weight").unwrap();
        let fresh: BTreeSet<String> = ["mixtures.action.head.weight".to_string()].into();
        let target = MotModel::new(cfg, &device);
        let before = reference_tensors(&target).unwrap()["mixtures.action.head.weight"].clone();
        let loaded = load_reference_tensors(target, tensors.clone(), &fresh, "t").unwrap();
        let after = reference_tensors(&loaded).unwrap();
        assert_eq!(after["mixtures.action.head.weight"], before, "a fresh key keeps the model's value");
        assert_eq!(after["mixtures.video.patch_embedding.weight"], tensors["mixtures.video.patch_embedding.weight"]);
        assert_ne!(head, before);
        // Without the fresh list the same gap is an error; a stray key and a wrong shape too.
        let e = load_reference_tensors(MotModel::new(cfg, &device), tensors.clone(), &BTreeSet::new(), "t")
            .unwrap_err()
            .to_string();
        assert!(e.contains("missing mixtures.action.head.weight"), "{e}");
        tensors.insert("mixtures.action.extra".into(), (vec![1], vec![0.0]));
        tensors.get_mut("mixtures.video.patch_embedding.bias").unwrap().0 = vec![1, cfg.video.hidden];
        let e = load_reference_tensors(MotModel::new(cfg, &device), tensors, &fresh, "t").unwrap_err().to_string();
        assert!(e.contains("unknown key mixtures.action.extra"), "{e}");
        assert!(e.contains("mixtures.video.patch_embedding.bias: file has shape"), "{e}");
    }
}
