//! The Stage 2 loop: the latent cache over the episodes (frozen Stage 1 encoder), the generator
//! and history encoder trained with the full objective (frozen `R_tac`), gradient accumulation,
//! held-out evaluation of every term, checkpoints and an exact resume (noise, data order and
//! learning rate are functions of the seed and step).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use burn::module::Module;
use burn::optim::{GradientsAccumulator, GradientsParams, ModuleOptimizer};
use burn::tensor::Device;
use checkpoint::{Checkpoint, CheckpointInfo};
use losses::objective::Stage2Weights;
use mot_generator::config::MotConfig;
use saf::appearance::VideoEncoder;
use saf::network::Reconstruct;
use serde::{Deserialize, Serialize};
use tactile_io::payload::ContactThreshold;

use super::cache::{CacheStatus, LatentCache};
use super::chunk::ChunkGeometry;
use super::config::Stage2Config;
use super::data::{EpisodeLatents, ProprioAugment, Stage2Batch, Stage2Dataset};
use super::encode::{ClipStarts, VideoSource, encode_episode};
use super::objective::{Noise, Stage2Model, action_only_loss, draw_noise, stage2_loss};
use crate::ema::{Ema, RAW_WEIGHTS_FILE};
use crate::metrics::{Row, column, read_rows, smooth};
use crate::optim::clip_global_norm;
use crate::parallel::Workers;
use crate::precision::Precision;
use crate::run::{rayon_pool, resume};
use crate::stage_loop::{self, RunFolder, Schedule, Stage, StepMetrics, Trained};
use crate::stage1::data::{episode_files, split_by_task};
use crate::stage1::{RunOptions, Stage1Config, stage1_checkpoint};
use crate::{TrainError, config, init};
use policy::{ActionEncoding, PolicySpec, ProprioEncoding, SafWidths, Stage2Variant, VideoNorm};

/// The loss terms, by name (`video`, `action`, `tac_latent`, `tac_decoded`, `contact`, `total`).
pub type Terms = BTreeMap<String, f64>;

/// What a finished Stage 2 run reports.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Stage2Report {
    /// The variant.
    pub variant: String,
    /// The run folder.
    pub run_dir: PathBuf,
    /// The final checkpoint.
    pub checkpoint: PathBuf,
    /// Optimizer steps in total.
    pub steps: u64,
    /// Training and held-out chunks.
    pub samples: [usize; 2],
    /// Which chunks the evaluation terms are over: `held-out`, or `training` when the data has
    /// no held-out episodes (one episode per task, or `data.held_out_fraction = 0`).
    pub evaluated_on: String,
    /// Episodes read from / written to the latent cache in this invocation.
    pub cache: [usize; 2],
    /// Held-out terms at step 0.
    pub initial: Terms,
    /// Held-out terms at the end.
    pub last: Terms,
    /// Wall time of this invocation, s.
    pub wall_s: f64,
    /// Training samples per second of optimizer steps.
    pub samples_per_s: f64,
}

const TERMS: [&str; 6] = ["video", "action", "tac_latent", "tac_decoded", "contact", "total"];

fn terms_of(t: &losses::objective::Stage2Terms) -> Terms {
    t.named().into_iter().map(|(k, v)| (k.to_string(), f64::from(v))).collect()
}

fn add_terms(sum: &mut Terms, t: &Terms, w: f64) {
    for (k, v) in t {
        *sum.entry(k.clone()).or_default() += w * v;
    }
}

fn row(step: u64, t: &Terms, extra: &[(&str, f64)]) -> Row {
    let mut r: Row = vec![("step".into(), step as f64)];
    r.extend(t.iter().map(|(k, v)| (k.clone(), *v)));
    r.extend(extra.iter().map(|(k, v)| (k.to_string(), *v)));
    r
}

/// Mean held-out terms of `model` (a validation copy on a plain device) over `samples`, with
/// fixed noise so evaluations at different steps are comparable.
#[allow(clippy::too_many_arguments)]
pub fn held_out_terms(
    model: &Stage2Model,
    decoder: &dyn Reconstruct,
    data: &Stage2Dataset,
    samples: &[usize],
    variant: Stage2Variant,
    cfg: &Stage2Config,
    device: &Device,
) -> Result<Terms, TrainError> {
    let mut sum = Terms::new();
    let bs = cfg.train.batch_size.max(1);
    for (k, chunk) in samples.chunks(bs).enumerate() {
        let batch = data.batch(chunk, device);
        let noise = draw_noise(&batch, cfg.train.seed ^ 0x5eed_e7a1, k as u64, device);
        let t = stage2_loss(model, decoder, batch, noise, variant, cfg.weights())
            .map_err(crate::caused("stage 2 evaluation"))?;
        add_terms(&mut sum, &terms_of(&t), chunk.len() as f64);
    }
    let n = samples.len().max(1) as f64;
    Ok(sum.into_iter().map(|(k, v)| (k, v / n)).collect())
}

/// The generator of step `counter`'s proprio corruption in a run seeded `seed` (apart from the
/// flow-matching noise's streams, so turning the augmentation on leaves those draws as they were).
fn augment_rng(seed: u64, counter: u64) -> rand_chacha::ChaCha8Rng {
    seeding::rng(&[&seed.to_le_bytes(), &counter.to_le_bytes(), b"proprio!"])
}

