//! `checkpoint`: the on-disk checkpoint format that training writes and deployment reads, kept
//! below both (`docs/ARCHITECTURE.md`) so a robot computer builds the runtime without the trainer.
//!
//! A checkpoint is a folder:
//!
//! | file | content |
//! |---|---|
//! | `model.safetensors` | weights under their state-dict names (`encoder.force.conv1.weight`, ...) |
//! | `config.toml` | the resolved training config, verbatim |
//! | `stats.json` | the normalization statistics ([`tactile_io::stats::DatasetStats`]) |
//! | `optimizer.bpk` | optimizer state (burnpack bytes), absent in inference-only exports |
//! | `checkpoint.json` | [`CheckpointInfo`]: format version, kind, step, epoch, weights fingerprint |
//! | `files/<name>` | files the writer attaches ([`save_with_files`]), e.g. a policy's frozen Stage 1 weights |
//!
//! Main design decision: a checkpoint is written whole into a sibling `*.partial` folder and
//! then renamed into place, so a crash or Ctrl-C mid-write never leaves a folder that looks
//! complete; `checkpoint.json` is written last, and a folder without it is not a checkpoint.
//! [`CheckpointSet`] keeps the numbered checkpoints of one run and an atomically replaced
//! `latest` pointer.
//!
//! ```
//! use burn::nn::{Linear, LinearConfig};
//! use burn::tensor::Device;
//! use checkpoint::{Checkpoint, CheckpointInfo};
//! # let stats = checkpoint::doc_stats();
//! let device = Device::flex();
//! let model: Linear = LinearConfig::new(4, 2).init(&device);
//! let dir = tempfile::tempdir().unwrap();
//! let path = dir.path().join("step-000010");
//! let info = CheckpointInfo::new("example", 10, 1);
//! checkpoint::save(&path, &info, &model, "lr = 1e-4\n", &stats, None).unwrap();
//!
//! let ckpt = Checkpoint::open(&path).unwrap();
//! assert_eq!(ckpt.info.step, 10);
//! let fresh: Linear = LinearConfig::new(4, 2).init(&device);
//! let loaded = ckpt.load_weights(fresh).unwrap();
//! assert_eq!(loaded.weight.val().into_data(), model.weight.val().into_data());
//! ```

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::store::{ModuleSnapshot, SafetensorsStore};
use serde::{Deserialize, Serialize};
use tactile_io::stats::DatasetStats;

/// Version of the checkpoint folder layout.
pub const FORMAT_VERSION: u32 = 1;
/// Weights file.
pub const WEIGHTS_FILE: &str = "model.safetensors";
/// Resolved config file.
pub const CONFIG_FILE: &str = "config.toml";
/// Statistics file.
pub const STATS_FILE: &str = "stats.json";
/// Optimizer state file.
pub const OPTIMIZER_FILE: &str = "optimizer.bpk";
/// Metadata file, written last.
pub const INFO_FILE: &str = "checkpoint.json";
/// Pointer file of a [`CheckpointSet`].
pub const LATEST_FILE: &str = "latest";
/// The folder inside a checkpoint that holds the files attached by [`save_with_files`].
pub const FILES_DIR: &str = "files";

/// Why a checkpoint could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    /// A file operation failed.
    #[error("{path}: {op}: {source}")]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// What we were doing.
        op: &'static str,
        /// The OS error.
        source: std::io::Error,
    },
    /// A folder is not a complete checkpoint.
    #[error("{path}: not a checkpoint: {detail}")]
    NotACheckpoint {
        /// The folder.
        path: PathBuf,
        /// What is missing.
        detail: String,
    },
    /// A metadata file or name is unusable (a format version this build does not read, an
    /// attached file name that is not a plain name).
    #[error("{path}: {detail}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        detail: String,
    },
    /// `checkpoint.json` does not parse or could not be written.
    #[error("{path}: {source}")]
    Json {
        /// The file.
        path: PathBuf,
        /// The JSON error.
        #[source]
        source: serde_json::Error,
    },
    /// `stats.json` does not load or could not be written.
    #[error("{path}: {source}")]
    Stats {
        /// The file.
        path: PathBuf,
        /// The statistics error.
        #[source]
        source: tactile_io::stats::StatsError,
    },
    /// The weights do not match the model they are loaded into.
    #[error("{path}: weights do not match the model: {detail}")]
    Mismatch {
        /// The weights file.
        path: PathBuf,
        /// Every missing, unexpected or mis-shaped key.
        detail: String,
    },
    /// The safetensors store failed.
    #[error("{path}: {source}")]
    Store {
        /// The weights file.
        path: PathBuf,
        /// The store's error.
        #[source]
        source: burn::store::SafetensorsStoreError,
    },
}

