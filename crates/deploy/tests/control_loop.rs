//! The control loop against the simulator: exact replay of the scripted expert, the watchdog
//! under an injected inference stall and a sensor dropout, and the trial record.

use std::time::Duration;

use deploy::control::{LoopConfig, LoopReport, NoSink, Pacing, run_loop};
use deploy::faults::{StallingPolicy, TactileDropout};
use deploy::record::TrialRecorder;
use deploy::scripted::ScriptedChunks;
use sim::env::EnvConfig;
use sim::expert::Policy;
use sim::robot::SimRobot;
use sim::tasks::TaskKind;
use sim::trial::run_trial;
use tactile_io::payload::Action;
use tactile_io::robot::{JointLimits, PIPER_MAX_SPEED};

fn expert_actions(task: TaskKind, seed: u64) -> (Vec<Action>, sim::trial::TrialResult) {
    let mut actions = Vec::new();
    let r = run_trial(task, Policy::Expert, seed, EnvConfig::tiny(), |_, a| actions.push(*a)).unwrap();
    (actions, r)
}

/// No command outside the limits, no arm-joint command step faster than the speed limit.
fn assert_no_violations(report: &LoopReport, first: &[f32; 7]) {
    let limits = JointLimits::default();
    let mut prev = first.map(f64::from);
    for (k, c) in report.commands.iter().enumerate() {
        let q = c.target().map(f64::from);
        assert!(limits.contains(&q, 1e-6), "tick {k}: {q:?} outside the limits");
        for i in 0..deploy::safety::ARM_JOINTS {
            let cap = PIPER_MAX_SPEED[i] / 30.0;
            assert!((q[i] - prev[i]).abs() <= cap + 1e-6, "tick {k} joint {i}: step {} > {cap}", q[i] - prev[i]);
        }
        prev = q;
    }
}

#[test]
fn replaying_the_expert_through_the_loop_reproduces_its_outcome() {
    let config = LoopConfig::default();
    let mut exact = 0;
    for task in TaskKind::ALL {
        for seed in [0, 1] {
            let (actions, expert) = expert_actions(task, seed);
            let mut robot = SimRobot::new(task, seed, EnvConfig::tiny());
            let policy = ScriptedChunks::new(actions, 32, 30.0);
            let (report, _) = run_loop(&mut robot, policy, task.prompt(), &config, &mut NoSink).unwrap();
            assert_eq!(robot.task_outcome(), Some(expert.outcome), "{task:?} seed {seed}");
            if report.counts["speed"] == 0 {
                // Unchanged commands: the very same trajectory, tick for tick.
                assert_eq!(report.ticks, u64::from(expert.frames), "{task:?} seed {seed}");
            }
            assert_eq!(report.chunks.len() as u64, report.ticks.div_ceil(32), "a chunk every 32 ticks");
            let held = report.counts["late_chunk"] + report.counts["sensor_stall"];
            assert_eq!(held, 0, "{task:?} seed {seed}: {:?}", report.counts);
            exact += usize::from(report.counts["speed"] == 0);
        }
    }
    assert!(exact >= 6, "most expert scripts need no speed intervention ({exact} of 8 did not)");
}