/// The gradients of `scale` times the Stage 2 objective of `batch` (drawn `noise`), over the
/// data-parallel shards of `workers` in `precision` (f32 gradients either way), and the batch's
/// loss terms (sample-weighted over the shards). Every term is a batch mean, so shard `s` of `n_s`
/// samples weighs `n_s / n`.
#[allow(clippy::too_many_arguments)]
pub fn batch_gradients(
    workers: &Workers,
    model: &Stage2Model,
    decoder: &dyn Reconstruct,
    batch: &Stage2Batch,
    noise: &Noise,
    variant: Stage2Variant,
    weights: Stage2Weights,
    precision: Precision,
    scale: f64,
) -> Result<(GradientsParams, Terms), TrainError> {
    let n = batch.len();
    let (grads, shards) = workers.gradients(model, n, precision, |replica, rows| {
        let share = rows.len() as f64 / n as f64;
        let t = stage2_loss(replica, decoder, batch.rows(rows.clone()), noise.rows(rows), variant, weights)
            .map_err(crate::caused("stage 2 step"))?;
        let named = terms_of(&t);
        Ok::<_, TrainError>((t.total.mul_scalar(share * scale), (named, share)))
    })?;
    let mut sum = Terms::new();
    for (named, share) in shards {
        add_terms(&mut sum, &named, share);
    }
    Ok((grads, sum))
}

/// The gradients of the action-only term ([`action_only_loss`]) of `batch`, over the shards
/// of `workers`, and its sample-weighted value.
pub fn action_gradients(
    workers: &Workers,
    model: &Stage2Model,
    batch: &Stage2Batch,
    noise: &Noise,
    variant: Stage2Variant,
    precision: Precision,
    scale: f64,
) -> Result<(GradientsParams, f64), TrainError> {
    let n = batch.len();
    let (grads, shards) = workers.gradients(model, n, precision, |replica, rows| {
        let share = rows.len() as f64 / n as f64;
        let l = action_only_loss(replica, &batch.rows(rows.clone()), &noise.rows(rows), variant)
            .map_err(crate::caused("stage 2 action-only step"))?;
        let value = f64::from(l.clone().into_scalar::<f32>());
        Ok::<_, TrainError>((l.mul_scalar(share * scale), value * share))
    })?;
    Ok((grads, shards.into_iter().sum()))
}

/// `sum` (loss sums by name) summed over the ranks of `world`.
fn all_reduce_terms(sum: Terms, world: &dyn crate::distributed::Collective) -> Result<Terms, TrainError> {
    if world.size() == 1 {
        return Ok(sum);
    }
    // Each term's sum, then whether the rank has it (a variant without touch has no tactile
    // terms; an idle rank has none): a term is kept where some rank has it.
    let mut values: Vec<f64> = TERMS.iter().map(|k| sum.get(*k).copied().unwrap_or(0.0)).collect();
    values.extend(TERMS.iter().map(|k| if sum.contains_key(*k) { 1.0 } else { 0.0 }));
    world.all_reduce_sum_f64("the loss all-reduce", &mut values)?;
    let (sums, present) = values.split_at(TERMS.len());
    Ok(TERMS.iter().zip(sums).zip(present).filter(|(_, p)| **p > 0.0).map(|((k, v), _)| (k.to_string(), *v)).collect())
}

/// The training chunks of action-only step `j` after joint step `step`: `n` drawn with
/// replacement, a function of `(seed, step, j)` so a resumed run draws the same.
fn action_step_samples(train: &[usize], n: usize, seed: u64, step: u64, j: u32) -> Vec<usize> {
    use rand::Rng;
    let mut rng = seeding::rng(&[&seed.to_le_bytes(), &step.to_le_bytes(), &j.to_le_bytes(), b"actions!"]);
    (0..n).map(|_| train[rng.random_range(0..train.len())]).collect()
}

/// The checkpoint `train.init_from` names, with its policy spec: refused unless it is a Stage 2
/// checkpoint of `variant` trained against the Stage 1 weights `stage1_fnv64`.
fn init_checkpoint(path: &Path, variant: &str, stage1_fnv64: &str) -> Result<(PathBuf, PolicySpec), TrainError> {
    let what = format!("train.init_from {}", path.display());
    let dir = checkpoint::resolve(path)?
        .ok_or_else(|| TrainError::Data { what: what.clone(), detail: "not a checkpoint or run folder".into() })?;
    let ck = Checkpoint::open(&dir)?;
    let spec = PolicySpec::from_extra(&ck.info.extra)
        .map_err(|e| TrainError::Data { what: what.clone(), detail: format!("not a Stage 2 checkpoint: {e}") })?;
    if spec.variant != variant {
        return Err(TrainError::Data {
            what,
            detail: format!("a {} checkpoint, but this run trains {variant}", spec.variant),
        });
    }
    if spec.stage1_weights_fnv64 != stage1_fnv64 {
        return Err(TrainError::Data {
            what,
            detail: format!(
                "trained against Stage 1 weights {}, but data.stage1 holds {stage1_fnv64}",
                spec.stage1_weights_fnv64
            ),
        });
    }
    Ok((dir, spec))
}

/// The import folder `train.init_from` names, refused unless it was made for `want`.
fn imported_generator(path: &Path, want: &MotConfig) -> Result<pretrained::folder::ImportedGenerator, TrainError> {
    let what = format!("train.init_from {}", path.display());
    let g = pretrained::folder::ImportedGenerator::open(path)
        .map_err(|e| TrainError::Data { what: what.clone(), detail: e.to_string() })?;
    let diff = g.differences(want);
    if !diff.is_empty() {
        return Err(TrainError::Data {
            what,
            detail: format!(
                "imported for the {} generator, which is not this run's:\n  {}",
                g.preset,
                diff.join("\n  ")
            ),
        });
    }
    Ok(g)
}

/// The camera pair's video encoder a run uses and the VAE's weights (none for the pixel
/// unshuffle): a resumed run takes the copy its checkpoint carries, a new one
/// `model.video_weights` (an import folder's `vae.safetensors`, or the file itself).
fn video_encoder(
    cfg: &Stage2Config,
    resume_from: Option<&Path>,
    device: &Device,
) -> Result<(VideoEncoder, Option<Vec<u8>>), TrainError> {
    let m = &cfg.model;
    let (bytes, source) = match m.video_encoder.as_str() {
        "wan_vae" => {
            let carried = match resume_from {
                Some(dir) => Checkpoint::open(dir)?.file(policy::spec::VIDEO_ENCODER_FILE),
                None => None,
            };
            let given = Path::new(&m.video_weights);
            let path = match carried {
                Some(p) => p,
                None if given.is_dir() => given.join(pretrained::folder::VAE_FILE),
                None => given.to_path_buf(),
            };
            let bytes = std::fs::read(&path).map_err(crate::io(&path, "reading model.video_weights"))?;
            (Some(bytes), path.display().to_string())
        }
        _ => (None, "model.video_encoder".to_string()),
    };
    let enc = VideoEncoder::build(&m.video_encoder, m.video_pool, bytes.as_deref(), &source, device)
        .map_err(|e| TrainError::Data { what: "model.video_weights".into(), detail: e.to_string() })?;
    Ok((enc, bytes))
}

