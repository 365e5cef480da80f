//! The open-loop replay check: feed a recorded episode's observations to a policy, infer a chunk
//! every `every` frames, and compare the chunk with the actions the demonstrator took, per joint
//! in physical units (J1..J6 in degrees, the gripper in millimetres). Two reference predictors
//! run on the same chunks so that a number means something: **hold** (every action of the chunk
//! is the joint position observed at its start: what a policy that does nothing scores) and
//! **mean** (the dataset's mean action: what a policy that ignores its inputs scores).
//!
//! Per chunk the largest absolute error over its actions (up to the episode's end) is taken,
//! then averaged over the chunks of the episode ("max"), next to the mean absolute error over
//! every compared action ("mae").

use std::path::Path;

use deploy::{ChunkPolicy, ChunkRequest};
use serde::Serialize;
use tactile_io::episode::{EpisodeReader, SyncConfig};
use tactile_io::payload::N_JOINTS;
use tactile_io::stats::DatasetStats;

use crate::EvalError;

/// Per-joint errors of one predictor: J1..J6 in degrees, the gripper in millimetres.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct JointErrors {
    /// Largest error inside each chunk, averaged over the chunks.
    pub max: [f64; N_JOINTS],
    /// Mean absolute error over every compared action.
    pub mae: [f64; N_JOINTS],
}

/// The replay check of one episode.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct EpisodeReplay {
    /// Episode file name.
    pub episode: String,
    /// Task name from the episode's metadata.
    pub task: String,
    /// `train`, `held_out`, or whatever the caller labels it.
    pub split: String,
    /// Chunks inferred.
    pub chunks: usize,
    /// The policy.
    pub policy: JointErrors,
    /// Hold the joint position observed at the chunk's start.
    pub hold: JointErrors,
    /// The dataset's mean action.
    pub mean: JointErrors,
}

#[derive(Default)]
struct Acc {
    max_sum: [f64; N_JOINTS],
    abs_sum: [f64; N_JOINTS],
    chunks: usize,
    actions: usize,
}

/// Degrees for J1..J6, millimetres for the gripper.
fn display_units(j: usize, v: f64) -> f64 {
    if j < 6 { v.to_degrees() } else { v * 1000.0 }
}

impl Acc {
    fn chunk(&mut self, predicted: &[[f32; N_JOINTS]], truth: &[[f32; N_JOINTS]]) {
        let mut max = [0f64; N_JOINTS];
        for (p, t) in predicted.iter().zip(truth) {
            for j in 0..N_JOINTS {
                let e = f64::from((p[j] - t[j]).abs());
                max[j] = max[j].max(e);
                self.abs_sum[j] += e;
            }
            self.actions += 1;
        }
        for (sum, m) in self.max_sum.iter_mut().zip(max) {
            *sum += m;
        }
        self.chunks += 1;
    }

    fn finish(&self) -> JointErrors {
        let (c, a) = (self.chunks.max(1) as f64, self.actions.max(1) as f64);
        JointErrors {
            max: std::array::from_fn(|j| display_units(j, self.max_sum[j] / c)),
            mae: std::array::from_fn(|j| display_units(j, self.abs_sum[j] / a)),
        }
    }
}

/// The dataset's mean action, from a policy's statistics (the **mean** reference predictor).
pub fn mean_action(stats: &DatasetStats) -> Result<[f32; N_JOINTS], EvalError> {
    stats.actions.mean.as_slice().try_into().map_err(|_| {
        EvalError::Deploy(deploy::DeployError::Model(format!(
            "the policy's action statistics hold {} means, not {N_JOINTS}",
            stats.actions.mean.len()
        )))
    })
}

/// Replays the episode at `path` through `policy`, inferring a chunk every `every` frames (the
/// sampler's noise seeded by the frame index), and compares it with the recorded actions;
/// `mean` is the dataset's mean action ([`mean_action`]). A chunk with a fast level (RDP) is
/// decoded as it runs: its step `i` from the recorded observation of frame `t + i`.
pub fn replay_episode(
    policy: &mut dyn ChunkPolicy,
    mean: [f32; N_JOINTS],
    path: &Path,
    split: &str,
    every: usize,
) -> Result<EpisodeReplay, EvalError> {
    let reader = EpisodeReader::open(path)?;
    let meta = reader.index().meta.clone();
    policy.reset(&meta.prompt)?;
    let frames: Vec<_> = reader.frames(SyncConfig::default())?.collect::<Result<_, _>>()?;
    let (mut pol, mut hold, mut avg) = (Acc::default(), Acc::default(), Acc::default());
    for (t, f) in frames.iter().enumerate() {
        let obs = f.observation();
        policy.observe(&obs)?;
        if t % every.max(1) != 0 {
            continue;
        }
        let mut chunk = policy.infer(&obs, &ChunkRequest::seeded(t as u64))?;
        let truth: Vec<[f32; N_JOINTS]> =
            frames[t..].iter().take(chunk.actions.len()).map(|f| f.action.target()).collect();
        let predicted: Vec<[f32; N_JOINTS]> = match chunk.fast.as_mut() {
            None => chunk.actions.iter().take(truth.len()).map(|a| a.target()).collect(),
            Some(fast) => {
                let mut rows = Vec::with_capacity(truth.len());
                for (i, f) in frames[t..t + truth.len()].iter().enumerate() {
                    match fast.act(i, &f.observation())? {
                        Some(a) => rows.push(a.target()),
                        None => break,
                    }
                }
                rows
            }
        };
        let truth = &truth[..predicted.len()];
        pol.chunk(&predicted, truth);
        hold.chunk(&vec![f.joints.position(); truth.len()], truth);
        avg.chunk(&vec![mean; truth.len()], truth);
    }
    Ok(EpisodeReplay {
        episode: path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default(),
        task: meta.task.clone(),
        split: split.to_string(),
        chunks: pol.chunks,
        policy: pol.finish(),
        hold: hold.finish(),
        mean: avg.finish(),
    })
}

