//! A session with an operator in the loop (`eval::operated`), on the simulator with a scripted
//! operator: the order of the trials, the verdict ending each and cleared between them, and the
//! two ways a session ends early.

use std::sync::{Arc, Mutex};

use deploy::LoopConfig;
use deploy::scripted::ScriptedChunks;
use eval::EvalError;
use eval::operated::{OperatedRobot, Operator, Verdict, Watch, operated_trials};
use eval::run::{EvalConfig, RecordMode, TrialRow};
use sim::env::EnvConfig;
use sim::robot::SimRobot;
use tactile_io::payload::{Action, EpisodeOutcome};
use tactile_io::robot::{JointLimits, Robot, RobotError, RobotObservation};
use tactile_io::tasks::TaskKind;

/// The simulated arm, its outcome the operator's verdict (as the Piper's is).
struct Judged {
    sim: SimRobot,
    verdict: Verdict,
}

impl Robot for Judged {
    fn name(&self) -> &str {
        self.sim.name()
    }
    fn limits(&self) -> JointLimits {
        self.sim.limits()
    }
    fn max_speed(&self) -> [f64; 7] {
        self.sim.max_speed()
    }
    fn observe(&mut self) -> Result<RobotObservation, RobotError> {
        self.sim.observe()
    }
    fn command(&mut self, action: &Action) -> Result<(), RobotError> {
        self.sim.command(action)
    }
    fn outcome(&self) -> Option<EpisodeOutcome> {
        self.verdict.lock().unwrap().clone()
    }
    fn emergency_stop(&mut self) -> Result<(), RobotError> {
        self.sim.emergency_stop()
    }
}

/// What the scripted operator does at each trial, in order.
#[derive(Clone, Copy)]
enum Step {
    /// Judges the trial at once.
    Judge(bool),
    /// Says nothing (the trial runs to its tick limit).
    Silent,
    /// Interrupts: a failure, and the session ends.
    Interrupt,
    /// Declines to start it: the session ends.
    Quit,
}

struct Scripted {
    steps: Vec<Step>,
    calls: Vec<String>,
    now: Step,
}

struct Judgement(bool);

impl Watch for Judgement {
    fn stop(self: Box<Self>) -> Result<bool, EvalError> {
        Ok(self.0)
    }
}

impl Operator for Scripted {
    fn ready(&mut self, method: &str, task: TaskKind, trial: u32) -> Result<bool, EvalError> {
        self.calls.push(format!("{method}/{}/{trial}", task.name()));
        self.now = if self.steps.is_empty() { Step::Quit } else { self.steps.remove(0) };
        Ok(!matches!(self.now, Step::Quit))
    }

    fn watch(&mut self, verdict: Verdict) -> Result<Box<dyn Watch>, EvalError> {
        let judge = |success: bool| {
            let failure_reason = (!success).then(|| "operator: failure".to_string());
            *verdict.lock().unwrap() = Some(EpisodeOutcome { success: Some(success), failure_reason });
        };
        match self.now {
            Step::Judge(s) => judge(s),
            Step::Interrupt => judge(false),
            Step::Silent | Step::Quit => {}
        }
        Ok(Box::new(Judgement(matches!(self.now, Step::Interrupt))))
    }

    fn ended(&mut self, row: &TrialRow) {
        self.calls.push(format!("ended {}", row.success));
    }
}

fn session_recorded(
    steps: Vec<Step>,
    record: RecordMode,
) -> (Vec<TrialRow>, Vec<String>, Vec<usize>, tempfile::TempDir) {
    let dir = tempfile::tempdir().unwrap();
    let cfg = EvalConfig {
        methods: Vec::new(),
        tasks: Vec::new(),
        trials: 0,
        seed: 0,
        conditions: Default::default(),
        out_dir: dir.path().to_path_buf(),
        record,
        threads: 1,
        loop_config: LoopConfig { max_ticks: 6, ..LoopConfig::default() },
        runtime: Default::default(),
        env: EnvConfig::tiny(),
    };
    let verdict: Verdict = Arc::new(Mutex::new(None));
    let mut robot = Judged { sim: SimRobot::new(TaskKind::Chip, 1, EnvConfig::tiny()), verdict: verdict.clone() };
    let home = Action::new(&robot.observe().unwrap().obs.joints.position()).unwrap();
    let sensors = ["xense-left-0001".to_string(), "xense-right-0002".to_string()];
    let mut rig = OperatedRobot { robot: &mut robot, verdict, name: "test-rig".into(), sensors };
    let mut operator = Scripted { steps, calls: Vec::new(), now: Step::Quit };
    let mut loaded = Vec::new();
    let methods = ["a".to_string(), "b".to_string()];
    let load = |m: usize| {
        loaded.push(m);
        Ok(ScriptedChunks::new(vec![home], 8, 30.0))
    };
    let tasks = [TaskKind::Chip, TaskKind::Wiping];
    let rows = operated_trials(&mut rig, &methods, load, &tasks, 2, &cfg, &mut operator).unwrap();
    (rows, operator.calls, loaded, dir)
}

