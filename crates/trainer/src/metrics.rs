//! Per-step metrics as JSON lines and CSV side by side, resume-aware, plus the loss-curve
//! figures drawn from them.

use std::fs::{File, OpenOptions};
use std::io::{BufRead, BufReader, BufWriter, Write};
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

/// A CSV write failure: the csv crate's errors here are I/O errors underneath.
fn csv_error(path: &Path, e: csv::Error) -> TrainError {
    match e.into_kind() {
        csv::ErrorKind::Io(source) => TrainError::Io { path: path.to_path_buf(), op: "writing", source },
        other => TrainError::Data { what: path.display().to_string(), detail: format!("{other:?}") },
    }
}

/// Reads the rows of a JSON-lines metrics file (keys sorted by name).
pub fn read_rows(path: &Path) -> Result<Vec<Row>, TrainError> {
    let f = File::open(path).map_err(io(path, "opening"))?;
    let mut rows = Vec::new();
    for (i, line) in BufReader::new(f).lines().enumerate() {
        let line = line.map_err(io(path, "reading"))?;
        if line.trim().is_empty() {
            continue;
        }
        let bad = |detail: String| TrainError::Data { what: format!("{}:{}", path.display(), i + 1), detail };
        let v: serde_json::Value = serde_json::from_str(&line).map_err(|e| bad(e.to_string()))?;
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
    fn bad_lines_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("m.jsonl");
        std::fs::write(&p, "{\"step\": 1}\n[1]\n").unwrap();
        let e = read_rows(&p).unwrap_err().to_string();
        assert!(e.contains("m.jsonl:2"), "{e}");
    }
}
