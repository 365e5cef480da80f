//! `cargo xtask sim-check`: runs a scripted controller on seeded trials and prints one JSON line
//! per task (`task`, `trials`, `successes`, `success_rate`, `failures`).

use anyhow::Context;
use sim::env::EnvConfig;
use sim::expert::Policy;
use sim::tasks::TaskKind;
use sim::trial::{Tally, run_trial_headless};

#[derive(clap::Args)]
pub(crate) struct Args {
    /// Task name, or `all`.
    #[arg(long, default_value = "all")]
    task: String,
    /// Trials per task.
    #[arg(long, default_value_t = 20)]
    trials: u32,
    /// Controller: expert, observable (the expert switching only on what the sensors show) or open-loop.
    #[arg(long, default_value = "expert")]
    policy: Policy,
    /// Seed of the first trial (trial i uses seed + i).
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

/// The simulator's sensors: the preset `name` (given as `flag`), with the camera size
/// overridden by `camera_px` (a positive multiple of 16, the appearance encoder's factor) and
/// the overhead camera's placement by `framing`.
pub(crate) fn env_config(
    flag: &str,
    name: &str,
    camera_px: Option<u32>,
    framing: Option<sim::rig::Framing>,
) -> anyhow::Result<EnvConfig> {
    let mut c = EnvConfig::preset(name)
        .with_context(|| format!("{flag} `{name}`: expected one of {}", EnvConfig::PRESETS.join(", ")))?;
    if let Some(f) = framing {
        c.framing = f;
    }
    if let Some(px) = camera_px {
        c.camera_px = checked_camera_px(px)?;
    }
    Ok(c)
}

/// The appearance encoder's factor: camera sizes must be a multiple of it.
pub(crate) const CAMERA_FACTOR: u32 = 16;

/// `px` when it is a camera size the appearance encoder can compress (a positive multiple of
/// [`CAMERA_FACTOR`]), else an error naming `--camera-px`.
pub(crate) fn checked_camera_px(px: u32) -> anyhow::Result<u32> {
    anyhow::ensure!(
        px > 0 && px.is_multiple_of(CAMERA_FACTOR),
        "--camera-px {px}: expected a positive multiple of {CAMERA_FACTOR} (the appearance encoder's factor)"
    );
    Ok(px)
}

/// Parses `all` or one task name.
pub(crate) fn tasks(arg: &str) -> anyhow::Result<Vec<TaskKind>> {
    if arg == "all" {
        return Ok(TaskKind::ALL.to_vec());
    }
    Ok(vec![arg.parse::<TaskKind>()?])
}

pub(crate) fn run(args: &Args) -> anyhow::Result<()> {
    for task in tasks(&args.task)? {
        let mut tally = Tally::default();
        for i in 0..args.trials {
            let r = run_trial_headless(task, args.policy, args.seed + u64::from(i), EnvConfig::tiny())?;
            tally.add(&r);
        }
        let line = serde_json::json!({
            "task": task.name(),
            "trials": tally.trials,
            "successes": tally.successes,
            "success_rate": tally.rate(),
            "failures": tally.failures,
        });
        println!("{line}");
    }
    Ok(())
}