fn session(steps: Vec<Step>) -> (Vec<TrialRow>, Vec<String>, Vec<usize>) {
    let (rows, calls, loaded, _) = session_recorded(steps, RecordMode::None);
    (rows, calls, loaded)
}

#[test]
fn every_trial_record_names_the_rig_its_sensors_and_the_task() {
    let (rows, _, _, dir) = session_recorded(vec![Step::Judge(true), Step::Quit], RecordMode::All);
    assert_eq!(rows.len(), 1);
    let record = rows[0].record.as_deref().expect("a record of the trial");
    let reader = tactile_io::episode::EpisodeReader::open(dir.path().join(record)).unwrap();
    let meta = &reader.index().meta;
    assert_eq!((meta.robot.as_str(), meta.task.as_str(), meta.seed), ("test-rig", "chip", 0));
    assert_eq!(meta.prompt, TaskKind::Chip.prompt());
    assert_eq!(meta.sensors, ["xense-left-0001", "xense-right-0002"]);
}

#[test]
fn trials_run_method_task_trial_in_order_each_ended_by_its_own_verdict() {
    let steps = vec![Step::Judge(true), Step::Silent, Step::Judge(false), Step::Judge(true)];
    let (rows, calls, loaded) = session([steps.clone(), steps].concat());
    assert_eq!(rows.len(), 8);
    assert_eq!(loaded, [0, 1], "each method loaded once, before its first trial");
    let order: Vec<_> = calls.iter().filter(|c| !c.starts_with("ended")).cloned().collect();
    assert_eq!(
        order,
        ["a/chip/0", "a/chip/1", "a/wiping/0", "a/wiping/1", "b/chip/0", "b/chip/1", "b/wiping/0", "b/wiping/1"]
    );
    for (i, r) in rows.iter().enumerate() {
        let method = if i < 4 { "a" } else { "b" };
        assert_eq!((r.method.as_str(), r.trial), (method, (i % 2) as u32));
        assert_eq!(r.task, if i % 4 < 2 { "chip" } else { "wiping" });
    }
    // A verdict ends the trial on its first tick; a silent one runs to the 6-tick limit with no
    // outcome, so the previous trial's success was cleared.
    let judged: Vec<_> = rows.iter().map(|r| (r.success, r.ticks)).collect();
    assert_eq!(judged[0], (true, 1));
    assert_eq!(judged[1], (false, 6));
    assert_eq!(rows[1].failure_reason.as_deref(), Some("no outcome"));
    assert_eq!(judged[2], (false, 1));
    assert_eq!(rows[2].failure_reason.as_deref(), Some("operator: failure"));
    assert_eq!(judged[3], (true, 1));
}

#[test]
fn a_declined_trial_ends_the_session_before_it_and_an_interrupt_after_it() {
    let (rows, calls, _) = session(vec![Step::Judge(true), Step::Quit]);
    assert_eq!(rows.len(), 1);
    assert_eq!(calls, ["a/chip/0", "ended true", "a/chip/1"]);
    let (rows, calls, loaded) = session(vec![Step::Judge(true), Step::Interrupt, Step::Judge(true)]);
    assert_eq!(rows.len(), 2, "the interrupted trial is kept, nothing after it runs");
    assert!(!rows[1].success);
    assert_eq!(calls, ["a/chip/0", "ended true", "a/chip/1", "ended false"]);
    assert_eq!(loaded, [0]);
}
