//! Import round trips on checkpoints the tests write in the published formats: a Wan2.2 DiT
//! as bf16 safetensors in two shards with an index json and Wan's config.json, a FastWAM
//! ActionDiT backbone payload and a FastWAM run as PyTorch `.pt`, the Wan2.2 VAE as a PyTorch
//! `.pth` (the width-8 fixture's real-named weights plus decoder-side tensors), and FastWAM's
//! parity weights as safetensors.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use burn::tensor::Device;
use mot_generator::config::MotConfig;
use mot_generator::model::MotModel;
use mot_generator::weights::{ReferenceTensors, config_from_reference, reference_tensors};
use pretrained::ImportError;
use pretrained::folder::{ImportedGenerator, OutDtype, REPORT_FILE, imported_vae};
use pretrained::plan::{ActionKind, ImportPlan, Origin, Sources};
use pretrained::torch_file::{self, TorchDtype, Value};
use safetensors::Dtype;

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../fixtures").join(name)
}

fn tiny() -> MotConfig {
    let mut c = MotConfig::tiny();
    c.layers = 2;
    c
}

/// Reference tensors of a seeded generator: the "published" weights.
fn published(cfg: MotConfig) -> ReferenceTensors {
    let device = Device::flex();
    device.seed(7);
    reference_tensors(&MotModel::new(cfg, &device)).unwrap()
}

type Stored = (Vec<usize>, Vec<f32>);

fn under<'a>(t: &'a ReferenceTensors, prefix: &'a str) -> impl Iterator<Item = (String, &'a Stored)> {
    t.iter().filter_map(move |(k, v)| k.strip_prefix(prefix).map(|r| (r.to_string(), v)))
}

fn bf16_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| half::bf16::from_f32(*x).to_le_bytes()).collect()
}

/// The video expert as Wan2.2-TI2V-5B ships its DiT: bf16, two shards, an index, config.json.
fn write_dit(dir: &Path, t: &ReferenceTensors, cfg: &MotConfig) {
    std::fs::create_dir_all(dir).unwrap();
    let video: Vec<(String, &Stored)> = under(t, "mixtures.video.").collect();
    let half = video.len() / 2;
    let mut weight_map = serde_json::Map::new();
    for (i, part) in [&video[..half], &video[half..]].into_iter().enumerate() {
        let name = format!("diffusion_pytorch_model-0000{}-of-00002.safetensors", i + 1);
        let bytes: Vec<(String, Vec<usize>, Vec<u8>)> =
            part.iter().map(|(k, (s, v))| (k.clone(), s.clone(), bf16_bytes(v))).collect();
        let views: Vec<(String, safetensors::tensor::TensorView<'_>)> = bytes
            .iter()
            .map(|(k, s, b)| (k.clone(), safetensors::tensor::TensorView::new(Dtype::BF16, s.clone(), b).unwrap()))
            .collect();
        safetensors::serialize_to_file(views, None, &dir.join(&name)).unwrap();
        for (k, _) in part {
            weight_map.insert(k.clone(), serde_json::Value::String(name.clone()));
        }
    }
    let index = serde_json::json!({"metadata": {"total_size": 0}, "weight_map": weight_map});
    std::fs::write(dir.join("diffusion_pytorch_model.safetensors.index.json"), index.to_string()).unwrap();
    let config = serde_json::json!({
        "_class_name": "WanModel", "dim": cfg.video.hidden, "ffn_dim": cfg.video.ffn, "freq_dim": cfg.freq_dim,
        "in_dim": cfg.video.io_dim, "out_dim": cfg.video.io_dim, "num_heads": cfg.heads, "num_layers": cfg.layers,
        "eps": cfg.eps, "model_type": "ti2v", "text_len": 512, "text_dim": cfg.text_dim,
    });
    std::fs::write(dir.join("config.json"), config.to_string()).unwrap();
}

fn state_dict<'a>(items: impl Iterator<Item = (String, &'a Stored)>) -> Value {
    Value::StateDict(items.map(|(k, (s, v))| (k, torch_file::tensor(s, v.clone()))).collect())
}

