//! The latency sweep: every learned method under each chunk strategy ([`deploy::Strategy`])
//! at each injected inference delay (in control ticks, on the simulator's virtual clock), the
//! shape of the real-time chunking paper's figure (success against delay per strategy), plus
//! the arm's commanded acceleration at chunk boundaries per strategy. Each point is an ordinary
//! evaluation in its own folder (`<strategy>-d<delay>/`); the sweep adds `sweep.md`,
//! `sweep.csv`, `sweep.json` and the figures `success_vs_delay` and `boundary_accel_vs_delay`
//! (PNG and SVG).

use std::fmt::Write as _;
use std::path::Path;

use burn::tensor::Device;
use deploy::{InferenceDelay, Strategy};
use serde::Serialize;
use sim::tasks::TaskKind;

use crate::EvalError;
use crate::report::{display_name, write_results};
use crate::run::{EvalConfig, MethodSource, TrialRow, run_trials};
use crate::wilson::wilson95;

/// One point of the sweep.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct SweepPoint {
    /// How chunks follow each other.
    pub strategy: Strategy,
    /// Injected inference delay, ticks.
    pub delay_ticks: u64,
}

impl SweepPoint {
    /// The point's folder name: `rtc-d4`.
    pub fn folder(&self) -> String {
        format!("{}-d{}", self.strategy.name(), self.delay_ticks)
    }
}

/// One (method, strategy, delay) cell: pooled over the tasks.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SweepCell {
    /// Method name.
    pub method: String,
    /// Strategy name.
    pub strategy: String,
    /// Injected delay, ticks.
    pub delay_ticks: u64,
    /// Successes over every task's trials.
    pub successes: u32,
    /// Trials.
    pub trials: u32,
    /// Wilson 95% interval of the rate.
    pub wilson: (f64, f64),
    /// Successes per task, in the run's task order.
    pub per_task: Vec<(String, u32, u32)>,
    /// Mean over trials of the mean boundary acceleration, rad/s².
    pub accel_boundary_mean: f64,
    /// Largest boundary acceleration of any trial, rad/s².
    pub accel_boundary_max: f64,
    /// Mean measured delay, ticks.
    pub delay_measured: f64,
    /// Mean actions held per trial (ticks with no action ready).
    pub held_per_trial: f64,
}

impl SweepCell {
    /// Success rate.
    pub fn rate(&self) -> f64 {
        f64::from(self.successes) / f64::from(self.trials.max(1))
    }
}

/// Runs every point: `cfg`'s learned methods (scripted references do not depend on the loop
/// and are left out) with `cfg`'s loop but the point's strategy and delay, each into
/// `cfg.out_dir/<point>/`. `progress(point, done, total, row)` after each trial.
pub fn run_sweep(
    cfg: &EvalConfig,
    points: &[SweepPoint],
    tasks_header: &str,
    device: &Device,
    progress: &(dyn Fn(&SweepPoint, usize, usize, &TrialRow) + Sync),
) -> Result<Vec<SweepCell>, EvalError> {
    let methods: Vec<_> =
        cfg.methods.iter().filter(|m| matches!(m.source, MethodSource::Checkpoint(_))).cloned().collect();
    let mut cells = Vec::new();
    for p in points {
        let mut point = cfg.clone();
        point.methods = methods.clone();
        point.out_dir = cfg.out_dir.join(p.folder());
        point.loop_config.strategy = p.strategy;
        point.loop_config.inference_delay = (p.delay_ticks > 0).then_some(InferenceDelay::Fixed(p.delay_ticks));
        std::fs::create_dir_all(&point.out_dir)
            .map_err(|source| EvalError::Io { path: point.out_dir.clone(), source })?;
        let rows = run_trials(&point, device, &|done, total, row| progress(p, done, total, row))?;
        let header = format!("{tasks_header} Strategy {}, injected delay {} ticks.", p.strategy.name(), p.delay_ticks);
        write_results(&point.out_dir, &rows, &cfg.tasks, &header)?;
        for m in &methods {
            let mine: Vec<&TrialRow> = rows.iter().filter(|r| r.method == m.name).collect();
            cells.push(cell(&m.name, p, &mine, &cfg.tasks));
        }
    }
    Ok(cells)
}

