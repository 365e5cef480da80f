//! `mpirun -np 2 xtask train` (`--features mpi`): the main command across two ranks on this
//! machine. Rank 0 records the missing demonstrations, both ranks train both stages, rank 0
//! writes the run folders and prints. Built without the feature, the binary refuses to be
//! launched by MPI rather than train N copies side by side.

use std::process::Command;

#[cfg(not(feature = "mpi"))]
#[test]
fn without_the_feature_an_mpi_launch_is_refused_before_anything_is_written() {
    let tmp = tempfile::tempdir().unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_xtask"))
        .args(["train", "--preset", "smoke"])
        .env("OMPI_COMM_WORLD_SIZE", "2")
        .current_dir(tmp.path())
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("built without the `mpi` feature"), "{err}");
    assert!(!tmp.path().join("runs").exists(), "nothing was written");
}

#[cfg(feature = "mpi")]
#[test]
fn two_ranks_run_the_smoke_pipeline_and_rank_0_alone_reports() {
    let tmp = tempfile::tempdir().unwrap();
    let out = Command::new("mpirun")
        .args(["--allow-run-as-root", "--oversubscribe", "--timeout", "900", "-np", "2"])
        .arg(env!("CARGO_BIN_EXE_xtask"))
        .args(["train", "--preset", "smoke", "--dagger-rounds", "0", "stage1.train.threads=1", "train.threads=1"])
        .current_dir(tmp.path())
        .output()
        .expect("mpirun (Debian's openmpi-bin) is installed");
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "{text}");
    for run in ["runs/stage1", "runs/stage2/tacwam"] {
        let ck = checkpoint::resolve(&tmp.path().join(run)).unwrap().unwrap_or_else(|| panic!("{run}: {text}"));
        checkpoint::Checkpoint::open(&ck).unwrap();
    }
    assert!(tmp.path().join("runs/demos").read_dir().unwrap().count() > 0, "rank 0 recorded the demos");
    // Rank 0 alone prints the summaries.
    let count = |needle: &str| String::from_utf8_lossy(&out.stdout).matches(needle).count();
    assert_eq!(count("stage 1: 4 steps"), 1, "{text}");
    assert_eq!(count("stage 2 (tacwam): 4 steps"), 1, "{text}");
}
