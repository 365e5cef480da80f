//! The mapping from published checkpoints to this project's generator and encoder: which
//! target tensor comes from which source tensor, which parts the training run initializes
//! afresh (and why), and every missing, unexpected or mis-shaped key.
//!
//! | target (reference names) | source |
//! |---|---|
//! | `mixtures.video.K` | Wan2.2-TI2V-5B DiT `K` (or a FastWAM run's `mixtures.video.K`) |
//! | `mixtures.action.K` | ActionDiT `K`; from a FastWAM backbone payload without `action_encoder.*` and `head.*`, which stay fresh as FastWAM keeps them |
//! | `mixtures.tactile.K` | the same action source `K`, except `tactile_encoder.*` and `head.*` (128-D in and out): fresh; all fresh where the tactile widths differ from the action expert's |
//! | `proprio_encoder.*` | a FastWAM run's `proprio_encoder.*`, else fresh |
//! | `history_modulation.*` | always fresh (TacWAM's own) |
//! | VAE `encoder.*`, `conv1.*` | Wan2.2 VAE `encoder.*`, `conv1.*` (`decoder.*` and `conv2.*` skipped) |

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use burn::store::pytorch_reader::{PickleValue, PytorchReader};
use burn::tensor::Device;
use mot_generator::config::MotConfig;
use mot_generator::model::MotModel;
use mot_generator::weights::reference_shapes;
use saf::wan_vae::WanVaeConfig;
use serde::Serialize;

use crate::ImportError;
use crate::tensors::{Container, DType, TensorFile};

/// The checkpoints to import; any of them may be absent (its parts are then fresh).
#[derive(Clone, Debug, Default)]
pub struct Sources {
    /// A Wan2.2-TI2V-5B DiT: its folder, index json or one safetensors file.
    pub dit: Option<PathBuf>,
    /// A FastWAM ActionDiT backbone (`scripts/preprocess_action_dit_backbone.py`'s `.pt`), an
    /// ActionDiT state dict, or a FastWAM run (`step_*.pt` with `mot` and `proprio_encoder`,
    /// or safetensors under `mixtures.*`).
    pub action: Option<PathBuf>,
    /// A Wan2.2 VAE (`Wan2.2_VAE.pth` or a safetensors conversion).
    pub vae: Option<PathBuf>,
}

/// Which checkpoint a source is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    /// The video DiT.
    Dit,
    /// The action checkpoint.
    Action,
    /// The VAE.
    Vae,
}

impl Role {
    fn name(self) -> &'static str {
        match self {
            Self::Dit => "dit",
            Self::Action => "action",
            Self::Vae => "vae",
        }
    }
}

/// What kind of action checkpoint was found.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ActionKind {
    /// FastWAM's preprocessed backbone payload (`backbone_state_dict`, `meta`, `policy`).
    ActionDitBackbone,
    /// A whole ActionDiT state dict (`action_encoder.*`, `blocks.*`, `head.*`).
    ActionDit,
    /// A FastWAM run: `mixtures.video.*`, `mixtures.action.*`, `proprio_encoder.*`.
    FastWam,
}

impl ActionKind {
    fn describe(self) -> &'static str {
        match self {
            Self::ActionDitBackbone => "FastWAM ActionDiT backbone",
            Self::ActionDit => "ActionDiT state dict",
            Self::FastWam => "FastWAM checkpoint",
        }
    }
}

/// Where one target tensor comes from.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Origin {
    /// A source tensor.
    Source {
        /// Which checkpoint.
        role: Role,
        /// Its name there.
        key: String,
        /// Its stored type.
        dtype: String,
    },
    /// Initialized by the training run (seeded, like every fresh parameter); the reason.
    Fresh(String),
    /// Should come from a source that lacks it (a problem; the import is refused).
    Missing,
}

/// One target tensor.
#[derive(Clone, Debug, Serialize)]
pub struct Assignment {
    /// Reference name in the written file.
    pub target: String,
    /// Reference shape.
    pub shape: Vec<usize>,
    /// Where its values come from.
    pub origin: Origin,
}