/// Trains Stage 2 as `cfg` says.
pub fn train(cfg: &Stage2Config, opts: &RunOptions) -> Result<Stage2Report, TrainError> {
    // Evaluation and encoding run here, on as many threads as the workers use together.
    let pool = rayon_pool(cfg.train.threads * cfg.train.workers.max(1))?;
    pool.install(|| train_inner(cfg, opts))
}

/// The options a Stage 2 config is checked for before anything is read: the variant, the
/// generator's widths (also what an import was made for) and whether the video latents'
/// normalization is fitted.
fn checked(cfg: &Stage2Config) -> Result<(Stage2Variant, MotConfig, bool), TrainError> {
    let invalid = |m: String| -> TrainError { config::ConfigError::Invalid(m).into() };
    let variant: Stage2Variant = cfg.variant.parse().map_err(config::ConfigError::Variant)?;
    let mot_cfg = cfg.generator_config()?;
    if cfg.train.batch_size == 0 || cfg.train.grad_accumulation == 0 {
        return Err(invalid("train.batch_size and train.grad_accumulation must be at least 1".into()));
    }
    let (noise, dropout) = (cfg.train.proprio_noise, cfg.train.motion_dropout);
    if !(noise.is_finite() && noise >= 0.0 && (0.0..=1.0).contains(&dropout)) {
        return Err(invalid(format!(
            "train.proprio_noise {noise} and train.motion_dropout {dropout}: expected a noise of at least 0 and a probability in [0, 1]"
        )));
    }
    let fit_video_norm = match cfg.model.video_norm.as_str() {
        "none" => false,
        "channel" => true,
        other => return Err(invalid(format!("model.video_norm {other:?}: expected none or channel"))),
    };
    crate::ema::check_decay(cfg.train.ema_decay)?;
    let action_steps = cfg.train.action_steps;
    if action_steps > 0 && !variant.fast_path() {
        return Err(invalid(format!(
            "train.action_steps {action_steps}: {variant}'s actions read more than the anchors, so there is no action-only step; use 0"
        )));
    }
    Ok((variant, mot_cfg, fit_video_norm))
}

/// The frozen Stage 1 a Stage 2 run (and RDP, for its latent cache) reads: its checkpoint,
/// config, encoder, appearance encoder and the statistics it was trained with.
pub(crate) struct FrozenStage1 {
    /// The checkpoint folder.
    pub dir: PathBuf,
    /// The checkpoint.
    pub ck: Checkpoint,
    /// Its config.
    pub cfg: Stage1Config,
    /// Its weights, on the plain device.
    pub saf: saf::network::SafAutoencoder,
    /// The appearance encoder it was trained with, and its weights (none for the pixel unshuffle).
    pub appearance: (saf::appearance::Appearance, Option<Vec<u8>>),
}

impl FrozenStage1 {
    /// Reads the Stage 1 that `path` (a run or checkpoint folder) names.
    pub(crate) fn open(path: &Path, device: &Device) -> Result<Self, TrainError> {
        let dir = stage1_checkpoint(path)?;
        let ck = Checkpoint::open(&dir)?;
        let cfg: Stage1Config = toml::from_str(&ck.config_toml)
            .map_err(crate::caused(dir.join(checkpoint::CONFIG_FILE).display().to_string()))?;
        let saf = init::with_path_ids(ck.load_weights(cfg.saf().init_autoencoder(device))?);
        let appearance = crate::stage1::checkpoint_appearance(&ck, &cfg.model.appearance, device)?;
        Ok(Self { dir, ck, cfg, saf, appearance })
    }
}

/// Every episode's latent-cache shard (built by rank 0 where missing, read by the others once
/// it is complete), and how many were read and written: `[hits, misses]`.
pub(crate) fn episode_latents(
    data: &super::config::Stage2Data,
    episodes: &[PathBuf],
    s1: &FrozenStage1,
    video: VideoSource<'_>,
    video_bytes: Option<&[u8]>,
    folder: &RunFolder,
    opts: &RunOptions,
) -> Result<(Vec<EpisodeLatents>, [usize; 2]), TrainError> {
    let (world, root) = (folder.world, folder.root);
    // The default 4 x 4 pool and appearance keep the key caches were written under.
    let tag = match &s1.appearance.1 {
        None => "pixel_unshuffle".to_string(),
        Some(b) => format!("wan_vae-{:016x}", checkpoint::fnv64(b)),
    };
    let fnv = &s1.ck.info.weights_fnv64;
    let key = match (video.encoder, video_bytes, &video.clips) {
        (VideoEncoder::Pooled(p), _, _) if p.pool() == 4 => format!("{fnv}-{tag}-v1"),
        (VideoEncoder::Pooled(p), _, _) => format!("{fnv}-{tag}-v1-video-pool{}", p.pool()),
        (_, Some(b), Some(c)) => {
            format!("{fnv}-{tag}-v1-video-wan_vae-{:016x}-clips-s{}-d{}", checkpoint::fnv64(b), c.stride, c.dense)
        }
        _ => unreachable!("a causal encoder is the VAE, built from its weights"),
    };
    if !root {
        world.barrier("rank 0's latent cache", crate::distributed::Patience::Phase)?;
    }
    let mut cache = LatentCache::open(&data.cache_dir, &key)?;
    let contact = ContactThreshold { force_n: data.contact_threshold_n };
    let bar = progress::bar(opts.progress && root, episodes.len() as u64, "latent cache");
    let (mut hits, mut misses) = (0usize, 0usize);
    let plain = &opts.device;
    let stats = &s1.ck.stats;
    // Encoding runs the small Stage 1 networks on one core each: episodes are built side by side.
    let threads = std::thread::available_parallelism().map_or(1, usize::from);
    let shards = cache.get_or_build_all(
        episodes,
        threads,
        |path| encode_episode(path, stats, &s1.saf.encoder, &s1.appearance.0, video, contact, plain),
        |status| {
            match status {
                CacheStatus::Hit => hits += 1,
                CacheStatus::Miss => misses += 1,
            }
            bar.inc(1);
        },
    )?;
    let latents = shards
        .into_iter()
        .zip(episodes)
        .map(|(shard, path)| EpisodeLatents::from_shard(shard, &path.display().to_string()))
        .collect::<Result<Vec<_>, _>>()?;
    bar.finish_and_clear();
    if root {
        world.barrier("rank 0's latent cache", crate::distributed::Patience::Phase)?;
    }
    Ok((latents, [hits, misses]))
}

