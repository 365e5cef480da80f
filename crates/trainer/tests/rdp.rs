//! RDP's training end to end on small procedural episodes: both stages through the shared loop,
//! a falling tokenizer loss, determinism, an exact resume, and a deployable checkpoint that
//! carries the tokenizer and the spec.

use std::path::Path;

mod common;

use common::{episodes, stage1};
use trainer::metrics::{column, read_rows};
use trainer::rdp::{RdpConfig, spec_of, train};
use trainer::stage1::RunOptions;

fn config(root: &Path, out: &str) -> RdpConfig {
    let mut c = RdpConfig::smoke();
    c.data.dir = root.join("data").display().to_string();
    c.data.stage1 = root.join("stage1").display().to_string();
    c.data.cache_dir = root.join("cache").display().to_string();
    c.data.held_out_fraction = 0.5;
    c.data.chunk_stride = 4;
    c.output_dir = root.join(out).display().to_string();
    c
}

fn losses(run: &Path) -> Vec<f64> {
    column(&read_rows(&run.join("train.jsonl")).unwrap(), "loss").into_iter().map(|p| p.1).collect()
}

#[test]
fn rdp_trains_both_stages_deterministically_and_resumes_exactly() {
    let tmp = tempfile::tempdir().unwrap();
    let data = episodes(tmp.path());
    stage1(&data, &tmp.path().join("stage1"));

    // A longer tokenizer run: its held-out reconstruction falls.
    let mut long = config(tmp.path(), "long");
    long.tokenizer.max_steps = 60;
    long.tokenizer.optim.lr = 3e-3;
    long.ldp.max_steps = 2;
    let r = train(&long, &RunOptions::quiet_cpu()).unwrap();
    let l1 = |v: &[(String, f64)]| v.iter().find(|(k, _)| k == "l1").unwrap().1;
    assert!(
        l1(&r.tokenizer.last) < 0.7 * l1(&r.tokenizer.initial),
        "{:?} -> {:?}",
        r.tokenizer.initial,
        r.tokenizer.last
    );
    assert_eq!((r.tokenizer.steps, r.ldp.steps), (60, 2));
    assert_eq!(r.pca_fitted_on, "held-out");
    assert!(r.windows[0] > 0 && r.windows[1] > 0);
    for k in ["loss", "action_l1"] {
        assert!(r.ldp.last.iter().any(|(n, v)| n == k && v.is_finite()), "{k} in {:?}", r.ldp.last);
    }

    // The deployable checkpoint: the latent policy's, with the tokenizer and the full spec.
    let ck = checkpoint::Checkpoint::open(&r.ldp.checkpoint).unwrap();
    assert_eq!(ck.info.kind, "rdp");
    assert!(ck.file(policy::rdp::TOKENIZER_FILE).is_some());
    let spec = spec_of(&ck).unwrap();
    assert_eq!(spec.pca.len(), 2);
    assert_eq!(spec.tokenizer.tactile_dim, 2 * long.model.pca_components);
    assert_eq!(spec.latent_range.min.len(), spec.tokenizer.embed_channels);
    assert!(spec.latent_range.min.iter().zip(&spec.latent_range.max).all(|(a, b)| a < b));
    // Task conditioning: the episodes' one prompt, its one-hot in every observation step.
    assert_eq!(spec.prompts.len(), 1);
    assert_eq!(spec.ldp.low_dim, 7 + spec.tokenizer.tactile_dim + 1);

    // Same seed: the same curves; interrupted and resumed: exactly the uninterrupted ones.
    let a = train(&config(tmp.path(), "a"), &RunOptions::quiet_cpu()).unwrap();
    let b = train(&config(tmp.path(), "b"), &RunOptions::quiet_cpu()).unwrap();
    for stage in ["tokenizer", "ldp"] {
        let (la, lb) = (losses(&a.run_dir.join(stage)), losses(&b.run_dir.join(stage)));
        assert_eq!(la.len(), 4);
        assert_eq!(la, lb, "{stage}");
    }
    let c = config(tmp.path(), "c");
    // Stops inside the tokenizer's run; the latent policy starts only on the resume.
    let cut = train(&c, &RunOptions { stop_after: Some(2), ..RunOptions::quiet_cpu() }).unwrap();
    assert_eq!((cut.tokenizer.steps, cut.ldp.steps), (2, 0));
    let rc = train(&c, &RunOptions { resume: true, ..RunOptions::quiet_cpu() }).unwrap();
    for stage in ["tokenizer", "ldp"] {
        assert_eq!(losses(&a.run_dir.join(stage)), losses(&rc.run_dir.join(stage)), "{stage} resumed");
    }

    // A finished run is not overwritten without --fresh.
    let again = train(&config(tmp.path(), "a"), &RunOptions::quiet_cpu());
    assert!(again.is_err_and(|e| e.to_string().contains("tokenizer")), "refused");
}
