//! Tensors of a foreign checkpoint, read lazily: a safetensors file, a sharded safetensors
//! checkpoint (`*.safetensors.index.json` and its shards, as Hugging Face and Wan2.2 ship
//! them), or a PyTorch `.pt` / `.pth` file (through burn-store's PyTorch reader). Opening reads
//! the headers only; [`TensorFile::read_f32`] reads one tensor's bytes, so a 5-billion-parameter
//! checkpoint is mapped and checked without loading it.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

use burn::store::pytorch_reader::{self, PytorchReader};
use safetensors::Dtype;

use crate::ImportError;

/// The element type of a stored tensor.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum DType {
    /// float64.
    F64,
    /// float32.
    F32,
    /// IEEE half.
    F16,
    /// bfloat16.
    BF16,
    /// Anything else (integers, booleans, 8-bit floats): not readable as weights.
    Other,
}

impl DType {
    /// `f32`, `bf16`, ...
    pub fn name(self) -> &'static str {
        match self {
            Self::F64 => "f64",
            Self::F32 => "f32",
            Self::F16 => "f16",
            Self::BF16 => "bf16",
            Self::Other => "non-float",
        }
    }

    fn of_safetensors(d: Dtype) -> Self {
        match d {
            Dtype::F64 => Self::F64,
            Dtype::F32 => Self::F32,
            Dtype::F16 => Self::F16,
            Dtype::BF16 => Self::BF16,
            _ => Self::Other,
        }
    }

    fn of_pytorch(d: pytorch_reader::DType) -> Self {
        use pytorch_reader::DType as P;
        match d {
            P::F64 => Self::F64,
            P::F32 => Self::F32,
            P::F16 => Self::F16,
            P::BF16 => Self::BF16,
            P::I64 | P::I32 | P::I16 | P::I8 | P::U64 | P::U32 | P::U16 | P::U8 | P::Bool => Self::Other,
        }
    }
}

/// Little-endian bytes of `dtype` as f32 (`None` for non-float types).
pub fn to_f32(dtype: DType, bytes: &[u8]) -> Option<Vec<f32>> {
    let d = match dtype {
        DType::F64 => Dtype::F64,
        DType::F32 => Dtype::F32,
        DType::F16 => Dtype::F16,
        DType::BF16 => Dtype::BF16,
        DType::Other => return None,
    };
    mot_generator::weights::float_values(d, bytes)
}

/// How the checkpoint is stored.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Container {
    /// One `.safetensors` file.
    Safetensors,
    /// An index json naming its shards.
    Sharded {
        /// Number of shard files.
        shards: usize,
    },
    /// A PyTorch pickle (`torch.save`).
    Pytorch,
}

#[derive(Clone)]
enum Backing {
    /// Bytes `start .. start + len` of a safetensors file.
    Range { file: PathBuf, start: u64, len: usize },
    /// A tensor of a PyTorch file.
    Torch(pytorch_reader::Tensor),
}

/// One stored tensor.
#[derive(Clone)]
pub struct Entry {
    /// Extents, outermost first.
    pub shape: Vec<usize>,
    /// Element type.
    pub dtype: DType,
    backing: Backing,
}

impl Entry {
    /// Number of elements.
    pub fn numel(&self) -> usize {
        self.shape.iter().product()
    }
}

impl std::fmt::Debug for Entry {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Entry").field("shape", &self.shape).field("dtype", &self.dtype).finish()
    }
}

/// A checkpoint's tensors by name, not yet read.
#[derive(Clone, Debug)]
pub struct TensorFile {
    /// The path given to [`TensorFile::open`].
    pub origin: PathBuf,
    /// How it is stored.
    pub container: Container,
    /// The safetensors `__metadata__` (of every shard, merged); empty for PyTorch files.
    pub metadata: BTreeMap<String, String>,
    entries: BTreeMap<String, Entry>,
}

/// The longest safetensors header read (the format's own limit).
const MAX_HEADER: u64 = 100_000_000;

