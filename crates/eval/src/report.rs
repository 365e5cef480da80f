//! The run's outputs: `results.json` and `results.csv` (one row per trial), and `tables.md`
//! with the success tables shaped like the paper's `tab:main_success` (methods x tasks +
//! average) and `tab:ablation_success` (TacWAM and its staged ablations on chip and wiping),
//! every cell with its Wilson 95% interval.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use serde::Serialize;
use sim::tasks::TaskKind;

use crate::EvalError;
use crate::run::TrialRow;
use crate::wilson::wilson95;

/// The paper's name of a method (variants and the scripted references); others unchanged.
pub fn display_name(method: &str) -> String {
    match method {
        "tacwam" => "TacWAM",
        "fast_wam" => "Fast-WAM",
        "vt_wam" => "VT-WAM",
        "vla" => "VLA",
        "wo_history" => "w/o History",
        "wo_history_attn_at" => "w/o History + Attn-AT",
        "wo_history_attn_vt" => "w/o History + Attn-VT",
        "expert" => "scripted expert (privileged)",
        "open-loop" => "open-loop script (vision only)",
        other => other,
    }
    .to_string()
}

/// Successes and trials of one (method, task) cell.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Cell {
    /// Successes.
    pub successes: u32,
    /// Trials.
    pub trials: u32,
}

impl Cell {
    /// Success rate.
    pub fn rate(&self) -> f64 {
        f64::from(self.successes) / f64::from(self.trials.max(1))
    }

    /// `45.0% [25.8, 65.8]`.
    pub fn markdown(&self) -> String {
        let (lo, hi) = wilson95(self.successes, self.trials);
        format!("{:.1}% [{:.1}, {:.1}]", 100.0 * self.rate(), 100.0 * lo, 100.0 * hi)
    }
}

/// Cells by method, then task.
pub type Cells = BTreeMap<String, BTreeMap<String, Cell>>;

/// Tallies the rows.
pub fn cells(rows: &[TrialRow]) -> Cells {
    let mut out = Cells::new();
    for r in rows {
        let c = out.entry(r.method.clone()).or_default().entry(r.task.clone()).or_default();
        c.trials += 1;
        c.successes += u32::from(r.success);
    }
    out
}

fn table(title: &str, methods: &[&str], tasks: &[TaskKind], cells: &Cells) -> String {
    let mut s = format!("### {title}\n\n| Method |");
    for t in tasks {
        let _ = write!(s, " {} |", capitalized(t.name()));
    }
    s.push_str(" Avg. |\n|---|");
    s.push_str(&"---|".repeat(tasks.len() + 1));
    s.push('\n');
    for m in methods {
        let _ = write!(s, "| {} |", display_name(m));
        let mut rates = Vec::new();
        let mut pooled = Cell::default();
        for t in tasks {
            let c = cells.get(*m).and_then(|c| c.get(t.name())).copied().unwrap_or_default();
            if c.trials == 0 {
                s.push_str(" - |");
                continue;
            }
            rates.push(c.rate());
            pooled.successes += c.successes;
            pooled.trials += c.trials;
            let _ = write!(s, " {} |", c.markdown());
        }
        // The paper's average is the mean of the task rates; the interval is the pooled one.
        if rates.is_empty() {
            s.push_str(" - |\n");
        } else {
            let mean = rates.iter().sum::<f64>() / rates.len() as f64;
            let (lo, hi) = wilson95(pooled.successes, pooled.trials);
            let _ = writeln!(s, " {:.1}% [{:.1}, {:.1}] |", 100.0 * mean, 100.0 * lo, 100.0 * hi);
        }
    }
    s
}

fn capitalized(name: &str) -> String {
    let mut c = name.chars();
    c.next().map(|f| f.to_uppercase().collect::<String>() + c.as_str()).unwrap_or_default()
}

/// Main-table order: baselines, then TacWAM (as the paper lists them), then anything else.
const MAIN_ORDER: [&str; 5] = ["vla", "fast_wam", "rdp", "vt_wam", "tacwam"];
const ABLATION_ORDER: [&str; 4] = ["tacwam", "wo_history", "wo_history_attn_at", "wo_history_attn_vt"];
const REFERENCES: [&str; 2] = ["expert", "open-loop"];

/// `tables.md` for `rows` of a run with `header` (seed, trials, wall time...).
pub fn tables_markdown(rows: &[TrialRow], tasks: &[TaskKind], header: &str) -> String {
    let cells = cells(rows);
    let mut methods: Vec<&str> = Vec::new();
    for r in rows {
        if !methods.contains(&r.method.as_str()) {
            methods.push(&r.method);
        }
    }
    let mut main: Vec<&str> = MAIN_ORDER.iter().copied().filter(|m| methods.contains(m)).collect();
    main.extend(
        methods
            .iter()
            .copied()
            .filter(|m| !MAIN_ORDER.contains(m) && !ABLATION_ORDER.contains(m) && !REFERENCES.contains(m)),
    );
    let mut s = format!(
        "# Closed-loop success rates\n\n{header}\n\nEach cell: success rate over the trials, with its Wilson 95% interval in brackets. Avg.: the mean of the task rates (as in the paper), with the Wilson interval of the pooled trials.\n\n"
    );
    if !main.is_empty() {
        s.push_str(&table("Main results (shaped like `tab:main_success`)", &main, tasks, &cells));
        s.push('\n');
    }
    let ablations: Vec<&str> = ABLATION_ORDER.iter().copied().filter(|m| methods.contains(m)).collect();
    if ablations.len() > 1 && ablations[0] == "tacwam" {
        let chosen: Vec<TaskKind> =
            [TaskKind::Chip, TaskKind::Wiping].into_iter().filter(|t| tasks.contains(t)).collect();
        let chosen = if chosen.is_empty() { tasks.to_vec() } else { chosen };
        s.push_str(&table("Ablations (shaped like `tab:ablation_success`)", &ablations, &chosen, &cells));
        s.push('\n');
    }
    let refs: Vec<&str> = REFERENCES.iter().copied().filter(|m| methods.contains(m)).collect();
    if !refs.is_empty() {
        s.push_str(&table("Scripted references (same conditions)", &refs, tasks, &cells));
        s.push('\n');
    }
    s
}