fn cell(method: &str, p: &SweepPoint, rows: &[&TrialRow], tasks: &[TaskKind]) -> SweepCell {
    let successes = rows.iter().filter(|r| r.success).count() as u32;
    let trials = rows.len() as u32;
    let n = f64::from(trials.max(1));
    let per_task = tasks
        .iter()
        .map(|t| {
            let of: Vec<_> = rows.iter().filter(|r| r.task == t.name()).collect();
            (t.name().to_string(), of.iter().filter(|r| r.success).count() as u32, of.len() as u32)
        })
        .collect();
    SweepCell {
        method: method.to_string(),
        strategy: p.strategy.name().to_string(),
        delay_ticks: p.delay_ticks,
        successes,
        trials,
        wilson: wilson95(successes, trials),
        per_task,
        accel_boundary_mean: rows.iter().map(|r| r.accel.boundary_mean).sum::<f64>() / n,
        accel_boundary_max: rows.iter().map(|r| r.accel.boundary_max).fold(0.0, f64::max),
        delay_measured: rows.iter().map(|r| r.delay_ticks).sum::<f64>() / n,
        held_per_trial: rows
            .iter()
            .map(|r| r.interventions.get("late_chunk").copied().unwrap_or(0) as f64)
            .sum::<f64>()
            / n,
    }
}

/// The distinct values of `f` over `cells`, in first-seen order.
fn distinct<T: PartialEq + Clone>(cells: &[SweepCell], f: impl Fn(&SweepCell) -> T) -> Vec<T> {
    let mut out: Vec<T> = Vec::new();
    for c in cells {
        let v = f(c);
        if !out.contains(&v) {
            out.push(v);
        }
    }
    out
}

/// `sweep.md`: per method, success (pooled over tasks, Wilson interval) by strategy and delay,
/// the boundary accelerations, and the held ticks.
pub fn sweep_markdown(cells: &[SweepCell], header: &str) -> String {
    let delays = distinct(cells, |c| c.delay_ticks);
    let strategies = distinct(cells, |c| c.strategy.clone());
    let mut s = format!(
        "# Success against inference delay\n\n{header}\n\nEach success cell: successes over all tasks' trials, the rate and its Wilson 95% interval. The delay is injected in control ticks (1 tick = 1/30 s) on the simulator's virtual clock: a chunk requested at tick t is adopted at t + d. Acceleration: the arm's commanded |Δ²a| / dt² at the two ticks around each chunk switch (largest joint), mean of the trials' means / largest, rad/s².\n\n"
    );
    let cols: String = delays.iter().map(|d| format!(" d = {d} |")).collect();
    let rule = "---|".repeat(delays.len() + 1);
    for m in distinct(cells, |c| c.method.clone()) {
        let _ = writeln!(s, "## {}\n", display_name(&m));
        // One table: a row per strategy, a column per delay, `cell` formatting each point.
        let mut table = |title: &str, cell: &dyn Fn(&SweepCell) -> String| {
            let _ = writeln!(s, "### {title}\n\n| strategy |{cols}\n|{rule}");
            for st in &strategies {
                let _ = write!(s, "| {st} |");
                for &d in &delays {
                    match cells.iter().find(|c| c.method == m && &c.strategy == st && c.delay_ticks == d) {
                        Some(c) => {
                            let _ = write!(s, " {} |", cell(c));
                        }
                        None => s.push_str(" - |"),
                    }
                }
                s.push('\n');
            }
            s.push('\n');
        };
        table("Success", &|c| {
            format!(
                "{}/{} {:.1}% [{:.1}, {:.1}]",
                c.successes,
                c.trials,
                100.0 * c.rate(),
                100.0 * c.wilson.0,
                100.0 * c.wilson.1
            )
        });
        table("Boundary acceleration (mean / max, rad/s²)", &|c| {
            format!("{:.1} / {:.1}", c.accel_boundary_mean, c.accel_boundary_max)
        });
        table("Held ticks per trial (no action ready)", &|c| format!("{:.1}", c.held_per_trial));
    }
    s
}