impl TensorFile {
    /// Opens a `.safetensors` file, a `*.safetensors.index.json` with its shards, a folder
    /// holding exactly one of those (an index wins over its own shards), or a PyTorch `.pt`,
    /// `.pth`, `.bin` or `.ckpt` file.
    pub fn open(path: &Path) -> Result<Self, ImportError> {
        let meta = std::fs::metadata(path).map_err(crate::io(path, "opening"))?;
        if meta.is_dir() {
            return Self::open(&pick_in_folder(path)?);
        }
        let name = path.file_name().and_then(|n| n.to_str()).unwrap_or_default();
        if name.ends_with(".index.json") {
            Self::open_index(path)
        } else if name.ends_with(".safetensors") {
            let (entries, metadata) = read_safetensors_header(path)?;
            Ok(Self { origin: path.into(), container: Container::Safetensors, metadata, entries })
        } else if [".pt", ".pth", ".bin", ".ckpt"].iter().any(|e| name.ends_with(e)) {
            Self::open_pytorch(path)
        } else {
            Err(ImportError::Format {
                path: path.into(),
                detail: "not a checkpoint: expected .safetensors, .safetensors.index.json, .pt, .pth, .bin or .ckpt"
                    .into(),
            })
        }
    }

    fn open_pytorch(path: &Path) -> Result<Self, ImportError> {
        let reader = PytorchReader::new(path).map_err(|source| ImportError::Pytorch { path: path.into(), source })?;
        let entries = reader
            .into_tensors()
            .into_iter()
            .map(|(k, t)| {
                let e = Entry {
                    shape: t.shape().to_vec(),
                    dtype: DType::of_pytorch(t.dtype()),
                    backing: Backing::Torch(t),
                };
                (k, e)
            })
            .collect();
        Ok(Self { origin: path.into(), container: Container::Pytorch, metadata: BTreeMap::new(), entries })
    }

    fn open_index(path: &Path) -> Result<Self, ImportError> {
        let text = std::fs::read_to_string(path).map_err(crate::io(path, "reading"))?;
        let format = |detail: String| ImportError::Format { path: path.into(), detail };
        let index: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| format(format!("not a json index: {e}")))?;
        let map = index.get("weight_map").and_then(|m| m.as_object()).ok_or_else(|| {
            format("no \"weight_map\" object (a sharded checkpoint's index names each tensor's shard)".into())
        })?;
        let folder = path.parent().unwrap_or(Path::new("."));
        let mut shards: BTreeMap<String, Header> = BTreeMap::new();
        let mut entries = BTreeMap::new();
        let mut metadata = BTreeMap::new();
        for (key, shard) in map {
            let shard = shard.as_str().ok_or_else(|| format(format!("weight_map[{key}] is not a file name")))?;
            if shard.contains('/') || shard.contains('\\') || shard.starts_with('.') {
                return Err(format(format!("weight_map[{key}] = {shard:?}: shards must be files beside the index")));
            }
            if !shards.contains_key(shard) {
                let file = folder.join(shard);
                shards.insert(shard.to_string(), read_safetensors_header(&file)?);
            }
            let (shard_entries, _) = &shards[shard];
            let e = shard_entries
                .get(key)
                .ok_or_else(|| format(format!("weight_map puts {key} in {shard}, which has no such tensor")))?;
            entries.insert(key.clone(), e.clone());
        }
        for (shard, (shard_entries, shard_meta)) in &shards {
            if let Some(k) = shard_entries.keys().find(|k| !map.contains_key(*k)) {
                return Err(format(format!("{shard} holds {k}, which the weight_map does not list")));
            }
            metadata.extend(shard_meta.clone());
        }
        Ok(Self { origin: path.into(), container: Container::Sharded { shards: shards.len() }, metadata, entries })
    }

    /// Tensor names, sorted.
    pub fn keys(&self) -> impl Iterator<Item = &str> {
        self.entries.keys().map(String::as_str)
    }

    /// Names and tensors, sorted by name.
    pub fn iter(&self) -> impl Iterator<Item = (&str, &Entry)> {
        self.entries.iter().map(|(k, e)| (k.as_str(), e))
    }

    /// The tensor called `key`.
    pub fn get(&self, key: &str) -> Option<&Entry> {
        self.entries.get(key)
    }

    /// Number of tensors.
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    /// Whether it holds no tensor.
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// Whether any tensor name starts with `prefix`.
    pub fn has_prefix(&self, prefix: &str) -> bool {
        self.entries.range(prefix.to_string()..).next().is_some_and(|(k, _)| k.starts_with(prefix))
    }

    /// The same file with every name passed through `rename`, and the names it maps to
    /// `None` dropped: how a wrapper's state dict (`mot.`, `model.`, `backbone_state_dict.`)
    /// is read as the wrapped module's.
    pub fn renamed(&self, rename: impl Fn(&str) -> Option<String>) -> Self {
        let entries = self.entries.iter().filter_map(|(k, e)| rename(k).map(|k| (k, e.clone()))).collect();
        Self { entries, ..self.clone() }
    }

    /// The values of `key` as f32, whatever float type they are stored in.
    pub fn read_f32(&self, key: &str) -> Result<Vec<f32>, ImportError> {
        let e = self
            .get(key)
            .ok_or_else(|| ImportError::Format { path: self.origin.clone(), detail: format!("no tensor {key}") })?;
        let bytes = match &e.backing {
            Backing::Range { file, start, len } => {
                let mut f = File::open(file).map_err(crate::io(file, "opening"))?;
                f.seek(SeekFrom::Start(*start)).map_err(crate::io(file, "seeking"))?;
                let mut buf = vec![0u8; *len];
                f.read_exact(&mut buf).map_err(crate::io(file, "reading a tensor"))?;
                buf
            }
            Backing::Torch(t) => t.read().map_err(crate::io(&self.origin, "reading a tensor"))?,
        };
        to_f32(e.dtype, &bytes).ok_or_else(|| ImportError::Format {
            path: self.origin.clone(),
            detail: format!("{key}: {} is not a float type", e.dtype.name()),
        })
    }
}