/// Writes `value` as pretty JSON to `path`.
pub fn write_json<T: Serialize + ?Sized>(path: &Path, value: &T) -> Result<(), EvalError> {
    let json = serde_json::to_string_pretty(value).map_err(|source| EvalError::Json { path: path.into(), source })?;
    std::fs::write(path, json).map_err(|source| EvalError::Io { path: path.into(), source })
}

/// Writes a CSV table to `path` through the csv crate (a cell with a comma or quote stays one
/// cell).
pub fn write_csv(path: &Path, header: &[&str], rows: impl IntoIterator<Item = Vec<String>>) -> Result<(), EvalError> {
    let csv_err = |source| EvalError::Csv { path: path.into(), source };
    let mut csv = csv::Writer::from_writer(Vec::new());
    csv.write_record(header).map_err(csv_err)?;
    for r in rows {
        csv.write_record(&r).map_err(csv_err)?;
    }
    let bytes = csv.into_inner().map_err(|e| csv_err(e.into_error().into()))?;
    std::fs::write(path, bytes).map_err(|source| EvalError::Io { path: path.into(), source })
}

/// Writes `results.json`, `results.csv` and `tables.md` into `dir`.
pub fn write_results(dir: &Path, rows: &[TrialRow], tasks: &[TaskKind], header: &str) -> Result<(), EvalError> {
    write_json(&dir.join("results.json"), rows)?;
    let columns = [
        "method",
        "task",
        "trial",
        "seed",
        "success",
        "failure_reason",
        "ticks",
        "interventions",
        "late_chunk",
        "sensor_stall",
        "joint_limit",
        "speed",
        "policy_error",
        "chunks",
        "touch_replans",
        "latency_p50_ms",
        "latency_p99_ms",
        "latency_max_ms",
        "delay_ticks",
        "accel_boundary_mean",
        "accel_boundary_max",
        "accel_mean",
        "accel_max",
        "wall_s",
        "record",
    ];
    let cells = rows.iter().map(|r| {
        let n = |k: &str| r.interventions.get(k).copied().unwrap_or(0).to_string();
        let total: u64 = r.interventions.values().sum();
        vec![
            r.method.clone(),
            r.task.clone(),
            r.trial.to_string(),
            r.seed.to_string(),
            r.success.to_string(),
            r.failure_reason.clone().unwrap_or_default(),
            r.ticks.to_string(),
            total.to_string(),
            n("late_chunk"),
            n("sensor_stall"),
            n("joint_limit"),
            n("speed"),
            n("policy_error"),
            r.chunks.to_string(),
            r.touch_replans.to_string(),
            format!("{:.3}", r.latency.p50_ms),
            format!("{:.3}", r.latency.p99_ms),
            format!("{:.3}", r.latency.max_ms),
            format!("{:.3}", r.delay_ticks),
            format!("{:.3}", r.accel.boundary_mean),
            format!("{:.3}", r.accel.boundary_max),
            format!("{:.3}", r.accel.mean),
            format!("{:.3}", r.accel.max),
            format!("{:.3}", r.wall_s),
            r.record.clone().unwrap_or_default(),
        ]
    });
    write_csv(&dir.join("results.csv"), &columns, cells)?;
    let p = dir.join("tables.md");
    std::fs::write(&p, tables_markdown(rows, tasks, header))
        .map_err(|source| EvalError::Io { path: p.clone(), source })?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_results_cell_with_a_comma_or_a_quote_stays_one_cell() {
        let dir = tempfile::tempdir().unwrap();
        let row = TrialRow {
            method: "tacwam, lr=1e-3".into(),
            task: "chip".into(),
            trial: 0,
            seed: 7,
            success: false,
            failure_reason: Some("broken \"hard\"".into()),
            ticks: 12,
            interventions: BTreeMap::from([("speed".to_string(), 2)]),
            chunks: 3,
            touch_replans: 1,
            latency: Default::default(),
            delay_ticks: 0.0,
            accel: Default::default(),
            wall_s: 0.5,
            record: Some("records/a,b.mcap".into()),
        };
        write_results(dir.path(), &[row], &[TaskKind::Chip], "test").unwrap();
        let mut reader = csv::Reader::from_path(dir.path().join("results.csv")).unwrap();
        let header = reader.headers().unwrap().clone();
        let rec = reader.records().next().unwrap().unwrap();
        assert_eq!(rec.len(), header.len());
        let get = |name: &str| rec.get(header.iter().position(|h| h == name).unwrap()).unwrap().to_string();
        assert_eq!(get("method"), "tacwam, lr=1e-3");
        assert_eq!(get("failure_reason"), "broken \"hard\"");
        assert_eq!(get("record"), "records/a,b.mcap");
        assert_eq!(get("speed"), "2");
    }
}
