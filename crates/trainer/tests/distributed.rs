//! Both stages across processes (`--features mpi`): two ranks launched by Open MPI's `mpirun`
//! on this machine give the weights one process gives with the same global batch; a rank that
//! dies or hangs ends the job with an error naming it, and the last checkpoint stays valid; a
//! run resumes with another number of ranks.
//!
//! The test binary launches itself under `mpirun` (`rank_child`, ignored when run directly):
//! each rank initializes MPI and runs what the parent describes in the environment.
#![cfg(feature = "mpi")]

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use common::{episodes, stage2_on};
use trainer::stage1::{RunOptions, Stage1Config};
use trainer::stage2::{Stage2Config, train};

const CHILD: &str = "TACWAM_MPI_TEST_ROOT";
/// What the ranks do: `stage1`, `stage2`, `kill:<rank>`, `hang:<rank>`, or `resume:<steps>`.
const MODE: &str = "TACWAM_MPI_TEST_MODE";

/// The Stage 2 run under `root` (its data and Stage 1 written by the parent), into `out`.
fn config(root: &Path, out: &str, workers: usize) -> Stage2Config {
    let mut c = stage2_on(root, Stage2Config::smoke(), out, workers);
    c.data.held_out_fraction = 0.5;
    c.data.chunk_stride = 8;
    c.train.batch_size = 4;
    c.train.grad_accumulation = 2;
    c.train.max_steps = 3;
    c.train.epochs = 10;
    c.train.action_steps = 1;
    c
}

/// The Stage 1 run on `root`'s data into `out`: batch 4 over `workers` thread workers.
fn stage1_config(root: &Path, out: &str, workers: usize) -> Stage1Config {
    let mut s1 = Stage1Config::smoke();
    s1.data.dir = root.join("data").display().to_string();
    s1.data.held_out_fraction = 0.5;
    s1.train.max_steps = 2;
    s1.train.batch_size = 4;
    s1.train.workers = workers;
    s1.train.threads = 1;
    s1.output.dir = root.join(out).display().to_string();
    s1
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

/// The largest difference between two runs' weights, relative to each tensor's largest value.
fn relative_difference(a: &Path, b: &Path) -> f32 {
    let (one, two) = (weights(a), weights(b));
    assert_eq!(one.len(), two.len());
    let mut worst = 0f32;
    for ((k, a), (k2, b)) in one.iter().zip(&two) {
        assert_eq!(k, k2);
        let scale = a.iter().map(|v| v.abs()).fold(0f32, f32::max).max(1e-3);
        let diff = a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0f32, f32::max);
        worst = worst.max(diff / scale);
    }
    worst
}

/// A run's logged values of `column`, in order.
fn logged(run: &Path, column: &str) -> Vec<f64> {
    let text = std::fs::read_to_string(run.join("train.jsonl")).unwrap();
    text.lines().map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap()[column].as_f64().unwrap()).collect()
}

/// Asserts that run `b` ended where run `a` did (weights within 1e-6 relative) after `steps`
/// logged steps of the same `column` values.
fn assert_same_run(a: &Path, b: &Path, column: &str, steps: usize) {
    let worst = relative_difference(a, b);
    assert!(worst <= 1e-6, "{} vs {}: relative weight difference {worst}", a.display(), b.display());
    let (one, two) = (logged(a, column), logged(b, column));
    assert_eq!((one.len(), two.len()), (steps, steps));
    for (x, y) in one.iter().zip(&two) {
        assert!((x - y).abs() <= 1e-6 * x.abs().max(1.0), "{column}: {x} vs {y}");
    }
}

/// `np` ranks of this binary's `rank_child` on `root` doing `mode`; their output, stdout then
/// stderr. Open MPI's own limit (`--timeout`) ends a job that would hang the test.
fn mpirun(root: &Path, np: usize, mode: &str, extra_env: &[(&str, &str)]) -> (bool, String) {
    let exe = std::env::current_exe().unwrap();
    let mut cmd = Command::new("mpirun");
    // Root in containers; more ranks than cores is fine for a test.
    cmd.args(["--allow-run-as-root", "--oversubscribe", "--timeout", "600", "-np", &np.to_string()]);
    cmd.args(["-x", CHILD, "-x", MODE]).env(CHILD, root).env(MODE, mode);
    for (k, v) in extra_env {
        cmd.args(["-x", k]).env(k, v);
    }
    cmd.arg(exe).args(["--ignored", "--exact", "rank_child", "--test-threads=1", "--nocapture"]);
    let out = cmd.output().expect("mpirun (Debian's openmpi-bin) is installed");
    (out.status.success(), format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr)))
}

