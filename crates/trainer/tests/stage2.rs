//! Stage 2 end to end on small procedural episodes: the latent cache is reused, runs are
//! deterministic, resume is exact (with the weights' moving average too), and a variant without
//! touch trains too; a run can start from another run's weights (fine-tuning).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

mod common;

use common::{episodes, stage1};
use trainer::metrics::{column, read_rows};
use trainer::stage1::RunOptions;
use trainer::stage2::{Stage2Config, train};

fn config(data: &Path, s1: &Path, root: &Path, variant: &str) -> Stage2Config {
    let mut c = Stage2Config::smoke();
    c.variant = variant.into();
    c.data.dir = data.display().to_string();
    c.data.stage1 = s1.display().to_string();
    c.data.cache_dir = root.join("cache").display().to_string();
    c.data.held_out_fraction = 0.5;
    c.data.chunk_stride = 8;
    c.train.max_steps = 4;
    c.train.epochs = 10;
    c.train.grad_accumulation = 2;
    c.output_dir = root.join("runs/{variant}").display().to_string();
    c
}

fn totals(run: &Path) -> Vec<f64> {
    column(&read_rows(&run.join("train.jsonl")).unwrap(), "total").into_iter().map(|p| p.1).collect()
}

#[test]
fn stage2_is_deterministic_resumable_and_cached() {
    let tmp = tempfile::tempdir().unwrap();
    let data = episodes(tmp.path());
    let s1 = tmp.path().join("stage1");
    stage1(&data, &s1);

    let a_root = tmp.path().join("a");
    let ra = train(&config(&data, &s1, &a_root, "tacwam"), &RunOptions::quiet_cpu()).unwrap();
    assert_eq!(ra.steps, 4);
    assert_eq!(ra.cache, [0, 4], "first run encodes every episode");
    for term in ["video", "action", "tac_latent", "tac_decoded", "contact", "total"] {
        assert!(ra.last.contains_key(term), "{term} evaluated");
    }
    assert!(ra.samples[1] > 0 && ra.evaluated_on == "held-out", "{:?} {}", ra.samples, ra.evaluated_on);

    // Nothing held out: the evaluation runs on training chunks and the report says so (it
    // reported the training chunks as held out before).
    let mut z = config(&data, &s1, &a_root, "tacwam");
    z.data.held_out_fraction = 0.0;
    z.train.max_steps = 1;
    z.output_dir = tmp.path().join("z/{variant}").display().to_string();
    let rz = train(&z, &RunOptions::quiet_cpu()).unwrap();
    assert_eq!((rz.samples[1], rz.evaluated_on.as_str()), (0, "training"));

    // Same seed, shared cache: the same curve, every episode read from the cache.
    let mut b = config(&data, &s1, &a_root, "tacwam");
    b.output_dir = tmp.path().join("b/{variant}").display().to_string();
    let rb = train(&b, &RunOptions::quiet_cpu()).unwrap();
    assert_eq!(rb.cache, [4, 0], "warm cache");
    assert_eq!(totals(&ra.run_dir), totals(&rb.run_dir));

    // Interrupted after 2 steps and resumed: exactly the uninterrupted losses.
    let mut c = config(&data, &s1, &a_root, "tacwam");
    c.output_dir = tmp.path().join("c/{variant}").display().to_string();
    train(&c, &RunOptions { stop_after: Some(2), ..RunOptions::quiet_cpu() }).unwrap();
    let rc = train(&c, &RunOptions { resume: true, ..RunOptions::quiet_cpu() }).unwrap();
    assert_eq!(rc.steps, 4);
    assert_eq!(totals(&rc.run_dir), totals(&ra.run_dir));
    assert_eq!(rc.last, ra.last);
    assert!(rc.run_dir.join("loss_terms.png").is_file());

    // The weights' moving average: training is unchanged (the same losses, the same trained
    // weights, attached), the checkpoint's weights are the average and the held-out evaluation
    // scores it, and a resume continues both exactly. Weights are compared by name and value
    // (the writer's key order is not fixed, so the files' bytes may differ).
    let weights = |p: PathBuf| -> BTreeMap<String, Vec<f32>> {
        let bytes = std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
        st.tensors()
            .into_iter()
            .map(|(name, t)| (name, t.data().chunks(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect()))
            .collect()
    };
    let mut m = config(&data, &s1, &a_root, "tacwam");
    m.train.ema_decay = 0.99;
    m.output_dir = tmp.path().join("m/{variant}").display().to_string();
    let rm = train(&m, &RunOptions::quiet_cpu()).unwrap();
    assert_eq!(totals(&rm.run_dir), totals(&ra.run_dir));
    let trained = weights(ra.checkpoint.join("model.safetensors"));
    assert_eq!(weights(rm.checkpoint.join("files").join(trainer::ema::RAW_WEIGHTS_FILE)), trained);
    let averaged = weights(rm.checkpoint.join("model.safetensors"));
    assert_eq!(averaged.keys().collect::<Vec<_>>(), trained.keys().collect::<Vec<_>>());
    assert_ne!(averaged, trained, "the checkpoint deploys the average");
    assert_ne!(rm.last, ra.last, "the held-out evaluation scores the average");
    m.output_dir = tmp.path().join("n/{variant}").display().to_string();
    train(&m, &RunOptions { stop_after: Some(2), ..RunOptions::quiet_cpu() }).unwrap();
    let rn = train(&m, &RunOptions { resume: true, ..RunOptions::quiet_cpu() }).unwrap();
    assert_eq!(totals(&rn.run_dir), totals(&ra.run_dir));
    assert_eq!(weights(rn.checkpoint.join("model.safetensors")), averaged, "resumed average");
    m.train.ema_decay = 1.0;
    let e = train(&m, &RunOptions { fresh: true, ..RunOptions::quiet_cpu() }).unwrap_err().to_string();
    assert!(e.contains("train.ema_decay"), "{e}");

    // Action-only steps between the joint ones: the first joint step is the same, later ones
    // start from weights the extra steps moved; each row logs the action-only term; a resume
    // repeats the run exactly (their batches and noise are functions of the seed and step); and
    // a variant whose actions read the tactile futures has no action-only step, so it is refused.
    let mut s = config(&data, &s1, &a_root, "tacwam");
    s.train.action_steps = 2;
    s.output_dir = tmp.path().join("s/{variant}").display().to_string();
    let rs = train(&s, &RunOptions::quiet_cpu()).unwrap();
    let (with, without) = (totals(&rs.run_dir), totals(&ra.run_dir));
    assert_eq!(with[0], without[0], "step 1 precedes every action-only step");
    assert_ne!(with[1..], without[1..], "the action-only steps train");
    let only = column(&read_rows(&rs.run_dir.join("train.jsonl")).unwrap(), "action_only");
    assert_eq!(only.len(), 4);
    assert!(only.iter().all(|p| p.1.is_finite() && p.1 > 0.0), "{only:?}");
    s.output_dir = tmp.path().join("t/{variant}").display().to_string();
    train(&s, &RunOptions { stop_after: Some(2), ..RunOptions::quiet_cpu() }).unwrap();
    let rt = train(&s, &RunOptions { resume: true, ..RunOptions::quiet_cpu() }).unwrap();
    assert_eq!(totals(&rt.run_dir), with);
    assert_eq!(rt.last, rs.last);
    let mut v = config(&data, &s1, &a_root, "vt_wam");
    v.train.action_steps = 1;
    let e = train(&v, &RunOptions::quiet_cpu()).unwrap_err().to_string();
    assert!(e.contains("train.action_steps") && e.contains("vt_wam"), "{e}");

    // The smoke preset trains on two data-parallel workers; one worker computes the same
    // objective unsplit, so the curves agree to float rounding (and the split is not a no-op).
    assert_eq!(config(&data, &s1, &a_root, "tacwam").train.workers, 2);
    let mut d = config(&data, &s1, &a_root, "tacwam");
    d.train.workers = 1;
    d.output_dir = tmp.path().join("d/{variant}").display().to_string();
    let rd = train(&d, &RunOptions::quiet_cpu()).unwrap();
    let (one, two) = (totals(&rd.run_dir), totals(&ra.run_dir));
    assert_eq!(one.len(), two.len());
    for (step, (x, y)) in one.iter().zip(&two).enumerate() {
        let tol = if step == 0 { 1e-5 } else { 1e-3 };
        assert!((x - y).abs() <= tol * x.abs(), "step {}: 1 worker {x}, 2 workers {y}", step + 1);
    }

    // bf16 compute with f32 master weights: the same objective to bf16's precision, and the
    // checkpoint holds f32 weights.
    let mut h = config(&data, &s1, &a_root, "tacwam");
    h.train.precision = "bf16".into();
    h.output_dir = tmp.path().join("h/{variant}").display().to_string();
    let rh = train(&h, &RunOptions::quiet_cpu()).unwrap();
    let half = totals(&rh.run_dir);
    assert!(half.iter().all(|x| x.is_finite()));
    assert!((half[0] - two[0]).abs() <= 0.03 * two[0], "step 1: bf16 {} vs f32 {}", half[0], two[0]);
    // Really in bf16: over the run its losses leave f32's by far more than f32's own reordering
    // does (one worker against two), which any difference at all would not show (measured:
    // 2.8e-4 against 2.2e-7).
    let max_rel = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| (x - y).abs() / y.abs()).fold(0.0, f64::max);
    let (d_bf16, d_f32) = (max_rel(&half, &two), max_rel(&one, &two));
    assert!(d_bf16 > 10.0 * d_f32.max(1e-7), "bf16 {d_bf16:e} vs f32 reordering {d_f32:e}: f32-sized");
    let bytes = std::fs::read(rh.checkpoint.join("model.safetensors")).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    assert!(st.tensors().iter().all(|(_, t)| t.dtype() == safetensors::Dtype::F32), "f32 master weights");
    h.train.precision = "fp8".into();
    let e = train(&h, &RunOptions { fresh: true, ..RunOptions::quiet_cpu() }).unwrap_err().to_string();
    assert!(e.contains("train.precision") && e.contains("fp8"), "{e}");

    // fast_wam has no tactile terms.
    let rf = train(&config(&data, &s1, &a_root, "fast_wam"), &RunOptions::quiet_cpu()).unwrap();

    // Fine-tuning (`train.init_from`): the run starts from the named checkpoint's weights, not
    // the seeded ones (at a zero learning rate it ends on them exactly), and keeps the
    // normalizations those weights were trained in even where its own data would refit them;
    // a checkpoint of another variant, or no checkpoint, is refused under the key.
    let spec = |ck: &Path| {
        let info = checkpoint::Checkpoint::open(ck).unwrap().info;
        policy::PolicySpec::from_extra(&info.extra).unwrap()
    };
    let mut base = config(&data, &s1, &a_root, "tacwam");
    base.model.actions = "relative".into();
    base.model.video_norm = "channel".into();
    base.output_dir = tmp.path().join("e/{variant}").display().to_string();
    let re = train(&base, &RunOptions::quiet_cpu()).unwrap();
    let mut f = base.clone();
    f.train.init_from = re.run_dir.display().to_string();
    f.optim.lr = 0.0;
    f.data.held_out_fraction = 0.0;
    f.output_dir = tmp.path().join("f/{variant}").display().to_string();
    let rfi = train(&f, &RunOptions::quiet_cpu()).unwrap();
    let init = weights(re.checkpoint.join("model.safetensors"));
    assert_eq!(weights(rfi.checkpoint.join("model.safetensors")), init, "the init's weights, unmoved");
    let mut seeded = f.clone();
    seeded.train.init_from.clear();
    seeded.output_dir = tmp.path().join("g/{variant}").display().to_string();
    let rg = train(&seeded, &RunOptions::quiet_cpu()).unwrap();
    assert_ne!(weights(rg.checkpoint.join("model.safetensors")), init, "the seeded start is another");
    let (fine, own, first) = (spec(&rfi.checkpoint), spec(&rg.checkpoint), spec(&re.checkpoint));
    assert_ne!(own.actions, first.actions, "all four episodes refit the action encoding");
    assert_eq!(fine.actions, first.actions, "the fine-tuned run keeps the init's");
    assert_eq!((fine.proprio, fine.video_norm), (first.proprio, first.video_norm));
    f.train.init_from = rf.run_dir.display().to_string();
    let e = train(&f, &RunOptions { fresh: true, ..RunOptions::quiet_cpu() }).unwrap_err().to_string();
    assert!(e.contains("train.init_from") && e.contains("fast_wam"), "{e}");

    // An import folder (`cargo xtask import-weights`) as `train.init_from`: the generator starts
    // from the published tensors (here a FastWAM-format video + action checkpoint, whose action
    // weights also start the tactile expert), the rest from the seeded initialization; an import
    // made for another generator is refused with the differing field named.
    let gen_cfg = f.generator_config().unwrap();
    let device = burn::tensor::Device::flex();
    let published = mot_generator::model::MotModel::new(gen_cfg.without_tactile(), &device);
    let fastwam = tmp.path().join("fastwam.safetensors");
    mot_generator::weights::save_reference(&published, &fastwam).unwrap();
    let sources = pretrained::plan::Sources { action: Some(fastwam.clone()), ..Default::default() };
    let plan = pretrained::plan::ImportPlan::new(&sources, "smoke", gen_cfg).unwrap();
    let imp = tmp.path().join("import");
    plan.write(&imp, pretrained::folder::OutDtype::F32).unwrap();
    let mut fi = f.clone();
    fi.train.init_from = imp.display().to_string();
    fi.output_dir = tmp.path().join("i/{variant}").display().to_string();
    let ri = train(&fi, &RunOptions::quiet_cpu()).unwrap();
    let got = weights(ri.checkpoint.join("model.safetensors"));
    let src = mot_generator::weights::reference_tensors(&published).unwrap();
    for (ours, theirs) in [
        ("mot.video.patch_embedding.weight", "mixtures.video.patch_embedding.weight"),
        ("mot.video.blocks.1.modulation", "mixtures.video.blocks.1.modulation"),
        ("mot.action.blocks.0.modulation", "mixtures.action.blocks.0.modulation"),
        ("mot.tactile.blocks.0.modulation", "mixtures.action.blocks.0.modulation"),
    ] {
        assert_eq!(got[ours], src[theirs].1, "{ours} from the import's {theirs}");
    }
    assert_eq!(spec(&ri.checkpoint).actions, own.actions, "an import refits the normalizations");
    let mut wide = gen_cfg;
    wide.action.hidden = 96;
    let wide_src = tmp.path().join("wide.safetensors");
    let wide_model = mot_generator::model::MotModel::new(wide.without_tactile(), &device);
    mot_generator::weights::save_reference(&wide_model, &wide_src).unwrap();
    let sources = pretrained::plan::Sources { action: Some(wide_src), ..Default::default() };
    let wide_imp = tmp.path().join("import-wide");
    pretrained::plan::ImportPlan::new(&sources, "wide", wide)
        .unwrap()
        .write(&wide_imp, pretrained::folder::OutDtype::F32)
        .unwrap();
    fi.train.init_from = wide_imp.display().to_string();
    let e = train(&fi, &RunOptions { fresh: true, ..RunOptions::quiet_cpu() }).unwrap_err().to_string();
    assert!(e.contains("train.init_from") && e.contains("action: imported"), "{e}");
    f.train.init_from = tmp.path().join("nowhere").display().to_string();
    let e = train(&f, &RunOptions { fresh: true, ..RunOptions::quiet_cpu() }).unwrap_err().to_string();
    assert!(e.contains("train.init_from") && e.contains("nowhere"), "{e}");
    assert!(!rf.last.contains_key("tac_latent") && !rf.last.contains_key("contact"));
    assert!(rf.last.contains_key("video"));
    // Unknown variants are named.
    let e = train(&config(&data, &s1, &a_root, "tac_wam"), &RunOptions::quiet_cpu()).unwrap_err().to_string();
    assert!(e.contains("tac_wam") && e.contains("tacwam"), "{e}");
    // A proprio lag outside the history window is refused under its key, and the refusal
    // carries the proprio encoder's own error as its cause (it was flattened to text before).
    let mut l = config(&data, &s1, &a_root, "tacwam");
    l.model.proprio_lags = vec![1000];
    l.output_dir = tmp.path().join("l/{variant}").display().to_string();
    let e = train(&l, &RunOptions::quiet_cpu()).unwrap_err();
    assert!(e.to_string().contains("model.proprio_lags"), "{e}");
    let cause = std::error::Error::source(&e).expect("a cause");
    assert!(
        matches!(
            cause.downcast_ref::<policy::proprio::ProprioError>(),
            Some(policy::proprio::ProprioError::Lag { lag: 1000, .. })
        ),
        "{cause}"
    );
}
