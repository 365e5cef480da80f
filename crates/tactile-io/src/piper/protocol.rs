//! The Piper's CAN protocol (V2, as agilexrobotics/piper_sdk speaks it; `docs/hardware.md`): every frame the driver sends or reads, as typed
//! messages with unit-carrying fields, and pure `encode` / `decode` functions. Classic CAN,
//! 11-bit ids, 8 data bytes, big-endian, two's complement; unused bytes are 0.

use std::fmt;

/// A classic CAN frame: an 11-bit standard id and up to 8 data bytes.
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct CanFrame {
    id: u16,
    len: u8,
    data: [u8; 8],
}

impl fmt::Debug for CanFrame {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:03X}#", self.id)?;
        for b in self.data() {
            write!(f, "{b:02X}")?;
        }
        Ok(())
    }
}

impl CanFrame {
    /// A frame with id `id` (at most 0x7FF) and `data` (at most 8 bytes).
    pub fn new(id: u16, data: &[u8]) -> Result<Self, ProtocolError> {
        if id > 0x7FF {
            return Err(ProtocolError::Id { id: u32::from(id), detail: "not an 11-bit standard id" });
        }
        if data.len() > 8 {
            return Err(ProtocolError::Length { id, expected: 8, got: data.len() });
        }
        let mut d = [0u8; 8];
        d[..data.len()].copy_from_slice(data);
        Ok(Self { id, len: data.len() as u8, data: d })
    }

    fn full(id: u16, data: [u8; 8]) -> Self {
        Self { id, len: 8, data }
    }

    /// The id.
    pub fn id(&self) -> u16 {
        self.id
    }

    /// The data bytes.
    pub fn data(&self) -> &[u8] {
        &self.data[..usize::from(self.len)]
    }
}

/// Why a frame could not be encoded or decoded.
#[derive(Clone, Debug, thiserror::Error, PartialEq)]
pub enum ProtocolError {
    /// The id is not one of the protocol's (or not an 11-bit id).
    #[error("CAN id 0x{id:03X}: {detail}")]
    Id {
        /// The id.
        id: u32,
        /// Why.
        detail: &'static str,
    },
    /// The frame is shorter (or longer) than the layout.
    #[error("CAN id 0x{id:03X}: {got} data bytes, expected {expected}")]
    Length {
        /// The id.
        id: u16,
        /// Bytes the layout needs.
        expected: usize,
        /// Bytes present.
        got: usize,
    },
    /// A field holds a value the layout does not define.
    #[error("CAN id 0x{id:03X} byte {byte}: {detail}")]
    Field {
        /// The id.
        id: u16,
        /// The byte.
        byte: usize,
        /// What is wrong.
        detail: String,
    },
    /// A value cannot be represented on the wire.
    #[error("{what} = {value}: {detail}")]
    Range {
        /// The quantity.
        what: &'static str,
        /// The value.
        value: f64,
        /// The representable range.
        detail: &'static str,
    },
}

