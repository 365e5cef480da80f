//! The latent cache: outputs of the frozen encoders (video latents, `z_tac` per frame, the
//! normalized decoder targets, ...) computed once per episode and Stage 1 checkpoint, kept as one
//! safetensors shard per episode with a `manifest.json`, and reused across runs.
//!
//! A shard is valid while both keys match: the **encoder key** (the Stage 1 checkpoint's weights
//! fingerprint plus the appearance encoder and anything else the caller folds in) and the
//! **episode fingerprint** (FNV-1a 64 of the episode file's bytes). A changed checkpoint
//! invalidates every shard; a changed episode invalidates its own. Shards are written to a
//! temporary name and renamed, and the manifest is replaced atomically after each write, so an
//! interrupted build leaves only valid entries.

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};

use safetensors::{Dtype, SafeTensors};
use serde::{Deserialize, Serialize};

use crate::{TrainError, io};

/// Manifest file name.
pub const MANIFEST: &str = "manifest.json";
/// Manifest layout version.
pub const CACHE_VERSION: u32 = 1;

/// Named f32 arrays of one episode plus string metadata.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Shard {
    /// Tensors: name -> (shape, row-major values).
    pub tensors: BTreeMap<String, (Vec<usize>, Vec<f32>)>,
    /// Metadata (task, prompt, ...).
    pub meta: BTreeMap<String, String>,
}

impl Shard {
    /// A tensor by name, or a data error naming the shard.
    pub fn get(&self, name: &str) -> Result<&(Vec<usize>, Vec<f32>), TrainError> {
        self.tensors.get(name).ok_or_else(|| missing(name))
    }

    /// Moves a tensor out by name, or a data error naming the shard (as [`Shard::get`]).
    pub fn take(&mut self, name: &str) -> Result<(Vec<usize>, Vec<f32>), TrainError> {
        self.tensors.remove(name).ok_or_else(|| missing(name))
    }
}

fn missing(name: &str) -> TrainError {
    TrainError::Data { what: "latent cache shard".into(), detail: format!("no tensor {name}") }
}

/// Whether a lookup reused a shard.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CacheStatus {
    /// Read from the cache.
    Hit,
    /// Computed (absent, or stale) and stored.
    Miss,
}

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
struct Entry {
    fingerprint: String,
    shard: String,
}

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
struct Manifest {
    version: u32,
    encoder_key: String,
    episodes: BTreeMap<String, Entry>,
}

/// A cache folder for one encoder key.
#[derive(Debug)]
pub struct LatentCache {
    dir: PathBuf,
    manifest: Manifest,
}

/// FNV-1a 64 of a file's bytes, hex.
pub fn file_fingerprint(path: &Path) -> Result<String, TrainError> {
    let bytes = fs::read(path).map_err(io(path, "reading"))?;
    Ok(format!("{:016x}", checkpoint::fnv64(&bytes)))
}

impl LatentCache {
    /// Opens (or creates) the cache in `dir` for `encoder_key`. A manifest of another key or
    /// version is discarded with its shards.
    pub fn open(dir: impl Into<PathBuf>, encoder_key: &str) -> Result<Self, TrainError> {
        let dir = dir.into();
        fs::create_dir_all(&dir).map_err(io(&dir, "creating"))?;
        let path = dir.join(MANIFEST);
        let fresh = Manifest { version: CACHE_VERSION, encoder_key: encoder_key.into(), episodes: BTreeMap::new() };
        let manifest = match fs::read_to_string(&path) {
            Ok(text) => match serde_json::from_str::<Manifest>(&text) {
                Ok(m) if m.version == CACHE_VERSION && m.encoder_key == encoder_key => m,
                _ => {
                    // Another checkpoint (or a damaged manifest): drop every shard.
                    for entry in fs::read_dir(&dir).map_err(io(&dir, "listing"))?.flatten() {
                        if entry.path().extension().is_some_and(|e| e == "safetensors") {
                            fs::remove_file(entry.path()).map_err(io(&dir, "removing a stale shard"))?;
                        }
                    }
                    fresh
                }
            },
            Err(_) => fresh,
        };
        let cache = Self { dir, manifest };
        cache.save_manifest()?;
        Ok(cache)
    }