#[test]
fn an_inference_stall_is_held_through_without_violations() {
    let task = TaskKind::Chip;
    let (actions, _) = expert_actions(task, 4);
    let mut robot = SimRobot::new(task, 4, EnvConfig::tiny());
    let first = tactile_io::robot::Robot::observe(&mut robot).unwrap().obs.joints.position();
    // Virtual time with a one-period deadline: the 200 ms stall of the second chunk costs the
    // world 6 ticks (ceil(0.2 / 0.0333) - 1), held.
    let policy =
        StallingPolicy::new(ScriptedChunks::new(actions.clone(), 32, 30.0), vec![1], Duration::from_millis(200));
    let config = LoopConfig { deadline_s: Some(1.0 / 30.0), ..LoopConfig::default() };
    let (report, _) = run_loop(&mut robot, policy, task.prompt(), &config, &mut NoSink).unwrap();
    let late: Vec<u64> =
        report.interventions.iter().filter(|i| i.kind.name() == "late_chunk").map(|i| i.tick).collect();
    assert!((6..=7).contains(&late.len()), "{late:?}");
    assert_eq!(late[0], 32, "the second chunk is requested at tick 32");
    assert!(late.windows(2).all(|w| w[1] == w[0] + 1), "held on consecutive ticks");
    // Held ticks repeat the last command exactly.
    let cmds = &report.commands;
    for &t in &late {
        assert_eq!(cmds[t as usize].target(), cmds[31].target(), "tick {t}");
    }
    // Skipping the 6 actions whose ticks passed leaves a gap the speed rule closes gradually.
    assert_eq!(report.counts["joint_limit"], 0, "{:?}", report.counts);
    assert_no_violations(&report, &first);
    assert!(report.outcome.is_some(), "the episode ran to its end");
}

#[test]
fn the_real_time_loop_holds_while_a_stalled_chunk_is_computed() {
    let task = TaskKind::Twirling;
    let (actions, _) = expert_actions(task, 2);
    let mut robot = SimRobot::new(task, 2, EnvConfig::tiny());
    let first = tactile_io::robot::Robot::observe(&mut robot).unwrap().obs.joints.position();
    let policy = StallingPolicy::new(ScriptedChunks::new(actions, 32, 30.0), vec![1], Duration::from_millis(200));
    let config = LoopConfig { pacing: Pacing::RealTime, max_ticks: 75, ..LoopConfig::default() };
    let (report, _) = run_loop(&mut robot, policy, task.prompt(), &config, &mut NoSink).unwrap();
    assert_eq!(report.ticks, 75);
    let late = report.counts["late_chunk"];
    // 200 ms at 30 Hz spans 6 ticks (at least 5 held whatever the machine); a loaded machine
    // may only add held ticks, so the upper bound only says the hold ends.
    assert!((5..=40).contains(&late), "{late} late ticks");
    let adopted = &report.chunks[1];
    assert_eq!(adopted.requested_tick, 32);
    assert!(adopted.adopted_tick >= 37 && adopted.latency_s >= 0.2, "{adopted:?}");
    assert_no_violations(&report, &first);
}

#[test]
fn a_tactile_dropout_is_held_through_and_the_policy_resumes() {
    let task = TaskKind::Cherry;
    let (actions, _) = expert_actions(task, 1);
    let inner = SimRobot::new(task, 1, EnvConfig::tiny());
    let mut robot = TactileDropout::new(inner, 40, 30);
    let first = tactile_io::robot::Robot::observe(&mut robot).unwrap().obs.joints.position();
    let mut robot = TactileDropout::new(SimRobot::new(task, 1, EnvConfig::tiny()), 40, 30);
    let policy = ScriptedChunks::new(actions, 32, 30.0);
    let (report, _) = run_loop(&mut robot, policy, task.prompt(), &LoopConfig::default(), &mut NoSink).unwrap();
    let stalls: Vec<u64> =
        report.interventions.iter().filter(|i| i.kind.name() == "sensor_stall").map(|i| i.tick).collect();
    // Frozen from tick 40 to 69; stale once older than 100 ms (3 periods): ticks 43..=69.
    assert_eq!(stalls, (43..70).collect::<Vec<_>>());
    assert!(report.interventions.iter().all(|i| i.detail.is_empty() || !i.detail.contains("cameras")));
    // The stream is back at tick 70: a new chunk is requested there and executed.
    assert!(report.chunks.iter().any(|c| c.requested_tick == 70 && c.adopted_tick == 70), "{:?}", report.chunks);
    assert_eq!(report.counts["late_chunk"], 0);
    assert_no_violations(&report, &first);
}