macro_rules! unit {
    ($(#[$m:meta])* $name:ident, $raw:ty, $scale:expr, $unit:literal, $what:literal) => {
        $(#[$m])*
        #[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Default)]
        pub struct $name(pub $raw);

        impl $name {
            #[doc = concat!("From ", $unit, "; an error if not finite or out of the wire range.")]
            pub fn from_si(v: f64) -> Result<Self, ProtocolError> {
                let raw = (v * $scale).round();
                if !raw.is_finite() || raw < <$raw>::MIN as f64 || raw > <$raw>::MAX as f64 {
                    return Err(ProtocolError::Range { what: $what, value: v, detail: concat!("outside the ", stringify!($raw), " wire range") });
                }
                Ok(Self(raw as $raw))
            }

            #[doc = concat!("In ", $unit, ".")]
            pub fn si(self) -> f64 {
                f64::from(self.0) / $scale
            }
        }
    };
}

const RAD_TO_MDEG: f64 = 180_000.0 / std::f64::consts::PI;

unit!(
    /// A joint angle in 0.001 deg (from and to radians).
    Angle, i32, RAD_TO_MDEG, "rad", "joint angle"
);
unit!(
    /// A gripper stroke in 0.001 mm (from and to metres).
    Stroke, i32, 1e6, "m", "gripper stroke"
);
unit!(
    /// A gripper effort command in 0.001 N*m (0..=5000 accepted by the arm).
    EffortCommand, u16, 1e3, "N*m", "gripper effort"
);
unit!(
    /// A measured gripper effort in 0.001 N*m.
    Effort, i16, 1e3, "N*m", "gripper effort"
);
unit!(
    /// A joint speed in 0.001 rad/s.
    JointSpeed, i16, 1e3, "rad/s", "joint speed"
);
unit!(
    /// A motor current in 0.001 A.
    Current, i16, 1e3, "A", "motor current"
);

impl Current {
    /// Joint torque from this current, N*m: x 1.18125 on J1-3, x 0.95844 on J4-6.
    pub fn torque_nm(self, joint: u8) -> f64 {
        self.si() * if joint <= 3 { 1.181_25 } else { 0.958_44 }
    }
}

/// Emergency-stop frame action (0x150 B0).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum EStop {
    /// 1: stop now.
    Stop,
    /// 2: resume / reset (the arm goes limp).
    Resume,
}

/// Gripper control code (0x159 B6), as piper_sdk's `GripperCtrl` `status_code` defines it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum GripperCode {
    /// 0: disable (not "no change": a control cycle that sends it disables the gripper every
    /// period). The SDK sends it with the set-zero flag to zero the stroke.
    Disable,
    /// 1: enable.
    Enable,
    /// 2: disable and clear errors.
    DisableClear,
    /// 3: enable and clear errors.
    EnableClear,
}

/// The arm's state (0x2A1 B1).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ArmStatus {
    /// 0.
    Normal,
    /// 1.
    EmergencyStop,
    /// 2.
    NoSolution,
    /// 3.
    Singularity,
    /// 4.
    TargetBeyondLimit,
    /// 5.
    JointCommError,
    /// 6.
    BrakeNotReleased,
    /// 7.
    Collision,
    /// 8: overspeed while dragged in teach mode.
    DragOverspeed,
    /// 9: a joint reports an abnormal state.
    JointStatusError,
    /// 0x0A: another error.
    OtherError,
    /// 0x0B: recording a taught trajectory.
    TeachingRecord,
    /// 0x0C: replaying a taught trajectory.
    TeachingExecution,
    /// 0x0D: a replay paused.
    TeachingPause,
    /// 0x0E: the main controller's NTC reads over-temperature.
    ControllerOverTemperature,
    /// 0x0F: the release resistor's NTC reads over-temperature.
    ResistorOverTemperature,
    /// A code piper_sdk does not name.
    Other(u8),
}

impl ArmStatus {
    /// The wire code (0x2A1 B1).
    pub fn code(self) -> u8 {
        match self {
            ArmStatus::Normal => 0,
            ArmStatus::EmergencyStop => 1,
            ArmStatus::NoSolution => 2,
            ArmStatus::Singularity => 3,
            ArmStatus::TargetBeyondLimit => 4,
            ArmStatus::JointCommError => 5,
            ArmStatus::BrakeNotReleased => 6,
            ArmStatus::Collision => 7,
            ArmStatus::DragOverspeed => 8,
            ArmStatus::JointStatusError => 9,
            ArmStatus::OtherError => 0x0A,
            ArmStatus::TeachingRecord => 0x0B,
            ArmStatus::TeachingExecution => 0x0C,
            ArmStatus::TeachingPause => 0x0D,
            ArmStatus::ControllerOverTemperature => 0x0E,
            ArmStatus::ResistorOverTemperature => 0x0F,
            ArmStatus::Other(c) => c,
        }
    }