fn pick_in_folder(dir: &Path) -> Result<PathBuf, ImportError> {
    let mut names: Vec<PathBuf> =
        std::fs::read_dir(dir).map_err(crate::io(dir, "listing"))?.filter_map(|e| e.ok().map(|e| e.path())).collect();
    names.sort();
    let ends = |p: &Path, s: &str| p.file_name().and_then(|n| n.to_str()).is_some_and(|n| n.ends_with(s));
    for pattern in [&[".safetensors.index.json"][..], &[".safetensors"], &[".pt", ".pth", ".bin", ".ckpt"]] {
        let found: Vec<&PathBuf> = names.iter().filter(|p| pattern.iter().any(|s| ends(p, s))).collect();
        match found.len() {
            0 => continue,
            1 => return Ok(found[0].clone()),
            _ => {
                return Err(ImportError::Format {
                    path: dir.into(),
                    detail: format!("holds {} {} files; name the one to import", found.len(), pattern.join(" / ")),
                });
            }
        }
    }
    Err(ImportError::Format { path: dir.into(), detail: "holds no checkpoint file".into() })
}

type Header = (BTreeMap<String, Entry>, BTreeMap<String, String>);

/// The tensors and metadata of a safetensors file, from its header alone.
fn read_safetensors_header(path: &Path) -> Result<Header, ImportError> {
    let format = |detail: String| ImportError::Format { path: path.into(), detail };
    let mut f = File::open(path).map_err(crate::io(path, "opening"))?;
    let file_len = f.metadata().map_err(crate::io(path, "reading metadata"))?.len();
    let mut n = [0u8; 8];
    f.read_exact(&mut n).map_err(|_| format("shorter than a safetensors header".into()))?;
    let n = u64::from_le_bytes(n);
    if n > MAX_HEADER || 8 + n > file_len {
        return Err(format(format!("header length {n} does not fit a {file_len}-byte safetensors file")));
    }
    let mut header = vec![0u8; n as usize];
    f.read_exact(&mut header).map_err(crate::io(path, "reading the header"))?;
    let map: serde_json::Map<String, serde_json::Value> =
        serde_json::from_slice(&header).map_err(|e| format(format!("header is not a json object: {e}")))?;
    let data_start = 8 + n;
    let data_len = (file_len - data_start) as usize;
    let mut entries = BTreeMap::new();
    let mut metadata = BTreeMap::new();
    for (key, value) in map {
        if key == "__metadata__" {
            metadata = serde_json::from_value(value).map_err(|e| format(format!("__metadata__: {e}")))?;
            continue;
        }
        let info: safetensors::tensor::TensorInfo =
            serde_json::from_value(value).map_err(|e| format(format!("{key}: {e}")))?;
        let (a, b) = info.data_offsets;
        let dtype = DType::of_safetensors(info.dtype);
        let numel: usize = info.shape.iter().product();
        let expected = numel * info.dtype.bitsize() / 8;
        if a > b || b > data_len || b - a != expected {
            return Err(format(format!(
                "{key}: bytes {a}..{b} of a {data_len}-byte data section, but {:?} {:?} needs {expected}",
                info.dtype, info.shape
            )));
        }
        let backing = Backing::Range { file: path.into(), start: data_start + a as u64, len: b - a };
        entries.insert(key, Entry { shape: info.shape, dtype, backing });
    }
    Ok((entries, metadata))
}
