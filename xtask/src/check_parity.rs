//! `cargo xtask check-parity`: every output of the FastWAM parity case recomputed with the
//! reference weights, with its max abs and relative difference; non-zero exit above tolerance.

use std::path::PathBuf;

use backend::DeviceChoice;

#[derive(clap::Args)]
pub(crate) struct Args {
    /// Reference-named weights (a relative path is taken from the workspace root).
    #[arg(long, default_value = "fixtures/fastwam-parity/weights.safetensors")]
    weights: PathBuf,
    /// The case (inputs and reference outputs; relative: from the workspace root).
    #[arg(long, default_value = "fixtures/fastwam-parity/case.safetensors")]
    case: PathBuf,
    /// Compute device.
    #[arg(long, default_value = "cpu")]
    device: DeviceChoice,
}

pub(crate) fn run(args: &Args) -> anyhow::Result<()> {
    let read = |p: &PathBuf| {
        let p = if p.is_relative() && !p.exists() { crate::workspace_root().join(p) } else { p.clone() };
        std::fs::read(&p).map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))
    };
    let (weights, case) = (read(&args.weights)?, read(&args.case)?);
    let started = std::time::Instant::now();
    let results = mot_generator::parity::check(&weights, &case, &args.device.device()?)?;
    println!("{:<40} {:>12} {:>12} {:>10}  result", "output", "max abs", "max rel", "tolerance");
    let mut failed = 0;
    for r in &results {
        let ok = r.passes();
        failed += usize::from(!ok);
        println!(
            "{:<40} {:>12.3e} {:>12.3e} {:>10.0e}  {}",
            r.name,
            r.max_abs,
            r.max_rel,
            r.tolerance,
            if ok { "ok" } else { "FAIL" }
        );
    }
    println!("{} outputs, {failed} above tolerance, {:.2?}", results.len(), started.elapsed());
    if failed > 0 {
        anyhow::bail!("{failed} outputs differ from the FastWAM reference beyond tolerance");
    }
    Ok(())
}
