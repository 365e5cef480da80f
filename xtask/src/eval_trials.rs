//! `cargo xtask eval-trials`: closed-loop trials of trained policies on the simulator's four
//! tasks, with the paper's tables and force-rollout figures. With no arguments it evaluates
//! every Stage 2 run under `runs/stage2/` (what `cargo xtask train` produced) and the scripted
//! references, 20 trials per task. The logic lives in the `eval` and `deploy` crates.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use backend::DeviceChoice;
use deploy::{LoopConfig, Pacing};
use eval::run::{EvalConfig, Method, MethodSource, RecordMode};
use sim::env::EnvConfig;
use sim::tasks::TaskKind;

#[derive(clap::Args)]
pub(crate) struct Args {
    /// Stage 2 checkpoints or run folders, comma-separated; default: every run under runs/stage2.
    #[arg(long, value_delimiter = ',')]
    checkpoints: Vec<PathBuf>,
    /// Tasks, comma-separated (chip, cherry, wiping, twirling) or `all`.
    #[arg(long, default_value = "all")]
    tasks: String,
    /// Trials per task and method.
    #[arg(long, default_value_t = 20)]
    trials: u32,
    /// Seed of the condition sequence (identical for every method).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Scripted reference controllers run on the same conditions (expert, open-loop; `none`).
    #[arg(long, default_value = "expert,open-loop")]
    references: String,
    /// Output folder.
    #[arg(long, default_value = "runs/eval")]
    out: PathBuf,
    /// Replace an earlier evaluation in the output folder.
    #[arg(long)]
    fresh: bool,
    /// Which trials get an MCAP record: all, failures, none.
    #[arg(long, default_value = "all")]
    record: String,
    /// Actions executed per chunk before the next inference.
    #[arg(long, default_value_t = 32)]
    n_action_steps: usize,
    /// Charge inference slower than this many ms to the simulated world (held ticks); default:
    /// the world waits for the policy.
    #[arg(long)]
    deadline_ms: Option<f64>,
    /// Worker threads (0 = all cores).
    #[arg(long, default_value_t = 0)]
    threads: usize,
    /// Skip the force-rollout figures.
    #[arg(long)]
    no_rollouts: bool,
    /// Compute device: cpu, wgpu (`--features gpu`), cuda (`--features cuda`).
    #[arg(long, default_value = "cpu")]
    device: DeviceChoice,
}

fn parse_tasks(s: &str) -> anyhow::Result<Vec<TaskKind>> {
    if s == "all" {
        return Ok(TaskKind::ALL.to_vec());
    }
    s.split(',').map(|t| t.trim().parse::<TaskKind>().map_err(|e| anyhow::anyhow!("--tasks: {e}"))).collect()
}

/// Every run folder under `root` with a checkpoint, sorted.
fn default_checkpoints(root: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    let entries = std::fs::read_dir(root).with_context(|| {
        format!("{}: no Stage 2 runs (run `cargo xtask train` first, or pass --checkpoints)", root.display())
    })?;
    for e in entries {
        let p = e?.path();
        if p.is_dir() && checkpoint::resolve(&p).ok().flatten().is_some() {
            out.push(p);
        }
    }
    out.sort();
    anyhow::ensure!(!out.is_empty(), "{}: no Stage 2 run has a checkpoint yet", root.display());
    Ok(out)
}

fn method_name(path: &Path) -> anyhow::Result<String> {
    let dir =
        checkpoint::resolve(path)?.with_context(|| format!("{}: not a checkpoint or run folder", path.display()))?;
    let ck = checkpoint::Checkpoint::open(&dir)?;
    let spec = policy::PolicySpec::from_extra(&ck.info.extra).map_err(|e| anyhow::anyhow!("{}: {e}", dir.display()))?;
    Ok(spec.variant)
}

