//! The receding-horizon control loop (paper, "Action/State Representation and Chunked Inference"): observe, infer a chunk, execute its first
//! `n_action_steps` actions at the control rate, repeat; the safety layer between policy and
//! robot; the watchdog that holds position when a chunk is late or a sensor stream stalls.
//!
//! Two pacings share every rule:
//! - [`Pacing::RealTime`]: ticks follow the wall clock, inference runs on its own thread, and a
//!   chunk that is not back by the tick that needs it means holding (synchronous inference) or
//!   running on with the current chunk (asynchronous); when it arrives, the actions whose ticks
//!   have passed are skipped (latency compensation).
//! - [`Pacing::Virtual`]: for simulated trials. The world waits while the policy computes, so
//!   outcomes do not depend on the machine; an inference call slower than `deadline_s` (when
//!   set) is charged to the world as the ticks it would have taken, and an injected delay
//!   ([`LoopConfig::inference_delay`]) makes latency measurable without a slow machine.
//!
//! How chunks follow each other is the [`Strategy`]: the paper's synchronous loop, naive
//! asynchronous inference, temporal ensembling, or real-time chunking ([`crate::rtc`]).
//!
//! The loop is a tick state machine ([`run_loop`] drives a `Control` value): each tick runs the
//! phases pace, observe, watchdog, chunk bookkeeping, request, collect, command and record, one
//! method each, so each rule of `docs/deployment.md` lives in one place.

use std::collections::VecDeque;
use std::sync::mpsc;
use std::thread;
use std::time::{Duration, Instant};

use serde::Serialize;
use tactile_io::payload::{Action, EpisodeOutcome, N_JOINTS, Observation};
use tactile_io::robot::{Robot, RobotError, RobotObservation};

use crate::DeployError;
use crate::rtc::{ChunkGuide, RtcConfig};
use crate::runtime::{Chunk, PolicyRuntime, Sampler, TactilePrediction};
use crate::safety::{Counts, Intervention, InterventionKind, SafetyConfig, SafetyLayer};

/// One inference request: the seed of its noise and, under real-time chunking, the guidance
/// toward the running chunk.
#[derive(Clone, Debug, PartialEq)]
pub struct ChunkRequest {
    /// Fixes the sampler's noise.
    pub seed: u64,
    /// RTC's frozen prefix and soft guidance ([`ChunkGuide`]); `None`: unguided.
    pub guide: Option<ChunkGuide>,
}

impl ChunkRequest {
    /// An unguided request.
    pub fn seeded(seed: u64) -> Self {
        Self { seed, guide: None }
    }
}

/// What the loop asks of a policy: the [`PolicyRuntime`], a scripted controller, a fault
/// injector around either.
pub trait ChunkPolicy: Send {
    /// Starts an episode.
    fn reset(&mut self, prompt: &str) -> Result<(), DeployError>;
    /// Sees the observation of every tick (for its rolling history).
    fn observe(&mut self, obs: &Observation) -> Result<(), DeployError>;
    /// The chunk for `obs`, its first action for `obs`'s tick.
    fn infer(&mut self, obs: &Observation, request: &ChunkRequest) -> Result<Chunk, DeployError>;
    /// Whether [`ChunkPolicy::infer`] follows a request's guide (a flow-matching sampler); the
    /// loop refuses [`Strategy::Rtc`] for a policy that would ignore it.
    fn guidable(&self) -> bool {
        false
    }
    /// Whether its chunks carry a fast level ([`Chunk::fast`]) that computes each tick's action
    /// from the newest observation (RDP); the loop then runs only the newest chunk, under
    /// `sync` or `async`.
    fn fast_level(&self) -> bool {
        false
    }
    /// The replanning interval the policy was built for, in control ticks (RDP: 16), which
    /// replaces the loop's `n_action_steps`; `None`: the loop's.
    fn action_steps(&self) -> Option<usize> {
        None
    }
}

