//! Recording demonstrations: a [`RecordingRig`] delivers one synchronized sample of every
//! stream per 30 Hz tick (the simulator with its expert as the operator, or the hardware rig:
//! two V4L2 cameras, two Xense sensors, and a Piper in leader/follower teleoperation whose
//! leader joints become the recorded actions), and a [`Session`] writes episodes to MCAP with
//! start / stop / discard / success marking, per-stream rates and dropped-sample counters.
//!
//! Synchronization on hardware: every source runs on its own thread and keeps its latest
//! sample ([`Latest`]); at each tick the rig takes the newest of each, stamped with the host
//! time it arrived. A stream with nothing new since the previous tick counts as a dropped
//! sample (its previous sample is repeated, as the 30 Hz grid requires).

use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crate::camera::CameraSource;
use crate::episode::{EpisodeError, EpisodeWriter, WriterConfig};
use crate::payload::{Action, CameraFrame, EpisodeMeta, EpisodeOutcome, Frame, JointState, TactileFrame, Timestamp};
use crate::piper::BusListener;
use crate::robot::StreamStamps;
use crate::source::TactileSource;

/// Why recording stopped.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// A device stream is not in a state to record from (no sample yet, no bus frames).
    #[error("{stream}: {detail}")]
    Device {
        /// The stream.
        stream: String,
        /// What is missing.
        detail: String,
    },
    /// A device stream failed with an error of its driver.
    #[error("{stream}: {source}")]
    Stream {
        /// The stream.
        stream: String,
        /// The driver's error (shared: a failed source reports it to every later sample).
        #[source]
        source: SourceError,
    },
    /// Writing failed.
    #[error(transparent)]
    Episode(#[from] Box<EpisodeError>),
    /// A file operation failed.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
}

/// One tick of every stream.
#[derive(Clone, Debug)]
pub struct RigSample {
    /// The tick's time on the rig's clock.
    pub time: Timestamp,
    /// Cameras.
    pub cameras: CameraFrame,
    /// Tactile sensors.
    pub tactile: TactileFrame,
    /// Measured joints (the follower's).
    pub joints: JointState,
    /// The action: the operator's target (leader joints; the simulator's expert).
    pub action: Action,
    /// When each stream's sample arrived (rig clock).
    pub stamps: StreamStamps,
    /// Ticks before this one that the rig could not keep (its loop ran a whole period or more
    /// late). They are absent from the recording, so the reader reports them as gaps, instead of
    /// being crammed in with repeated samples.
    pub missed_ticks: u32,
}

/// What the recorder records from.
pub trait RecordingRig {
    /// A name for the status line.
    fn name(&self) -> &str;
    /// Prepares episode `index` and returns its metadata.
    fn begin(&mut self, index: u32) -> Result<EpisodeMeta, RecordError>;
    /// The next tick (hardware: waits for it).
    fn next(&mut self) -> Result<RigSample, RecordError>;
    /// Set when the episode ended by itself (the simulator's success check).
    fn finished(&self) -> Option<EpisodeOutcome> {
        None
    }

    /// Asks the tactile sensors to take a new zero (the pads must be free); `false`: this rig
    /// has none to take (the default; the simulator).
    fn rezero(&mut self) -> bool {
        false
    }
}

/// Counters of one stream.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct StreamCounter {
    /// Samples that were new at their tick.
    pub fresh: u64,
    /// Ticks that had to repeat the previous sample.
    pub dropped: u64,
    last: Option<Timestamp>,
}

/// A recording session: episodes into one folder.
pub struct Session {
    dir: PathBuf,
    writer: Option<(EpisodeWriter<std::io::BufWriter<std::fs::File>>, PathBuf)>,
    start: Option<Timestamp>,
    /// Wall-clock time of the episode's first frame, ns since the Unix epoch.
    unix_start_ns: Option<u64>,
    frames: u32,
    missed_ticks: u64,
    counters: [StreamCounter; 4],
    /// Episodes saved.
    pub saved: Vec<PathBuf>,
    /// Episodes discarded.
    pub discarded: u32,
}

impl Session {
    /// A session writing into `dir`.
    pub fn new(dir: impl Into<PathBuf>) -> Self {
        Self {
            dir: dir.into(),
            writer: None,
            start: None,
            unix_start_ns: None,
            frames: 0,
            missed_ticks: 0,
            counters: Default::default(),
            saved: Vec::new(),
            discarded: 0,
        }
    }

    /// Whether an episode is being recorded.
    pub fn recording(&self) -> bool {
        self.writer.is_some()
    }

