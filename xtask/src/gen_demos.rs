//! `cargo xtask gen-demos`: expert demonstrations from the simulator, one MCAP episode each,
//! plus the dataset statistics file. Same seed, same files.

use std::path::PathBuf;

use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};
use sim::expert::Policy;
use sim::trial::Tally;
use tactile_io::episode::SyncConfig;
use tactile_io::stats::DatasetStats;

#[derive(clap::Args)]
pub(crate) struct Args {
    /// Task name, or `all`.
    #[arg(long, default_value = "all")]
    pub(crate) task: String,
    /// Episodes per task.
    #[arg(long, default_value_t = 4)]
    pub(crate) episodes: u32,
    /// Output folder (episodes and stats.json).
    #[arg(long, default_value = "runs/demos")]
    pub(crate) out: PathBuf,
    /// Seed of the first episode of each task (episode i uses seed + i).
    #[arg(long, default_value_t = 0)]
    pub(crate) seed: u64,
    /// Sensor geometry: tiny (64 px cameras, 112 x 64 tactile) or paper (224 px, 224 x 128).
    #[arg(long, default_value = "tiny")]
    pub(crate) preset: String,
    /// Camera size in pixels, overriding the preset's (a multiple of 16, the appearance
    /// encoder's factor).
    #[arg(long)]
    pub(crate) camera_px: Option<u32>,
    /// Overhead camera placement: wide (the whole scene) or workspace (the objects' region);
    /// default: the sensor preset's.
    #[arg(long)]
    pub(crate) framing: Option<sim::rig::Framing>,
    /// DART-style perturbation of the executed actions (the recorded actions are the
    /// expert's): 0 = none, 1 = 0.01 rad on J1..J6 and 0.1 mm on the gripper (per-task share),
    /// correlated over 20 frames; see `sim::trial::ActionNoise`.
    #[arg(long, default_value_t = 0.0)]
    pub(crate) noise: f64,
}

pub(crate) fn run(args: &Args) -> anyhow::Result<()> {
    let config = crate::sim_check::env_config("--preset", &args.preset, args.camera_px, args.framing)?;
    anyhow::ensure!(
        args.noise.is_finite() && args.noise >= 0.0,
        "--noise {}: expected a non-negative scale (0 = none, 1 = the reference perturbation)",
        args.noise
    );
    let tasks = crate::sim_check::tasks(&args.task)?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let total = tasks.len() as u64 * u64::from(args.episodes);
    let bar = ProgressBar::new(total);
    bar.set_style(ProgressStyle::with_template("{bar:40} {pos}/{len} episodes  {elapsed_precise} (eta {eta})  {msg}")?);
    let started = std::time::Instant::now();
    let mut paths = Vec::new();
    for task in &tasks {
        let mut tally = Tally::default();
        for i in 0..args.episodes {
            let seed = args.seed + u64::from(i);
            let path = args.out.join(format!("{}_{seed:05}.mcap", task.name()));
            bar.set_message(format!("{} seed {seed}", task.name()));
            let noise = sim::trial::ActionNoise::scaled(args.noise);
            let r = sim::demos::record_demo_perturbed(*task, Policy::Expert, seed, config, noise, &path)?;
            tally.add(&r);
            if r.outcome.is_ok() {
                paths.push(path);
            } else {
                // A failed trial is not a demonstration: keep it aside, out of training's *.mcap.
                let aside = path.with_extension("mcap.failed");
                std::fs::rename(&path, &aside).with_context(|| format!("moving {} aside", path.display()))?;
            }
            bar.inc(1);
        }
        let failed = tally.trials - tally.successes;
        bar.suspend(|| {
            println!(
                "{:9} {}/{} expert successes{}",
                task.name(),
                tally.successes,
                tally.trials,
                if failed > 0 {
                    format!(" ({failed} failed trials kept aside as *.mcap.failed)")
                } else {
                    String::new()
                }
            )
        });
    }
    bar.finish_and_clear();
    let stats = DatasetStats::compute(&paths, SyncConfig::default(), DatasetStats::DEFAULT_CLIP_SIGMA)?;
    let stats_path = DatasetStats::path_for(&args.out);
    stats.save(&stats_path)?;
    println!(
        "wrote {} episodes ({} frames) and {} in {:.1?}",
        paths.len(),
        stats.n_frames,
        stats_path.display(),
        started.elapsed()
    );
    Ok(())
}
