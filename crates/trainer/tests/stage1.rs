//! Stage 1 end to end on small recorded episodes: determinism, exact resume, the loss falling,
//! checkpoints and evaluation.

use std::path::{Path, PathBuf};

use tactile_io::demo::DemoConfig;
use tactile_io::episode::{EpisodeWriter, WriterConfig};
use tactile_io::payload::EpisodeOutcome;
use trainer::metrics::{column, read_rows};
use trainer::stage1::{RunOptions, Stage1Config, evaluate, train};

/// Four short procedural episodes of two "tasks".
fn episodes(dir: &Path) -> PathBuf {
    let data = dir.join("data");
    std::fs::create_dir_all(&data).unwrap();
    for (i, task) in ["a", "a", "b", "b"].iter().enumerate() {
        let demo = DemoConfig { n_frames: 24, seed: i as u64, ..DemoConfig::tiny() };
        let mut meta = demo.meta();
        meta.task = task.to_string();
        let path = data.join(format!("{task}_{i}.mcap"));
        let mut w = EpisodeWriter::create(&path, meta, &WriterConfig::default()).unwrap();
        for f in demo.frames() {
            w.write_frame(&f).unwrap();
        }
        w.finish(&EpisodeOutcome { success: Some(true), failure_reason: None }).unwrap();
    }
    data
}

fn config(data: &Path, out: &Path) -> Stage1Config {
    let mut c = Stage1Config::smoke();
    c.data.dir = data.display().to_string();
    c.data.frame_stride = 2;
    c.data.held_out_fraction = 0.5;
    c.train.max_steps = 6;
    c.train.checkpoint_every = 3;
    c.train.eval_every = 3;
    c.train.threads = 1;
    c.output.dir = out.display().to_string();
    c
}

fn losses(run: &Path) -> Vec<f64> {
    column(&read_rows(&run.join("train.jsonl")).unwrap(), "loss").into_iter().map(|p| p.1).collect()
}

#[test]
fn same_seed_same_losses_and_resume_is_exact() {
    let tmp = tempfile::tempdir().unwrap();
    let data = episodes(tmp.path());
    let (a, b, c) = (tmp.path().join("a"), tmp.path().join("b"), tmp.path().join("c"));
    let ra = train(&config(&data, &a), &RunOptions::quiet_cpu()).unwrap();
    train(&config(&data, &b), &RunOptions::quiet_cpu()).unwrap();
    assert_eq!(ra.steps, 6);
    assert_eq!(losses(&a).len(), 6);
    assert_eq!(losses(&a), losses(&b), "two runs with seed 42 give the same loss curve");

    // Interrupted after 3 steps, then resumed.
    let interrupted =
        train(&config(&data, &c), &RunOptions { stop_after: Some(3), ..RunOptions::quiet_cpu() }).unwrap();
    assert_eq!(interrupted.steps, 3);
    assert_eq!(losses(&c), losses(&a)[..3]);
    let again = train(&config(&data, &c), &RunOptions::quiet_cpu());
    assert!(again.unwrap_err().to_string().contains("--resume"), "an existing run is not overwritten silently");
    let resumed = train(&config(&data, &c), &RunOptions { resume: true, ..RunOptions::quiet_cpu() }).unwrap();
    assert_eq!(resumed.steps, 6);
    assert_eq!(losses(&c), losses(&a), "resume reproduces the uninterrupted losses exactly");
    assert_eq!(resumed.last, ra.last, "and the same final held-out loss");

    // The smoke preset splits each batch over two data-parallel workers; one worker computes the
    // same objective unsplit, so the curves agree to float rounding.
    assert_eq!(config(&data, &a).train.workers, 2);
    let mut whole = config(&data, &tmp.path().join("e"));
    whole.train.workers = 1;
    train(&whole, &RunOptions::quiet_cpu()).unwrap();
    for (step, (x, y)) in losses(&tmp.path().join("e")).iter().zip(losses(&a)).enumerate() {
        let tol = if step == 0 { 1e-5 } else { 1e-3 };
        assert!((x - y).abs() <= tol * x.abs(), "step {}: 1 worker {x}, 2 workers {y}", step + 1);
    }

    // bf16 compute with f32 master weights: the same objective to bf16's precision.
    let mut half = config(&data, &tmp.path().join("f"));
    half.train.precision = "bf16".into();
    train(&half, &RunOptions::quiet_cpu()).unwrap();
    let (h, f) = (losses(&tmp.path().join("f")), losses(&a));
    assert!(h.iter().all(|x| x.is_finite()));
    assert!((h[0] - f[0]).abs() <= 0.03 * f[0], "step 1: bf16 {} vs f32 {}", h[0], f[0]);
    assert_ne!(h, f);

    // A different seed gives a different curve (the determinism check can fail).
    let mut other = config(&data, &tmp.path().join("d"));
    other.train.seed = 7;
    train(&other, &RunOptions::quiet_cpu()).unwrap();
    assert_ne!(losses(&tmp.path().join("d")), losses(&a));
}