/// The action encoding `name` (`model.actions`) with the gripper knee `knee_mm`, fitted on the
/// physical action offsets `offsets` gives where it is fitted.
pub(crate) fn fit_actions_named(
    name: &str,
    knee_mm: f32,
    offsets: impl FnOnce() -> Result<Vec<[f32; 7]>, TrainError>,
) -> Result<ActionEncoding, TrainError> {
    Ok(match name {
        "absolute" => ActionEncoding::Absolute,
        "relative" => ActionEncoding::fit_relative(offsets()?.iter().map(|o| o.as_slice())),
        "relative_gripper" => ActionEncoding::fit_relative_gripper(offsets()?.iter().map(|o| o.as_slice())),
        "relative_arm" => ActionEncoding::fit_relative_arm(offsets()?.iter().map(|o| o.as_slice())),
        "relative_gripper_log" | "relative_log" => {
            if !(knee_mm.is_finite() && knee_mm > 0.0) {
                return Err(config::ConfigError::Invalid(format!(
                    "model.gripper_knee_mm {knee_mm}: expected a positive number of millimetres"
                ))
                .into());
            }
            let offsets = offsets()?;
            match name {
                "relative_log" => ActionEncoding::fit_relative_log(&offsets, knee_mm * 1e-3),
                _ => ActionEncoding::fit_relative_gripper_log(offsets.iter().map(|o| o.as_slice()), knee_mm * 1e-3),
            }
        }
        other => {
            return Err(config::ConfigError::Invalid(format!(
                "model.actions {other:?}: expected absolute, relative, relative_arm, relative_gripper, relative_gripper_log or relative_log"
            ))
            .into());
        }
    })
}

/// The normalizations a Stage 2 run trains in, fitted on the training split (a fine-tuned run
/// keeps its starting checkpoint's: its weights were trained in them), and the dataset using them.
struct Encodings {
    actions: ActionEncoding,
    proprio: ProprioEncoding,
    video_norm: VideoNorm,
}

fn fit_encodings(
    cfg: &Stage2Config,
    data: Stage2Dataset,
    train_eps: &[usize],
    stats: &tactile_io::stats::DatasetStats,
    init: Option<&PolicySpec>,
    fit_video_norm: bool,
) -> Result<(Stage2Dataset, Encodings), TrainError> {
    let train_samples = data.samples_of(train_eps);
    let actions = match init {
        Some(spec) => spec.actions.clone(),
        None => fit_actions_named(&cfg.model.actions, cfg.model.gripper_knee_mm, || {
            data.action_offsets(&train_samples, stats)
        })?,
    };
    let data = data.with_actions(actions.clone(), stats)?;
    let proprio = match init {
        Some(spec) => spec.proprio.clone(),
        None if cfg.model.proprio_lags.is_empty() => ProprioEncoding::position(),
        None => {
            let joints = data.physical_joints(train_eps, stats)?;
            ProprioEncoding::fit(&cfg.model.proprio_lags, joints.iter().map(|j| j.as_slice()))
        }
    };
    // The runtime keeps the history window's frames, so a lag must lie inside it.
    proprio
        .validate(data.geometry.history)
        .map_err(|e| config::ConfigError::Refused { key: "model.proprio_lags", source: e.into() })?;
    let data = data.with_proprio(proprio.clone(), stats)?;
    let video_norm = match (init, fit_video_norm) {
        (Some(spec), _) => spec.video_norm.clone(),
        (None, true) => data.fit_video_norm(train_eps)?,
        (None, false) => VideoNorm::identity(),
    };
    let data = data.with_video_norm(video_norm.clone())?;
    Ok((data, Encodings { actions, proprio, video_norm }))
}

/// The causal video encoder's clips (one per chunk start), checked against the chunk's frames;
/// `None` for a per-frame encoder.
fn clip_starts(
    cfg: &Stage2Config,
    encoder: &VideoEncoder,
    geometry: ChunkGeometry,
) -> Result<Option<ClipStarts>, TrainError> {
    if !encoder.is_causal() {
        return Ok(None);
    }
    let clips =
        ClipStarts { geometry, stride: cfg.data.chunk_stride as usize, dense: cfg.data.dense_start_frames as usize };
    if clips.geometry.video_stride != encoder.temporal_factor() {
        return Err(config::ConfigError::Invalid(format!(
            "model.video_encoder = {}: its latents are {} frames apart, the chunk's video frames {}",
            encoder.name(),
            encoder.temporal_factor(),
            clips.geometry.video_stride
        ))
        .into());
    }
    Ok(Some(clips))
}

/// The robot the first episode was recorded on (the policy spec's provenance).
fn recorded_on(episodes: &[PathBuf]) -> Result<Option<String>, TrainError> {
    match episodes.first() {
        Some(p) => Ok(Some(
            tactile_io::episode::EpisodeReader::open(p)
                .map_err(crate::caused(p.display().to_string()))?
                .index()
                .meta
                .robot
                .clone(),
        )),
        None => Ok(None),
    }
}