/// FastWAM's `preprocess_action_dit_backbone.py` output: the action expert without its encoder
/// and head, with the payload's `policy` and `meta`.
fn write_backbone(path: &Path, t: &ReferenceTensors, cfg: &MotConfig) {
    let backbone =
        under(t, "mixtures.action.").filter(|(k, _)| !k.starts_with("action_encoder.") && !k.starts_with("head."));
    let meta = Value::Dict(vec![
        ("hidden_dim".into(), Value::Int(cfg.action.hidden as i32)),
        ("ffn_dim".into(), Value::Int(cfg.action.ffn as i32)),
        ("num_layers".into(), Value::Int(cfg.layers as i32)),
        ("num_heads".into(), Value::Int(cfg.heads as i32)),
        ("attn_head_dim".into(), Value::Int(cfg.head_dim as i32)),
        ("text_dim".into(), Value::Int(cfg.text_dim as i32)),
        ("freq_dim".into(), Value::Int(cfg.freq_dim as i32)),
        ("eps".into(), Value::Float(cfg.eps)),
    ]);
    let policy = Value::Dict(vec![
        ("skip_prefixes".into(), Value::List(vec![Value::Str("action_encoder.".into()), Value::Str("head.".into())])),
        ("alpha_scaling".into(), Value::Bool(true)),
        ("interpolation".into(), Value::Str("sequential_1d_linear_align_corners_true".into())),
    ]);
    let payload = Value::Dict(vec![
        ("policy".into(), policy),
        ("backbone_state_dict".into(), state_dict(backbone)),
        ("meta".into(), meta),
    ]);
    torch_file::write(path, &payload).unwrap();
}

/// `Wan2.2_VAE.pth`: the fixture's encoder under its real names, plus decoder-side tensors.
fn write_vae(path: &Path) {
    let bytes = std::fs::read(fixture("wan-vae-encoder/weights.safetensors")).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut items: Vec<(String, Value)> = st
        .tensors()
        .into_iter()
        .map(|(k, v)| {
            let data = v.data().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
            (k, torch_file::tensor(v.shape(), data))
        })
        .collect();
    items.sort_by(|a, b| a.0.cmp(&b.0));
    items.push(("decoder.conv1.weight".into(), torch_file::tensor(&[8, 48, 3, 3, 3], vec![0.5; 8 * 48 * 27])));
    items.push(("conv2.weight".into(), torch_file::tensor(&[48, 48, 1, 1, 1], vec![0.25; 48 * 48])));
    torch_file::write(path, &Value::StateDict(items)).unwrap();
}

fn values(t: &ReferenceTensors, k: &str) -> Vec<f32> {
    t[k].1.clone()
}

