//! `cargo xtask eval-trials`: closed-loop trials of trained policies on the simulator's four
//! tasks, with the paper's tables and force-rollout figures. With no arguments it evaluates
//! every Stage 2 run under `runs/sim/` and `runs/stage2/` (what `cargo xtask train` produced) and the scripted
//! references, 20 trials per task. The logic lives in the `eval` and `deploy` crates.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::Context;
use backend::DeviceChoice;
use deploy::{LoopConfig, Pacing, TouchReplan};
use eval::run::{EvalConfig, Method, MethodSource, RecordMode};
use sim::tasks::TaskKind;

#[derive(clap::Args)]
pub(crate) struct Args {
    /// Policy checkpoints or run folders (Stage 2, or RDP's `<run>/ldp`), comma-separated;
    /// default: every Stage 2 and RDP run under runs/sim and runs/stage2 (not the `<run>.previous-N` folders `train --fresh` moved aside;
    /// of a run and its `<run>-dagger<r>` rounds, only the last round).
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
    /// Which conditions: `fresh` (seeds no demonstration used: the test) or `demos` (the
    /// demonstrations' own seeds `seed + trial`, as `gen-demos --seed` recorded them: a
    /// memorization check).
    #[arg(long, default_value = "fresh")]
    conditions: eval::conditions::ConditionSet,
    /// The simulator's sensor preset: tiny (64 px cameras) or paper (224 px), as the policy's
    /// demonstrations were recorded (`gen-demos --preset`); a policy refuses other camera sizes.
    #[arg(long, default_value = "tiny")]
    sensors: String,
    /// Overhead camera placement in the simulator (wide, workspace), as the policy's
    /// demonstrations were recorded (`gen-demos --framing`); default: with neither this nor
    /// --camera-px, the camera size and framing the policies' demonstrations name, else the
    /// sensor preset's.
    #[arg(long)]
    framing: Option<sim::rig::Framing>,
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
    /// Actions executed per chunk before the next inference (10, with the chunks' overlap
    /// ensembled: chosen by measurement on the main job's policy, row 48 of docs/policies.md;
    /// without ensembling 20 did best, row 46; 32 = H is the whole chunk).
    #[arg(long, default_value_t = 10)]
    n_action_steps: usize,
    /// Touch-triggered replanning: cut a chunk short and infer the next as soon as either
    /// sensor's resultant force has moved by more than this many N from the observation the
    /// chunk was planned from (`deploy::TouchReplan`); default: off, a new chunk only after
    /// --n-action-steps.
    #[arg(long, value_parser = positive_newtons)]
    touch_replan: Option<f32>,
    /// Temporal ensembling (ACT): each tick runs the weighted mean of what every live chunk
    /// planned for it, the oldest weighted 1 and the i-th newer exp(-K i) (ACT's K = 0.01; a negative K weighs the newer chunks more);
    /// chunks overlap when --n-action-steps is below their 32 actions. `off`: each tick runs
    /// the newest chunk alone (the paper's loop; then 20 actions per chunk did best, row 46).
    /// The default, 0.01 with 10 actions per chunk, was chosen by measurement (row 48 of
    /// docs/policies.md).
    #[arg(long, default_value = "0.01", value_parser = ensemble_k)]
    temporal_ensemble: EnsembleK,
    /// How chunks follow each other, comma-separated for a latency sweep: `sync` (the paper's
    /// loop: hold while the next chunk is computed), `async` (the running chunk goes on, the new
    /// one replaces it on arrival), `ensemble` (async, overlapping chunks averaged with
    /// --temporal-ensemble's K), `rtc` (async with real-time chunking). Default: ensemble
    /// (sync with --temporal-ensemble off).
    #[arg(long, value_delimiter = ',')]
    strategy: Vec<String>,
    /// Inference delays injected into the simulated loop, in control ticks (a chunk requested
    /// at tick t is adopted at t + d), comma-separated for a latency sweep. More than one
    /// strategy or delay runs the sweep: every point into its own folder under --out, and
    /// sweep.md / sweep.csv / success_vs_delay.png beside them (learned policies only).
    #[arg(long, value_delimiter = ',', default_value = "0")]
    delay_ticks: Vec<u64>,
    /// RTC's mask over the actions after the frozen prefix: exp (the paper's), linear
    /// (LeRobot's), hard (frozen prefix only).
    #[arg(long, default_value = "exp")]
    rtc_schedule: deploy::PrefixSchedule,
    /// RTC's guidance-weight clip (beta; the paper's 5, 0 = frozen prefix without guidance).
    #[arg(long, default_value_t = 5.0)]
    rtc_max_guidance: f32,
    /// RTC freezes the largest delay observed over this many chunks (the paper's b = 10).
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u64).range(1..))]
    rtc_delay_window: u64,
    /// With --touch-replan: actions of a chunk that always run before a cut.
    #[arg(long, default_value_t = 4, value_parser = clap::value_parser!(u64).range(1..))]
    touch_min_steps: u64,
    /// Action chunks sampled from independent noise and averaged per inference (1: one sample,
    /// the paper's sampler; the default 4 beat 1 on every recipe measured, rows 14, 16 and 37 of
    /// docs/policies.md).
    #[arg(long, default_value_t = 4, value_parser = clap::value_parser!(u32).range(1..=64))]
    samples: u32,
    /// Deploy the trained weights a checkpoint carries beside their moving average (a run with
    /// train.ema_decay) instead of the average, to compare the two.
    #[arg(long)]
    trained_weights: bool,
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
    /// Where trials run: `sim` (the simulator), or `piper` (the real rig, real time; the
    /// operator resets the scene before each trial and marks success or failure).
    #[arg(long, default_value = "sim")]
    robot: String,
    /// The real rig's devices (with `--robot piper`).
    #[command(flatten)]
    hardware: crate::hardware::HardwareArgs,
}

