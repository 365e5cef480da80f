//! Fault injection for testing a deployment before it meets a real failure: a policy that
//! stalls on chosen chunks, and a robot whose tactile stream freezes for a while. Both wrap the
//! real thing and change nothing else.

use std::time::Duration;

use tactile_io::payload::{EpisodeOutcome, Observation, TactileFrame, Timestamp};
use tactile_io::robot::{JointLimits, Robot, RobotError, RobotObservation};

use crate::DeployError;
use crate::control::{ChunkPolicy, ChunkRequest};
use crate::runtime::Chunk;

/// A policy whose inference calls number `stall_on` (0-based) take `stall` longer.
pub struct StallingPolicy<P> {
    inner: P,
    stall_on: Vec<u64>,
    stall: Duration,
    calls: u64,
}

impl<P> StallingPolicy<P> {
    /// Wraps `inner`.
    pub fn new(inner: P, stall_on: Vec<u64>, stall: Duration) -> Self {
        Self { inner, stall_on, stall, calls: 0 }
    }

    /// The wrapped policy.
    pub fn into_inner(self) -> P {
        self.inner
    }
}

impl<P: ChunkPolicy> ChunkPolicy for StallingPolicy<P> {
    fn reset(&mut self, prompt: &str) -> Result<(), DeployError> {
        self.calls = 0;
        self.inner.reset(prompt)
    }

    fn observe(&mut self, obs: &Observation) -> Result<(), DeployError> {
        self.inner.observe(obs)
    }

    fn infer(&mut self, obs: &Observation, request: &ChunkRequest) -> Result<Chunk, DeployError> {
        let call = self.calls;
        self.calls += 1;
        if self.stall_on.contains(&call) {
            std::thread::sleep(self.stall);
        }
        self.inner.infer(obs, request)
    }

    fn guidable(&self) -> bool {
        self.inner.guidable()
    }
}

/// A robot whose tactile sensors stop updating for `ticks` observations from observation
/// `from`: they repeat their last reading with its old time stamp, as a stalled driver does.
pub struct TactileDropout<R> {
    inner: R,
    from: u64,
    ticks: u64,
    seen: u64,
    frozen: Option<(TactileFrame, Timestamp)>,
}

impl<R> TactileDropout<R> {
    /// Wraps `inner`.
    pub fn new(inner: R, from: u64, ticks: u64) -> Self {
        Self { inner, from, ticks, seen: 0, frozen: None }
    }

    /// The wrapped robot.
    pub fn inner(&self) -> &R {
        &self.inner
    }
}

impl<R: Robot> Robot for TactileDropout<R> {
    fn name(&self) -> &str {
        self.inner.name()
    }

    fn limits(&self) -> JointLimits {
        self.inner.limits()
    }

    fn max_speed(&self) -> [f64; 7] {
        self.inner.max_speed()
    }

    fn observe(&mut self) -> Result<RobotObservation, RobotError> {
        let mut ro = self.inner.observe()?;
        let k = self.seen;
        self.seen += 1;
        if k + 1 == self.from {
            self.frozen = Some((ro.obs.tactile.clone(), ro.stamps.tactile[0]));
        }
        if (self.from..self.from + self.ticks).contains(&k)
            && let Some((tactile, stamp)) = &self.frozen
        {
            ro.obs.tactile = tactile.clone();
            ro.stamps.tactile = [*stamp; 2];
        }
        Ok(ro)
    }

    fn command(&mut self, action: &tactile_io::payload::Action) -> Result<(), RobotError> {
        self.inner.command(action)
    }

    fn outcome(&self) -> Option<EpisodeOutcome> {
        self.inner.outcome()
    }

    fn emergency_stop(&mut self) -> Result<(), RobotError> {
        self.inner.emergency_stop()
    }
}