#[test]
fn a_trial_record_reads_back_with_its_events() {
    let task = TaskKind::Wiping;
    let (actions, _) = expert_actions(task, 0);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("trial.mcap");
    let mut rec = TrialRecorder::create(&path, sim::demos::episode_meta(task, 0)).unwrap();
    let mut robot = TactileDropout::new(SimRobot::new(task, 0, EnvConfig::tiny()), 10, 10);
    let config = LoopConfig { max_ticks: 60, ..LoopConfig::default() };
    let (report, _) =
        run_loop(&mut robot, ScriptedChunks::new(actions, 32, 30.0), task.prompt(), &config, &mut rec).unwrap();
    rec.finish(&Default::default()).unwrap();
    let reader = tactile_io::episode::EpisodeReader::open(&path).unwrap();
    let frames: Vec<_> =
        reader.frames(tactile_io::episode::SyncConfig::default()).unwrap().collect::<Result<_, _>>().unwrap();
    assert_eq!(frames.len(), 60);
    for (f, c) in frames.iter().zip(&report.commands) {
        assert_eq!(&f.action, c, "the recorded action is the command sent");
    }
    let bytes = std::fs::read(&path).unwrap();
    let count = |topic: &str| {
        mcap::MessageStream::new(&bytes).unwrap().filter(|m| m.as_ref().unwrap().channel.topic == topic).count()
    };
    assert_eq!(count("/deploy/events"), report.interventions.len());
    assert!(count("/deploy/events") > 0);
    assert_eq!(count("/deploy/chunk"), report.chunks.len());
}

/// A policy whose `observe` fails from observation `fail_from` on, and that flags its drop.
struct ForgetfulPolicy {
    inner: ScriptedChunks,
    seen: u64,
    fail_from: u64,
    dropped: std::sync::Arc<std::sync::atomic::AtomicBool>,
}

impl Drop for ForgetfulPolicy {
    fn drop(&mut self) {
        self.dropped.store(true, std::sync::atomic::Ordering::SeqCst);
    }
}

impl deploy::control::ChunkPolicy for ForgetfulPolicy {
    fn reset(&mut self, prompt: &str) -> Result<(), deploy::DeployError> {
        self.inner.reset(prompt)
    }

    fn observe(&mut self, obs: &tactile_io::payload::Observation) -> Result<(), deploy::DeployError> {
        self.seen += 1;
        if self.seen > self.fail_from {
            return Err(deploy::DeployError::Input {
                what: format!("observation {}", self.seen - 1),
                source: "history buffer refused it".into(),
            });
        }
        self.inner.observe(obs)
    }

    fn infer(
        &mut self,
        obs: &tactile_io::payload::Observation,
        request: &deploy::ChunkRequest,
    ) -> Result<deploy::runtime::Chunk, deploy::DeployError> {
        self.inner.infer(obs, request)
    }
}

fn forgetful(
    task: TaskKind,
    seed: u64,
    fail_from: u64,
) -> (ForgetfulPolicy, std::sync::Arc<std::sync::atomic::AtomicBool>) {
    let (actions, _) = expert_actions(task, seed);
    let dropped = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let policy =
        ForgetfulPolicy { inner: ScriptedChunks::new(actions, 32, 30.0), seen: 0, fail_from, dropped: dropped.clone() };
    (policy, dropped)
}

#[test]
fn an_observe_failure_in_real_time_stops_the_loop() {
    // Inline (virtual) the loop always stopped; on the inference thread the failure was dropped
    // and the loop ran on with a gap in the policy's history.
    let task = TaskKind::Twirling;
    for pacing in [Pacing::Virtual, Pacing::RealTime] {
        let (policy, dropped) = forgetful(task, 2, 10);
        let mut robot = SimRobot::new(task, 2, EnvConfig::tiny());
        let config = LoopConfig { pacing, max_ticks: 60, ..LoopConfig::default() };
        let err = run_loop(&mut robot, policy, task.prompt(), &config, &mut NoSink).err().expect("the loop stops");
        let msg = err.to_string();
        assert!(msg.contains("observation 10") && msg.contains("history buffer"), "{pacing:?}: {msg}");
        assert!(dropped.load(std::sync::atomic::Ordering::SeqCst), "{pacing:?}: the policy was joined and dropped");
    }
}