/// A chunk's fast level: the action for its step `index` (0 = the tick of the observation it
/// was planned from), computed on the control thread from `obs`, the newest observation
/// (RDP's tactile-conditioned decoder). `None`: the chunk has no action for that step.
pub trait FastLevel: Send {
    /// The step's action.
    fn act(&mut self, index: usize, obs: &Observation) -> Result<Option<Action>, DeployError>;
    /// A copy (chunks are cloned).
    fn box_clone(&self) -> Box<dyn FastLevel>;
}

impl Clone for Box<dyn FastLevel> {
    fn clone(&self) -> Self {
        self.box_clone()
    }
}

impl std::fmt::Debug for dyn FastLevel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("FastLevel")
    }
}

impl ChunkPolicy for PolicyRuntime {
    fn reset(&mut self, prompt: &str) -> Result<(), DeployError> {
        PolicyRuntime::reset(self, prompt)
    }

    fn observe(&mut self, obs: &Observation) -> Result<(), DeployError> {
        PolicyRuntime::observe(self, obs)
    }

    fn infer(&mut self, obs: &Observation, request: &ChunkRequest) -> Result<Chunk, DeployError> {
        PolicyRuntime::infer_guided(self, obs, request.seed, request.guide.as_ref())
    }

    fn guidable(&self) -> bool {
        true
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

/// How one chunk follows the next. In every strategy the next chunk is requested once the
/// current one has run `n_action_steps` actions (or a touch cut it short); they differ in what
/// runs while it is computed and how it takes over. With no delay, `Sync`, `Async` and `Rtc`
/// with its guidance off run the same commands, and `Ensemble` those of the synchronous loop
/// with ensembling.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
#[serde(rename_all = "snake_case", tag = "strategy")]
pub enum Strategy {
    /// The paper's loop: hold position while the next chunk is computed, then run its action
    /// for the current tick on.
    Sync,
    /// Naive asynchronous inference: the current chunk keeps running while the next is
    /// computed (holding only if it runs out), and the new chunk replaces it on arrival, from
    /// its action for that tick.
    Async,
    /// Asynchronous inference with temporal ensembling (ACT, Zhao et al. 2023): each tick's
    /// command is the weighted mean of the action every live chunk planned for that tick, the
    /// oldest weighted 1 and the `i`-th newer `exp(-k i)` (ACT's `k` = 0.01); a chunk lives
    /// until its last action's tick.
    Ensemble {
        /// The weight exponent (negative: the newer chunks weigh more).
        k: f32,
    },
    /// Asynchronous inference with real-time chunking: the next chunk is sampled with its
    /// first `d` actions frozen to the running chunk's (`d` the largest delay observed over
    /// the last [`RtcConfig::delay_window`] chunks) and soft guidance toward the rest of it.
    Rtc(RtcConfig),
}

impl Strategy {
    /// Report name: `sync`, `async`, `ensemble`, `rtc`.
    pub fn name(&self) -> &'static str {
        match self {
            Strategy::Sync => "sync",
            Strategy::Async => "async",
            Strategy::Ensemble { .. } => "ensemble",
            Strategy::Rtc(_) => "rtc",
        }
    }

    fn asynchronous(&self) -> bool {
        !matches!(self, Strategy::Sync)
    }
}

/// An inference delay injected into the loop, in control ticks: a chunk requested at tick `t`
/// is adopted no earlier than tick `t + d` (on top of any compute time charged to the world).
/// The effect of latency, measurable on any machine.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum InferenceDelay {
    /// Every chunk `d` ticks.
    Fixed(u64),
    /// Each chunk a delay drawn uniformly from `min..=max` (seeded by the loop's seed and the
    /// chunk's index).
    Uniform {
        /// Shortest.
        min: u64,
        /// Longest.
        max: u64,
    },
}