#[test]
fn wan_dit_backbone_and_vae_import_and_load_with_no_missing_or_unexpected_key() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = tiny();
    let src = published(cfg);
    let dit = tmp.path().join("Wan2.2-TI2V-5B");
    write_dit(&dit, &src, &cfg);
    let action = tmp.path().join("ActionDiT_backbone.pt");
    write_backbone(&action, &src, &cfg);
    let vae = tmp.path().join("Wan2.2_VAE.pth");
    write_vae(&vae);
    let sources = Sources { dit: Some(dit), action: Some(action), vae: Some(vae) };
    let plan = ImportPlan::new(&sources, "tiny", cfg).unwrap();
    assert!(plan.problems.is_empty(), "{:#?}", plan.problems);
    assert_eq!(plan.action_kind, Some(ActionKind::ActionDitBackbone));
    // Fresh: exactly what no published checkpoint has.
    let fresh: BTreeSet<&str> = plan.fresh().into_iter().map(|(k, _, _)| k).collect();
    let expected: BTreeSet<&str> = [
        "mixtures.action.action_encoder.weight",
        "mixtures.action.action_encoder.bias",
        "mixtures.action.head.weight",
        "mixtures.action.head.bias",
        "mixtures.tactile.tactile_encoder.weight",
        "mixtures.tactile.tactile_encoder.bias",
        "mixtures.tactile.head.weight",
        "mixtures.tactile.head.bias",
        "proprio_encoder.weight",
        "proprio_encoder.bias",
        "history_modulation.0.weight",
        "history_modulation.0.bias",
        "history_modulation.2.weight",
        "history_modulation.2.bias",
    ]
    .into();
    assert_eq!(fresh, expected);
    let summary = plan.summary();
    for needle in [
        "mixtures.video.blocks.{0..1}.self_attn.q.weight <- dit:blocks.{0..1}.self_attn.q.weight bf16",
        "safetensors in 2 shards",
        "FastWAM ActionDiT backbone",
        "no problems",
        "skipped: vae: 2 decoder-side tensors",
    ] {
        assert!(summary.contains(needle), "{needle:?} not in\n{summary}");
    }

    let out = tmp.path().join("import");
    let report = plan.write(&out, OutDtype::F32).unwrap();
    assert_eq!(report.vae.map(|v| v.0), Some(8));
    assert!(out.join(REPORT_FILE).is_file() && !tmp.path().join("import.partial").exists());
    // Never over an earlier import.
    assert!(matches!(plan.write(&out, OutDtype::F32), Err(ImportError::Exists(_))));

    // Training's side: load into a fresh generator, strictly.
    let device = Device::flex();
    let imported = ImportedGenerator::open(&out).unwrap();
    assert_eq!(imported.config, cfg);
    let fresh_model = MotModel::new(cfg, &device);
    let before = reference_tensors(&fresh_model).unwrap();
    let loaded = reference_tensors(&imported.load_into(fresh_model).unwrap()).unwrap();
    let bf16 = |v: Vec<f32>| -> Vec<f32> { v.into_iter().map(|x| half::bf16::from_f32(x).to_f32()).collect() };
    for k in [
        "mixtures.video.patch_embedding.weight",
        "mixtures.video.blocks.1.ffn.0.weight",
        "mixtures.video.head.modulation",
    ] {
        assert_eq!(values(&loaded, k), bf16(values(&src, k)), "{k}: the DiT's bf16 values, as f32");
    }
    for k in ["mixtures.action.blocks.0.self_attn.q.weight", "mixtures.action.time_projection.1.bias"] {
        assert_eq!(values(&loaded, k), values(&src, k), "{k}: the backbone's f32 values");
    }
    let tactile = "mixtures.tactile.blocks.1.cross_attn.o.weight";
    assert_eq!(values(&loaded, tactile), values(&src, "mixtures.action.blocks.1.cross_attn.o.weight"));
    for k in expected {
        assert_eq!(values(&loaded, k), values(&before, k), "{k}: fresh keeps the run's own initialization");
    }
    // A variant without touch loads the same import without the tactile expert.
    imported.load_into(MotModel::new(cfg.without_tactile(), &device)).unwrap();
    // Another architecture is refused with the differing fields named.
    let mut wider = cfg;
    wider.action.hidden = 96;
    let e = imported.load_into(MotModel::new(wider, &device)).unwrap_err().to_string();
    assert!(e.contains("action: imported"), "{e}");

    // The imported VAE encoder reproduces the Wan2.2 fixture.
    let enc = imported_vae(&out, &device).unwrap().unwrap();
    assert_eq!(enc.config().dim, 8);
    let weights = std::fs::read(out.join("vae.safetensors")).unwrap();
    let case = std::fs::read(fixture("wan-vae-encoder/case.safetensors")).unwrap();
    let diffs = saf::wan_vae::compare_fixture(&weights, &case, &device).unwrap();
    assert!(diffs.len() >= 40);
    for d in diffs {
        assert!(d.max_abs <= saf::wan_vae::FIXTURE_TOLERANCE, "{}: {}", d.name, d.max_abs);
    }
}

