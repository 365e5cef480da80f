//! Writing an import folder, and reading it back where training starts from it.
//!
//! | file | content |
//! |---|---|
//! | `generator.safetensors` | the imported generator tensors under FastWAM's reference names; metadata `mot_config` (the architecture, JSON), `preset`, `fresh` (the keys the run initializes, JSON) |
//! | `vae.safetensors` | the Wan2.2 VAE encoder (`encoder.*`, `conv1.*`), if one was imported; metadata `dim` |
//! | `import.json` | [`ImportReport`]: sources, counts, every assignment and fresh key with its reason |
//!
//! The folder is written as `<out>.partial` and renamed into place; an existing `<out>` is
//! never replaced.

use std::borrow::Cow;
use std::cell::RefCell;
use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::{Path, PathBuf};

use burn::tensor::Device;
use mot_generator::config::MotConfig;
use mot_generator::model::MotModel;
use mot_generator::weights::{ReferenceTensors, load_reference_tensors};
use saf::wan_vae::{WanVaeConfig, WanVaeEncoder};
use safetensors::{Dtype, View};
use serde::Serialize;

use crate::ImportError;
use crate::plan::{ActionKind, Assignment, ImportPlan, Origin};
use crate::tensors::TensorFile;

/// The generator file of an import folder.
pub const GENERATOR_FILE: &str = "generator.safetensors";
/// The VAE encoder file of an import folder.
pub const VAE_FILE: &str = "vae.safetensors";
/// The report of an import folder.
pub const REPORT_FILE: &str = "import.json";
/// `format` metadata of the written files.
pub const FORMAT: &str = "tacwam-import-1";

/// The element type of the written tensors.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum OutDtype {
    /// float32 (what training computes in).
    F32,
    /// bfloat16 (half the size; Wan2.2's own).
    Bf16,
}

impl std::str::FromStr for OutDtype {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "f32" => Ok(Self::F32),
            "bf16" => Ok(Self::Bf16),
            other => Err(format!("dtype {other:?}: expected f32 or bf16")),
        }
    }
}

/// What [`ImportPlan::write`] wrote.
#[derive(Clone, Debug, Serialize)]
pub struct ImportReport {
    /// Format tag.
    pub format: String,
    /// The generator preset.
    pub preset: String,
    /// Its architecture.
    pub mot_config: MotConfig,
    /// Source files by role.
    pub sources: BTreeMap<String, String>,
    /// The action checkpoint's kind.
    pub action_kind: Option<ActionKind>,
    /// Written element type.
    pub dtype: OutDtype,
    /// Generator tensors written / parameters in them.
    pub generator_tensors: usize,
    /// Parameters written to the generator file.
    pub generator_parameters: usize,
    /// Parameters the training run initializes.
    pub fresh_parameters: usize,
    /// VAE encoder width, tensors and parameters, if imported.
    pub vae: Option<(usize, usize, usize)>,
    /// Source groups deliberately not used.
    pub skipped: Vec<String>,
    /// Every generator tensor and where it came from (or why it is fresh).
    pub generator: Vec<Assignment>,
    /// Every VAE tensor and its source.
    pub vae_tensors: Vec<Assignment>,
}

/// A tensor read from its source when the safetensors writer asks for its bytes, so the
/// import never holds more than one tensor in memory. A read error is kept and reported after
/// the write (the writer's interface cannot fail).
struct Lazy<'a> {
    file: &'a TensorFile,
    key: &'a str,
    shape: &'a [usize],
    dtype: OutDtype,
    error: &'a RefCell<Option<ImportError>>,
}

impl View for Lazy<'_> {
    fn dtype(&self) -> Dtype {
        match self.dtype {
            OutDtype::F32 => Dtype::F32,
            OutDtype::Bf16 => Dtype::BF16,
        }
    }

    fn shape(&self) -> &[usize] {
        self.shape
    }

    fn data(&self) -> Cow<'_, [u8]> {
        let values = match self.file.read_f32(self.key) {
            Ok(v) => v,
            Err(e) => {
                self.error.borrow_mut().get_or_insert(e);
                vec![0.0; self.shape.iter().product()]
            }
        };
        Cow::Owned(match self.dtype {
            OutDtype::F32 => values.iter().flat_map(|v| v.to_le_bytes()).collect(),
            OutDtype::Bf16 => values.iter().flat_map(|v| half::bf16::from_f32(*v).to_le_bytes()).collect(),
        })
    }

    fn data_len(&self) -> usize {
        self.shape.iter().product::<usize>()
            * match self.dtype {
                OutDtype::F32 => 4,
                OutDtype::Bf16 => 2,
            }
    }
}