impl InferenceDelay {
    /// The delay of chunk `k` under loop seed `seed`.
    pub fn ticks(&self, seed: u64, k: u64) -> u64 {
        match *self {
            InferenceDelay::Fixed(d) => d,
            InferenceDelay::Uniform { min, max } => {
                let span = max.saturating_sub(min) + 1;
                min + chunk_seed(seed ^ 0x6465_6c61_7973, k) % span
            }
        }
    }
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
    /// How chunks follow each other (default: the paper's synchronous loop).
    pub strategy: Strategy,
    /// An inference delay injected into every chunk (`None`: only the real one).
    pub inference_delay: Option<InferenceDelay>,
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
            strategy: Strategy::Sync,
            inference_delay: None,
        }
    }
}

impl LoopConfig {
    /// These settings as `policy` runs them: a slow-fast policy (RDP) executes its newest
    /// chunk only (RDP's `'new'` ensemble), so the averaging and guiding strategies become
    /// asynchronous inference for it; any other policy keeps them.
    pub fn for_policy(&self, policy: &dyn ChunkPolicy) -> Self {
        let mut c = self.clone();
        if policy.fast_level() && matches!(c.strategy, Strategy::Ensemble { .. } | Strategy::Rtc(_)) {
            c.strategy = Strategy::Async;
        }
        c
    }

    /// The control period, s.
    pub fn period_s(&self) -> f64 {
        1.0 / self.rate_hz
    }

