//! Running one seeded trial of a task with a scripted controller, step by step.

use std::collections::BTreeMap;

use tactile_io::payload::{Action, Observation};

use crate::env::{Env, EnvConfig, EnvError};
use crate::expert::{Policy, Scripted};
use crate::tasks::{FailureReason, TaskKind};

/// How a trial ended.
#[derive(Clone, Debug, PartialEq)]
pub struct TrialResult {
    /// The task.
    pub task: TaskKind,
    /// The seed.
    pub seed: u64,
    /// Success, or why not.
    pub outcome: Result<(), FailureReason>,
    /// Frames stepped.
    pub frames: u32,
}

/// Runs `policy` on `task` trial `seed`; `record` sees each observation with the action taken
/// from it (`a_t` for `o_t`), in order.
pub fn run_trial(
    task: TaskKind,
    policy: Policy,
    seed: u64,
    config: EnvConfig,
    record: impl FnMut(&Observation, &Action),
) -> Result<TrialResult, EnvError> {
    run_trial_perturbed(task, policy, seed, config, ActionNoise::NONE, record)
}

/// DART-style perturbation of a recorded trial (Laskey et al., 2017): the environment executes
/// the controller's action plus a slowly varying offset, while the recording keeps the
/// controller's own action. The controller follows its plan (and, for forces, the true state),
/// so after a perturbation its next actions lead back: the demonstrations then show how to
/// recover from the small departures a learned policy makes, which clean demonstrations never
/// contain (the compounding-error problem of behaviour cloning).
///
/// Each component's offset is an AR(1) process `n_{t+1} = rho n_t + sqrt(1 - rho^2) sigma e_t`
/// with stationary std `sigma`: `joint_rad` for J1..J6 and `gripper_mm` for the gripper, each
/// scaled per task ([`ActionNoise::joint_factor`], [`ActionNoise::gripper_factor`]) (none where a tenth of a millimetre already breaks the
/// object or changes the wiping force), seeded by the trial's seed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ActionNoise {
    /// Stationary std of the J1..J6 offsets, rad.
    pub joint_rad: f64,
    /// Stationary std of the gripper offset, mm, before the task factor.
    pub gripper_mm: f64,
    /// Per-frame correlation of the offsets (0.95: a time constant of 20 frames, 0.67 s).
    pub rho: f64,
    /// Std of the approach detour on J1..J3, rad (0: none): see [`ActionNoise::detour`].
    pub detour_rad: f64,
}

/// Frames over which an approach detour rises and falls back to zero (the approach takes 48-75
/// frames and the descent 32-50, so the arm is back on the plan before the gripper closes).
pub const DETOUR_FRAMES: u32 = 70;

impl ActionNoise {
    /// No perturbation.
    pub const NONE: Self = Self { joint_rad: 0.0, gripper_mm: 0.0, rho: 0.0, detour_rad: 0.0 };

    /// `scale` times the reference perturbation: 0.01 rad (about 3 mm at the gripper) on the
    /// arm joints and 0.1 mm on the gripper, correlated over 20 frames.
    pub fn scaled(scale: f64) -> Self {
        Self { joint_rad: 0.01 * scale, gripper_mm: 0.1 * scale, rho: 0.95, detour_rad: 0.0 }
    }

    /// This perturbation plus an **approach detour** of std `rad` on J1..J3. Each trial of a
    /// grasping task (chip, cherry; the others have no object to find) draws one offset
    /// `d ~ N(0, rad^2)` per joint and executes `plan + d sin(pi k / DETOUR_FRAMES)` for frames
    /// `k < DETOUR_FRAMES`: the arm heads somewhere else in mid-approach and is steered back onto
    /// the plan before the descent ends. The reference noise (3 mm) never shows a policy the
    /// 20-30 mm misjudged approaches its first chunks make; 0.06 rad is about 15 mm at the
    /// gripper per joint. The recording keeps the plan, so the data shows the way back from
    /// where a learned policy actually ends up (recovery data in the sense of DART and DAgger).
    pub fn with_detour(self, rad: f64) -> Self {
        Self { detour_rad: rad, ..self }
    }

    /// Whether this perturbs nothing.
    pub fn is_none(&self) -> bool {
        self.joint_rad == 0.0 && self.gripper_mm == 0.0 && self.detour_rad == 0.0
    }

    /// The share of `detour_rad` a task gets: the grasping tasks all, the others none (nothing
    /// there moves between trials: the wiping board's region is fixed and the pens start in the
    /// grip).
    pub fn detour_factor(task: TaskKind) -> f64 {
        if matches!(task, TaskKind::Chip | TaskKind::Cherry) { 1.0 } else { 0.0 }
    }

