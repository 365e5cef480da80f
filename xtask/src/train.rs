//! `cargo xtask train`: the training pipeline. With no arguments, the `sim` recipe: simulator
//! demos if absent (`runs/demos-sim`), Stage 1 (reused when `runs/sim/stage1` already has a
//! checkpoint), the latent cache, and Stage 2 for `tacwam` (`runs/sim/tacwam`). The logic lives
//! in the `trainer` crate.

use std::path::Path;

use anyhow::Context;
use backend::DeviceChoice;
use trainer::distributed::Patience;
use trainer::stage1::{RunOptions, Stage1Config};
use trainer::stage2::{Stage2Config, Stage2Variant};

#[derive(clap::Args)]
pub(crate) struct Args {
    /// Which stage: 1 (SAF encoder/decoder), 2 (generator) or all.
    #[arg(long, default_value = "all")]
    stage: String,
    /// Named preset both stages start from: sim (the default: the closed-loop recipe that fits
    /// an hour on 2 cores: 100 workspace-framed, noise-perturbed demos per task with approach
    /// detours on the grasping tasks, absolute arm targets and the companded relative gripper,
    /// the action expert at 128 / 256, 8000 steps; see docs/policies.md), cpu (tiny generator
    /// on 4 demos per task: minutes, not a working policy), paper, smoke.
    #[arg(long, default_value = "sim")]
    preset: String,
    /// TOML file merged over the Stage 2 preset (over Stage 1's with `--stage 1`).
    #[arg(long)]
    config: Option<std::path::PathBuf>,
    /// Policies to train, comma-separated: Stage 2 variants (tacwam, wo_history,
    /// wo_history_attn_at, wo_history_attn_vt, fast_wam, vt_wam, vla) and the RDP baseline
    /// (`rdp`: its tokenizer, then its latent diffusion policy, into `<output>/rdp`, on the same
    /// demonstrations and latent cache; overrides prefixed `rdp.`).
    #[arg(long, default_value = "tacwam")]
    variants: String,
    /// Episode folder for both stages.
    #[arg(long)]
    data: Option<String>,
    /// Stage 2 epochs.
    #[arg(long)]
    epochs: Option<u64>,
    /// Continue runs from their latest checkpoints.
    #[arg(long, conflicts_with = "fresh")]
    resume: bool,
    /// Start the runs over (Stage 1 included with --stage all): once the inputs are read, each
    /// earlier run is moved aside to `<folder>.previous-<n>`, never deleted.
    #[arg(long)]
    fresh: bool,
    /// Compute device: cpu, wgpu (`--features gpu`), cuda (`--features cuda`).
    #[arg(long, default_value = "cpu")]
    device: DeviceChoice,
    /// Compute precision of both stages: f32, or bf16 (bf16 forward and backward, f32 master
    /// weights and checkpoints; sets `train.precision`).
    #[arg(long)]
    precision: Option<String>,
    /// Data-parallel workers of both stages (sets `train.workers`; the cpu preset uses 2).
    #[arg(long)]
    workers: Option<usize>,
    /// DAgger rounds after each Stage 2 run (docs/training.md, "Fine-tuning and DAgger"): round
    /// r runs `cargo xtask dagger` on the previous round's policy (100 take-overs per grasping
    /// task and wiping, condition base 1000 r; `--dagger-episodes`) into
    /// `<run>-dagger<r>-episodes`, beside the previous round's episodes, and fine-tunes that
    /// policy on them (`--dagger-steps` joint steps at lr 3e-4, `train.init_from`) into
    /// `<run>-dagger<r>`. A round whose policy exists is reused
    /// (`--fresh` redoes it). 0: none. Default: 2 with the `sim` preset on the simulator's own
    /// demonstrations (no `--data`; the expert that takes over is the simulator's), else 0.
    #[arg(long)]
    dagger_rounds: Option<u32>,
    /// Take-over trials per task of each DAgger round.
    #[arg(long, default_value_t = 100)]
    dagger_episodes: u32,
    /// Joint steps of each DAgger round's fine-tuning (at lr 3e-4).
    #[arg(long, default_value_t = 1500)]
    dagger_steps: u64,
    /// Print the resolved config(s) and exit.
    #[arg(long)]
    print_config: bool,
    /// `key=value` overrides of the stage being run (`--stage all`: Stage 2; prefix `stage1.` for
    /// Stage 1), e.g. `optim.lr=3e-4 train.batch_size=4 stage1.train.epochs=2`.
    overrides: Vec<String>,
}

