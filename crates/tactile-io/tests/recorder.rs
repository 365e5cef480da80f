//! The hardware recording rig with stand-in devices: synthetic pads, a camera that can stall,
//! and a Piper leader/follower pair on an in-memory bus (the simulated firmware as follower, a
//! scripted leader sending joint commands).
#![cfg(unix)]

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use tactile_io::camera::{CameraError, CameraSource};
use tactile_io::payload::{EpisodeMeta, EpisodeOutcome, RgbImage, Side, Timestamp};
use tactile_io::piper::protocol::Angle;
use tactile_io::piper::{BusListener, CanBus, Command, MemoryBus, SimulatedPiper};
use tactile_io::recorder::{HardwareRig, RecordingRig, Session};
use tactile_io::synthetic::{OpticsParams, PadParams, SyntheticSensor};

struct FakeCamera {
    name: String,
    stalled: Arc<AtomicBool>,
}

impl CameraSource for FakeCamera {
    fn name(&self) -> &str {
        &self.name
    }

    fn next_image(&mut self) -> Result<(Timestamp, RgbImage), CameraError> {
        std::thread::sleep(Duration::from_millis(33));
        while self.stalled.load(Ordering::SeqCst) {
            std::thread::sleep(Duration::from_millis(5));
        }
        Ok((Timestamp(0), RgbImage::filled(64, 64, [10, 20, 30]).unwrap()))
    }
}

/// Paces a synthetic pad at 30 Hz, as a sensor would; counts its re-zero requests when given
/// a counter.
struct Paced(SyntheticSensor, Option<Arc<std::sync::atomic::AtomicU32>>);

impl tactile_io::source::TactileSource for Paced {
    fn side(&self) -> Side {
        self.0.side()
    }
    fn name(&self) -> &str {
        self.0.name()
    }
    fn next_reading(
        &mut self,
        now: Timestamp,
    ) -> Result<(Timestamp, tactile_io::payload::SensorReading), tactile_io::source::TactileSourceError> {
        std::thread::sleep(Duration::from_millis(33));
        self.0.next_reading(now)
    }
    fn rezero(&mut self) -> Result<bool, tactile_io::source::TactileSourceError> {
        let Some(n) = &self.1 else { return Ok(false) };
        n.fetch_add(1, Ordering::SeqCst);
        Ok(true)
    }
}