    /// The detour's offset of J1..J3 at frame `k` for the per-trial draw `d`.
    pub fn detour(d: [f64; 3], k: u32) -> [f64; 3] {
        if k >= DETOUR_FRAMES {
            return [0.0; 3];
        }
        let w = (std::f64::consts::PI * f64::from(k) / f64::from(DETOUR_FRAMES)).sin();
        d.map(|x| x * w)
    }

    /// The share of `joint_rad` a task gets: wiping a quarter (0.01 rad of J2/J3 is about 3 mm
    /// of height, 5-9 N on the foam against a 2-8 N band: the expert failed every wipe at the
    /// full share), the others all.
    pub fn joint_factor(task: TaskKind) -> f64 {
        if task == TaskKind::Wiping { 0.25 } else { 1.0 }
    }

    /// The share of `gripper_mm` a task gets: the chip (20-60 N/mm, breaking at 1.5-3 N) and the
    /// wiping grasp (its squeeze sets the friction that holds the eraser) get none; the cherry
    /// gets all; the pens (a 1.5-2.5 N band) half.
    pub fn gripper_factor(task: TaskKind) -> f64 {
        match task {
            TaskKind::Chip | TaskKind::Wiping => 0.0,
            TaskKind::Cherry => 1.0,
            TaskKind::Twirling => 0.5,
        }
    }
}

/// The perturbation of one trial's executed actions: the AR(1) offsets and the approach detour
/// of `noise`, seeded by the trial's seed (the streams [`run_trial_perturbed`] uses).
pub struct Perturbation {
    noise: ActionNoise,
    rng: rand_chacha::ChaCha8Rng,
    sigma: [f64; 7],
    offset: [f64; 7],
    innovation: f64,
    detour_draw: [f64; 3],
}

impl Perturbation {
    /// The perturbation of trial `seed` of `task`.
    pub fn new(task: TaskKind, seed: u64, noise: ActionNoise) -> Self {
        use rand::SeedableRng;
        let rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ 0xDA27_0000_0000_0001);
        let sigma: [f64; 7] = std::array::from_fn(|i| {
            if i < 6 {
                noise.joint_rad * ActionNoise::joint_factor(task)
            } else {
                noise.gripper_mm * 1e-3 * ActionNoise::gripper_factor(task)
            }
        });
        let innovation = (1.0 - noise.rho * noise.rho).max(0.0).sqrt();
        // The detour has its own stream, so trials without one are the same as before it existed.
        let detour_sigma = noise.detour_rad * ActionNoise::detour_factor(task);
        let detour_draw: [f64; 3] = if detour_sigma > 0.0 {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ 0xDE70_0000_0000_0002);
            std::array::from_fn(|_| detour_sigma * gaussian(&mut rng))
        } else {
            [0.0; 3]
        };
        Self { noise, rng, sigma, offset: [0.0; 7], innovation, detour_draw }
    }

    /// The action executed at `frame` for the commanded `action` (draws the next offsets).
    pub fn apply(&mut self, action: Action, frame: u32) -> Result<Action, EnvError> {
        if self.noise.is_none() {
            return Ok(action);
        }
        for (o, s) in self.offset.iter_mut().zip(self.sigma) {
            *o = self.noise.rho * *o + self.innovation * s * gaussian(&mut self.rng);
        }
        let detour = ActionNoise::detour(self.detour_draw, frame);
        let t = action.target();
        let v: [f32; 7] = std::array::from_fn(|i| {
            let d = if i < 3 { detour[i] } else { 0.0 };
            (f64::from(t[i]) + self.offset[i] + d) as f32
        });
        Action::new(&v).map_err(EnvError::Action)
    }
}

/// [`run_trial`] with the executed actions perturbed by `noise` (the recorded ones are not).
pub fn run_trial_perturbed(
    task: TaskKind,
    policy: Policy,
    seed: u64,
    config: EnvConfig,
    noise: ActionNoise,
    mut record: impl FnMut(&Observation, &Action),
) -> Result<TrialResult, EnvError> {
    let mut env = Env::new(task, config);
    let mut obs = env.reset(seed);
    let mut ctrl = Scripted::new(policy, &env, seed);
    let mut perturbation = Perturbation::new(task, seed, noise);
    loop {
        let action = ctrl.act(&env);
        record(&obs, &action);
        let executed = perturbation.apply(action, env.frame())?;
        let step = env.step(&executed)?;
        if let Some(outcome) = step.outcome {
            return Ok(TrialResult { task, seed, outcome, frames: env.frame() });
        }
        obs = step.obs;
    }
}

