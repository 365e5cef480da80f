//! The slow-fast schedule of a policy with a fast level (RDP's): which tick runs which network.
//! The slow level (`infer`) runs every `action_steps` ticks, the policy's own interval; the fast
//! level runs on every tick, on the newest chunk, with the tick's index into it, and its output
//! is the command; averaging and guided strategies are refused.

use std::sync::{Arc, Mutex};

use deploy::control::{LoopConfig, NoSink, Pacing, run_loop};
use deploy::runtime::{Chunk, Sampler};
use deploy::{ChunkPolicy, ChunkRequest, DeployError, FastLevel, InferenceDelay, Strategy};
use sim::env::EnvConfig;
use sim::robot::SimRobot;
use sim::tasks::TaskKind;
use tactile_io::payload::{Action, Observation};
use tactile_io::robot::Robot;

const RATE: f64 = 30.0;

/// Every fast-level call: (tick of the observation it saw, chunk number, index into the chunk).
type Calls = Arc<Mutex<Vec<(u64, u32, usize)>>>;

fn tick_of(obs: &Observation) -> u64 {
    (obs.time.secs() * RATE).round() as u64
}

/// The fast level of chunk `n`: J1 says the chunk, J2 the index it was asked for.
#[derive(Clone)]
struct Fast {
    base: [f32; 7],
    n: u32,
    calls: Calls,
}

impl Fast {
    fn action(base: [f32; 7], n: u32, index: usize) -> Action {
        let mut t = base;
        t[0] += 0.001 * n as f32;
        t[1] += 0.0005 * index as f32;
        Action::new(&t).unwrap()
    }
}

impl FastLevel for Fast {
    fn act(&mut self, index: usize, obs: &Observation) -> Result<Option<Action>, DeployError> {
        self.calls.lock().unwrap().push((tick_of(obs), self.n, index));
        Ok(Some(Self::action(self.base, self.n, index)))
    }

    fn box_clone(&self) -> Box<dyn FastLevel> {
        Box::new(self.clone())
    }
}

/// A slow level that keeps the ticks it ran on.
struct SlowFast {
    base: [f32; 7],
    slow: Vec<u64>,
    fast: Calls,
}

impl ChunkPolicy for SlowFast {
    fn reset(&mut self, _: &str) -> Result<(), DeployError> {
        Ok(())
    }

    fn observe(&mut self, _: &Observation) -> Result<(), DeployError> {
        Ok(())
    }

    fn infer(&mut self, obs: &Observation, _: &ChunkRequest) -> Result<Chunk, DeployError> {
        let n = self.slow.len() as u32;
        self.slow.push(tick_of(obs));
        // The planned actions differ from the fast level's: the command must be the latter's.
        let actions = vec![Action::new(&self.base).unwrap(); 29];
        let fast = Fast { base: self.base, n, calls: self.fast.clone() };
        Ok(Chunk { actions, prediction: None, sampler: Sampler::Rdp, compute_s: 0.0, fast: Some(Box::new(fast)) })
    }

    fn fast_level(&self) -> bool {
        true
    }

    fn action_steps(&self) -> Option<usize> {
        Some(16)
    }
}

fn run(strategy: Strategy, delay: Option<InferenceDelay>) -> (deploy::LoopReport, SlowFast) {
    let mut probe = SimRobot::new(TaskKind::Wiping, 3, EnvConfig::tiny());
    let base = probe.observe().unwrap().obs.joints.position();
    let mut robot = SimRobot::new(TaskKind::Wiping, 3, EnvConfig::tiny());
    let policy = SlowFast { base, slow: Vec::new(), fast: Arc::new(Mutex::new(Vec::new())) };
    // The loop's own interval (10) gives way to the policy's (16).
    let config = LoopConfig {
        n_action_steps: 10,
        strategy,
        inference_delay: delay,
        max_ticks: 64,
        seed: 1,
        pacing: Pacing::Virtual,
        ..LoopConfig::default()
    };
    run_loop(&mut robot, policy, "wipe", &config, &mut NoSink).unwrap()
}

#[test]
fn the_slow_level_runs_every_sixteen_ticks_and_the_fast_level_every_tick() {
    let (report, policy) = run(Strategy::Sync, None);
    assert_eq!(policy.slow, vec![0, 16, 32, 48], "the slow level's ticks");
    let fast = policy.fast.lock().unwrap().clone();
    assert_eq!(fast.len(), 64, "the fast level on every tick");
    for (tick, (seen, n, index)) in fast.iter().enumerate() {
        let tick = tick as u64;
        assert_eq!(*seen, tick, "the fast level sees the tick's own observation");
        assert_eq!(u64::from(*n), tick / 16, "the newest chunk decodes");
        assert_eq!(*index as u64, tick % 16, "its index is the ticks since its observation");
        let want = Fast::action(policy.base, *n, *index);
        assert_eq!(report.commands[tick as usize], want, "tick {tick}: the fast level's action is the command");
    }
}

