//! `cargo xtask train`: training runs. Stage 1 (SAF) is built; Stage 2 comes with the
//! mot-generator. The logic lives in the `trainer` crate.

use std::path::{Path, PathBuf};

use anyhow::Context;
use backend::DeviceChoice;
use trainer::stage1::{RunOptions, Stage1Config};

#[derive(clap::Args)]
pub(crate) struct Args {
    /// Which stage: 1 (SAF encoder/decoder), 2 (generator; not built yet) or all.
    #[arg(long, default_value = "all")]
    stage: String,
    /// Named preset the config starts from (stage 1: paper, cpu, smoke).
    #[arg(long, default_value = "cpu")]
    preset: String,
    /// TOML file merged over the preset.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Continue the run in the output folder from its latest checkpoint.
    #[arg(long, conflicts_with = "fresh")]
    resume: bool,
    /// Delete an earlier run in the output folder first.
    #[arg(long)]
    fresh: bool,
    /// Compute device: cpu, wgpu (`--features gpu`), cuda (`--features cuda`).
    #[arg(long, default_value = "cpu")]
    device: DeviceChoice,
    /// Print the resolved config and exit.
    #[arg(long)]
    print_config: bool,
    /// `key=value` overrides, e.g. `optim.lr=3e-4 data.dir=runs/demos train.epochs=2`.
    overrides: Vec<String>,
}

pub(crate) fn run(args: &Args) -> anyhow::Result<()> {
    match args.stage.as_str() {
        "1" | "all" => {}
        "2" => {
            anyhow::bail!("--stage 2: the Stage 2 trainer is not built yet (it needs the mot-generator); use --stage 1")
        }
        other => anyhow::bail!("--stage `{other}`: expected 1, 2 or all"),
    }
    let preset = Stage1Config::preset(&args.preset)
        .with_context(|| format!("--preset `{}`: expected one of {}", args.preset, Stage1Config::PRESETS.join(", ")))?;
    // A resumed run starts from its own saved config; overrides still apply on top.
    let saved = Path::new(&preset.output.dir).join("config.toml");
    let base = if args.resume && args.config.is_none() && saved.exists() {
        toml::from_str(&std::fs::read_to_string(&saved)?).with_context(|| format!("{}", saved.display()))?
    } else {
        preset
    };
    let cfg = trainer::config::resolve(&base, args.config.as_deref(), &args.overrides)?;
    if args.print_config {
        print!("{}", trainer::config::to_toml(&cfg)?);
        return Ok(());
    }
    ensure_demos(Path::new(&cfg.data.dir))?;
    let opts = RunOptions {
        device: args.device.device()?,
        resume: args.resume,
        fresh: args.fresh,
        progress: true,
        stop_after: None,
    };
    println!(
        "stage 1: preset {}, data {}, batch {}, epochs {}, lr {:e}, device {}",
        cfg.preset, cfg.data.dir, cfg.train.batch_size, cfg.train.epochs, cfg.optim.lr, args.device
    );
    let r = trainer::stage1::train(&cfg, &opts)?;
    println!(
        "stage 1: {} steps on {} frames ({} held out) in {:.1} s, {:.1} frames/s",
        r.steps, r.frames[0], r.frames[1], r.wall_s, r.samples_per_s
    );
    println!(
        "{} loss {:.4} -> {:.4} ({:.1}x lower); force {:.4} -> {:.4}, wrench {:.4} -> {:.4}, flow {:.4} -> {:.4}",
        r.evaluated_on,
        r.initial.total,
        r.last.total,
        r.initial.total / r.last.total,
        r.initial.force,
        r.last.force,
        r.initial.wrench,
        r.last.wrench,
        r.initial.flow,
        r.last.flow
    );
    println!("checkpoint {}", r.checkpoint.display());
    println!("curves     {}", r.run_dir.join("loss.png").display());
    if args.stage == "all" {
        println!("stage 2: not built yet (needs the mot-generator); stopping after stage 1");
    }
    Ok(())
}

/// Generates the default simulator demos when the default data folder is empty.
fn ensure_demos(dir: &Path) -> anyhow::Result<()> {
    let has_episodes = std::fs::read_dir(dir)
        .map(|d| d.flatten().any(|e| e.path().extension().is_some_and(|x| x == "mcap")))
        .unwrap_or(false);
    if has_episodes {
        return Ok(());
    }
    if dir != Path::new("runs/demos") {
        anyhow::bail!(
            "{}: no *.mcap episodes (record some with `cargo xtask gen-demos --out {}`)",
            dir.display(),
            dir.display()
        );
    }
    println!("no demos in {}: generating them with the simulator experts", dir.display());
    crate::gen_demos::run(&crate::gen_demos::Args {
        task: "all".into(),
        episodes: 4,
        out: dir.to_path_buf(),
        seed: 0,
        preset: "tiny".into(),
    })
}