/// The whole import, checked but not written.
#[derive(Debug)]
pub struct ImportPlan {
    /// Name of the generator preset imported into.
    pub preset: String,
    /// Its architecture.
    pub config: MotConfig,
    /// What the action checkpoint is, if one was given.
    pub action_kind: Option<ActionKind>,
    /// Every generator tensor, sorted by name.
    pub generator: Vec<Assignment>,
    /// The VAE encoder's width and tensors, if a VAE was given.
    pub vae: Option<(WanVaeConfig, Vec<Assignment>)>,
    /// Source tensors deliberately not used, one line per group.
    pub skipped: Vec<String>,
    /// Every missing, unexpected or mis-shaped key; the import is refused unless empty.
    pub problems: Vec<String>,
    pub(crate) files: BTreeMap<Role, TensorFile>,
}

fn starts_any(key: &str, prefixes: &[&str]) -> bool {
    prefixes.iter().any(|p| key.starts_with(p))
}

enum Lookup {
    Key(Role, String),
    Fresh(String),
}

impl ImportPlan {
    /// Maps `sources` onto the generator `config` (named `preset` in reports) and checks every
    /// key. I/O and format errors are returned at once; key problems are collected in
    /// [`ImportPlan::problems`] so that a dry run can list them all.
    pub fn new(sources: &Sources, preset: &str, config: MotConfig) -> Result<Self, ImportError> {
        if sources.dit.is_none() && sources.action.is_none() && sources.vae.is_none() {
            return Err(ImportError::Usage("nothing to import: name a DiT, an action checkpoint or a VAE".into()));
        }
        config.validate().map_err(|e| ImportError::Usage(format!("the {preset} generator: {e}")))?;
        let mut files = BTreeMap::new();
        let mut problems = Vec::new();
        let mut skipped = Vec::new();
        if let Some(p) = &sources.dit {
            let f = TensorFile::open(p)?;
            if f.has_prefix("condition_embedder.") || f.keys().any(|k| k.contains(".attn1.")) {
                problems.push(format!(
                    "{}: the diffusers layout (Wan-AI/Wan2.2-TI2V-5B-Diffusers); import the original Wan-AI/Wan2.2-TI2V-5B files (diffusion_pytorch_model-*.safetensors)",
                    p.display()
                ));
            }
            problems.extend(check_dit_config(p, &config));
            files.insert(Role::Dit, f);
        }
        let mut action_kind = None;
        if let Some(p) = &sources.action {
            let f = TensorFile::open(p)?;
            let (kind, f) = if f.has_prefix("backbone_state_dict.") {
                problems.extend(check_backbone_meta(p, &f, &config));
                (
                    ActionKind::ActionDitBackbone,
                    f.renamed(|k| k.strip_prefix("backbone_state_dict.").map(str::to_string)),
                )
            } else if f.has_prefix("mot.mixtures.") {
                let g = f.renamed(|k| Some(k.strip_prefix("mot.").unwrap_or(k).to_string()));
                (ActionKind::FastWam, g)
            } else if f.has_prefix("mixtures.") {
                (ActionKind::FastWam, f)
            } else {
                (ActionKind::ActionDit, f)
            };
            action_kind = Some(kind);
            files.insert(Role::Action, f);
        }
        let device = Device::flex();
        let targets = reference_shapes(&MotModel::new(config, &device));
        let mut plan = Self {
            preset: preset.into(),
            config,
            action_kind,
            generator: Vec::new(),
            vae: None,
            skipped: Vec::new(),
            problems: Vec::new(),
            files,
        };
        let mut used: BTreeMap<Role, BTreeSet<String>> = BTreeMap::new();
        for (target, shape) in targets {
            let origin = match plan.lookup(&target) {
                Lookup::Fresh(why) => Origin::Fresh(why),
                Lookup::Key(role, key) => {
                    let file = &plan.files[&role];
                    match file.get(&key) {
                        None => {
                            problems.push(format!("missing {}:{key} (shape {shape:?}) for {target}", role.name()));
                            Origin::Missing
                        }
                        Some(e) => {
                            used.entry(role).or_default().insert(key.clone());
                            if e.shape != shape {
                                problems.push(format!(
                                    "{}:{key}: shape {:?}, the {preset} generator's {target} needs {shape:?}",
                                    role.name(),
                                    e.shape
                                ));
                            }
                            if e.dtype == DType::Other {
                                problems.push(format!("{}:{key}: not a float tensor", role.name()));
                            }
                            Origin::Source { role, key, dtype: e.dtype.name().into() }
                        }
                    }
                }
            };
            plan.generator.push(Assignment { target, shape, origin });
        }
        // Source tensors nothing took.
        for (role, file) in &plan.files {
            let none = BTreeSet::new();
            let taken = used.get(role).unwrap_or(&none);
            // A FastWAM run's video expert is not a problem when a DiT replaces it.
            let replaced = |k: &str| {
                *role == Role::Action && k.starts_with("mixtures.video.") && plan.files.contains_key(&Role::Dit)
            };
            let (video_replaced, unexpected): (Vec<&str>, Vec<&str>) =
                file.keys().filter(|k| !taken.contains(*k)).partition(|k| replaced(k));
            if !video_replaced.is_empty() {
                skipped.push(format!(
                    "action: {} tensors of the FastWAM checkpoint's video expert (mixtures.video.*): the DiT given replaces them",
                    video_replaced.len()
                ));
            }
            for k in unexpected {
                problems.push(format!("unexpected {}:{k}: nothing in the {preset} generator takes it", role.name()));
            }
        }
        if let Some(p) = &sources.vae {
            let (vae, vae_skipped) = plan_vae(p, &mut problems, &mut plan.files)?;
            plan.vae = Some(vae);
            skipped.extend(vae_skipped);
        }
        plan.problems = problems;
        plan.skipped = skipped;
        Ok(plan)
    }