fn io<'a>(path: &'a Path, op: &'static str) -> impl FnOnce(std::io::Error) -> CheckpointError + 'a {
    move |source| CheckpointError::Io { path: path.to_path_buf(), op, source }
}

/// `checkpoint.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CheckpointInfo {
    /// [`FORMAT_VERSION`] at write time.
    pub format_version: u32,
    /// What the weights are (`stage1`, `stage2`, ...).
    pub kind: String,
    /// Optimizer steps taken.
    pub step: u64,
    /// Epochs completed.
    pub epoch: u64,
    /// FNV-1a 64 of `model.safetensors` (hex), filled in by [`save`]; keys caches of derived data.
    #[serde(default)]
    pub weights_fnv64: String,
    /// Anything else the writer wants to keep (e.g. the last losses).
    #[serde(default)]
    pub extra: serde_json::Value,
}

impl CheckpointInfo {
    /// Metadata for a checkpoint of `kind` after `step` steps and `epoch` epochs.
    pub fn new(kind: impl Into<String>, step: u64, epoch: u64) -> Self {
        Self {
            format_version: FORMAT_VERSION,
            kind: kind.into(),
            step,
            epoch,
            weights_fnv64: String::new(),
            extra: serde_json::Value::Null,
        }
    }
}

/// FNV-1a 64-bit hash of `bytes`.
pub fn fnv64(bytes: &[u8]) -> u64 {
    use std::hash::Hasher;
    let mut h = fnv::FnvHasher::default();
    h.write(bytes);
    h.finish()
}

fn write_file(path: &Path, bytes: &[u8]) -> Result<(), CheckpointError> {
    let mut f = fs::File::create(path).map_err(io(path, "creating"))?;
    f.write_all(bytes).map_err(io(path, "writing"))?;
    f.sync_all().map_err(io(path, "syncing"))
}

/// Writes a complete checkpoint to `dir` atomically (see the crate docs). An existing
/// checkpoint at `dir` is replaced.
pub fn save<M: Module>(
    dir: &Path,
    info: &CheckpointInfo,
    model: &M,
    config_toml: &str,
    stats: &DatasetStats,
    optimizer: Option<&[u8]>,
) -> Result<(), CheckpointError> {
    save_with_files(dir, info, model, config_toml, stats, optimizer, &[])
}

/// [`save`], with `files` (name, bytes) written into the checkpoint's `files/` folder inside the
/// same atomic write, so a checkpoint can carry what it needs to load on its own. A name must be
/// a plain file name (no separators, not `.` or `..`).
pub fn save_with_files<M: Module>(
    dir: &Path,
    info: &CheckpointInfo,
    model: &M,
    config_toml: &str,
    stats: &DatasetStats,
    optimizer: Option<&[u8]>,
    files: &[(&str, &[u8])],
) -> Result<(), CheckpointError> {
    for (name, _) in files {
        let plain = Path::new(name).file_name().is_some_and(|f| f == std::ffi::OsStr::new(name));
        if !plain || *name == "." || *name == ".." {
            return Err(CheckpointError::Invalid {
                path: dir.join(FILES_DIR).join(name),
                detail: format!("attached file name {name:?} is not a plain file name"),
            });
        }
    }
    let name = dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "checkpoint".into());
    let parent = dir.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    fs::create_dir_all(parent).map_err(io(parent, "creating folder"))?;
    let partial = parent.join(format!("{name}.partial"));
    if partial.exists() {
        fs::remove_dir_all(&partial).map_err(io(&partial, "removing a stale partial checkpoint"))?;
    }
    fs::create_dir(&partial).map_err(io(&partial, "creating folder"))?;

    let weights_path = partial.join(WEIGHTS_FILE);
    let weights = weights_bytes(model, &weights_path)?;
    write_file(&weights_path, &weights)?;
    write_file(&partial.join(CONFIG_FILE), config_toml.as_bytes())?;
    let stats_path = partial.join(STATS_FILE);
    stats.save(&stats_path).map_err(|source| CheckpointError::Stats { path: stats_path.clone(), source })?;
    if let Some(bytes) = optimizer {
        write_file(&partial.join(OPTIMIZER_FILE), bytes)?;
    }
    if !files.is_empty() {
        let folder = partial.join(FILES_DIR);
        fs::create_dir(&folder).map_err(io(&folder, "creating folder"))?;
        for (name, bytes) in files {
            write_file(&folder.join(name), bytes)?;
        }
    }
    let mut info = info.clone();
    info.format_version = FORMAT_VERSION;
    info.weights_fnv64 = format!("{:016x}", fnv64(&weights));
    let info_path = partial.join(INFO_FILE);
    let json =
        serde_json::to_vec_pretty(&info).map_err(|source| CheckpointError::Json { path: info_path.clone(), source })?;
    write_file(&info_path, &json)?;

    if dir.exists() {
        let old = parent.join(format!("{name}.old"));
        if old.exists() {
            fs::remove_dir_all(&old).map_err(io(&old, "removing"))?;
        }
        fs::rename(dir, &old).map_err(io(dir, "moving the previous checkpoint aside"))?;
        fs::rename(&partial, dir).map_err(io(dir, "renaming into place"))?;
        fs::remove_dir_all(&old).map_err(io(&old, "removing the previous checkpoint"))?;
    } else {
        fs::rename(&partial, dir).map_err(io(dir, "renaming into place"))?;
    }
    Ok(())
}

