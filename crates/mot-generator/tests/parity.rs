//! Golden test: the shared FastWAM parity fixture (`fixtures/fastwam-parity`) reproduced
//! output by output, and strict weight loading by reference names.

use std::path::PathBuf;

use burn::tensor::Device;
use mot_generator::model::MotModel;
use mot_generator::parity;
use mot_generator::weights::{config_from_reference, load_reference, reference_tensors, save_reference};

fn fixture(name: &str) -> Vec<u8> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/fastwam-parity").join(name);
    std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

#[test]
fn every_output_of_the_fixture_matches() {
    let results =
        parity::check(&fixture("weights.safetensors"), &fixture("case.safetensors"), &Device::flex()).unwrap();
    assert!(results.len() >= 30, "{} outputs compared", results.len());
    for name in
        ["pred_video", "pred_action", "pred_action_cached", "sample_out", "sample_states", "loss_total", "attn_mask"]
    {
        assert!(results.iter().any(|r| r.name == name), "{name} compared");
    }
    for r in &results {
        assert!(r.passes(), "{}: max abs {:e} > {:e}", r.name, r.max_abs, r.tolerance);
    }
    // The README's expected error is about 1e-6; much more would be suspicious even under 1e-4.
    let worst = results.iter().map(|r| r.max_abs).fold(0.0, f64::max);
    assert!(worst < 1e-5, "worst difference {worst:e}");
}

#[test]
fn the_fixture_config_and_a_save_load_round_trip() {
    let bytes = fixture("weights.safetensors");
    let cfg = config_from_reference(&bytes, "weights").unwrap();
    assert_eq!((cfg.video.hidden, cfg.action.hidden, cfg.layers, cfg.heads, cfg.head_dim), (64, 32, 2, 2, 32));
    assert!(cfg.tactile.is_none());
    let device = Device::flex();
    let model = load_reference(MotModel::new(cfg, &device), &bytes, "weights").unwrap();
    let tensors = reference_tensors(&model).unwrap();
    assert_eq!(tensors.len(), 139);
    assert_eq!(tensors.values().map(|t| t.1.len()).sum::<usize>(), 239_591);
    assert_eq!(cfg.param_counts().total(), 239_591, "the formula agrees with the fixture");
    for preset in [mot_generator::config::MotConfig::tiny(), mot_generator::config::MotConfig::tiny().without_tactile()]
    {
        let m = MotModel::new(preset, &device);
        assert_eq!(burn::module::Module::num_params(&m), preset.param_counts().total());
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("w.safetensors");
    save_reference(&model, &path).unwrap();
    let again = load_reference(MotModel::new(cfg, &device), &std::fs::read(&path).unwrap(), "w").unwrap();
    assert_eq!(reference_tensors(&again).unwrap(), tensors, "save then load is exact");
}

#[test]
fn bad_weights_name_the_key() {
    let bytes = fixture("weights.safetensors");
    let cfg = config_from_reference(&bytes, "weights").unwrap();
    let device = Device::flex();
    // The same file for a model with a tactile expert: its keys are missing.
    let mut with_touch = cfg;
    with_touch.tactile = Some(mot_generator::config::ExpertConfig { hidden: 32, ffn: 64, io_dim: 128 });
    let e = load_reference(MotModel::new(with_touch, &device), &bytes, "weights").unwrap_err().to_string();
    assert!(e.contains("missing mixtures.tactile.tactile_encoder.weight"), "{e}");
    // A wider model: shape mismatches are named with both shapes.
    let mut wider = cfg;
    wider.action.ffn = 96;
    let e = load_reference(MotModel::new(wider, &device), &bytes, "weights").unwrap_err().to_string();
    assert!(
        e.contains("mixtures.action.blocks.0.ffn.0.weight: file has shape [64, 32], the model needs [96, 32]"),
        "{e}"
    );
    // A model with fewer layers leaves keys unused: they are unknown to it.
    let mut shallow = cfg;
    shallow.layers = 1;
    let e = load_reference(MotModel::new(shallow, &device), &bytes, "weights").unwrap_err().to_string();
    assert!(e.contains("unknown key mixtures.video.blocks.1.modulation"), "{e}");
    assert!(
        load_reference(MotModel::new(cfg, &device), b"not safetensors", "junk")
            .unwrap_err()
            .to_string()
            .contains("junk")
    );
}