#[test]
fn training_lowers_the_held_out_loss_and_writes_a_full_run() {
    let tmp = tempfile::tempdir().unwrap();
    let data = episodes(tmp.path());
    let out = tmp.path().join("run");
    let mut cfg = config(&data, &out);
    cfg.train.max_steps = 40;
    cfg.train.epochs = 10;
    cfg.train.eval_every = 10;
    cfg.train.checkpoint_every = 20;
    cfg.optim.lr = 2e-3;
    let r = train(&cfg, &RunOptions::quiet_cpu()).unwrap();
    let curve = column(&read_rows(&out.join("eval.jsonl")).unwrap(), "loss");
    let train_curve = losses(&out);
    assert!(r.last.total < 0.7 * r.initial.total, "held-out loss {curve:?}, train {train_curve:?}");
    for f in [
        "config.toml",
        "train.jsonl",
        "train.csv",
        "eval.jsonl",
        "loss.png",
        "loss.svg",
        "loss_terms.png",
        "report.json",
    ] {
        assert!(out.join(f).is_file(), "{f}");
    }
    let ckpt = checkpoint::Checkpoint::open(&r.checkpoint).unwrap();
    assert_eq!((ckpt.info.kind.as_str(), ckpt.info.step), ("stage1", 40));
    let saved: Stage1Config = toml::from_str(&ckpt.config_toml).unwrap();
    assert_eq!(saved, cfg, "the resolved config travels with the weights");

    let eval = evaluate(&r.checkpoint, None, &burn::tensor::Device::flex()).unwrap();
    assert_eq!(eval.episodes.len(), 2);
    assert!(
        (eval.loss.total - r.last.total).abs() < 1e-4 * r.last.total.max(1.0),
        "{} vs {}",
        eval.loss.total,
        r.last.total
    );
    let names: Vec<&str> = eval.heads.iter().map(|h| h.head.as_str()).collect();
    assert_eq!(names, ["force field", "flow field", "wrench force", "wrench torque"]);
    for h in &eval.heads {
        assert!(h.mae.is_finite() && h.rmse >= h.mae, "{h:?}");
    }
}

#[test]
fn a_single_episode_file_trains_and_evaluates_on_its_own_frames() {
    let tmp = tempfile::tempdir().unwrap();
    let data = episodes(tmp.path());
    let mut cfg = config(&data.join("a_0.mcap"), &tmp.path().join("one"));
    cfg.train.max_steps = 2;
    let r = train(&cfg, &RunOptions::quiet_cpu()).unwrap();
    assert_eq!((r.frames[1], r.evaluated_on.as_str()), (0, "training"));
    assert!(r.initial.total.is_finite() && r.initial.total > 0.0);
}

#[test]
fn bad_inputs_are_named() {
    let tmp = tempfile::tempdir().unwrap();
    let empty = tmp.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let e = train(&config(&empty, &tmp.path().join("o")), &RunOptions::quiet_cpu()).unwrap_err().to_string();
    assert!(e.contains("no *.mcap episodes") && e.contains("empty"), "{e}");
    let mut cfg = config(&empty, &tmp.path().join("o"));
    cfg.train.batch_size = 0;
    assert!(train(&cfg, &RunOptions::quiet_cpu()).unwrap_err().to_string().contains("batch_size"));
    let e = evaluate(&tmp.path().join("nope"), None, &burn::tensor::Device::flex()).unwrap_err().to_string();
    assert!(e.contains("not a checkpoint"), "{e}");
}

