//! Stage 2 across processes (`--features mpi`): two ranks launched by Open MPI's `mpirun` on
//! this machine give the weights one process gives with the same global batch; a rank that dies
//! ends the job with an error naming it, and the last checkpoint stays valid.
//!
//! The test binary launches itself under `mpirun` (`rank_child`, ignored when run directly):
//! each rank initializes MPI and trains the run the parent describes in the environment.
#![cfg(feature = "mpi")]

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use common::episodes;
use trainer::stage1::{RunOptions, Stage1Config};
use trainer::stage2::{Stage2Config, train};

const CHILD: &str = "TACWAM_MPI_TEST_ROOT";
const KILL: &str = "TACWAM_MPI_TEST_KILL_RANK";

/// The Stage 2 run under `root` (its data and Stage 1 written by the parent), into `out`.
fn config(root: &Path, out: &str, workers: usize) -> Stage2Config {
    let mut c = Stage2Config::smoke();
    c.data.dir = root.join("data").display().to_string();
    c.data.stage1 = root.join("stage1").display().to_string();
    c.data.cache_dir = root.join("cache").display().to_string();
    c.data.held_out_fraction = 0.5;
    c.data.chunk_stride = 8;
    c.train.batch_size = 4;
    c.train.grad_accumulation = 2;
    c.train.max_steps = 3;
    c.train.epochs = 10;
    c.train.action_steps = 1;
    c.train.workers = workers;
    c.train.threads = 1;
    c.output_dir = root.join(out).display().to_string();
    c
}

fn weights(run: &Path) -> Vec<(String, Vec<f32>)> {
    let dir = checkpoint::resolve(run).unwrap().unwrap();
    let bytes = std::fs::read(dir.join(checkpoint::WEIGHTS_FILE)).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut out: Vec<(String, Vec<f32>)> = st
        .tensors()
        .into_iter()
        .map(|(k, v)| (k, v.data().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect()))
        .collect();
    out.sort_by(|a, b| a.0.cmp(&b.0));
    out
}

fn mpirun(root: &Path, np: usize, extra_env: &[(&str, &str)]) -> std::process::Output {
    let exe = std::env::current_exe().unwrap();
    let mut cmd = Command::new("mpirun");
    // Root in containers; more ranks than cores is fine for a test.
    cmd.args(["--allow-run-as-root", "--oversubscribe", "-np", &np.to_string()]).args(["-x", CHILD]).env(CHILD, root);
    for (k, v) in extra_env {
        cmd.args(["-x", k]).env(k, v);
    }
    cmd.arg(exe).args(["--ignored", "--exact", "rank_child", "--test-threads=1", "--nocapture"]);
    cmd.output().expect("mpirun (Debian's openmpi-bin) is installed")
}

#[test]
#[ignore = "a rank of the job `two_ranks_make_one_process_update` launches"]
fn rank_child() {
    let Some(root) = std::env::var_os(CHILD).map(PathBuf::from) else { return };
    let job = trainer::distributed::mpi::init().expect("MPI");
    let (rank, size) = (job.rank, job.size);
    let mut opts = RunOptions::quiet_cpu();
    if let Some(k) = std::env::var_os(KILL).and_then(|v| v.into_string().ok()) {
        // The fault run: train to its first checkpoint, then the named rank dies mid-run.
        let mut c = config(&root, "killed", 1);
        c.train.checkpoint_every = 1;
        c.train.max_steps = 3;
        opts.stop_after = Some(1);
        train(&c, &opts).expect("the first step");
        assert_eq!(size, 2);
        if rank.to_string() == k {
            std::process::abort();
        }
        opts.resume = true;
        opts.stop_after = None;
        let _ = train(&c, &opts);
        return;
    }
    train(&config(&root, "ranks", 1), &opts).expect("the distributed run");
}

#[test]
fn two_ranks_make_one_process_update_and_a_dead_rank_is_named() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path();
    let data = episodes(root);
    let mut s1 = Stage1Config::smoke();
    s1.data.dir = data.display().to_string();
    s1.data.held_out_fraction = 0.5;
    s1.train.max_steps = 2;
    s1.train.threads = 1;
    s1.output.dir = root.join("stage1").display().to_string();
    trainer::stage1::train(&s1, &RunOptions::quiet_cpu()).unwrap();
    // One process with the same global batch, split between two thread workers as the two
    // ranks split it.
    train(&config(root, "single", 2), &RunOptions::quiet_cpu()).unwrap();

    let out = mpirun(root, 2, &[]);
    assert!(
        out.status.success(),
        "mpirun: {}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let (one, two) = (weights(&root.join("single")), weights(&root.join("ranks")));
    assert_eq!(one.len(), two.len());
    let mut worst = 0f32;
    for ((k, a), (k2, b)) in one.iter().zip(&two) {
        assert_eq!(k, k2);
        let scale = a.iter().map(|v| v.abs()).fold(0f32, f32::max).max(1e-3);
        let diff = a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0f32, f32::max);
        worst = worst.max(diff / scale);
    }
    assert!(worst <= 1e-6, "relative weight difference {worst}");
    // The training log is rank 0's and has the same losses.
    let log = |run: &str| std::fs::read_to_string(root.join(run).join("train.jsonl")).unwrap();
    let totals = |text: String| -> Vec<f64> {
        text.lines().map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap()["total"].as_f64().unwrap()).collect()
    };
    let (t1, t2) = (totals(log("single")), totals(log("ranks")));
    assert_eq!(t1.len(), 3);
    for (a, b) in t1.iter().zip(&t2) {
        assert!((a - b).abs() <= 1e-6 * a.abs().max(1.0), "{a} vs {b}");
    }

    // Rank 1 dies after the first checkpoint: the job fails naming it, the checkpoint loads.
    let out = mpirun(root, 2, &[(KILL, "1")]);
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(!out.status.success(), "{text}");
    assert!(text.contains("rank 1"), "the launcher names the dead rank: {text}");
    let ck = checkpoint::resolve(&root.join("killed")).unwrap().unwrap();
    checkpoint::Checkpoint::open(&ck).unwrap();
}
