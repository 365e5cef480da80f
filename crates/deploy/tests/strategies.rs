//! The chunk strategies of the control loop (synchronous, asynchronous, temporal ensembling,
//! real-time chunking) under injected inference delays, on the simulator with a policy whose
//! actions say which tick they were planned for and which chunk planned them.

use deploy::control::{LoopConfig, NoSink, run_loop};
use deploy::runtime::{Chunk, Sampler};
use deploy::{ChunkPolicy, ChunkRequest, DeployError, InferenceDelay, RtcConfig, Strategy};
use sim::env::EnvConfig;
use sim::robot::SimRobot;
use sim::tasks::TaskKind;
use tactile_io::payload::{Action, Observation};
use tactile_io::robot::Robot;

const RATE: f64 = 30.0;
const J1_PER_TICK: f32 = 0.002;
const J2_PER_CHUNK: f32 = 0.01;

/// Chunk `n`'s action for tick `tau` asks J1 for `base + 0.002 tau` and J2 for `base + 0.01 n`:
/// every chunk agrees on J1 for a tick, so J1 shows whether a command was planned for its own
/// tick, and J2 shows which chunk it came from. Keeps every request it got.
struct Planner {
    base: [f32; 7],
    calls: u32,
    requests: Vec<(u64, ChunkRequest)>,
    guidable: bool,
}

impl Planner {
    fn new(base: [f32; 7]) -> Self {
        Self { base, calls: 0, requests: Vec::new(), guidable: true }
    }

    fn planned(&self, tau: u64, n: u32) -> Action {
        let mut t = self.base;
        t[0] += J1_PER_TICK * tau as f32;
        t[1] += J2_PER_CHUNK * n as f32;
        Action::new(&t).unwrap()
    }
}

impl ChunkPolicy for Planner {
    fn reset(&mut self, _: &str) -> Result<(), DeployError> {
        Ok(())
    }

    fn observe(&mut self, _: &Observation) -> Result<(), DeployError> {
        Ok(())
    }

    fn infer(&mut self, obs: &Observation, request: &ChunkRequest) -> Result<Chunk, DeployError> {
        let tick = (obs.time.secs() * RATE).round() as u64;
        let n = self.calls;
        self.calls += 1;
        self.requests.push((tick, request.clone()));
        let actions = (tick..tick + 32).map(|tau| self.planned(tau, n)).collect();
        Ok(Chunk { actions, prediction: None, sampler: Sampler::Fast, compute_s: 0.0, fast: None })
    }

    fn guidable(&self) -> bool {
        self.guidable
    }
}

fn start(task: TaskKind, seed: u64) -> (SimRobot, [f32; 7]) {
    let mut robot = SimRobot::new(task, seed, EnvConfig::tiny());
    let base = robot.observe().unwrap().obs.joints.position();
    (SimRobot::new(task, seed, EnvConfig::tiny()), base)
}

fn run(strategy: Strategy, delay: Option<InferenceDelay>, ticks: u64) -> (deploy::LoopReport, Planner, [f32; 7]) {
    let (mut robot, base) = start(TaskKind::Wiping, 3);
    let config = LoopConfig {
        n_action_steps: 10,
        strategy,
        inference_delay: delay,
        max_ticks: ticks,
        seed: 5,
        ..LoopConfig::default()
    };
    let (report, planner) = run_loop(&mut robot, Planner::new(base), "wipe", &config, &mut NoSink).unwrap();
    (report, planner, base)
}

fn held_ticks(report: &deploy::LoopReport) -> Vec<u64> {
    report.interventions.iter().filter(|i| i.kind.name() == "late_chunk").map(|i| i.tick).collect()
}

#[test]
fn without_delay_sync_async_and_unguided_rtc_send_the_same_commands() {
    let rtc_off = Strategy::Rtc(RtcConfig { max_guidance: 0.0, ..RtcConfig::default() });
    let (sync, _, _) = run(Strategy::Sync, None, 60);
    for strategy in [Strategy::Async, rtc_off, Strategy::Sync] {
        let (other, _, _) = run(strategy, Some(InferenceDelay::Fixed(0)), 60);
        assert_eq!(other.commands, sync.commands, "{strategy:?}");
        assert_eq!(other.chunks.len(), 6, "a chunk every 10 ticks");
    }
    assert!(held_ticks(&sync).is_empty());
}