/// Loading decodes episodes on all cores; the dataset must still hold them in the given order,
/// frame for frame as each loads alone, and a damaged episode must be named.
#[test]
fn parallel_loading_keeps_the_episode_order_and_names_a_damaged_episode() {
    use tactile_io::episode::SyncConfig;
    use tactile_io::payload::ContactThreshold;
    use tactile_io::stats::DatasetStats;
    use trainer::stage1::data::{LoadOptions, TactileDataset};

    let tmp = tempfile::tempdir().unwrap();
    let data = episodes(tmp.path());
    let mut paths: Vec<PathBuf> = std::fs::read_dir(&data).unwrap().map(|e| e.unwrap().path()).collect();
    paths.sort();
    let stats = DatasetStats::compute(&paths, SyncConfig::default(), DatasetStats::DEFAULT_CLIP_SIGMA).unwrap();
    let options = LoadOptions { contact: ContactThreshold::default(), stride: 1 };
    let all = TactileDataset::load(&paths, &stats, options, |_, _| {}).unwrap();
    assert_eq!(all.tasks, ["a", "a", "b", "b"]);
    let mut row = 0;
    for (ei, path) in paths.iter().enumerate() {
        let alone = TactileDataset::load(std::slice::from_ref(path), &stats, options, |_, _| {}).unwrap();
        for i in 0..alone.len() {
            assert_eq!(all.samples[row].episode, ei);
            assert_eq!(all.samples[row].frame, alone.samples[i].frame);
            assert_eq!(all.force(row), alone.force(i), "episode {ei} frame {i}");
            assert_eq!(all.flow(row), alone.flow(i));
            assert_eq!(all.wrench(row), alone.wrench(i));
            row += 1;
        }
    }
    assert_eq!(row, all.len());

    let bytes = std::fs::read(&paths[2]).unwrap();
    std::fs::write(&paths[2], &bytes[..bytes.len() / 2]).unwrap();
    let e = TactileDataset::load(&paths, &stats, options, |_, _| {}).unwrap_err().to_string();
    assert!(e.contains(&paths[2].file_name().unwrap().to_string_lossy().into_owned()), "{e}");
}

/// `--fresh` over an earlier run must not cost it: with a damaged episode in the data the run
/// fails naming the episode and the earlier run is untouched; with valid data the earlier run is
/// moved aside to `<folder>.previous-<n>`, checkpoints and logs included, never deleted.
#[test]
fn a_fresh_run_moves_the_earlier_one_aside_and_only_once_its_inputs_are_valid() {
    let tmp = tempfile::tempdir().unwrap();
    let data = episodes(tmp.path());
    let out = tmp.path().join("stage1");
    let first = train(&config(&data, &out), &RunOptions::quiet_cpu()).unwrap();
    let before = losses(&out);
    let e = train(&config(&data, &out), &RunOptions::quiet_cpu()).unwrap_err().to_string();
    assert!(e.contains("--resume") && e.contains("--fresh"), "{e}");

    let fresh = RunOptions { fresh: true, ..RunOptions::quiet_cpu() };
    let victim = data.join("b_3.mcap");
    let bytes = std::fs::read(&victim).unwrap();
    std::fs::write(&victim, &bytes[..bytes.len() / 2]).unwrap();
    let e = train(&config(&data, &out), &fresh).unwrap_err().to_string();
    assert!(e.contains("b_3.mcap"), "{e}");
    assert!(first.checkpoint.join("model.safetensors").exists(), "the earlier checkpoint survives a failed fresh run");
    assert_eq!(losses(&out), before, "and so do its logs");
    assert!(!tmp.path().join("stage1.previous-1").exists(), "nothing was moved for a run that never started");

    std::fs::write(&victim, &bytes).unwrap();
    train(&config(&data, &out), &fresh).unwrap();
    let aside = tmp.path().join("stage1.previous-1");
    assert_eq!(losses(&aside), before, "the earlier run, moved aside with its logs");
    let ckpt = aside.join(first.checkpoint.strip_prefix(&out).unwrap());
    assert!(ckpt.join("model.safetensors").exists(), "and its checkpoint");
    train(&config(&data, &out), &fresh).unwrap();
    assert!(
        tmp.path().join("stage1.previous-2").join("train.jsonl").exists(),
        "a second start over takes the next name"
    );
}