/// A started model: its weights, optimizer, step and weight average.
type Started = (Stage2Model, ModuleOptimizer, u64, Option<Ema<Stage2Model>>);

/// The seeded model, started from `train.init_from` (a checkpoint or an import folder) on a
/// new run or restored with its optimizer and moving average on a resumed one.
fn start_model(
    cfg: &Stage2Config,
    model: Stage2Model,
    init: Option<&Path>,
    imported: Option<&pretrained::folder::ImportedGenerator>,
    resume_from: Option<&Path>,
) -> Result<Started, TrainError> {
    let mut model = init::seeded(model, cfg.train.seed)?;
    let mut optim = cfg.optim.adamw();
    let mut step = 0u64;
    // With the moving average on, a checkpoint's weights are the average and the trained ones
    // ride along (`RAW_WEIGHTS_FILE`); a resume reads both, and starts the average at the
    // checkpoint's weights where it has none.
    let mut averaged = None;
    match (resume_from, init, imported) {
        (Some(dir), _, _) => {
            (model, optim, step) = resume(dir, model, optim)?;
            averaged = Some(model.valid());
            if let Some(raw) = Checkpoint::open(dir)?.file(RAW_WEIGHTS_FILE) {
                model = init::with_path_ids(checkpoint::load_weights_file(&raw, model)?);
            }
        }
        (None, Some(dir), _) => model = init::with_path_ids(Checkpoint::open(dir)?.load_weights(model)?),
        (None, None, Some(imported)) => {
            model.mot = imported.load_into(model.mot).map_err(|e| TrainError::Data {
                what: format!("train.init_from {}", imported.dir.display()),
                detail: e.to_string(),
            })?;
            model = init::with_path_ids(model);
        }
        (None, None, None) => {}
    }
    let ema = match cfg.train.ema_decay > 0.0 {
        true => Some(Ema::new(averaged.unwrap_or_else(|| model.valid()), cfg.train.ema_decay)?),
        false => None,
    };
    Ok((model, optim, step, ema))
}

/// Stage 2's part of the shared loop ([`crate::stage_loop`]).
struct Stage2Run<'a> {
    cfg: &'a Stage2Config,
    folder: &'a RunFolder,
    variant: Stage2Variant,
    data: Stage2Dataset,
    train_samples: Vec<usize>,
    eval_samples: Vec<usize>,
    decoder_train: saf::network::FoldedDecoder,
    decoder_eval: saf::network::FoldedDecoder,
    workers: Workers,
    precision: Precision,
    model: Trained<Stage2Model>,
    optim: ModuleOptimizer,
    ema: Option<Ema<Stage2Model>>,
    sched: Schedule,
    device: Device,
    /// What every checkpoint records and carries.
    extra: serde_json::Value,
    files: Vec<(&'static str, Vec<u8>)>,
    stats: tactile_io::stats::DatasetStats,
    config_toml: String,
}

impl Stage2Run<'_> {
    /// The weights a checkpoint deploys and the held-out evaluation scores.
    fn policy(&self) -> Stage2Model {
        match &self.ema {
            Some(e) => e.model().clone(),
            None => self.model.get().valid(),
        }
    }

    /// One micro-batch's (or action-only batch's) tensors: the chunks `idx`, augmented, with
    /// the noise of `counter`.
    fn batch(&self, idx: &[usize], counter: u64) -> (Stage2Batch, Noise) {
        let ad = self.device.clone().autodiff();
        let mut batch = self.data.batch(idx, &ad);
        let augment =
            ProprioAugment { joint_noise: self.cfg.train.proprio_noise, motion_dropout: self.cfg.train.motion_dropout };
        if !augment.is_off() {
            let mut rng = augment_rng(self.cfg.train.seed, counter);
            batch.proprio = augment.apply(batch.proprio, &mut rng);
        }
        let noise = draw_noise(&batch, self.cfg.train.seed, counter, &ad);
        (batch, noise)
    }

    /// The joint objective's accumulated, all-reduced gradients over the step's micro-batches,
    /// the loss sums of every rank's rows and the samples they cover.
    fn joint_gradients(&self, step: u64, batch: &[usize]) -> Result<(GradientsParams, Terms, usize), TrainError> {
        let (bs, accum) = (self.cfg.train.batch_size, self.cfg.train.grad_accumulation);
        let world = self.folder.world;
        let model = self.model.get();
        let mut acc = GradientsAccumulator::<Stage2Model>::new();
        let (mut sum, mut n_step) = (Terms::new(), 0usize);
        for (micro, chunk) in batch.chunks(bs).enumerate() {
            let idx: Vec<usize> = chunk.iter().map(|&i| self.train_samples[i]).collect();
            let (batch, noise) = self.batch(&idx, step * accum as u64 + micro as u64);
            let n = batch.len();
            n_step += n;
            // This rank's rows of the micro-batch, their loss scaled by their share of it.
            let mine = crate::distributed::rank_rows(n, world.rank(), world.size());
            let grads = if mine.is_empty() {
                GradientsParams::new()
            } else {
                let share = mine.len() as f64 / n as f64;
                let (grads, named) = batch_gradients(
                    &self.workers,
                    model,
                    &self.decoder_train,
                    &batch.rows(mine.clone()),
                    &noise.rows(mine.clone()),
                    self.variant,
                    self.cfg.weights(),
                    self.precision,
                    share / accum as f64,
                )?;
                add_terms(&mut sum, &named, mine.len() as f64);
                grads
            };
            // Summed over the ranks per micro-batch, as one process sums its shards, so the
            // accumulation adds the same values in the same order.
            acc.accumulate(model, crate::distributed::all_reduce_gradients(model, grads, world)?);
        }
        // The loss sums of every rank's rows.
        Ok((acc.grads(), all_reduce_terms(sum, world)?, n_step))
    }

    /// Action-only step `j` after joint step `step`, at `lr`: its loss.
    fn action_step(&mut self, step: u64, j: u32, lr: f64) -> Result<f64, TrainError> {
        let (bs, steps) = (self.cfg.train.batch_size, self.cfg.train.action_steps);
        let world = self.folder.world;
        let idx = action_step_samples(&self.train_samples, bs, self.cfg.train.seed, step, j);
        let (batch, noise) = self.batch(&idx, (step * u64::from(steps) + u64::from(j)) | (1 << 63));
        let n = batch.len();
        let mine = crate::distributed::rank_rows(n, world.rank(), world.size());
        let model = self.model.get();
        let (grads, mut value) = match mine.is_empty() {
            true => (GradientsParams::new(), [0.0]),
            false => {
                let share = mine.len() as f64 / n as f64;
                let sub = (batch.rows(mine.clone()), noise.rows(mine));
                let (g, v) =
                    action_gradients(&self.workers, model, &sub.0, &sub.1, self.variant, self.precision, share)?;
                (g, [v * share])
            }
        };
        world.all_reduce_sum_f64("the action-only loss all-reduce", &mut value)?;
        if !value[0].is_finite() {
            return Err(TrainError::Diverged { step, loss: value[0] as f32 });
        }
        let mut grads = crate::distributed::all_reduce_gradients(model, grads, world)?;
        clip_global_norm(model, &mut grads, self.cfg.optim.max_grad_norm);
        self.model.optimize(&mut self.optim, lr, grads);
        Ok(value[0])
    }
}