/// A standard normal draw (Box-Muller).
fn gaussian(rng: &mut impl rand::Rng) -> f64 {
    let (u1, u2): (f64, f64) = (rng.random::<f64>().max(1e-12), rng.random());
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// [`run_trial`] without rendering any observation (the controllers read privileged state, so
/// outcomes are identical; this is for success-rate checks).
pub fn run_trial_headless(
    task: TaskKind,
    policy: Policy,
    seed: u64,
    config: EnvConfig,
) -> Result<TrialResult, EnvError> {
    let mut env = Env::new(task, config);
    env.reset(seed);
    let mut ctrl = Scripted::new(policy, &env, seed);
    loop {
        let action = ctrl.act(&env);
        if let Some(outcome) = env.step_headless(&action)? {
            return Ok(TrialResult { task, seed, outcome, frames: env.frame() });
        }
    }
}

/// Success counts of many trials.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Tally {
    /// Trials run.
    pub trials: u32,
    /// Successes.
    pub successes: u32,
    /// Failures by reason.
    pub failures: BTreeMap<&'static str, u32>,
}

impl Tally {
    /// Adds one result.
    pub fn add(&mut self, r: &TrialResult) {
        self.trials += 1;
        match r.outcome {
            Ok(()) => self.successes += 1,
            Err(reason) => *self.failures.entry(reason.name()).or_default() += 1,
        }
    }

    /// Successes / trials.
    pub fn rate(&self) -> f64 {
        f64::from(self.successes) / f64::from(self.trials.max(1))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The outcome, the observed joints and the recorded actions of a perturbed cherry trial.
    type Run = (Result<(), FailureReason>, Vec<[f32; 7]>, Vec<[f32; 7]>);

    fn run(noise: ActionNoise) -> Run {
        let (mut joints, mut actions) = (Vec::new(), Vec::new());
        let r = run_trial_perturbed(TaskKind::Cherry, Policy::Expert, 0, EnvConfig::tiny(), noise, |o, a| {
            joints.push(o.joints.position());
            actions.push(a.target());
        })
        .unwrap();
        (r.outcome, joints, actions)
    }

    #[test]
    fn perturbed_trials_move_the_arm_off_the_plan_and_record_the_experts_recovery() {
        let (clean_outcome, clean_joints, clean_actions) = run(ActionNoise::NONE);
        let (outcome, joints, actions) = run(ActionNoise::scaled(1.0));
        assert_eq!(clean_outcome, Ok(()));
        assert_eq!(outcome, Ok(()), "the expert still succeeds under the reference perturbation");
        assert_eq!(actions[0], clean_actions[0], "the first action is the expert's, before any perturbation");
        let dev = joints
            .iter()
            .zip(&clean_joints)
            .flat_map(|(a, b)| a[..6].iter().zip(&b[..6]).map(|(x, y)| (x - y).abs()))
            .fold(0f32, f32::max);
        assert!(dev > 0.005, "the executed trajectory departs from the clean one by {dev} rad");
        // The recorded actions stay on the expert's plan while the arm is off it (the approach
        // is planned in time, not from the arm's state): they are the way back.
        assert_eq!(actions[..50], clean_actions[..50]);
    }

    fn max_dev(a: &[[f32; 7]], b: &[[f32; 7]], frames: std::ops::Range<usize>) -> f32 {
        frames.flat_map(|k| (0..3).map(move |j| (a[k][j] - b[k][j]).abs())).fold(0f32, f32::max)
    }

    #[test]
    fn an_approach_detour_takes_the_arm_off_the_plan_and_back_before_the_grasp() {
        let (_, clean_joints, clean_actions) = run(ActionNoise::NONE);
        let (outcome, joints, actions) = run(ActionNoise::NONE.with_detour(0.06));
        assert_eq!(outcome, Ok(()), "the expert still grasps and places after the detour");
        assert_eq!(actions[..50], clean_actions[..50], "the recording keeps the plan");
        let mid = max_dev(&joints, &clean_joints, 25..45);
        assert!(mid > 0.02, "mid-approach the arm is {mid} rad off the plan at most");
        let back = max_dev(&joints, &clean_joints, 90..100);
        assert!(back < 0.1 * mid, "at the grasp it is back on the plan: {back} rad against {mid} mid-approach");
        // The other tasks have nothing to find: their trials are unchanged.
        let twirl = |n: ActionNoise| {
            let mut joints = Vec::new();
            run_trial_perturbed(TaskKind::Twirling, Policy::Expert, 0, EnvConfig::tiny(), n, |o, _| {
                joints.push(o.joints.position())
            })
            .unwrap();
            joints
        };
        assert_eq!(twirl(ActionNoise::scaled(1.0)), twirl(ActionNoise::scaled(1.0).with_detour(0.06)));
    }
}
