//! Learning-sanity checks: what training caches for a frame equals what the runtime builds from
//! the same observation (train/deploy parity, the proprio displacement terms included), and the action targets the trainer builds decode
//! back to the recorded actions through the policy's own encoding; with the Wan2.2 VAE as the
//! appearance encoder, the robot's tactile latents equal the cached ones too.

use std::path::{Path, PathBuf};

use deploy::{PolicyRuntime, RuntimeOptions};
use tactile_io::demo::DemoConfig;
use tactile_io::episode::{EpisodeReader, EpisodeWriter, SyncConfig, WriterConfig};
use tactile_io::payload::EpisodeOutcome;
use trainer::stage1::{RunOptions, Stage1Config};
use trainer::stage2::data::{EpisodeLatents, Stage2Dataset};
use trainer::stage2::{ChunkGeometry, LatentCache, Stage2Config, train};

fn episodes(dir: &Path) -> Vec<PathBuf> {
    std::fs::create_dir_all(dir).unwrap();
    (0..2)
        .map(|i| {
            let demo = DemoConfig { n_frames: 48, seed: 7 + i, ..DemoConfig::tiny() };
            let path = dir.join(format!("{}_{i}.mcap", demo.meta().task));
            let mut w = EpisodeWriter::create(&path, demo.meta(), &WriterConfig::default()).unwrap();
            for f in demo.frames() {
                w.write_frame(&f).unwrap();
            }
            w.finish(&EpisodeOutcome { success: Some(true), failure_reason: None }).unwrap();
            path
        })
        .collect()
}

/// A two-step Stage 1 on `data` into `<tmp>/stage1`.
fn stage1_config(tmp: &Path, data: &Path) -> Stage1Config {
    let mut s1 = Stage1Config::smoke();
    s1.data.dir = data.display().to_string();
    s1.data.held_out_fraction = 0.5;
    s1.train.max_steps = 2;
    s1.output.dir = tmp.join("stage1").display().to_string();
    s1
}

/// A Stage 2 smoke run on `s1`'s data and checkpoint, its cache in `<tmp>/cache`.
fn stage2_config(tmp: &Path, s1: &Stage1Config) -> Stage2Config {
    let mut c = Stage2Config::smoke();
    c.data.dir = s1.data.dir.clone();
    c.data.stage1 = s1.output.dir.clone();
    c.data.cache_dir = tmp.join("cache").display().to_string();
    c.data.held_out_fraction = 0.5;
    c.data.chunk_stride = 8;
    c
}

/// Two episodes in `<tmp>/data` and a two-step Stage 1 on them (the default appearance encoder).
fn trained_stage1(tmp: &Path) -> (Vec<PathBuf>, Stage1Config) {
    let data = tmp.join("data");
    let paths = episodes(&data);
    let s1 = stage1_config(tmp, &data);
    trainer::stage1::train(&s1, &RunOptions::quiet_cpu()).unwrap();
    (paths, s1)
}