#[test]
#[ignore = "a rank of the jobs the other tests launch"]
fn rank_child() {
    let Some(root) = std::env::var_os(CHILD).map(PathBuf::from) else { return };
    let mode = std::env::var(MODE).unwrap_or_default();
    let job = trainer::distributed::mpi::init().expect("MPI");
    let (rank, size) = (job.rank, job.size);
    let mut opts = RunOptions::quiet_cpu();
    match mode.split_once(':').unwrap_or((mode.as_str(), "")) {
        ("stage1", _) => {
            trainer::stage1::train(&stage1_config(&root, "stage1-ranks", 1), &opts).unwrap_or_else(|e| job.abort(&e));
        }
        ("stage2", _) => {
            train(&config(&root, "ranks", 1), &opts).unwrap_or_else(|e| job.abort(&e));
        }
        (fault @ ("kill" | "hang"), at) => {
            // Train to the first checkpoint, then the named rank dies or stops answering while
            // the others go on.
            let mut c = config(&root, fault, 1);
            c.train.checkpoint_every = 1;
            opts.stop_after = Some(1);
            train(&c, &opts).unwrap_or_else(|e| job.abort(&e));
            assert_eq!(size, 2);
            if rank.to_string() == at {
                match fault {
                    "kill" => std::process::abort(),
                    _ => std::thread::sleep(std::time::Duration::from_secs(3600)),
                }
            }
            opts.resume = true;
            opts.stop_after = None;
            train(&c, &opts).unwrap_or_else(|e| job.abort(&e));
        }
        ("resume", steps) => {
            opts.resume = true;
            opts.stop_after = Some(steps.parse().unwrap());
            train(&config(&root, "resumed", 1), &opts).unwrap_or_else(|e| job.abort(&e));
        }
        other => panic!("unknown mode {other:?}"),
    }
}

#[test]
fn stage1_on_two_ranks_makes_the_one_process_update() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path();
    episodes(root);
    trainer::stage1::train(&stage1_config(root, "stage1-single", 2), &RunOptions::quiet_cpu()).unwrap();
    let (ok, text) = mpirun(root, 2, "stage1", &[]);
    assert!(ok, "mpirun: {text}");
    assert_same_run(&root.join("stage1-single"), &root.join("stage1-ranks"), "loss", 2);
}

#[test]
fn stage2_on_two_ranks_makes_the_one_process_update_resumes_on_another_count_and_names_a_lost_rank() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path();
    episodes(root);
    let mut s1 = stage1_config(root, "stage1", 1);
    s1.train.max_steps = 2;
    trainer::stage1::train(&s1, &RunOptions::quiet_cpu()).unwrap();
    // One process with the same global batch, split between two thread workers as the two
    // ranks split it.
    train(&config(root, "single", 2), &RunOptions::quiet_cpu()).unwrap();

    let (ok, text) = mpirun(root, 2, "stage2", &[]);
    assert!(ok, "mpirun: {text}");
    // The training log is rank 0's and has the same losses.
    assert_same_run(&root.join("single"), &root.join("ranks"), "total", 3);

    // Resume across counts: step 1 on one process, step 2 on two ranks, step 3 on one process
    // again, ends where the uninterrupted run ends.
    let resumed = config(root, "resumed", 2);
    train(&resumed, &RunOptions { stop_after: Some(1), ..RunOptions::quiet_cpu() }).unwrap();
    let (ok, text) = mpirun(root, 2, "resume:2", &[]);
    assert!(ok, "mpirun: {text}");
    train(&resumed, &RunOptions { resume: true, ..RunOptions::quiet_cpu() }).unwrap();
    let worst = relative_difference(&root.join("single"), &root.join("resumed"));
    assert!(worst <= 1e-6, "resumed on 1, 2 and 1 ranks: relative weight difference {worst}");

    // Rank 1 dies after the first checkpoint: the job fails naming it, the checkpoint loads.
    let (ok, text) = mpirun(root, 2, "kill:1", &[]);
    assert!(!ok, "{text}");
    assert!(text.contains("rank 1"), "the launcher names the dead rank: {text}");
    let ck = checkpoint::resolve(&root.join("kill")).unwrap().unwrap();
    checkpoint::Checkpoint::open(&ck).unwrap();

    // Rank 1 stops answering after the first checkpoint: rank 0 names it once the wait of
    // `TACWAM_RANK_TIMEOUT_S` has passed, and ends the job.
    let (ok, text) = mpirun(root, 2, "hang:1", &[("TACWAM_RANK_TIMEOUT_S", "3")]);
    assert!(!ok, "{text}");
    assert!(
        text.contains("rank 0 of 2 stops the job: rank 1 of 2: did not reach"),
        "rank 0 names the hung rank: {text}"
    );
    assert!(!text.contains("time limit"), "the job ended before Open MPI's own limit: {text}");
    let ck = checkpoint::resolve(&root.join("hang")).unwrap().unwrap();
    checkpoint::Checkpoint::open(&ck).unwrap();
}