#[test]
fn an_injected_delay_is_held_or_run_through_and_no_strategy_runs_a_stale_action() {
    let d = 4;
    for strategy in
        [Strategy::Sync, Strategy::Async, Strategy::Ensemble { k: 0.01 }, Strategy::Rtc(RtcConfig::default())]
    {
        let (report, _, base) = run(strategy, Some(InferenceDelay::Fixed(d)), 80);
        let held = held_ticks(&report);
        assert!(report.chunks.iter().all(|c| c.delay_ticks() == d), "{strategy:?}: {:?}", report.chunks);
        match strategy {
            // Synchronous: every chunk's delay is held.
            Strategy::Sync => {
                let want: Vec<u64> = report.chunks.iter().flat_map(|c| c.requested_tick..c.adopted_tick).collect();
                assert_eq!(held, want, "{strategy:?}");
                assert_eq!(held.len() as u64, d * report.chunks.len() as u64);
            }
            // Asynchronous: only the first chunk's (nothing runs before it).
            _ => assert_eq!(held, (0..d).collect::<Vec<_>>(), "{strategy:?}"),
        }
        for (t, c) in report.commands.iter().enumerate() {
            if held.contains(&(t as u64)) {
                continue;
            }
            // Planned for this very tick, whichever chunks ran it.
            let want = base[0] + J1_PER_TICK * t as f32;
            assert!((c.target()[0] - want).abs() < 1e-5, "{strategy:?} tick {t}: J1 {} against {want}", c.target()[0]);
            // From the newest chunk that had arrived (ensembling: a mean that includes it).
            let newest = report.chunks.iter().rposition(|r| r.adopted_tick <= t as u64).unwrap();
            let j2 = (c.target()[1] - base[1]) / J2_PER_CHUNK;
            match strategy {
                Strategy::Ensemble { .. } => assert!(j2 <= newest as f32 + 1e-3, "tick {t}: {j2} vs {newest}"),
                _ => assert!((j2 - newest as f32).abs() < 1e-3, "{strategy:?} tick {t}: chunk {j2}, newest {newest}"),
            }
        }
    }
}

#[test]
fn a_sampled_delay_is_reproducible_and_within_its_range() {
    let delay = InferenceDelay::Uniform { min: 1, max: 5 };
    let (a, _, _) = run(Strategy::Async, Some(delay), 120);
    let (b, _, _) = run(Strategy::Async, Some(delay), 120);
    let delays: Vec<u64> = a.chunks.iter().map(|c| c.delay_ticks()).collect();
    assert_eq!(delays, b.chunks.iter().map(|c| c.delay_ticks()).collect::<Vec<_>>());
    assert!(delays.iter().all(|d| (1..=5).contains(d)), "{delays:?}");
    assert!(delays.iter().any(|&d| d != delays[0]), "a spread of delays: {delays:?}");
    assert_eq!(delays, (0..delays.len() as u64).map(|k| delay.ticks(5, k)).collect::<Vec<_>>());
}

#[test]
fn rtc_requests_freeze_the_largest_recent_delay_of_the_running_chunk() {
    let delay = InferenceDelay::Uniform { min: 1, max: 6 };
    let rtc = RtcConfig { delay_window: 3, ..RtcConfig::default() };
    let (report, planner, base) = run(Strategy::Rtc(rtc), Some(delay), 150);
    let requests = &planner.requests;
    assert!(requests.len() >= 8, "{}", requests.len());
    assert!(requests[0].1.guide.is_none(), "the first chunk has nothing to follow");
    for (k, (tick, request)) in requests.iter().enumerate().skip(1) {
        let guide = request.guide.as_ref().expect("every later chunk is guided");
        // The running chunk is the newest adopted by the request's tick.
        let running = report.chunks.iter().rposition(|r| r.adopted_tick <= *tick).unwrap();
        let start = report.chunks[running].requested_tick;
        assert_eq!(guide.prefix.len() as u64, 32 - (tick - start), "chunk {k}");
        for (i, a) in guide.prefix.iter().enumerate() {
            assert_eq!(*a, planner.planned(tick + i as u64, running as u32), "chunk {k} prefix {i}");
        }
        // d: the largest of the last 3 delays observed before the request.
        let seen: Vec<u64> =
            report.chunks[..k].iter().filter(|r| r.adopted_tick <= *tick).map(|r| r.delay_ticks()).collect();
        let want = seen.iter().rev().take(3).copied().max().unwrap() as usize;
        assert_eq!(guide.frozen, want, "chunk {k}: delays {seen:?}");
        assert_eq!(report.chunks[k].frozen, want);
        assert_eq!(guide.config, rtc);
    }
    let _ = base;
}