/// A sink that fails on tick `at`.
struct FailingSink {
    at: u64,
}

impl deploy::control::TickSink for FailingSink {
    fn tick(&mut self, record: &deploy::control::TickRecord<'_>) -> Result<(), deploy::DeployError> {
        if record.tick == self.at {
            return Err(deploy::DeployError::Input { what: "trial record".into(), source: "disk full".into() });
        }
        Ok(())
    }
}

#[test]
fn a_sink_failure_stops_the_loop_and_joins_the_inference_thread() {
    let task = TaskKind::Chip;
    let (policy, dropped) = forgetful(task, 3, u64::MAX);
    let mut robot = SimRobot::new(task, 3, EnvConfig::tiny());
    let config = LoopConfig { pacing: Pacing::RealTime, max_ticks: 60, ..LoopConfig::default() };
    let err = run_loop(&mut robot, policy, task.prompt(), &config, &mut FailingSink { at: 20 })
        .err()
        .expect("the loop stops");
    assert!(err.to_string().contains("disk full"), "{err}");
    // Joined before returning: the policy came back from its thread and was dropped (with the
    // early return the thread was left running, the policy still alive in it).
    assert!(dropped.load(std::sync::atomic::Ordering::SeqCst));
    // The arm was sent its last command once more: 21 commands in the loop plus the hold, so
    // the simulator stepped 22 frames.
    assert_eq!(robot.env().frame(), 22);
}

/// Keeps each tick's per-sensor forces.
struct Forces(Vec<[[f32; 3]; 2]>);

impl deploy::control::TickSink for Forces {
    fn tick(&mut self, record: &deploy::control::TickRecord<'_>) -> Result<(), deploy::DeployError> {
        self.0.push(deploy::control::sensor_forces(&record.observation.obs));
        Ok(())
    }
}

#[test]
fn touch_triggered_replanning_cuts_a_chunk_where_the_touch_changes_and_only_there() {
    use deploy::TouchReplan;
    let trigger = TouchReplan { force_delta_n: 0.2, min_steps: 2 };
    for (task, seed) in [(TaskKind::Chip, 0), (TaskKind::Wiping, 1)] {
        let (actions, expert) = expert_actions(task, seed);
        let config = LoopConfig { touch_replan: Some(trigger), ..LoopConfig::default() };
        let mut robot = SimRobot::new(task, seed, EnvConfig::tiny());
        let policy = ScriptedChunks::new(actions, 32, 30.0);
        let mut forces = Forces(Vec::new());
        let (report, _) = run_loop(&mut robot, policy, task.prompt(), &config, &mut forces).unwrap();
        // The expert's script is indexed by tick, so cutting its chunks changes nothing it does.
        assert_eq!(robot.task_outcome(), Some(expert.outcome), "{task:?} seed {seed}");
        assert!(report.touch_replans > 0, "{task:?}: the grasp (or the board) changes the touch");
        assert!(report.chunks.len() as u64 > report.ticks.div_ceil(32), "{task:?}: more chunks than every 32 ticks");
        let mut cuts = 0;
        for pair in report.chunks.windows(2) {
            let (from, at) = (pair[0].requested_tick as usize, pair[1].requested_tick as usize);
            let ran = at - from;
            assert!(ran >= trigger.min_steps && ran <= 32, "{task:?}: a chunk ran {ran} actions");
            let moved = |t: usize| trigger.fires(&forces.0[from], &forces.0[t]);
            if ran < 32 {
                cuts += 1;
                assert!(moved(at), "{task:?}: cut at tick {at} without a touch change since tick {from}");
            }
            // No change went unanswered: every tick before the cut (past the minimum) is unmoved.
            for t in from + trigger.min_steps..at {
                assert!(!moved(t), "{task:?}: the touch moved at tick {t} and the chunk of tick {from} ran on");
            }
        }
        assert_eq!(cuts, report.touch_replans, "{task:?}: every cut is counted");
    }
}