#[test]
fn a_fastwam_run_brings_its_action_head_and_proprio_encoder() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = tiny();
    let src = published(cfg);
    // `FastWAM.save_checkpoint`: {"mot": mot.state_dict(), "step": .., "torch_dtype": .., "proprio_encoder": ..}.
    let mot = state_dict(
        src.iter()
            .filter(|(k, _)| k.starts_with("mixtures.") && !k.starts_with("mixtures.tactile."))
            .map(|(k, v)| (k.clone(), v)),
    );
    let proprio = state_dict(under(&src, "proprio_encoder."));
    let payload = Value::Dict(vec![
        ("mot".into(), mot),
        ("step".into(), Value::Int(20000)),
        ("torch_dtype".into(), Value::Str("torch.bfloat16".into())),
        ("proprio_encoder".into(), proprio),
    ]);
    let run = tmp.path().join("step_020000.pt");
    torch_file::write(&run, &payload).unwrap();
    let plan = ImportPlan::new(&Sources { action: Some(run), ..Default::default() }, "tiny", cfg).unwrap();
    assert!(plan.problems.is_empty(), "{:#?}", plan.problems);
    assert_eq!(plan.action_kind, Some(ActionKind::FastWam));
    let fresh: Vec<&str> = plan.fresh().into_iter().map(|(k, _, _)| k).collect();
    assert!(
        fresh.iter().all(|k| k.starts_with("history_modulation.")
            || k.starts_with("mixtures.tactile.tactile_encoder.")
            || k.starts_with("mixtures.tactile.head.")),
        "{fresh:?}"
    );
    let origin = |t: &str| plan.generator.iter().find(|a| a.target == t).map(|a| a.origin.clone()).unwrap();
    assert!(matches!(origin("proprio_encoder.weight"), Origin::Source { .. }));
    assert!(matches!(origin("mixtures.video.blocks.0.modulation"), Origin::Source { .. }));
    assert!(matches!(origin("mixtures.action.head.weight"), Origin::Source { .. }));

    // With the action expert widened (the `sim` recipe) the tactile expert cannot be copied
    // from it: it is fresh, with the reason, not a problem.
    let mut wide = cfg;
    wide.action.hidden = 96;
    wide.action.ffn = 192;
    let wide_src = tmp.path().join("wide.safetensors");
    mot_generator::weights::save_reference(&MotModel::new(wide.without_tactile(), &Device::flex()), &wide_src).unwrap();
    let plan = ImportPlan::new(&Sources { action: Some(wide_src), ..Default::default() }, "wide", wide).unwrap();
    assert!(plan.problems.is_empty(), "{:#?}", plan.problems);
    let (_, _, why) = plan.fresh().into_iter().find(|(k, _, _)| *k == "mixtures.tactile.blocks.0.modulation").unwrap();
    assert!(why.contains("differ from the action expert's (96 / 192)"), "{why}");
}

#[test]
fn fastwams_parity_weights_import_whole() {
    let path = fixture("fastwam-parity/weights.safetensors");
    let cfg = config_from_reference(&std::fs::read(&path).unwrap(), "weights").unwrap();
    let plan = ImportPlan::new(&Sources { action: Some(path), ..Default::default() }, "fastwam-parity", cfg).unwrap();
    assert!(plan.problems.is_empty(), "{:#?}", plan.problems);
    let fresh: Vec<&str> = plan.fresh().into_iter().map(|(k, _, _)| k).collect();
    assert!(fresh.is_empty(), "a video + action MoT has no part FastWAM lacks: {fresh:?}");
    let tmp = tempfile::tempdir().unwrap();
    plan.write(&tmp.path().join("i"), OutDtype::Bf16).unwrap();
    let g = ImportedGenerator::open(&tmp.path().join("i")).unwrap();
    g.load_into(MotModel::new(cfg, &Device::flex())).unwrap();
}