fn max_abs(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

#[test]
fn training_caches_exactly_what_the_runtime_builds_and_targets_decode_to_the_recorded_actions() {
    let tmp = tempfile::tempdir().unwrap();
    let (paths, s1) = trained_stage1(tmp.path());

    let mut c = stage2_config(tmp.path(), &s1);
    c.model.actions = "relative".into();
    c.model.proprio_lags = vec![3, 9];
    c.model.video_norm = "channel".into();
    // A finer pool than the default 4 x 4 (the same code path, 192 channels): the runtime must
    // build its anchor with the pool the policy records.
    c.model.video_pool = 2;
    c.train.max_steps = 1;
    c.output_dir = tmp.path().join("runs/{variant}").display().to_string();
    let report = train(&c, &RunOptions::quiet_cpu()).unwrap();

    let device = backend::cpu();
    let mut rt = PolicyRuntime::load(&report.checkpoint, &device, RuntimeOptions::default()).unwrap();
    assert_eq!(rt.spec().actions.name(), "relative");
    assert_eq!(rt.spec().proprio.lags, [3, 9]);
    let norm = rt.spec().video_norm.clone();
    assert_eq!(rt.spec().video_pool, 2);
    assert_eq!((norm.mean.len(), norm.std.len()), (192, 192), "a per-channel normalization was recorded");
    let s1_ck = checkpoint::Checkpoint::open(&rt.spec().stage1_checkpoint).unwrap();
    let mut cache =
        LatentCache::open(&c.data.cache_dir, &format!("{}-pixel_unshuffle-v1-video-pool2", s1_ck.info.weights_fnv64))
            .unwrap();
    let path = &paths[0];
    let (shard, _) = cache.get_or_build(path, || panic!("training cached every episode")).unwrap();
    let (_, video) = shard.get("video").unwrap().clone();
    let (_, z_tac) = shard.get("z_tac").unwrap().clone();
    let (_, joints) = shard.get("joints").unwrap().clone();

    // The trainer's own samples of this episode, one per frame, for the proprio input.
    let ep = EpisodeLatents::from_shard(shard, "episode 0").unwrap();
    let g = ChunkGeometry::paper();
    let per_frame = Stage2Dataset::new(vec![ep.clone()], g, 1)
        .with_proprio(rt.spec().proprio.clone(), rt.stats())
        .unwrap()
        .with_video_norm(norm.clone())
        .unwrap();
    let scale = rt.spec().proprio.scale.clone();

    let reader = EpisodeReader::open(path).unwrap();
    rt.reset(&reader.index().meta.prompt).unwrap();
    let frames: Vec<_> = reader.frames(SyncConfig::default()).unwrap().map(|f| f.unwrap()).collect();
    let mut checked = 0;
    for (t, f) in frames.iter().enumerate() {
        let obs = f.observation();
        rt.observe(&obs).unwrap();
        if t % 5 != 0 {
            continue;
        }
        let a = rt.anchor_inputs(&obs).unwrap();
        let v = a.video.len();
        let plane = a.video_dims[1] * a.video_dims[2];
        let mut cached = video[t * v..(t + 1) * v].to_vec();
        norm.apply(&mut cached, plane).unwrap();
        assert!(max_abs(&a.video, &cached) <= 1e-5, "normalized video latent of frame {t}");
        // The trainer's batch of this frame carries the same anchor (`[B, C, F, h, w]`, frame 0).
        let batch_video =
            per_frame.batch(&[t], &device).video.into_data().convert::<f32>().try_into_vec::<f32>().unwrap();
        let frames_per_sample = batch_video.len() / v;
        let anchor: Vec<f32> = (0..a.video_dims[0])
            .flat_map(|ch| batch_video[ch * frames_per_sample * plane..][..plane].to_vec())
            .collect();
        assert!(max_abs(&a.video, &anchor) <= 1e-5, "the trainer's video anchor of frame {t}");
        let d = a.tactile.len();
        assert!(max_abs(&a.tactile, &z_tac[t * d..(t + 1) * d]) <= 1e-6, "z_tac of frame {t}");
        assert_eq!(a.proprio.len(), 21, "joints and two displacement terms");
        assert!(max_abs(&a.proprio[..7], &joints[t * 7..(t + 1) * 7]) <= 1e-6, "proprio joints of frame {t}");
        // The displacement terms, compared in physical units (rad, m): the cache holds
        // normalized joints, so the trainer's displacements carry their round-off divided by
        // the small displacement scales.
        let trained =
            per_frame.batch(&[t], &device).proprio.into_data().convert::<f32>().try_into_vec::<f32>().unwrap();
        assert_eq!(per_frame.samples[t], (0, t));
        let physical = |v: &[f32]| -> Vec<f32> { v[7..].iter().zip(&scale).map(|(x, s)| x * s).collect() };
        assert!(max_abs(&trained[..7], &a.proprio[..7]) <= 1e-6, "trained proprio joints of frame {t}");
        assert!(max_abs(&physical(&trained), &physical(&a.proprio)) <= 1e-6, "proprio displacements of frame {t}");
        if t >= 9 {
            let d3 = frames[t].joints.position()[0] - frames[t - 3].joints.position()[0];
            assert!((a.proprio[7] * scale[0] - d3).abs() <= 1e-6, "J1 moved {d3} rad over 3 frames to frame {t}");
        }
        let window: Vec<f32> =
            history::window_indices(t, g.history).iter().flat_map(|&k| z_tac[k * d..(k + 1) * d].to_vec()).collect();
        assert!(max_abs(&a.history, &window) <= 1e-6, "history window at frame {t}");
        checked += 1;
    }
    assert!(checked >= 9);

    // The trainer's relative targets decode, through the policy's encoding, to the recorded actions.
    let ds = Stage2Dataset::new(vec![ep], g, 8).with_actions(rt.spec().actions.clone(), rt.stats()).unwrap();
    let b = ds.batch(&[1], &device);
    let t0 = ds.samples[1].1;
    let mut targets = b.action.into_data().convert::<f32>().try_into_vec::<f32>().unwrap();
    rt.spec().actions.decode(rt.stats(), &mut targets, &frames[t0].joints.position()).unwrap();
    let recorded: Vec<f32> = frames[t0..t0 + g.action_horizon].iter().flat_map(|f| f.action.target()).collect();
    assert!(max_abs(&targets, &recorded) <= 1e-5, "decoded targets vs recorded actions");
}

fn fixture_weights() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/wan-vae-encoder/weights.safetensors")
}