/// A checkpoint folder opened for reading.
#[derive(Clone, Debug)]
pub struct Checkpoint {
    /// The folder.
    pub dir: PathBuf,
    /// `checkpoint.json`.
    pub info: CheckpointInfo,
    /// `config.toml`, verbatim.
    pub config_toml: String,
    /// `stats.json`.
    pub stats: DatasetStats,
}

impl Checkpoint {
    /// Opens and validates the metadata, config and statistics of `dir` (weights are read by
    /// [`Checkpoint::load_weights`]).
    pub fn open(dir: impl AsRef<Path>) -> Result<Self, CheckpointError> {
        let dir = dir.as_ref().to_path_buf();
        for file in [INFO_FILE, WEIGHTS_FILE, CONFIG_FILE, STATS_FILE] {
            if !dir.join(file).is_file() {
                return Err(CheckpointError::NotACheckpoint { path: dir.clone(), detail: format!("no {file}") });
            }
        }
        let info_path = dir.join(INFO_FILE);
        let text = fs::read_to_string(&info_path).map_err(io(&info_path, "reading"))?;
        let info: CheckpointInfo =
            serde_json::from_str(&text).map_err(|source| CheckpointError::Json { path: info_path.clone(), source })?;
        if info.format_version != FORMAT_VERSION {
            return Err(CheckpointError::Invalid {
                path: info_path,
                detail: format!("format version {} (this build reads {FORMAT_VERSION})", info.format_version),
            });
        }
        let config_path = dir.join(CONFIG_FILE);
        let config_toml = fs::read_to_string(&config_path).map_err(io(&config_path, "reading"))?;
        let stats_path = dir.join(STATS_FILE);
        let stats =
            DatasetStats::load(&stats_path).map_err(|source| CheckpointError::Stats { path: stats_path, source })?;
        Ok(Self { dir, info, config_toml, stats })
    }

    /// Loads the weights into `model`, which must have exactly the checkpoint's keys and shapes:
    /// a missing, unexpected or mis-shaped key is a [`CheckpointError::Mismatch`] naming it.
    pub fn load_weights<M: Module>(&self, model: M) -> Result<M, CheckpointError> {
        load_weights_file(&self.dir.join(WEIGHTS_FILE), model)
    }

    /// The path of the attached file `name` ([`save_with_files`]), if the checkpoint has it.
    pub fn file(&self, name: &str) -> Option<PathBuf> {
        let p = self.dir.join(FILES_DIR).join(name);
        p.is_file().then_some(p)
    }

    /// The optimizer state bytes, if the checkpoint has them.
    pub fn optimizer_state(&self) -> Result<Option<Vec<u8>>, CheckpointError> {
        let path = self.dir.join(OPTIMIZER_FILE);
        if !path.exists() {
            return Ok(None);
        }
        fs::read(&path).map(Some).map_err(io(&path, "reading"))
    }
}

