//! The receding-horizon control loop (paper, "Action/State Representation and Chunked Inference"): observe, infer a chunk, execute its first
//! `n_action_steps` actions at the control rate, repeat; the safety layer between policy and
//! robot; the watchdog that holds position when a chunk is late or a sensor stream stalls.
//!
//! Two pacings share every rule:
//! - [`Pacing::RealTime`]: ticks follow the wall clock, inference runs on its own thread, and a
//!   chunk that is not back by the tick that needs it means holding; when it arrives, the
//!   actions whose ticks have passed are skipped (latency compensation).
//! - [`Pacing::Virtual`]: for simulated trials. The world waits while the policy computes, so
//!   outcomes do not depend on the machine; an inference call slower than `deadline_s` (when
//!   set) is charged to the world as the ticks it would have taken, held exactly as in real time.

use std::sync::mpsc;
use std::thread;
use std::time::{Duration, Instant};

use serde::Serialize;
use tactile_io::payload::{Action, EpisodeOutcome, Observation};
use tactile_io::robot::{Robot, RobotError, RobotObservation};

use crate::DeployError;
use crate::runtime::{Chunk, PolicyRuntime, Sampler, TactilePrediction};
use crate::safety::{Counts, Intervention, InterventionKind, SafetyConfig, SafetyLayer};

/// What the loop asks of a policy: the [`PolicyRuntime`], a scripted controller, a fault
/// injector around either.
pub trait ChunkPolicy: Send {
    /// Starts an episode.
    fn reset(&mut self, prompt: &str) -> Result<(), DeployError>;
    /// Sees the observation of every tick (for its rolling history).
    fn observe(&mut self, obs: &Observation) -> Result<(), DeployError>;
    /// The chunk for `obs`, its first action for `obs`'s tick; `seed` fixes its noise.
    fn infer(&mut self, obs: &Observation, seed: u64) -> Result<Chunk, DeployError>;
}

impl ChunkPolicy for PolicyRuntime {
    fn reset(&mut self, prompt: &str) -> Result<(), DeployError> {
        PolicyRuntime::reset(self, prompt)
    }

    fn observe(&mut self, obs: &Observation) -> Result<(), DeployError> {
        PolicyRuntime::observe(self, obs)
    }

    fn infer(&mut self, obs: &Observation, seed: u64) -> Result<Chunk, DeployError> {
        PolicyRuntime::infer(self, obs, seed)
    }
}

/// How ticks relate to time.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Pacing {
    /// Ticks follow the wall clock; inference runs on its own thread.
    RealTime,
    /// The world waits for the policy (simulation); see the module docs.
    Virtual,
}

/// Knobs of the loop.
#[derive(Clone, Debug, PartialEq)]
pub struct LoopConfig {
    /// Control rate, Hz (30).
    pub rate_hz: f64,
    /// Actions executed per chunk before the next inference (default = H = 32).
    pub n_action_steps: usize,
    /// Pacing.
    pub pacing: Pacing,
    /// Longest an inference call may take before the chunk counts as late, s. Real time:
    /// `None` means one control period. Virtual: `None` means the world always waits.
    pub deadline_s: Option<f64>,
    /// A stream whose newest sample is older than this is stalled, s.
    pub stall_timeout_s: f64,
    /// Stop after this many ticks if the robot has not ended the episode.
    pub max_ticks: u64,
    /// Seed of the chunks' sampler noise (chunk `k` uses a hash of this and `k`).
    pub seed: u64,
    /// Consecutive failed inference calls before the loop gives up.
    pub max_policy_errors: u32,
    /// Replan before the chunk's `n_action_steps` have run when the touch changes (`None`: the
    /// paper's loop, a new chunk only after `n_action_steps`).
    pub touch_replan: Option<TouchReplan>,
    /// Temporal ensembling (ACT, Zhao et al. 2023): each tick's command is the weighted mean of
    /// the action every live chunk planned for that tick, the oldest weighted 1 and the `i`-th
    /// newer `exp(-k i)` (ACT's `k` = 0.01); a chunk lives until its last action's tick, so with
    /// `n_action_steps` below the chunk's length consecutive chunks overlap. `None`: each tick
    /// runs the newest chunk's action alone (the paper's loop).
    pub temporal_ensemble: Option<f32>,
}