#[test]
fn with_a_delay_the_running_chunk_decodes_on_until_the_next_arrives() {
    // Asynchronous: a chunk requested at tick 16 arrives at 19; ticks 16-18 still decode chunk 0.
    let (report, policy) = run(Strategy::Async, Some(InferenceDelay::Fixed(3)));
    assert_eq!(policy.slow[..3], [0, 16, 32]);
    let fast = policy.fast.lock().unwrap().clone();
    let at = |t: u64| fast.iter().find(|c| c.0 == t).copied().unwrap();
    assert_eq!(at(18), (18, 0, 18), "chunk 0 runs on through the delay");
    assert_eq!(at(19), (19, 1, 3), "chunk 1 from its arrival, indexed from its observation");
    assert_eq!(report.commands[19], Fast::action(policy.base, 1, 3));
}

#[test]
fn averaging_or_guiding_a_fast_level_is_refused() {
    for strategy in [Strategy::Ensemble { k: 0.01 }, Strategy::Rtc(Default::default())] {
        let mut robot = SimRobot::new(TaskKind::Wiping, 3, EnvConfig::tiny());
        let policy = SlowFast { base: [0.0; 7], slow: Vec::new(), fast: Arc::new(Mutex::new(Vec::new())) };
        let config = LoopConfig { strategy, max_ticks: 4, ..LoopConfig::default() };
        let err = run_loop(&mut robot, policy, "wipe", &config, &mut NoSink).err().expect("refused");
        assert!(err.to_string().contains("sync or async"), "{err}");
    }
}

#[test]
fn a_fast_level_runs_averaging_or_guiding_settings_asynchronously() {
    let policy = SlowFast { base: [0.0; 7], slow: Vec::new(), fast: Arc::new(Mutex::new(Vec::new())) };
    for strategy in [Strategy::Ensemble { k: 0.01 }, Strategy::Rtc(Default::default())] {
        let config = LoopConfig { strategy, ..LoopConfig::default() };
        assert_eq!(config.for_policy(&policy).strategy, Strategy::Async, "{strategy:?}");
    }
    let sync = LoopConfig { strategy: Strategy::Sync, ..LoopConfig::default() };
    assert_eq!(sync.for_policy(&policy), sync, "sync stays sync");
}

/// The loop in real time (30 Hz wall-clock pacing, the inference thread for `async`).
fn run_real_time(strategy: Strategy, ticks: u64) -> (deploy::LoopReport, SlowFast, std::time::Duration) {
    let mut probe = SimRobot::new(TaskKind::Wiping, 3, EnvConfig::tiny());
    let base = probe.observe().unwrap().obs.joints.position();
    let mut robot = SimRobot::new(TaskKind::Wiping, 3, EnvConfig::tiny());
    let policy = SlowFast { base, slow: Vec::new(), fast: Arc::new(Mutex::new(Vec::new())) };
    let config = LoopConfig { strategy, max_ticks: ticks, seed: 1, pacing: Pacing::RealTime, ..LoopConfig::default() };
    let started = std::time::Instant::now();
    let (report, policy) = run_loop(&mut robot, policy, "wipe", &config, &mut NoSink).unwrap();
    (report, policy, started.elapsed())
}

#[test]
fn in_real_time_both_rates_hold_the_fast_level_every_tick_and_the_slow_level_every_sixteen() {
    let ticks = 40;
    // Synchronous: the same schedule as in virtual time, tick for tick.
    let (report, policy, wall) = run_real_time(Strategy::Sync, ticks);
    assert_eq!(report.ticks, ticks);
    assert_eq!(policy.slow.len(), 3, "the slow level at ticks 0, 16 and 32");
    let fast = policy.fast.lock().unwrap().clone();
    assert_eq!(fast.len() as u64, ticks, "the fast level on every tick");
    for (tick, &(_, n, index)) in fast.iter().enumerate() {
        let tick = tick as u64;
        assert_eq!((u64::from(n), index as u64), (tick / 16, tick % 16), "tick {tick}");
        assert_eq!(report.commands[tick as usize], Fast::action(policy.base, n, index), "tick {tick}");
    }
    // Real-time pacing never runs ahead of the control rate (whatever the machine's speed).
    assert!(wall.as_secs_f64() >= (ticks - 1) as f64 / RATE, "{wall:?} for {ticks} ticks at {RATE} Hz");

    // Asynchronous: the slow level on the inference thread; a chunk takes over when it arrives,
    // which depends on the machine, but every tick is still the fast level's, on the newest chunk
    // so far, indexed from that chunk's observation.
    let (report, policy, wall) = run_real_time(Strategy::Async, ticks);
    assert!(wall.as_secs_f64() >= (ticks - 1) as f64 / RATE, "{wall:?}");
    let fast = policy.fast.lock().unwrap().clone();
    assert_eq!(fast.len() as u64, ticks, "the fast level on every tick");
    assert!((2..=3).contains(&policy.slow.len()), "requests at ticks 0, 16 (and 32): {:?}", policy.slow);
    let mut last = 0;
    for (tick, &(_, n, index)) in fast.iter().enumerate() {
        assert!(n >= last, "tick {tick}: chunks never go back ({n} after {last})");
        last = n;
        assert_eq!(index, tick - 16 * n as usize, "tick {tick}: indexed from chunk {n}'s observation");
        assert_eq!(report.commands[tick], Fast::action(policy.base, n, index), "tick {tick}");
    }
}
