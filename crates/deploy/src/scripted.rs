//! [`ScriptedChunks`]: a policy that plays a fixed action sequence back in chunks, indexed by
//! the observation's time. Replaying a recorded expert through the loop reproduces the
//! expert's trajectory exactly when the loop executes every action at its tick, which is what
//! makes it the loop's reference test.

use tactile_io::payload::{Action, Observation};

use crate::DeployError;
use crate::control::{ChunkPolicy, ChunkRequest};
use crate::runtime::{Chunk, Sampler};

/// Replays `actions[k]` at tick `k` (the last action once the script runs out).
pub struct ScriptedChunks {
    actions: Vec<Action>,
    horizon: usize,
    rate_hz: f64,
}

impl ScriptedChunks {
    /// A script of `actions` served `horizon` at a time at `rate_hz`.
    pub fn new(actions: Vec<Action>, horizon: usize, rate_hz: f64) -> Self {
        Self { actions, horizon, rate_hz }
    }
}

impl ChunkPolicy for ScriptedChunks {
    fn reset(&mut self, _prompt: &str) -> Result<(), DeployError> {
        Ok(())
    }

    fn observe(&mut self, _obs: &Observation) -> Result<(), DeployError> {
        Ok(())
    }

    fn infer(&mut self, obs: &Observation, _request: &ChunkRequest) -> Result<Chunk, DeployError> {
        let Some(last) = self.actions.last() else {
            return Err(DeployError::Input { what: "script".into(), source: "no actions".into() });
        };
        let k = (obs.time.secs() * self.rate_hz).round() as usize;
        let actions = (k..k + self.horizon).map(|i| *self.actions.get(i).unwrap_or(last)).collect();
        Ok(Chunk { actions, prediction: None, sampler: Sampler::Fast, compute_s: 0.0, fast: None })
    }
}