fn split_overrides(args: &Args) -> (Vec<String>, Vec<String>) {
    let (mut s1, mut s2) = (Vec::new(), Vec::new());
    for o in &args.overrides {
        match (o.strip_prefix("stage1."), o.strip_prefix("stage2."), args.stage.as_str()) {
            (Some(rest), _, _) => s1.push(rest.to_string()),
            (_, Some(rest), _) => s2.push(rest.to_string()),
            (_, _, "1") => s1.push(o.clone()),
            _ => s2.push(o.clone()),
        }
    }
    (s1, s2)
}

fn stage1_config(args: &Args, overrides: &[String]) -> anyhow::Result<Stage1Config> {
    let preset = Stage1Config::preset(&args.preset)
        .with_context(|| format!("--preset `{}`: expected one of {}", args.preset, Stage1Config::PRESETS.join(", ")))?;
    let saved = Path::new(&preset.output.dir).join("config.toml");
    let base = if args.resume && saved.exists() {
        toml::from_str(&std::fs::read_to_string(&saved)?).with_context(|| saved.display().to_string())?
    } else {
        preset
    };
    let file = if args.stage == "1" { args.config.as_deref() } else { None };
    let mut cfg = trainer::config::resolve(&base, file, overrides)?;
    if let Some(d) = &args.data {
        cfg.data.dir = d.clone();
    }
    if let Some(p) = &args.precision {
        cfg.train.precision = p.clone();
    }
    if let Some(w) = args.workers {
        cfg.train.workers = w;
    }
    Ok(cfg)
}

fn stage2_config(args: &Args, variant: Stage2Variant, overrides: &[String]) -> anyhow::Result<Stage2Config> {
    let mut preset = Stage2Config::preset(&args.preset)
        .with_context(|| format!("--preset `{}`: expected one of {}", args.preset, Stage2Config::PRESETS.join(", ")))?;
    preset.variant = variant.name().into();
    let saved = Path::new(&preset.run_dir()).join("config.toml");
    let base = if args.resume && saved.exists() {
        toml::from_str(&std::fs::read_to_string(&saved)?).with_context(|| saved.display().to_string())?
    } else {
        preset
    };
    let mut cfg = trainer::config::resolve(&base, args.config.as_deref(), overrides)?;
    cfg.variant = variant.name().into();
    if let Some(d) = &args.data {
        cfg.data.dir = d.clone();
    }
    if let Some(e) = args.epochs {
        cfg.train.epochs = e;
    }
    if let Some(p) = &args.precision {
        cfg.train.precision = p.clone();
    }
    if let Some(w) = args.workers {
        cfg.train.workers = w;
    }
    Ok(cfg)
}

fn rdp_config(args: &Args, s1: &Stage1Config, overrides: &[String]) -> anyhow::Result<trainer::rdp::RdpConfig> {
    use trainer::rdp::RdpConfig;
    let preset = RdpConfig::preset(&args.preset).with_context(|| {
        format!("--preset `{}` for rdp: expected one of {}", args.preset, RdpConfig::PRESETS.join(", "))
    })?;
    let saved = Path::new(&preset.output_dir).join("tokenizer/config.toml");
    let base = if args.resume && saved.exists() {
        toml::from_str(&std::fs::read_to_string(&saved)?).with_context(|| saved.display().to_string())?
    } else {
        preset
    };
    let overrides: Vec<String> = overrides.iter().map(|o| o.trim_start_matches("rdp.").to_string()).collect();
    let mut cfg = trainer::config::resolve(&base, None, &overrides)?;
    if let Some(d) = &args.data {
        cfg.data.dir = d.clone();
    }
    // The latent cache is the Stage 1 run's that this pipeline trains or reuses.
    cfg.data.stage1 = s1.output.dir.clone();
    if let Some(w) = args.workers {
        cfg.tokenizer.workers = w;
        cfg.ldp.workers = w;
    }
    Ok(cfg)
}

