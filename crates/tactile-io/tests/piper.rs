//! The Piper protocol against byte vectors worked out from piper_sdk's frame layout (`docs/hardware.md`), exhaustive
//! round trips, malformed frames, and the driver against the simulated firmware.

use std::time::{Duration, Instant};

use proptest::prelude::*;
use tactile_io::piper::protocol::{
    Angle, ArmStatus, Current, EStop, Effort, EffortCommand, GripperCode, JointSpeed, ProtocolError, Stroke,
};
use tactile_io::piper::{
    ArmConfig, ArmError, ArmFault, CanBus, CanFrame, Command, Faults, Feedback, MemoryBus, PiperArm, SimulatedPiper,
};

fn hex(f: &CanFrame) -> String {
    format!("{f:?}")
}

#[test]
fn commands_match_the_documented_bytes() {
    let deg = |d: f64| Angle::from_si(d.to_radians()).unwrap();
    let c = Command::JointTargets { first: 1, angles: [deg(90.0), deg(-45.5)] };
    assert_eq!(hex(&c.encode().unwrap()), "155#00015F90FFFF4E44");
    let c = Command::JointTargets { first: 5, angles: [deg(0.001), deg(0.0)] };
    assert_eq!(hex(&c.encode().unwrap()), "157#0000000100000000");
    let g = Command::Gripper {
        stroke: Stroke::from_si(0.035).unwrap(),
        effort: EffortCommand::from_si(1.0).unwrap(),
        code: GripperCode::Enable,
        set_zero: false,
    };
    assert_eq!(hex(&g.encode().unwrap()), "159#000088B803E80100");
    let z =
        Command::Gripper { stroke: Stroke(0), effort: EffortCommand(0), code: GripperCode::Disable, set_zero: true };
    assert_eq!(hex(&z.encode().unwrap()), "159#00000000000000AE");
    assert_eq!(hex(&Command::Enable { motor: 7, enable: true }.encode().unwrap()), "471#0702000000000000");
    assert_eq!(hex(&Command::Enable { motor: 7, enable: false }.encode().unwrap()), "471#0701000000000000");
    let m = Command::MotionControl { control_mode: 1, move_mode: 1, speed_percent: 50, mit: false };
    assert_eq!(hex(&m.encode().unwrap()), "151#0101320000000000");
    assert_eq!(hex(&Command::EmergencyStop(EStop::Stop).encode().unwrap()), "150#0100000000000000");
    assert_eq!(hex(&Command::EmergencyStop(EStop::Resume).encode().unwrap()), "150#0200000000000000");
    assert_eq!(hex(&Command::SetFollower.encode().unwrap()), "470#FC00000000000000");
}

#[test]
fn feedback_decodes_from_the_documented_bytes() {
    let f = |id: u16, b: [u8; 8]| Feedback::decode(&CanFrame::new(id, &b).unwrap()).unwrap().unwrap();
    match f(0x2A5, [0xFF, 0xFF, 0xFA, 0x24, 0x00, 0x01, 0x87, 0x9A]) {
        Feedback::Joints { first: 1, angles } => {
            assert_eq!(angles, [Angle(-1500), Angle(100_250)]);
            assert!((angles[1].si().to_degrees() - 100.25).abs() < 1e-9);
        }
        other => panic!("{other:?}"),
    }
    match f(0x253, [0xF6, 0x3C, 0x04, 0xB0, 0, 0, 0, 0]) {
        Feedback::HighSpeed { joint: 3, speed, current } => {
            assert_eq!((speed, current), (JointSpeed(-2500), Current(1200)));
            assert!((current.torque_nm(3) - 1.4175).abs() < 1e-9);
            assert!((current.torque_nm(4) - 1.2 * 0.95844).abs() < 1e-9);
        }
        other => panic!("{other:?}"),
    }
    match f(0x2A1, [0x01, 0x07, 0, 0, 0x02, 0, 0b0000_0100, 0b0010_0000]) {
        Feedback::Status { arm_status, angle_limit, comm_error, motion_status, .. } => {
            assert_eq!(arm_status, ArmStatus::Collision);
            assert!(arm_status.is_fatal());
            assert_eq!((angle_limit, comm_error, motion_status), (4, 32, 2), "J3 at its limit, J6 not talking");
        }
        other => panic!("{other:?}"),
    }
    match f(0x264, [0x00, 0xF0, 0x00, 0x2A, 0xE2, 0x40, 0x01, 0x2C]) {
        Feedback::LowSpeed {
            joint: 4,
            voltage_dv: 240,
            driver_temp_c: 42,
            motor_temp_c: -30,
            status: 0x40,
            bus_current_ma: 300,
        } => {}
        other => panic!("{other:?}"),
    }
    match f(0x2A8, [0x00, 0x00, 0x4E, 0x20, 0xFF, 0x38, 0x40, 0]) {
        Feedback::Gripper { stroke: Stroke(20_000), effort: Effort(-200), status: 0x40 } => {}
        other => panic!("{other:?}"),
    }
    // Ids the driver does not read are skipped, not errors.
    assert_eq!(Feedback::decode(&CanFrame::new(0x481, &[0; 8]).unwrap()).unwrap(), None);
}