    fn lookup(&self, target: &str) -> Lookup {
        let action = self.files.get(&Role::Action).map(|_| self.action_kind.unwrap_or(ActionKind::ActionDit));
        if let Some(k) = target.strip_prefix("mixtures.video.") {
            if self.files.contains_key(&Role::Dit) {
                return Lookup::Key(Role::Dit, k.into());
            }
            if action == Some(ActionKind::FastWam) && self.files[&Role::Action].has_prefix("mixtures.video.") {
                return Lookup::Key(Role::Action, target.into());
            }
            return Lookup::Fresh("no video DiT given".into());
        }
        let action_key = |k: &str| -> Lookup {
            match action {
                None => Lookup::Fresh("no action checkpoint given".into()),
                Some(ActionKind::FastWam) => Lookup::Key(Role::Action, format!("mixtures.action.{k}")),
                Some(ActionKind::ActionDitBackbone) if starts_any(k, &["action_encoder.", "head."]) => Lookup::Fresh(
                    "an ActionDiT backbone leaves the action encoder and head to the run (FastWAM's own rule)".into(),
                ),
                Some(_) => Lookup::Key(Role::Action, k.into()),
            }
        };
        if let Some(k) = target.strip_prefix("mixtures.action.") {
            return action_key(k);
        }
        if let Some(k) = target.strip_prefix("mixtures.tactile.") {
            if starts_any(k, &["tactile_encoder.", "head."]) {
                return Lookup::Fresh(
                    "the tactile expert reads and writes 128-D latents, not actions: its encoder and head start fresh"
                        .into(),
                );
            }
            if let Some(t) = self.config.tactile
                && (t.hidden, t.ffn) != (self.config.action.hidden, self.config.action.ffn)
            {
                return Lookup::Fresh(format!(
                    "the tactile expert's widths ({} / {}) differ from the action expert's ({} / {}): nothing to copy",
                    t.hidden, t.ffn, self.config.action.hidden, self.config.action.ffn
                ));
            }
            return match action_key(k) {
                Lookup::Key(role, key) => Lookup::Key(role, key),
                Lookup::Fresh(why) => Lookup::Fresh(format!("tactile expert from the action weights: {why}")),
            };
        }
        if target.starts_with("proprio_encoder.") {
            if action == Some(ActionKind::FastWam) && self.files[&Role::Action].get(target).is_some() {
                return Lookup::Key(Role::Action, target.into());
            }
            return Lookup::Fresh("no FastWAM proprio encoder given".into());
        }
        if target.starts_with("history_modulation.") {
            return Lookup::Fresh("TacWAM's own (history context to the tactile modulation)".into());
        }
        Lookup::Fresh("not in any published checkpoint".into())
    }