impl Stage for Stage2Run<'_> {
    fn step(&mut self, step: u64, _epoch: u64, batch: &[usize]) -> Result<StepMetrics, TrainError> {
        let (mut grads, sum, n_step) = self.joint_gradients(step, batch)?;
        let mean_total = sum.get("total").copied().unwrap_or(f64::NAN) / n_step.max(1) as f64;
        if !mean_total.is_finite() {
            return Err(TrainError::Diverged { step, loss: mean_total as f32 });
        }
        let grad_norm = clip_global_norm(self.model.get(), &mut grads, self.cfg.optim.max_grad_norm);
        let lr = self.cfg.optim.lr_at(step, self.sched.total());
        self.model.optimize(&mut self.optim, lr, grads);
        let steps = self.cfg.train.action_steps;
        let mut action_only = 0.0;
        for j in 0..steps {
            action_only += self.action_step(step, j, lr)? / f64::from(steps);
        }
        if let Some(e) = self.ema.as_mut() {
            e.update(&self.model.get().valid(), step);
        }
        let mean: Terms = sum.into_iter().map(|(k, v)| (k, v / n_step.max(1) as f64)).collect();
        let message = format!("loss {:.4} | action {:.4}", mean["total"], mean["action"]);
        let mut row: Row = vec![("lr".into(), lr), ("grad_norm".into(), f64::from(grad_norm))];
        row.extend(mean.iter().map(|(k, v)| (k.clone(), *v)));
        if steps > 0 {
            row.push(("action_only".into(), action_only));
        }
        Ok(StepMetrics { row, loss: mean_total, samples: n_step, message })
    }

    fn evaluate(&mut self, step: u64) -> Result<Row, TrainError> {
        let t = held_out_terms(
            &self.policy(),
            &self.decoder_eval,
            &self.data,
            &self.eval_samples,
            self.variant,
            self.cfg,
            &self.device,
        )?;
        Ok(row(step, &t, &[]))
    }

    fn save(&mut self, step: u64) -> Result<PathBuf, TrainError> {
        let mut info = CheckpointInfo::new("stage2", step, step / self.sched.steps_per_epoch());
        info.extra = self.extra.clone();
        info.extra["total_steps"] = serde_json::json!(self.sched.total());
        let bytes = self.optim.into_bytes().map_err(crate::caused("optimizer state"))?;
        let model = self.model.get();
        let mut files: Vec<(&str, &[u8])> = self.files.iter().map(|(n, b)| (*n, b.as_slice())).collect();
        let raw;
        let keep = self.cfg.train.keep_checkpoints;
        let ckpts = &self.folder.ckpts;
        Ok(match &self.ema {
            Some(avg) => {
                raw = checkpoint::weights_bytes(model, Path::new(RAW_WEIGHTS_FILE))?;
                files.push((RAW_WEIGHTS_FILE, raw.as_slice()));
                ckpts.save_with_files(&info, avg.model(), &self.config_toml, &self.stats, Some(&bytes), keep, &files)?
            }
            None => ckpts.save_with_files(&info, model, &self.config_toml, &self.stats, Some(&bytes), keep, &files)?,
        })
    }
}

/// The Stage 1 weights every policy checkpoint carries (so it loads wherever it is copied; the
/// recorded Stage 1 path is provenance only), checked against the hash training started from.
fn stage1_weights(s1: &FrozenStage1) -> Result<Vec<u8>, TrainError> {
    let path = s1.dir.join(checkpoint::WEIGHTS_FILE);
    let bytes = std::fs::read(&path).map_err(crate::io(&path, "reading"))?;
    if format!("{:016x}", checkpoint::fnv64(&bytes)) != s1.ck.info.weights_fnv64 {
        return Err(TrainError::Data {
            what: path.display().to_string(),
            detail: format!("changed while training started: its hash is not {}", s1.ck.info.weights_fnv64),
        });
    }
    Ok(bytes)
}

/// The checkpoint a run fine-tunes (its folder and spec), or the import folder it starts from.
type InitSources = (Option<(PathBuf, PolicySpec)>, Option<pretrained::folder::ImportedGenerator>);

