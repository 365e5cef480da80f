//! Running the trials: every method on every condition, in a closed loop on the simulator,
//! each trial recorded to MCAP, on a few worker threads (each with its own single-threaded
//! compute pool, its own copy of every policy, and virtual pacing, so results do not depend on
//! the thread count).

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use burn::tensor::Device;
use deploy::control::{LoopConfig, NoSink, TickSink, run_loop};
use deploy::record::TrialRecorder;
use deploy::{ChunkPolicy, LoadedPolicy, RuntimeOptions};
use serde::Serialize;
use sim::env::EnvConfig;
use sim::expert::Policy as Scripted;
use sim::robot::SimRobot;
use sim::tasks::TaskKind;
use tactile_io::payload::EpisodeOutcome;

use crate::EvalError;
use crate::conditions::{Condition, ConditionSet, condition_set};

/// What is evaluated.
#[derive(Clone, Debug, PartialEq)]
pub enum MethodSource {
    /// A Stage 2 checkpoint (or run folder).
    Checkpoint(PathBuf),
    /// One of the simulator's scripted reference controllers (privileged expert, open loop).
    Scripted(Scripted),
}

/// One method of the comparison.
#[derive(Clone, Debug, PartialEq)]
pub struct Method {
    /// Name in the tables (`tacwam`, `fast_wam`, `expert`, ...).
    pub name: String,
    /// What runs.
    pub source: MethodSource,
}

/// Which trials get an MCAP record.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RecordMode {
    /// Every learned-policy trial.
    All,
    /// Failed learned-policy trials only.
    Failures,
    /// None.
    None,
}

/// An evaluation run.
#[derive(Clone, Debug)]
pub struct EvalConfig {
    /// The methods, in table order.
    pub methods: Vec<Method>,
    /// The tasks.
    pub tasks: Vec<TaskKind>,
    /// Trials per task.
    pub trials: u32,
    /// Seed of the condition sequence.
    pub seed: u64,
    /// Fresh seeds (the test) or the demonstrations' own (a memorization check).
    pub conditions: ConditionSet,
    /// Output folder.
    pub out_dir: PathBuf,
    /// Records.
    pub record: RecordMode,
    /// Worker threads (0 = all cores).
    pub threads: usize,
    /// The loop's settings (pacing, action steps per chunk).
    pub loop_config: LoopConfig,
    /// The learned policies' runtime settings (sampler steps, samples averaged per chunk).
    pub runtime: RuntimeOptions,
    /// Sensor sizes.
    pub env: EnvConfig,
}

/// Latency of a trial's inference calls, ms.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct LatencyStats {
    /// Calls.
    pub calls: usize,
    /// Median.
    pub p50_ms: f64,
    /// 99th percentile.
    pub p99_ms: f64,
    /// Largest.
    pub max_ms: f64,
    /// Mean.
    pub mean_ms: f64,
}

impl LatencyStats {
    /// The statistics of `samples` (seconds).
    pub fn of(samples: &[f64]) -> Self {
        if samples.is_empty() {
            return Self::default();
        }
        let mut ms: Vec<f64> = samples.iter().map(|s| s * 1e3).collect();
        ms.sort_by(f64::total_cmp);
        let at = |p: f64| ms[((ms.len() as f64 - 1.0) * p).round() as usize];
        Self {
            calls: ms.len(),
            p50_ms: at(0.5),
            p99_ms: at(0.99),
            max_ms: ms[ms.len() - 1],
            mean_ms: ms.iter().sum::<f64>() / ms.len() as f64,
        }
    }
}

