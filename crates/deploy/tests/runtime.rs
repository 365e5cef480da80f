//! The policy runtime on random-weight checkpoints it writes itself: loading, the fast path
//! against the joint sampler, predictions, and refusals that name the problem.

use deploy::testing::write_untrained_policy;
use deploy::{DeployError, PolicyRuntime, RuntimeOptions, Sampler};
use mot_generator::config::MotConfig;
use policy::Stage2Variant;
use sim::env::EnvConfig;
use sim::robot::SimRobot;
use sim::tasks::TaskKind;
use tactile_io::robot::Robot;

fn tiny() -> MotConfig {
    let mut c = MotConfig::tiny();
    c.layers = 2;
    c
}

fn observations(n: usize) -> Vec<tactile_io::payload::Observation> {
    let mut robot = SimRobot::new(TaskKind::Chip, 5, EnvConfig::tiny());
    let mut out = Vec::new();
    for _ in 0..n {
        let o = robot.observe().unwrap().obs;
        let a = tactile_io::payload::Action::new(&o.joints.position()).unwrap();
        out.push(o);
        robot.command(&a).unwrap();
    }
    out
}

/// An untrained `tacwam` policy at two-layer `tiny`, written into `dir`.
fn untrained_tacwam(dir: &std::path::Path, device: &burn::tensor::Device) -> std::path::PathBuf {
    write_untrained_policy(dir, Stage2Variant::Tacwam, tiny(), "tiny", &checkpoint::doc_stats(), device).unwrap()
}

fn max_diff(a: &[tactile_io::payload::Action], b: &[tactile_io::payload::Action]) -> f32 {
    a.iter()
        .zip(b)
        .flat_map(|(x, y)| x.target().into_iter().zip(y.target()).map(|(p, q)| (p - q).abs()))
        .fold(0.0, f32::max)
}

/// The policy at `path` twice, on the fast path and with joint sampling and predictions, each
/// reset and having observed `seen`.
fn fast_and_joint(
    path: &std::path::Path,
    device: &burn::tensor::Device,
    seen: &[tactile_io::payload::Observation],
) -> (PolicyRuntime, PolicyRuntime) {
    let mut fast = PolicyRuntime::load(path, device, RuntimeOptions::default()).unwrap();
    let mut joint =
        PolicyRuntime::load(path, device, RuntimeOptions { predict_tactile: true, ..Default::default() }).unwrap();
    for rt in [&mut fast, &mut joint] {
        rt.reset("pick up the chip").unwrap();
        for o in seen {
            rt.observe(o).unwrap();
        }
    }
    (fast, joint)
}

#[test]
fn the_fast_path_equals_joint_sampling_and_joint_sampling_predicts_forces() {
    let device = backend::cpu();
    let dir = tempfile::tempdir().unwrap();
    let path = untrained_tacwam(dir.path(), &device);
    let obs = observations(40);
    let (mut fast, mut joint) = fast_and_joint(&path, &device, &obs[..39]);
    assert_eq!((fast.sampler(), joint.sampler()), (Sampler::Fast, Sampler::Joint));
    let a = fast.infer(&obs[39], 7).unwrap();
    let b = joint.infer(&obs[39], 7).unwrap();
    assert_eq!(a.actions.len(), 32);
    let d = max_diff(&a.actions, &b.actions);
    assert!(d <= 1e-4, "fast path vs joint sampler: {d}");
    assert!(a.prediction.is_none());
    let p = b.prediction.unwrap();
    assert_eq!(p.force_n.len(), 32);
    assert!(p.force_n.iter().flatten().all(|f| f.is_finite() && *f >= 0.0));
    assert!(p.contact_prob.is_some_and(|c| (0.0..=1.0).contains(&c)));
    // The noise seed matters; the same seed repeats.
    let c = fast.infer(&obs[39], 8).unwrap();
    assert!(max_diff(&a.actions, &c.actions) > 1e-4);
    let again = fast.infer(&obs[39], 7).unwrap();
    assert_eq!(max_diff(&a.actions, &again.actions), 0.0);
}

