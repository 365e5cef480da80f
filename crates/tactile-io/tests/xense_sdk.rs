//! The Xense sidecar's real path (the code that calls the SDK) against `tools/fake_xensesdk`, a
//! stand-in with the SDK's names, shapes, units, signs and start-up behaviour: what reaches
//! `XenseBridge` is in the payload conventions (pressing +z, flow in mm, torques in N m about
//! the pad centre), stamped with capture times, with real drops counted and the zero handled.
//! Needs python3 with numpy (`.ci/run` installs it).
#![cfg(unix)]

use std::time::Duration;

use tactile_io::payload::{GRID_COLS, GRID_ROWS, SensorReading, Side, Timestamp};
use tactile_io::source::TactileSource;
use tactile_io::xense::{BridgeConfig, XenseBridge};

mod common;
use common::Sidecar;

const HW: (u32, u32) = (28, 16);

/// The sidecar in SDK mode for `serial`, the fake SDK configured by `env` (`FAKE_XENSE_*`).
fn sdk_sidecar(serial: &str, fps: f64, env: &[(&str, &str)]) -> Sidecar {
    let size = format!("{}x{}", HW.0, HW.1);
    let fps = fps.to_string();
    let args = ["--serial", serial, "--image-size", &size, "--fps", &fps];
    common::start(
        &args,
        |cmd| {
            cmd.env("PYTHONPATH", common::root().join("tools/fake_xensesdk"))
                .env("FAKE_XENSE_SERIALS", "OG000101,OG000102")
                .env("FAKE_XENSE_CREATE_S", "0.6");
            for (k, v) in env {
                cmd.env(format!("FAKE_XENSE_{k}"), v);
            }
        },
        " (is numpy installed?)",
    )
}

/// Connects with the rig's 200 ms read timeout.
fn connect(s: &Sidecar) -> Result<XenseBridge, tactile_io::source::TactileSourceError> {
    XenseBridge::connect(BridgeConfig {
        socket: s.socket.clone(),
        side: Side::Left,
        image_hw: HW,
        read_timeout: Duration::from_millis(200),
    })
}

fn read(b: &mut XenseBridge, n: usize) -> Vec<(Timestamp, SensorReading)> {
    (0..n).map(|k| b.next_reading(Timestamp(0)).unwrap_or_else(|e| panic!("frame {k}: {e}"))).collect()
}

/// The fake SDK's mesh (`Mesh3DInit`), m, relative to the pad centre (0, 1.557) cm.
fn lever(r: usize, c: usize) -> (f64, f64) {
    let x = -0.865 + 1.73 * c as f64 / (GRID_COLS - 1) as f64;
    let y = 0.10 + 2.91 * r as f64 / (GRID_ROWS - 1) as f64;
    (x * 0.01, (y - 1.557) * 0.01)
}

#[test]
fn readings_arrive_in_the_payload_units_and_signs() {
    let s = sdk_sidecar("OG000101", 30.0, &[("PROC_HZ", "60")]);
    let mut b = connect(&s).expect("the hello comes once the sensor is ready");
    assert!(b.name().contains("OG000101"), "{}", b.name());
    let frames = read(&mut b, 40);
    let pressed =
        frames.iter().map(|(_, r)| r).max_by(|a, b| a.wrench.values()[2].total_cmp(&b.wrench.values()[2])).unwrap();
    let w = pressed.wrench.values();
    assert!(w[2] > 1.0, "pressing reads as +Fz: {w:?}");
    let (force, flow) = (pressed.force.as_slice(), pressed.flow.as_slice());
    let mut tx = 0.0f64;
    let mut ty = 0.0f64;
    for r in 0..GRID_ROWS {
        for c in 0..GRID_COLS {
            let n = 3 * (r * GRID_COLS + c);
            assert!(force[n + 2] >= 0.0, "node ({r}, {c}) pressing is +z");
            // The fake's gel: 0.05 N per mm of depth at a node, its surface 0.1 cm (1 mm) in per
            // mm: flow in mm is -20 times the node's force.
            assert!((flow[n + 2] + 20.0 * force[n + 2]).abs() < 1e-4, "node ({r}, {c}): flow in mm, not cm");
            let (x, y) = lever(r, c);
            tx += y * f64::from(force[n + 2]);
            ty -= x * f64::from(force[n + 2]);
        }
    }
    // The blob presses 3 mm and 4.43 mm off the centre (+x, +y): T = r x F about the centre, N m.
    assert!(w[3] > 0.0 && w[4] < 0.0, "torques about the pad centre in the payload's frame: {w:?}");
    assert!((f64::from(w[3]) - tx).abs() < 1e-4 && (f64::from(w[4]) - ty).abs() < 1e-4, "{w:?} against ({tx}, {ty})");
    // BGR from the SDK, RGB in the payload, at the size asked (the SDK's rectify_size).
    let px = &pressed.image.data()[..3];
    assert_eq!((px[0], px[2]), (50, 200), "red first: {px:?}");
    assert_eq!((pressed.image.height(), pressed.image.width()), HW);
}

