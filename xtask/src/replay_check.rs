//! `cargo xtask replay-check`: the open-loop check of a trained policy on its training and
//! held-out episodes (`eval::replay`), as a table and JSON.

use std::path::{Path, PathBuf};

use anyhow::Context;
use backend::DeviceChoice;
use deploy::{LoadedPolicy, RuntimeOptions};
use eval::replay::{EpisodeReplay, markdown, replay_episode, summarize};

#[derive(clap::Args)]
pub(crate) struct Args {
    /// Policy checkpoint, or a Stage 2 or RDP run folder (its latest checkpoint); default: the
    /// one `cargo xtask train` trains.
    #[arg(long, default_value = "runs/sim/tacwam")]
    checkpoint: PathBuf,
    /// Episode folder (default: the one the policy was trained on, from its checkpoint).
    #[arg(long)]
    data: Option<PathBuf>,
    /// Training and held-out episodes checked per task (the first ones of each split).
    #[arg(long, default_value_t = 2)]
    per_task: usize,
    /// A chunk is inferred every this many frames.
    #[arg(long, default_value_t = 32)]
    every: usize,
    /// Also write the per-episode and summary rows as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Compute device: cpu, wgpu (`--features gpu`), cuda (`--features cuda`).
    #[arg(long, default_value = "cpu")]
    device: DeviceChoice,
}

/// The training and held-out episode names of the policy at `dir`, and the folder they are in:
/// from `extra.split` where the checkpoint has it (every RDP checkpoint does), else recomputed
/// from its saved Stage 2 config the way the trainer split them.
fn split_of(dir: &Path) -> anyhow::Result<(PathBuf, Vec<String>, Vec<String>)> {
    let ck = checkpoint::Checkpoint::open(dir)?;
    let context = || format!("{}: its config.toml", dir.display());
    let table: toml::Table = toml::from_str(&ck.config_toml).with_context(context)?;
    let configured = table.get("data").and_then(|d| d.get("dir")).and_then(|v| v.as_str()).map(String::from);
    let data = ck.info.extra.get("data_dir").and_then(|v| v.as_str()).map(String::from).or(configured);
    if let Some(split) = ck.info.extra.get("split") {
        let split: trainer::stage1::Split =
            serde_json::from_value(split.clone()).with_context(|| format!("{}: extra.split", dir.display()))?;
        let data = data.with_context(|| format!("{}: no data.dir in its config.toml", dir.display()))?;
        return Ok((PathBuf::from(data), split.train, split.held_out));
    }
    let cfg: trainer::stage2::Stage2Config = toml::from_str(&ck.config_toml).with_context(context)?;
    let data = data.unwrap_or_else(|| cfg.data.dir.clone());
    let episodes = trainer::stage1::data::episode_files(Path::new(&data))?;
    let tasks = trainer::stage1::data::TactileDataset::tasks_of(&episodes)?;
    let (tr, held) = trainer::stage1::data::split_by_task(&tasks, cfg.data.held_out_fraction, cfg.train.seed);
    let name = |i: &usize| episodes[*i].file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    Ok((PathBuf::from(data), tr.iter().map(name).collect(), held.iter().map(name).collect()))
}

/// The first `n` names of each task (the task is the file name's prefix before `_`).
fn first_per_task(names: &[String], n: usize) -> Vec<String> {
    let mut count: std::collections::BTreeMap<String, usize> = Default::default();
    let mut out = Vec::new();
    for name in names {
        let task = name.split('_').next().unwrap_or("").to_string();
        let c = count.entry(task).or_default();
        if *c < n {
            *c += 1;
            out.push(name.clone());
        }
    }
    out
}

pub(crate) fn run(args: &Args) -> anyhow::Result<()> {
    let device = args.device.device()?;
    let dir = checkpoint::resolve(&args.checkpoint)?
        .with_context(|| format!("--checkpoint {}: no checkpoint there", args.checkpoint.display()))?;
    let (data, train, held) = split_of(&dir)?;
    let data = args.data.clone().unwrap_or(data);
    let mut policy = LoadedPolicy::load(&dir, &device, RuntimeOptions::default())?;
    let mean = eval::replay::mean_action(policy.stats())?;
    let mut replays: Vec<EpisodeReplay> = Vec::new();
    let jobs: Vec<(String, &str)> = first_per_task(&train, args.per_task)
        .into_iter()
        .map(|n| (n, "train"))
        .chain(first_per_task(&held, args.per_task).into_iter().map(|n| (n, "held_out")))
        .collect();
    let bar = progress::bar(true, jobs.len() as u64, "replays");
    for (name, split) in &jobs {
        bar.set_message(name.clone());
        let path = data.join(name);
        replays.push(
            replay_episode(&mut policy, mean, &path, split, args.every).with_context(|| path.display().to_string())?,
        );
        bar.inc(1);
    }
    bar.finish_and_clear();
    let rows = summarize(&replays);
    println!(
        "{} ({}), a chunk every {} frames; per chunk the largest error, averaged over chunks and episodes; J1..J6 in degrees:\n",
        dir.display(),
        policy.actions().name(),
        args.every
    );
    print!("{}", markdown(&rows));
    if let Some(path) = &args.json {
        let json = serde_json::json!({ "checkpoint": dir, "every": args.every, "summary": rows, "episodes": replays });
        std::fs::write(path, serde_json::to_string_pretty(&json)?).with_context(|| path.display().to_string())?;
        println!("\nwrote {}", path.display());
    }
    Ok(())
}