pub(crate) fn run(args: &Args) -> anyhow::Result<()> {
    let started = Instant::now();
    let tasks = parse_tasks(&args.tasks)?;
    let record = match args.record.as_str() {
        "all" => RecordMode::All,
        "failures" => RecordMode::Failures,
        "none" => RecordMode::None,
        other => anyhow::bail!("--record `{other}`: expected all, failures or none"),
    };
    let paths = if args.checkpoints.is_empty() {
        default_checkpoints(Path::new("runs/stage2"))?
    } else {
        args.checkpoints.clone()
    };
    let mut methods = Vec::new();
    for p in &paths {
        let mut name = method_name(p)?;
        if methods.iter().any(|m: &Method| m.name == name) {
            name = format!("{name}@{}", p.display());
        }
        methods.push(Method { name, source: MethodSource::Checkpoint(p.clone()) });
    }
    for r in args.references.split(',').map(str::trim).filter(|r| !r.is_empty() && *r != "none") {
        let policy: sim::expert::Policy = r.parse().map_err(|e| anyhow::anyhow!("--references: {e}"))?;
        methods.push(Method { name: r.to_string(), source: MethodSource::Scripted(policy) });
    }
    if args.out.join("results.json").exists() {
        anyhow::ensure!(
            args.fresh,
            "{} already holds an evaluation: pass --fresh to replace it, or choose another --out",
            args.out.display()
        );
        std::fs::remove_dir_all(&args.out).with_context(|| format!("removing {}", args.out.display()))?;
    }
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let device = args.device.device()?;
    let cfg = EvalConfig {
        methods: methods.clone(),
        tasks: tasks.clone(),
        trials: args.trials,
        seed: args.seed,
        out_dir: args.out.clone(),
        record,
        threads: args.threads,
        loop_config: LoopConfig {
            n_action_steps: args.n_action_steps,
            pacing: Pacing::Virtual,
            deadline_s: args.deadline_ms.map(|ms| ms / 1e3),
            ..LoopConfig::default()
        },
        env: EnvConfig::tiny(),
    };
    let names: Vec<&str> = methods.iter().map(|m| m.name.as_str()).collect();
    println!(
        "eval-trials: {} x {} tasks x {} trials, seed {}, into {}",
        names.join(", "),
        tasks.len(),
        args.trials,
        args.seed,
        args.out.display()
    );
    let total = (methods.len() * tasks.len()) as u64 * u64::from(args.trials);
    let bar = indicatif::ProgressBar::new(total);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{prefix:>12} [{bar:30}] {pos}/{len} {elapsed_precise} (eta {eta}) {msg}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    bar.set_prefix("trials");
    let rows = eval::run::run_trials(&cfg, &device, &|done, _, row| {
        bar.set_position(done as u64);
        bar.set_message(format!(
            "{} {} #{}: {}",
            row.method,
            row.task,
            row.trial,
            if row.success { "success".to_string() } else { row.failure_reason.clone().unwrap_or_default() }
        ));
    })?;
    bar.finish_and_clear();
    let trials_s = started.elapsed().as_secs_f64();

    let mut rollout_note = String::new();
    if !args.no_rollouts {
        let learned: Vec<(String, PathBuf)> = methods
            .iter()
            .filter_map(|m| match &m.source {
                MethodSource::Checkpoint(p) => Some((m.name.clone(), p.clone())),
                MethodSource::Scripted(_) => None,
            })
            .collect();
        let mut summary = Vec::new();
        for task in [TaskKind::Wiping, TaskKind::Twirling].into_iter().filter(|t| tasks.contains(t)) {
            let seed = eval::conditions::trial_seed(args.seed, task, 0);
            let r = eval::rollout::force_rollout(task, seed, cfg.env, &learned, args.n_action_steps, &device)?;
            r.save_figure(&args.out)?;
            for c in &r.curves {
                rollout_note.push_str(&format!("- {} on {}: MAE {:.3} N\n", c.method, task.name(), c.mae_n));
            }
            summary.push(r);
        }
        let json = serde_json::to_string_pretty(&summary)?;
        std::fs::write(args.out.join("force_rollouts.json"), json)?;
    }
    let wall = started.elapsed().as_secs_f64();
    let header = format!(
        "Simulator, {} trials per task and method, condition seed {}, `n_action_steps` {}, virtual pacing{}. Wall time {:.0} s ({:.0} s of trials) on this machine.{}",
        args.trials,
        args.seed,
        args.n_action_steps,
        args.deadline_ms.map(|d| format!(" with a {d} ms deadline")).unwrap_or_default(),
        wall,
        trials_s,
        if rollout_note.is_empty() {
            String::new()
        } else {
            format!("\n\nForce-rollout MAE (decoded prediction vs measured grip force):\n{rollout_note}")
        }
    );
    eval::report::write_results(&args.out, &rows, &tasks, &header)?;
    print!("{}", std::fs::read_to_string(args.out.join("tables.md"))?);
    let lat: Vec<f64> = rows.iter().filter(|r| r.latency.calls > 0).map(|r| r.latency.p99_ms).collect();
    if !lat.is_empty() {
        println!("inference p99 per trial: up to {:.1} ms", lat.iter().copied().fold(0.0, f64::max));
    }
    println!("results in {} ({:.0} s)", args.out.display(), wall);
    Ok(())
}