/// Steps of touch each force-rollout prediction covers: the chunk's whole horizon H (the
/// paper's figure), whatever the deployment's `--n-action-steps`.
const ROLLOUT_HORIZON: usize = 32;

fn positive_newtons(s: &str) -> Result<f32, String> {
    match s.parse::<f32>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        _ => Err(format!("`{s}`: expected a force change in N, a finite number above 0")),
    }
}

/// `--temporal-ensemble`: ACT's weight exponent, or `off`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct EnsembleK(pub(crate) Option<f32>);

impl EnsembleK {
    /// The loop strategy it stands for without `--strategy`: ensembling with K, or (`off`) the
    /// paper's synchronous loop.
    pub(crate) fn strategy(self) -> deploy::Strategy {
        match self.0 {
            Some(k) => deploy::Strategy::Ensemble { k },
            None => deploy::Strategy::Sync,
        }
    }
}

/// The strategies `--strategy` names (default: `--temporal-ensemble`'s).
fn strategies(args: &Args) -> anyhow::Result<Vec<deploy::Strategy>> {
    if args.strategy.is_empty() {
        return Ok(vec![args.temporal_ensemble.strategy()]);
    }
    let rtc = deploy::RtcConfig {
        schedule: args.rtc_schedule,
        max_guidance: args.rtc_max_guidance,
        delay_window: args.rtc_delay_window as usize,
    };
    anyhow::ensure!(
        rtc.max_guidance.is_finite() && rtc.max_guidance >= 0.0,
        "--rtc-max-guidance {}: expected a finite number, at least 0",
        rtc.max_guidance
    );
    args.strategy
        .iter()
        .map(|s| match s.trim() {
            "sync" => Ok(deploy::Strategy::Sync),
            "async" => Ok(deploy::Strategy::Async),
            "ensemble" => match args.temporal_ensemble.0 {
                Some(k) => Ok(deploy::Strategy::Ensemble { k }),
                None => anyhow::bail!("--strategy ensemble with --temporal-ensemble off: give ensembling a K"),
            },
            "rtc" => Ok(deploy::Strategy::Rtc(rtc)),
            other => anyhow::bail!("--strategy `{other}`: expected sync, async, ensemble or rtc"),
        })
        .collect()
}