#[test]
fn malformed_frames_are_errors_that_name_the_frame() {
    let short = CanFrame::new(0x2A5, &[0, 1, 2]).unwrap();
    assert_eq!(Feedback::decode(&short).unwrap_err(), ProtocolError::Length { id: 0x2A5, expected: 8, got: 3 });
    let e = Command::decode(&CanFrame::new(0x151, &[1, 1, 101, 0, 0, 0, 0, 0]).unwrap()).unwrap_err().to_string();
    assert!(e.contains("0x151") && e.contains("byte 2"), "{e}");
    let e = Command::decode(&CanFrame::new(0x471, &[9, 2, 0, 0, 0, 0, 0, 0]).unwrap()).unwrap_err().to_string();
    assert!(e.contains("0x471") && e.contains("motor 9"), "{e}");
    assert!(Command::decode(&CanFrame::new(0x2A1, &[0; 8]).unwrap()).is_err());
    assert!(CanFrame::new(0x800, &[]).is_err());
    assert!(CanFrame::new(0x100, &[0; 9]).is_err());
    assert!(Angle::from_si(f64::NAN).is_err());
    assert!(Angle::from_si(1e9).is_err());
    assert!(EffortCommand::from_si(-1.0).is_err());
    let big = Command::Gripper {
        stroke: Stroke(0),
        effort: EffortCommand(6000),
        code: GripperCode::Disable,
        set_zero: false,
    };
    assert!(big.encode().is_err());
    assert!(Command::JointTargets { first: 2, angles: [Angle(0); 2] }.encode().is_err());
}

fn command() -> impl Strategy<Value = Command> {
    let angle = any::<i32>().prop_map(Angle);
    prop_oneof![
        prop_oneof![Just(EStop::Stop), Just(EStop::Resume)].prop_map(Command::EmergencyStop),
        (any::<u8>(), any::<u8>(), 0u8..=100, any::<bool>()).prop_map(|(c, m, s, mit)| Command::MotionControl {
            control_mode: c,
            move_mode: m,
            speed_percent: s,
            mit
        }),
        (prop_oneof![Just(1u8), Just(3), Just(5)], angle.clone(), angle)
            .prop_map(|(first, a, b)| Command::JointTargets { first, angles: [a, b] }),
        (any::<i32>(), 0u16..=5000, 0u8..4, any::<bool>()).prop_map(|(s, e, c, z)| Command::Gripper {
            stroke: Stroke(s),
            effort: EffortCommand(e),
            code: [GripperCode::Disable, GripperCode::Enable, GripperCode::DisableClear, GripperCode::EnableClear]
                [usize::from(c)],
            set_zero: z
        }),
        Just(Command::SetFollower),
        (prop_oneof![1u8..=7, Just(0xFF)], any::<bool>()).prop_map(|(motor, enable)| Command::Enable { motor, enable }),
    ]
}

fn feedback() -> impl Strategy<Value = Feedback> {
    prop_oneof![
        (any::<u8>(), any::<u8>(), any::<u8>(), any::<u8>(), any::<u8>()).prop_map(|(c, s, m, a, e)| {
            Feedback::Status {
                control_mode: c,
                arm_status: ArmStatus::from_code(s),
                motion_status: m,
                angle_limit: a,
                comm_error: e,
            }
        }),
        // Feedback round-trips inside the plausible range; beyond it the decoder rejects the frame.
        (prop_oneof![Just(1u8), Just(3), Just(5)], -3_000_000i32..=3_000_000, -3_000_000i32..=3_000_000)
            .prop_map(|(first, a, b)| Feedback::Joints { first, angles: [Angle(a), Angle(b)] }),
        (-150_000i32..=150_000, any::<i16>(), any::<u8>()).prop_map(|(s, e, st)| Feedback::Gripper {
            stroke: Stroke(s),
            effort: Effort(e),
            status: st
        }),
        (1u8..=6, any::<i16>(), any::<i16>()).prop_map(|(joint, s, c)| Feedback::HighSpeed {
            joint,
            speed: JointSpeed(s),
            current: Current(c)
        }),
        (1u8..=6, any::<u16>(), any::<i16>(), any::<i8>(), any::<u8>(), any::<u16>()).prop_map(
            |(joint, v, dt, mt, st, bc)| Feedback::LowSpeed {
                joint,
                voltage_dv: v,
                driver_temp_c: dt,
                motor_temp_c: mt,
                status: st,
                bus_current_ma: bc
            }
        ),
    ]
}

