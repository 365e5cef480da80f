//! The Xense bridge against the real sidecar script in `--fake` mode (a separate Python
//! process): synthetic frames, every kind of malformed frame, dropped frames, reconnection.
#![cfg(unix)]

use std::time::Duration;

use tactile_io::payload::{Side, Timestamp};
use tactile_io::source::{TactileSource, TactileSourceError};
use tactile_io::xense::{BridgeConfig, XenseBridge};

mod common;
use common::Sidecar;

fn sidecar(mode: &str, frames: u32, once: bool) -> Sidecar {
    let frames = frames.to_string();
    let mut args = vec!["--fake", mode, "--frames", &frames, "--fps", "200"];
    if once {
        args.push("--once");
    }
    common::start(&args, |_| {}, "")
}

fn bridge(s: &Sidecar) -> XenseBridge {
    XenseBridge::connect(BridgeConfig {
        socket: s.socket.clone(),
        side: Side::Left,
        image_hw: (28, 16),
        read_timeout: Duration::from_millis(500),
    })
    .unwrap()
}

fn read_all(b: &mut XenseBridge, n: usize) -> (Vec<Timestamp>, Option<TactileSourceError>) {
    let mut times = Vec::new();
    for _ in 0..n {
        match b.next_reading(Timestamp(0)) {
            Ok((t, r)) => {
                assert_eq!((r.image.height(), r.image.width()), (28, 16));
                times.push(t);
            }
            Err(e) => return (times, Some(e)),
        }
    }
    (times, None)
}

#[test]
fn synthetic_frames_arrive_valid_and_in_order() {
    let s = sidecar("synthetic", 20, true);
    let mut b = bridge(&s);
    assert!(b.name().contains("fake-synthetic"), "{}", b.name());
    let (times, err) = read_all(&mut b, 20);
    assert!(err.is_none(), "{err:?}");
    assert!(times.windows(2).all(|w| w[1] > w[0]));
    assert_eq!(b.dropped(), 0);
}

#[test]
fn malformed_frames_are_named_errors() {
    for (mode, needle) in [
        ("bad-magic", "bad magic"),
        ("nan", "force field"),
        ("backwards", "not after"),
        ("wrong-size", "image 29 x 16"),
    ] {
        let s = sidecar(mode, 8, true);
        let mut b = bridge(&s);
        let (times, err) = read_all(&mut b, 8);
        assert_eq!(times.len(), 3, "{mode}: three good frames first");
        let e = err.unwrap_or_else(|| panic!("{mode}: no error")).to_string();
        assert!(e.contains(needle) && e.contains("xense-left"), "{mode}: {e}");
    }
}

#[test]
fn gaps_count_as_dropped_and_a_dead_link_is_a_clear_error() {
    let s = sidecar("gap", 8, true);
    let mut b = bridge(&s);
    let (times, err) = read_all(&mut b, 8);
    assert_eq!(times.len(), 8, "{err:?}");
    assert_eq!(b.dropped(), 2, "sequence 2 -> 5 skips two frames");

    // A frame cut in half, then the sidecar exits: the reconnect fails with a clear error.
    let s = sidecar("short", 8, true);
    let mut b = bridge(&s);
    let (times, err) = read_all(&mut b, 8);
    assert_eq!(times.len(), 3);
    let err = err.unwrap();
    // Typed: the reconnect is decided on the variant, not on the message's words.
    assert!(matches!(err, TactileSourceError::Link { .. }), "{err:?}");
    assert!(std::error::Error::source(&err).is_some(), "the OS error is kept as the cause: {err:?}");
    let e = err.to_string();
    assert!(e.contains("connecting") || e.contains("reading"), "{e}");
}

#[test]
fn the_bridge_reconnects_to_a_restarted_stream() {
    // Without --once the sidecar serves again after the first client's stream ends.
    let s = sidecar("synthetic", 4, false);
    let mut b = bridge(&s);
    let (times, err) = read_all(&mut b, 7);
    assert!(err.is_none(), "{err:?}");
    assert_eq!(times.len(), 7);
    assert_eq!(b.reconnects(), 1);
    let e = XenseBridge::connect(BridgeConfig {
        socket: "/nonexistent/x.sock".into(),
        side: Side::Right,
        image_hw: (28, 16),
        read_timeout: Duration::from_millis(100),
    })
    .err()
    .unwrap()
    .to_string();
    assert!(e.contains("xense_bridge.py"), "{e}");
}

