//! Any policy checkpoint this build deploys, behind one [`ChunkPolicy`]: a TacWAM-family
//! Stage 2 checkpoint ([`PolicyRuntime`]) or an RDP checkpoint ([`RdpPolicy`]), told apart by
//! the checkpoint's kind.

use std::path::Path;

use burn::tensor::Device;
use policy::actions::ActionEncoding;
use tactile_io::payload::Observation;
use tactile_io::stats::DatasetStats;

use crate::DeployError;
use crate::control::{ChunkPolicy, ChunkRequest};
use crate::rdp::RdpPolicy;
use crate::runtime::{Chunk, PolicyRuntime, RuntimeOptions};

/// A loaded policy of either family.
pub enum LoadedPolicy {
    /// A Stage 2 checkpoint (TacWAM and its variants, Fast-WAM, VT-WAM, ...).
    Wam(Box<PolicyRuntime>),
    /// An RDP checkpoint.
    Rdp(Box<RdpPolicy>),
}

impl LoadedPolicy {
    /// Loads the checkpoint `path` (a checkpoint folder or a run folder's latest); `options`
    /// apply to a Stage 2 policy.
    pub fn load(path: &Path, device: &Device, options: RuntimeOptions) -> Result<Self, DeployError> {
        if crate::rdp::is_rdp(path) {
            return Ok(Self::Rdp(Box::new(RdpPolicy::load(path, device)?)));
        }
        Ok(Self::Wam(Box::new(PolicyRuntime::load(path, device, options)?)))
    }

    /// The statistics its inputs and outputs are normalized with.
    pub fn stats(&self) -> &DatasetStats {
        match self {
            Self::Wam(p) => p.stats(),
            Self::Rdp(p) => p.stats(),
        }
    }

    /// Its action encoding.
    pub fn actions(&self) -> &ActionEncoding {
        match self {
            Self::Wam(p) => &p.spec().actions,
            Self::Rdp(p) => &p.spec().actions,
        }
    }

    fn inner(&mut self) -> &mut dyn ChunkPolicy {
        match self {
            Self::Wam(p) => p.as_mut(),
            Self::Rdp(p) => p.as_mut(),
        }
    }

    fn inner_ref(&self) -> &dyn ChunkPolicy {
        match self {
            Self::Wam(p) => p.as_ref(),
            Self::Rdp(p) => p.as_ref(),
        }
    }
}

impl ChunkPolicy for LoadedPolicy {
    fn reset(&mut self, prompt: &str) -> Result<(), DeployError> {
        self.inner().reset(prompt)
    }

    fn observe(&mut self, obs: &Observation) -> Result<(), DeployError> {
        self.inner().observe(obs)
    }

    fn infer(&mut self, obs: &Observation, request: &ChunkRequest) -> Result<Chunk, DeployError> {
        self.inner().infer(obs, request)
    }

    fn guidable(&self) -> bool {
        self.inner_ref().guidable()
    }

    fn fast_level(&self) -> bool {
        self.inner_ref().fast_level()
    }

    fn action_steps(&self) -> Option<usize> {
        self.inner_ref().action_steps()
    }
}
