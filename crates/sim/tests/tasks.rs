//! The four tasks: expert success rates, the open-loop baseline's gap, every failure reason,
//! the environment's observation streams, and reproducible demonstrations.

use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use sim::demos::record_demo;
use sim::env::{Env, EnvConfig};
use sim::expert::Policy;
use sim::tasks::{
    BOARD_Z_MM, ERASER_REACH_MM, FailureReason, ObjectState, PLATE, RigSample, TaskKind, TaskParams, Trial,
};
use sim::trial::{Tally, run_trial_headless};
use tactile_io::episode::{EpisodeReader, SyncConfig};
use tactile_io::payload::Action;
use tactile_io::synthetic::PadParams;

fn tally(task: TaskKind, policy: Policy, n: u64) -> Tally {
    let mut t = Tally::default();
    for seed in 0..n {
        t.add(&run_trial_headless(task, policy, seed, EnvConfig::tiny()).unwrap());
    }
    t
}

#[test]
fn experts_succeed_in_at_least_95_percent_of_40_seeds() {
    for task in TaskKind::ALL {
        let t = tally(task, Policy::Expert, 40);
        assert!(t.rate() >= 0.95, "{task}: {}/{} ({:?})", t.successes, t.trials, t.failures);
    }
}

/// The observable demonstrator (every switch on what the sensors show) must stay a demonstrator:
/// as reliable as the privileged expert.
#[test]
fn the_observable_demonstrator_succeeds_in_at_least_95_percent_of_40_seeds() {
    for task in TaskKind::ALL {
        let t = tally(task, Policy::Observable, 40);
        assert!(t.rate() >= 0.95, "{task}: {}/{} ({:?})", t.successes, t.trials, t.failures);
    }
}

/// Under the demonstrations' perturbation (`gen-demos --noise 1 --detour 0.06`) the observable
/// demonstrator's grasps must hold up too: before its closing waited for the pads to be over the
/// object and latched the touch, the perturbed arm closed them beside the chip and broke it when
/// it came back (43 of these 60 chips succeeded with the latch alone, 55 with both).
#[test]
fn the_observable_demonstrator_grasps_under_the_demonstrations_perturbation() {
    use sim::expert::Scripted;
    use sim::trial::{ActionNoise, Perturbation};
    let noise = ActionNoise::scaled(1.0).with_detour(0.06);
    for task in [TaskKind::Chip, TaskKind::Cherry] {
        let mut t = Tally::default();
        for seed in 2000..2060 {
            let mut env = Env::new(task, EnvConfig::tiny());
            env.reset(seed);
            let mut ctrl = Scripted::new(Policy::Observable, &env, seed);
            let mut perturbation = Perturbation::new(task, seed, noise);
            let outcome = loop {
                let a = perturbation.apply(ctrl.act(&env), env.frame()).unwrap();
                if let Some(o) = env.step_headless(&a).unwrap() {
                    break o;
                }
            };
            t.add(&sim::trial::TrialResult { task, seed, outcome, frames: env.frame() });
        }
        assert!(t.rate() >= 0.85, "{task}: {}/{} ({:?})", t.successes, t.trials, t.failures);
    }
}

#[test]
fn open_loop_without_force_feedback_fails_measurably_more() {
    for task in [TaskKind::Chip, TaskKind::Cherry, TaskKind::Wiping] {
        let expert = tally(task, Policy::Expert, 40);
        let open = tally(task, Policy::OpenLoop, 40);
        assert!(open.rate() <= expert.rate() - 0.2, "{task}: open-loop {} vs expert {}", open.rate(), expert.rate());
    }
}

fn rig_at(x: f64, y: f64, z: f64, opening_mm: f64, frame: u32) -> RigSample {
    RigSample {
        tcp: Isometry3::from_parts(Translation3::new(x, y, z), UnitQuaternion::identity()),
        opening_mm,
        accel: 0.0,
        dq6: 0.0,
        frame,
    }
}

fn at_object(trial: &Trial) -> (f64, f64, f64) {
    let p = trial.state.object_pos;
    (p.x, p.y, p.z)
}

#[test]
fn squeezing_too_hard_breaks_the_chip_and_crushes_the_cherry() {
    let pad = PadParams::default();
    for (task, reason) in [(TaskKind::Chip, FailureReason::Broken), (TaskKind::Cherry, FailureReason::Crushed)] {
        let mut trial = Trial::new(task, 3);
        let (w, _, _) = trial.grasp_geometry();
        let (x, y, z) = at_object(&trial);
        trial.step(&pad, &rig_at(x, y, z, w - 8.0, 1));
        assert_eq!(trial.state.outcome, Some(Err(reason)), "{task}");
    }
}