#[test]
fn frames_are_stamped_with_capture_times_and_real_drops_are_counted() {
    // A pipeline faster than the 30 Hz asked: one frame per slot, none missed.
    let s = sdk_sidecar("OG000101", 30.0, &[("PROC_HZ", "90")]);
    let mut b = connect(&s).unwrap();
    let frames = read(&mut b, 30);
    // (A loaded machine may stall the sidecar past a slot now and then.)
    assert!(b.dropped() <= 3, "{} slots missed at 90 of 30 Hz", b.dropped());
    for pair in frames.windows(2) {
        let dt = (pair[1].0.0 - pair[0].0.0) as f64 / 1e9;
        // Capture times of a 60 Hz camera: a whole number of camera periods apart, at least one.
        let periods = dt * 60.0;
        assert!((periods - periods.round()).abs() < 0.02, "{dt} s is not a whole number of camera frames");
        assert!(periods.round() >= 1.0, "{dt} s between frames");
    }
    // A pipeline slower than asked (20 Hz against 30): a third of the slots have no frame (30
    // frames span about 45 slots), more if the machine is slow; the frames sent are not drops.
    let s = sdk_sidecar("OG000101", 30.0, &[("PROC_HZ", "20")]);
    let mut b = connect(&s).unwrap();
    read(&mut b, 30);
    let dropped = b.dropped();
    assert!(dropped >= 8, "{dropped} slots missed over 30 frames at 20 of 30 Hz");
}

#[test]
fn a_bad_serial_names_the_connected_sensors() {
    let s = sdk_sidecar("OG999999", 30.0, &[]);
    let e = connect(&s).err().expect("refused").to_string();
    assert!(e.contains("OG999999") && e.contains("OG000101, OG000102"), "{e}");
}

#[test]
fn the_zero_is_taken_with_the_gel_free_and_on_request() {
    // The gel is pressed while the SDK creates the sensor (which takes its zero then): the
    // sidecar zeroes again once it is free, so rest reads as rest, not as a pull.
    let s = sdk_sidecar("OG000101", 30.0, &[("PROC_HZ", "60"), ("TOUCHED_AT_CREATE", "1"), ("PERIOD_S", "0.5")]);
    let mut b = connect(&s).unwrap();
    let frames = read(&mut b, 20);
    let least = frames.iter().map(|(_, r)| r.wrench.values()[2]).fold(f32::INFINITY, f32::min);
    assert!(least > -1e-3, "rest reads {least} N: the zero was taken pressed");
    assert_eq!(b.rezeroes(), 0);
    b.rezero().unwrap();
    for _ in 0..60 {
        read(&mut b, 1);
        if b.rezeroes() > 0 {
            break;
        }
    }
    read(&mut b, 10);
    assert_eq!(b.rezeroes(), 1, "the first frame after the re-zero is flagged, and only it");
}