    /// The status of wire code `c`.
    pub fn from_code(c: u8) -> Self {
        match c {
            0 => ArmStatus::Normal,
            1 => ArmStatus::EmergencyStop,
            2 => ArmStatus::NoSolution,
            3 => ArmStatus::Singularity,
            4 => ArmStatus::TargetBeyondLimit,
            5 => ArmStatus::JointCommError,
            6 => ArmStatus::BrakeNotReleased,
            7 => ArmStatus::Collision,
            8 => ArmStatus::DragOverspeed,
            9 => ArmStatus::JointStatusError,
            0x0A => ArmStatus::OtherError,
            0x0B => ArmStatus::TeachingRecord,
            0x0C => ArmStatus::TeachingExecution,
            0x0D => ArmStatus::TeachingPause,
            0x0E => ArmStatus::ControllerOverTemperature,
            0x0F => ArmStatus::ResistorOverTemperature,
            c => ArmStatus::Other(c),
        }
    }

    /// Whether the driver must stop commanding: the e-stop, a collision, any joint or controller
    /// error (communication, joint state, "other", either over-temperature), and the teach
    /// modes, in which the arm follows the operator's hands, not the bus. No solution, a
    /// singularity, a target beyond a limit and an unreleased brake refuse one target and are
    /// not fatal; nor is a code piper_sdk does not name.
    pub fn is_fatal(self) -> bool {
        matches!(
            self,
            ArmStatus::EmergencyStop
                | ArmStatus::JointCommError
                | ArmStatus::Collision
                | ArmStatus::DragOverspeed
                | ArmStatus::JointStatusError
                | ArmStatus::OtherError
                | ArmStatus::TeachingRecord
                | ArmStatus::TeachingExecution
                | ArmStatus::TeachingPause
                | ArmStatus::ControllerOverTemperature
                | ArmStatus::ResistorOverTemperature
        )
    }
}

/// A frame from the host to the arm.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Command {
    /// 0x150.
    EmergencyStop(EStop),
    /// 0x151: control mode (1 = CAN), move mode (1 = joint), speed % (0..=100), MIT mode.
    MotionControl {
        /// B0 control mode (1 = CAN command mode).
        control_mode: u8,
        /// B1 move mode (1 = joint).
        move_mode: u8,
        /// B2 speed, percent.
        speed_percent: u8,
        /// B3: 0xAD = MIT, 0x00 = position-velocity.
        mit: bool,
    },
    /// 0x155 (J1, J2), 0x156 (J3, J4), 0x157 (J5, J6): `first` is 1, 3 or 5.
    JointTargets {
        /// The first joint of the pair.
        first: u8,
        /// The two targets.
        angles: [Angle; 2],
    },
    /// 0x159.
    Gripper {
        /// Stroke target.
        stroke: Stroke,
        /// Effort limit (0..=5000 mN*m).
        effort: EffortCommand,
        /// Control code.
        code: GripperCode,
        /// B7 0xAE: set the current stroke as zero.
        set_zero: bool,
    },
    /// 0x470 FC: make this arm a follower.
    SetFollower,
    /// 0x471: enable (`true`) or disable motor `motor` (1..=6; 7 and 0xFF, which piper_sdk
    /// sends, both mean all).
    Enable {
        /// Motor number.
        motor: u8,
        /// Enable or disable.
        enable: bool,
    },
}

/// A frame from the arm to the host.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Feedback {
    /// 0x2A1.
    Status {
        /// B0.
        control_mode: u8,
        /// B1.
        arm_status: ArmStatus,
        /// B4.
        motion_status: u8,
        /// B6: angle-limit bits of J1..J6 (bit 0 = J1).
        angle_limit: u8,
        /// B7: communication-error bits of J1..J6.
        comm_error: u8,
    },
    /// 0x2A5 (J1, J2), 0x2A6 (J3, J4), 0x2A7 (J5, J6).
    Joints {
        /// The first joint of the pair.
        first: u8,
        /// The two angles.
        angles: [Angle; 2],
    },
    /// 0x2A8.
    Gripper {
        /// Stroke.
        stroke: Stroke,
        /// Effort.
        effort: Effort,
        /// B6 status bits (bit 6 = enabled).
        status: u8,
    },
    /// 0x251..=0x256.
    HighSpeed {
        /// Joint 1..=6.
        joint: u8,
        /// Speed.
        speed: JointSpeed,
        /// Current.
        current: Current,
    },
    /// 0x261..=0x266.
    LowSpeed {
        /// Joint 1..=6.
        joint: u8,
        /// Supply voltage, 0.1 V.
        voltage_dv: u16,
        /// Driver temperature, deg C.
        driver_temp_c: i16,
        /// Motor temperature, deg C.
        motor_temp_c: i8,
        /// B5 status bits (bit 6 = enabled).
        status: u8,
        /// Bus current, 0.001 A.
        bus_current_ma: u16,
    },
}