#[test]
fn a_lifted_object_with_too_little_grip_drops_and_a_far_release_misplaces() {
    let pad = PadParams::default();
    let mut trial = Trial::new(TaskKind::Cherry, 5);
    let (w, _, _) = trial.grasp_geometry();
    let (x, y, z) = at_object(&trial);
    // A moderate grip, lifted: held.
    let squeeze = 2.0;
    trial.step(&pad, &rig_at(x, y, z, w - squeeze, 1));
    trial.step(&pad, &rig_at(x, y, z + 5.0, w - squeeze, 2));
    assert_eq!(trial.state.object, ObjectState::Held);
    // Opening high above the table: dropped.
    let mut dropped = trial.clone();
    dropped.step(&pad, &rig_at(x, y, z + 60.0, w + 5.0, 3));
    assert_eq!(dropped.state.outcome, Some(Err(FailureReason::Dropped)));
    // Opening low, but away from the plate: misplaced.
    let mut misplaced = trial.clone();
    misplaced.step(&pad, &rig_at(x, y, z + 3.0, w + 5.0, 3));
    assert_eq!(misplaced.state.outcome, Some(Err(FailureReason::Misplaced)));
    // Opening low over the plate: placed.
    let (c, _, top) = PLATE;
    trial.step(&pad, &rig_at(c[0], c[1], z + top + 2.0, w - squeeze, 3));
    trial.step(&pad, &rig_at(c[0], c[1], z + top + 2.0, w + 5.0, 4));
    assert_eq!(trial.state.outcome, Some(Ok(())));
}

#[test]
fn wiping_fails_on_excess_force_and_on_lost_contact() {
    let pad = PadParams::default();
    let trial = Trial::new(TaskKind::Wiping, 2);
    let TaskParams::Wiping { board_offset_mm, foam_stiffness, .. } = trial.params else { unreachable!() };
    let board = BOARD_Z_MM + board_offset_mm;
    let press = |f: f64| board + ERASER_REACH_MM - f / foam_stiffness;
    let opening = 30.0 - 0.32;
    let mut hard = trial.clone();
    hard.step(&pad, &rig_at(250.0, 0.0, press(9.0), opening, 1));
    assert_eq!(hard.state.outcome, Some(Err(FailureReason::ExcessForce)));
    let mut lift = trial.clone();
    lift.step(&pad, &rig_at(230.0, -18.0, press(5.0), opening, 1));
    for f in 2..10 {
        lift.step(&pad, &rig_at(235.0, -18.0, press(5.0) + 10.0, opening, f));
    }
    assert_eq!(lift.state.outcome, Some(Err(FailureReason::LostContact)));
}

#[test]
fn pens_drop_below_the_band_and_the_clock_runs_out() {
    let pad = PadParams::default();
    let mut trial = Trial::new(TaskKind::Twirling, 1);
    // Gripper wide open after the settling second: the pens fall.
    trial.step(&pad, &rig_at(250.0, 0.0, 100.0, 9.0, 31));
    assert_eq!(trial.state.outcome, Some(Err(FailureReason::Dropped)));
    let mut idle = Trial::new(TaskKind::Chip, 1);
    assert_eq!(idle.finish(), Err(FailureReason::Timeout));
}

#[test]
fn the_environment_yields_every_observation_stream() {
    let mut env = Env::new(TaskKind::Cherry, EnvConfig::tiny());
    let obs = env.reset(4);
    assert_eq!((obs.cameras.overhead.width(), obs.cameras.wrist.height()), (64, 64));
    let left = obs.tactile.sensor(tactile_io::payload::Side::Left);
    assert_eq!((left.image.width(), left.image.height()), (64, 112));
    assert!(!obs.contact);
    let q = env.rig().arm.q.map(|v| v as f32);
    let step = env.step(&Action::new(&q).unwrap()).unwrap();
    assert_eq!(step.obs.time.0, 33_333_333);
    // The same seed gives the same observations.
    let mut again = Env::new(TaskKind::Cherry, EnvConfig::tiny());
    assert_eq!(again.reset(4), obs);
}

#[test]
fn demonstrations_are_reproducible_and_readable() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("a.mcap"), dir.path().join("b.mcap"));
    let ra = record_demo(TaskKind::Twirling, Policy::Expert, 7, EnvConfig::tiny(), &a).unwrap();
    record_demo(TaskKind::Twirling, Policy::Expert, 7, EnvConfig::tiny(), &b).unwrap();
    assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
    let reader = EpisodeReader::open(&a).unwrap();
    assert_eq!(reader.index().meta.task, "twirling");
    assert_eq!(reader.index().outcome.success, Some(ra.outcome.is_ok()));
    let frames = reader.frames(SyncConfig::default()).unwrap().count();
    assert_eq!(frames as u32, ra.frames);
}

#[test]
fn every_task_home_pose_is_reached_by_the_ik() {
    // There is no fallback pose any more: each home target must solve, and the solved joints
    // must put the tool where the target says (an unverified seed pose used to stand in).
    for task in TaskKind::ALL {
        let q = sim::env::home(task).unwrap_or_else(|e| panic!("{task:?}: {e}"));
        let tcp = sim::piper::tcp_pose(&[q[0], q[1], q[2], q[3], q[4], q[5]]);
        let down = (tcp.rotation * nalgebra::Vector3::z()).z;
        assert!(down < -0.999, "{task:?}: the tool points down ({down})");
        let env = Env::new(task, EnvConfig::tiny());
        let p = tcp.translation.vector;
        let rig = sim::piper::tcp_pose(&env.rig().arm.arm()).translation.vector;
        assert!((p - rig).norm() < 1e-6, "{task:?}: the environment starts at the solved home");
    }
}