/// Prints on rank 0 only: every rank of a job launched by `mpirun` runs the same pipeline.
macro_rules! say {
    ($($t:tt)*) => {
        if trainer::distributed::world().is_root() {
            println!($($t)*);
        }
    };
}

/// Under `mpirun` / `srun` (`--features mpi`), every rank runs the pipeline: the stages train
/// across the ranks, rank 0 alone records demonstrations, runs DAgger's take-overs and writes
/// every run folder; a rank whose work fails ends the job, naming itself.
pub(crate) fn run(args: &Args) -> anyhow::Result<()> {
    if trainer::distributed::launched_by_mpi() && !args.print_config {
        #[cfg(feature = "mpi")]
        {
            let job = trainer::distributed::mpi::init()?;
            if let Err(e) = pipeline(args) {
                job.abort(&format!("{e:#}"));
            }
            return Ok(());
        }
        #[cfg(not(feature = "mpi"))]
        anyhow::bail!(
            "launched by an MPI launcher, but this xtask was built without the `mpi` feature: every rank would train alone; build it with `cargo build --release -p xtask --features mpi`"
        );
    }
    pipeline(args)
}

fn pipeline(args: &Args) -> anyhow::Result<()> {
    let (run1, run2) = match args.stage.as_str() {
        "1" => (true, false),
        "2" => (false, true),
        "all" => (true, true),
        other => anyhow::bail!("--stage `{other}`: expected 1, 2 or all"),
    };
    let names: Vec<&str> = args.variants.split(',').map(str::trim).collect();
    let variants: Vec<Stage2Variant> = names
        .iter()
        .filter(|v| **v != "rdp")
        .map(|v| v.parse::<Stage2Variant>().map_err(anyhow::Error::msg))
        .collect::<Result<_, _>>()?;
    let (o1, o2) = split_overrides(args);
    let (o_rdp, o2): (Vec<String>, Vec<String>) = o2.into_iter().partition(|o| o.starts_with("rdp."));
    let started = std::time::Instant::now();
    let s1 = stage1_config(args, &o1)?;
    let s2: Vec<Stage2Config> = variants.iter().map(|&v| stage2_config(args, v, &o2)).collect::<Result<_, _>>()?;
    let rdp = match names.contains(&"rdp") {
        true => Some(rdp_config(args, &s1, &o_rdp)?),
        false => None,
    };
    if args.print_config {
        if run1 {
            say!("# stage 1\n{}", trainer::config::to_toml(&s1)?);
        }
        for c in s2.iter().filter(|_| run2) {
            say!("# stage 2 ({})\n{}", c.variant, trainer::config::to_toml(c)?);
        }
        if let Some(c) = rdp.as_ref().filter(|_| run2) {
            say!("# rdp\n{}", trainer::config::to_toml(c)?);
        }
        return Ok(());
    }
    let device = args.device.device()?;
    let opts = RunOptions { device, resume: args.resume, fresh: args.fresh, progress: true, stop_after: None };
    let world = trainer::distributed::world();
    if run1 {
        if world.is_root() {
            ensure_demos(Path::new(&s1.data.dir))?;
        }
        world.barrier("rank 0's demonstrations", Patience::Phase)?;
        let has_checkpoint = trainer::stage1::stage1_checkpoint(Path::new(&s1.output.dir)).is_ok();
        if args.stage == "all" && has_checkpoint && !args.fresh && !args.resume {
            say!("stage 1: reusing {} (pass --fresh to retrain it)", s1.output.dir);
        } else {
            run_stage1(&s1, &opts)?;
        }
    }
    if run2 {
        for cfg in &s2 {
            say!(
                "stage 2 ({}): preset {}, generator {}, batch {} x {}, epochs {}, lr {:e}, device {}, {} x {} workers",
                cfg.variant,
                cfg.preset,
                cfg.model.preset,
                cfg.train.batch_size,
                cfg.train.grad_accumulation,
                cfg.train.epochs,
                cfg.optim.lr,
                args.device,
                cfg.train.precision,
                cfg.train.workers
            );
            let r = trainer::stage2::train(cfg, &opts)?;
            print_stage2(&r);
            dagger_rounds(args, default_dagger_rounds(args), cfg, &r.run_dir, &opts)?;
        }
        if let Some(cfg) = &rdp {
            say!(
                "rdp: preset {}, tokenizer {} steps, latent policy {} steps ({} UNet), batch {}, {} tactile",
                cfg.preset,
                cfg.tokenizer.max_steps,
                cfg.ldp.max_steps,
                cfg.model.unet,
                cfg.ldp.batch_size,
                cfg.model.tactile
            );
            let r = trainer::rdp::train(cfg, &opts)?;
            say!("rdp: {} training windows ({} held out) in {:.1} s", r.windows[0], r.windows[1], r.wall_s);
            for (name, st) in [("tokenizer", &r.tokenizer), ("latent policy", &r.ldp)] {
                let show =
                    |v: &[(String, f64)]| v.iter().map(|(k, x)| format!("{k} {x:.4}")).collect::<Vec<_>>().join(", ");
                say!(
                    "  {name}: {} steps, {:.1} windows/s; {} {} -> {}",
                    st.steps,
                    st.samples_per_s,
                    r.evaluated_on,
                    show(&st.initial),
                    show(&st.last)
                );
            }
            say!("  policy     {}", r.ldp.checkpoint.display());
        }
    }
    say!("done in {:.1} s", started.elapsed().as_secs_f64());
    Ok(())
}