pub(crate) fn ensemble_k(s: &str) -> Result<EnsembleK, String> {
    if s == "off" {
        return Ok(EnsembleK(None));
    }
    match s.parse::<f32>() {
        Ok(v) if v.is_finite() => Ok(EnsembleK(Some(v))),
        _ => Err(format!("`{s}`: expected `off` or a finite number")),
    }
}

pub(crate) fn parse_tasks(s: &str) -> anyhow::Result<Vec<TaskKind>> {
    if s == "all" {
        return Ok(TaskKind::ALL.to_vec());
    }
    s.split(',').map(|t| t.trim().parse::<TaskKind>().map_err(|e| anyhow::anyhow!("--tasks: {e}"))).collect()
}

/// The folders `cargo xtask train` writes Stage 2 runs to: the `sim` preset's (the default)
/// and the other presets'.
const DEFAULT_ROOTS: [&str; 2] = ["runs/sim", "runs/stage2"];

/// Every Stage 2 run folder with a checkpoint under the `roots` that exist, sorted per root.
fn default_checkpoints(roots: &[&Path]) -> anyhow::Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    for root in roots.iter().filter(|r| r.is_dir()) {
        let mut found = Vec::new();
        for e in std::fs::read_dir(root).with_context(|| format!("reading {}", root.display()))? {
            let p = e?.path();
            // Runs that `train --fresh` moved aside are not "every trained policy": they may name a
            // Stage 1 that has since been retrained (and then refuse to load).
            if !p.is_dir() || trainer::run::is_moved_aside(&p) {
                continue;
            }
            // Only Stage 2 runs are policies (`runs/sim/stage1` is the Stage 1 run beside them).
            // An RDP run (`cargo xtask train --variants rdp`) deploys its latent policy's folder.
            if deploy::rdp::is_rdp(&p.join("ldp")) {
                found.push(p.join("ldp"));
                continue;
            }
            let Some(dir) = checkpoint::resolve(&p).ok().flatten() else { continue };
            if checkpoint::Checkpoint::open(&dir).is_ok_and(|ck| ck.info.kind == "stage2") {
                found.push(p);
            }
        }
        found.sort();
        out.extend(last_rounds(found));
    }
    let names: Vec<String> = roots.iter().map(|r| r.display().to_string()).collect();
    anyhow::ensure!(
        !out.is_empty(),
        "no Stage 2 run with a checkpoint under {} (run `cargo xtask train` first, or pass --checkpoints)",
        names.join(" or ")
    );
    Ok(out)
}

/// A run folder's name split into the run it continues and its DAgger round
/// (`tacwam-dagger2` -> (`tacwam`, 2); `tacwam` -> (`tacwam`, 0)).
fn dagger_round(p: &Path) -> (String, u32) {
    let name = p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    if let Some((base, round)) = name.rsplit_once("-dagger")
        && let Ok(r) = round.parse::<u32>()
    {
        return (base.to_string(), r);
    }
    (name, 0)
}

/// Of a run and the DAgger rounds `cargo xtask train --dagger-rounds` wrote after it, only the
/// last round: the policy that run ends with (the earlier ones are its intermediate stages).
fn last_rounds(found: Vec<PathBuf>) -> Vec<PathBuf> {
    let last = |p: &PathBuf| {
        let (base, round) = dagger_round(p);
        !found.iter().any(|q| {
            let (b, r) = dagger_round(q);
            b == base && r > round
        })
    };
    found.iter().filter(|p| last(p)).cloned().collect()
}

/// The camera size and overhead framing the policies' simulated demonstrations were recorded
/// with (`sim::demos::robot_description`), when they name one; an error when two disagree.
/// `specs`: each policy's path and spec ([`policy_spec`]).
pub(crate) fn recorded_setup(
    specs: &[(PathBuf, policy::PolicySpec)],
) -> anyhow::Result<Option<(u32, sim::rig::Framing)>> {
    let mut setup: Option<(u32, sim::rig::Framing, &Path)> = None;
    for (p, spec) in specs {
        let Some((px, framing)) = spec.recorded_on.as_deref().and_then(sim::demos::parse_robot_description) else {
            continue;
        };
        match &setup {
            None => setup = Some((px, framing, p)),
            Some((px0, framing0, p0)) => anyhow::ensure!(
                (*px0, *framing0) == (px, framing),
                "{} was trained on {px0} px cameras with the {framing0} overhead framing, {} on {px} px with {framing}: \
                 evaluate them separately, or pass --framing and --camera-px",
                p0.display(),
                p.display()
            ),
        }
    }
    Ok(setup.map(|(px, framing, _)| (px, framing)))
}

