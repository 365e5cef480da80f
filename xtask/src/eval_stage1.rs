//! `cargo xtask eval-stage1`: per-head reconstruction error in physical units and the
//! contact-separation check of `z_tac`, on a Stage 1 checkpoint's held-out episodes.

use std::path::PathBuf;

use backend::DeviceChoice;

#[derive(clap::Args)]
pub(crate) struct Args {
    /// Checkpoint folder, or a run folder (its latest checkpoint); default: the Stage 1 run the
    /// default `cargo xtask train` (the `sim` preset) writes.
    #[arg(long, default_value = "runs/sim/stage1")]
    checkpoint: PathBuf,
    /// Episode folder (default: the run's data.dir).
    #[arg(long)]
    data: Option<PathBuf>,
    /// Compute device.
    #[arg(long, default_value = "cpu")]
    device: DeviceChoice,
    /// Print the result as JSON instead of a table.
    #[arg(long)]
    json: bool,
}

pub(crate) fn run(args: &Args) -> anyhow::Result<()> {
    let dir = trainer::stage1::stage1_checkpoint(&args.checkpoint)?;
    let e = trainer::stage1::evaluate(&dir, args.data.as_deref(), &args.device.device()?)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&e)?);
        return Ok(());
    }
    println!(
        "checkpoint {} (step {}), {} held-out frames of {:?}",
        e.checkpoint.display(),
        e.step,
        e.frames,
        e.episodes
    );
    println!(
        "loss (normalized): total {:.4}  force {:.4}  wrench {:.4}  flow {:.4}",
        e.loss.total, e.loss.force, e.loss.wrench, e.loss.flow
    );
    println!("| head | unit | MAE | RMSE | MAE on contact frames | mean-predictor MAE |");
    println!("|---|---|---|---|---|---|");
    for h in &e.heads {
        println!(
            "| {} | {} | {:.4e} | {:.4e} | {:.4e} | {:.4e} |",
            h.head, h.unit, h.mae, h.rmse, h.mae_contact, h.mean_predictor_mae
        );
    }
    match &e.latent {
        Some(l) => println!(
            "z_tac contact check on {} held-out frames ({:.1}% contact, majority baseline {:.3}):\n  linear probe accuracy {:.3} (balanced {:.3}); nearest centroid {:.3} (balanced {:.3}); d' {:.2}",
            l.frames,
            100.0 * l.contact_fraction,
            l.majority_baseline,
            l.probe_accuracy,
            l.probe_balanced_accuracy,
            l.nearest_centroid_accuracy,
            l.balanced_accuracy,
            l.d_prime,
        ),
        None => println!("z_tac contact check: skipped (one class missing in the training or held-out frames)"),
    }
    Ok(())
}
