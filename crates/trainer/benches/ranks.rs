//! Stage 2 training throughput across processes: the `cpu` preset's `tiny` generator, batch 8,
//! joint steps from a warm latent cache, on 1 and 2 ranks of Open MPI's `mpirun` with one
//! thread each, beside one process with two thread workers of one thread (the split the ranks
//! make, without the messages). The difference between the 2-rank and the 2-worker rows is
//! the price of the all-reduce. Each configuration runs twice; samples/s are the median over a
//! run's optimizer steps after its first 5 (`train.jsonl`'s `samples_per_s`: the global batch
//! over the step's time; set-up, evaluation and checkpoints excluded).
//!
//! `cargo bench -p trainer --features mpi --bench ranks` (needs `mpirun`; prints a table).

use std::path::{Path, PathBuf};
use std::process::Command;

use trainer::stage1::{RunOptions, Stage1Config};
use trainer::stage2::Stage2Config;

#[path = "../tests/common/mod.rs"]
mod common;

use common::stage2_on;

const ROOT: &str = "TACWAM_RANKS_BENCH_ROOT";
const OUT: &str = "TACWAM_RANKS_BENCH_OUT";
const STEPS: u64 = 40;

fn config(root: &Path, out: &str, workers: usize) -> Stage2Config {
    let mut c = stage2_on(root, Stage2Config::cpu(), out, workers);
    c.data.held_out_fraction = 0.0;
    c.data.eval_samples = 1;
    c.data.chunk_stride = 2;
    c.train.batch_size = 8;
    c.train.grad_accumulation = 1;
    c.train.max_steps = STEPS;
    c.train.epochs = 1000;
    c.train.action_steps = 0;
    c.train.eval_every = 0;
    c.train.checkpoint_every = 0;
    c
}

fn main() {
    if let Some(root) = std::env::var_os(ROOT).map(PathBuf::from) {
        // A rank of a job the parent launched.
        let job = trainer::distributed::mpi::init().expect("MPI");
        let out = std::env::var(OUT).expect("the run folder");
        trainer::stage2::train(&config(&root, &out, 1), &RunOptions::quiet_cpu()).unwrap_or_else(|e| job.abort(&e));
        return;
    }
    let tmp = tempfile::tempdir().expect("temp dir");
    let root = tmp.path();
    let data = common::episodes(root);
    let mut s1 = Stage1Config::smoke();
    s1.data.dir = data.display().to_string();
    s1.data.held_out_fraction = 0.0;
    s1.train.max_steps = 1;
    s1.output.dir = root.join("stage1").display().to_string();
    trainer::stage1::train(&s1, &RunOptions::quiet_cpu()).expect("stage 1");
    // The latent cache, built once, outside the measurements.
    let mut warm = config(root, "warm", 1);
    warm.train.max_steps = 1;
    let warm = trainer::stage2::train(&warm, &RunOptions::quiet_cpu()).expect("the cache");
    assert!(warm.samples[0] >= 8, "{} training chunks: fewer than a batch", warm.samples[0]);

    let exe = std::env::current_exe().expect("this binary");
    let median = |out: &str| -> f64 {
        let text = std::fs::read_to_string(root.join(out).join("train.jsonl")).expect("train.jsonl");
        let mut sps: Vec<f64> = text
            .lines()
            .skip(5)
            .map(|l| {
                serde_json::from_str::<serde_json::Value>(l).expect("a json row")["samples_per_s"]
                    .as_f64()
                    .expect("samples_per_s")
            })
            .collect();
        sps.sort_by(f64::total_cmp);
        sps[sps.len() / 2]
    };
    println!("| job | run 1 samples/s | run 2 samples/s |");
    println!("|---|---|---|");
    for (label, ranks) in
        [("1 rank, 1 thread", Some(1)), ("2 ranks, 1 thread each", Some(2)), ("1 process, 2 workers x 1 thread", None)]
    {
        let mut cells = Vec::new();
        for run in 0..2 {
            let out = format!("{}-{run}", label.replace([' ', ',', 'x'], "_"));
            match ranks {
                Some(np) => {
                    let status = Command::new("mpirun")
                        .args(["--allow-run-as-root", "--oversubscribe", "--bind-to", "none", "-np", &np.to_string()])
                        .args(["-x", ROOT, "-x", OUT, "-x", "RAYON_NUM_THREADS"])
                        .env(ROOT, root)
                        .env(OUT, &out)
                        .env("RAYON_NUM_THREADS", "1")
                        .arg(&exe)
                        .status()
                        .expect("mpirun (Debian's openmpi-bin)");
                    assert!(status.success(), "{label}: mpirun failed");
                }
                None => {
                    trainer::stage2::train(&config(root, &out, 2), &RunOptions::quiet_cpu()).expect("one process");
                }
            }
            cells.push(format!("{:.1}", median(&out)));
        }
        println!("| {label} | {} | {} |", cells[0], cells[1]);
    }
}