    /// The target keys the training run initializes, with why.
    pub fn fresh(&self) -> Vec<(&str, &[usize], &str)> {
        self.generator
            .iter()
            .filter_map(|a| match &a.origin {
                Origin::Fresh(why) => Some((a.target.as_str(), a.shape.as_slice(), why.as_str())),
                Origin::Source { .. } | Origin::Missing => None,
            })
            .collect()
    }

    /// The problems as an error, if there are any.
    pub fn check(&self) -> Result<(), ImportError> {
        match self.problems.is_empty() {
            true => Ok(()),
            false => Err(ImportError::Mismatch { preset: self.preset.clone(), problems: self.problems.clone() }),
        }
    }

    /// The dry run's report: per part, tensors and parameters and their source; the mapping
    /// with block indices folded; the fresh keys; what was skipped; the problems.
    pub fn summary(&self) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        let c = &self.config;
        let tactile = c.tactile.map_or("none".to_string(), |t| format!("{}/{}", t.hidden, t.ffn));
        let _ = writeln!(
            s,
            "generator preset {}: video {}/{}, action {}/{}, tactile {tactile}, {} layers, {} heads x {}, text {}",
            self.preset,
            c.video.hidden,
            c.video.ffn,
            c.action.hidden,
            c.action.ffn,
            c.layers,
            c.heads,
            c.head_dim,
            c.text_dim
        );
        for (role, f) in &self.files {
            let container = match f.container {
                Container::Safetensors => "safetensors".to_string(),
                Container::Sharded { shards } => format!("safetensors in {shards} shards"),
                Container::Pytorch => "PyTorch pickle".to_string(),
            };
            let kind = match role {
                Role::Action => self.action_kind.map_or("", |k| k.describe()),
                Role::Dit => "Wan2.2 DiT",
                Role::Vae => "Wan2.2 VAE",
            };
            let _ =
                writeln!(s, "  {:<7} {} ({kind}, {container}, {} tensors)", role.name(), f.origin.display(), f.len());
        }
        let _ = writeln!(s, "\n{:<22} {:>8} {:>15} {:>15}  from", "part", "tensors", "parameters", "fresh params");
        let part = |t: &str| -> String {
            let mut it = t.split('.');
            match it.next() {
                Some("mixtures") => format!("mixtures.{}", it.next().unwrap_or("")),
                Some(p) => p.to_string(),
                None => String::new(),
            }
        };
        let mut rows: BTreeMap<String, (usize, usize, usize, BTreeSet<String>)> = BTreeMap::new();
        let all = self
            .generator
            .iter()
            .map(|a| (part(&a.target), a))
            .chain(self.vae.iter().flat_map(|(_, v)| v.iter().map(|a| ("vae encoder".to_string(), a))));
        for (p, a) in all {
            let r = rows.entry(p).or_default();
            let n: usize = a.shape.iter().product();
            r.0 += 1;
            r.1 += n;
            match &a.origin {
                Origin::Fresh(_) => {
                    r.2 += n;
                    r.3.insert("fresh".into());
                }
                Origin::Source { role, dtype, .. } => {
                    r.3.insert(format!("{} ({dtype})", role.name()));
                }
                Origin::Missing => {
                    r.3.insert("MISSING".into());
                }
            }
        }
        let (mut total, mut total_fresh) = (0, 0);
        for (p, (t, n, f, from)) in &rows {
            let from: Vec<&str> = from.iter().map(String::as_str).collect();
            let _ = writeln!(s, "{p:<22} {t:>8} {n:>15} {f:>15}  {}", from.join(", "));
            if p != "vae encoder" {
                total += n;
                total_fresh += f;
            }
        }
        let _ = writeln!(s, "{:<22} {:>8} {total:>15} {total_fresh:>15}", "generator total", self.generator.len());
        let _ = writeln!(s, "\nmapping (block indices folded):");
        let lines = self.generator.iter().chain(self.vae.iter().flat_map(|(_, v)| v.iter())).map(|a| {
            let from = match &a.origin {
                Origin::Source { role, key, dtype } => format!("{}:{} {dtype}", role.name(), key),
                Origin::Fresh(_) => "fresh".into(),
                Origin::Missing => "MISSING".into(),
            };
            (a.target.clone(), from, a.shape.clone())
        });
        for line in fold_blocks(lines) {
            let _ = writeln!(s, "  {line}");
        }
        let fresh = self.fresh();
        if !fresh.is_empty() {
            let _ = writeln!(s, "\nfresh (the training run initializes these):");
            let mut reasons: BTreeMap<&str, Vec<&str>> = BTreeMap::new();
            for (k, _, why) in &fresh {
                reasons.entry(why).or_default().push(k);
            }
            for (why, keys) in reasons {
                let _ = writeln!(s, "  {} tensors: {why}", keys.len());
            }
        }
        for k in &self.skipped {
            let _ = writeln!(s, "skipped: {k}");
        }
        if self.problems.is_empty() {
            let _ = writeln!(s, "\nno problems: every key maps");
        } else {
            let _ = writeln!(s, "\n{} problems:", self.problems.len());
            for p in &self.problems {
                let _ = writeln!(s, "  {p}");
            }
        }
        s
    }
}