/// One trial's result (a row of `results.json` / `results.csv`).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TrialRow {
    /// Method name.
    pub method: String,
    /// Task name.
    pub task: String,
    /// Trial index.
    pub trial: u32,
    /// Simulator seed.
    pub seed: u64,
    /// Success.
    pub success: bool,
    /// Why not.
    pub failure_reason: Option<String>,
    /// Control ticks.
    pub ticks: u64,
    /// Interventions by kind.
    pub interventions: BTreeMap<String, u64>,
    /// Inference calls (0 for a scripted controller).
    pub chunks: u64,
    /// Chunks cut short by touch-triggered replanning ([`deploy::TouchReplan`]).
    pub touch_replans: u64,
    /// Inference latency.
    pub latency: LatencyStats,
    /// Mean ticks from a chunk's observation to its first executed action (the delay the loop
    /// measured; 0 for a scripted controller).
    pub delay_ticks: f64,
    /// The arm's commanded accelerations, at chunk boundaries and overall (rad/s²).
    pub accel: deploy::Acceleration,
    /// Wall time of the trial, s.
    pub wall_s: f64,
    /// The trial's MCAP record (relative to the run folder), if written.
    pub record: Option<String>,
}

fn outcome_fields(o: Option<EpisodeOutcome>) -> (bool, Option<String>) {
    match o {
        Some(o) => (o.success == Some(true), o.failure_reason),
        None => (false, Some("no outcome".into())),
    }
}

fn scripted_trial(method: &Method, policy: Scripted, c: Condition, env: EnvConfig) -> Result<TrialRow, EvalError> {
    let t = Instant::now();
    let r = sim::trial::run_trial_headless(c.task, policy, c.seed, env)?;
    Ok(TrialRow {
        method: method.name.clone(),
        task: c.task.name().into(),
        trial: c.trial,
        seed: c.seed,
        success: r.outcome.is_ok(),
        failure_reason: r.outcome.err().map(|f| f.name().to_string()),
        ticks: u64::from(r.frames),
        interventions: BTreeMap::new(),
        chunks: 0,
        touch_replans: 0,
        latency: LatencyStats::default(),
        delay_ticks: 0.0,
        accel: deploy::Acceleration::default(),
        wall_s: t.elapsed().as_secs_f64(),
        record: None,
    })
}

/// Runs one learned-policy trial of `c` on the simulator, recording it under `out_dir` as
/// `cfg.record` says.
pub fn policy_trial<P: ChunkPolicy + 'static>(
    method: &str,
    runtime: P,
    c: Condition,
    cfg: &EvalConfig,
) -> Result<(TrialRow, P), EvalError> {
    let mut robot = SimRobot::new(c.task, c.seed, cfg.env);
    let meta = sim::demos::episode_meta(c.task, c.seed);
    robot_trial(method, runtime, &mut robot, meta, c.trial, cfg)
}

/// Runs one trial of `runtime` on any robot (the simulator, the Piper): the loop with its
/// safety layer, the MCAP record, the row. `meta` names the task, prompt and seed.
pub fn robot_trial<P: ChunkPolicy + 'static>(
    method: &str,
    runtime: P,
    robot: &mut dyn tactile_io::robot::Robot,
    meta: tactile_io::payload::EpisodeMeta,
    trial: u32,
    cfg: &EvalConfig,
) -> Result<(TrialRow, P), EvalError> {
    let t = Instant::now();
    let loop_config = LoopConfig { seed: meta.seed, ..cfg.loop_config.for_policy(&runtime) };
    let rel = record_rel(method, &meta.task, trial);
    let path = cfg.out_dir.join(&rel);
    let mut recorder = match cfg.record {
        RecordMode::None => None,
        _ => {
            let mounts = sim::rig::Rig::camera_mounts(cfg.env.framing);
            let config = tactile_io::episode::WriterConfig { mounts, ..Default::default() };
            Some(TrialRecorder::create_with(&path, meta.clone(), &config)?)
        }
    };
    let sink: &mut dyn TickSink = match recorder.as_mut() {
        Some(r) => r,
        None => &mut NoSink,
    };
    let (report, runtime) = run_loop(robot, runtime, &meta.prompt, &loop_config, sink)?;
    let outcome = report.outcome.clone();
    let (success, failure_reason) = outcome_fields(outcome.clone());
    let mut record = None;
    if let Some(r) = recorder {
        r.finish(&outcome.unwrap_or_default())?;
        if cfg.record == RecordMode::Failures && success {
            std::fs::remove_file(&path).map_err(|source| EvalError::Io { path: path.clone(), source })?;
        } else {
            record = Some(rel);
        }
    }
    let latencies: Vec<f64> = report.chunks.iter().map(|c| c.latency_s).collect();
    let row = TrialRow {
        method: method.into(),
        task: meta.task.clone(),
        trial,
        seed: meta.seed,
        success,
        failure_reason,
        ticks: report.ticks,
        interventions: report.counts.iter().map(|(k, v)| (k.to_string(), *v)).collect(),
        chunks: report.chunks.len() as u64,
        touch_replans: report.touch_replans,
        latency: LatencyStats::of(&latencies),
        delay_ticks: match report.chunks.len() {
            0 => 0.0,
            n => report.chunks.iter().map(|c| c.delay_ticks() as f64).sum::<f64>() / n as f64,
        },
        accel: report.acceleration(loop_config.period_s()),
        wall_s: t.elapsed().as_secs_f64(),
        record,
    };
    Ok((row, runtime))
}