/// Bit 6 of a driver or gripper status byte: enabled.
pub const ENABLED_BIT: u8 = 1 << 6;

const PAIR_CMD: [u16; 3] = [0x155, 0x156, 0x157];
const PAIR_FB: [u16; 3] = [0x2A5, 0x2A6, 0x2A7];

fn pair_index(first: u8) -> Result<usize, ProtocolError> {
    match first {
        1 => Ok(0),
        3 => Ok(1),
        5 => Ok(2),
        _ => Err(ProtocolError::Range {
            what: "first joint of a pair",
            value: f64::from(first),
            detail: "must be 1, 3 or 5",
        }),
    }
}

fn i32_pair(a: i32, b: i32) -> [u8; 8] {
    let mut d = [0u8; 8];
    d[..4].copy_from_slice(&a.to_be_bytes());
    d[4..].copy_from_slice(&b.to_be_bytes());
    d
}

impl Command {
    /// The frame of this command.
    pub fn encode(&self) -> Result<CanFrame, ProtocolError> {
        Ok(match *self {
            Command::EmergencyStop(a) => {
                CanFrame::full(0x150, [if a == EStop::Stop { 1 } else { 2 }, 0, 0, 0, 0, 0, 0, 0])
            }
            Command::MotionControl { control_mode, move_mode, speed_percent, mit } => {
                if speed_percent > 100 {
                    return Err(ProtocolError::Range {
                        what: "speed percent",
                        value: f64::from(speed_percent),
                        detail: "must be 0..=100",
                    });
                }
                CanFrame::full(0x151, [control_mode, move_mode, speed_percent, if mit { 0xAD } else { 0 }, 0, 0, 0, 0])
            }
            Command::JointTargets { first, angles } => {
                CanFrame::full(PAIR_CMD[pair_index(first)?], i32_pair(angles[0].0, angles[1].0))
            }
            Command::Gripper { stroke, effort, code, set_zero } => {
                if effort.0 > 5000 {
                    return Err(ProtocolError::Range {
                        what: "gripper effort",
                        value: effort.si(),
                        detail: "must be 0..=5 N*m",
                    });
                }
                let mut d = [0u8; 8];
                d[..4].copy_from_slice(&stroke.0.to_be_bytes());
                d[4..6].copy_from_slice(&effort.0.to_be_bytes());
                d[6] = match code {
                    GripperCode::Disable => 0,
                    GripperCode::Enable => 1,
                    GripperCode::DisableClear => 2,
                    GripperCode::EnableClear => 3,
                };
                d[7] = if set_zero { 0xAE } else { 0 };
                CanFrame::full(0x159, d)
            }
            Command::SetFollower => CanFrame::full(0x470, [0xFC, 0, 0, 0, 0, 0, 0, 0]),
            Command::Enable { motor, enable } => {
                if !is_motor(motor) {
                    return Err(ProtocolError::Range {
                        what: "motor number",
                        value: f64::from(motor),
                        detail: "must be 1..=7 or 0xFF (7 and 0xFF = all)",
                    });
                }
                CanFrame::full(0x471, [motor, if enable { 0x02 } else { 0x01 }, 0, 0, 0, 0, 0, 0])
            }
        })
    }