/// A module's weights as the bytes of a safetensors file (the format of [`WEIGHTS_FILE`], e.g.
/// for a second set of weights attached with [`save_with_files`]); `path` names the file they
/// are for in errors.
pub fn weights_bytes<M: Module>(model: &M, path: &Path) -> Result<Vec<u8>, CheckpointError> {
    let mut store = SafetensorsStore::from_bytes(None);
    model.save_into(&mut store).map_err(|source| CheckpointError::Store { path: path.to_path_buf(), source })?;
    store.get_bytes().map_err(|source| CheckpointError::Store { path: path.to_path_buf(), source })
}

/// Loads the safetensors weights file at `path` (a checkpoint's `model.safetensors`, or a file
/// attached to one) into `model`, which must have exactly its keys and shapes: a missing,
/// unexpected or mis-shaped key is a [`CheckpointError::Mismatch`] naming it.
pub fn load_weights_file<M: Module>(path: &Path, mut model: M) -> Result<M, CheckpointError> {
    let path = path.to_path_buf();
    let mut store = SafetensorsStore::from_file(path.clone()).allow_partial(true).validate(true);
    let result = model.load_from(&mut store).map_err(|source| CheckpointError::Store { path: path.clone(), source })?;
    let mut problems: Vec<String> = Vec::new();
    problems.extend(result.missing.iter().map(|(k, _)| format!("missing {k}")));
    problems.extend(result.unused.iter().map(|k| format!("unexpected {k}")));
    problems.extend(result.errors.iter().map(|e| e.to_string()));
    if !problems.is_empty() {
        // Name the first few; a model of the wrong size would otherwise list hundreds.
        const SHOWN: usize = 12;
        let n = problems.len();
        let mut detail = problems.into_iter().take(SHOWN).collect::<Vec<_>>().join("; ");
        if n > SHOWN {
            detail.push_str(&format!("; and {} more ({n} problems in all)", n - SHOWN));
        }
        return Err(CheckpointError::Mismatch { path, detail });
    }
    Ok(model)
}

/// The numbered checkpoints of one run (`<root>/step-00000100/`) and its `latest` pointer.
#[derive(Clone, Debug)]
pub struct CheckpointSet {
    root: PathBuf,
}

impl CheckpointSet {
    /// The set rooted at `root` (created on the first save).
    pub fn new(root: impl Into<PathBuf>) -> Self {
        Self { root: root.into() }
    }

    /// The folder a checkpoint at `step` goes to.
    pub fn dir_for(&self, step: u64) -> PathBuf {
        self.root.join(format!("step-{step:08}"))
    }

    /// Saves a checkpoint at `info.step`, points `latest` at it, and keeps only the newest
    /// `keep` numbered checkpoints (`keep = 0` keeps all).
    #[allow(clippy::too_many_arguments)]
    pub fn save<M: Module>(
        &self,
        info: &CheckpointInfo,
        model: &M,
        config_toml: &str,
        stats: &DatasetStats,
        optimizer: Option<&[u8]>,
        keep: usize,
    ) -> Result<PathBuf, CheckpointError> {
        self.save_with_files(info, model, config_toml, stats, optimizer, keep, &[])
    }

    /// [`CheckpointSet::save`] with files attached (see [`save_with_files`]).
    #[allow(clippy::too_many_arguments)]
    pub fn save_with_files<M: Module>(
        &self,
        info: &CheckpointInfo,
        model: &M,
        config_toml: &str,
        stats: &DatasetStats,
        optimizer: Option<&[u8]>,
        keep: usize,
        files: &[(&str, &[u8])],
    ) -> Result<PathBuf, CheckpointError> {
        let dir = self.dir_for(info.step);
        save_with_files(&dir, info, model, config_toml, stats, optimizer, files)?;
        let name = dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        let tmp = self.root.join(format!("{LATEST_FILE}.tmp"));
        write_file(&tmp, format!("{name}\n").as_bytes())?;
        let latest = self.root.join(LATEST_FILE);
        fs::rename(&tmp, &latest).map_err(io(&latest, "replacing"))?;
        if keep > 0 {
            let all = self.steps()?;
            for (_, old) in all.iter().take(all.len().saturating_sub(keep)) {
                fs::remove_dir_all(old).map_err(io(old, "pruning"))?;
            }
        }
        Ok(dir)
    }