#[test]
fn the_hardware_rig_records_synchronized_frames_and_counts_drops() {
    // Follower: the simulated firmware. Leader: commands sent on the same bus by a thread.
    let (host, device) = MemoryBus::pair();
    // The follower's feedback and the leader's commands both reach the listener: route the
    // leader through a second pair whose frames the listener also sees.
    let (mut leader_tx, leader_rx) = MemoryBus::pair();
    let follower = SimulatedPiper::spawn(device, [0.0, 1.0, -1.0, 0.0, 0.5, 0.0, 0.03]);
    struct Merge(MemoryBus, MemoryBus);
    impl CanBus for Merge {
        fn name(&self) -> &str {
            "merged"
        }
        fn send(&mut self, f: &tactile_io::piper::CanFrame) -> Result<(), tactile_io::piper::BusError> {
            self.0.send(f)
        }
        fn recv(&mut self, t: Duration) -> Result<Option<tactile_io::piper::CanFrame>, tactile_io::piper::BusError> {
            if let Some(f) = self.1.recv(Duration::ZERO)? {
                return Ok(Some(f));
            }
            self.0.recv(t)
        }
    }
    let listener = BusListener::spawn(Merge(host, leader_rx));
    let stop = Arc::new(AtomicBool::new(false));
    let s2 = stop.clone();
    let leader = std::thread::spawn(move || {
        let mut k = 0u32;
        while !s2.load(Ordering::SeqCst) {
            // Never zero, so a recorded action is recognizably the leader's from its first frame.
            let a = Angle::from_si(0.001 * f64::from(k + 1)).unwrap();
            for first in [1u8, 3, 5] {
                leader_tx.send(&Command::JointTargets { first, angles: [a, a] }.encode().unwrap()).unwrap();
            }
            k += 1;
            std::thread::sleep(Duration::from_millis(5));
        }
    });
    let stalled = Arc::new(AtomicBool::new(false));
    let cam = |n: &str| -> Box<dyn CameraSource> { Box::new(FakeCamera { name: n.into(), stalled: stalled.clone() }) };
    let pad = |side| -> Box<dyn tactile_io::source::TactileSource + Send> {
        Box::new(Paced(SyntheticSensor::new(side, PadParams::default(), OpticsParams::default(), (64, 112), 1), None))
    };
    let meta = EpisodeMeta {
        task: "chip".into(),
        prompt: "pick up the chip".into(),
        seed: 0,
        robot: "agilex-piper".into(),
        sensors: ["left".into(), "right".into()],
        fps: 30.0,
    };
    let mut rig =
        HardwareRig::new([cam("overhead"), cam("wrist")], [pad(Side::Left), pad(Side::Right)], listener, meta);
    // Wait until every stream has delivered.
    let mut first = None;
    for _ in 0..100 {
        if let Ok(s) = rig.next() {
            first = Some(s);
            break;
        }
    }
    assert!(first.is_some(), "the rig never produced a sample");
    let dir = tempfile::tempdir().unwrap();
    let mut session = Session::new(dir.path());
    let meta = rig.begin(0).unwrap();
    session.start(meta).unwrap();
    let t0 = std::time::Instant::now();
    for k in 0..45 {
        if k == 15 {
            stalled.store(true, Ordering::SeqCst);
        }
        if k == 30 {
            stalled.store(false, Ordering::SeqCst);
        }
        if k == 40 {
            // The recording loop itself stalls (a slow disk): the rig misses at least two ticks.
            std::thread::sleep(Duration::from_millis(120));
        }
        let s = rig.next().unwrap();
        assert!(s.action.target()[0] > 0.0, "actions are the leader's joints");
        session.push(&s).unwrap();
    }
    let wall = t0.elapsed().as_secs_f64();
    // Paced at 30 Hz: never faster (1.5 s nominal); a loaded machine may only make it slower,
    // so only the lower bound is a property of the code (the upper one guards against a hang).
    assert!((1.3..60.0).contains(&wall), "45 ticks at 30 Hz took {wall} s");
    let cams = &session.counters()[0];
    assert!(cams.dropped >= 10, "a 15-tick camera stall shows as dropped samples: {cams:?}");
    // The follower reports at 200 Hz, so its stream stays fresh while the camera stalls (a
    // starved test thread may cost it a few ticks; a dead stream would drop all 45).
    assert!(session.counters()[3].dropped <= 10, "{:?}", session.counters()[3]);
    // Ticks the loop missed on a loaded machine are gaps, never frames off the reader's slots:
    // every written frame is read back, and the gaps are exactly the missed ticks.
    let missed = session.missed_ticks();
    assert!(missed >= 2, "a 120 ms stall of the loop misses ticks: {missed}");
    let path = session.stop(&EpisodeOutcome { success: Some(true), failure_reason: None }).unwrap().unwrap();
    let reader = tactile_io::episode::EpisodeReader::open(&path).unwrap();
    let mut frames = reader.frames(tactile_io::episode::SyncConfig::default()).unwrap();
    let indices: Vec<u32> = frames.by_ref().map(|f| f.unwrap().index).collect();
    assert_eq!(indices.len(), 45, "every written frame is on a slot ({missed} ticks missed)");
    assert_eq!(frames.report().gaps.len() as u64, missed, "{:?}", frames.report());
    assert_eq!(indices.last().copied(), Some(44 + missed as u32));
    stop.store(true, Ordering::SeqCst);
    leader.join().unwrap();
    drop(follower);
}