    /// The command in `frame` (what the simulated firmware reads).
    pub fn decode(frame: &CanFrame) -> Result<Self, ProtocolError> {
        let id = frame.id();
        let d = need(frame, 8)?;
        let field = |byte: usize, detail: String| ProtocolError::Field { id, byte, detail };
        Ok(match id {
            0x150 => Command::EmergencyStop(match d[0] {
                1 => EStop::Stop,
                2 => EStop::Resume,
                v => return Err(field(0, format!("e-stop action {v}: expected 1 or 2"))),
            }),
            0x151 => Command::MotionControl {
                control_mode: d[0],
                move_mode: d[1],
                speed_percent: if d[2] <= 100 { d[2] } else { return Err(field(2, format!("speed {}% > 100", d[2]))) },
                mit: match d[3] {
                    0xAD => true,
                    0x00 => false,
                    v => return Err(field(3, format!("mode 0x{v:02X}: expected 0x00 or 0xAD"))),
                },
            },
            0x155..=0x157 => Command::JointTargets {
                first: 1 + 2 * (id - 0x155) as u8,
                angles: [Angle(be_i32(&d[0..4])), Angle(be_i32(&d[4..8]))],
            },
            0x159 => Command::Gripper {
                stroke: Stroke(be_i32(&d[0..4])),
                effort: EffortCommand(u16::from_be_bytes([d[4], d[5]])),
                code: match d[6] {
                    0 => GripperCode::Disable,
                    1 => GripperCode::Enable,
                    2 => GripperCode::DisableClear,
                    3 => GripperCode::EnableClear,
                    v => return Err(field(6, format!("gripper code {v}: expected 0..=3"))),
                },
                set_zero: d[7] == 0xAE,
            },
            0x470 if d[0] == 0xFC => Command::SetFollower,
            0x470 => return Err(field(0, format!("0x{:02X}: expected 0xFC", d[0]))),
            0x471 => Command::Enable {
                motor: if is_motor(d[0]) {
                    d[0]
                } else {
                    return Err(field(0, format!("motor {}: expected 1..=7 or 0xFF", d[0])));
                },
                enable: match d[1] {
                    0x02 => true,
                    0x01 => false,
                    v => return Err(field(1, format!("0x{v:02X}: expected 0x01 or 0x02"))),
                },
            },
            _ => return Err(ProtocolError::Id { id: u32::from(id), detail: "not a Piper command" }),
        })
    }
}

/// Motor numbers of 0x471: one driver (1..=6), or all (7, and 0xFF as piper_sdk sends it).
fn is_motor(m: u8) -> bool {
    (1..=7).contains(&m) || m == 0xFF
}

/// The largest joint angle feedback can plausibly carry, 0.001 deg (piper_sdk drops joint
/// frames beyond +-3000 deg: a corrupted frame, not a reading).
pub const MAX_PLAUSIBLE_ANGLE: i32 = 3_000_000;

/// The largest gripper stroke feedback can plausibly carry, 0.001 mm (piper_sdk drops gripper
/// frames beyond 150 mm).
pub const MAX_PLAUSIBLE_STROKE: i32 = 150_000;

fn be_i32(b: &[u8]) -> i32 {
    i32::from_be_bytes([b[0], b[1], b[2], b[3]])
}

fn need(frame: &CanFrame, n: usize) -> Result<&[u8], ProtocolError> {
    let d = frame.data();
    if d.len() < n {
        return Err(ProtocolError::Length { id: frame.id(), expected: n, got: d.len() });
    }
    Ok(d)
}