#[test]
fn averaged_samples_are_the_mean_of_the_single_sample_chunks_of_consecutive_seeds() {
    let device = backend::cpu();
    let dir = tempfile::tempdir().unwrap();
    let path = untrained_tacwam(dir.path(), &device);
    let obs = observations(4);
    let load = |samples| {
        let mut rt = PolicyRuntime::load(&path, &device, RuntimeOptions { samples, ..Default::default() }).unwrap();
        rt.reset("pick up the chip").unwrap();
        for o in &obs[..3] {
            rt.observe(o).unwrap();
        }
        rt
    };
    let (mut one, mut three) = (load(1), load(3));
    let singles: Vec<_> = (7..10).map(|s| one.infer(&obs[3], s).unwrap().actions).collect();
    let mean: Vec<tactile_io::payload::Action> = (0..32)
        .map(|i| {
            let t: Vec<f32> = (0..7).map(|j| singles.iter().map(|c| c[i].target()[j]).sum::<f32>() / 3.0).collect();
            tactile_io::payload::Action::new(&t).unwrap()
        })
        .collect();
    let avg = three.infer(&obs[3], 7).unwrap().actions;
    let d = max_diff(&avg, &mean);
    assert!(d <= 1e-5, "averaged chunk vs the mean of the three single chunks: {d}");
    assert!(max_diff(&avg, &singles[0]) > 1e-4, "averaging changes the chunk");
}

#[test]
fn variants_that_read_future_tokens_sample_jointly_and_fast_wam_has_no_touch() {
    let device = backend::cpu();
    let stats = checkpoint::doc_stats();
    let obs = observations(2);
    for (v, sampler) in [(Stage2Variant::VtWam, Sampler::Joint), (Stage2Variant::FastWam, Sampler::Fast)] {
        let dir = tempfile::tempdir().unwrap();
        let path = write_untrained_policy(dir.path(), v, tiny(), "tiny", &stats, &device).unwrap();
        let mut rt = PolicyRuntime::load(&path, &device, RuntimeOptions::default()).unwrap();
        assert_eq!(rt.sampler(), sampler, "{v}");
        rt.reset("x").unwrap();
        let c = rt.infer(&obs[1], 1).unwrap();
        assert_eq!((c.actions.len(), c.sampler), (32, sampler), "{v}");
    }
}