/// A policy whose `n`-th chunk (from 0) asks every joint for `base + n` rad (the gripper for
/// `n` mm): the chunks disagree, so what a tick runs shows which chunks it averaged.
struct Counting {
    calls: u32,
    base: [f32; 7],
}

impl deploy::ChunkPolicy for Counting {
    fn reset(&mut self, _: &str) -> Result<(), deploy::DeployError> {
        Ok(())
    }

    fn observe(&mut self, _: &tactile_io::payload::Observation) -> Result<(), deploy::DeployError> {
        Ok(())
    }

    fn infer(
        &mut self,
        _: &tactile_io::payload::Observation,
        _: &deploy::ChunkRequest,
    ) -> Result<deploy::Chunk, deploy::DeployError> {
        let n = self.calls as f32;
        self.calls += 1;
        let mut t = self.base;
        for v in &mut t[..6] {
            *v += 0.01 * n;
        }
        t[6] = (0.02 + 0.001 * n).min(0.035);
        let a = Action::new(&t).unwrap();
        Ok(deploy::Chunk {
            actions: vec![a; 32],
            prediction: None,
            sampler: deploy::Sampler::Fast,
            compute_s: 0.0,
            fast: None,
        })
    }
}

#[test]
fn temporal_ensembling_averages_the_overlapping_chunks_with_acts_weights() {
    let task = TaskKind::Wiping;
    let k = 0.5f32;
    let mut robot = SimRobot::new(task, 3, EnvConfig::tiny());
    let base = tactile_io::robot::Robot::observe(&mut robot).unwrap().obs.joints.position();
    // A new chunk every 10 ticks, each 32 long: tick t is covered by the chunks of the last
    // ceil(32 / 10) periods that reach it.
    let config = LoopConfig {
        n_action_steps: 10,
        strategy: deploy::Strategy::Ensemble { k },
        max_ticks: 60,
        ..LoopConfig::default()
    };
    let (report, _) = run_loop(&mut robot, Counting { calls: 0, base }, task.prompt(), &config, &mut NoSink).unwrap();
    assert_eq!(report.chunks.len(), 6, "a chunk every 10 ticks");
    assert_eq!(report.counts["speed"], 0, "steps of 0.01 rad stay under every speed limit");
    for (t, c) in report.commands.iter().enumerate() {
        let newest = t / 10;
        // Chunk n starts at tick 10 n and covers 32 ticks: the live ones, oldest first.
        let live: Vec<usize> = (0..=newest).filter(|n| t < 10 * n + 32).collect();
        let w: Vec<f64> = (0..live.len()).map(|i| f64::from(-k * i as f32).exp()).collect();
        let mean = live.iter().zip(&w).map(|(&n, w)| w * n as f64).sum::<f64>() / w.iter().sum::<f64>();
        let want = f64::from(base[0]) + 0.01 * mean;
        assert!((f64::from(c.target()[0]) - want).abs() < 1e-5, "tick {t}: J1 {} against {want}", c.target()[0]);
    }
    // Without it, a tick runs its newest chunk alone.
    let mut robot = SimRobot::new(task, 3, EnvConfig::tiny());
    let config = LoopConfig { n_action_steps: 10, max_ticks: 60, ..LoopConfig::default() };
    let (report, _) = run_loop(&mut robot, Counting { calls: 0, base }, task.prompt(), &config, &mut NoSink).unwrap();
    for (t, c) in report.commands.iter().enumerate() {
        let want = base[0] + 0.01 * (t / 10) as f32;
        assert!((c.target()[0] - want).abs() < 1e-5, "tick {t}");
    }
}