    /// Frames of the current episode.
    pub fn frames(&self) -> u32 {
        self.frames
    }

    /// Ticks of the current episode that the rig missed (see [`RigSample::missed_ticks`]): the
    /// recording has a gap at each.
    pub fn missed_ticks(&self) -> u64 {
        self.missed_ticks
    }

    /// Per-stream counters of the current episode (cameras, tactile left, tactile right, joints).
    pub fn counters(&self) -> &[StreamCounter; 4] {
        &self.counters
    }

    /// The first free `<task>_<NNNNN>.mcap` in the folder.
    pub fn next_path(&self, task: &str) -> PathBuf {
        (0..)
            .map(|i| self.dir.join(format!("{task}_{i:05}.mcap")))
            .find(|p| !p.exists())
            .unwrap_or_else(|| self.dir.join(format!("{task}.mcap")))
    }

    /// Starts an episode.
    pub fn start(&mut self, meta: EpisodeMeta) -> Result<PathBuf, RecordError> {
        if self.writer.is_some() {
            self.discard()?;
        }
        let path = self.next_path(&meta.task);
        // A live recording carries wall-clock time (Foxglove places it on its timeline).
        let config = WriterConfig { clock: crate::episode::Clock::Unix, ..WriterConfig::default() };
        let w = EpisodeWriter::create(&path, meta, &config).map_err(Box::new)?;
        self.writer = Some((w, path.clone()));
        self.start = None;
        self.unix_start_ns = None;
        self.frames = 0;
        self.missed_ticks = 0;
        self.counters = Default::default();
        Ok(path)
    }

    /// Writes one tick (ignored when not recording).
    pub fn push(&mut self, s: &RigSample) -> Result<(), RecordError> {
        let Some((w, _)) = self.writer.as_mut() else { return Ok(()) };
        // The first frame's sample time is pinned to the wall clock (to within one tick: the
        // time between the sample and this call), and later frames keep the rig clock's spacing.
        let start = *self.start.get_or_insert(s.time);
        let unix0 = *self.unix_start_ns.get_or_insert_with(|| {
            std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64)
        });
        if self.frames > 0 {
            // Ticks missed before the episode's first frame are not in it.
            self.missed_ticks += u64::from(s.missed_ticks);
        }
        for (c, (_, t)) in self.counters.iter_mut().zip(s.stamps.named()) {
            if c.last.is_some_and(|l| t <= l) {
                c.dropped += 1;
            } else {
                c.fresh += 1;
            }
            c.last = Some(t);
        }
        let frame = Frame {
            // The slot: written frames plus the ticks missed between them.
            index: u32::try_from(u64::from(self.frames) + self.missed_ticks).unwrap_or(u32::MAX),
            time: Timestamp(unix0 + s.time.0.saturating_sub(start.0)),
            cameras: s.cameras.clone(),
            tactile: s.tactile.clone(),
            joints: s.joints,
            action: s.action,
        };
        w.write_frame(&frame).map_err(Box::new)?;
        self.frames += 1;
        Ok(())
    }

    /// Ends the episode with `outcome` and keeps it.
    pub fn stop(&mut self, outcome: &EpisodeOutcome) -> Result<Option<PathBuf>, RecordError> {
        let Some((w, path)) = self.writer.take() else { return Ok(None) };
        w.finish(outcome).map_err(Box::new)?;
        self.saved.push(path.clone());
        Ok(Some(path))
    }

    /// Drops the current episode (its partial file is removed).
    pub fn discard(&mut self) -> Result<(), RecordError> {
        if let Some((w, path)) = self.writer.take() {
            drop(w);
            let mut partial = path.into_os_string();
            partial.push(".partial");
            let partial = PathBuf::from(partial);
            if partial.exists() {
                std::fs::remove_file(&partial).map_err(|source| RecordError::Io { path: partial, source })?;
            }
            self.discarded += 1;
        }
        Ok(())
    }

    /// One line for a terminal: frames, seconds, missed ticks, per-stream fresh rate and drops.
    pub fn status_line(&self, fps: f64) -> String {
        let names = ["cam", "tac L", "tac R", "joints"];
        let secs = (f64::from(self.frames) + self.missed_ticks as f64) / fps;
        let streams: Vec<String> = self
            .counters
            .iter()
            .zip(names)
            .map(|(c, n)| {
                let total = (c.fresh + c.dropped).max(1) as f64;
                format!("{n} {:.1} Hz ({} dropped)", fps * c.fresh as f64 / total, c.dropped)
            })
            .collect();
        let missed = match self.missed_ticks {
            0 => String::new(),
            n => format!(" ({n} ticks missed: the loop ran late)"),
        };
        format!("{} frames {:.1} s{missed} | {}", self.frames, secs, streams.join(" | "))
    }
}