    /// Complete numbered checkpoints, oldest first.
    pub fn steps(&self) -> Result<Vec<(u64, PathBuf)>, CheckpointError> {
        if !self.root.exists() {
            return Ok(Vec::new());
        }
        let mut out = Vec::new();
        for entry in fs::read_dir(&self.root).map_err(io(&self.root, "listing"))? {
            let entry = entry.map_err(io(&self.root, "listing"))?;
            let name = entry.file_name().to_string_lossy().into_owned();
            if let Some(step) = name.strip_prefix("step-").and_then(|s| s.parse::<u64>().ok())
                && entry.path().join(INFO_FILE).is_file()
            {
                out.push((step, entry.path()));
            }
        }
        out.sort();
        Ok(out)
    }

    /// The checkpoint `latest` points to, or `None` for a run with no checkpoint yet.
    pub fn latest(&self) -> Result<Option<PathBuf>, CheckpointError> {
        let latest = self.root.join(LATEST_FILE);
        if !latest.exists() {
            return Ok(None);
        }
        let name = fs::read_to_string(&latest).map_err(io(&latest, "reading"))?;
        let dir = self.root.join(name.trim());
        if !dir.join(INFO_FILE).is_file() {
            return Err(CheckpointError::NotACheckpoint {
                path: dir,
                detail: format!("{} points here but the folder is incomplete", latest.display()),
            });
        }
        Ok(Some(dir))
    }
}

/// A checkpoint folder given either itself or a run folder (its `checkpoints/` set's latest);
/// `None` when `path` is a run folder without a checkpoint yet.
pub fn resolve(path: &Path) -> Result<Option<PathBuf>, CheckpointError> {
    if path.join(INFO_FILE).is_file() {
        return Ok(Some(path.to_path_buf()));
    }
    CheckpointSet::new(path.join("checkpoints")).latest()
}