#[test]
fn every_missing_unexpected_and_misshaped_key_is_named() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = tiny();
    let mut src = published(cfg);
    // The DiT loses a tensor, gains a stray one, and one has the wrong shape.
    src.remove("mixtures.video.blocks.1.norm3.bias");
    src.insert("mixtures.video.img_emb.proj.weight".into(), (vec![4, 4], vec![0.0; 16]));
    src.get_mut("mixtures.video.blocks.0.ffn.0.weight").unwrap().0 = vec![cfg.video.hidden, cfg.video.ffn];
    let dit = tmp.path().join("dit");
    write_dit(&dit, &src, &cfg);
    // The backbone is for another width: its meta and shapes say so.
    let mut other = cfg;
    other.action.hidden = 96;
    let action = tmp.path().join("backbone.pt");
    write_backbone(&action, &published(other), &other);
    let plan = ImportPlan::new(&Sources { dit: Some(dit), action: Some(action), vae: None }, "tiny", cfg).unwrap();
    let all = plan.problems.join("\n");
    for needle in [
        "missing dit:blocks.1.norm3.bias",
        "unexpected dit:img_emb.proj.weight",
        "dit:blocks.0.ffn.0.weight: shape [128, 256], the tiny generator's mixtures.video.blocks.0.ffn.0.weight needs [256, 128]",
        "meta.hidden_dim = 96, the generator's action expert has 64",
        "action:blocks.0.self_attn.q.weight: shape [128, 96]",
    ] {
        assert!(all.contains(needle), "{needle:?} not in\n{all}");
    }
    assert!(plan.summary().contains("problems:"));
    let e = plan.write(&tmp.path().join("out"), OutDtype::F32).unwrap_err().to_string();
    assert!(e.contains("do not fit the tiny generator"), "{e}");
    assert!(!tmp.path().join("out").exists(), "nothing is written");

    // Wan's config.json disagreeing on heads is caught though no shape shows it.
    let dit2 = tmp.path().join("dit2");
    write_dit(&dit2, &published(cfg), &cfg);
    let mut c: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dit2.join("config.json")).unwrap()).unwrap();
    c["num_heads"] = serde_json::json!(8);
    std::fs::write(dit2.join("config.json"), c.to_string()).unwrap();
    let plan = ImportPlan::new(&Sources { dit: Some(dit2), ..Default::default() }, "tiny", cfg).unwrap();
    assert!(plan.problems.iter().any(|p| p.contains("num_heads = 8, the generator has 4")), "{:?}", plan.problems);
}

#[test]
fn broken_files_are_refused_with_their_name() {
    let tmp = tempfile::tempdir().unwrap();
    let junk = tmp.path().join("junk.safetensors");
    std::fs::write(&junk, b"\x10\x00\x00\x00\x00\x00\x00\x00{not json}xxxxxxx").unwrap();
    let e = ImportPlan::new(&Sources { dit: Some(junk.clone()), ..Default::default() }, "tiny", tiny()).unwrap_err();
    assert!(e.to_string().contains("junk.safetensors") && e.to_string().contains("json"), "{e}");
    let pt = tmp.path().join("junk.pt");
    std::fs::write(&pt, b"PK not really").unwrap();
    let e = ImportPlan::new(&Sources { action: Some(pt), ..Default::default() }, "tiny", tiny()).unwrap_err();
    assert!(e.to_string().contains("junk.pt"), "{e}");
    // An index naming a shard that lacks the tensor.
    let dir = tmp.path().join("sharded");
    write_dit(&dir, &published(tiny()), &tiny());
    let index = dir.join("diffusion_pytorch_model.safetensors.index.json");
    let mut j: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&index).unwrap()).unwrap();
    j["weight_map"]["ghost.weight"] = serde_json::json!("diffusion_pytorch_model-00001-of-00002.safetensors");
    std::fs::write(&index, j.to_string()).unwrap();
    let e = ImportPlan::new(&Sources { dit: Some(dir), ..Default::default() }, "tiny", tiny()).unwrap_err().to_string();
    assert!(e.contains("ghost.weight") && e.contains("00001-of-00002"), "{e}");
    let e = ImportPlan::new(&Sources::default(), "tiny", tiny()).unwrap_err().to_string();
    assert!(e.contains("nothing to import"), "{e}");
    // bf16 PyTorch tensors read as f32.
    let p = tmp.path().join("b.pth");
    let v = vec![1.0f32, -2.5, 3.140625];
    torch_file::write(
        &p,
        &Value::StateDict(vec![(
            "x".into(),
            Value::Tensor { dtype: TorchDtype::BF16, shape: vec![3], data: v.clone() },
        )]),
    )
    .unwrap();
    let f = pretrained::tensors::TensorFile::open(&p).unwrap();
    assert_eq!(f.read_f32("x").unwrap(), v);
}
