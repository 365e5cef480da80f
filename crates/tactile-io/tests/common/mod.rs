//! A `tools/xense_bridge.py` process for the bridge tests, killed when dropped.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// A running sidecar and its socket.
pub(crate) struct Sidecar {
    child: Child,
    /// The socket it serves.
    pub(crate) socket: PathBuf,
    _dir: tempfile::TempDir,
}

impl Drop for Sidecar {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The repository's root.
pub(crate) fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// Starts `python3 tools/xense_bridge.py --socket <tmp> <args>` as `configure` sets it up, and
/// waits until its socket exists (`hint` says what a start that never comes may lack).
pub(crate) fn start(args: &[&str], configure: impl FnOnce(&mut Command), hint: &str) -> Sidecar {
    let dir = tempfile::tempdir().unwrap();
    let socket = dir.path().join("x.sock");
    let mut cmd = Command::new("python3");
    cmd.arg(root().join("tools/xense_bridge.py")).arg("--socket").arg(&socket).args(args);
    configure(&mut cmd);
    let child = cmd.stdout(Stdio::null()).stderr(Stdio::null()).spawn().expect("python3 runs tools/xense_bridge.py");
    wait_for(&socket, hint);
    Sidecar { child, socket, _dir: dir }
}

fn wait_for(socket: &Path, hint: &str) {
    let t = Instant::now();
    while !socket.exists() {
        assert!(t.elapsed() < Duration::from_secs(20), "the sidecar did not start{hint}");
        std::thread::sleep(Duration::from_millis(20));
    }
}