/// `(target, from, shape)` lines with `blocks.<n>.` folded to `blocks.{a..b}.` where the rest
/// of the line is the same for a run of consecutive blocks.
fn fold_blocks(lines: impl Iterator<Item = (String, String, Vec<usize>)>) -> Vec<String> {
    let block = |s: &str| -> Option<(String, usize)> {
        let i = s.find("blocks.")? + "blocks.".len();
        let rest = &s[i..];
        let j = rest.find('.')?;
        let n: usize = rest[..j].parse().ok()?;
        Some((format!("{}{{}}{}", &s[..i], &rest[j..]), n))
    };
    let mut groups: BTreeMap<(String, String, Vec<usize>), Vec<usize>> = BTreeMap::new();
    let mut order = Vec::new();
    for (t, f, shape) in lines {
        let (tp, n) = block(&t).unwrap_or((t.clone(), usize::MAX));
        let fp = block(&f).map_or(f.clone(), |(p, _)| p);
        let key = (tp, fp, shape);
        if !groups.contains_key(&key) {
            order.push(key.clone());
        }
        groups.entry(key).or_default().push(n);
    }
    order
        .into_iter()
        .map(|key| {
            let ns = &groups[&key];
            let range = match (ns.iter().min(), ns.iter().max()) {
                (Some(&a), Some(&b)) if a != usize::MAX => format!("{a}..{b}"),
                _ => String::new(),
            };
            let (t, f, shape) = key;
            let fill = |p: &str| p.replace("{}", &format!("{{{range}}}"));
            format!("{} <- {} {shape:?}", fill(&t), fill(&f))
        })
        .collect()
}

/// The VAE's assignments: `encoder.*` and `conv1.*` under their own names (a `model.` or
/// `model_state.` wrapper removed), checked against the Wan2.2 VAE encoder of the width the
/// file has.
type VaePlan = ((WanVaeConfig, Vec<Assignment>), Vec<String>);

fn plan_vae(
    path: &Path,
    problems: &mut Vec<String>,
    files: &mut BTreeMap<Role, TensorFile>,
) -> Result<VaePlan, ImportError> {
    let mut f = TensorFile::open(path)?;
    for wrapper in ["model.", "model_state.", "state_dict."] {
        if f.has_prefix(&format!("{wrapper}encoder.")) {
            f = f.renamed(|k| k.strip_prefix(wrapper).map(str::to_string));
        }
    }
    let Some(dim) = f.get("encoder.conv1.weight").map(|e| e.shape[0]) else {
        return Err(ImportError::Format {
            path: path.into(),
            detail: "no encoder.conv1.weight: not a Wan2.2 VAE state dict".into(),
        });
    };
    let config = WanVaeConfig::with_width(dim);
    let expected: BTreeMap<String, Vec<usize>> = config.weight_shapes().into_iter().collect();
    let mut assignments = Vec::new();
    for (k, shape) in &expected {
        match f.get(k) {
            None => problems.push(format!("missing vae:{k} (shape {shape:?})")),
            Some(e) => {
                if &e.shape != shape {
                    problems.push(format!("vae:{k}: shape {:?}, the width-{dim} encoder needs {shape:?}", e.shape));
                }
                assignments.push(Assignment {
                    target: k.clone(),
                    shape: shape.clone(),
                    origin: Origin::Source { role: Role::Vae, key: k.clone(), dtype: e.dtype.name().into() },
                });
            }
        }
    }
    let mut decoder = 0;
    for k in f.keys() {
        if expected.contains_key(k) {
            continue;
        }
        if k.starts_with("decoder.") || k.starts_with("conv2.") {
            decoder += 1;
        } else {
            problems.push(format!("unexpected vae:{k}: not part of the Wan2.2 VAE"));
        }
    }
    let skipped = match decoder {
        0 => Vec::new(),
        n => vec![format!("vae: {n} decoder-side tensors (decoder.*, conv2.*): encoding needs the encoder only")],
    };
    files.insert(Role::Vae, f);
    Ok(((config, assignments), skipped))
}

