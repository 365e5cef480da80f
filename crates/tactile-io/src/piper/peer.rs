//! A simulated Piper firmware on any [`CanBus`] (normally the device end of a
//! [`super::MemoryBus`]): it answers enable, follows joint and gripper targets with a speed
//! limit once the host has put it in CAN joint mode, reports feedback at its rates (status,
//! joints, gripper and high-speed driver frames at 200 Hz; low-speed frames at 40 Hz; about
//! 2,600 frames/s, the SDK's "about 3000"), honours the e-stop, and injects faults on request
//! so the driver's behaviour can be tested without hardware.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crate::lock;

use super::bus::CanBus;
use super::protocol::{
    Angle, ArmStatus, Command, Current, ENABLED_BIT, EStop, Effort, Feedback, GripperCode, JointSpeed, Stroke,
};
use crate::robot::PIPER_MAX_SPEED;

/// Faults the peer can be told to show.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Faults {
    /// Stop sending every feedback frame.
    pub drop_feedback: bool,
    /// Report this arm status (e.g. `Collision`) instead of the real one.
    pub status: Option<ArmStatus>,
    /// Never enable (a brake that does not release).
    pub refuse_enable: bool,
    /// Send J1 at 4000 deg in every 0x2A5 frame (a corrupted frame piper_sdk would drop).
    pub corrupt_joints: bool,
    /// Ignore disable frames (drivers that never confirm).
    pub ignore_disable: bool,
}

/// What the peer has seen and done.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PeerState {
    /// Joints (rad) and gripper opening (m).
    pub q: [f64; 7],
    /// Targets received.
    pub target: [f64; 7],
    /// Drivers enabled.
    pub enabled: [bool; 6],
    /// Gripper enabled.
    pub gripper_enabled: bool,
    /// In CAN joint mode (a 0x151 [01 01 ..] arrived).
    pub can_mode: bool,
    /// Speed percent of the last 0x151.
    pub speed_percent: u8,
    /// Set by an e-stop frame.
    pub estopped: bool,
    /// Made a follower by 0x470.
    pub follower: bool,
    /// Commands decoded.
    pub commands: u64,
    /// Frames that failed to decode.
    pub malformed: u64,
    /// The first commands decoded, in order (at most [`COMMAND_LOG`]): what the start-up sequence
    /// sent.
    pub first_commands: Vec<Command>,
}

/// How many commands [`PeerState::first_commands`] keeps.
pub const COMMAND_LOG: usize = 64;

struct Shared {
    state: Mutex<PeerState>,
    faults: Mutex<Faults>,
    stop: AtomicBool,
}

/// The running peer; stops when dropped.
pub struct SimulatedPiper {
    shared: Arc<Shared>,
    thread: Option<JoinHandle<()>>,
}

const ENABLE_DELAY: Duration = Duration::from_millis(30);

impl SimulatedPiper {
    /// Starts the firmware at joints `q0` on `bus`.
    pub fn spawn(mut bus: impl CanBus + 'static, q0: [f64; 7]) -> Self {
        let shared = Arc::new(Shared {
            state: Mutex::new(PeerState { q: q0, target: q0, ..PeerState::default() }),
            faults: Mutex::new(Faults::default()),
            stop: AtomicBool::new(false),
        });
        let s = shared.clone();
        let thread = std::thread::spawn(move || {
            let period = Duration::from_millis(5);
            let mut next = Instant::now();
            let mut tick = 0u64;
            let mut enable_asked: Option<Instant> = None;
            while !s.stop.load(Ordering::SeqCst) {
                // Commands until the next report.
                loop {
                    let wait = next.saturating_duration_since(Instant::now());
                    match bus.recv(wait) {
                        Ok(Some(frame)) => {
                            let mut st = lock(&s.state);
                            match Command::decode(&frame) {
                                Ok(c) => {
                                    st.commands += 1;
                                    if st.first_commands.len() < COMMAND_LOG {
                                        st.first_commands.push(c);
                                    }
                                    let ignored = matches!(c, Command::Enable { enable: false, .. })
                                        && lock(&s.faults).ignore_disable;
                                    if !ignored {
                                        apply(&mut st, c, &mut enable_asked);
                                    }
                                }
                                Err(_) => st.malformed += 1,
                            }
                        }
                        Ok(None) => break,
                        Err(_) => return,
                    }
                }
                next += period;
                tick += 1;
                let faults = *lock(&s.faults);
                let frames = {
                    let mut st = lock(&s.state);
                    if let Some(t) = enable_asked
                        && t.elapsed() >= ENABLE_DELAY
                        && !faults.refuse_enable
                    {
                        st.enabled = [true; 6];
                        enable_asked = None;
                    }
                    step(&mut st, period.as_secs_f64());
                    report(&st, &faults, tick)
                };
                if !faults.drop_feedback {
                    for f in frames {
                        if bus.send(&f).is_err() {
                            return;
                        }
                    }
                }
            }
        });
        Self { shared, thread: Some(thread) }
    }