    /// Whether the settings can run `policy` (a guided strategy needs a policy that follows
    /// guidance; the numbers must be usable).
    fn check(&self, policy: &dyn ChunkPolicy) -> Result<(), DeployError> {
        let bad = |detail: String| Err(DeployError::Config(detail));
        if !(self.rate_hz.is_finite() && self.rate_hz > 0.0) {
            return bad(format!("rate_hz {}: expected a finite rate above 0", self.rate_hz));
        }
        match self.strategy {
            Strategy::Ensemble { k } if !k.is_finite() => bad(format!("temporal ensembling k {k}: not finite")),
            Strategy::Rtc(rtc) if !(rtc.max_guidance.is_finite() && rtc.max_guidance >= 0.0) => {
                bad(format!("RTC max_guidance {}: expected a finite number, at least 0", rtc.max_guidance))
            }
            Strategy::Ensemble { .. } | Strategy::Rtc(_) if policy.fast_level() => {
                bad("this policy decodes every tick from its newest chunk (RDP's fast level): run it under the sync or async strategy".into())
            }
            Strategy::Rtc(_) if !policy.guidable() => {
                bad("real-time chunking needs a policy whose sampler follows guidance (a flow-matching policy); \
                 this one would ignore it"
                    .into())
            }
            _ => match self.inference_delay {
                Some(InferenceDelay::Uniform { min, max }) if min > max => {
                    bad(format!("inference delay {min}..={max} ticks: empty range"))
                }
                _ => Ok(()),
            },
        }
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
    /// Actions frozen to the running chunk's (real-time chunking; 0 otherwise).
    pub frozen: usize,
    /// The predicted tactile future, when the policy made one.
    pub prediction: Option<TactilePrediction>,
}

impl ChunkRecord {
    /// Ticks between the observation and the chunk's first executed action: the delay the
    /// loop measured.
    pub fn delay_ticks(&self) -> u64 {
        self.adopted_tick - self.requested_tick
    }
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

/// The arm joints' commanded accelerations (second differences of the commands sent, rad/s²,
/// the paper's smoothness measure; the gripper's stroke commands are left out).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Acceleration {
    /// Mean over chunk boundaries of the largest `|Δ²a| / dt²` of any arm joint at the two
    /// ticks around the switch.
    pub boundary_mean: f64,
    /// Largest at any boundary.
    pub boundary_max: f64,
    /// Mean over every tick (largest joint per tick).
    pub mean: f64,
    /// Largest over every tick.
    pub max: f64,
}

impl LoopReport {
    /// The commanded accelerations at period `dt_s`, boundaries being the ticks where a chunk
    /// was adopted (the first excluded: nothing ran before it).
    pub fn acceleration(&self, dt_s: f64) -> Acceleration {
        let c = &self.commands;
        // The largest |Δ²| of the arm joints centred on tick t (1 <= t < len - 1).
        let at = |t: usize| -> f64 {
            let (a, b, d) = (c[t - 1].target(), c[t].target(), c[t + 1].target());
            (0..N_JOINTS - 1)
                .map(|j| (f64::from(d[j]) - 2.0 * f64::from(b[j]) + f64::from(a[j])).abs())
                .fold(0.0, f64::max)
                / (dt_s * dt_s)
        };
        let per_tick: Vec<f64> = (1..c.len().saturating_sub(1)).map(at).collect();
        let boundaries: Vec<f64> = self
            .chunks
            .iter()
            .skip(1)
            .map(|r| r.adopted_tick as usize)
            .filter(|&t| t >= 2 && t + 1 < c.len())
            .map(|t| at(t - 1).max(at(t)))
            .collect();
        let mean = |v: &[f64]| if v.is_empty() { 0.0 } else { v.iter().sum::<f64>() / v.len() as f64 };
        let max = |v: &[f64]| v.iter().copied().fold(0.0, f64::max);
        Acceleration {
            boundary_mean: mean(&boundaries),
            boundary_max: max(&boundaries),
            mean: mean(&per_tick),
            max: max(&per_tick),
        }
    }
}

enum Request {
    Observe(Observation),
    Infer { obs: Observation, request: ChunkRequest, tick: u64 },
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

/// Where inference runs: inline (virtual pacing) or on a thread (real time).
enum Worker<P: ChunkPolicy> {
    Inline { policy: P },
    Threaded { tx: mpsc::Sender<Request>, rx: mpsc::Receiver<Reply>, handle: thread::JoinHandle<P> },
}

impl<P: ChunkPolicy + 'static> Worker<P> {
    fn start(mut policy: P, pacing: Pacing) -> Self {
        match pacing {
            Pacing::Virtual => Worker::Inline { policy },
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
                            Request::Infer { obs, request, tick } => {
                                let t = Instant::now();
                                let result = policy.infer(&obs, &request);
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
        }
    }

    fn observe(&mut self, obs: &Observation) -> Result<(), DeployError> {
        match self {
            Worker::Inline { policy } => policy.observe(obs),
            Worker::Threaded { tx, .. } => tx.send(Request::Observe(obs.clone())).map_err(|_| DeployError::WorkerGone),
        }
    }

    /// Stops the thread (if any) and hands the policy back.
    fn finish(self) -> Result<P, DeployError> {
        match self {
            Worker::Inline { policy } => Ok(policy),
            Worker::Threaded { tx, rx, handle } => {
                drop(tx);
                drop(rx);
                handle.join().map_err(|_| DeployError::WorkerGone)
            }
        }
    }
}

fn chunk_seed(seed: u64, k: u64) -> u64 {
    seeding::seed(&[&seed.to_le_bytes(), &k.to_le_bytes()])
}

/// A chunk being executed.
struct Plan {
    actions: Vec<Action>,
    start_tick: u64,
    /// The touch it was planned from ([`sensor_forces`]).
    forces: [[f32; 3]; 2],
    /// Ran its `n_action_steps` (or was cut): the next chunk is due. Under synchronous
    /// inference a spent plan runs no more actions.
    spent: bool,
    /// The chunk's fast level, which computes each tick's action in place of `actions`.
    fast: Option<Box<dyn FastLevel>>,
}

impl Plan {
    fn action(&self, tick: u64) -> Option<&Action> {
        tick.checked_sub(self.start_tick).and_then(|i| self.actions.get(i as usize))
    }
}

/// The request in flight.
struct Pending {
    tick: u64,
    /// The first tick its answer may be adopted (the request's, plus any delay charged).
    release: u64,
    /// The touch of its observation.
    forces: [[f32; 3]; 2],
    /// Actions frozen by its guide.
    frozen: usize,
    /// Its answer, once back but not yet released.
    answer: Option<Answer>,
}

/// What a tick tells the driver.
enum Flow {
    Continue,
    /// The robot ended the episode.
    Done,
}

/// The loop's state between ticks.
struct Control<'c> {
    config: &'c LoopConfig,
    period: f64,
    n_steps: u64,
    started: Instant,
    safety: SafetyLayer,
    /// Live chunks, oldest first (more than one only under temporal ensembling).
    plans: Vec<Plan>,
    pending: Option<Pending>,
    /// The delays observed over the last chunks, ticks (RTC's `Q`).
    delays: VecDeque<u64>,
    n_chunks: u64,
    policy_errors: u32,
    report: LoopReport,
}

/// What the watchdog found this tick.
struct Watch {
    /// The streams older than the stall timeout.
    stale: Vec<&'static str>,
}

impl Watch {
    fn stalled(&self) -> bool {
        !self.stale.is_empty()
    }
}

impl<'c> Control<'c> {
    fn new(robot: &dyn Robot, config: &'c LoopConfig) -> Self {
        let period = config.period_s();
        Self {
            config,
            period,
            n_steps: config.n_action_steps.max(1) as u64,
            started: Instant::now(),
            safety: SafetyLayer::new(SafetyConfig {
                limits: robot.limits(),
                max_speed: robot.max_speed(),
                dt_s: period,
            }),
            plans: Vec::new(),
            pending: None,
            delays: VecDeque::new(),
            n_chunks: 0,
            policy_errors: 0,
            report: LoopReport {
                ticks: 0,
                outcome: None,
                counts: Counts::new(),
                interventions: Vec::new(),
                chunks: Vec::new(),
                commands: Vec::new(),
                touch_replans: 0,
            },
        }
    }