/// Runs every method on every condition; `progress(done, total, row)` is called after each
/// trial. Rows come back in (method, task, trial) order whatever the thread count.
pub fn run_trials(
    cfg: &EvalConfig,
    device: &Device,
    progress: &(dyn Fn(usize, usize, &TrialRow) + Sync),
) -> Result<Vec<TrialRow>, EvalError> {
    let conds = condition_set(cfg.conditions, &cfg.tasks, cfg.trials, cfg.seed);
    let jobs: Vec<(usize, Condition)> =
        (0..cfg.methods.len()).flat_map(|m| conds.iter().map(move |c| (m, *c))).collect();
    let threads =
        if cfg.threads == 0 { std::thread::available_parallelism().map_or(1, |n| n.get()) } else { cfg.threads };
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let rows: Mutex<Vec<Option<TrialRow>>> = Mutex::new(vec![None; jobs.len()]);
    let first_error: Mutex<Option<EvalError>> = Mutex::new(None);
    std::thread::scope(|s| {
        for _ in 0..threads.min(jobs.len()).max(1) {
            s.spawn(|| {
                let pool = match rayon::ThreadPoolBuilder::new().num_threads(1).build() {
                    Ok(p) => p,
                    Err(e) => {
                        *first_error.lock().unwrap_or_else(|p| p.into_inner()) = Some(EvalError::Pool(e));
                        return;
                    }
                };
                let mut runtimes: BTreeMap<usize, LoadedPolicy> = BTreeMap::new();
                loop {
                    if first_error.lock().unwrap_or_else(|p| p.into_inner()).is_some() {
                        return;
                    }
                    let i = next.fetch_add(1, Ordering::SeqCst);
                    let Some(&(m, c)) = jobs.get(i) else { return };
                    let method = &cfg.methods[m];
                    let result = pool.install(|| match &method.source {
                        MethodSource::Scripted(p) => scripted_trial(method, *p, c, cfg.env),
                        MethodSource::Checkpoint(path) => {
                            let rt = match runtimes.remove(&m) {
                                Some(rt) => rt,
                                None => LoadedPolicy::load(path, device, cfg.runtime.clone())?,
                            };
                            let (row, rt) = policy_trial(&method.name, rt, c, cfg)?;
                            runtimes.insert(m, rt);
                            Ok(row)
                        }
                    });
                    match result {
                        Ok(row) => {
                            let n = done.fetch_add(1, Ordering::SeqCst) + 1;
                            progress(n, jobs.len(), &row);
                            rows.lock().unwrap_or_else(|p| p.into_inner())[i] = Some(row);
                        }
                        Err(e) => {
                            let mut slot = first_error.lock().unwrap_or_else(|p| p.into_inner());
                            if slot.is_none() {
                                *slot = Some(e);
                            }
                            return;
                        }
                    }
                }
            });
        }
    });
    if let Some(e) = first_error.into_inner().unwrap_or_else(|p| p.into_inner()) {
        return Err(e);
    }
    Ok(rows.into_inner().unwrap_or_else(|p| p.into_inner()).into_iter().flatten().collect())
}

/// Where a method's trial record goes, relative to the run folder.
pub fn record_rel(method: &str, task: &str, trial: u32) -> String {
    format!("trials/{method}/{task}_{trial:03}.mcap")
}