/// Small statistics for examples and tests of crates that write checkpoints (feature
/// `test-support`).
#[cfg(any(test, feature = "test-support"))]
pub fn doc_stats() -> DatasetStats {
    let mut acc = tactile_io::stats::StatsAccumulator::default();
    let demo = tactile_io::demo::DemoConfig::tiny();
    for frame in demo.frames().take(3) {
        acc.add_frame(&frame);
    }
    acc.finish(DatasetStats::DEFAULT_CLIP_SIGMA).expect("three demo frames")
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::nn::{Linear, LinearConfig};
    use burn::tensor::Device;

    #[derive(Module, Debug)]
    struct Two {
        a: Linear,
        b: Linear,
    }

    fn two(device: &Device, out: usize) -> Two {
        Two { a: LinearConfig::new(3, 4).init(device), b: LinearConfig::new(4, out).init(device) }
    }

    #[test]
    fn round_trip_and_fingerprint() {
        let device = Device::flex();
        let model = two(&device, 2);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c");
        let mut info = CheckpointInfo::new("test", 7, 2);
        info.extra = serde_json::json!({"loss": 0.5});
        save(&path, &info, &model, "x = 1\n", &doc_stats(), Some(b"opt")).unwrap();
        let ckpt = Checkpoint::open(&path).unwrap();
        assert_eq!((ckpt.info.step, ckpt.info.epoch, ckpt.info.kind.as_str()), (7, 2, "test"));
        assert_eq!(ckpt.info.extra["loss"], 0.5);
        assert_eq!(ckpt.config_toml, "x = 1\n");
        assert_eq!(ckpt.optimizer_state().unwrap().as_deref(), Some(&b"opt"[..]));
        let bytes = fs::read(path.join(WEIGHTS_FILE)).unwrap();
        assert_eq!(ckpt.info.weights_fnv64, format!("{:016x}", fnv64(&bytes)));
        let loaded = ckpt.load_weights(two(&device, 2)).unwrap();
        assert_eq!(loaded.b.weight.val().into_data(), model.b.weight.val().into_data());
        // Reference key names in the file.
        let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
        let mut names: Vec<_> = st.names().into_iter().map(str::to_owned).collect();
        names.sort();
        assert_eq!(names, ["a.bias", "a.weight", "b.bias", "b.weight"]);
    }

    #[test]
    fn attached_files_travel_with_the_checkpoint_and_names_must_be_plain() {
        let device = Device::flex();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c");
        let other = two(&device, 5);
        let mut store = SafetensorsStore::from_bytes(None);
        other.save_into(&mut store).unwrap();
        let bytes = store.get_bytes().unwrap();
        let files: [(&str, &[u8]); 2] = [("other.safetensors", &bytes), ("note.txt", b"hi")];
        save_with_files(&path, &CheckpointInfo::new("t", 1, 0), &two(&device, 2), "", &doc_stats(), None, &files)
            .unwrap();
        // Moved elsewhere, the checkpoint still has them.
        let moved = dir.path().join("elsewhere");
        fs::rename(&path, &moved).unwrap();
        let ckpt = Checkpoint::open(&moved).unwrap();
        assert_eq!(fs::read(ckpt.file("note.txt").unwrap()).unwrap(), b"hi");
        assert!(ckpt.file("absent").is_none());
        let loaded = load_weights_file(&ckpt.file("other.safetensors").unwrap(), two(&device, 5)).unwrap();
        assert_eq!(loaded.b.weight.val().into_data(), other.b.weight.val().into_data());
        for bad in ["../x", "a/b", "", ".."] {
            let e =
                save_with_files(&path, &CheckpointInfo::new("t", 1, 0), &other, "", &doc_stats(), None, &[(bad, b"")])
                    .unwrap_err()
                    .to_string();
            assert!(e.contains("plain file name"), "{bad:?}: {e}");
        }
        assert!(!path.exists(), "a refused save writes nothing");
    }

    #[test]
    fn mismatch_names_the_key() {
        let device = Device::flex();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c");
        save(&path, &CheckpointInfo::new("t", 1, 0), &two(&device, 2), "", &doc_stats(), None).unwrap();
        let e = Checkpoint::open(&path).unwrap().load_weights(two(&device, 5)).unwrap_err().to_string();
        assert!(e.contains("b.weight"), "{e}");
        let e = Checkpoint::open(&path).unwrap().load_weights(LinearConfig::new(3, 4).init(&device)).unwrap_err();
        assert!(e.to_string().contains("missing weight") && e.to_string().contains("unexpected a.weight"), "{e}");
    }

    #[test]
    fn incomplete_folders_are_rejected_and_replacement_is_whole() {
        let device = Device::flex();
        let dir = tempfile::tempdir().unwrap();
        let set = CheckpointSet::new(dir.path().join("checkpoints"));
        assert!(set.latest().unwrap().is_none());
        let stats = doc_stats();
        for step in [10, 20, 30] {
            set.save(&CheckpointInfo::new("t", step, 0), &two(&device, 2), "", &stats, None, 2).unwrap();
        }
        let steps: Vec<u64> = set.steps().unwrap().into_iter().map(|(s, _)| s).collect();
        assert_eq!(steps, [20, 30], "pruned to the newest two");
        assert_eq!(set.latest().unwrap().unwrap(), set.dir_for(30));
        assert_eq!(resolve(dir.path()).unwrap(), Some(set.dir_for(30)), "a run folder resolves to its latest");
        assert_eq!(resolve(&set.dir_for(20)).unwrap(), Some(set.dir_for(20)), "a checkpoint folder to itself");
        assert_eq!(resolve(&dir.path().join("nothing")).unwrap(), None);
        // Re-saving a step replaces it whole.
        set.save(&CheckpointInfo::new("t", 30, 5), &two(&device, 2), "", &stats, None, 0).unwrap();
        assert_eq!(Checkpoint::open(set.dir_for(30)).unwrap().info.epoch, 5);
        // A folder whose metadata never got written is not a checkpoint.
        fs::remove_file(set.dir_for(30).join(INFO_FILE)).unwrap();
        assert!(matches!(Checkpoint::open(set.dir_for(30)), Err(CheckpointError::NotACheckpoint { .. })));
        assert!(set.latest().unwrap_err().to_string().contains("incomplete"));
        // Corrupt metadata is named.
        fs::write(set.dir_for(20).join(INFO_FILE), "{").unwrap();
        let e = Checkpoint::open(set.dir_for(20)).unwrap_err().to_string();
        assert!(e.contains(INFO_FILE), "{e}");
    }
}
