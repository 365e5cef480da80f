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
use checkpoint::{Checkpoint, CheckpointInfo, CheckpointSet};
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
use crate::metrics::{MetricsLog, Row, column, read_rows, smooth};
use crate::optim::clip_global_norm;
use crate::parallel::Workers;
use crate::precision::Precision;
use crate::run::{check_run_dir, claim_run_dir, progress_bar, rayon_pool, resume, total_steps};
use crate::stage1::data::{episode_files, epoch_order, split_by_task};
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
    use rand::SeedableRng;
    rand_chacha::ChaCha8Rng::seed_from_u64(checkpoint::fnv64(
        &[seed.to_le_bytes(), counter.to_le_bytes(), *b"proprio!"].concat(),
    ))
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
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(checkpoint::fnv64(
        &[&seed.to_le_bytes()[..], &step.to_le_bytes(), &j.to_le_bytes(), b"actions!"].concat(),
    ));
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

fn train_inner(cfg: &Stage2Config, opts: &RunOptions) -> Result<Stage2Report, TrainError> {
    let started = Instant::now();
    let variant: Stage2Variant = cfg.variant.parse().map_err(config::ConfigError::Variant)?;
    // The generator's widths, before any data is read (also what an import was made for).
    let mot_cfg = cfg.generator_config()?;
    if cfg.train.batch_size == 0 || cfg.train.grad_accumulation == 0 {
        return Err(config::ConfigError::Invalid(
            "train.batch_size and train.grad_accumulation must be at least 1".into(),
        )
        .into());
    }
    let (noise, dropout) = (cfg.train.proprio_noise, cfg.train.motion_dropout);
    if !(noise.is_finite() && noise >= 0.0 && (0.0..=1.0).contains(&dropout)) {
        return Err(config::ConfigError::Invalid(format!(
            "train.proprio_noise {noise} and train.motion_dropout {dropout}: expected a noise of at least 0 and a probability in [0, 1]"
        ))
        .into());
    }
    let fit_video_norm = match cfg.model.video_norm.as_str() {
        "none" => false,
        "channel" => true,
        other => {
            return Err(
                config::ConfigError::Invalid(format!("model.video_norm {other:?}: expected none or channel")).into()
            );
        }
    };
    let run_dir = PathBuf::from(cfg.run_dir());
    let ckpts = CheckpointSet::new(run_dir.join("checkpoints"));
    let resume_from = check_run_dir(&run_dir, &ckpts, opts)?;
    // The job's ranks (one without `mpirun`): every rank reads the same run folder before rank 0
    // may claim it; rank 0 alone writes checkpoints, metrics, figures and the cache.
    let world = crate::distributed::world();
    let root = world.is_root();
    world.barrier("the start of Stage 2", crate::distributed::Patience::Step)?;
    let config_toml = config::to_toml(cfg)?;

    // Frozen Stage 1 modules.
    let s1_dir = stage1_checkpoint(Path::new(&cfg.data.stage1))?;
    let s1 = Checkpoint::open(&s1_dir)?;
    let s1_cfg: Stage1Config = toml::from_str(&s1.config_toml)
        .map_err(crate::caused(s1_dir.join(checkpoint::CONFIG_FILE).display().to_string()))?;
    let plain = opts.device.clone();
    let ad = plain.clone().autodiff();
    let saf = init::with_path_ids(s1.load_weights(s1_cfg.saf().init_autoencoder(&plain))?);
    // The frozen appearance encoder Stage 1 was trained with (its weights ride along in every
    // checkpoint of this run, for the robot).
    let (appearance, appearance_bytes) = crate::stage1::checkpoint_appearance(&s1, &s1_cfg.model.appearance, &plain)?;
    // `R_tac` is frozen in Stage 2: its folded form computes the same function about three times
    // cheaper (`SafDecoder::fold`).
    let decoder_eval = saf.decoder.fold();
    let decoder_train = s1.load_weights(s1_cfg.saf().init_autoencoder(&ad))?.decoder.freeze().fold();
    let stats = s1.stats.clone();
    // `train.init_from`: the checkpoint this run fine-tunes, checked before any data is read.
    // An import folder (`cargo xtask import-weights`) starts the generator from published
    // weights instead; it must have been made for this run's generator.
    let (init, imported) = match cfg.train.init_from.as_str() {
        "" => (None, None),
        p if pretrained::folder::is_import(Path::new(p)) => (None, Some(imported_generator(Path::new(p), &mot_cfg)?)),
        p => (Some(init_checkpoint(Path::new(p), variant.name(), &s1.info.weights_fnv64)?), None),
    };

    // The latent cache.
    let episodes = episode_files(Path::new(&cfg.data.dir))?;
    if let Some((dir, spec)) = &init
        && spec.video_encoder != cfg.model.video_encoder
    {
        return Err(config::ConfigError::Invalid(format!(
            "train.init_from {}: trained on the {} video encoder, this run's model.video_encoder is {}",
            dir.display(),
            spec.video_encoder,
            cfg.model.video_encoder
        ))
        .into());
    }
    let (video_encoder, video_bytes) = video_encoder(cfg, resume_from.as_deref(), &plain)?;
    let geometry = ChunkGeometry::paper();
    // A causal encoder's latents depend on each chunk's start: the cache holds one clip per
    // start the dataset will form (`ChunkGeometry::starts_with_dense`).
    let clips = video_encoder.is_causal().then_some(ClipStarts {
        geometry,
        stride: cfg.data.chunk_stride as usize,
        dense: cfg.data.dense_start_frames as usize,
    });
    if let Some(c) = &clips
        && c.geometry.video_stride != video_encoder.temporal_factor()
    {
        return Err(config::ConfigError::Invalid(format!(
            "model.video_encoder = {}: its latents are {} frames apart, the chunk's video frames {}",
            video_encoder.name(),
            video_encoder.temporal_factor(),
            c.geometry.video_stride
        ))
        .into());
    }
    // The default 4 x 4 pool and appearance keep the key caches were written under.
    let tag = match &appearance_bytes {
        None => "pixel_unshuffle".to_string(),
        Some(b) => format!("wan_vae-{:016x}", checkpoint::fnv64(b)),
    };
    let key = match (&video_encoder, &video_bytes, &clips) {
        (VideoEncoder::Pooled(p), _, _) if p.pool() == 4 => format!("{}-{tag}-v1", s1.info.weights_fnv64),
        (VideoEncoder::Pooled(p), _, _) => format!("{}-{tag}-v1-video-pool{}", s1.info.weights_fnv64, p.pool()),
        (_, Some(b), Some(c)) => format!(
            "{}-{tag}-v1-video-wan_vae-{:016x}-clips-s{}-d{}",
            s1.info.weights_fnv64,
            checkpoint::fnv64(b),
            c.stride,
            c.dense
        ),
        _ => unreachable!("a causal encoder is the VAE, built from its weights"),
    };
    // Rank 0 builds the cache; the others read it once it is complete.
    if !root {
        world.barrier("rank 0's latent cache", crate::distributed::Patience::Phase)?;
    }
    let mut cache = LatentCache::open(&cfg.data.cache_dir, &key)?;
    let contact = ContactThreshold { force_n: cfg.data.contact_threshold_n };
    let bar = progress_bar(opts.progress && root, episodes.len() as u64, "latent cache");
    let (mut hits, mut misses) = (0usize, 0usize);
    // Encoding runs the small Stage 1 networks on one core each: episodes are built side by side.
    let threads = std::thread::available_parallelism().map_or(1, usize::from);
    let shards = cache.get_or_build_all(
        &episodes,
        threads,
        |path| {
            let video = VideoSource { encoder: &video_encoder, clips };
            encode_episode(path, &stats, &saf.encoder, &appearance, video, contact, &plain)
        },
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
        .zip(&episodes)
        .map(|(shard, path)| EpisodeLatents::from_shard(shard, &path.display().to_string()))
        .collect::<Result<Vec<_>, _>>()?;
    bar.finish_and_clear();
    if root {
        world.barrier("rank 0's latent cache", crate::distributed::Patience::Phase)?;
    }
    let tasks: Vec<String> = latents.iter().map(|e| e.task.clone()).collect();
    let (train_eps, held_eps) = split_by_task(&tasks, cfg.data.held_out_fraction, cfg.train.seed);
    let names = |ix: &[usize]| -> Vec<String> {
        ix.iter()
            .map(|&i| episodes[i].file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default())
            .collect()
    };
    let split = crate::stage1::Split { train: names(&train_eps), held_out: names(&held_eps) };
    let data = Stage2Dataset::new(latents, geometry, cfg.data.chunk_stride as usize)
        .with_dense_start(cfg.data.dense_start_frames as usize)
        .with_decoded(cfg.loss.decoded_steps);
    data.check_video()?;
    let train_samples = data.samples_of(&train_eps);
    let actions = match cfg.model.actions.as_str() {
        "absolute" => ActionEncoding::Absolute,
        "relative" => {
            let offsets = data.action_offsets(&train_samples, &stats)?;
            ActionEncoding::fit_relative(offsets.iter().map(|o| o.as_slice()))
        }
        "relative_gripper" => {
            let offsets = data.action_offsets(&train_samples, &stats)?;
            ActionEncoding::fit_relative_gripper(offsets.iter().map(|o| o.as_slice()))
        }
        "relative_gripper_log" => {
            let knee = cfg.model.gripper_knee_mm;
            if !(knee.is_finite() && knee > 0.0) {
                return Err(config::ConfigError::Invalid(format!(
                    "model.gripper_knee_mm {knee}: expected a positive number of millimetres"
                ))
                .into());
            }
            let offsets = data.action_offsets(&train_samples, &stats)?;
            ActionEncoding::fit_relative_gripper_log(offsets.iter().map(|o| o.as_slice()), knee * 1e-3)
        }
        other => {
            return Err(config::ConfigError::Invalid(format!(
                "model.actions {other:?}: expected absolute, relative, relative_gripper or relative_gripper_log"
            ))
            .into());
        }
    };
    // A fine-tuned run keeps the normalizations its starting weights were trained in.
    let actions = init.as_ref().map_or(actions, |(_, spec)| spec.actions.clone());
    let data = data.with_actions(actions.clone(), &stats)?;
    let proprio = if cfg.model.proprio_lags.is_empty() {
        ProprioEncoding::position()
    } else {
        let joints = data.physical_joints(&train_eps, &stats)?;
        ProprioEncoding::fit(&cfg.model.proprio_lags, joints.iter().map(|j| j.as_slice()))
    };
    let proprio = init.as_ref().map_or(proprio, |(_, spec)| spec.proprio.clone());
    // The runtime keeps the history window's frames, so a lag must lie inside it.
    proprio
        .validate(data.geometry.history)
        .map_err(|e| config::ConfigError::Refused { key: "model.proprio_lags", source: e.into() })?;
    let data = data.with_proprio(proprio.clone(), &stats)?;
    let video_norm = match fit_video_norm {
        true => data.fit_video_norm(&train_eps)?,
        false => VideoNorm::identity(),
    };
    let video_norm = init.as_ref().map_or(video_norm, |(_, spec)| spec.video_norm.clone());
    let data = data.with_video_norm(video_norm.clone())?;
    let mut mot_cfg = mot_cfg;
    // A fine-tuned run's proprio encoding comes from its checkpoint.
    mot_cfg.proprio_dim = proprio.dim();
    let action_width = match cfg.model.action_width[..] {
        [hidden, ffn] => Some([hidden, ffn]),
        _ => None,
    };
    let held_out = data.samples_of(&held_eps);
    // With nothing held out the evaluation runs on training chunks, and says so.
    let (held_all, evaluated_on) =
        if held_out.is_empty() { (train_samples.clone(), "training") } else { (held_out.clone(), "held-out") };
    let k = (cfg.data.eval_samples as usize).clamp(1, held_all.len().max(1));
    let eval_samples: Vec<usize> = (0..k).map(|i| held_all[i * held_all.len() / k]).collect();
    if train_samples.is_empty() {
        return Err(TrainError::Data { what: cfg.data.dir.clone(), detail: "no training chunks".into() });
    }
    let workers = Workers::new(cfg.train.workers, cfg.train.threads)?;
    let precision = Precision::resolve(&cfg.train.precision, &ad)?;
    crate::ema::check_decay(cfg.train.ema_decay)?;
    let action_steps = cfg.train.action_steps;
    if action_steps > 0 && !variant.fast_path() {
        return Err(config::ConfigError::Invalid(format!(
            "train.action_steps {action_steps}: {variant}'s actions read more than the anchors, so there is no action-only step; use 0"
        ))
        .into());
    }
    // The inputs are read and valid: only now is an earlier run in the folder moved aside.
    if root {
        claim_run_dir(&run_dir, opts)?;
        std::fs::write(run_dir.join("config.toml"), &config_toml)
            .map_err(crate::io(&run_dir, "writing config.toml"))?;
    }
    world.barrier("rank 0's run folder", crate::distributed::Patience::Step)?;

    // Model and optimizer.
    let mut model = init::seeded(Stage2Model::new(mot_cfg, variant, cfg.model.text_len, &ad), cfg.train.seed)?;
    let mut optim = cfg.optim.adamw();
    let mut step = 0u64;
    // With the moving average on, a checkpoint's weights are the average and the trained ones
    // ride along (`RAW_WEIGHTS_FILE`); a resume reads both, and starts the average at the
    // checkpoint's weights where it has none.
    let mut averaged = None;
    if let (Some((dir, _)), None) = (&init, &resume_from) {
        model = init::with_path_ids(Checkpoint::open(dir)?.load_weights(model)?);
    }
    if let (Some(imported), None) = (&imported, &resume_from) {
        model.mot = imported.load_into(model.mot).map_err(|e| TrainError::Data {
            what: format!("train.init_from {}", imported.dir.display()),
            detail: e.to_string(),
        })?;
        model = init::with_path_ids(model);
    }
    if let Some(dir) = &resume_from {
        (model, optim, step) = resume(dir, model, optim)?;
        averaged = Some(model.valid());
        if let Some(raw) = Checkpoint::open(dir)?.file(RAW_WEIGHTS_FILE) {
            model = init::with_path_ids(checkpoint::load_weights_file(&raw, model)?);
        }
    }
    let mut ema = match cfg.train.ema_decay > 0.0 {
        true => Some(Ema::new(averaged.unwrap_or_else(|| model.valid()), cfg.train.ema_decay)?),
        false => None,
    };
    // The weights a checkpoint deploys and the held-out evaluation scores.
    let policy = |model: &Stage2Model, ema: &Option<Ema<Stage2Model>>| match ema {
        Some(e) => e.model().clone(),
        None => model.valid(),
    };

    let (bs, accum) = (cfg.train.batch_size, cfg.train.grad_accumulation);
    let per_step = bs * accum;
    let steps_per_epoch = train_samples.len().div_ceil(per_step) as u64;
    let total = total_steps(cfg.train.epochs, cfg.train.max_steps, steps_per_epoch);
    let resume_after = resume_from.as_ref().map(|_| step);
    let mut train_cols = vec!["step", "lr", "grad_norm", "samples_per_s"];
    train_cols.extend(TERMS);
    if action_steps > 0 {
        train_cols.push("action_only");
    }
    let mut eval_cols = vec!["step"];
    eval_cols.extend(TERMS);
    let mut train_log = root.then(|| MetricsLog::open(&run_dir, "train", &train_cols, resume_after)).transpose()?;
    let mut eval_log = root.then(|| MetricsLog::open(&run_dir, "eval", &eval_cols, resume_after)).transpose()?;
    let eval_now =
        |model: &Stage2Model| held_out_terms(model, &decoder_eval, &data, &eval_samples, variant, cfg, &plain);
    if let (0, Some(log)) = (step, eval_log.as_mut()) {
        log.write(&row(0, &eval_now(&policy(&model, &ema))?, &[]))?;
    }
    let policy_spec = PolicySpec {
        variant: variant.name().into(),
        preset: cfg.model.preset.clone(),
        layers: mot_cfg.layers,
        text_len: cfg.model.text_len,
        contact_threshold_n: cfg.data.contact_threshold_n,
        appearance: s1_cfg.model.appearance.clone(),
        saf: SafWidths::of(&s1_cfg.saf()),
        stage1_checkpoint: s1_dir.display().to_string(),
        stage1_weights_fnv64: s1.info.weights_fnv64.clone(),
        video_latent: data.episodes.first().map(|e| e.video_dims),
        actions,
        proprio,
        action_width,
        video_norm,
        geometry: data.geometry,
        video_pool: cfg.model.video_pool,
        video_encoder: video_encoder.name().into(),
        recorded_on: match episodes.first() {
            Some(p) => Some(
                tactile_io::episode::EpisodeReader::open(p)
                    .map_err(crate::caused(p.display().to_string()))?
                    .index()
                    .meta
                    .robot
                    .clone(),
            ),
            None => None,
        },
    };
    // Every policy checkpoint carries the frozen Stage 1 weights it was trained against, so it
    // loads wherever it is copied (the recorded Stage 1 path is provenance only).
    let s1_weights_path = s1_dir.join(checkpoint::WEIGHTS_FILE);
    let s1_weights = std::fs::read(&s1_weights_path).map_err(crate::io(&s1_weights_path, "reading"))?;
    if format!("{:016x}", checkpoint::fnv64(&s1_weights)) != s1.info.weights_fnv64 {
        return Err(TrainError::Data {
            what: s1_weights_path.display().to_string(),
            detail: format!("changed while training started: its hash is not {}", s1.info.weights_fnv64),
        });
    }
    let save = |model: &Stage2Model, ema: &Option<Ema<Stage2Model>>, optim: &ModuleOptimizer, step: u64| {
        let mut info = CheckpointInfo::new("stage2", step, step / steps_per_epoch);
        info.extra = serde_json::json!({
            "variant": variant.name(),
            "stage1_checkpoint": s1_dir.display().to_string(),
            "stage1_weights_fnv64": s1.info.weights_fnv64,
            "total_steps": total,
            "data_dir": cfg.data.dir,
            "split": split,
            "weights": if ema.is_some() { "moving average" } else { "trained" },
            "ema_decay": cfg.train.ema_decay,
            policy::spec::EXTRA_KEY: policy_spec,
        });
        let bytes = optim.into_bytes().map_err(crate::caused("optimizer state"))?;
        let raw = match ema {
            Some(_) => checkpoint::weights_bytes(model, Path::new(RAW_WEIGHTS_FILE))?,
            None => Vec::new(),
        };
        let mut files: Vec<(&str, &[u8])> = vec![(policy::spec::STAGE1_WEIGHTS_FILE, s1_weights.as_slice())];
        if let Some(a) = &appearance_bytes {
            files.push((policy::spec::APPEARANCE_FILE, a.as_slice()));
        }
        if let Some(v) = &video_bytes {
            files.push((policy::spec::VIDEO_ENCODER_FILE, v.as_slice()));
        }
        let keep = cfg.train.keep_checkpoints;
        let saved = match ema {
            Some(avg) => {
                files.push((RAW_WEIGHTS_FILE, raw.as_slice()));
                ckpts.save_with_files(&info, avg.model(), &config_toml, &stats, Some(&bytes), keep, &files)?
            }
            None => ckpts.save_with_files(&info, model, &config_toml, &stats, Some(&bytes), keep, &files)?,
        };
        Ok::<_, TrainError>(saved)
    };

    let w = cfg.weights();
    let stop = opts.stop_after.map_or(total, |s| s.min(total));
    let bar = progress_bar(opts.progress && root, total, variant.name());
    bar.set_position(step);
    let (mut order_epoch, mut order) = (u64::MAX, Vec::new());
    let (mut trained, mut train_time) = (0usize, 0f64);
    let mut last_ckpt = resume_from.clone();
    let augment = ProprioAugment { joint_noise: cfg.train.proprio_noise, motion_dropout: cfg.train.motion_dropout };
    while step < stop {
        let epoch = step / steps_per_epoch;
        if epoch != order_epoch {
            order = epoch_order(train_samples.len(), cfg.train.seed, epoch);
            order_epoch = epoch;
        }
        let t0 = Instant::now();
        let pos = (step % steps_per_epoch) as usize * per_step;
        let mut acc = GradientsAccumulator::<Stage2Model>::new();
        let mut sum = Terms::new();
        let mut n_step = 0usize;
        for micro in 0..accum {
            let lo = pos + micro * bs;
            if lo >= order.len() {
                break;
            }
            let idx: Vec<usize> = order[lo..(lo + bs).min(order.len())].iter().map(|&i| train_samples[i]).collect();
            let mut batch = data.batch(&idx, &ad);
            let counter = step * accum as u64 + micro as u64;
            if !augment.is_off() {
                let mut rng = augment_rng(cfg.train.seed, counter);
                batch.proprio = augment.apply(batch.proprio, &mut rng);
            }
            let noise = draw_noise(&batch, cfg.train.seed, counter, &ad);
            let n = batch.len();
            n_step += n;
            // This rank's rows of the micro-batch, their loss scaled by their share of it.
            let mine = crate::distributed::rank_rows(n, world.rank(), world.size());
            let grads = if mine.is_empty() {
                GradientsParams::new()
            } else {
                let share = mine.len() as f64 / n as f64;
                let (grads, named) = batch_gradients(
                    &workers,
                    &model,
                    &decoder_train,
                    &batch.rows(mine.clone()),
                    &noise.rows(mine.clone()),
                    variant,
                    w,
                    precision,
                    share / accum as f64,
                )?;
                add_terms(&mut sum, &named, mine.len() as f64);
                grads
            };
            // Summed over the ranks per micro-batch, as one process sums its shards, so the
            // accumulation adds the same values in the same order.
            acc.accumulate(&model, crate::distributed::all_reduce_gradients(&model, grads, world)?);
        }
        // The loss sums of every rank's rows.
        let sum = all_reduce_terms(sum, world)?;
        let mean_total = sum.get("total").copied().unwrap_or(f64::NAN) / n_step.max(1) as f64;
        if !mean_total.is_finite() {
            return Err(TrainError::Diverged { step, loss: mean_total as f32 });
        }
        let mut grads = acc.grads();
        let grad_norm = clip_global_norm(&model, &mut grads, cfg.optim.max_grad_norm);
        let lr = cfg.optim.lr_at(step, total);
        model = optim.step(lr, model, grads);
        let mut action_only = 0.0;
        for j in 0..action_steps {
            let idx = action_step_samples(&train_samples, bs, cfg.train.seed, step, j);
            let mut batch = data.batch(&idx, &ad);
            let counter = (step * u64::from(action_steps) + u64::from(j)) | (1 << 63);
            if !augment.is_off() {
                let mut rng = augment_rng(cfg.train.seed, counter);
                batch.proprio = augment.apply(batch.proprio, &mut rng);
            }
            let noise = draw_noise(&batch, cfg.train.seed, counter, &ad);
            let n = batch.len();
            let mine = crate::distributed::rank_rows(n, world.rank(), world.size());
            let (grads, mut value) = match mine.is_empty() {
                true => (GradientsParams::new(), [0.0]),
                false => {
                    let share = mine.len() as f64 / n as f64;
                    let sub = (batch.rows(mine.clone()), noise.rows(mine));
                    let (g, v) = action_gradients(&workers, &model, &sub.0, &sub.1, variant, precision, share)?;
                    (g, [v * share])
                }
            };
            world.all_reduce_sum_f64("the action-only loss all-reduce", &mut value)?;
            let value = value[0];
            if !value.is_finite() {
                return Err(TrainError::Diverged { step, loss: value as f32 });
            }
            let mut grads = crate::distributed::all_reduce_gradients(&model, grads, world)?;
            action_only += value / f64::from(action_steps);
            clip_global_norm(&model, &mut grads, cfg.optim.max_grad_norm);
            model = optim.step(lr, model, grads);
        }
        if let Some(e) = ema.as_mut() {
            e.update(&model.valid(), step);
        }
        let dt = t0.elapsed().as_secs_f64();
        step += 1;
        trained += n_step;
        train_time += dt;
        let mean: Terms = sum.into_iter().map(|(k, v)| (k, v / n_step.max(1) as f64)).collect();
        let mut extra = vec![("lr", lr), ("grad_norm", f64::from(grad_norm)), ("samples_per_s", n_step as f64 / dt)];
        if action_steps > 0 {
            extra.push(("action_only", action_only));
        }
        if let Some(log) = train_log.as_mut() {
            log.write(&row(step, &mean, &extra))?;
        }
        bar.set_position(step);
        bar.set_message(format!(
            "loss {:.4} | action {:.4} | {:.1} samples/s",
            mean["total"],
            mean["action"],
            trained as f64 / train_time
        ));
        let at_end = step == stop;
        if let Some(log) = eval_log.as_mut()
            && (at_end || (cfg.train.eval_every > 0 && step.is_multiple_of(cfg.train.eval_every)))
        {
            log.write(&row(step, &eval_now(&policy(&model, &ema))?, &[]))?;
        }
        if root && (at_end || (cfg.train.checkpoint_every > 0 && step.is_multiple_of(cfg.train.checkpoint_every))) {
            for log in [&mut train_log, &mut eval_log].into_iter().flatten() {
                log.flush()?;
            }
            last_ckpt = Some(save(&model, &ema, &optim, step)?);
        }
    }
    bar.finish_and_clear();
    if !root {
        // Rank 0 writes the checkpoint, the figures and the report; every rank returns it.
        world.barrier("rank 0's report", crate::distributed::Patience::Phase)?;
        let path = run_dir.join("report.json");
        let text = std::fs::read_to_string(&path).map_err(crate::io(&path, "reading"))?;
        return serde_json::from_str(&text).map_err(crate::caused(path.display().to_string()));
    }
    for log in [&mut train_log, &mut eval_log].into_iter().flatten() {
        log.flush()?;
    }
    let last_ckpt = match last_ckpt {
        Some(c) => c,
        None => save(&model, &ema, &optim, step)?,
    };
    let eval_rows = read_rows(&run_dir.join("eval.jsonl"))?;
    let to_terms = |r: &Row| -> Terms { r.iter().filter(|(k, _)| k != "step").cloned().collect() };
    write_figures(&run_dir, variant)?;
    let report = Stage2Report {
        variant: variant.name().into(),
        run_dir: run_dir.clone(),
        checkpoint: last_ckpt,
        steps: step,
        samples: [train_samples.len(), held_out.len()],
        evaluated_on: evaluated_on.into(),
        cache: [hits, misses],
        initial: eval_rows.first().map(to_terms).unwrap_or_default(),
        last: eval_rows.last().map(to_terms).unwrap_or_default(),
        wall_s: started.elapsed().as_secs_f64(),
        samples_per_s: if train_time > 0.0 { trained as f64 / train_time } else { 0.0 },
    };
    let json = serde_json::to_string_pretty(&report).map_err(crate::caused("report"))?;
    std::fs::write(run_dir.join("report.json"), json).map_err(crate::io(&run_dir, "writing report.json"))?;
    world.barrier("rank 0's report", crate::distributed::Patience::Phase)?;
    Ok(report)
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