/// A source's error, shared between the thread that hit it and every later reader.
pub type SourceError = Arc<dyn std::error::Error + Send + Sync>;

/// The newest sample with its arrival time, and the source's error once it failed.
type Slot<T> = Arc<Mutex<(Option<(Instant, T)>, Option<SourceError>)>>;

/// The newest sample of a source running on its own thread, with the host time it arrived.
pub struct Latest<T> {
    slot: Slot<T>,
    _thread: JoinHandle<()>,
}

impl<T: Clone + Send + 'static> Latest<T> {
    /// Runs `read` in a loop on a thread (until it errors; the error is kept).
    pub fn spawn<E: std::error::Error + Send + Sync + 'static>(
        mut read: impl FnMut() -> Result<T, E> + Send + 'static,
    ) -> Self {
        let slot: Slot<T> = Arc::new(Mutex::new((None, None)));
        let s = slot.clone();
        let thread = std::thread::spawn(move || {
            loop {
                match read() {
                    Ok(v) => crate::lock(&s).0 = Some((Instant::now(), v)),
                    Err(e) => {
                        crate::lock(&s).1 = Some(Arc::new(e));
                        return;
                    }
                }
            }
        });
        Self { slot, _thread: thread }
    }

    /// The newest sample and when it arrived, or the source's error.
    pub fn get(&self) -> Result<Option<(Instant, T)>, SourceError> {
        let g = crate::lock(&self.slot);
        match (&g.0, &g.1) {
            (_, Some(e)) => Err(e.clone()),
            (v, None) => Ok(v.clone()),
        }
    }
}

/// The camera and tactile streams of the rig, each on its own thread, sampled at ticks.
pub struct SensorHub {
    cameras: [Latest<crate::payload::RgbImage>; 2],
    tactile: [Latest<crate::payload::SensorReading>; 2],
    /// Re-zero requests to the tactile threads (left, right).
    rezero: [std::sync::mpsc::Sender<()>; 2],
    epoch: Instant,
}

/// One tick's camera and tactile samples with their arrival stamps (tactile left, right).
pub type SensorSample = (CameraFrame, TactileFrame, Timestamp, [Timestamp; 2]);

impl SensorHub {
    /// Starts every source.
    pub fn new(cameras: [Box<dyn CameraSource>; 2], tactile: [Box<dyn TactileSource + Send>; 2]) -> Self {
        let cameras = cameras.map(|mut c| Latest::spawn(move || c.next_image().map(|(_, img)| img)));
        let [left, right] = tactile;
        let spawn = |mut t: Box<dyn TactileSource + Send>| {
            let (tx, rx) = std::sync::mpsc::channel::<()>();
            // A request is served between two readings, on the thread that owns the source.
            let latest = Latest::spawn(move || {
                while rx.try_recv().is_ok() {
                    t.rezero()?;
                }
                t.next_reading(Timestamp(0)).map(|(_, r)| r)
            });
            (latest, tx)
        };
        let ((l, ltx), (r, rtx)) = (spawn(left), spawn(right));
        Self { cameras, tactile: [l, r], rezero: [ltx, rtx], epoch: Instant::now() }
    }

    /// Asks both tactile sources to take a new zero (the pads must be free), each between two
    /// of its readings. A source whose thread has stopped reports its error at the next
    /// [`SensorHub::sample`].
    pub fn rezero_tactile(&self) {
        for tx in &self.rezero {
            // A stopped thread keeps its error for `sample`.
            let _ = tx.send(());
        }
    }

    /// `t` on the hub's clock (ns since it started).
    pub fn stamp(&self, t: Instant) -> Timestamp {
        Timestamp(t.saturating_duration_since(self.epoch).as_nanos() as u64)
    }

    /// The newest camera pair and tactile pair, with the camera stamp (the older view's) and
    /// the two tactile stamps.
    pub fn sample(&self) -> Result<SensorSample, RecordError> {
        let (tc0, overhead) = need("camera overhead", self.cameras[0].get())?;
        let (tc1, wrist) = need("camera wrist", self.cameras[1].get())?;
        let (tl, left) = need("tactile left", self.tactile[0].get())?;
        let (tr, right) = need("tactile right", self.tactile[1].get())?;
        let tactile = TactileFrame::new(left, right)
            .map_err(|e| RecordError::Stream { stream: "tactile".into(), source: Arc::new(e) })?;
        Ok((CameraFrame { overhead, wrist }, tactile, self.stamp(tc0.min(tc1)), [self.stamp(tl), self.stamp(tr)]))
    }
}