#[test]
fn the_piper_robot_observes_commands_and_takes_the_operators_verdict() {
    use tactile_io::piper::robot::PiperRobot;
    use tactile_io::piper::{ArmConfig, PiperArm};
    use tactile_io::recorder::SensorHub;
    use tactile_io::robot::Robot;

    let (host, device) = MemoryBus::pair();
    let follower = SimulatedPiper::spawn(device, [0.0, 1.0, -1.0, 0.0, 0.5, 0.0, 0.03]);
    let arm = PiperArm::connect(host, ArmConfig::default()).unwrap();
    arm.enable().unwrap();
    let stalled = Arc::new(AtomicBool::new(false));
    let cam = |n: &str| -> Box<dyn CameraSource> { Box::new(FakeCamera { name: n.into(), stalled: stalled.clone() }) };
    let pad = |side| -> Box<dyn tactile_io::source::TactileSource + Send> {
        Box::new(Paced(SyntheticSensor::new(side, PadParams::default(), OpticsParams::default(), (64, 112), 1), None))
    };
    let hub = SensorHub::new([cam("overhead"), cam("wrist")], [pad(Side::Left), pad(Side::Right)]);
    let mut robot = PiperRobot::new("piper@memory", arm, hub);
    let mut obs = None;
    for _ in 0..100 {
        if let Ok(o) = robot.observe() {
            obs = Some(o);
            break;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let o = obs.expect("observations once every stream delivered");
    assert!((o.obs.joints.position()[1] - 1.0).abs() < 1e-3);
    let target = tactile_io::payload::Action::new(&[0.1, 1.0, -1.0, 0.0, 0.5, 0.0, 0.03]).unwrap();
    // Commands until the follower is there (a loaded machine only makes that slower).
    let t = std::time::Instant::now();
    while (follower.state().q[0] - 0.1).abs() >= 1e-3 {
        assert!(t.elapsed() < Duration::from_secs(10), "the follower never reached J1 0.1: {:?}", follower.state().q);
        robot.command(&target).unwrap();
        std::thread::sleep(Duration::from_millis(10));
    }
    assert!(robot.outcome().is_none());
    *robot.outcome_handle().lock().unwrap() = Some(EpisodeOutcome { success: Some(true), failure_reason: None });
    assert_eq!(robot.outcome().unwrap().success, Some(true));
    robot.reset_outcome();
    assert!(robot.outcome().is_none());
    // A fault on the arm is fatal for the robot.
    follower.inject(tactile_io::piper::Faults { drop_feedback: true, ..Default::default() });
    let t = std::time::Instant::now();
    loop {
        match robot.observe() {
            Err(tactile_io::robot::RobotError::Fatal { .. }) => break,
            other => {
                assert!(t.elapsed() < Duration::from_secs(10), "no fatal error for lost feedback: {:?}", other.err())
            }
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

#[test]
fn a_rezero_request_reaches_both_tactile_sources_on_their_threads() {
    use tactile_io::recorder::SensorHub;
    let stalled = Arc::new(AtomicBool::new(false));
    let cam = |n: &str| -> Box<dyn CameraSource> { Box::new(FakeCamera { name: n.into(), stalled: stalled.clone() }) };
    let counts = [Arc::new(std::sync::atomic::AtomicU32::new(0)), Arc::new(std::sync::atomic::AtomicU32::new(0))];
    let pad = |side, n: &Arc<std::sync::atomic::AtomicU32>| -> Box<dyn tactile_io::source::TactileSource + Send> {
        let s = SyntheticSensor::new(side, PadParams::default(), OpticsParams::default(), (64, 112), 1);
        Box::new(Paced(s, Some(n.clone())))
    };
    let hub =
        SensorHub::new([cam("overhead"), cam("wrist")], [pad(Side::Left, &counts[0]), pad(Side::Right, &counts[1])]);
    hub.rezero_tactile();
    let t = std::time::Instant::now();
    while counts.iter().any(|c| c.load(Ordering::SeqCst) == 0) {
        assert!(t.elapsed() < Duration::from_secs(10), "re-zero requests not served: {counts:?}");
        std::thread::sleep(Duration::from_millis(5));
    }
    // Served once each, and the streams go on.
    std::thread::sleep(Duration::from_millis(100));
    assert_eq!(counts.iter().map(|c| c.load(Ordering::SeqCst)).collect::<Vec<_>>(), [1, 1]);
    let t = std::time::Instant::now();
    while hub.sample().is_err() {
        assert!(t.elapsed() < Duration::from_secs(10), "no sample after the re-zero");
        std::thread::sleep(Duration::from_millis(10));
    }
}
