//! `cargo xtask ci`: the checks CI runs, in the order that fails fastest.

use std::process::Command;

use anyhow::{Context, bail};

#[derive(clap::Args)]
pub(crate) struct Args {
    /// Skip `cargo fmt --check`, clippy, the doc build and the fuzz smoke (run the tests only).
    #[arg(long)]
    tests_only: bool,
}

fn cargo(args: &[&str]) -> anyhow::Result<()> {
    cargo_with(args, &[])
}

/// `cargo args` with the environment variables `envs` set.
fn cargo_with(args: &[&str], envs: &[(&str, &str)]) -> anyhow::Result<()> {
    let shown: Vec<String> = envs.iter().map(|(k, v)| format!("{k}={v} ")).collect();
    eprintln!("==> {}cargo {}", shown.concat(), args.join(" "));
    let status = Command::new(env!("CARGO"))
        .args(args)
        .envs(envs.iter().copied())
        .current_dir(crate::workspace_root())
        .status()
        .with_context(|| format!("starting cargo {}", args.join(" ")))?;
    if !status.success() {
        bail!("cargo {} failed ({status})", args.join(" "));
    }
    Ok(())
}

pub(crate) fn run(args: &Args) -> anyhow::Result<()> {
    if !args.tests_only {
        cargo(&["fmt", "--all", "--", "--check"])?;
        cargo(&["clippy", "--workspace", "--all-targets", "--release", "--", "-D", "warnings"])?;
        // The GPU backends compile (they cannot run here): wgpu and CUDA. `DOCS_RS` is the switch
        // by which cubecl-cuda's LLVM bundler skips downloading LLVM, which a check never links.
        cargo_with(&["check", "-p", "xtask", "--features", "gpu,cuda", "--release"], &[("DOCS_RS", "1")])?;
    }
    // Release profile: the tests share their build with `cargo xtask` itself (one burn build).
    cargo(&["test", "--workspace", "--release"])?;
    // Multi-process training (feature `mpi`): two ranks under `mpirun` on this machine.
    if mpi_available() {
        if !args.tests_only {
            cargo(&[
                "clippy",
                "-p",
                "trainer",
                "-p",
                "xtask",
                "--features",
                "trainer/mpi,xtask/mpi",
                "--all-targets",
                "--release",
                "--",
                "-D",
                "warnings",
            ])?;
        }
        cargo(&["test", "-p", "trainer", "--features", "mpi", "--release", "--test", "distributed"])?;
        cargo(&["test", "-p", "xtask", "--features", "mpi", "--release", "--test", "mpi_train"])?;
    } else if std::env::var_os("TACWAM_REQUIRE_MPI").is_some() {
        bail!(
            "TACWAM_REQUIRE_MPI is set but mpirun / mpicc are missing: install openmpi-bin libopenmpi-dev libclang-dev"
        );
    } else {
        eprintln!(
            "==> ci: SKIPPED the multi-process tests (feature `mpi`): no mpirun / mpicc here; \
             install Debian's openmpi-bin libopenmpi-dev libclang-dev to run them"
        );
    }
    if !args.tests_only {
        // The API docs build without warnings (broken links, malformed doc comments).
        cargo_with(&["doc", "--workspace", "--no-deps", "--release"], &[("RUSTDOCFLAGS", "-D warnings")])?;
        // Fuzz smoke: no nightly here for `cargo fuzz`, so the property tests that feed the
        // parsers arbitrary bytes (Xense frames, CAN frames) run at 100 times their cases.
        cargo_with(
            &[
                "test",
                "--release",
                "-p",
                "tactile-io",
                "--test",
                "xense_bridge",
                "--test",
                "piper",
                "--",
                "arbitrary",
                "frames_past",
            ],
            &[("TACWAM_FUZZ_CASES", "25600")],
        )?;
    }
    eprintln!("==> ci: all checks passed");
    Ok(())
}

/// True when Open MPI's launcher and compiler wrapper are on the `PATH` (what the `mpi`
/// feature's build and its tests need).
fn mpi_available() -> bool {
    ["mpirun", "mpicc"]
        .iter()
        .all(|tool| Command::new(tool).arg("--version").output().map(|o| o.status.success()).unwrap_or(false))
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    /// Every text file of the repository that a build, test, script or reader uses.
    fn text_files(dir: &Path, out: &mut Vec<std::path::PathBuf>) {
        let Ok(entries) = std::fs::read_dir(dir) else { return };
        for e in entries.flatten() {
            let p = e.path();
            let name = e.file_name().to_string_lossy().into_owned();
            if p.is_dir() {
                if !matches!(name.as_str(), "target" | "runs" | ".git") {
                    text_files(&p, out);
                }
            } else if ["rs", "toml", "md", "sh", "py", "json", "yml", "yaml"]
                .iter()
                .any(|x| p.extension().is_some_and(|e| e == *x))
                || name == "run"
            {
                out.push(p);
            }
        }
    }

    /// A clone must work where no `shared` folder lies beside it: nothing may point there.
    #[test]
    fn nothing_in_the_repository_refers_to_a_folder_beside_the_clone() {
        let needle = concat!("..", "/shared");
        let mut files = Vec::new();
        text_files(&crate::workspace_root(), &mut files);
        assert!(files.len() > 50, "walked the repository ({} files)", files.len());
        let offenders: Vec<String> = files
            .iter()
            .filter(|p| std::fs::read_to_string(p).is_ok_and(|s| s.contains(needle)))
            .map(|p| p.display().to_string())
            .collect();
        assert!(offenders.is_empty(), "files referring to {needle}: {offenders:?}");
    }
}