#[test]
fn unusable_checkpoints_and_inputs_are_named() {
    let device = backend::cpu();
    let dir = tempfile::tempdir().unwrap();
    let stats = checkpoint::doc_stats();
    let path = untrained_tacwam(dir.path(), &device);
    let load = |p: &std::path::Path| PolicyRuntime::load(p, &device, RuntimeOptions::default()).err().unwrap();
    let e = load(&dir.path().join("stage1")).to_string();
    assert!(e.contains("stage1") && e.contains("stage2 checkpoint"), "{e}");
    let e = load(dir.path()).to_string();
    assert!(e.contains("neither a checkpoint"), "{e}");
    // A policy written before policies carried their Stage 1 weights (no `files/`) reads the
    // Stage 1 checkpoint it names: a different one in the recorded place is refused by its hash.
    let copy = path.join(checkpoint::FILES_DIR).join(policy::spec::STAGE1_WEIGHTS_FILE);
    let carried = std::fs::read(&copy).unwrap();
    std::fs::remove_dir_all(path.join(checkpoint::FILES_DIR)).unwrap();
    PolicyRuntime::load(&path, &device, RuntimeOptions::default()).expect("a legacy policy loads from the path");
    let other = saf::network::SafConfig::paper().init_autoencoder(&device);
    std::fs::remove_dir_all(dir.path().join("stage1")).unwrap();
    // Its Stage 1 checkpoint gone: the error names both and keeps the checkpoint's own error.
    let e = load(&path);
    assert!(
        matches!(&e, DeployError::LegacyStage1 { stage1, .. } if stage1.ends_with("stage1"))
            && std::error::Error::source(&e).is_some(),
        "{e}"
    );
    checkpoint::save(
        &dir.path().join("stage1"),
        &checkpoint::CheckpointInfo::new("stage1", 1, 0),
        &other,
        "",
        &stats,
        None,
    )
    .unwrap();
    let e = load(&path);
    assert!(matches!(e, DeployError::Checkpoint { .. }) && e.to_string().contains("weights hash"), "{e}");
    // A carried copy that is not the one trained against is refused by its hash too.
    std::fs::create_dir(path.join(checkpoint::FILES_DIR)).unwrap();
    let mut tampered = carried.clone();
    let last = tampered.len() - 1;
    tampered[last] ^= 1;
    std::fs::write(&copy, &tampered).unwrap();
    let e = load(&path).to_string();
    assert!(e.contains("weights hash") && e.contains(policy::spec::STAGE1_WEIGHTS_FILE), "{e}");

    // A variant this build does not know is refused as such, with the name.
    let dir = tempfile::tempdir().unwrap();
    let path = untrained_tacwam(dir.path(), &device);
    let info = path.join(checkpoint::INFO_FILE);
    let text = std::fs::read_to_string(&info).unwrap();
    assert_eq!(text.matches("\"tacwam\"").count(), 1, "{text}");
    std::fs::write(&info, text.replace("\"tacwam\"", "\"tac_wam\"")).unwrap();
    let e = load(&path);
    assert!(matches!(e, DeployError::Variant { .. }) && e.to_string().contains("tac_wam"), "{e}");

    let dir = tempfile::tempdir().unwrap();
    let path = write_untrained_policy(dir.path(), Stage2Variant::WoHistory, tiny(), "tiny", &stats, &device).unwrap();
    let mut rt = PolicyRuntime::load(&path, &device, RuntimeOptions::default()).unwrap();
    let obs = observations(2);
    let e = rt.infer(&obs[0], 0).unwrap_err().to_string();
    assert!(e.contains("reset"), "{e}");
    rt.reset("x").unwrap();
    rt.observe(&obs[1]).unwrap();
    let e = rt.observe(&obs[0]).unwrap_err().to_string();
    assert!(e.contains("not later"), "{e}");

    // The inference error for cameras of `px` pixels.
    let camera_error = |px: u32| {
        let mut robot = SimRobot::new(TaskKind::Chip, 5, EnvConfig { camera_px: px, ..EnvConfig::tiny() });
        let obs = robot.observe().unwrap().obs;
        let mut rt = PolicyRuntime::load(&path, &device, RuntimeOptions::default()).unwrap();
        rt.reset("x").unwrap();
        rt.observe(&obs).unwrap();
        rt.infer(&obs, 0).unwrap_err().to_string()
    };
    // Cameras of another size than the training data's are refused, naming both sizes.
    let e = camera_error(128);
    assert!(e.contains("128 x 256 px") && e.contains("48 x 4 x 8") && e.contains("48 x 8 x 16"), "{e}");
    // A size the appearance encoder cannot compress is an error naming it, not a panic.
    let e = camera_error(60);
    assert!(e.contains("60 x 120 px") && e.contains("16 px factor"), "{e}");
}