fn write_file(
    plan: &ImportPlan,
    assignments: &[Assignment],
    metadata: HashMap<String, String>,
    dtype: OutDtype,
    path: &Path,
) -> Result<(), ImportError> {
    let error = RefCell::new(None);
    let views: Vec<(&str, Lazy<'_>)> = assignments
        .iter()
        .filter_map(|a| match &a.origin {
            Origin::Source { role, key, .. } => {
                Some((a.target.as_str(), Lazy { file: &plan.files[role], key, shape: &a.shape, dtype, error: &error }))
            }
            Origin::Fresh(_) | Origin::Missing => None,
        })
        .collect();
    safetensors::serialize_to_file(views, Some(metadata), path)
        .map_err(|source| ImportError::Write { path: path.into(), source })?;
    match error.into_inner() {
        Some(e) => Err(e),
        None => Ok(()),
    }
}

impl ImportPlan {
    /// Writes the import folder `out` (refused if the plan has problems or `out` exists).
    pub fn write(&self, out: &Path, dtype: OutDtype) -> Result<ImportReport, ImportError> {
        self.check()?;
        if out.exists() {
            return Err(ImportError::Exists(out.into()));
        }
        let partial = PathBuf::from(format!("{}.partial", out.display()));
        if partial.exists() {
            std::fs::remove_dir_all(&partial).map_err(crate::io(&partial, "removing a stale partial import"))?;
        }
        std::fs::create_dir_all(&partial).map_err(crate::io(&partial, "creating"))?;
        let result = self.write_into(&partial, dtype);
        match result {
            Ok(report) => {
                std::fs::rename(&partial, out).map_err(crate::io(out, "renaming the finished import into place"))?;
                Ok(report)
            }
            Err(e) => {
                let _ = std::fs::remove_dir_all(&partial);
                Err(e)
            }
        }
    }

    fn write_into(&self, dir: &Path, dtype: OutDtype) -> Result<ImportReport, ImportError> {
        let fresh: Vec<&str> = self.fresh().into_iter().map(|(k, _, _)| k).collect();
        let sources: BTreeMap<String, String> =
            self.files.iter().map(|(r, f)| (format!("{r:?}").to_lowercase(), f.origin.display().to_string())).collect();
        let mut meta = HashMap::new();
        meta.insert("format".to_string(), FORMAT.to_string());
        meta.insert("preset".to_string(), self.preset.clone());
        meta.insert("mot_config".to_string(), json(&self.config));
        meta.insert("fresh".to_string(), json(&fresh[..]));
        meta.insert("sources".to_string(), json(&sources));
        write_file(self, &self.generator, meta, dtype, &dir.join(GENERATOR_FILE))?;
        let mut vae = None;
        if let Some((cfg, assignments)) = &self.vae {
            let mut meta = HashMap::new();
            meta.insert("format".to_string(), FORMAT.to_string());
            meta.insert("dim".to_string(), cfg.dim.to_string());
            write_file(self, assignments, meta, dtype, &dir.join(VAE_FILE))?;
            let params = assignments.iter().map(|a| a.shape.iter().product::<usize>()).sum();
            vae = Some((cfg.dim, assignments.len(), params));
        }
        let numel = |a: &Assignment| a.shape.iter().product::<usize>();
        let imported: Vec<&Assignment> =
            self.generator.iter().filter(|a| matches!(a.origin, Origin::Source { .. })).collect();
        let report = ImportReport {
            format: FORMAT.into(),
            preset: self.preset.clone(),
            mot_config: self.config,
            sources,
            action_kind: self.action_kind,
            dtype,
            generator_tensors: imported.len(),
            generator_parameters: imported.iter().map(|a| numel(a)).sum(),
            fresh_parameters: self.generator.iter().filter(|a| matches!(a.origin, Origin::Fresh(_))).map(numel).sum(),
            vae,
            skipped: self.skipped.clone(),
            generator: self.generator.clone(),
            vae_tensors: self.vae.as_ref().map(|(_, v)| v.clone()).unwrap_or_default(),
        };
        let text = serde_json::to_string_pretty(&report).map_err(|e| ImportError::Usage(e.to_string()))?;
        let path = dir.join(REPORT_FILE);
        std::fs::write(&path, text + "\n").map_err(crate::io(&path, "writing"))?;
        Ok(report)
    }
}

/// Compact JSON of a value that serializes infallibly (configs, key lists, string maps).
fn json<T: Serialize + ?Sized>(v: &T) -> String {
    serde_json::to_string(v).unwrap_or_default()
}

/// Whether `path` is an import folder (it holds [`GENERATOR_FILE`]).
pub fn is_import(path: &Path) -> bool {
    path.join(GENERATOR_FILE).is_file()
}

/// The generator of an import folder, as training starts from it.
#[derive(Debug)]
pub struct ImportedGenerator {
    /// The folder.
    pub dir: PathBuf,
    /// The preset named at import.
    pub preset: String,
    /// The architecture it was imported for.
    pub config: MotConfig,
    /// The keys the run initializes.
    pub fresh: BTreeSet<String>,
    file: TensorFile,
}

impl ImportedGenerator {
    /// Opens `dir`'s generator file and reads its architecture and fresh keys.
    pub fn open(dir: &Path) -> Result<Self, ImportError> {
        let path = dir.join(GENERATOR_FILE);
        let file = TensorFile::open(&path)?;
        let format = |detail: String| ImportError::Format { path: path.clone(), detail };
        let meta = |k: &str| {
            file.metadata.get(k).ok_or_else(|| format(format!("no {k} metadata (not written by import-weights)")))
        };
        if meta("format")? != FORMAT {
            return Err(format(format!("format {:?}, expected {FORMAT}", meta("format")?)));
        }
        let config: MotConfig =
            serde_json::from_str(meta("mot_config")?).map_err(|e| format(format!("mot_config: {e}")))?;
        let fresh: BTreeSet<String> =
            serde_json::from_str(meta("fresh")?).map_err(|e| format(format!("fresh: {e}")))?;
        Ok(Self { dir: dir.into(), preset: meta("preset")?.clone(), config, fresh, file })
    }

    /// The differences between the imported architecture and `want`, one line per field
    /// (empty: the same). A `want` without the tactile expert ignores the imported one.
    pub fn differences(&self, want: &MotConfig) -> Vec<String> {
        let mut have = self.config;
        if want.tactile.is_none() {
            have.tactile = None;
        }
        let a = serde_json::to_value(have).unwrap_or_default();
        let b = serde_json::to_value(want).unwrap_or_default();
        let (Some(a), Some(b)) = (a.as_object(), b.as_object()) else { return vec!["unreadable".into()] };
        a.iter()
            .filter(|(k, v)| b.get(*k) != Some(v))
            .map(|(k, v)| format!("{k}: imported {v}, the run builds {}", b.get(k).cloned().unwrap_or_default()))
            .collect()
    }

    /// Loads the imported tensors into `model` (its architecture must be the imported one,
    /// less the tactile expert for variants without touch); the fresh keys keep `model`'s
    /// seeded values. Strict otherwise: a missing, unknown or mis-shaped key is named.
    pub fn load_into(&self, model: MotModel) -> Result<MotModel, ImportError> {
        let want = *model.config();
        let diff = self.differences(&want);
        if !diff.is_empty() {
            return Err(ImportError::Format {
                path: self.dir.join(GENERATOR_FILE),
                detail: format!("imported for another generator:\n  {}", diff.join("\n  ")),
            });
        }
        let keep = |k: &str| want.tactile.is_some() || !k.starts_with("mixtures.tactile.");
        let mut tensors = ReferenceTensors::new();
        for (k, e) in self.file.iter().filter(|(k, _)| keep(k)) {
            tensors.insert(k.to_string(), (e.shape.clone(), self.file.read_f32(k)?));
        }
        let fresh: BTreeSet<String> = self.fresh.iter().filter(|k| keep(k)).cloned().collect();
        let source = self.dir.join(GENERATOR_FILE).display().to_string();
        Ok(load_reference_tensors(model, tensors, &fresh, &source)?)
    }
}

/// The Wan2.2 VAE encoder of an import folder, if it holds one.
pub fn imported_vae(dir: &Path, device: &Device) -> Result<Option<WanVaeEncoder>, ImportError> {
    let path = dir.join(VAE_FILE);
    if !path.is_file() {
        return Ok(None);
    }
    let file = TensorFile::open(&path)?;
    let dim: usize = file
        .metadata
        .get("dim")
        .and_then(|d| d.parse().ok())
        .ok_or_else(|| ImportError::Format { path: path.clone(), detail: "no dim metadata".into() })?;
    let bytes = std::fs::read(&path).map_err(crate::io(&path, "reading"))?;
    Ok(Some(WanVaeEncoder::from_safetensors(
        &WanVaeConfig::with_width(dim),
        &bytes,
        &path.display().to_string(),
        device,
    )?))
}