    /// One tick: every phase in order.
    fn tick<P: ChunkPolicy + 'static>(
        &mut self,
        tick: u64,
        robot: &mut dyn Robot,
        worker: &mut Worker<P>,
        sink: &mut dyn TickSink,
    ) -> Result<Flow, DeployError> {
        self.pace(tick);
        let ro = robot.observe().map_err(|e| fatal(robot, e))?;
        let first_log = self.safety.log().len();
        let watch = self.watchdog(&ro);
        if watch.stalled() {
            // Whatever was planned from before the stall is stale too.
            self.plans.clear();
        } else {
            worker.observe(&ro.obs)?;
        }
        let due = self.bookkeeping(tick, &ro.obs, &watch);
        if due && self.pending.is_none() && !watch.stalled() {
            self.request(tick, &ro.obs, worker)?;
        }
        self.check_thread(worker)?;
        let (adopted, held) = self.collect(tick, &ro, &watch, worker)?;
        let command = match held {
            Some(hold) => hold,
            None => self.command(tick, &ro, &watch),
        };
        robot.command(&command).map_err(|e| fatal(robot, e))?;
        self.record(tick, &ro, command, adopted, first_log, sink)?;
        Ok(match robot.outcome() {
            Some(outcome) => {
                self.report.outcome = Some(outcome);
                Flow::Done
            }
            None => Flow::Continue,
        })
    }

    /// Real time: wait for the tick's slot on the wall clock.
    fn pace(&self, tick: u64) {
        if self.config.pacing == Pacing::RealTime {
            let due = self.started + Duration::from_secs_f64(tick as f64 * self.period);
            if let Some(wait) = due.checked_duration_since(Instant::now()) {
                thread::sleep(wait);
            }
        }
    }

    /// The streams whose newest sample is older than the stall timeout.
    fn watchdog(&self, ro: &RobotObservation) -> Watch {
        let stale = ro
            .stamps
            .named()
            .into_iter()
            .filter(|(_, t)| ro.obs.time.secs() - t.secs() > self.config.stall_timeout_s + 1e-9)
            .map(|(name, _)| name)
            .collect();
        Watch { stale }
    }