#[test]
fn a_policy_copied_anywhere_loads_without_its_stage1_folder() {
    // Trained policies named their Stage 1 checkpoint by a path relative to the working folder;
    // copied to another folder or machine they did not load. They carry the weights now.
    let device = backend::cpu();
    let dir = tempfile::tempdir().unwrap();
    let path = untrained_tacwam(dir.path(), &device);
    let obs = observations(3);
    let chunk = |p: &std::path::Path| {
        let mut rt = PolicyRuntime::load(p, &device, RuntimeOptions::default()).unwrap();
        rt.reset("grasp the chip").unwrap();
        for o in &obs {
            rt.observe(o).unwrap();
        }
        rt.infer(&obs[2], 7).unwrap().actions
    };
    let before = chunk(&path);
    let robot_pc = tempfile::tempdir().unwrap();
    let copied = robot_pc.path().join("policy");
    std::fs::create_dir(&copied).unwrap();
    for e in std::fs::read_dir(&path).unwrap() {
        let e = e.unwrap();
        if e.path().is_dir() {
            std::fs::create_dir(copied.join(e.file_name())).unwrap();
            for f in std::fs::read_dir(e.path()).unwrap() {
                let f = f.unwrap();
                std::fs::copy(f.path(), copied.join(e.file_name()).join(f.file_name())).unwrap();
            }
        } else {
            std::fs::copy(e.path(), copied.join(e.file_name())).unwrap();
        }
    }
    drop(dir); // the training machine's folders, Stage 1 included, are gone
    assert_eq!(chunk(&copied), before, "the same policy, the same chunk");
}

#[test]
fn the_chunk_geometry_comes_from_the_checkpoint_and_a_broken_one_is_named() {
    let device = backend::cpu();
    let dir = tempfile::tempdir().unwrap();
    let path = untrained_tacwam(dir.path(), &device);
    let rt = PolicyRuntime::load(&path, &device, RuntimeOptions::default()).unwrap();
    assert_eq!(rt.spec().geometry, policy::ChunkGeometry::paper());
    edit_spec(&path, |spec| spec["geometry"]["history"] = serde_json::json!(0));
    let e = PolicyRuntime::load(&path, &device, RuntimeOptions::default()).err().unwrap().to_string();
    assert!(e.contains("history is 0") && e.contains(checkpoint::INFO_FILE), "{e}");
}

/// Sets `extra.policy.video_norm` of the checkpoint at `path` to `mean` / `std` per channel.
fn set_video_norm(path: &std::path::Path, mean: Vec<f32>, std: Vec<f32>) {
    edit_spec(path, |spec| spec["video_norm"] = serde_json::json!({ "mean": mean, "std": std }));
}

/// Rewrites the `PolicySpec` in the checkpoint at `path` with `edit`.
fn edit_spec(path: &std::path::Path, edit: impl FnOnce(&mut serde_json::Value)) {
    let info = path.join(checkpoint::INFO_FILE);
    let mut json: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&info).unwrap()).unwrap();
    edit(&mut json["extra"][policy::spec::EXTRA_KEY]);
    std::fs::write(&info, serde_json::to_string_pretty(&json).unwrap()).unwrap();
}

#[test]
fn the_video_anchor_is_normalized_as_recorded_and_a_mismatched_normalization_is_refused() {
    let device = backend::cpu();
    let dir = tempfile::tempdir().unwrap();
    let path = untrained_tacwam(dir.path(), &device);
    let obs = observations(1);
    let anchor = |path: &std::path::Path| {
        let mut rt = PolicyRuntime::load(path, &device, RuntimeOptions::default()).unwrap();
        rt.reset("x").unwrap();
        rt.anchor_inputs(&obs[0]).unwrap().video
    };
    let raw = anchor(&path);
    set_video_norm(&path, vec![0.5; 48], vec![0.25; 48]);
    let normalized = anchor(&path);
    let worst = raw.iter().zip(&normalized).map(|(r, n)| ((r - 0.5) / 0.25 - n).abs()).fold(0.0, f32::max);
    assert!(worst <= 1e-5, "anchor normalized per channel (worst {worst})");
    set_video_norm(&path, vec![0.5; 3], vec![0.25; 3]);
    let e = PolicyRuntime::load(&path, &device, RuntimeOptions::default()).err().unwrap().to_string();
    assert!(e.contains("video_norm has 3 means") && e.contains("48"), "{e}");
}

