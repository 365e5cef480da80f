//! The Xense bridge against the real sidecar script in `--fake` mode (a separate Python
//! process): synthetic frames, every kind of malformed frame, dropped frames, reconnection.
#![cfg(unix)]

use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use tactile_io::payload::{Side, Timestamp};
use tactile_io::source::{TactileSource, TactileSourceError};
use tactile_io::xense::{BridgeConfig, XenseBridge};

struct Sidecar {
    child: Child,
    socket: PathBuf,
    _dir: tempfile::TempDir,
}

impl Drop for Sidecar {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn sidecar(mode: &str, frames: u32, once: bool) -> Sidecar {
    let dir = tempfile::tempdir().unwrap();
    let socket = dir.path().join("x.sock");
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tools/xense_bridge.py");
    let mut cmd = Command::new("python3");
    cmd.arg(&script).arg("--socket").arg(&socket).args([
        "--fake",
        mode,
        "--frames",
        &frames.to_string(),
        "--fps",
        "200",
    ]);
    if once {
        cmd.arg("--once");
    }
    let child = cmd.stdout(Stdio::null()).stderr(Stdio::null()).spawn().expect("python3 runs tools/xense_bridge.py");
    let t = Instant::now();
    while !socket.exists() {
        assert!(t.elapsed() < Duration::from_secs(10), "the sidecar did not start");
        std::thread::sleep(Duration::from_millis(20));
    }
    Sidecar { child, socket, _dir: dir }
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
    let e = err.unwrap().to_string();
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

proptest::proptest! {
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
}