    /// Marks the newest chunk spent once it ran its `n_action_steps` (or the touch cut it),
    /// retires chunks with no action left; whether a new chunk is due.
    fn bookkeeping(&mut self, tick: u64, obs: &Observation, watch: &Watch) -> bool {
        let n_steps = self.n_steps;
        let touch = self.config.touch_replan;
        let Some(newest) = self.plans.last_mut() else { return true };
        let ran = tick - newest.start_tick;
        if !newest.spent && ran >= n_steps {
            newest.spent = true;
        }
        if !newest.spent
            && !watch.stalled()
            && let Some(trigger) = touch
            && ran >= trigger.min_steps.max(1) as u64
            && trigger.fires(&newest.forces, &sensor_forces(obs))
        {
            newest.spent = true;
            self.report.touch_replans += 1;
        }
        let due = newest.spent;
        // A chunk with no action left for this tick is over (the newest stays until replaced:
        // holding is decided from it).
        let n = self.plans.len();
        let mut i = 0;
        self.plans.retain(|p| {
            i += 1;
            i == n || p.action(tick).is_some()
        });
        due
    }

    /// Requests the next chunk from the observation of `tick`.
    fn request<P: ChunkPolicy + 'static>(
        &mut self,
        tick: u64,
        obs: &Observation,
        worker: &mut Worker<P>,
    ) -> Result<(), DeployError> {
        let k = self.n_chunks;
        self.n_chunks += 1;
        let guide = self.guide(tick);
        let frozen = guide.as_ref().map_or(0, |g| g.frozen);
        let request = ChunkRequest { seed: chunk_seed(self.config.seed, k), guide };
        let injected = self.config.inference_delay.map_or(0, |d| d.ticks(self.config.seed, k));
        let mut pending = Pending { tick, release: tick + injected, forces: sensor_forces(obs), frozen, answer: None };
        match worker {
            Worker::Inline { policy } => {
                let t = Instant::now();
                let result = policy.infer(obs, &request);
                let latency_s = t.elapsed().as_secs_f64();
                // Virtual time charges a call slower than the deadline as the ticks it took.
                let late = match self.config.deadline_s {
                    Some(d) if latency_s > d => ((latency_s / self.period).ceil() as u64).saturating_sub(1).max(1),
                    _ => 0,
                };
                pending.release += late;
                pending.answer = Some(Answer { tick, result, latency_s });
            }
            Worker::Threaded { tx, .. } => {
                tx.send(Request::Infer { obs: obs.clone(), request, tick }).map_err(|_| DeployError::WorkerGone)?;
            }
        }
        self.pending = Some(pending);
        Ok(())
    }

    /// RTC's guide for a request at `tick`: the running chunk's actions from `tick` on, the
    /// largest recent delay frozen. `None` for other strategies and when nothing is running.
    fn guide(&self, tick: u64) -> Option<ChunkGuide> {
        let Strategy::Rtc(config) = self.config.strategy else { return None };
        let newest = self.plans.last()?;
        let from = (tick - newest.start_tick) as usize;
        let prefix: Vec<Action> = newest.actions.get(from..)?.to_vec();
        if prefix.is_empty() {
            return None;
        }
        let d = self.delays.iter().copied().max().unwrap_or(0) as usize;
        Some(ChunkGuide { frozen: d.min(prefix.len()), prefix, config })
    }

    /// Real time: an observation the inference thread could not take stops the loop at once;
    /// a chunk that came back is kept with its request.
    fn check_thread<P: ChunkPolicy>(&mut self, worker: &Worker<P>) -> Result<(), DeployError> {
        if let (Worker::Threaded { rx, .. }, Some(p)) = (worker, self.pending.as_mut()) {
            if p.answer.is_none() {
                p.answer = receive(rx, None)?;
            }
        } else if let Worker::Threaded { rx, .. } = worker {
            // No request in flight: only failures can arrive.
            if let Some(a) = receive(rx, None)? {
                // A reply without a request cannot happen; never adopt it.
                drop(a);
            }
        }
        Ok(())
    }

    /// Adopts a finished chunk whose delay has passed; on a failed call, the hold command.
    fn collect<P: ChunkPolicy>(
        &mut self,
        tick: u64,
        ro: &RobotObservation,
        watch: &Watch,
        worker: &Worker<P>,
    ) -> Result<(Option<ChunkRecord>, Option<Action>), DeployError> {
        let Some(p) = self.pending.as_mut() else { return Ok((None, None)) };
        if tick < p.release {
            return Ok((None, None));
        }
        if p.answer.is_none()
            && let Worker::Threaded { rx, .. } = worker
        {
            // Wait within this tick only when it would otherwise hold (synchronous inference,
            // or nothing left to run), up to the deadline (one period by default).
            let would_hold =
                !self.config.strategy.asynchronous() || self.plans.iter().all(|p| p.action(tick).is_none());
            let wait = if p.tick == tick && would_hold {
                let budget = self.config.deadline_s.unwrap_or(self.period);
                let due = self.started + Duration::from_secs_f64(tick as f64 * self.period + budget);
                due.saturating_duration_since(Instant::now())
            } else {
                Duration::ZERO
            };
            p.answer = receive(rx, Some(wait))?;
        }
        let Some(answer) = p.answer.take() else { return Ok((None, None)) };
        let (forces, frozen) = (p.forces, p.frozen);
        self.pending = None;
        match answer.result {
            Ok(chunk) => {
                self.policy_errors = 0;
                let record = ChunkRecord {
                    requested_tick: answer.tick,
                    adopted_tick: tick,
                    sampler: chunk.sampler,
                    latency_s: answer.latency_s,
                    frozen,
                    prediction: chunk.prediction.clone(),
                };
                self.delays.push_back(record.delay_ticks());
                let window = match self.config.strategy {
                    Strategy::Rtc(c) => c.delay_window.max(1),
                    _ => RtcConfig::default().delay_window,
                };
                while self.delays.len() > window {
                    self.delays.pop_front();
                }
                // A chunk computed from before a stall began is dropped.
                if !watch.stalled() {
                    let plan = Plan {
                        actions: chunk.actions,
                        start_tick: answer.tick,
                        forces,
                        spent: false,
                        fast: chunk.fast,
                    };
                    if !matches!(self.config.strategy, Strategy::Ensemble { .. }) {
                        self.plans.clear();
                    }
                    self.plans.push(plan);
                }
                Ok((Some(record), None))
            }
            Err(e) => {
                self.policy_errors += 1;
                let hold = self.safety.hold(tick, InterventionKind::PolicyError, e.to_string(), &ro.obs.joints);
                if self.policy_errors >= self.config.max_policy_errors {
                    return Err(e);
                }
                Ok((None, Some(hold)))
            }
        }
    }

    /// The tick's command through the safety layer: the strategy's action, or a hold.
    fn command(&mut self, tick: u64, ro: &RobotObservation, watch: &Watch) -> Action {
        let measured = &ro.obs.joints;
        if watch.stalled() {
            let detail = format!("stale: {}", watch.stale.join(", "));
            return self.safety.hold(tick, InterventionKind::SensorStall, detail, measured);
        }
        // A fast level computes the newest chunk's action for the tick (the planned ones are
        // its fallback only).
        let asynchronous = self.config.strategy.asynchronous();
        if let Some(p) = self.plans.last_mut().filter(|p| p.fast.is_some())
            && p.action(tick).is_some()
            && (asynchronous || !p.spent)
            && let Some(fast) = p.fast.as_mut()
        {
            let proposed = fast.act((tick - p.start_tick) as usize, &ro.obs);
            return match proposed {
                Ok(Some(a)) => self.safety.filter(tick, &a, measured),
                Ok(None) => self.safety.hold(tick, InterventionKind::LateChunk, "no action ready".into(), measured),
                Err(e) => self.safety.hold(tick, InterventionKind::PolicyError, e.to_string(), measured),
            };
        }
        let proposed = match (self.config.strategy, self.plans.last()) {
            (_, None) => None,
            (Strategy::Sync, Some(p)) => p.action(tick).filter(|_| !p.spent).copied(),
            (Strategy::Async | Strategy::Rtc(_), Some(p)) => p.action(tick).copied(),
            (Strategy::Ensemble { k }, Some(_)) => ensemble(&self.plans, tick, k),
        };
        match proposed {
            Some(a) => self.safety.filter(tick, &a, measured),
            None => self.safety.hold(tick, InterventionKind::LateChunk, "no action ready".into(), measured),
        }
    }

    /// Keeps the tick in the report and hands it to the sink.
    fn record(
        &mut self,
        tick: u64,
        ro: &RobotObservation,
        command: Action,
        adopted: Option<ChunkRecord>,
        first_log: usize,
        sink: &mut dyn TickSink,
    ) -> Result<(), DeployError> {
        self.report.commands.push(command);
        self.report.ticks = tick + 1;
        let tick_log = &self.safety.log()[first_log..];
        sink.tick(&TickRecord {
            tick,
            observation: ro,
            command: &command,
            interventions: tick_log,
            chunk: adopted.as_ref(),
        })?;
        if let Some(r) = adopted {
            self.report.chunks.push(r);
        }
        Ok(())
    }
}