/// Where the generator starts, from `train.init_from`, checked before any data is read: the
/// checkpoint this run fine-tunes (trained on this run's video encoder), or an import folder
/// (`cargo xtask import-weights`: published weights, made for this run's generator), or neither.
fn init_sources(
    cfg: &Stage2Config,
    mot_cfg: &MotConfig,
    variant: Stage2Variant,
    stage1_fnv64: &str,
) -> Result<InitSources, TrainError> {
    let init = match cfg.train.init_from.as_str() {
        "" => return Ok((None, None)),
        p if pretrained::folder::is_import(Path::new(p)) => {
            return Ok((None, Some(imported_generator(Path::new(p), mot_cfg)?)));
        }
        p => init_checkpoint(Path::new(p), variant.name(), stage1_fnv64)?,
    };
    if init.1.video_encoder != cfg.model.video_encoder {
        return Err(config::ConfigError::Invalid(format!(
            "train.init_from {}: trained on the {} video encoder, this run's model.video_encoder is {}",
            init.0.display(),
            init.1.video_encoder,
            cfg.model.video_encoder
        ))
        .into());
    }
    Ok((Some(init), None))
}

/// The columns of `train.jsonl` and `eval.jsonl`.
fn log_columns(cfg: &Stage2Config) -> (Vec<&'static str>, Vec<&'static str>) {
    let mut train_cols = vec!["step", "lr", "grad_norm", "samples_per_s"];
    train_cols.extend(TERMS);
    if cfg.train.action_steps > 0 {
        train_cols.push("action_only");
    }
    let mut eval_cols = vec!["step"];
    eval_cols.extend(TERMS);
    (train_cols, eval_cols)
}

fn train_inner(cfg: &Stage2Config, opts: &RunOptions) -> Result<Stage2Report, TrainError> {
    let started = Instant::now();
    let (variant, mut mot_cfg, fit_video_norm) = checked(cfg)?;
    let folder = RunFolder::open(PathBuf::from(cfg.run_dir()), opts, "Stage 2")?;
    let config_toml = config::to_toml(cfg)?;
    let plain = opts.device.clone();
    let ad = plain.clone().autodiff();
    let s1 = FrozenStage1::open(Path::new(&cfg.data.stage1), &plain)?;
    // `R_tac` is frozen in Stage 2: its folded form computes the same function about three times
    // cheaper (`SafDecoder::fold`).
    let decoder_eval = s1.saf.decoder.fold();
    let decoder_train = s1.ck.load_weights(s1.cfg.saf().init_autoencoder(&ad))?.decoder.freeze().fold();
    let (init, imported) = init_sources(cfg, &mot_cfg, variant, &s1.ck.info.weights_fnv64)?;
    let episodes = episode_files(Path::new(&cfg.data.dir))?;
    let (video_encoder, video_bytes) = video_encoder(cfg, folder.resume_from.as_deref(), &plain)?;
    let geometry = ChunkGeometry::paper();
    // A causal encoder's latents depend on each chunk's start: the cache holds one clip per
    // start the dataset will form (`ChunkGeometry::starts_with_dense`).
    let video = VideoSource { encoder: &video_encoder, clips: clip_starts(cfg, &video_encoder, geometry)? };
    let (latents, cache) = episode_latents(&cfg.data, &episodes, &s1, video, video_bytes.as_deref(), &folder, opts)?;
    let tasks: Vec<String> = latents.iter().map(|e| e.task.clone()).collect();
    let (train_eps, held_eps) = split_by_task(&tasks, cfg.data.held_out_fraction, cfg.train.seed);
    let split =
        crate::stage1::Split { train: file_names(&episodes, &train_eps), held_out: file_names(&episodes, &held_eps) };
    let data = Stage2Dataset::new(latents, geometry, cfg.data.chunk_stride as usize)
        .with_dense_start(cfg.data.dense_start_frames as usize)
        .with_decoded(cfg.loss.decoded_steps);
    data.check_video()?;
    let stats = s1.ck.stats.clone();
    let (data, enc) = fit_encodings(cfg, data, &train_eps, &stats, init.as_ref().map(|i| &i.1), fit_video_norm)?;
    // A fine-tuned run's proprio encoding comes from its checkpoint.
    mot_cfg.proprio_dim = enc.proprio.dim();
    let SampleSplit { train: train_samples, held_out, eval: eval_samples, evaluated_on } =
        sample_split(cfg, &data, &train_eps, &held_eps)?;
    let workers = Workers::new(cfg.train.workers, cfg.train.threads)?;
    let precision = Precision::resolve(&cfg.train.precision, &ad)?;
    // The inputs are read and valid: only now is an earlier run in the folder moved aside.
    folder.claim(opts, &config_toml, |_| Ok(()))?;

    let fresh = Stage2Model::new(mot_cfg, variant, cfg.model.text_len, &ad);
    let init_dir = init.as_ref().map(|i| i.0.as_path());
    let (model, optim, step, ema) =
        start_model(cfg, fresh, init_dir, imported.as_ref(), folder.resume_from.as_deref())?;
    let sched = schedule_of(cfg, train_samples.len());
    let (train_cols, eval_cols) = log_columns(cfg);
    let logs = folder.logs(&train_cols, &eval_cols, step)?;
    let policy_spec = PolicySpec {
        variant: variant.name().into(),
        preset: cfg.model.preset.clone(),
        layers: mot_cfg.layers,
        text_len: cfg.model.text_len,
        contact_threshold_n: cfg.data.contact_threshold_n,
        appearance: s1.cfg.model.appearance.clone(),
        saf: SafWidths::of(&s1.cfg.saf()),
        stage1_checkpoint: s1.dir.display().to_string(),
        stage1_weights_fnv64: s1.ck.info.weights_fnv64.clone(),
        video_latent: data.episodes.first().map(|e| e.video_dims),
        actions: enc.actions,
        proprio: enc.proprio,
        action_width: match cfg.model.action_width[..] {
            [hidden, ffn] => Some([hidden, ffn]),
            _ => None,
        },
        video_norm: enc.video_norm,
        geometry: data.geometry,
        video_pool: cfg.model.video_pool,
        video_encoder: video_encoder.name().into(),
        recorded_on: recorded_on(&episodes)?,
    };
    let extra = serde_json::json!({
        "variant": variant.name(),
        "stage1_checkpoint": s1.dir.display().to_string(),
        "stage1_weights_fnv64": s1.ck.info.weights_fnv64,
        "data_dir": cfg.data.dir,
        "split": split,
        "weights": if ema.is_some() { "moving average" } else { "trained" },
        "ema_decay": cfg.train.ema_decay,
        policy::spec::EXTRA_KEY: policy_spec,
    });
    let mut files = vec![(policy::spec::STAGE1_WEIGHTS_FILE, stage1_weights(&s1)?)];
    files.extend(s1.appearance.1.clone().map(|a| (policy::spec::APPEARANCE_FILE, a)));
    files.extend(video_bytes.map(|v| (policy::spec::VIDEO_ENCODER_FILE, v)));
    let mut run = Stage2Run {
        cfg,
        folder: &folder,
        variant,
        data,
        train_samples,
        eval_samples,
        decoder_train,
        decoder_eval,
        workers,
        precision,
        model: Trained::new(model),
        optim,
        ema,
        sched,
        device: plain,
        extra,
        files,
        stats,
        config_toml,
    };
    let out = stage_loop::run(&mut run, &folder, sched, step, logs, opts, variant.name())?;
    let samples = [run.train_samples.len(), held_out];
    folder.report(|| stage2_report(&folder, variant, &out, samples, evaluated_on, cache, started))
}