/// The `PolicySpec` of the checkpoint at `path` (a checkpoint or run folder).
pub(crate) fn policy_spec(path: &Path) -> anyhow::Result<policy::PolicySpec> {
    let dir =
        checkpoint::resolve(path)?.with_context(|| format!("{}: not a checkpoint or run folder", path.display()))?;
    let ck = checkpoint::Checkpoint::open(&dir)?;
    policy::PolicySpec::from_extra(&ck.info.extra).map_err(|e| anyhow::anyhow!("{}: {e}", dir.display()))
}

/// Trials on the real arm: every method, task and trial in turn (`eval::operated`), the operator
/// at this terminal.
fn run_piper(
    args: &Args,
    methods: &[Method],
    tasks: &[TaskKind],
    cfg: &EvalConfig,
    device: &burn::tensor::Device,
) -> anyhow::Result<Vec<eval::run::TrialRow>> {
    use tactile_io::piper::{ArmConfig, PiperArm, robot::PiperRobot};
    let arm = PiperArm::connect(args.hardware.bus()?, ArmConfig::default())?;
    arm.enable()?;
    let mut robot = PiperRobot::new(format!("piper@{}", args.hardware.can), arm, args.hardware.sensor_hub()?);
    // Ctrl-C outside a trial (raw mode catches it inside one): disable the arm, then exit.
    let stopper = robot.stopper();
    ctrlc::set_handler(move || {
        stopper.disable();
        std::thread::sleep(Duration::from_millis(50));
        eprintln!("\ninterrupted: arm disabled");
        std::process::exit(130);
    })?;
    let checkpoints: Vec<(String, &Path)> = methods
        .iter()
        .filter_map(|m| match &m.source {
            MethodSource::Checkpoint(path) => Some((m.name.clone(), path.as_path())),
            MethodSource::Scripted(_) => None,
        })
        .collect();
    let names: Vec<String> = checkpoints.iter().map(|(n, _)| n.clone()).collect();
    let load = |m: usize| Ok(deploy::LoadedPolicy::load(checkpoints[m].1, device, runtime_options(args))?);
    let verdict = robot.outcome_handle();
    let sensors = args.hardware.sensor_names()?;
    let mut rig =
        eval::operated::OperatedRobot { robot: &mut robot, verdict, name: robot_name(&args.hardware.can), sensors };
    let real_time =
        EvalConfig { loop_config: LoopConfig { pacing: Pacing::RealTime, ..cfg.loop_config.clone() }, ..cfg.clone() };
    let mut operator = crate::hardware::TerminalOperator;
    Ok(eval::operated::operated_trials(&mut rig, &names, load, tasks, args.trials, &real_time, &mut operator)?)
}

fn robot_name(can: &str) -> String {
    format!("agilex-piper@{can}")
}

