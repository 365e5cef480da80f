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
        seed: u64,
    ) -> Result<deploy::runtime::Chunk, deploy::DeployError> {
        self.inner.infer(obs, seed)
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