#[test]
/// The paper's appearance branch: Stage 1 with the Wan2.2 VAE encoder (`model.appearance =
/// "wan_vae"`, here the width-8 fixture's real-named weights), its weights carried by every
/// checkpoint, Stage 2's teacher latents from it, and the deployed runtime encoding the robot's
/// tactile images with the same weights as training did.
fn the_wan_vae_appearance_encoder_travels_from_stage_1_to_the_robot() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    let paths = episodes(&data);
    let mut s1 = stage1_config(tmp.path(), &data);
    s1.model.appearance = "wan_vae".into();
    // Without weights the run is refused under the key, before anything is written.
    let e = trainer::stage1::train(&s1, &RunOptions::quiet_cpu()).unwrap_err().to_string();
    assert!(e.contains("model.appearance_weights"), "{e}");
    s1.model.appearance_weights = tmp.path().join("nowhere.safetensors").display().to_string();
    let e = trainer::stage1::train(&s1, &RunOptions::quiet_cpu()).unwrap_err().to_string();
    assert!(e.contains("nowhere.safetensors"), "{e}");
    assert!(!Path::new(&s1.output.dir).exists());
    s1.model.appearance_weights = fixture_weights().display().to_string();
    let r1 = trainer::stage1::train(&s1, &RunOptions::quiet_cpu()).unwrap();
    let fixture = std::fs::read(fixture_weights()).unwrap();
    let carried = r1.checkpoint.join(checkpoint::FILES_DIR).join(policy::spec::APPEARANCE_FILE);
    assert_eq!(std::fs::read(&carried).unwrap(), fixture, "the Stage 1 checkpoint carries the VAE weights");
    // Stage 1's own evaluation rebuilds the encoder from the checkpoint alone.
    trainer::stage1::evaluate(&r1.checkpoint, None, &backend::cpu()).unwrap();

    // The same Stage 1 trained with the default encoder learns something else.
    let mut plain = s1.clone();
    plain.model.appearance = "pixel_unshuffle".into();
    plain.output.dir = tmp.path().join("stage1-plain").display().to_string();
    let rp = trainer::stage1::train(&plain, &RunOptions::quiet_cpu()).unwrap();
    assert_ne!(rp.last.total, r1.last.total, "the appearance encoder is in the loop");

    let mut c = stage2_config(tmp.path(), &s1);
    c.train.max_steps = 1;
    c.output_dir = tmp.path().join("runs/{variant}").display().to_string();
    let report = train(&c, &RunOptions::quiet_cpu()).unwrap();
    let policy_file = report.checkpoint.join(checkpoint::FILES_DIR).join(policy::spec::APPEARANCE_FILE);
    assert_eq!(std::fs::read(&policy_file).unwrap(), fixture, "the policy checkpoint carries them too");

    // The robot's z_tac equals the cached teacher latents, frame by frame.
    let device = backend::cpu();
    let mut rt = PolicyRuntime::load(&report.checkpoint, &device, RuntimeOptions::default()).unwrap();
    assert_eq!(rt.spec().appearance, "wan_vae");
    let s1_ck = checkpoint::Checkpoint::open(&rt.spec().stage1_checkpoint).unwrap();
    let key = format!("{}-wan_vae-{:016x}-v1", s1_ck.info.weights_fnv64, checkpoint::fnv64(&fixture));
    let mut cache = LatentCache::open(&c.data.cache_dir, &key).unwrap();
    let (shard, _) = cache.get_or_build(&paths[0], || panic!("training cached every episode")).unwrap();
    let (_, z_tac) = shard.get("z_tac").unwrap().clone();
    let reader = EpisodeReader::open(&paths[0]).unwrap();
    rt.reset(&reader.index().meta.prompt).unwrap();
    for (t, f) in reader.frames(SyncConfig::default()).unwrap().map(|f| f.unwrap()).enumerate().take(12) {
        let obs = f.observation();
        rt.observe(&obs).unwrap();
        let a = rt.anchor_inputs(&obs).unwrap();
        let d = a.tactile.len();
        let diff = a.tactile.iter().zip(&z_tac[t * d..(t + 1) * d]).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max);
        assert!(diff <= 1e-5, "z_tac of frame {t}: {diff}");
    }

    // A policy whose VAE weights were removed is refused, naming the file.
    std::fs::remove_file(&policy_file).unwrap();
    let e = PolicyRuntime::load(&report.checkpoint, &device, RuntimeOptions::default()).err().unwrap().to_string();
    assert!(e.contains("appearance.safetensors") && e.contains("wan_vae"), "{e}");
}

