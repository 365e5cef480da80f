//! `cargo xtask check-parity`: every output of the FastWAM parity case recomputed with the
//! reference weights, with its max abs and relative difference; non-zero exit above tolerance.

use std::path::PathBuf;

use backend::DeviceChoice;

#[derive(clap::Args)]
pub(crate) struct Args {
    /// Which reference: `fastwam` (the generator, `fixtures/fastwam-parity`) or `wan-vae`
    /// (the Wan2.2 VAE encoder, `fixtures/wan-vae-encoder`).
    #[arg(long, default_value = "fastwam")]
    fixture: String,
    /// Reference-named weights (default: the fixture's; a relative path is taken from the
    /// workspace root).
    #[arg(long)]
    weights: Option<PathBuf>,
    /// The case (inputs and reference outputs; default: the fixture's; relative: from the
    /// workspace root).
    #[arg(long)]
    case: Option<PathBuf>,
    /// Compute device.
    #[arg(long, default_value = "cpu")]
    device: DeviceChoice,
}

pub(crate) fn run(args: &Args) -> anyhow::Result<()> {
    let folder = match args.fixture.as_str() {
        "fastwam" => "fixtures/fastwam-parity",
        "wan-vae" => "fixtures/wan-vae-encoder",
        other => anyhow::bail!("--fixture `{other}`: expected fastwam or wan-vae"),
    };
    let read = |p: Option<&PathBuf>, file: &str| {
        let p = p.cloned().unwrap_or_else(|| PathBuf::from(folder).join(file));
        let p = if p.is_relative() && !p.exists() { crate::workspace_root().join(p) } else { p };
        std::fs::read(&p).map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))
    };
    let (weights, case) =
        (read(args.weights.as_ref(), "weights.safetensors")?, read(args.case.as_ref(), "case.safetensors")?);
    if args.fixture == "wan-vae" {
        return wan_vae(&weights, &case, args);
    }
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

/// The Wan2.2 VAE encoder's fixture: every output's max abs difference against the float64
/// reference, at the fixture's tolerance.
fn wan_vae(weights: &[u8], case: &[u8], args: &Args) -> anyhow::Result<()> {
    let started = std::time::Instant::now();
    let diffs = saf::wan_vae::compare_fixture(weights, case, &args.device.device()?)?;
    let tolerance = saf::wan_vae::FIXTURE_TOLERANCE;
    println!("{:<40} {:>12} {:>10}  result", "output", "max abs", "tolerance");
    let mut failed = 0;
    for d in &diffs {
        let ok = d.max_abs <= tolerance;
        failed += usize::from(!ok);
        println!("{:<40} {:>12.3e} {:>10.0e}  {}", d.name, d.max_abs, tolerance, if ok { "ok" } else { "FAIL" });
    }
    println!("{} outputs, {failed} above tolerance, {:.2?}", diffs.len(), started.elapsed());
    if failed > 0 {
        anyhow::bail!("{failed} outputs differ from the Wan2.2 VAE reference beyond tolerance");
    }
    Ok(())
}