pub(crate) fn run(args: &Args) -> anyhow::Result<()> {
    let started = Instant::now();
    anyhow::ensure!(matches!(args.robot.as_str(), "sim" | "piper"), "--robot `{}`: expected sim or piper", args.robot);
    let tasks = parse_tasks(&args.tasks)?;
    let record = match args.record.as_str() {
        "all" => RecordMode::All,
        "failures" => RecordMode::Failures,
        "none" => RecordMode::None,
        other => anyhow::bail!("--record `{other}`: expected all, failures or none"),
    };
    let strategies = strategies(args)?;
    let points: Vec<eval::sweep::SweepPoint> = strategies
        .iter()
        .flat_map(|&strategy| {
            args.delay_ticks.iter().map(move |&delay_ticks| eval::sweep::SweepPoint { strategy, delay_ticks })
        })
        .collect();
    anyhow::ensure!(!points.is_empty(), "--delay-ticks: no delay given");
    let sweep = points.len() > 1;
    anyhow::ensure!(!(sweep && args.robot == "piper"), "a latency sweep runs on the simulator only (--robot sim)");
    let paths = if args.checkpoints.is_empty() {
        default_checkpoints(&DEFAULT_ROOTS.map(Path::new))?
    } else {
        args.checkpoints.clone()
    };
    // Each Stage 2 policy's spec, read once: its name, and the setup its demonstrations were
    // recorded in (an RDP checkpoint has no such spec: its method is `rdp`).
    let specs = paths
        .iter()
        .filter(|p| !deploy::rdp::is_rdp(p))
        .map(|p| Ok((p.clone(), policy_spec(p)?)))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let methods = methods_of(&paths, &specs, &args.references)?;
    if args.out.join("results.json").exists() || args.out.join("sweep.json").exists() {
        anyhow::ensure!(
            args.fresh,
            "{} already holds an evaluation: pass --fresh to replace it, or choose another --out",
            args.out.display()
        );
        std::fs::remove_dir_all(&args.out).with_context(|| format!("removing {}", args.out.display()))?;
    }
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let device = args.device.device()?;
    let env = sim_env(args, &specs)?;
    let cfg = EvalConfig {
        methods: methods.clone(),
        tasks: tasks.clone(),
        trials: args.trials,
        seed: args.seed,
        conditions: args.conditions,
        out_dir: args.out.clone(),
        record,
        threads: args.threads,
        loop_config: LoopConfig {
            n_action_steps: args.n_action_steps,
            touch_replan: args
                .touch_replan
                .map(|force_delta_n| TouchReplan { force_delta_n, min_steps: args.touch_min_steps as usize }),
            strategy: points[0].strategy,
            inference_delay: (points[0].delay_ticks > 0)
                .then_some(deploy::InferenceDelay::Fixed(points[0].delay_ticks)),
            pacing: Pacing::Virtual,
            deadline_s: args.deadline_ms.map(|ms| ms / 1e3),
            ..LoopConfig::default()
        },
        runtime: runtime_options(args),
        env,
    };
    if sweep {
        return run_sweep(args, &cfg, &points, &device, started);
    }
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
    let bar = progress::bar(true, total, "trials");
    if args.robot == "piper" {
        bar.finish_and_clear();
        let rows = run_piper(args, &methods, &tasks, &cfg, &device)?;
        let header = format!("Real Piper, {} trials per task and method, real-time pacing.", args.trials);
        eval::report::write_results(&args.out, &rows, &tasks, &header)?;
        print!("{}", std::fs::read_to_string(args.out.join("tables.md"))?);
        return Ok(());
    }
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

    let rollout_note = if args.no_rollouts { String::new() } else { force_rollouts(args, &cfg, &device)? };
    let wall = started.elapsed().as_secs_f64();
    let header = results_header(args, &points[0], wall, trials_s, &rollout_note);
    eval::report::write_results(&args.out, &rows, &tasks, &header)?;
    print!("{}", std::fs::read_to_string(args.out.join("tables.md"))?);
    let lat: Vec<f64> = rows.iter().filter(|r| r.latency.calls > 0).map(|r| r.latency.p99_ms).collect();
    if !lat.is_empty() {
        println!("inference p99 per trial: up to {:.1} ms", lat.iter().copied().fold(0.0, f64::max));
    }
    println!("results in {} ({:.0} s)", args.out.display(), wall);
    Ok(())
}