fn print_stage2(r: &trainer::stage2::Stage2Report) {
    let get = |t: &trainer::stage2::Terms, k: &str| t.get(k).copied().unwrap_or(f64::NAN);
    say!(
        "stage 2 ({}): {} steps on {} chunks ({} held out) in {:.1} s, {:.1} samples/s; cache {} hits, {} built",
        r.variant,
        r.steps,
        r.samples[0],
        r.samples[1],
        r.wall_s,
        r.samples_per_s,
        r.cache[0],
        r.cache[1]
    );
    for (k, v) in &r.last {
        say!(
            "  {} {k:<12} {:.4} -> {:.4} ({:.1}x lower)",
            r.evaluated_on,
            get(&r.initial, k),
            v,
            get(&r.initial, k) / v
        );
    }
    say!("  checkpoint {}", r.checkpoint.display());
    say!("  curves     {}", r.run_dir.join("loss_terms.png").display());
}

/// Peak learning rate of a DAgger round's fine-tuning (rows 51-53 of docs/policies.md).
const DAGGER_LR: f64 = 3e-4;

/// DAgger rounds of the `sim` recipe on the simulator's own demonstrations (rows 52-53 of
/// docs/policies.md: 124 -> 140 of 240 trials).
const SIM_DAGGER_ROUNDS: u32 = 2;

/// `--dagger-rounds`, or its default: [`SIM_DAGGER_ROUNDS`] with the `sim` preset and no
/// `--data`, else none (recorded demonstrations have no expert to take over).
fn default_dagger_rounds(args: &Args) -> u32 {
    args.dagger_rounds.unwrap_or(if args.preset == "sim" && args.data.is_none() { SIM_DAGGER_ROUNDS } else { 0 })
}