/// Writes `sweep.md`, `sweep.csv`, `sweep.json` and the two figures into `dir`.
pub fn write_sweep(dir: &Path, cells: &[SweepCell], header: &str) -> Result<(), EvalError> {
    crate::report::write_json(&dir.join("sweep.json"), cells)?;
    let columns = [
        "method",
        "strategy",
        "delay_ticks",
        "successes",
        "trials",
        "rate",
        "wilson_lo",
        "wilson_hi",
        "accel_boundary_mean",
        "accel_boundary_max",
        "delay_measured",
        "held_per_trial",
    ];
    let rows = cells.iter().map(|c| {
        vec![
            c.method.clone(),
            c.strategy.clone(),
            c.delay_ticks.to_string(),
            c.successes.to_string(),
            c.trials.to_string(),
            format!("{:.4}", c.rate()),
            format!("{:.4}", c.wilson.0),
            format!("{:.4}", c.wilson.1),
            format!("{:.3}", c.accel_boundary_mean),
            format!("{:.3}", c.accel_boundary_max),
            format!("{:.3}", c.delay_measured),
            format!("{:.3}", c.held_per_trial),
        ]
    });
    crate::report::write_csv(&dir.join("sweep.csv"), &columns, rows)?;
    let p = dir.join("sweep.md");
    std::fs::write(&p, sweep_markdown(cells, header)).map_err(|source| EvalError::Io { path: p.clone(), source })?;
    let methods = distinct(cells, |c| c.method.clone());
    let series = |y: &dyn Fn(&SweepCell) -> f64| -> Vec<plots::Series> {
        let mut out = Vec::new();
        for m in &methods {
            for st in distinct(cells, |c| c.strategy.clone()) {
                let pts: Vec<(f64, f64)> = cells
                    .iter()
                    .filter(|c| &c.method == m && c.strategy == st)
                    .map(|c| (c.delay_ticks as f64, y(c)))
                    .collect();
                let name = if methods.len() == 1 { st.clone() } else { format!("{} {st}", display_name(m)) };
                out.push(plots::Series::new(name, pts));
            }
        }
        out
    };
    let mut success =
        plots::LineChart::new("Success against inference delay", "delay (ticks of 1/30 s)", "success (%)")
            .y_includes(0.0, 100.0);
    for s in series(&|c| 100.0 * c.rate()) {
        success = success.with(s);
    }
    success.save(dir.join("success_vs_delay"))?;
    let mut accel = plots::LineChart::new(
        "Commanded acceleration at chunk boundaries",
        "delay (ticks of 1/30 s)",
        "mean boundary |Δ²a|/dt² (rad/s²)",
    );
    for s in series(&|c| c.accel_boundary_mean) {
        accel = accel.with(s);
    }
    accel.save(dir.join("boundary_accel_vs_delay"))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cell(strategy: &str, d: u64, successes: u32) -> SweepCell {
        SweepCell {
            method: "tacwam".into(),
            strategy: strategy.into(),
            delay_ticks: d,
            successes,
            trials: 8,
            wilson: wilson95(successes, 8),
            per_task: vec![("chip".into(), successes, 8)],
            accel_boundary_mean: 1.5,
            accel_boundary_max: 4.0,
            delay_measured: d as f64,
            held_per_trial: 0.0,
        }
    }

    #[test]
    fn the_sweep_table_has_a_row_per_strategy_and_a_column_per_delay_and_the_figures_are_written() {
        let cells = vec![cell("sync", 0, 4), cell("sync", 4, 2), cell("rtc", 0, 4), cell("rtc", 4, 3)];
        let md = sweep_markdown(&cells, "test");
        assert!(md.contains("| strategy | d = 0 | d = 4 |"), "{md}");
        assert!(md.contains("| sync | 4/8 50.0%"), "{md}");
        assert!(md.contains("| rtc | 4/8 50.0% [21.5, 78.5] | 3/8 37.5%"), "{md}");
        assert!(md.contains("| rtc | 1.5 / 4.0 | 1.5 / 4.0 |"), "{md}");
        let dir = tempfile::tempdir().unwrap();
        write_sweep(dir.path(), &cells, "test").unwrap();
        for f in ["sweep.md", "sweep.csv", "sweep.json", "success_vs_delay.png", "success_vs_delay.svg"] {
            assert!(dir.path().join(f).is_file(), "{f}");
        }
        let csv = std::fs::read_to_string(dir.path().join("sweep.csv")).unwrap();
        assert_eq!(csv.lines().count(), 5);
        assert!(csv.lines().nth(4).unwrap().starts_with("tacwam,rtc,4,3,8,0.3750"), "{csv}");
    }
}