/// The methods of the table: every checkpoint (named by its variant; an RDP checkpoint is
/// `rdp`; a repeated name gets its path), then the scripted references.
fn methods_of(
    paths: &[PathBuf],
    specs: &[(PathBuf, policy::PolicySpec)],
    references: &str,
) -> anyhow::Result<Vec<Method>> {
    let mut methods = Vec::new();
    for p in paths {
        let mut name = match specs.iter().find(|(q, _)| q == p) {
            Some((_, spec)) => spec.variant.clone(),
            None => "rdp".to_string(),
        };
        if methods.iter().any(|m: &Method| m.name == name) {
            name = format!("{name}@{}", p.display());
        }
        methods.push(Method { name, source: MethodSource::Checkpoint(p.clone()) });
    }
    for r in references.split(',').map(str::trim).filter(|r| !r.is_empty() && *r != "none") {
        let policy: sim::expert::Policy = r.parse().map_err(|e| anyhow::anyhow!("--references: {e}"))?;
        methods.push(Method { name: r.to_string(), source: MethodSource::Scripted(policy) });
    }
    Ok(methods)
}

/// The simulator's setup: without --framing and --camera-px, the one the policies'
/// demonstrations were recorded in; a policy trained on simulated demonstrations refuses another.
fn sim_env(args: &Args, specs: &[(PathBuf, policy::PolicySpec)]) -> anyhow::Result<sim::env::EnvConfig> {
    let (camera_px, framing) = match (args.hardware.camera_px, args.framing, args.robot.as_str()) {
        (None, None, "sim") => match recorded_setup(specs)? {
            Some((px, framing)) => {
                println!("simulator: {px} px cameras, {framing} overhead framing (as the policies' demonstrations)");
                (Some(px), Some(framing))
            }
            None => (None, None),
        },
        (px, framing, _) => (px, framing),
    };
    let env = crate::sim_check::env_config("--sensors", &args.sensors, camera_px, framing)?;
    if args.robot == "sim" {
        // A policy trained on simulated demonstrations names their camera setup: refuse another.
        let here = sim::demos::robot_description(&env);
        for (p, spec) in specs {
            if let Some(r) = spec.recorded_on.as_ref().filter(|r| r.starts_with("sim-piper;")) {
                anyhow::ensure!(
                    *r == here,
                    "{}: trained on demonstrations recorded as `{r}`, but this simulator is `{here}`: pass the --framing, --sensors or --camera-px its demonstrations had",
                    p.display()
                );
            }
        }
    }
    Ok(env)
}

/// The force rollouts of the learned world models on wiping and twirling (figures and
/// `force_rollouts.json`), and their lines for the results header.
fn force_rollouts(args: &Args, cfg: &EvalConfig, device: &burn::tensor::Device) -> anyhow::Result<String> {
    let mut note = String::new();
    let learned: Vec<(String, PathBuf)> = cfg
        .methods
        .iter()
        .filter_map(|m| match &m.source {
            // Force rollouts read a world model's predicted touch; RDP predicts none.
            MethodSource::Checkpoint(p) if deploy::rdp::is_rdp(p) => None,
            MethodSource::Checkpoint(p) => Some((m.name.clone(), p.clone())),
            MethodSource::Scripted(_) => None,
        })
        .collect();
    let mut summary = Vec::new();
    for task in [TaskKind::Wiping, TaskKind::Twirling].into_iter().filter(|t| cfg.tasks.contains(t)) {
        let seed = eval::conditions::condition_set(args.conditions, &[task], 1, args.seed)[0].seed;
        let r = eval::rollout::force_rollout(task, seed, cfg.env, &learned, ROLLOUT_HORIZON, device)?;
        r.save_figure(&args.out)?;
        for c in &r.curves {
            note.push_str(&format!("- {} on {}: MAE {:.3} N\n", c.method, task.name(), c.mae_n));
        }
        summary.push(r);
    }
    let json = serde_json::to_string_pretty(&summary)?;
    std::fs::write(args.out.join("force_rollouts.json"), json)?;
    Ok(note)
}