    fn save_manifest(&self) -> Result<(), TrainError> {
        let path = self.dir.join(MANIFEST);
        let tmp = self.dir.join(format!("{MANIFEST}.tmp"));
        let text = serde_json::to_string_pretty(&self.manifest).map_err(crate::caused(path.display().to_string()))?;
        fs::write(&tmp, text).map_err(io(&tmp, "writing"))?;
        fs::rename(&tmp, &path).map_err(io(&path, "replacing"))
    }

    /// Episodes with a valid entry.
    pub fn len(&self) -> usize {
        self.manifest.episodes.len()
    }

    /// Whether the cache holds nothing.
    pub fn is_empty(&self) -> bool {
        self.manifest.episodes.is_empty()
    }

    /// The shard of `episode` when the cache holds a valid one (its entry matches the file's
    /// fingerprint and the shard reads back), else `None`.
    pub fn lookup(&self, episode: &Path) -> Result<Option<Shard>, TrainError> {
        let name = episode_name(episode);
        let fingerprint = file_fingerprint(episode)?;
        if let Some(entry) = self.manifest.episodes.get(&name)
            && entry.fingerprint == fingerprint
            && let Ok(shard) = read_shard(&self.dir.join(&entry.shard))
        {
            return Ok(Some(shard));
        }
        Ok(None)
    }

    /// Stores `shard` as `episode`'s and records it in the manifest.
    pub fn insert(&mut self, episode: &Path, shard: &Shard) -> Result<(), TrainError> {
        let name = episode_name(episode);
        let fingerprint = file_fingerprint(episode)?;
        let file = format!("{}.safetensors", name.trim_end_matches(".mcap"));
        write_shard(&self.dir.join(&file), shard)?;
        self.manifest.episodes.insert(name, Entry { fingerprint, shard: file });
        self.save_manifest()
    }

    /// The shard of `episode`: read when its entry is valid, else computed by `build`, stored
    /// and returned.
    pub fn get_or_build(
        &mut self,
        episode: &Path,
        build: impl FnOnce() -> Result<Shard, TrainError>,
    ) -> Result<(Shard, CacheStatus), TrainError> {
        if let Some(shard) = self.lookup(episode)? {
            return Ok((shard, CacheStatus::Hit));
        }
        let shard = build()?;
        self.insert(episode, &shard)?;
        Ok((shard, CacheStatus::Miss))
    }

    /// The shards of all `episodes`, in order: hits read back, misses built by `build` on
    /// `threads` threads at once (each stored as soon as it is built, so an interrupted build
    /// keeps what it finished). `on_done` sees each episode's status as it completes. The first
    /// error stops the build and is returned.
    pub fn get_or_build_all(
        &mut self,
        episodes: &[PathBuf],
        threads: usize,
        build: impl Fn(&Path) -> Result<Shard, TrainError> + Sync,
        mut on_done: impl FnMut(CacheStatus),
    ) -> Result<Vec<Shard>, TrainError> {
        let mut shards: Vec<Option<Shard>> = Vec::with_capacity(episodes.len());
        let mut misses = Vec::new();
        for (i, path) in episodes.iter().enumerate() {
            let hit = self.lookup(path)?;
            if hit.is_some() {
                on_done(CacheStatus::Hit);
            } else {
                misses.push(i);
            }
            shards.push(hit);
        }
        let next = std::sync::atomic::AtomicUsize::new(0);
        let failed = std::sync::atomic::AtomicBool::new(false);
        let (tx, rx) = std::sync::mpsc::channel::<(usize, Result<Shard, TrainError>)>();
        std::thread::scope(|scope| -> Result<(), TrainError> {
            for _ in 0..threads.clamp(1, misses.len().max(1)) {
                let (tx, next, failed, misses, build) = (tx.clone(), &next, &failed, &misses, &build);
                scope.spawn(move || {
                    use std::sync::atomic::Ordering;
                    while !failed.load(Ordering::Relaxed) {
                        let k = next.fetch_add(1, Ordering::Relaxed);
                        let Some(&i) = misses.get(k) else { break };
                        if tx.send((i, build(&episodes[i]))).is_err() {
                            break;
                        }
                    }
                });
            }
            drop(tx);
            for (i, built) in rx {
                match built.and_then(|shard| self.insert(&episodes[i], &shard).map(|()| shard)) {
                    Ok(shard) => {
                        shards[i] = Some(shard);
                        on_done(CacheStatus::Miss);
                    }
                    Err(e) => {
                        failed.store(true, std::sync::atomic::Ordering::Relaxed);
                        return Err(e);
                    }
                }
            }
            Ok(())
        })?;
        Ok(shards.into_iter().map(|s| s.expect("every episode is a hit or a built miss")).collect())
    }
}