/// The DiT's `config.json` (Wan's own, beside the shards), checked against `config` where it
/// says something shapes cannot (heads, eps).
fn check_dit_config(path: &Path, config: &MotConfig) -> Vec<String> {
    let folder = if path.is_dir() { path } else { path.parent().unwrap_or(Path::new(".")) };
    let file = folder.join("config.json");
    let Ok(text) = std::fs::read_to_string(&file) else { return Vec::new() };
    let Ok(json) = serde_json::from_str::<serde_json::Value>(&text) else {
        return vec![format!("{}: not json", file.display())];
    };
    let mut problems = Vec::new();
    let int = |k: &str| json.get(k).and_then(|v| v.as_u64()).map(|v| v as usize);
    let checks = [
        ("dim", config.video.hidden),
        ("ffn_dim", config.video.ffn),
        ("num_heads", config.heads),
        ("num_layers", config.layers),
        ("freq_dim", config.freq_dim),
        ("in_dim", config.video.io_dim),
        ("out_dim", config.video.io_dim),
        ("text_dim", config.text_dim),
    ];
    for (k, want) in checks {
        if let Some(got) = int(k)
            && got != want
        {
            problems.push(format!("{}: {k} = {got}, the generator has {want}", file.display()));
        }
    }
    if let (Some(dim), Some(heads)) = (int("dim"), int("num_heads"))
        && heads > 0
        && dim / heads != config.head_dim
    {
        problems.push(format!(
            "{}: head width {} (dim / num_heads), the generator has {}",
            file.display(),
            dim / heads,
            config.head_dim
        ));
    }
    if let Some(eps) = json.get("eps").and_then(|v| v.as_f64())
        && (eps - config.eps).abs() > 1e-12
    {
        problems.push(format!("{}: eps = {eps}, the generator has {}", file.display(), config.eps));
    }
    problems
}

/// A backbone payload's `meta` (hidden_dim, ffn_dim, num_layers, num_heads, attn_head_dim,
/// text_dim, freq_dim, eps), checked against the action expert as FastWAM checks it.
fn check_backbone_meta(path: &Path, file: &TensorFile, config: &MotConfig) -> Vec<String> {
    if file.container != Container::Pytorch {
        return Vec::new();
    }
    let Ok(PickleValue::Dict(meta)) = PytorchReader::read_pickle_data(path, Some("meta")) else {
        return vec![format!("{}: a backbone payload without a readable meta dict", path.display())];
    };
    let want: [(&str, f64); 8] = [
        ("hidden_dim", config.action.hidden as f64),
        ("ffn_dim", config.action.ffn as f64),
        ("num_layers", config.layers as f64),
        ("num_heads", config.heads as f64),
        ("attn_head_dim", config.head_dim as f64),
        ("text_dim", config.text_dim as f64),
        ("freq_dim", config.freq_dim as f64),
        ("eps", config.eps),
    ];
    let mut problems = Vec::new();
    for (k, w) in want {
        let got = match meta.get(k) {
            Some(PickleValue::Int(i)) => Some(*i as f64),
            Some(PickleValue::Float(f)) => Some(*f),
            _ => None,
        };
        match got {
            None => problems.push(format!("{}: meta.{k} missing", path.display())),
            Some(g) if (g - w).abs() > 1e-12 => {
                problems.push(format!("{}: meta.{k} = {g}, the generator's action expert has {w}", path.display()))
            }
            Some(_) => {}
        }
    }
    problems
}