/// The results tables' header: the conditions, the loop's settings and the wall times.
fn results_header(
    args: &Args,
    point: &eval::sweep::SweepPoint,
    wall: f64,
    trials_s: f64,
    rollout_note: &str,
) -> String {
    let mut sampling = String::new();
    if args.samples > 1 {
        sampling.push_str(&format!(", {} samples averaged per chunk", args.samples));
    }
    if args.trained_weights {
        sampling.push_str(", the trained weights (not their moving average)");
    }
    if let Some(n) = args.touch_replan {
        sampling.push_str(&format!(
            ", a chunk cut short when a sensor's force moves by more than {n} N (after at least {} actions)",
            args.touch_min_steps
        ));
    }
    sampling.push_str(&strategy_note(point.strategy));
    if point.delay_ticks > 0 {
        sampling.push_str(&format!(", an inference delay of {} ticks injected", point.delay_ticks));
    }
    format!(
        "Simulator, {} trials per task and method, condition seed {}{}, `n_action_steps` {}{}, virtual pacing{}. Wall time {:.0} s ({:.0} s of trials) on this machine.{}",
        args.trials,
        args.seed,
        match args.conditions {
            eval::conditions::ConditionSet::Fresh => "",
            eval::conditions::ConditionSet::Demonstrations =>
                " (**the demonstrations' own seeds**: a memorization check, not a test)",
        },
        args.n_action_steps,
        sampling,
        args.deadline_ms.map(|d| format!(" with a {d} ms deadline")).unwrap_or_default(),
        wall,
        trials_s,
        if rollout_note.is_empty() {
            String::new()
        } else {
            format!("\n\nForce-rollout MAE (decoded prediction vs measured grip force):\n{rollout_note}")
        }
    )
}

/// How a strategy reads in a results header.
fn strategy_note(strategy: deploy::Strategy) -> String {
    match strategy {
        deploy::Strategy::Sync => ", synchronous inference".into(),
        deploy::Strategy::Async => ", asynchronous inference".into(),
        deploy::Strategy::Ensemble { k } => format!(", asynchronous inference, overlapping chunks ensembled (k = {k})"),
        deploy::Strategy::Rtc(c) => format!(
            ", real-time chunking ({:?} mask, beta {}, delay window {})",
            c.schedule, c.max_guidance, c.delay_window
        ),
    }
}

/// The latency sweep: every learned policy at every (strategy, delay) point.
fn run_sweep(
    args: &Args,
    cfg: &EvalConfig,
    points: &[eval::sweep::SweepPoint],
    device: &burn::tensor::Device,
    started: Instant,
) -> anyhow::Result<()> {
    let learned = cfg.methods.iter().filter(|m| matches!(m.source, MethodSource::Checkpoint(_))).count();
    anyhow::ensure!(learned > 0, "a latency sweep needs a learned policy (--checkpoints)");
    let per_point = (learned * cfg.tasks.len()) as u64 * u64::from(args.trials);
    println!(
        "eval-trials sweep: {} points ({} policies x {} tasks x {} trials each), seed {}, into {}",
        points.len(),
        learned,
        cfg.tasks.len(),
        args.trials,
        args.seed,
        args.out.display()
    );
    let bar = progress::bar(true, per_point * points.len() as u64, "trials");
    let finished = std::sync::atomic::AtomicU64::new(0);
    let header = format!(
        "Simulator, {} trials per task and policy, condition seed {}, `n_action_steps` {}, {} samples averaged per chunk, virtual pacing.",
        args.trials, args.seed, args.n_action_steps, args.samples
    );
    let cells = eval::sweep::run_sweep(cfg, points, &header, device, &|p, _, _, row| {
        let n = finished.fetch_add(1, std::sync::atomic::Ordering::SeqCst) + 1;
        bar.set_position(n);
        bar.set_message(format!("{} {} {} #{}", p.folder(), row.method, row.task, row.trial));
    })?;
    bar.finish_and_clear();
    let wall = started.elapsed().as_secs_f64();
    let notes: Vec<String> = points.iter().map(|p| p.strategy).fold(Vec::new(), |mut v, s| {
        let n = format!("{}: {}", s.name(), strategy_note(s).trim_start_matches(", "));
        if !v.contains(&n) {
            v.push(n);
        }
        v
    });
    let header = format!("{header} Strategies: {}. Wall time {wall:.0} s on this machine.", notes.join("; "));
    eval::sweep::write_sweep(&args.out, &cells, &header)?;
    print!("{}", std::fs::read_to_string(args.out.join("sweep.md"))?);
    println!("results in {} ({wall:.0} s)", args.out.display());
    Ok(())
}