#[test]
fn rtc_is_refused_for_a_policy_that_ignores_guidance() {
    let (mut robot, base) = start(TaskKind::Chip, 1);
    let mut planner = Planner::new(base);
    planner.guidable = false;
    let config = LoopConfig { strategy: Strategy::Rtc(RtcConfig::default()), max_ticks: 5, ..LoopConfig::default() };
    let err = run_loop(&mut robot, planner, "x", &config, &mut NoSink).err().expect("refused").to_string();
    assert!(err.contains("guidance"), "{err}");
    let config = LoopConfig { inference_delay: Some(InferenceDelay::Uniform { min: 3, max: 2 }), ..config };
    let err =
        run_loop(&mut robot, Planner::new(base), "x", &LoopConfig { strategy: Strategy::Async, ..config }, &mut NoSink)
            .err()
            .expect("refused")
            .to_string();
    assert!(err.contains("3..=2"), "{err}");
}

#[test]
fn the_boundary_acceleration_is_the_second_difference_around_each_switch() {
    let dt = 1.0 / 30.0;
    let act = |j1: f32, grip: f32| Action::new(&[j1, 0.0, 0.0, 0.0, 0.0, 0.0, grip]).unwrap();
    // J1 steps by 0.01 rad where the second chunk takes over (tick 3); the gripper's own step
    // is not an arm acceleration.
    let commands = vec![act(0.0, 0.0), act(0.0, 0.0), act(0.0, 0.0), act(0.01, 0.03), act(0.01, 0.03), act(0.01, 0.03)];
    let chunk = |t| deploy::control::ChunkRecord {
        requested_tick: t,
        adopted_tick: t,
        sampler: Sampler::Fast,
        latency_s: 0.0,
        frozen: 0,
        prediction: None,
    };
    let report = deploy::LoopReport {
        ticks: 6,
        outcome: None,
        counts: Default::default(),
        interventions: Vec::new(),
        chunks: vec![chunk(0), chunk(3)],
        commands,
        touch_replans: 0,
    };
    let a = report.acceleration(dt);
    // |0.01 - 0 + 0| / dt^2 = 9 rad/s^2 at ticks 2 and 3, 0 at 1 and 4.
    assert!((a.boundary_mean - 9.0).abs() < 1e-3 && (a.boundary_max - 9.0).abs() < 1e-3, "{a:?}");
    assert!((a.mean - 4.5).abs() < 1e-3 && (a.max - 9.0).abs() < 1e-3, "{a:?}");
}

#[test]
fn asynchronous_inference_in_real_time_runs_the_current_chunk_through_a_stalled_call() {
    use deploy::Pacing;
    use deploy::faults::StallingPolicy;
    let (mut robot, base) = start(TaskKind::Twirling, 2);
    // The second chunk (requested at tick 10) takes 200 ms, about 6 periods; chunk 0 still has
    // 22 actions then.
    let policy = StallingPolicy::new(Planner::new(base), vec![1], std::time::Duration::from_millis(200));
    let config = LoopConfig {
        n_action_steps: 10,
        strategy: Strategy::Async,
        pacing: Pacing::RealTime,
        max_ticks: 40,
        ..LoopConfig::default()
    };
    let (report, _) = run_loop(&mut robot, policy, "twirl", &config, &mut NoSink).unwrap();
    let second = &report.chunks[1];
    assert_eq!(second.requested_tick, 10);
    assert!(second.latency_s >= 0.2 && second.adopted_tick >= 15, "{second:?}");
    let held = held_ticks(&report);
    assert!(held.iter().all(|&t| t < 10 || t >= second.adopted_tick), "held while chunk 0 could run: {held:?}");
    for t in 10..second.adopted_tick.min(32) as usize {
        let want = base[0] + J1_PER_TICK * t as f32;
        assert!((report.commands[t].target()[0] - want).abs() < 1e-5, "tick {t} ran chunk 0's action for it");
    }
}