/// One row of the summary: the mean over the episodes of a task and split.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ReplaySummary {
    /// Task.
    pub task: String,
    /// Split.
    pub split: String,
    /// Episodes averaged.
    pub episodes: usize,
    /// The policy, hold and mean predictors, averaged over the episodes.
    pub policy: JointErrors,
    /// See `policy`.
    pub hold: JointErrors,
    /// See `policy`.
    pub mean: JointErrors,
}

/// Averages `replays` per (task, split), in the order they first appear.
pub fn summarize(replays: &[EpisodeReplay]) -> Vec<ReplaySummary> {
    let mut keys: Vec<(String, String)> = Vec::new();
    for r in replays {
        let k = (r.task.clone(), r.split.clone());
        if !keys.contains(&k) {
            keys.push(k);
        }
    }
    let avg = |rs: &[&EpisodeReplay], f: fn(&EpisodeReplay) -> JointErrors| {
        let n = rs.len().max(1) as f64;
        JointErrors {
            max: std::array::from_fn(|j| rs.iter().map(|r| f(r).max[j]).sum::<f64>() / n),
            mae: std::array::from_fn(|j| rs.iter().map(|r| f(r).mae[j]).sum::<f64>() / n),
        }
    };
    keys.into_iter()
        .map(|(task, split)| {
            let rs: Vec<&EpisodeReplay> = replays.iter().filter(|r| r.task == task && r.split == split).collect();
            ReplaySummary {
                episodes: rs.len(),
                policy: avg(&rs, |r| r.policy),
                hold: avg(&rs, |r| r.hold),
                mean: avg(&rs, |r| r.mean),
                task,
                split,
            }
        })
        .collect()
}

/// A Markdown table of `rows`: per task and split, the policy's and the references' per-chunk
/// largest error (averaged over chunks), J1..J6 in degrees, the gripper in millimetres.
pub fn markdown(rows: &[ReplaySummary]) -> String {
    let mut s = String::from(
        "| task | split | episodes | predictor | J1 | J2 | J3 | J4 | J5 | J6 | gripper (mm) |\n|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for r in rows {
        for (name, e) in [("policy", &r.policy), ("hold", &r.hold), ("mean", &r.mean)] {
            let cells: Vec<String> = e.max.iter().map(|v| format!("{v:.2}")).collect();
            s.push_str(&format!("| {} | {} | {} | {name} | {} |\n", r.task, r.split, r.episodes, cells.join(" | ")));
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn errors_are_per_chunk_maxima_averaged_in_display_units() {
        let mut acc = Acc::default();
        let truth = [[0.0; N_JOINTS]; 2];
        let mut p = [[0.0; N_JOINTS]; 2];
        p[1][0] = 0.1;
        p[0][6] = 0.002;
        acc.chunk(&p, &truth);
        acc.chunk(&truth, &truth);
        let e = acc.finish();
        assert!((e.max[0] - 0.1f64.to_degrees() / 2.0).abs() < 1e-4, "{:?}", e.max);
        assert!((e.max[6] - 1.0).abs() < 1e-4, "gripper in mm: {:?}", e.max);
        assert!((e.mae[0] - 0.1f64.to_degrees() / 4.0).abs() < 1e-4);
    }

    #[test]
    fn summaries_average_per_task_and_split_and_print_every_predictor() {
        let ep = |task: &str, split: &str, v: f64| EpisodeReplay {
            episode: "e.mcap".into(),
            task: task.into(),
            split: split.into(),
            chunks: 1,
            policy: JointErrors { max: [v; N_JOINTS], mae: [v; N_JOINTS] },
            hold: JointErrors::default(),
            mean: JointErrors::default(),
        };
        let rows = summarize(&[ep("chip", "train", 1.0), ep("chip", "train", 3.0), ep("chip", "held_out", 5.0)]);
        assert_eq!(rows.len(), 2);
        assert_eq!((rows[0].episodes, rows[0].policy.max[2]), (2, 2.0));
        assert_eq!(rows[1].split, "held_out");
        let md = markdown(&rows);
        assert_eq!(md.lines().count(), 2 + 6);
        assert!(md.contains("| chip | held_out | 1 | policy | 5.00"), "{md}");
    }
}