/// Touch-triggered replanning: the running chunk is cut short, and the next one inferred, as
/// soon as either sensor's resultant force has moved by more than `force_delta_n` from what it
/// was in the observation the chunk was planned from, once at least `min_steps` of its actions
/// have run. A chunk planned before a contact began (or ended, or a grip or a board force
/// changed) stops there, instead of running blind for the rest of its `n_action_steps`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct TouchReplan {
    /// Change of either sensor's resultant force vector (its L2 norm, N) that cuts the chunk.
    pub force_delta_n: f32,
    /// Actions of a chunk that always run before a cut (at least 1).
    pub min_steps: usize,
}

impl TouchReplan {
    /// Whether the touch in `now` has moved from `reference` (the planning observation's
    /// per-sensor forces, [`sensor_forces`]) by more than the threshold.
    pub fn fires(&self, reference: &[[f32; 3]; 2], now: &[[f32; 3]; 2]) -> bool {
        reference.iter().zip(now).any(|(a, b)| {
            let d2: f32 = a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum();
            d2.sqrt() > self.force_delta_n
        })
    }
}

/// Each sensor's resultant force `(Fx, Fy, Fz)`, N, left first.
pub fn sensor_forces(obs: &Observation) -> [[f32; 3]; 2] {
    obs.tactile.sensors().each_ref().map(|s| {
        let w = s.wrench.values();
        [w[0], w[1], w[2]]
    })
}

impl Default for LoopConfig {
    fn default() -> Self {
        Self {
            rate_hz: 30.0,
            n_action_steps: 32,
            pacing: Pacing::Virtual,
            deadline_s: None,
            stall_timeout_s: 0.1,
            max_ticks: 100_000,
            seed: 0,
            max_policy_errors: 30,
            touch_replan: None,
            temporal_ensemble: None,
        }
    }
}

impl LoopConfig {
    /// The control period, s.
    pub fn period_s(&self) -> f64 {
        1.0 / self.rate_hz
    }
}

/// One inference call as the loop saw it.
#[derive(Clone, Debug, Serialize)]
pub struct ChunkRecord {
    /// Tick whose observation it used.
    pub requested_tick: u64,
    /// Tick from which its actions were executed.
    pub adopted_tick: u64,
    /// Sampler.
    pub sampler: Sampler,
    /// Latency of the call (wall clock), s.
    pub latency_s: f64,
    /// The predicted tactile future, when the policy made one.
    pub prediction: Option<TactilePrediction>,
}

/// What one tick did, handed to a [`TickSink`].
pub struct TickRecord<'a> {
    /// The tick.
    pub tick: u64,
    /// The observation.
    pub observation: &'a RobotObservation,
    /// The command sent.
    pub command: &'a Action,
    /// Interventions of this tick.
    pub interventions: &'a [Intervention],
    /// A chunk adopted this tick.
    pub chunk: Option<&'a ChunkRecord>,
}

