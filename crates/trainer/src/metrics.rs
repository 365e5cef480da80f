//! Per-step metrics as JSON lines and CSV side by side, resume-aware, plus the loss-curve
//! figures drawn from them.

use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use crate::{TrainError, io};

/// One metrics row: named values, `step` first.
pub type Row = Vec<(String, f64)>;

/// A pair of files `<name>.jsonl` and `<name>.csv` with a fixed column set.
#[derive(Debug)]
pub struct MetricsLog {
    jsonl: BufWriter<File>,
    csv: csv::Writer<File>,
    columns: Vec<String>,
    jsonl_path: PathBuf,
    csv_path: PathBuf,
}

impl MetricsLog {
    /// Opens `<dir>/<name>.jsonl` and `.csv` with `columns` (the first must be `step`).
    /// With `resume_after = Some(s)`, rows of steps `<= s` are kept and later ones (written
    /// after the checkpoint a run resumes from) are dropped; otherwise the files start empty.
    pub fn open(dir: &Path, name: &str, columns: &[&str], resume_after: Option<u64>) -> Result<Self, TrainError> {
        std::fs::create_dir_all(dir).map_err(io(dir, "creating folder"))?;
        let jsonl_path = dir.join(format!("{name}.jsonl"));
        let csv_path = dir.join(format!("{name}.csv"));
        let kept: Vec<Row> = match resume_after {
            Some(s) if jsonl_path.exists() => {
                read_rows(&jsonl_path)?.into_iter().filter(|r| step_of(r).is_some_and(|v| v <= s as f64)).collect()
            }
            _ => Vec::new(),
        };
        let open =
            |p: &Path| OpenOptions::new().create(true).write(true).truncate(true).open(p).map_err(io(p, "creating"));
        let mut log = Self {
            jsonl: BufWriter::new(open(&jsonl_path)?),
            csv: csv::Writer::from_writer(open(&csv_path)?),
            columns: columns.iter().map(|c| c.to_string()).collect(),
            jsonl_path,
            csv_path,
        };
        log.csv.write_record(columns).map_err(|e| csv_error(&log.csv_path, e))?;
        for row in kept {
            log.write(&row)?;
        }
        Ok(log)
    }

    /// Appends one row; columns it lacks are written empty in the CSV and left out of the JSON.
    pub fn write(&mut self, row: &[(String, f64)]) -> Result<(), TrainError> {
        let obj: serde_json::Map<String, serde_json::Value> =
            row.iter().map(|(k, v)| (k.clone(), serde_json::json!(v))).collect();
        let path = self.jsonl_path.clone();
        writeln!(self.jsonl, "{}", serde_json::Value::Object(obj)).map_err(io(&path, "writing"))?;
        let cells: Vec<String> = self
            .columns
            .iter()
            .map(|c| row.iter().find(|(k, _)| k == c).map(|(_, v)| format!("{v}")).unwrap_or_default())
            .collect();
        self.csv.write_record(&cells).map_err(|e| csv_error(&self.csv_path, e))
    }

    /// Flushes both files.
    pub fn flush(&mut self) -> Result<(), TrainError> {
        let path = self.jsonl_path.clone();
        self.jsonl.flush().map_err(io(&path, "flushing"))?;
        self.csv.flush().map_err(io(&self.csv_path, "flushing"))
    }
}

/// A CSV write failure (the csv crate's error, I/O underneath, kept as the source).
fn csv_error(path: &Path, e: csv::Error) -> TrainError {
    crate::caused(format!("writing {}", path.display()))(e)
}

/// Reads the rows of a JSON-lines metrics file (keys sorted by name).
///
/// A last line without its newline is a write cut short (a run killed mid-row): it is left out,
/// as it was never completely written; any other line that is not a JSON object is an error
/// naming the file and line.
pub fn read_rows(path: &Path) -> Result<Vec<Row>, TrainError> {
    let text = std::fs::read_to_string(path).map_err(io(path, "reading"))?;
    let complete = match text.rfind('\n') {
        Some(end) => &text[..end],
        None => "",
    };
    let mut rows = Vec::new();
    for (i, line) in complete.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let bad = |detail: String| TrainError::Data { what: format!("{}:{}", path.display(), i + 1), detail };
        let v: serde_json::Value =
            serde_json::from_str(line).map_err(crate::caused(format!("{}:{}", path.display(), i + 1)))?;
        let obj = v.as_object().ok_or_else(|| bad("not a JSON object".into()))?;
        rows.push(obj.iter().filter_map(|(k, v)| v.as_f64().map(|x| (k.clone(), x))).collect());
    }
    Ok(rows)
}