/// The hardware rig: two cameras, two tactile sensors, a Piper pair in leader/follower mode.
pub struct HardwareRig {
    hub: SensorHub,
    teleop: BusListener,
    meta: EpisodeMeta,
    next_tick: Instant,
    period: Duration,
}

impl HardwareRig {
    /// Starts every source; `meta` is the template of each episode's metadata.
    pub fn new(
        cameras: [Box<dyn CameraSource>; 2],
        tactile: [Box<dyn TactileSource + Send>; 2],
        teleop: BusListener,
        meta: EpisodeMeta,
    ) -> Self {
        Self::with_hub(SensorHub::new(cameras, tactile), teleop, meta)
    }

    /// A rig on already started sensors.
    pub fn with_hub(hub: SensorHub, teleop: BusListener, meta: EpisodeMeta) -> Self {
        let period = Duration::from_secs_f64(1.0 / meta.fps);
        Self { hub, teleop, meta, next_tick: Instant::now(), period }
    }
}

fn need<T>(stream: &str, v: Result<Option<(Instant, T)>, SourceError>) -> Result<(Instant, T), RecordError> {
    match v {
        Ok(Some(x)) => Ok(x),
        Ok(None) => Err(RecordError::Device { stream: stream.into(), detail: "no sample yet".into() }),
        Err(source) => Err(RecordError::Stream { stream: stream.into(), source }),
    }
}

impl RecordingRig for HardwareRig {
    fn name(&self) -> &str {
        &self.meta.robot
    }

    fn begin(&mut self, _index: u32) -> Result<EpisodeMeta, RecordError> {
        Ok(self.meta.clone())
    }

    fn rezero(&mut self) -> bool {
        self.hub.rezero_tactile();
        true
    }

    fn next(&mut self) -> Result<RigSample, RecordError> {
        // Ticks lie on a fixed grid and each frame is stamped with its tick, so the file's frames
        // fall on the reader's slots however the loop jitters within a period. A loop that is a
        // whole period or more late skips the ticks it missed (they become gaps) rather than
        // bursting through them with repeated samples.
        self.next_tick += self.period;
        let now = Instant::now();
        let mut missed_ticks = 0u32;
        match self.next_tick.checked_duration_since(now) {
            Some(wait) => std::thread::sleep(wait),
            None => {
                let behind = now.duration_since(self.next_tick).as_nanos() / self.period.as_nanos().max(1);
                missed_ticks = u32::try_from(behind).unwrap_or(u32::MAX);
                self.next_tick += self.period * missed_ticks;
            }
        }
        let device = |stream: &str, detail: String| RecordError::Device { stream: stream.into(), detail };
        let (cameras, tactile, tc, tt) = self.hub.sample()?;
        let t = self.teleop.teleop();
        let (Some(fa), Some(_)) = (t.follower_at, t.leader_at) else {
            return Err(device("piper", "no leader/follower joint frames on the bus yet".into()));
        };
        let f32s = |q: [f64; 7]| q.map(|v| v as f32);
        let stream = |stream: &'static str| move |e| RecordError::Stream { stream: stream.into(), source: Arc::new(e) };
        let joints = JointState::new(&f32s(t.follower)).map_err(stream("joints"))?;
        let action = Action::new(&f32s(t.leader)).map_err(stream("leader joints"))?;
        Ok(RigSample {
            time: self.hub.stamp(self.next_tick),
            missed_ticks,
            cameras,
            tactile,
            joints,
            action,
            stamps: StreamStamps { cameras: tc, tactile: tt, joints: self.hub.stamp(fa) },
        })
    }
}

/// Records until `keep_going` says stop: `control(session)` runs each tick before the sample is
/// written (the terminal UI's keys), episodes that end by themselves are stopped with the rig's
/// outcome.
pub fn record_ticks(
    rig: &mut dyn RecordingRig,
    session: &mut Session,
    mut control: impl FnMut(&mut Session, &mut dyn RecordingRig) -> Result<bool, RecordError>,
) -> Result<(), RecordError> {
    loop {
        if !control(session, rig)? {
            return Ok(());
        }
        let sample = rig.next()?;
        session.push(&sample)?;
        if let Some(outcome) = rig.finished()
            && session.recording()
        {
            session.stop(&outcome)?;
        }
    }
}