/// A frame's header bytes for an `h x w` image and a payload of `len` bytes.
fn header_bytes(seq: u64, h: u16, w: u16, len: u32) -> [u8; tactile_io::xense::HEADER_LEN] {
    let mut b = [0u8; tactile_io::xense::HEADER_LEN];
    b[..4].copy_from_slice(tactile_io::xense::MAGIC);
    b[4..6].copy_from_slice(&(tactile_io::xense::HEADER_LEN as u16).to_le_bytes());
    b[8..16].copy_from_slice(&seq.to_le_bytes());
    b[16..24].copy_from_slice(&(seq * 1000).to_le_bytes());
    b[24..26].copy_from_slice(&h.to_le_bytes());
    b[26..28].copy_from_slice(&w.to_le_bytes());
    b[28..32].copy_from_slice(&len.to_le_bytes());
    b
}

/// Floats per frame after the image: force, flow (35 x 20 x 3 each) and the wrench.
const FLOATS: usize = 2 * tactile_io::payload::GRID_LEN + 6;

/// Cases of the arbitrary-bytes tests: 256, or `TACWAM_FUZZ_CASES` (CI's fuzz smoke runs more).
fn fuzz_cases() -> u32 {
    std::env::var("TACWAM_FUZZ_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(256)
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig::with_cases(fuzz_cases()))]

    #[test]
    fn arbitrary_frame_bytes_never_panic(bytes in proptest::collection::vec(proptest::prelude::any::<u8>(), 0..200)) {
        use tactile_io::xense::{FrameHeader, HEADER_LEN};
        let mut header = [0u8; HEADER_LEN];
        let n = bytes.len().min(HEADER_LEN);
        header[..n].copy_from_slice(&bytes[..n]);
        header[..4].copy_from_slice(b"XBF1");
        header[4] = 32;
        if let Ok(h) = FrameHeader::parse(&header) {
            let _ = h.reading(&bytes, h.image_hw);
        }
    }

    /// Frames that get past the header: a small image, a payload whose length is right or off
    /// by a little, arbitrary image bytes and floats of which some may be NaN or infinite. A
    /// frame is accepted exactly when its length is right and every float finite, and then it
    /// reads back the bytes it carried; anything else is an error, never a panic.
    #[test]
    fn frames_past_the_header_are_read_exactly_or_refused(
        h in 1u16..6,
        w in 1u16..6,
        off in proptest::prop_oneof![9 => proptest::strategy::Just(0i64), 1 => -8i64..8],
        seed in proptest::prelude::any::<u64>(),
        bad in proptest::option::of(0usize..FLOATS),
        bad_value in proptest::prop_oneof![proptest::strategy::Just(f32::NAN), proptest::strategy::Just(f32::INFINITY), proptest::strategy::Just(f32::NEG_INFINITY)],
    ) {
        use tactile_io::xense::FrameHeader;
        let n_img = usize::from(h) * usize::from(w) * 3;
        let right = n_img + FLOATS * 4;
        let len = (right as i64 + off).max(0) as usize;
        let mut rng = seed;
        let mut next = || { rng = rng.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407); rng };
        let image: Vec<u8> = (0..n_img).map(|_| (next() >> 56) as u8).collect();
        let mut floats: Vec<f32> = (0..FLOATS).map(|_| ((next() >> 40) as f32 / 16_777_216.0 - 0.5) * 10.0).collect();
        if let Some(i) = bad {
            floats[i] = bad_value;
        }
        let mut payload = image.clone();
        payload.extend(floats.iter().flat_map(|f| f.to_le_bytes()));
        payload.resize(len, 0);
        let header = header_bytes(3, h, w, len as u32);
        let parsed = FrameHeader::parse(&header);
        proptest::prop_assert_eq!(parsed.is_ok(), off == 0 || len == right, "{:?}", parsed);
        if let Ok(head) = parsed {
            let got = head.reading(&payload, (u32::from(h), u32::from(w)));
            proptest::prop_assert_eq!(got.is_ok(), bad.is_none(), "{:?}", got.as_ref().err());
            if let Ok(r) = got {
                proptest::prop_assert_eq!(r.image.data(), &image[..]);
                proptest::prop_assert_eq!(r.force.as_slice(), &floats[..tactile_io::payload::GRID_LEN]);
                proptest::prop_assert_eq!(&r.wrench.values()[..], &floats[FLOATS - 6..]);
            }
            // The header's own size is the only one accepted.
            proptest::prop_assert!(head.reading(&payload, (u32::from(h) + 1, u32::from(w))).is_err());
            proptest::prop_assert!(head.reading(&payload[..payload.len() - 1], (u32::from(h), u32::from(w))).is_err());
        }
    }
}