/// Drives `robot` with `policy` until the robot ends the episode (or `max_ticks`). The policy
/// is reset with `prompt` first. Returns the policy (it may be reused for the next trial).
///
/// The loop stops with the error when the robot fails (a fatal robot error triggers its
/// emergency stop), when the policy cannot take an observation into its history, when the sink
/// fails, or after `max_policy_errors` failed inference calls in a row. On a stop that is not
/// the robot's own, the arm is sent its last command once more, so it holds where it is, and the
/// inference thread is joined before the error is returned.
pub fn run_loop<P: ChunkPolicy + 'static>(
    robot: &mut dyn Robot,
    mut policy: P,
    prompt: &str,
    config: &LoopConfig,
    sink: &mut dyn TickSink,
) -> Result<(LoopReport, P), DeployError> {
    config.check(&policy)?;
    policy.reset(prompt)?;
    // A policy built for its own replanning interval (RDP) runs at it.
    let adapted =
        LoopConfig { n_action_steps: policy.action_steps().unwrap_or(config.n_action_steps), ..config.clone() };
    let mut control = Control::new(robot, &adapted);
    let mut worker = Worker::start(policy, config.pacing);
    let mut failure = None;
    for tick in 0..config.max_ticks {
        match control.tick(tick, robot, &mut worker, sink) {
            Ok(Flow::Continue) => {}
            Ok(Flow::Done) => break,
            Err(e) => {
                failure = Some(e);
                break;
            }
        }
    }
    // Stopping on a failure that is not the robot's own (the policy, its thread, the sink):
    // the arm is sent its last command once more, so it holds where it is, not where a chunk
    // was heading. A robot failure was already answered by `fatal`.
    if let Some(e) = &failure
        && !matches!(e, DeployError::Robot(_))
        && let Some(last) = control.report.commands.last()
    {
        // Best effort: the failure that stopped the loop is the one to report.
        let _ = robot.command(last);
    }
    let policy = worker.finish();
    if let Some(e) = failure {
        return Err(e);
    }
    let policy = policy?;
    let mut report = control.report;
    report.counts = control.safety.counts();
    report.interventions = control.safety.log().to_vec();
    Ok((report, policy))
}

/// Temporal ensembling's command for `tick`: the mean of what the live `plans` (oldest first)
/// planned for it, weighted `exp(-k i)` from the oldest (`i` = 0) on; `None` when none did.
fn ensemble(plans: &[Plan], tick: u64, k: f32) -> Option<Action> {
    let mut sum = [0.0f64; N_JOINTS];
    let mut total = 0.0f64;
    for (i, a) in plans.iter().filter_map(|p| p.action(tick)).enumerate() {
        let w = f64::from(-k * i as f32).exp();
        for (s, v) in sum.iter_mut().zip(a.target()) {
            *s += w * f64::from(v);
        }
        total += w;
    }
    if total == 0.0 {
        return None;
    }
    let mean = sum.map(|s| (s / total) as f32);
    // A mean of finite targets is finite, and so a valid action.
    Some(Action::new(&mean).unwrap_or_else(|e| unreachable!("the mean of valid actions: {e}")))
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