/// `--dagger-rounds`: each round's take-overs from the previous policy, aggregated with every
/// earlier episode, and that policy fine-tuned on them.
fn dagger_rounds(args: &Args, rounds: u32, cfg: &Stage2Config, first: &Path, opts: &RunOptions) -> anyhow::Result<()> {
    let mut policy = first.to_path_buf();
    let mut data = std::path::PathBuf::from(&cfg.data.dir);
    for round in 1..=rounds {
        let run = std::path::PathBuf::from(format!("{}-dagger{round}", first.display()));
        let episodes = std::path::PathBuf::from(format!("{}-dagger{round}-episodes", first.display()));
        let state = if args.fresh { RoundState::Absent } else { round_state(&run, args.dagger_steps)? };
        if state == RoundState::Finished {
            say!("dagger round {round}: reusing {} (pass --fresh to redo it)", run.display());
        } else if let RoundState::Stopped(step) = state
            && !args.resume
        {
            anyhow::bail!(
                "dagger round {round}: {} stopped at step {step} of {}: pass --resume to finish it, or --fresh to redo the rounds",
                run.display(),
                args.dagger_steps
            );
        } else if let RoundState::Stopped(step) = state {
            // Its take-overs were complete before its fine-tuning started.
            say!("dagger round {round}: resuming {} at step {step}", run.display());
            let c = round_config(cfg, &policy, &episodes, &run, args.dagger_steps);
            let r = trainer::stage2::train(&c, &RunOptions { resume: true, fresh: false, ..opts.clone() })
                .with_context(|| format!("dagger round {round}: fine-tuning"))?;
            print_stage2(&r);
        } else {
            let world = trainer::distributed::world();
            // Rank 0 runs the take-overs; every rank fine-tunes on them.
            if world.is_root() {
                if episodes.exists() {
                    // Take-overs of an earlier policy must not mix with this one's.
                    let aside = trainer::run::move_aside(&episodes)?;
                    say!("dagger round {round}: earlier take-overs moved aside to {}", aside.display());
                }
                say!("dagger round {round}: take-overs of {} into {}", policy.display(), episodes.display());
                crate::dagger::run(&crate::dagger::Args {
                    checkpoint: policy.clone(),
                    tasks: crate::dagger::DEFAULT_TASKS.into(),
                    episodes: args.dagger_episodes,
                    seed: 1000 * u64::from(round),
                    out: episodes.clone(),
                    demos: Some(data.clone()),
                    expert: sim::expert::Policy::Expert,
                    n_action_steps: 10,
                    temporal_ensemble: crate::eval_trials::EnsembleK(Some(0.01)),
                    samples: 4,
                    threads: 0,
                })
                .with_context(|| format!("dagger round {round}"))?;
            }
            world.barrier("rank 0's DAgger take-overs", Patience::Phase)?;
            let c = round_config(cfg, &policy, &episodes, &run, args.dagger_steps);
            let r = trainer::stage2::train(&c, &RunOptions { resume: false, ..opts.clone() })
                .with_context(|| format!("dagger round {round}: fine-tuning"))?;
            print_stage2(&r);
        }
        policy = run;
        data = episodes;
    }
    Ok(())
}

/// A DAgger round's fine-tuning: the run's config on the round's episodes, from the previous
/// round's policy, `steps` joint steps at [`DAGGER_LR`], into `run`.
fn round_config(cfg: &Stage2Config, policy: &Path, episodes: &Path, run: &Path, steps: u64) -> Stage2Config {
    let mut c = cfg.clone();
    c.data.dir = episodes.display().to_string();
    c.train.init_from = policy.display().to_string();
    c.train.max_steps = steps;
    c.optim.lr = DAGGER_LR;
    c.output_dir = run.display().to_string();
    c
}

/// How far a DAgger round's fine-tuning got.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum RoundState {
    /// No checkpoint: the round has not trained.
    Absent,
    /// Its latest checkpoint is at the round's last step.
    Finished,
    /// Its latest checkpoint is at this step, short of the last (an interrupted round).
    Stopped(u64),
}

fn round_state(run: &Path, steps: u64) -> anyhow::Result<RoundState> {
    let Some(dir) = checkpoint::resolve(run)? else { return Ok(RoundState::Absent) };
    let step = checkpoint::Checkpoint::open(&dir).with_context(|| format!("opening {}", dir.display()))?.info.step;
    Ok(if step >= steps { RoundState::Finished } else { RoundState::Stopped(step) })
}

