//! [`PiperArm`]: the driver. One I/O thread owns the bus: it decodes every feedback frame into
//! a state cache with the time each group last arrived, sends queued one-off commands once a period,
//! and, once the arm is enabled and a target is set, sends the control cycle (0x151, 0x155-0x157,
//! 0x159 with the gripper's enable code) at 200 Hz, after any queued command (so the gripper's
//! enable frames precede the first cycle). Feedback beyond what piper_sdk accepts (joints past
//! +-3000 deg, the gripper past 150 mm) is rejected as corrupt and so counts toward staleness. A
//! fatal arm status or stale feedback while commanding latches a fault and sends the e-stop
//! frame; dropping the driver disables the arm, repeating the disable frame until every driver
//! reports disabled, as piper_sdk does.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, mpsc};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crate::lock;

use super::bus::{BusError, CanBus};
use super::protocol::{
    Angle, ArmStatus, Command, ENABLED_BIT, EStop, EffortCommand, Feedback, GripperCode, ProtocolError, Stroke,
};
use crate::robot::JointLimits;

/// Driver settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ArmConfig {
    /// Speed percent sent in every 0x151 (0..=100).
    pub speed_percent: u8,
    /// Control cycle rate, Hz (200, as the SDK demos and the ROS node).
    pub command_rate_hz: f64,
    /// How long the enable sequence may take.
    pub enable_timeout: Duration,
    /// Joint feedback older than this while commanding is a fault.
    pub stale_after: Duration,
    /// Gripper effort limit, N*m (0..=5).
    pub gripper_effort_nm: f64,
    /// Send 0x470 FC first (make the arm a follower).
    pub set_follower: bool,
    /// How long [`PiperArm::disable`] repeats the disable frame waiting for every driver to
    /// report disabled.
    pub disable_timeout: Duration,
}

impl Default for ArmConfig {
    fn default() -> Self {
        Self {
            speed_percent: 50,
            command_rate_hz: 200.0,
            enable_timeout: Duration::from_secs(3),
            stale_after: Duration::from_millis(100),
            gripper_effort_nm: 1.0,
            set_follower: false,
            disable_timeout: Duration::from_millis(500),
        }
    }
}

/// What the driver knows about the arm.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ArmState {
    /// Joints J1..J6 (rad) and the gripper stroke (m), as last reported.
    pub q: [f64; 7],
    /// Joint speeds, rad/s.
    pub speed: [f64; 6],
    /// Joint torques from the driver currents, N*m.
    pub torque: [f64; 6],
    /// Gripper effort, N*m.
    pub gripper_effort_nm: f64,
    /// The last arm status.
    pub status: Option<ArmStatus>,
    /// Angle-limit bits of the last status (bit 0 = J1).
    pub angle_limit: u8,
    /// Communication-error bits of the last status.
    pub comm_error: u8,
    /// Driver enabled bits from the low-speed frames.
    pub enabled: [bool; 6],
    /// When each driver's low-speed frame (its enabled bit) last arrived.
    pub low_speed_at: [Option<Instant>; 6],
    /// Gripper enabled.
    pub gripper_enabled: bool,
    /// When all three joint frames last arrived.
    pub joints_at: Option<Instant>,
    /// When the status last arrived.
    pub status_at: Option<Instant>,
    /// Feedback frames decoded, and malformed ones rejected.
    pub frames: [u64; 2],
}

impl ArmState {
    /// Age of the joint feedback (`None` before any arrived).
    pub fn joint_age(&self) -> Option<Duration> {
        self.joints_at.map(|t| t.elapsed())
    }
}

