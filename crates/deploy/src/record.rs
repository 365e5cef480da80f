//! [`TrialRecorder`]: every tick of a trial into one MCAP episode that opens in Foxglove: the
//! observation streams with the command that went out (the layout of a demonstration, so a
//! trial can be trained on or replayed), plus three JSON channels of the deployment itself:
//! - `/deploy/events`: each intervention (`tick`, `kind`, `joint`, `detail`);
//! - `/deploy/chunk`: each inference call (ticks, sampler, latency);
//! - `/deploy/prediction`: the predicted tactile future of a chunk when joint sampling made one
//!   (`|F|` per pad and future step, and the matching times).

use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use serde_json::json;
use tactile_io::episode::{EpisodeWriter, ExtraChannel, WriterConfig};
use tactile_io::payload::{EpisodeMeta, EpisodeOutcome, Frame, Timestamp};

use crate::DeployError;
use crate::control::{TickRecord, TickSink};

const EVENT_SCHEMA: &str = r#"{"type":"object","properties":{"tick":{"type":"integer"},"kind":{"type":"string"},"joint":{"type":["integer","null"]},"detail":{"type":"string"}}}"#;
const CHUNK_SCHEMA: &str = r#"{"type":"object","properties":{"requested_tick":{"type":"integer"},"adopted_tick":{"type":"integer"},"sampler":{"type":"string"},"latency_ms":{"type":"number"}}}"#;
const PREDICTION_SCHEMA: &str = r#"{"type":"object","properties":{"tick":{"type":"integer"},"time_s":{"type":"array","items":{"type":"number"}},"force_left_n":{"type":"array","items":{"type":"number"}},"force_right_n":{"type":"array","items":{"type":"number"}},"contact_prob":{"type":["number","null"]}}}"#;

/// Writes one trial.
pub struct TrialRecorder {
    path: PathBuf,
    writer: Option<EpisodeWriter<BufWriter<File>>>,
    events: ExtraChannel,
    chunks: ExtraChannel,
    predictions: ExtraChannel,
    period_s: f64,
}

impl TrialRecorder {
    /// Starts `path` (written as `path.partial` until [`TrialRecorder::finish`]).
    pub fn create(path: &Path, meta: EpisodeMeta) -> Result<Self, DeployError> {
        Self::create_with(path, meta, &WriterConfig::default())
    }

    /// [`TrialRecorder::create`] with the writer's settings (the clock, the cameras' mounts for `/tf`).
    pub fn create_with(path: &Path, meta: EpisodeMeta, config: &WriterConfig) -> Result<Self, DeployError> {
        let period_s = 1.0 / meta.fps;
        let mut w = EpisodeWriter::create(path, meta, config).map_err(Box::new)?;
        let events = w.add_json_channel("/deploy/events", "tacwam.Intervention", EVENT_SCHEMA).map_err(Box::new)?;
        let chunks = w.add_json_channel("/deploy/chunk", "tacwam.Chunk", CHUNK_SCHEMA).map_err(Box::new)?;
        let predictions = w
            .add_json_channel("/deploy/prediction", "tacwam.TactilePrediction", PREDICTION_SCHEMA)
            .map_err(Box::new)?;
        Ok(Self { path: path.to_path_buf(), writer: Some(w), events, chunks, predictions, period_s })
    }

    /// The file being written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Writes the outcome and closes the file.
    pub fn finish(mut self, outcome: &EpisodeOutcome) -> Result<(), DeployError> {
        if let Some(w) = self.writer.take() {
            w.finish(outcome).map_err(Box::new)?;
        }
        Ok(())
    }

    fn json(&mut self, ch: ExtraChannel, t: Timestamp, v: serde_json::Value) -> Result<(), DeployError> {
        let w = self.writer.as_mut().ok_or(DeployError::WorkerGone)?;
        w.write_json(ch, t, v.to_string().as_bytes()).map_err(Box::new)?;
        Ok(())
    }
}

impl TickSink for TrialRecorder {
    fn tick(&mut self, r: &TickRecord<'_>) -> Result<(), DeployError> {
        let obs = &r.observation.obs;
        let frame = Frame {
            index: r.tick as u32,
            time: obs.time,
            cameras: obs.cameras.clone(),
            tactile: obs.tactile.clone(),
            joints: obs.joints,
            action: *r.command,
        };
        let w = self.writer.as_mut().ok_or(DeployError::WorkerGone)?;
        w.write_frame(&frame).map_err(Box::new)?;
        for i in r.interventions {
            let v = json!({ "tick": i.tick, "kind": i.kind.name(), "joint": i.joint, "detail": i.detail });
            self.json(self.events, obs.time, v)?;
        }
        if let Some(c) = r.chunk {
            let v = json!({
                "requested_tick": c.requested_tick,
                "adopted_tick": c.adopted_tick,
                "sampler": c.sampler,
                "latency_ms": c.latency_s * 1e3,
            });
            self.json(self.chunks, obs.time, v)?;
            if let Some(p) = &c.prediction {
                let t0 = c.requested_tick as f64 * self.period_s;
                let v = json!({
                    "tick": c.requested_tick,
                    "time_s": (1..=p.force_n.len()).map(|k| t0 + k as f64 * self.period_s).collect::<Vec<_>>(),
                    "force_left_n": p.force_n.iter().map(|f| f[0]).collect::<Vec<_>>(),
                    "force_right_n": p.force_n.iter().map(|f| f[1]).collect::<Vec<_>>(),
                    "contact_prob": p.contact_prob,
                });
                self.json(self.predictions, obs.time, v)?;
            }
        }
        Ok(())
    }
}