fn run_stage1(cfg: &Stage1Config, opts: &RunOptions) -> anyhow::Result<()> {
    say!(
        "stage 1: preset {}, data {}, batch {}, epochs {}, lr {:e}, {} x {} workers",
        cfg.preset,
        cfg.data.dir,
        cfg.train.batch_size,
        cfg.train.epochs,
        cfg.optim.lr,
        cfg.train.precision,
        cfg.train.workers
    );
    let r = trainer::stage1::train(cfg, opts)?;
    say!(
        "stage 1: {} steps on {} frames ({} held out) in {:.1} s, {:.1} frames/s",
        r.steps,
        r.frames[0],
        r.frames[1],
        r.wall_s,
        r.samples_per_s
    );
    say!(
        "  {} loss {:.4} -> {:.4} ({:.1}x lower); force {:.4} -> {:.4}, wrench {:.4} -> {:.4}, flow {:.4} -> {:.4}",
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
    say!("  checkpoint {}", r.checkpoint.display());
    say!("  curves     {}", r.run_dir.join("loss.png").display());
    Ok(())
}

/// The simulator demos a preset's default data folder holds: `runs/demos` (the `cpu` preset's:
/// 4 per task, wide overhead framing) and `runs/demos-sim` (the `sim` recipe's: 100 per task,
/// workspace framing, DART-style action noise 1, approach detours of 0.06 rad on the grasping
/// tasks).
fn default_demos(dir: &Path) -> Option<crate::gen_demos::Args> {
    let (episodes, framing, noise, detour) = if dir == Path::new("runs/demos") {
        (4, sim::rig::Framing::Wide, 0.0, 0.0)
    } else if dir == Path::new("runs/demos-sim") {
        (100, sim::rig::Framing::Workspace, 1.0, 0.06)
    } else {
        return None;
    };
    Some(crate::gen_demos::Args {
        task: "all".into(),
        episodes,
        out: dir.to_path_buf(),
        seed: 0,
        preset: "tiny".into(),
        camera_px: None,
        framing: Some(framing),
        noise,
        detour,
        demonstrator: crate::gen_demos::Demonstrators::all(sim::expert::Policy::Expert),
        threads: 0,
    })
}

/// Generates a preset's default simulator demos when its data folder is empty.
fn ensure_demos(dir: &Path) -> anyhow::Result<()> {
    let has_episodes = std::fs::read_dir(dir)
        .map(|d| d.flatten().any(|e| e.path().extension().is_some_and(|x| x == "mcap")))
        .unwrap_or(false);
    if has_episodes || dir.is_file() {
        return Ok(());
    }
    let Some(demos) = default_demos(dir) else {
        anyhow::bail!(
            "{}: no *.mcap episodes (record some with `cargo xtask gen-demos --out {}`)",
            dir.display(),
            dir.display()
        );
    };
    println!(
        "no demos in {}: generating {} per task with the simulator experts ({} overhead framing)",
        dir.display(),
        demos.episodes,
        demos.framing.unwrap_or_default()
    );
    crate::gen_demos::run(&demos)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn checkpoint_at(run: &Path, step: u64) {
        crate::eval_trials::stand_in_checkpoint(run, "stage2", step);
    }

    #[test]
    fn an_interrupted_round_is_told_from_a_finished_one() {
        let tmp = tempfile::tempdir().expect("temp dir");
        let run = tmp.path().join("tacwam-dagger1");
        assert_eq!(round_state(&run, 1500).expect("absent"), RoundState::Absent);
        checkpoint_at(&run, 1000);
        assert_eq!(round_state(&run, 1500).expect("stopped"), RoundState::Stopped(1000));
        checkpoint_at(&run, 1500);
        assert_eq!(round_state(&run, 1500).expect("finished"), RoundState::Finished);
    }

    #[test]
    fn the_sim_recipe_runs_two_rounds_unless_told_or_on_recorded_data() {
        use clap::Parser;
        #[derive(clap::Parser)]
        struct Cli {
            #[command(flatten)]
            train: Args,
        }
        let rounds = |argv: &[&str]| {
            let cli = Cli::try_parse_from(std::iter::once("train").chain(argv.iter().copied())).expect("arguments");
            default_dagger_rounds(&cli.train)
        };
        assert_eq!(rounds(&[]), 2);
        assert_eq!(rounds(&["--dagger-rounds", "0"]), 0);
        assert_eq!(rounds(&["--data", "runs/demos"]), 0);
        assert_eq!(rounds(&["--preset", "cpu"]), 0);
        assert_eq!(rounds(&["--data", "runs/demos", "--dagger-rounds", "1"]), 1);
    }
}