/// The `step` value of a row.
pub fn step_of(row: &[(String, f64)]) -> Option<f64> {
    row.iter().find(|(k, _)| k == "step").map(|p| p.1)
}

/// The `(step, value)` points of one column.
pub fn column(rows: &[Row], name: &str) -> Vec<(f64, f64)> {
    rows.iter()
        .filter_map(|r| {
            let step = step_of(r)?;
            let v = r.iter().find(|(k, _)| k == name)?.1;
            Some((step, v))
        })
        .collect()
}

/// A centred moving average over `window` points (for noisy per-step training losses).
pub fn smooth(points: &[(f64, f64)], window: usize) -> Vec<(f64, f64)> {
    if window <= 1 || points.len() < 2 {
        return points.to_vec();
    }
    let h = window / 2;
    (0..points.len())
        .map(|i| {
            let (a, b) = (i.saturating_sub(h), (i + h + 1).min(points.len()));
            let mean = points[a..b].iter().map(|p| p.1).sum::<f64>() / (b - a) as f64;
            (points[i].0, mean)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(step: u64, loss: f64) -> Row {
        vec![("step".into(), step as f64), ("loss".into(), loss)]
    }

    #[test]
    fn resume_drops_rows_after_the_checkpoint() {
        let dir = tempfile::tempdir().unwrap();
        let mut log = MetricsLog::open(dir.path(), "train", &["step", "loss", "lr"], None).unwrap();
        for s in 1..=5 {
            log.write(&row(s, 1.0 / s as f64)).unwrap();
        }
        log.flush().unwrap();
        drop(log);
        let mut log = MetricsLog::open(dir.path(), "train", &["step", "loss", "lr"], Some(3)).unwrap();
        log.write(&row(4, 9.0)).unwrap();
        log.flush().unwrap();
        let rows = read_rows(&dir.path().join("train.jsonl")).unwrap();
        let steps: Vec<f64> = column(&rows, "loss").iter().map(|p| p.0).collect();
        assert_eq!(steps, [1.0, 2.0, 3.0, 4.0]);
        assert_eq!(column(&rows, "loss")[3].1, 9.0);
        let csv = std::fs::read_to_string(dir.path().join("train.csv")).unwrap();
        assert_eq!(csv.lines().next(), Some("step,loss,lr"));
        assert_eq!(csv.lines().nth(4), Some("4,9,"));
    }

    #[test]
    fn smoothing_keeps_length_and_means() {
        let p: Vec<(f64, f64)> = (0..5).map(|i| (i as f64, i as f64)).collect();
        let s = smooth(&p, 3);
        assert_eq!(s.len(), 5);
        assert_eq!(s[2].1, 2.0);
        assert_eq!(s[0].1, 0.5);
    }

    #[test]
    fn a_row_cut_short_by_a_killed_run_is_left_out_and_the_run_resumes() {
        let dir = tempfile::tempdir().unwrap();
        let mut log = MetricsLog::open(dir.path(), "train", &["step", "loss"], None).unwrap();
        for s in 1..=3 {
            log.write(&row(s, 1.0)).unwrap();
        }
        log.flush().unwrap();
        drop(log);
        // The process died while writing row 4: half a line, no newline.
        let path = dir.path().join("train.jsonl");
        let mut text = std::fs::read_to_string(&path).unwrap();
        text.push_str("{\"loss\":0.5,\"st");
        std::fs::write(&path, &text).unwrap();
        let steps = |rows: &[Row]| rows.iter().filter_map(|r| step_of(r)).collect::<Vec<_>>();
        assert_eq!(steps(&read_rows(&path).unwrap()), [1.0, 2.0, 3.0]);
        let mut log = MetricsLog::open(dir.path(), "train", &["step", "loss"], Some(3)).unwrap();
        log.write(&row(4, 0.5)).unwrap();
        log.flush().unwrap();
        assert_eq!(steps(&read_rows(&path).unwrap()), [1.0, 2.0, 3.0, 4.0]);
        // A complete line that does not parse is still an error naming it, cause attached.
        std::fs::write(&path, "{\"step\": 1}\n{\"step\": 2,}\n").unwrap();
        let e = read_rows(&path).unwrap_err();
        assert!(e.to_string().contains("train.jsonl:2") && std::error::Error::source(&e).is_some(), "{e}");
    }

    #[test]
    fn bad_lines_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("m.jsonl");
        std::fs::write(&p, "{\"step\": 1}\n[1]\n").unwrap();
        let e = read_rows(&p).unwrap_err().to_string();
        assert!(e.contains("m.jsonl:2"), "{e}");
    }
}