fn episode_name(episode: &Path) -> String {
    episode.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default()
}

fn write_shard(path: &Path, shard: &Shard) -> Result<(), TrainError> {
    let bytes: Vec<(String, Vec<usize>, Vec<u8>)> = shard
        .tensors
        .iter()
        .map(|(k, (shape, v))| (k.clone(), shape.clone(), v.iter().flat_map(|x| x.to_le_bytes()).collect()))
        .collect();
    let bad = |e: safetensors::SafeTensorError| crate::caused(path.display().to_string())(e);
    let views: Vec<(String, safetensors::tensor::TensorView<'_>)> = bytes
        .iter()
        .map(|(k, shape, data)| {
            safetensors::tensor::TensorView::new(Dtype::F32, shape.clone(), data).map(|v| (k.clone(), v)).map_err(bad)
        })
        .collect::<Result<_, _>>()?;
    let meta: std::collections::HashMap<String, String> = shard.meta.clone().into_iter().collect();
    let tmp = path.with_extension("safetensors.tmp");
    safetensors::serialize_to_file(views, Some(meta), &tmp).map_err(bad)?;
    fs::rename(&tmp, path).map_err(io(path, "renaming into place"))
}

fn read_shard(path: &Path) -> Result<Shard, TrainError> {
    let bytes = fs::read(path).map_err(io(path, "reading"))?;
    let bad = |e: safetensors::SafeTensorError| crate::caused(path.display().to_string())(e);
    let st = SafeTensors::deserialize(&bytes).map_err(bad)?;
    let (_, header) = SafeTensors::read_metadata(&bytes).map_err(bad)?;
    let mut shard = Shard::default();
    for (name, v) in st.tensors() {
        let data = tensor_values::f32_values(v.dtype(), v.data()).ok_or_else(|| TrainError::Data {
            what: path.display().to_string(),
            detail: format!("{name}: dtype {:?}", v.dtype()),
        })?;
        shard.tensors.insert(name, (v.shape().to_vec(), data));
    }
    if let Some(m) = header.metadata() {
        shard.meta = m.clone().into_iter().collect();
    }
    Ok(shard)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::cell::Cell;

    fn shard(v: f32) -> Shard {
        let mut s = Shard::default();
        s.tensors.insert("z_tac".into(), (vec![2, 3], vec![v; 6]));
        s.meta.insert("task".into(), "chip".into());
        s
    }

    #[test]
    fn hit_miss_and_invalidation() {
        let tmp = tempfile::tempdir().unwrap();
        let ep = tmp.path().join("chip_00000.mcap");
        fs::write(&ep, b"episode bytes v1").unwrap();
        let dir = tmp.path().join("cache");
        let builds = Cell::new(0);
        let build = |v: f32| {
            builds.set(builds.get() + 1);
            Ok(shard(v))
        };

        let mut c = LatentCache::open(&dir, "ckpt-a").unwrap();
        let (s, st) = c.get_or_build(&ep, || build(1.0)).unwrap();
        assert_eq!((st, builds.get()), (CacheStatus::Miss, 1));
        assert_eq!(s, shard(1.0));
        let (s, st) = c.get_or_build(&ep, || build(2.0)).unwrap();
        assert_eq!((st, builds.get(), s.get("z_tac").unwrap().1[0]), (CacheStatus::Hit, 1, 1.0));

        // Reopened with the same key: still a hit (reused across runs), metadata intact.
        let mut c = LatentCache::open(&dir, "ckpt-a").unwrap();
        let (s, st) = c.get_or_build(&ep, || build(3.0)).unwrap();
        assert_eq!((st, s.meta["task"].as_str()), (CacheStatus::Hit, "chip"));

        // The episode changes: its entry is stale.
        fs::write(&ep, b"episode bytes v2").unwrap();
        let (s, st) = c.get_or_build(&ep, || build(4.0)).unwrap();
        assert_eq!((st, s.get("z_tac").unwrap().1[0]), (CacheStatus::Miss, 4.0));

        // Another checkpoint: everything is rebuilt, old shards removed.
        let mut c = LatentCache::open(&dir, "ckpt-b").unwrap();
        assert!(c.is_empty());
        let (_, st) = c.get_or_build(&ep, || build(5.0)).unwrap();
        assert_eq!((st, builds.get()), (CacheStatus::Miss, 3));

        // A damaged shard is rebuilt, not trusted.
        fs::write(dir.join("chip_00000.safetensors"), b"garbage").unwrap();
        let (s, st) = c.get_or_build(&ep, || build(6.0)).unwrap();
        assert_eq!((st, s.get("z_tac").unwrap().1[0]), (CacheStatus::Miss, 6.0));
        assert!(s.get("nope").unwrap_err().to_string().contains("nope"));
    }

    #[test]
    fn a_parallel_build_keeps_order_stores_every_shard_and_stops_at_the_first_error() {
        let tmp = tempfile::tempdir().unwrap();
        let eps: Vec<PathBuf> = (0..7)
            .map(|i| {
                let p = tmp.path().join(format!("chip_{i:05}.mcap"));
                fs::write(&p, format!("episode {i}")).unwrap();
                p
            })
            .collect();
        let dir = tmp.path().join("cache");
        let mut c = LatentCache::open(&dir, "k").unwrap();
        c.get_or_build(&eps[2], || Ok(shard(2.0))).unwrap();
        let value = |p: &Path| p.file_stem().unwrap().to_string_lossy()[5..].parse::<f32>().unwrap();
        let built = std::sync::atomic::AtomicUsize::new(0);
        let mut seen = Vec::new();
        let shards = c
            .get_or_build_all(
                &eps,
                3,
                |p| {
                    built.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    Ok(shard(value(p)))
                },
                |st| seen.push(st),
            )
            .unwrap();
        let values: Vec<f32> = shards.iter().map(|s| s.get("z_tac").unwrap().1[0]).collect();
        assert_eq!(values, [0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0], "shards come back in the episodes' order");
        assert_eq!(built.into_inner(), 6, "the one cached episode is not rebuilt");
        assert_eq!(seen.iter().filter(|&&s| s == CacheStatus::Hit).count(), 1);
        assert_eq!(seen.len(), 7);
        // Everything built was stored: a reopened cache hits all of it.
        let c2 = LatentCache::open(&dir, "k").unwrap();
        assert_eq!(c2.len(), 7);
        for p in &eps {
            assert_eq!(c2.lookup(p).unwrap().unwrap().get("z_tac").unwrap().1[0], value(p));
        }

        // A failing build is reported, and what finished before it stays stored.
        let dir = tmp.path().join("cache2");
        let mut c = LatentCache::open(&dir, "k").unwrap();
        let err = c
            .get_or_build_all(
                &eps,
                1,
                |p| {
                    if value(p) == 3.0 {
                        Err(TrainError::Data { what: p.display().to_string(), detail: "bad frame".into() })
                    } else {
                        Ok(shard(value(p)))
                    }
                },
                |_| {},
            )
            .unwrap_err();
        assert!(err.to_string().contains("chip_00003.mcap"), "{err}");
        assert!(LatentCache::open(&dir, "k").unwrap().lookup(&eps[2]).unwrap().is_some());
    }
}