#[test]
/// The paper's video path: Stage 2 with the Wan2.2 VAE as the camera pair's encoder
/// (`model.video_encoder = "wan_vae"`, the width-8 fixture's real-named weights): the cache holds
/// one causal clip of 9 latents per chunk start (33 frames each), the policy checkpoint carries
/// the VAE's weights, and the robot's anchor (its current camera pair alone) equals the trainer's
/// frame-0 latent of the chunk starting at that frame.
fn the_wan_vae_video_encoder_trains_on_causal_clips_and_the_robot_encodes_the_same_anchor() {
    let tmp = tempfile::tempdir().unwrap();
    let (paths, s1) = trained_stage1(tmp.path());

    let mut c = stage2_config(tmp.path(), &s1);
    c.train.max_steps = 1;
    c.model.video_norm = "channel".into();
    c.output_dir = tmp.path().join("runs/{variant}").display().to_string();
    c.model.video_encoder = "wan_vae".into();
    let e = train(&c, &RunOptions::quiet_cpu()).unwrap_err().to_string();
    assert!(e.contains("model.video_weights"), "{e}");
    c.model.video_weights = fixture_weights().display().to_string();
    let report = train(&c, &RunOptions::quiet_cpu()).unwrap();
    let fixture = std::fs::read(fixture_weights()).unwrap();
    let carried = report.checkpoint.join(checkpoint::FILES_DIR).join(policy::spec::VIDEO_ENCODER_FILE);
    assert_eq!(std::fs::read(&carried).unwrap(), fixture, "the policy carries the VAE's weights");
    assert!(!report.checkpoint.join(checkpoint::FILES_DIR).join(policy::spec::APPEARANCE_FILE).exists());

    let device = backend::cpu();
    let mut rt = PolicyRuntime::load(&report.checkpoint, &device, RuntimeOptions::default()).unwrap();
    assert_eq!(rt.spec().video_encoder, "wan_vae");
    let norm = rt.spec().video_norm.clone();
    assert_eq!(norm.mean.len(), 48);
    let s1_ck = checkpoint::Checkpoint::open(&rt.spec().stage1_checkpoint).unwrap();
    let key = format!(
        "{}-pixel_unshuffle-v1-video-wan_vae-{:016x}-clips-s8-d0",
        s1_ck.info.weights_fnv64,
        checkpoint::fnv64(&fixture)
    );
    let mut cache = LatentCache::open(&c.data.cache_dir, &key).unwrap();
    let (shard, _) = cache.get_or_build(&paths[0], || panic!("training cached every episode")).unwrap();
    assert_eq!(shard.get("video_starts").unwrap().1, [0.0, 8.0, 16.0, 24.0, 32.0, 40.0]);
    assert_eq!(shard.get("video_clips").unwrap().0, [6, 48, 9, 4, 8]);
    let ep = EpisodeLatents::from_shard(shard, "episode 0").unwrap();
    let ds = Stage2Dataset::new(vec![ep], ChunkGeometry::paper(), 8).with_video_norm(norm).unwrap();
    ds.check_video().unwrap();
    // Chunks the cache was not built for are refused, not filled with another chunk's clip.
    let dense = ds.clone().with_dense_start(3);
    let e = dense.check_video().unwrap_err().to_string();
    assert!(e.contains("no video clip for the chunk at frame 1"), "{e}");

    let reader = EpisodeReader::open(&paths[0]).unwrap();
    rt.reset(&reader.index().meta.prompt).unwrap();
    let mut checked = 0;
    for (t, f) in reader.frames(SyncConfig::default()).unwrap().map(|f| f.unwrap()).enumerate() {
        let obs = f.observation();
        rt.observe(&obs).unwrap();
        if t % 8 != 0 {
            continue;
        }
        let a = rt.anchor_inputs(&obs).unwrap();
        let plane = a.video_dims[1] * a.video_dims[2];
        let sample = ds.samples.iter().position(|s| *s == (0, t)).unwrap();
        let v = ds.batch(&[sample], &device).video.into_data().convert::<f32>().try_into_vec::<f32>().unwrap();
        let anchor: Vec<f32> = (0..48).flat_map(|ch| v[ch * 9 * plane..][..plane].to_vec()).collect();
        assert!(max_abs(&a.video, &anchor) <= 1e-4, "the anchor of the chunk at frame {t}");
        // Later latents of the clip are not the subsampled frames encoded alone.
        let later: Vec<f32> = (0..48).flat_map(|ch| v[ch * 9 * plane + plane..][..plane].to_vec()).collect();
        assert!(max_abs(&later, &anchor) > 1e-3);
        checked += 1;
    }
    assert_eq!(checked, 6);

    // A policy whose VAE weights were removed is refused, naming the file.
    std::fs::remove_file(&carried).unwrap();
    let e = PolicyRuntime::load(&report.checkpoint, &device, RuntimeOptions::default()).err().unwrap().to_string();
    assert!(e.contains("video_encoder.safetensors") && e.contains("wan_vae"), "{e}");
}