proptest! {
    #[test]
    fn every_command_round_trips(c in command()) {
        prop_assert_eq!(Command::decode(&c.encode().unwrap()).unwrap(), c);
    }

    #[test]
    fn every_feedback_round_trips(f in feedback()) {
        prop_assert_eq!(Feedback::decode(&f.encode().unwrap()).unwrap(), Some(f));
    }

    #[test]
    fn angles_round_trip_within_half_a_millidegree(rad in -3.2f64..3.2) {
        let a = Angle::from_si(rad).unwrap();
        prop_assert!((a.si() - rad).abs() <= (0.0005f64).to_radians() + 1e-12);
    }
}

/// Cases of the arbitrary-bytes tests: 256, or `TACWAM_FUZZ_CASES` (CI's fuzz smoke runs more).
fn fuzz_cases() -> u32 {
    std::env::var("TACWAM_FUZZ_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(256)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(fuzz_cases()))]

    #[test]
    fn arbitrary_frames_never_panic(id in 0u16..0x800, data in proptest::collection::vec(any::<u8>(), 0..=8)) {
        let f = CanFrame::new(id, &data).unwrap();
        let _ = Command::decode(&f);
        let _ = Feedback::decode(&f);
    }

}

const HOME: [f64; 7] = [0.0, 1.0, -1.0, 0.0, 0.5, 0.0, 0.03];

fn connected() -> (PiperArm, SimulatedPiper) {
    let (host, device) = MemoryBus::pair();
    let peer = SimulatedPiper::spawn(device, HOME);
    let arm = PiperArm::connect(host, ArmConfig { enable_timeout: Duration::from_millis(800), ..ArmConfig::default() })
        .unwrap();
    (arm, peer)
}

fn wait_for(what: &str, mut ok: impl FnMut() -> bool) {
    let t = Instant::now();
    while !ok() {
        assert!(t.elapsed() < Duration::from_secs(3), "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(5));
    }
}

#[test]
fn the_driver_enables_follows_targets_and_disables_on_drop() {
    let (arm, peer) = connected();
    arm.enable().unwrap();
    let st = arm.state();
    assert!(st.enabled.iter().all(|e| *e) && st.status == Some(ArmStatus::Normal));
    assert!((st.q[1] - 1.0).abs() < 1e-4, "feedback cached: {:?}", st.q);
    wait_for("the gripper enable and the first control cycle", || {
        peer.state().gripper_enabled && peer.state().can_mode
    });
    let target = [0.2, 1.1, -0.9, 0.1, 0.4, -0.1, 0.05];
    arm.set_target(target).unwrap();
    wait_for("the arm to reach the target", || arm.state().q.iter().zip(&target).all(|(a, b)| (a - b).abs() < 2e-3));
    // The cycle keeps the gripper enabled (its code 0 would disable it every period).
    std::thread::sleep(Duration::from_millis(50));
    assert!(peer.state().gripper_enabled && arm.state().gripper_enabled, "the cycle disabled the gripper");
    assert!(peer.state().speed_percent == 50);
    // A target outside the limits is refused and names the joint.
    let e = arm.set_target([0.0, -0.2, -1.0, 0.0, 0.0, 0.0, 0.0]).unwrap_err().to_string();
    assert!(e.contains("J2"), "{e}");
    // Control cycles of 5 frames each, paced at 200 Hz: never faster, whatever the machine (the
    // pacing's job); a loaded machine may only make them slower, so the lower bound is only
    // "the cycle runs". The rate itself is measured by `cargo bench -p tactile-io`.
    let before = peer.state().commands;
    let t = Instant::now();
    std::thread::sleep(Duration::from_millis(500));
    let (frames, secs) = (peer.state().commands - before, t.elapsed().as_secs_f64());
    assert_eq!(frames % 5, 0, "whole cycles of 5 frames: {frames}");
    let rate = frames as f64 / secs / 5.0;
    assert!(rate <= 215.0, "{rate} cycles/s: faster than the 200 Hz pacing");
    assert!(frames >= 5 * 10, "{frames} frames in {secs} s: the cycle stalled");
    // A stopper (what a Ctrl-C handler holds) disables from another thread.
    let stopper = arm.stopper();
    std::thread::spawn(move || stopper.disable()).join().unwrap();
    wait_for("the stopper's disable", || peer.state().enabled.iter().all(|e| !e));
    arm.enable().unwrap();
    drop(arm);
    assert!(peer.state().enabled.iter().all(|e| !e), "dropping the driver disables the arm");
}

#[test]
fn stale_feedback_and_fatal_status_latch_a_fault_and_send_the_e_stop() {
    let (arm, peer) = connected();
    arm.enable().unwrap();
    peer.inject(Faults { drop_feedback: true, ..Faults::default() });
    wait_for("the stale fault", || arm.fault().is_some());
    assert!(matches!(arm.fault(), Some(ArmFault::Stale(_))), "{:?}", arm.fault());
    wait_for("the e-stop frame", || peer.state().estopped);
    let e = arm.set_target(HOME).unwrap_err();
    assert!(matches!(e, ArmError::Fault(ArmFault::Stale(_))), "{e}");

    let (arm, peer) = connected();
    arm.enable().unwrap();
    peer.inject(Faults { status: Some(ArmStatus::Collision), ..Faults::default() });
    wait_for("the collision fault", || arm.fault().is_some());
    assert!(matches!(arm.fault(), Some(ArmFault::Status(ArmStatus::Collision))), "{:?}", arm.fault());
    wait_for("the e-stop frame", || peer.state().estopped);
}

#[test]
fn enable_times_out_with_the_reason() {
    let (arm, peer) = connected();
    peer.inject(Faults { refuse_enable: true, ..Faults::default() });
    let e = arm.enable().unwrap_err().to_string();
    assert!(e.contains("J1") && e.contains("J6"), "{e}");
    // No arm at all.
    let (host, _device) = MemoryBus::pair();
    let lonely =
        PiperArm::connect(host, ArmConfig { enable_timeout: Duration::from_millis(200), ..ArmConfig::default() })
            .unwrap();
    let e = lonely.enable().unwrap_err().to_string();
    assert!(e.contains("no feedback"), "{e}");
}

/// piper_sdk's order: drivers enabled, then the gripper's disable+clear and enable frames,
/// then the control cycle; never a cycle (joint targets, a stroke) before the gripper's enable.
#[test]
fn the_gripper_is_enabled_before_the_first_cycle() {
    for _ in 0..5 {
        let (arm, peer) = connected();
        arm.enable().unwrap();
        wait_for("the first control cycle", || peer.state().can_mode);
        let log = peer.state().first_commands;
        let at = |p: &dyn Fn(&Command) -> bool| log.iter().position(p);
        let clear =
            at(&|c| matches!(c, Command::Gripper { code: GripperCode::DisableClear, .. })).expect("disable+clear");
        let enable = at(&|c| matches!(c, Command::Gripper { code: GripperCode::Enable, .. })).expect("enable");
        let first_target = at(&|c| matches!(c, Command::JointTargets { .. } | Command::MotionControl { .. }))
            .expect("a control cycle");
        assert!(clear < enable && enable < first_target, "{log:?}");
    }
}

/// Frames beyond what piper_sdk accepts are corrupt, not readings: never stored, counted as
/// malformed, and (with no valid J1/J2 frame left) the feedback goes stale.
#[test]
fn implausible_feedback_is_rejected_and_goes_stale() {
    let e = Feedback::decode(&CanFrame::new(0x2A5, &[0x00, 0x3D, 0x09, 0x00, 0, 0, 0, 0]).unwrap()).unwrap_err();
    assert!(e.to_string().contains("0x2A5") && e.to_string().contains("4000.000 deg"), "{e}");
    let e = Feedback::decode(&CanFrame::new(0x2A8, &[0x00, 0x02, 0x49, 0xF1, 0, 0, 0, 0]).unwrap()).unwrap_err();
    assert!(e.to_string().contains("150.001 mm"), "{e}");
    assert!(
        Feedback::decode(&CanFrame::new(0x2A5, &[0x00, 0x2D, 0xC6, 0xC0, 0, 0, 0, 0]).unwrap()).is_ok(),
        "3000 deg"
    );
    let (arm, peer) = connected();
    arm.enable().unwrap();
    let before = arm.state().frames[1];
    peer.inject(Faults { corrupt_joints: true, ..Faults::default() });
    wait_for("the stale fault", || arm.fault().is_some());
    assert!(matches!(arm.fault(), Some(ArmFault::Stale(_))), "{:?}", arm.fault());
    let st = arm.state();
    assert!(st.q[0].abs() < 1.0, "a corrupted J1 was stored: {}", st.q[0]);
    assert!(st.frames[1] > before, "rejected frames are counted");
}

/// Disable repeats 0x471 [07 01] until every driver reports disabled, and says which did not.
#[test]
fn disable_is_repeated_until_every_driver_confirms() {
    let (arm, peer) = connected();
    arm.enable().unwrap();
    arm.disable().unwrap();
    assert!(arm.state().enabled.iter().all(|e| !e) && peer.state().enabled.iter().all(|e| !e));
    let (arm, peer) = connected();
    arm.enable().unwrap();
    peer.inject(Faults { ignore_disable: true, ..Faults::default() });
    let sent_before = peer.state().commands;
    let e = arm.disable().unwrap_err();
    assert!(matches!(e, ArmError::DisableUnconfirmed { .. }), "{e}");
    assert!(e.to_string().contains("J1") && e.to_string().contains("J6"), "{e}");
    // Every 10 ms for the 500 ms timeout, not once.
    assert!(peer.state().commands - sent_before >= 10, "{}", peer.state().commands - sent_before);
    peer.inject(Faults::default());
}

/// Every arm status piper_sdk names, and which of them stop the driver.
#[test]
fn arm_statuses_are_classified_as_piper_sdk_names_them() {
    let fatal = [1u8, 5, 7, 8, 9, 0x0A, 0x0B, 0x0C, 0x0D, 0x0E, 0x0F];
    for code in 0u8..=0x10 {
        let s = ArmStatus::from_code(code);
        assert_eq!(s.code(), code);
        assert_eq!(s.is_fatal(), fatal.contains(&code), "{s:?}");
        assert_eq!(matches!(s, ArmStatus::Other(_)), code == 0x10, "{s:?}");
    }
    assert_eq!(ArmStatus::from_code(0x0E), ArmStatus::ControllerOverTemperature);
    // A teach mode reported while commanding latches a fault, as a collision does.
    let (arm, peer) = connected();
    arm.enable().unwrap();
    peer.inject(Faults { status: Some(ArmStatus::TeachingRecord), ..Faults::default() });
    wait_for("the teach-mode fault", || arm.fault().is_some());
    assert!(matches!(arm.fault(), Some(ArmFault::Status(ArmStatus::TeachingRecord))), "{:?}", arm.fault());
}

/// 0x471 with motor 0xFF, as piper_sdk sends "all", is understood.
#[test]
fn enable_frames_for_all_motors_as_the_sdk_sends_them_decode() {
    let c = Command::decode(&CanFrame::new(0x471, &[0xFF, 0x01, 0, 0, 0, 0, 0, 0]).unwrap()).unwrap();
    assert_eq!(c, Command::Enable { motor: 0xFF, enable: false });
    let (mut host, device) = MemoryBus::pair();
    let peer = SimulatedPiper::spawn(device, HOME);
    host.send(&Command::Enable { motor: 0xFF, enable: true }.encode().unwrap()).unwrap();
    wait_for("the drivers to enable", || peer.state().enabled.iter().all(|e| *e));
    host.send(&Command::Enable { motor: 0xFF, enable: false }.encode().unwrap()).unwrap();
    wait_for("the drivers to disable", || peer.state().enabled.iter().all(|e| !e));
}

#[test]
fn a_missing_can_interface_is_a_clear_error() {
    #[cfg(target_os = "linux")]
    {
        let e = tactile_io::piper::bus::SocketCanBus::open("tacwam-no-such-can9").err().unwrap().to_string();
        assert!(e.contains("tacwam-no-such-can9") && e.contains("bitrate 1000000"), "{e}");
    }
    let (mut a, b) = MemoryBus::pair();
    drop(b);
    assert!(a.send(&CanFrame::new(0x150, &[1]).unwrap()).is_err());
}
