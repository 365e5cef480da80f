//! [`ExpertRig`]: the simulator as a recording rig, with the privileged expert as the operator,
//! so `cargo xtask record --sim` exercises the recorder exactly as the hardware rig does.

use tactile_io::payload::{EpisodeMeta, EpisodeOutcome, Observation};
use tactile_io::recorder::{RecordError, RecordingRig, RigSample};
use tactile_io::robot::StreamStamps;

use crate::env::{Env, EnvConfig};
use crate::expert::{Policy, Scripted};
use crate::tasks::TaskKind;

/// Seeded trials of one task, one per episode.
pub struct ExpertRig {
    task: TaskKind,
    seed: u64,
    env: Env,
    ctrl: Option<Scripted>,
    obs: Option<Observation>,
    outcome: Option<EpisodeOutcome>,
    last: Option<RigSample>,
    name: String,
}

impl ExpertRig {
    /// Episode `k` is trial `seed + k` of `task`.
    pub fn new(task: TaskKind, seed: u64, config: EnvConfig) -> Self {
        Self {
            task,
            seed,
            env: Env::new(task, config),
            ctrl: None,
            obs: None,
            outcome: None,
            last: None,
            name: format!("sim-piper/{} (expert teleoperator)", task.name()),
        }
    }
}

impl RecordingRig for ExpertRig {
    fn name(&self) -> &str {
        &self.name
    }

    fn begin(&mut self, index: u32) -> Result<EpisodeMeta, RecordError> {
        let seed = self.seed + u64::from(index);
        self.obs = Some(self.env.reset(seed));
        self.ctrl = Some(Scripted::new(Policy::Expert, &self.env, seed));
        self.outcome = None;
        self.last = None;
        Ok(crate::demos::episode_meta(self.task, seed))
    }

    fn next(&mut self) -> Result<RigSample, RecordError> {
        let dev = |detail: String| RecordError::Device { stream: "simulator".into(), detail };
        let (Some(ctrl), Some(obs)) = (self.ctrl.as_mut(), self.obs.take()) else {
            return Err(dev("begin an episode first".into()));
        };
        if let (Some(_), Some(last)) = (&self.outcome, self.last.as_mut()) {
            // The episode is over: the world stands still until the next one begins.
            self.obs = Some(obs);
            last.time = tactile_io::payload::Timestamp(last.time.0 + (1e9 / 30.0) as u64);
            last.stamps = StreamStamps::all(last.time);
            return Ok(last.clone());
        }
        let action = ctrl.act(&self.env);
        let step = self
            .env
            .step(&action)
            .map_err(|e| RecordError::Stream { stream: "simulator".into(), source: std::sync::Arc::new(e) })?;
        if let Some(o) = step.outcome {
            self.outcome = Some(EpisodeOutcome {
                success: Some(o.is_ok()),
                failure_reason: o.err().map(|r| r.name().to_string()),
            });
        }
        let sample = RigSample {
            time: obs.time,
            stamps: StreamStamps::all(obs.time),
            cameras: obs.cameras,
            tactile: obs.tactile,
            joints: obs.joints,
            action,
            missed_ticks: 0,
        };
        self.obs = Some(step.obs);
        self.last = Some(sample.clone());
        Ok(sample)
    }

    fn finished(&self) -> Option<EpisodeOutcome> {
        self.outcome.clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tactile_io::episode::{EpisodeReader, SyncConfig};
    use tactile_io::recorder::{Session, record_ticks};

    #[test]
    fn recorded_episodes_equal_the_demonstrations() {
        let dir = tempfile::tempdir().unwrap();
        let mut rig = ExpertRig::new(TaskKind::Twirling, 7, EnvConfig::tiny());
        let mut session = Session::new(dir.path());
        let mut started = 0u32;
        record_ticks(&mut rig, &mut session, |s, rig| {
            if !s.recording() {
                if started == 2 {
                    return Ok(false);
                }
                let meta = rig.begin(started)?;
                s.start(meta)?;
                started += 1;
            }
            Ok(true)
        })
        .unwrap();
        assert_eq!(session.saved.len(), 2);
        // The same seed through gen-demos' recorder gives the same frames.
        let demo = dir.path().join("demo.mcap");
        crate::demos::record_demo(TaskKind::Twirling, Policy::Expert, 8, EnvConfig::tiny(), &demo).unwrap();
        let read = |p: &std::path::Path| -> Vec<_> {
            EpisodeReader::open(p).unwrap().frames(SyncConfig::default()).unwrap().map(|f| f.unwrap()).collect()
        };
        let (mut a, b) = (read(&session.saved[1]), read(&demo));
        assert_eq!(a.len(), b.len());
        // A live recording is on the wall clock; the frames are the demonstration's, shifted.
        let t0 = a[0].time.0;
        assert!(t0 > 1_600_000_000_000_000_000, "wall-clock ns, got {t0}");
        a.iter_mut().for_each(|f| f.time.0 -= t0);
        assert_eq!(a, b);
        assert_eq!(EpisodeReader::open(&session.saved[1]).unwrap().index().clock, tactile_io::episode::Clock::Unix);
        let meta = EpisodeReader::open(&session.saved[1]).unwrap().index().clone();
        assert_eq!(meta.meta.seed, 8);
        assert_eq!(session.counters().iter().map(|c| c.dropped).sum::<u64>(), 0);
        assert!(session.status_line(30.0).contains("cam 30.0 Hz"));
    }

    #[test]
    fn a_discarded_episode_leaves_no_file() {
        let dir = tempfile::tempdir().unwrap();
        let mut rig = ExpertRig::new(TaskKind::Chip, 0, EnvConfig::tiny());
        let mut session = Session::new(dir.path());
        let meta = rig.begin(0).unwrap();
        session.start(meta).unwrap();
        for _ in 0..5 {
            let s = rig.next().unwrap();
            session.push(&s).unwrap();
        }
        session.discard().unwrap();
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
        assert_eq!(session.discarded, 1);
    }
}
