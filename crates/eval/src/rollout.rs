//! Force rollouts (paper Figure `fig:tactile_prediction`): along one whole episode of a task
//! (the privileged expert on the first test condition, so every method sees the same
//! observations), each method with a tactile stream predicts the next 32 steps of touch at
//! every chunk boundary with joint sampling; `R_tac` decodes the predicted latents, and the
//! predicted resultant force magnitude is drawn against the measured one.

use std::path::Path;

use burn::tensor::Device;
use deploy::{PolicyRuntime, RuntimeOptions};
use serde::Serialize;
use sim::env::EnvConfig;
use sim::expert::Policy as Scripted;
use sim::tasks::TaskKind;
use tactile_io::payload::{Observation, TactileFrame};

use crate::EvalError;

/// Mean of the two pads' `|F_resultant|`, N.
pub fn grip_force_n(t: &TactileFrame) -> f64 {
    t.sensors().iter().map(|s| f64::from(s.wrench.force_norm())).sum::<f64>() / t.sensors().len() as f64
}

/// One method's predicted curve.
#[derive(Clone, Debug, Serialize)]
pub struct Curve {
    /// Method name.
    pub method: String,
    /// Predicted force per tick (`None` before the first prediction covers it), N.
    pub predicted_n: Vec<Option<f64>>,
    /// Mean absolute error against the measurement over the covered ticks, N.
    pub mae_n: f64,
}

/// The rollout of one task.
#[derive(Clone, Debug, Serialize)]
pub struct Rollout {
    /// Task name.
    pub task: String,
    /// The episode's seed.
    pub seed: u64,
    /// Time of each tick, s.
    pub time_s: Vec<f64>,
    /// Measured force per tick, N.
    pub measured_n: Vec<f64>,
    /// Every method's prediction.
    pub curves: Vec<Curve>,
}

/// The expert episode of `task` trial `seed` and every `(name, checkpoint)` method's predictions
/// along it (methods without a tactile stream are skipped).
pub fn force_rollout(
    task: TaskKind,
    seed: u64,
    env: EnvConfig,
    methods: &[(String, std::path::PathBuf)],
    horizon_steps: usize,
    device: &Device,
) -> Result<Rollout, EvalError> {
    let mut observations: Vec<Observation> = Vec::new();
    sim::trial::run_trial(task, Scripted::Expert, seed, env, |o, _| observations.push(o.clone()))?;
    let measured_n: Vec<f64> = observations.iter().map(|o| grip_force_n(&o.tactile)).collect();
    let time_s: Vec<f64> = observations.iter().map(|o| o.time.secs()).collect();
    let mut curves = Vec::new();
    for (name, path) in methods {
        let mut rt = PolicyRuntime::load(path, device, RuntimeOptions { predict_tactile: true, ..Default::default() })?;
        if !rt.variant().has_tactile() {
            continue;
        }
        rt.reset(task.prompt())?;
        let mut predicted: Vec<Option<f64>> = vec![None; observations.len()];
        for (k, o) in observations.iter().enumerate() {
            rt.observe(o)?;
            if k % horizon_steps.max(1) == 0 {
                let chunk = rt.infer(o, seed ^ k as u64)?;
                if let Some(p) = chunk.prediction {
                    for (i, f) in p.force_n.iter().take(horizon_steps).enumerate() {
                        if let Some(slot) = predicted.get_mut(k + 1 + i) {
                            *slot = Some((f64::from(f[0]) + f64::from(f[1])) / 2.0);
                        }
                    }
                }
            }
        }
        let errs: Vec<f64> = predicted.iter().zip(&measured_n).filter_map(|(p, m)| p.map(|p| (p - m).abs())).collect();
        let mae_n = errs.iter().sum::<f64>() / errs.len().max(1) as f64;
        curves.push(Curve { method: name.clone(), predicted_n: predicted, mae_n });
    }
    Ok(Rollout { task: task.name().into(), seed, time_s, measured_n, curves })
}

impl Rollout {
    /// `<dir>/force_rollout_<task>.{png,svg}`.
    pub fn save_figure(&self, dir: &Path) -> Result<(), EvalError> {
        let title = format!("{}: predicted vs measured grip force (seed {})", self.task, self.seed);
        let mut chart = plots::LineChart::new(title, "time (s)", "|F| resultant, mean of pads (N)").with(
            plots::Series::new("measured", self.time_s.iter().copied().zip(self.measured_n.iter().copied()).collect()),
        );
        for c in &self.curves {
            let points: Vec<(f64, f64)> =
                self.time_s.iter().zip(&c.predicted_n).filter_map(|(t, p)| p.map(|p| (*t, p))).collect();
            let label = format!("{} (MAE {:.2} N)", crate::report::display_name(&c.method), c.mae_n);
            chart = chart.with(plots::Series::new(label, points).dashed());
        }
        chart.save(dir.join(format!("force_rollout_{}", self.task)))?;
        Ok(())
    }
}
