//! `cargo xtask import-lerobot` and `cargo xtask export-lerobot`: LeRobot v3.0 datasets to
//! TacWAM episodes and back (crate `lerobot`).

use std::path::PathBuf;

use anyhow::Context;

#[derive(clap::Args)]
pub(crate) struct ImportArgs {
    /// The LeRobot dataset folder (holding meta/, data/, videos/).
    #[arg(long)]
    root: PathBuf,
    /// Output folder for the MCAP episodes, stats.json and import.json (new or empty).
    #[arg(long, default_value = "runs/demos-lerobot")]
    out: PathBuf,
    /// Mapping file (TOML: which feature is which stream, units); default: the names
    /// export-lerobot writes, which fixtures/lerobot-v3 uses.
    #[arg(long)]
    map: Option<PathBuf>,
}

#[derive(clap::Args)]
pub(crate) struct ExportArgs {
    /// Folder of TacWAM episodes (*.mcap).
    #[arg(long, default_value = "runs/demos")]
    data: PathBuf,
    /// Output folder for the LeRobot dataset (must not exist).
    #[arg(long)]
    out: PathBuf,
    /// `robot_type` written into info.json.
    #[arg(long, default_value = "agilex_piper_xense")]
    robot_type: String,
    /// Also write what LeRobot must return for every frame, in the format of
    /// fixtures/lerobot-v3/check_export.py's expected.json.
    #[arg(long)]
    expected: Option<PathBuf>,
}

pub(crate) fn import(args: &ImportArgs) -> anyhow::Result<()> {
    let mapping = match &args.map {
        Some(p) => lerobot::Mapping::load(p)?,
        None => lerobot::Mapping::default(),
    };
    let started = std::time::Instant::now();
    let r = lerobot::import_dataset(&args.root, &args.out, &mapping)
        .with_context(|| format!("importing {}", args.root.display()))?;
    println!(
        "imported {} episodes, {} frames from {} into {} in {:.1} s",
        r.episodes,
        r.frames,
        args.root.display(),
        args.out.display(),
        started.elapsed().as_secs_f64()
    );
    for s in &r.synthesized {
        println!("  synthesized: {s}");
    }
    println!("  train with: cargo xtask train --data {}", args.out.display());
    Ok(())
}

pub(crate) fn export(args: &ExportArgs) -> anyhow::Result<()> {
    let files = trainer::stage1::data::episode_files(&args.data)?;
    let started = std::time::Instant::now();
    let r = lerobot::export_dataset(&files, &args.out, &args.robot_type, args.expected.as_deref())
        .with_context(|| format!("exporting {}", args.data.display()))?;
    println!(
        "exported {} episodes, {} frames ({} video) to {} in {:.1} s",
        r.episodes,
        r.frames,
        r.codec,
        args.out.display(),
        started.elapsed().as_secs_f64()
    );
    Ok(())
}