    /// Shows `faults` from now on.
    pub fn inject(&self, faults: Faults) {
        *lock(&self.shared.faults) = faults;
    }

    /// A snapshot of the firmware's state.
    pub fn state(&self) -> PeerState {
        lock(&self.shared.state).clone()
    }
}

impl Drop for SimulatedPiper {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn apply(st: &mut PeerState, c: Command, enable_asked: &mut Option<Instant>) {
    match c {
        Command::EmergencyStop(EStop::Stop) => st.estopped = true,
        Command::EmergencyStop(EStop::Resume) => {
            st.estopped = false;
            st.enabled = [false; 6];
        }
        Command::MotionControl { control_mode, move_mode, speed_percent, .. } => {
            st.can_mode = control_mode == 1 && move_mode == 1;
            st.speed_percent = speed_percent;
        }
        Command::JointTargets { first, angles } => {
            let i = usize::from(first) - 1;
            st.target[i] = angles[0].si();
            st.target[i + 1] = angles[1].si();
        }
        Command::Gripper { stroke, code, .. } => {
            // As piper_sdk documents the codes: 0 disables (there is no "no change").
            match code {
                GripperCode::Enable | GripperCode::EnableClear => st.gripper_enabled = true,
                GripperCode::Disable | GripperCode::DisableClear => st.gripper_enabled = false,
            }
            st.target[6] = stroke.si();
        }
        Command::SetFollower => st.follower = true,
        Command::Enable { motor, enable } => {
            if enable {
                if enable_asked.is_none() && !st.enabled.iter().all(|e| *e) {
                    *enable_asked = Some(Instant::now());
                }
            } else {
                *enable_asked = None;
                if motor == 7 || motor == 0xFF {
                    st.enabled = [false; 6];
                } else if let Some(e) = st.enabled.get_mut(usize::from(motor) - 1) {
                    *e = false;
                }
            }
        }
    }
}

fn step(st: &mut PeerState, dt: f64) {
    if st.estopped || !st.can_mode {
        return;
    }
    let scale = f64::from(st.speed_percent.max(1)) / 100.0;
    for (i, max_speed) in PIPER_MAX_SPEED.iter().enumerate() {
        let moving = if i < 6 { st.enabled[i] } else { st.gripper_enabled };
        if !moving {
            continue;
        }
        let cap = max_speed * scale * dt;
        st.q[i] += (st.target[i] - st.q[i]).clamp(-cap, cap);
    }
}

fn report(st: &PeerState, faults: &Faults, tick: u64) -> Vec<super::protocol::CanFrame> {
    let status = faults.status.unwrap_or(if st.estopped { ArmStatus::EmergencyStop } else { ArmStatus::Normal });
    let mut fb = vec![Feedback::Status {
        control_mode: u8::from(st.can_mode),
        arm_status: status,
        motion_status: 0,
        angle_limit: 0,
        comm_error: 0,
    }];
    let angle = |v: f64| Angle::from_si(v).unwrap_or_default();
    for first in [1u8, 3, 5] {
        let i = usize::from(first) - 1;
        let a = if first == 1 && faults.corrupt_joints { Angle(4_000_000) } else { angle(st.q[i]) };
        fb.push(Feedback::Joints { first, angles: [a, angle(st.q[i + 1])] });
    }
    fb.push(Feedback::Gripper {
        stroke: Stroke::from_si(st.q[6]).unwrap_or_default(),
        effort: Effort(0),
        status: if st.gripper_enabled { ENABLED_BIT } else { 0 },
    });
    for joint in 1..=6u8 {
        fb.push(Feedback::HighSpeed { joint, speed: JointSpeed(0), current: Current(0) });
    }
    if tick.is_multiple_of(5) {
        for joint in 1..=6u8 {
            fb.push(Feedback::LowSpeed {
                joint,
                voltage_dv: 240,
                driver_temp_c: 35,
                motor_temp_c: 30,
                status: if st.enabled[usize::from(joint) - 1] { ENABLED_BIT } else { 0 },
                bus_current_ma: 100,
            });
        }
    }
    fb.iter().filter_map(|f| f.encode().ok()).collect()
}