/// Receives every tick (the trial recorder; tests).
pub trait TickSink {
    /// One tick.
    fn tick(&mut self, record: &TickRecord<'_>) -> Result<(), DeployError>;
}

/// A sink that keeps nothing.
pub struct NoSink;

impl TickSink for NoSink {
    fn tick(&mut self, _: &TickRecord<'_>) -> Result<(), DeployError> {
        Ok(())
    }
}

/// What a finished loop reports.
#[derive(Clone, Debug)]
pub struct LoopReport {
    /// Ticks executed.
    pub ticks: u64,
    /// The robot's outcome, if it ended the episode.
    pub outcome: Option<EpisodeOutcome>,
    /// Interventions by kind.
    pub counts: Counts,
    /// Every intervention.
    pub interventions: Vec<Intervention>,
    /// Every inference call.
    pub chunks: Vec<ChunkRecord>,
    /// Every command sent, in tick order.
    pub commands: Vec<Action>,
    /// Chunks cut short by [`LoopConfig::touch_replan`].
    pub touch_replans: u64,
}

enum Request {
    Observe(Observation),
    Infer { obs: Observation, seed: u64, tick: u64 },
}

struct Answer {
    tick: u64,
    result: Result<Chunk, DeployError>,
    latency_s: f64,
}

/// What the inference thread sends back.
enum Reply {
    /// A finished inference call.
    Chunk(Answer),
    /// An observation the policy could not take into its history: the loop stops, as it does
    /// inline, rather than run on with a gap in the tactile history.
    ObserveFailed(DeployError),
}

/// Where inference runs: inline with a modelled delay (virtual) or on a thread (real time).
enum Worker<P: ChunkPolicy> {
    Inline { policy: P, ready: Option<(u64, Answer)> },
    Threaded { tx: mpsc::Sender<Request>, rx: mpsc::Receiver<Reply>, handle: thread::JoinHandle<P> },
}

fn chunk_seed(seed: u64, k: u64) -> u64 {
    checkpoint::fnv64(&[seed.to_le_bytes(), k.to_le_bytes()].concat())
}

struct Plan {
    actions: Vec<Action>,
    start_tick: u64,
    /// The touch it was planned from ([`sensor_forces`]).
    forces: [[f32; 3]; 2],
}

/// Drives `robot` with `policy` until the robot ends the episode (or `max_ticks`). The policy
/// is reset with `prompt` first. Returns the policy (it may be reused for the next trial).
pub fn run_loop<P: ChunkPolicy + 'static>(
    robot: &mut dyn Robot,
    mut policy: P,
    prompt: &str,
    config: &LoopConfig,
    sink: &mut dyn TickSink,
) -> Result<(LoopReport, P), DeployError> {
    policy.reset(prompt)?;
    let period = config.period_s();
    let n_steps = config.n_action_steps.max(1);
    let mut safety =
        SafetyLayer::new(SafetyConfig { limits: robot.limits(), max_speed: robot.max_speed(), dt_s: period });
    let mut worker = match config.pacing {
        Pacing::Virtual => Worker::Inline { policy, ready: None },
        Pacing::RealTime => {
            let (tx, req_rx) = mpsc::channel::<Request>();
            let (ans_tx, rx) = mpsc::channel::<Reply>();
            let handle = thread::spawn(move || {
                for req in req_rx {
                    let reply = match req {
                        Request::Observe(obs) => match policy.observe(&obs) {
                            Ok(()) => continue,
                            Err(e) => Reply::ObserveFailed(e),
                        },
                        Request::Infer { obs, seed, tick } => {
                            let t = Instant::now();
                            let result = policy.infer(&obs, seed);
                            Reply::Chunk(Answer { tick, result, latency_s: t.elapsed().as_secs_f64() })
                        }
                    };
                    if ans_tx.send(reply).is_err() {
                        break;
                    }
                }
                policy
            });
            Worker::Threaded { tx, rx, handle }
        }
    };
    let deadline = config.deadline_s;
    let mut plan: Option<Plan> = None;
    // Earlier chunks still covering ticks ahead (temporal ensembling only), oldest first.
    let mut older: Vec<Plan> = Vec::new();
    let mut pending: Option<u64> = None;
    // The touch of the observation the pending request was made from.
    let mut pending_forces = [[0.0f32; 3]; 2];
    let mut n_chunks = 0u64;
    let mut policy_errors = 0u32;
    let mut report = LoopReport {
        ticks: 0,
        outcome: None,
        counts: Counts::new(),
        interventions: Vec::new(),
        chunks: Vec::new(),
        commands: Vec::new(),
        touch_replans: 0,
    };
    let started = Instant::now();
    let mut failure: Option<DeployError> = None;
    // A chunk that came back while the thread's replies were checked for observe failures.
    let mut arrived: Option<Answer> = None;
    for tick in 0..config.max_ticks {
        if config.pacing == Pacing::RealTime {
            let due = started + Duration::from_secs_f64(tick as f64 * period);
            if let Some(wait) = due.checked_duration_since(Instant::now()) {
                thread::sleep(wait);
            }
        }
        let ro = match robot.observe() {
            Ok(o) => o,
            Err(e) => {
                failure = Some(fatal(robot, e));
                break;
            }
        };
        let first_log = safety.log().len();
        let stale: Vec<&str> = ro
            .stamps
            .named()
            .into_iter()
            .filter(|(_, t)| ro.obs.time.secs() - t.secs() > config.stall_timeout_s + 1e-9)
            .map(|(name, _)| name)
            .collect();
        let stalled = !stale.is_empty();
        if !stalled {
            let r = match &mut worker {
                Worker::Inline { policy, .. } => policy.observe(&ro.obs),
                Worker::Threaded { tx, .. } => {
                    tx.send(Request::Observe(ro.obs.clone())).map_err(|_| DeployError::WorkerGone)
                }
            };
            if let Err(e) = r {
                failure = Some(e);
                break;
            }
        } else {
            // Whatever was planned from before the stall is stale too.
            plan = None;
            older.clear();
        }

        // A new chunk is due when the plan has run its n_action_steps (or there is none).
        let mut exhausted = plan.as_ref().is_none_or(|p| tick - p.start_tick >= n_steps as u64);
        if !exhausted
            && !stalled
            && let (Some(trigger), Some(p)) = (config.touch_replan, plan.as_ref())
            && tick - p.start_tick >= trigger.min_steps.max(1) as u64
            && trigger.fires(&p.forces, &sensor_forces(&ro.obs))
        {
            exhausted = true;
            report.touch_replans += 1;
        }
        if exhausted
            && let Some(p) = plan.take()
            && config.temporal_ensemble.is_some()
        {
            older.push(p);
        }
        older.retain(|p| ((tick - p.start_tick) as usize) < p.actions.len());
        if exhausted && pending.is_none() && !stalled {
            let seed = chunk_seed(config.seed, n_chunks);
            n_chunks += 1;
            pending = Some(tick);
            pending_forces = sensor_forces(&ro.obs);
            match &mut worker {
                Worker::Inline { policy, ready } => {
                    let t = Instant::now();
                    let result = policy.infer(&ro.obs, seed);
                    let latency_s = t.elapsed().as_secs_f64();
                    let late = match deadline {
                        Some(d) if latency_s > d => ((latency_s / period).ceil() as u64).saturating_sub(1).max(1),
                        _ => 0,
                    };
                    *ready = Some((tick + late, Answer { tick, result, latency_s }));
                }
                Worker::Threaded { tx, .. } => {
                    if tx.send(Request::Infer { obs: ro.obs.clone(), seed, tick }).is_err() {
                        failure = Some(DeployError::WorkerGone);
                        break;
                    }
                }
            }
        }
        // An observation the inference thread could not take stops the loop at once.
        if let Worker::Threaded { rx, .. } = &worker
            && arrived.is_none()
        {
            match receive(rx, None) {
                Ok(a) => arrived = a,
                Err(e) => {
                    failure = Some(e);
                    break;
                }
            }
        }
        // Collect a finished chunk.
        let mut adopted: Option<ChunkRecord> = None;
        let mut held: Option<Action> = None;
        if let Some(req_tick) = pending {
            let answer = match &mut worker {
                Worker::Inline { ready, .. } => match ready {
                    Some((at, _)) if *at <= tick => ready.take().map(|(_, a)| a),
                    _ => None,
                },
                Worker::Threaded { rx, .. } if arrived.is_none() => {
                    let wait = if req_tick == tick {
                        let budget = deadline.unwrap_or(period);
                        let due = started + Duration::from_secs_f64(tick as f64 * period + budget);
                        due.saturating_duration_since(Instant::now())
                    } else {
                        Duration::ZERO
                    };
                    match receive(rx, Some(wait)) {
                        Ok(a) => a,
                        Err(e) => {
                            failure = Some(e);
                            break;
                        }
                    }
                }
                Worker::Threaded { .. } => arrived.take(),
            };
            if let Some(answer) = answer {
                pending = None;
                match answer.result {
                    Ok(chunk) => {
                        policy_errors = 0;
                        let record = ChunkRecord {
                            requested_tick: answer.tick,
                            adopted_tick: tick,
                            sampler: chunk.sampler,
                            latency_s: answer.latency_s,
                            prediction: chunk.prediction.clone(),
                        };
                        // A chunk computed from before a stall began is dropped.
                        if !stalled {
                            plan =
                                Some(Plan { actions: chunk.actions, start_tick: answer.tick, forces: pending_forces });
                        }
                        adopted = Some(record);
                    }
                    Err(e) => {
                        policy_errors += 1;
                        held = Some(safety.hold(tick, InterventionKind::PolicyError, e.to_string(), &ro.obs.joints));
                        if policy_errors >= config.max_policy_errors {
                            failure = Some(e);
                        }
                    }
                }
            }
        }
        if failure.is_some() {
            break;
        }
        let measured = &ro.obs.joints;
        let command = if let Some(hold) = held {
            hold
        } else if stalled {
            safety.hold(tick, InterventionKind::SensorStall, format!("stale: {}", stale.join(", ")), measured)
        } else {
            let index = plan.as_ref().map(|p| (tick - p.start_tick) as usize);
            match (plan.as_ref(), index) {
                (Some(p), Some(i)) if i < p.actions.len().min(n_steps) => match config.temporal_ensemble {
                    Some(k) => safety.filter(tick, &ensemble(&older, p, tick, k), measured),
                    None => safety.filter(tick, &p.actions[i], measured),
                },
                _ => safety.hold(tick, InterventionKind::LateChunk, "no action ready".into(), measured),
            }
        };
        if let Err(e) = robot.command(&command) {
            failure = Some(fatal(robot, e));
            break;
        }
        report.commands.push(command);
        report.ticks = tick + 1;
        let tick_log = &safety.log()[first_log..];
        let recorded = sink.tick(&TickRecord {
            tick,
            observation: &ro,
            command: &command,
            interventions: tick_log,
            chunk: adopted.as_ref(),
        });
        if let Err(e) = recorded {
            // The command of this tick went out; the arm holds it (below), the thread is joined.
            failure = Some(e);
            break;
        }
        if let Some(r) = adopted {
            report.chunks.push(r);
        }
        if let Some(outcome) = robot.outcome() {
            report.outcome = Some(outcome);
            break;
        }
    }
    // Stopping on a failure that is not the robot's own (the policy, its thread, the sink):
    // the arm is sent its last command once more, so it holds where it is, not where a chunk
    // was heading. A robot failure was already answered by `fatal`.
    if let Some(e) = &failure
        && !matches!(e, DeployError::Robot(_))
        && let Some(last) = report.commands.last()
    {
        // Best effort: the failure that stopped the loop is the one to report.
        let _ = robot.command(last);
    }
    let policy = match worker {
        Worker::Inline { policy, .. } => Ok(policy),
        Worker::Threaded { tx, rx, handle } => {
            drop(tx);
            drop(rx);
            handle.join().map_err(|_| DeployError::WorkerGone)
        }
    };
    if let Some(e) = failure {
        return Err(e);
    }
    let policy = policy?;
    report.counts = safety.counts();
    report.interventions = safety.log().to_vec();
    Ok((report, policy))
}