/// Why the driver refused or stopped.
#[derive(Debug, thiserror::Error)]
pub enum ArmError {
    /// The bus failed.
    #[error(transparent)]
    Bus(#[from] BusError),
    /// A command could not be encoded.
    #[error(transparent)]
    Protocol(#[from] ProtocolError),
    /// The enable sequence timed out.
    #[error("enable timed out after {after:?}: {detail}")]
    EnableTimeout {
        /// How long it tried.
        after: Duration,
        /// What was missing.
        detail: String,
    },
    /// The disable frame went out but not every driver reported disabled in time.
    #[error("disable not confirmed after {after:?}: {detail}")]
    DisableUnconfirmed {
        /// How long it tried.
        after: Duration,
        /// The drivers that did not confirm.
        detail: String,
    },
    /// A target outside the joint limits.
    #[error("target {what} = {value:.4} outside the limit [{lo:.4}, {hi:.4}]")]
    Limit {
        /// The joint.
        what: String,
        /// The value.
        value: f64,
        /// Lower limit.
        lo: f64,
        /// Upper limit.
        hi: f64,
    },
    /// A fault latched (the e-stop frame was sent); reconnect to go on.
    #[error("arm fault")]
    Fault(#[source] ArmFault),
    /// The I/O thread ended.
    #[error("the CAN I/O thread ended")]
    Gone,
}

/// Why the arm latched a fault and stopped commanding.
#[derive(Clone, Debug, thiserror::Error)]
pub enum ArmFault {
    /// The arm's status frame reports a state it cannot go on from (e-stop, joint
    /// communication error, collision).
    #[error("the arm reports {0:?}")]
    Status(ArmStatus),
    /// Joint feedback stopped arriving while commanding.
    #[error("joint feedback stale for {0:?}")]
    Stale(Duration),
    /// No joint feedback at all while commanding.
    #[error("no joint feedback")]
    NoFeedback,
    /// The host asked for the e-stop.
    #[error("emergency stop requested by the host")]
    Requested,
    /// The CAN bus failed; the I/O thread ended.
    #[error("the CAN bus failed")]
    Bus(#[source] Arc<BusError>),
    /// A command could not be encoded (a target outside what the protocol can carry).
    #[error("a command could not be encoded")]
    Encode(#[source] ProtocolError),
}

struct Shared {
    state: Mutex<ArmState>,
    target: Mutex<Option<[f64; 7]>>,
    commanding: AtomicBool,
    stop: AtomicBool,
    fault: Mutex<Option<ArmFault>>,
}

/// Disables the arm from another thread (a Ctrl-C handler) while the driver is in use.
#[derive(Clone)]
pub struct ArmStopper {
    shared: Arc<Shared>,
    tx: mpsc::Sender<Command>,
}

impl ArmStopper {
    /// Stops commanding and sends the disable frame.
    pub fn disable(&self) {
        self.shared.commanding.store(false, Ordering::SeqCst);
        let _ = self.tx.send(Command::Enable { motor: 7, enable: false });
    }
}

/// A connected Piper.
pub struct PiperArm {
    shared: Arc<Shared>,
    tx: mpsc::Sender<Command>,
    thread: Option<JoinHandle<()>>,
    config: ArmConfig,
    limits: JointLimits,
}

impl PiperArm {
    /// Starts the I/O thread on `bus` (nothing is sent until [`PiperArm::enable`]).
    pub fn connect(bus: impl CanBus + 'static, config: ArmConfig) -> Result<Self, ArmError> {
        if config.speed_percent > 100 || !(0.0..=5.0).contains(&config.gripper_effort_nm) {
            return Err(ArmError::Protocol(ProtocolError::Range {
                what: "arm config",
                value: f64::from(config.speed_percent),
                detail: "speed_percent must be 0..=100 and gripper_effort_nm 0..=5",
            }));
        }
        let shared = Arc::new(Shared {
            state: Mutex::new(ArmState::default()),
            target: Mutex::new(None),
            commanding: AtomicBool::new(false),
            stop: AtomicBool::new(false),
            fault: Mutex::new(None),
        });
        let (tx, rx) = mpsc::channel::<Command>();
        let s = shared.clone();
        let thread = std::thread::spawn(move || io_thread(bus, &s, &rx, config));
        Ok(Self { shared, tx, thread: Some(thread), config, limits: JointLimits::default() })
    }

    fn send(&self, c: Command) -> Result<(), ArmError> {
        self.tx.send(c).map_err(|_| ArmError::Gone)
    }

    fn check_fault(&self) -> Result<(), ArmError> {
        match lock(&self.shared.fault).clone() {
            Some(f) => Err(ArmError::Fault(f)),
            None => Ok(()),
        }
    }

    /// The enable sequence (as piper_sdk runs it; `docs/hardware.md`): optionally 0x470 FC; 0x471 [07 02] every 10 ms until
    /// all six drivers report enabled; gripper disable+clear, then enable. Then the 200 Hz
    /// cycle starts, holding the current joints until [`PiperArm::set_target`].
    pub fn enable(&self) -> Result<(), ArmError> {
        self.check_fault()?;
        if self.config.set_follower {
            self.send(Command::SetFollower)?;
        }
        let started = Instant::now();
        loop {
            self.send(Command::Enable { motor: 7, enable: true })?;
            std::thread::sleep(Duration::from_millis(10));
            self.check_fault()?;
            let st = self.state();
            if st.enabled.iter().all(|e| *e) && st.joints_at.is_some() {
                break;
            }
            if started.elapsed() >= self.config.enable_timeout {
                let missing: Vec<String> = (0..6).filter(|&i| !st.enabled[i]).map(|i| format!("J{}", i + 1)).collect();
                let detail = if st.frames[0] == 0 {
                    "no feedback at all: is the arm powered and the CAN bus up at 1 Mbit/s?".to_string()
                } else {
                    format!("drivers not enabled: {} (status {:?})", missing.join(", "), st.status)
                };
                return Err(ArmError::EnableTimeout { after: started.elapsed(), detail });
            }
        }
        let q = self.state().q;
        // A stroke or effort the wire cannot carry is an error naming it, never a zero command.
        let stroke = Stroke::from_si(q[6])?;
        let effort = EffortCommand::from_si(self.config.gripper_effort_nm)?;
        let gripper = |code| Command::Gripper { stroke, effort, code, set_zero: false };
        self.send(gripper(GripperCode::DisableClear))?;
        self.send(gripper(GripperCode::Enable))?;
        *lock(&self.shared.target) = Some(q);
        self.shared.commanding.store(true, Ordering::SeqCst);
        Ok(())
    }

    /// The next joint and gripper target (rad, m), checked against the limits.
    pub fn set_target(&self, q: [f64; 7]) -> Result<(), ArmError> {
        self.check_fault()?;
        for (i, v) in q.iter().enumerate() {
            let (lo, hi) = (self.limits.lower[i], self.limits.upper[i]);
            if !v.is_finite() || *v < lo || *v > hi {
                let what = if i < 6 { format!("J{}", i + 1) } else { "gripper".into() };
                return Err(ArmError::Limit { what, value: *v, lo, hi });
            }
        }
        *lock(&self.shared.target) = Some(q);
        Ok(())
    }

    /// The state cache.
    pub fn state(&self) -> ArmState {
        lock(&self.shared.state).clone()
    }

    /// The latched fault, if any.
    pub fn fault(&self) -> Option<ArmFault> {
        lock(&self.shared.fault).clone()
    }

    /// Sends the e-stop frame and stops commanding.
    pub fn emergency_stop(&self) -> Result<(), ArmError> {
        self.shared.commanding.store(false, Ordering::SeqCst);
        latch(&self.shared, ArmFault::Requested);
        self.send(Command::EmergencyStop(EStop::Stop))
    }

    /// A handle that disables the arm from another thread.
    pub fn stopper(&self) -> ArmStopper {
        ArmStopper { shared: self.shared.clone(), tx: self.tx.clone() }
    }

    /// Stops commanding and disables every driver: 0x471 [07 01] every 10 ms until each of the
    /// six drivers has reported disabled since the request (piper_sdk's `DisableArm` loop), for
    /// at most `disable_timeout`; an error names the drivers that never confirmed.
    pub fn disable(&self) -> Result<(), ArmError> {
        self.shared.commanding.store(false, Ordering::SeqCst);
        let asked = Instant::now();
        loop {
            self.send(Command::Enable { motor: 7, enable: false })?;
            std::thread::sleep(Duration::from_millis(10));
            let st = self.state();
            let confirmed = |i: usize| st.low_speed_at[i].is_some_and(|t| t > asked) && !st.enabled[i];
            if (0..6).all(confirmed) {
                return Ok(());
            }
            if asked.elapsed() >= self.config.disable_timeout {
                let missing: Vec<String> = (0..6).filter(|&i| !confirmed(i)).map(|i| format!("J{}", i + 1)).collect();
                let detail = if st.frames[0] == 0 {
                    "no feedback at all".to_string()
                } else {
                    format!("no disabled report from {}", missing.join(", "))
                };
                return Err(ArmError::DisableUnconfirmed { after: asked.elapsed(), detail });
            }
        }
    }
}

impl Drop for PiperArm {
    fn drop(&mut self) {
        if let Err(e) = self.disable() {
            // Nothing to return an error to: say it where the operator sees it.
            eprintln!("piper: {e}");
        }
        self.shared.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn latch(shared: &Shared, why: ArmFault) {
    let mut f = lock(&shared.fault);
    if f.is_none() {
        *f = Some(why);
    }
}

fn absorb(st: &mut ArmState, fb: Feedback, seen: &mut [bool; 3]) {
    let now = Instant::now();
    match fb {
        Feedback::Status { arm_status, angle_limit, comm_error, .. } => {
            st.status = Some(arm_status);
            st.angle_limit = angle_limit;
            st.comm_error = comm_error;
            st.status_at = Some(now);
        }
        Feedback::Joints { first, angles } => {
            let i = usize::from(first) - 1;
            st.q[i] = angles[0].si();
            st.q[i + 1] = angles[1].si();
            seen[i / 2] = true;
            if seen.iter().all(|s| *s) {
                st.joints_at = Some(now);
                *seen = [false; 3];
            }
        }
        Feedback::Gripper { stroke, effort, status } => {
            st.q[6] = stroke.si();
            st.gripper_effort_nm = effort.si();
            st.gripper_enabled = status & ENABLED_BIT != 0;
        }
        Feedback::HighSpeed { joint, speed, current } => {
            let i = usize::from(joint) - 1;
            st.speed[i] = speed.si();
            st.torque[i] = current.torque_nm(joint);
        }
        Feedback::LowSpeed { joint, status, .. } => {
            let i = usize::from(joint) - 1;
            st.enabled[i] = status & ENABLED_BIT != 0;
            st.low_speed_at[i] = Some(now);
        }
    }
}

fn cycle(q: &[f64; 7], config: &ArmConfig) -> Result<Vec<Command>, ProtocolError> {
    let mut out =
        vec![Command::MotionControl { control_mode: 1, move_mode: 1, speed_percent: config.speed_percent, mit: false }];
    for first in [1u8, 3, 5] {
        let i = usize::from(first) - 1;
        out.push(Command::JointTargets { first, angles: [Angle::from_si(q[i])?, Angle::from_si(q[i + 1])?] });
    }
    out.push(Command::Gripper {
        stroke: Stroke::from_si(q[6])?,
        effort: EffortCommand::from_si(config.gripper_effort_nm)?,
        // 0 would disable the gripper (piper_sdk's status codes): every cycle re-states enable.
        code: GripperCode::Enable,
        set_zero: false,
    });
    Ok(out)
}

fn io_thread<B: CanBus>(mut bus: B, s: &Shared, rx: &mpsc::Receiver<Command>, config: ArmConfig) {
    let period = Duration::from_secs_f64(1.0 / config.command_rate_hz.max(1.0));
    let mut next = Instant::now();
    let mut seen = [false; 3];
    let fail = |why: ArmFault| latch(s, why);
    let bus_failed = |e: BusError| latch(s, ArmFault::Bus(Arc::new(e)));
    // One-off commands, in the order they were queued; `false` when the bus failed.
    let drain = |bus: &mut B| -> bool {
        while let Ok(c) = rx.try_recv() {
            match c.encode() {
                Ok(f) => {
                    if let Err(e) = bus.send(&f) {
                        bus_failed(e);
                        return false;
                    }
                }
                Err(e) => fail(ArmFault::Encode(e)),
            }
        }
        true
    };
    while !s.stop.load(Ordering::SeqCst) {
        // Feedback until the next cycle.
        loop {
            let wait = next.saturating_duration_since(Instant::now()).min(Duration::from_millis(1));
            match bus.recv(wait) {
                Ok(Some(frame)) => {
                    let mut st = lock(&s.state);
                    match Feedback::decode(&frame) {
                        Ok(Some(fb)) => {
                            st.frames[0] += 1;
                            absorb(&mut st, fb, &mut seen);
                        }
                        Ok(None) => {}
                        Err(_) => st.frames[1] += 1,
                    }
                }
                Ok(None) => {
                    if Instant::now() >= next {
                        break;
                    }
                }
                Err(e) => {
                    bus_failed(e);
                    return;
                }
            }
        }
        next += period;
        // Queued commands (the gripper's enable frames, disable, e-stop) go out once a period,
        // before the cycle.
        if !drain(&mut bus) {
            return;
        }
        if !s.commanding.load(Ordering::SeqCst) {
            continue;
        }
        let (status, age) = {
            let st = lock(&s.state);
            (st.status, st.joint_age())
        };
        let fatal = match (status, age) {
            (Some(st), _) if st.is_fatal() => Some(ArmFault::Status(st)),
            (_, Some(a)) if a > config.stale_after => Some(ArmFault::Stale(a)),
            (_, None) => Some(ArmFault::NoFeedback),
            _ => None,
        };
        if let Some(why) = fatal {
            fail(why);
            s.commanding.store(false, Ordering::SeqCst);
            if let Ok(f) = Command::EmergencyStop(EStop::Stop).encode() {
                let _ = bus.send(&f);
            }
            continue;
        }
        let Some(q) = *lock(&s.target) else { continue };
        match cycle(&q, &config) {
            Ok(cmds) => {
                for c in cmds {
                    if let Ok(f) = c.encode()
                        && let Err(e) = bus.send(&f)
                    {
                        bus_failed(e);
                        return;
                    }
                }
            }
            Err(e) => fail(ArmFault::Encode(e)),
        }
    }
}