/// A run's chunks by use.
struct SampleSplit {
    /// The training chunks.
    train: Vec<usize>,
    /// How many are held out.
    held_out: usize,
    /// The chunks every evaluation runs on.
    eval: Vec<usize>,
    /// Which they are: `held-out`, or `training` when none are held out.
    evaluated_on: &'static str,
}

/// The training chunks, the number held out, the evaluation's chunks (`data.eval_samples`
/// spread evenly over the held-out ones, or over the training ones when none are held out) and
/// which of the two they are.
fn sample_split(
    cfg: &Stage2Config,
    data: &Stage2Dataset,
    train_eps: &[usize],
    held_eps: &[usize],
) -> Result<SampleSplit, TrainError> {
    let train_samples = data.samples_of(train_eps);
    let held_out = data.samples_of(held_eps);
    // With nothing held out the evaluation runs on training chunks, and says so.
    let (held_all, evaluated_on) =
        if held_out.is_empty() { (train_samples.clone(), "training") } else { (held_out.clone(), "held-out") };
    let k = (cfg.data.eval_samples as usize).clamp(1, held_all.len().max(1));
    let eval_samples: Vec<usize> = (0..k).map(|i| held_all[i * held_all.len() / k]).collect();
    if train_samples.is_empty() {
        return Err(TrainError::Data { what: cfg.data.dir.clone(), detail: "no training chunks".into() });
    }
    Ok(SampleSplit { train: train_samples, held_out: held_out.len(), eval: eval_samples, evaluated_on })
}

/// The step schedule over `samples` training chunks.
fn schedule_of(cfg: &Stage2Config, samples: usize) -> Schedule {
    Schedule {
        samples,
        per_step: cfg.train.batch_size * cfg.train.grad_accumulation,
        epochs: cfg.train.epochs,
        max_steps: cfg.train.max_steps,
        seed: cfg.train.seed,
        eval_every: cfg.train.eval_every,
        checkpoint_every: cfg.train.checkpoint_every,
    }
}

/// The run's report (and its figures) once the loop has ended with `out`.
fn stage2_report(
    folder: &RunFolder,
    variant: Stage2Variant,
    out: &stage_loop::Outcome,
    samples: [usize; 2],
    evaluated_on: &str,
    cache: [usize; 2],
    started: Instant,
) -> Result<Stage2Report, TrainError> {
    let eval_rows = read_rows(&folder.dir.join("eval.jsonl"))?;
    let to_terms = |r: &Row| -> Terms { r.iter().filter(|(k, _)| k != "step").cloned().collect() };
    write_figures(&folder.dir, variant)?;
    Ok(Stage2Report {
        variant: variant.name().into(),
        run_dir: folder.dir.clone(),
        checkpoint: out.checkpoint.clone(),
        steps: out.steps,
        samples,
        evaluated_on: evaluated_on.into(),
        cache,
        initial: eval_rows.first().map(to_terms).unwrap_or_default(),
        last: eval_rows.last().map(to_terms).unwrap_or_default(),
        wall_s: started.elapsed().as_secs_f64(),
        samples_per_s: out.samples_per_s,
    })
}

/// The file names of the episodes `ix`.
pub(crate) fn file_names(episodes: &[PathBuf], ix: &[usize]) -> Vec<String> {
    ix.iter().map(|&i| episodes[i].file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default()).collect()
}

/// `loss.{png,svg}` (training and held-out totals) and `loss_terms.{png,svg}` (every held-out
/// term) of a Stage 2 run folder.
pub fn write_figures(run_dir: &Path, variant: Stage2Variant) -> Result<(), TrainError> {
    let train = read_rows(&run_dir.join("train.jsonl"))?;
    let eval = read_rows(&run_dir.join("eval.jsonl"))?;
    let raw = column(&train, "total");
    let window = (raw.len() / 50).max(1) | 1;
    plots::LineChart::new(format!("Stage 2 loss ({variant})"), "optimizer step", "weighted total")
        .log_y()
        .with(plots::Series::new(format!("train (moving mean of {window})"), smooth(&raw, window)))
        .with(plots::Series::new("held-out", column(&eval, "total")))
        .save(run_dir.join("loss"))?;
    let mut chart =
        plots::LineChart::new(format!("Stage 2 held-out terms ({variant})"), "optimizer step", "loss term").log_y();
    for term in ["video", "action", "tac_latent", "tac_decoded", "contact"] {
        let points = column(&eval, term);
        if !points.is_empty() && points.iter().all(|p| p.1 > 0.0) {
            chart = chart.with(plots::Series::new(term, points));
        }
    }
    chart.save(run_dir.join("loss_terms"))?;
    Ok(())
}