#[test]
fn trained_weights_load_from_beside_the_moving_average() {
    let device = backend::cpu();
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let (pa, pb) = (untrained_tacwam(a.path(), &device), untrained_tacwam(b.path(), &device));
    let trained = RuntimeOptions { trained_weights: true, ..Default::default() };
    let Err(e) = PolicyRuntime::load(&pa, &device, trained.clone()) else { panic!("loaded without trained weights") };
    assert!(e.to_string().contains("train.ema_decay"), "{e}");
    let (da, db) = (checkpoint::resolve(&pa).unwrap().unwrap(), checkpoint::resolve(&pb).unwrap().unwrap());
    let raw = da.join(checkpoint::FILES_DIR).join(policy::spec::RAW_WEIGHTS_FILE);
    let obs = observations(3);
    let chunk = |options: RuntimeOptions| {
        let mut rt = PolicyRuntime::load(&pa, &device, options).unwrap();
        rt.reset("pick up the chip").unwrap();
        rt.observe(&obs[0]).unwrap();
        rt.observe(&obs[1]).unwrap();
        rt.infer(&obs[2], 3).unwrap().actions
    };
    let main = chunk(RuntimeOptions::default());
    // The same weights beside the main ones: the same chunk; another policy's: another chunk.
    std::fs::copy(da.join(checkpoint::WEIGHTS_FILE), &raw).unwrap();
    assert_eq!(max_diff(&chunk(trained.clone()), &main), 0.0);
    std::fs::copy(db.join(checkpoint::WEIGHTS_FILE), &raw).unwrap();
    assert!(max_diff(&chunk(trained), &main) > 1e-4, "the attached weights are the ones loaded");
}

#[test]
fn real_time_chunking_guides_either_sampler_toward_the_running_chunk_and_freezes_its_prefix() {
    use deploy::{ChunkGuide, PrefixSchedule, RtcConfig};
    let device = backend::cpu();
    let dir = tempfile::tempdir().unwrap();
    let path = untrained_tacwam(dir.path(), &device);
    let obs = observations(40);
    let (mut fast, mut joint) = fast_and_joint(&path, &device, &obs[..39]);
    let o = &obs[39];
    let plain = fast.infer(o, 7).unwrap().actions;
    // The running chunk (another sample) has executed s = 10 of its 32 actions: 22 are left.
    let running = fast.infer(o, 3).unwrap().actions;
    let prefix = running[10..].to_vec();
    let guide = |frozen, max_guidance| ChunkGuide {
        prefix: prefix.clone(),
        frozen,
        config: RtcConfig { max_guidance, schedule: PrefixSchedule::Exp, delay_window: 10 },
    };
    // Guidance off: the plain sample, its first d actions replaced by the running chunk's.
    let off = fast.infer_guided(o, 7, Some(&guide(4, 0.0))).unwrap().actions;
    assert_eq!(max_diff(&off[..4], &prefix[..4]), 0.0);
    assert_eq!(max_diff(&off[4..], &plain[4..]), 0.0);
    assert_eq!(max_diff(&fast.infer_guided(o, 7, None).unwrap().actions, &plain), 0.0);
    // Guidance on: the frozen prefix is the running chunk's to 1e-4, the guided span is pulled
    // toward it, and the two samplers still agree.
    let on = fast.infer_guided(o, 7, Some(&guide(4, 5.0))).unwrap().actions;
    let on_joint = joint.infer_guided(o, 7, Some(&guide(4, 5.0))).unwrap().actions;
    assert!(max_diff(&on[..4], &prefix[..4]) <= 1e-4);
    let d = max_diff(&on, &on_joint);
    assert!(d <= 1e-4, "guided fast path vs guided joint sampler: {d}");
    let dist = |a: &[tactile_io::payload::Action]| -> f32 {
        a[4..14]
            .iter()
            .zip(&prefix[4..14])
            .flat_map(|(x, y)| x.target().into_iter().zip(y.target()).map(|(p, q)| (p - q) * (p - q)))
            .sum::<f32>()
            .sqrt()
    };
    assert!(dist(&on) < 0.5 * dist(&plain), "guided {} against unguided {}", dist(&on), dist(&plain));
}