impl Feedback {
    /// The frame of this feedback (what the simulated firmware sends).
    pub fn encode(&self) -> Result<CanFrame, ProtocolError> {
        let joint_id = |base: u16, joint: u8| {
            if (1..=6).contains(&joint) {
                Ok(base + u16::from(joint) - 1)
            } else {
                Err(ProtocolError::Range { what: "joint", value: f64::from(joint), detail: "must be 1..=6" })
            }
        };
        Ok(match *self {
            Feedback::Status { control_mode, arm_status, motion_status, angle_limit, comm_error } => CanFrame::full(
                0x2A1,
                [control_mode, arm_status.code(), 0, 0, motion_status, 0, angle_limit, comm_error],
            ),
            Feedback::Joints { first, angles } => {
                CanFrame::full(PAIR_FB[pair_index(first)?], i32_pair(angles[0].0, angles[1].0))
            }
            Feedback::Gripper { stroke, effort, status } => {
                let mut d = [0u8; 8];
                d[..4].copy_from_slice(&stroke.0.to_be_bytes());
                d[4..6].copy_from_slice(&effort.0.to_be_bytes());
                d[6] = status;
                CanFrame::full(0x2A8, d)
            }
            Feedback::HighSpeed { joint, speed, current } => {
                let mut d = [0u8; 8];
                d[..2].copy_from_slice(&speed.0.to_be_bytes());
                d[2..4].copy_from_slice(&current.0.to_be_bytes());
                CanFrame::full(joint_id(0x251, joint)?, d)
            }
            Feedback::LowSpeed { joint, voltage_dv, driver_temp_c, motor_temp_c, status, bus_current_ma } => {
                let mut d = [0u8; 8];
                d[..2].copy_from_slice(&voltage_dv.to_be_bytes());
                d[2..4].copy_from_slice(&driver_temp_c.to_be_bytes());
                d[4] = motor_temp_c.to_be_bytes()[0];
                d[5] = status;
                d[6..8].copy_from_slice(&bus_current_ma.to_be_bytes());
                CanFrame::full(joint_id(0x261, joint)?, d)
            }
        })
    }

    /// The feedback in `frame`; `Ok(None)` for ids of the arm's that this driver does not read
    /// (the protocol has more), an error for a malformed frame of an id it does read.
    pub fn decode(frame: &CanFrame) -> Result<Option<Self>, ProtocolError> {
        let id = frame.id();
        if !matches!(id, 0x2A1 | 0x2A5..=0x2A8 | 0x251..=0x256 | 0x261..=0x266) {
            return Ok(None);
        }
        let d = need(frame, 8)?;
        Ok(Some(match id {
            0x2A1 => Feedback::Status {
                control_mode: d[0],
                arm_status: ArmStatus::from_code(d[1]),
                motion_status: d[4],
                angle_limit: d[6],
                comm_error: d[7],
            },
            0x2A5..=0x2A7 => {
                let angles = [Angle(be_i32(&d[0..4])), Angle(be_i32(&d[4..8]))];
                for (k, a) in angles.iter().enumerate() {
                    if a.0.unsigned_abs() > MAX_PLAUSIBLE_ANGLE.unsigned_abs() {
                        return Err(ProtocolError::Field {
                            id,
                            byte: 4 * k,
                            detail: format!(
                                "joint angle {:.3} deg beyond +-3000 deg: a corrupted frame",
                                f64::from(a.0) / 1e3
                            ),
                        });
                    }
                }
                Feedback::Joints { first: 1 + 2 * (id - 0x2A5) as u8, angles }
            }
            0x2A8 => Feedback::Gripper {
                stroke: match be_i32(&d[0..4]) {
                    s if s.unsigned_abs() > MAX_PLAUSIBLE_STROKE.unsigned_abs() => {
                        return Err(ProtocolError::Field {
                            id,
                            byte: 0,
                            detail: format!(
                                "gripper stroke {:.3} mm beyond 150 mm: a corrupted frame",
                                f64::from(s) / 1e3
                            ),
                        });
                    }
                    s => Stroke(s),
                },
                effort: Effort(i16::from_be_bytes([d[4], d[5]])),
                status: d[6],
            },
            0x251..=0x256 => Feedback::HighSpeed {
                joint: (id - 0x250) as u8,
                speed: JointSpeed(i16::from_be_bytes([d[0], d[1]])),
                current: Current(i16::from_be_bytes([d[2], d[3]])),
            },
            _ => Feedback::LowSpeed {
                joint: (id - 0x260) as u8,
                voltage_dv: u16::from_be_bytes([d[0], d[1]]),
                driver_temp_c: i16::from_be_bytes([d[2], d[3]]),
                motor_temp_c: i8::from_be_bytes([d[4]]),
                status: d[5],
                bus_current_ma: u16::from_be_bytes([d[6], d[7]]),
            },
        }))
    }
}