fn runtime_options(args: &Args) -> deploy::RuntimeOptions {
    deploy::RuntimeOptions {
        samples: args.samples as usize,
        trained_weights: args.trained_weights,
        ..Default::default()
    }
}

/// A run folder with one checkpoint of `kind` at `step` (the weights are a stand-in), for tests.
#[cfg(test)]
pub(crate) fn stand_in_checkpoint(dir: &Path, kind: &str, step: u64) {
    let model = burn::nn::LinearConfig::new(2, 2).init(&backend::cpu());
    let info = checkpoint::CheckpointInfo::new(kind, step, 0);
    checkpoint::CheckpointSet::new(dir.join("checkpoints"))
        .save(&info, &model, "", &checkpoint::doc_stats(), None, 0)
        .expect("checkpoint");
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run_with(dir: &Path, kind: &str) {
        stand_in_checkpoint(dir, kind, 1);
    }

    #[test]
    fn default_checkpoints_gather_stage2_runs_of_both_roots_and_skip_stage1_moved_aside_and_earlier_dagger_runs() {
        let tmp = tempfile::tempdir().expect("temp dir");
        let (sim_root, stage2_root) = (tmp.path().join("sim"), tmp.path().join("stage2"));
        run_with(&sim_root.join("tacwam"), "stage2");
        run_with(&sim_root.join("stage1"), "stage1");
        run_with(&sim_root.join("tacwam.previous-1"), "stage2");
        // A run continued by DAgger rounds is that run's last round.
        run_with(&sim_root.join("vla"), "stage2");
        run_with(&sim_root.join("vla-dagger1"), "stage2");
        run_with(&sim_root.join("vla-dagger2"), "stage2");
        run_with(&stage2_root.join("fast_wam"), "stage2");
        std::fs::create_dir_all(stage2_root.join("empty")).expect("folder");
        let missing = tmp.path().join("absent");
        let found = default_checkpoints(&[&sim_root, &missing, &stage2_root]).expect("runs");
        assert_eq!(found, vec![sim_root.join("tacwam"), sim_root.join("vla-dagger2"), stage2_root.join("fast_wam")]);
        let err = default_checkpoints(&[&missing]).expect_err("no runs").to_string();
        assert!(err.contains("absent") && err.contains("cargo xtask train"), "{err}");
    }

    #[test]
    fn the_simulator_follows_the_policies_recorded_setup_and_refuses_a_mix() {
        let tmp = tempfile::tempdir().expect("temp dir");
        let (stats, device) = (checkpoint::doc_stats(), backend::cpu());
        let policy = |name: &str, recorded: &str| -> PathBuf {
            let dir = deploy::testing::write_untrained_policy(
                &tmp.path().join(name),
                policy::Stage2Variant::Tacwam,
                mot_generator::config::MotConfig::tiny(),
                "tiny",
                &stats,
                &device,
            )
            .expect("policy");
            // As a run on those demonstrations records it.
            let info = dir.join(checkpoint::INFO_FILE);
            let mut v: serde_json::Value =
                serde_json::from_str(&std::fs::read_to_string(&info).expect("info")).expect("json");
            v["extra"][policy::spec::EXTRA_KEY]["recorded_on"] = recorded.into();
            std::fs::write(&info, v.to_string()).expect("info");
            dir
        };
        let spec = |p: &PathBuf| (p.clone(), policy_spec(p).expect("spec"));
        let ws = policy("ws", "sim-piper; cameras 64 px; overhead workspace");
        let wide = policy("wide", "sim-piper; cameras 64 px; overhead wide");
        let real = policy("real", "agilex-piper@can0");
        assert_eq!(
            recorded_setup(&[spec(&real), spec(&ws)]).expect("one setup"),
            Some((64, sim::rig::Framing::Workspace))
        );
        assert_eq!(recorded_setup(&[spec(&real)]).expect("none"), None);
        let err = recorded_setup(&[spec(&ws), spec(&wide)]).expect_err("a mix").to_string();
        assert!(err.contains("workspace") && err.contains("wide") && err.contains("--framing"), "{err}");
    }
}