/// Temporal ensembling's command for `tick`: the mean of what `older` (oldest first) and
/// `newest` planned for it, weighted `exp(-k i)` from the oldest (`i` = 0) on.
fn ensemble(older: &[Plan], newest: &Plan, tick: u64, k: f32) -> Action {
    let mut sum = [0.0f64; tactile_io::payload::N_JOINTS];
    let mut total = 0.0f64;
    let live =
        older.iter().chain(std::iter::once(newest)).filter_map(|p| p.actions.get((tick - p.start_tick) as usize));
    for (i, a) in live.enumerate() {
        let w = f64::from(-k * i as f32).exp();
        for (s, v) in sum.iter_mut().zip(a.target()) {
            *s += w * f64::from(v);
        }
        total += w;
    }
    let mean = sum.map(|s| (s / total) as f32);
    // A mean of finite targets is finite, and so a valid action.
    Action::new(&mean).unwrap_or_else(|e| unreachable!("the mean of valid actions: {e}"))
}

/// The inference thread's next reply: waiting up to `wait` (`None`: not at all). A chunk, or
/// nothing yet; an observe failure it reports, or a thread that is gone, is the error.
fn receive(rx: &mpsc::Receiver<Reply>, wait: Option<Duration>) -> Result<Option<Answer>, DeployError> {
    let reply = match wait {
        None => rx.try_recv().map_err(|e| matches!(e, mpsc::TryRecvError::Disconnected)),
        Some(w) => rx.recv_timeout(w).map_err(|e| matches!(e, mpsc::RecvTimeoutError::Disconnected)),
    };
    match reply {
        Ok(Reply::Chunk(a)) => Ok(Some(a)),
        Ok(Reply::ObserveFailed(e)) => Err(e),
        Err(false) => Ok(None),
        Err(true) => Err(DeployError::WorkerGone),
    }
}

fn fatal(robot: &mut dyn Robot, e: RobotError) -> DeployError {
    if matches!(e, RobotError::Fatal { .. }) {
        // Best effort: the error that stopped us is the one to report.
        let _ = robot.emergency_stop();
    }
    DeployError::Robot(e)
}
