//! The real rig's command-line options and the operator's terminal (keys in raw mode, the
//! trial prompts), shared by `record` and `eval-trials --robot piper`.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::Context;
use crossterm::event::{self, Event, KeyCode, KeyEvent, KeyModifiers};
use tactile_io::camera::{CameraSource, V4l2Camera};
use tactile_io::payload::Side;
use tactile_io::recorder::SensorHub;
use tactile_io::xense::{BridgeConfig, XenseBridge};

#[derive(clap::Args, Clone, Debug)]
pub(crate) struct HardwareArgs {
    /// CAN interface of the Piper.
    #[arg(long, default_value = "can0")]
    pub(crate) can: String,
    /// Overhead and wrist cameras.
    #[arg(long, value_delimiter = ',', default_values = ["/dev/video0", "/dev/video2"])]
    pub(crate) cameras: Vec<String>,
    /// Left and right Xense sidecar sockets (tools/xense_bridge.py).
    #[arg(long, value_delimiter = ',', default_values = ["/tmp/xense-left.sock", "/tmp/xense-right.sock"])]
    pub(crate) xense: Vec<PathBuf>,
    /// Camera images per view, pixels (square): the size the policy's demonstrations had
    /// (default: the sensor preset's, 64 for tiny, 224 for paper; in the simulator too).
    #[arg(long)]
    pub(crate) camera_px: Option<u32>,
    /// Tactile image height x width (112x64 for tiny, 224x128 for paper).
    #[arg(long, default_value = "112x64")]
    pub(crate) tactile_size: String,
}

impl HardwareArgs {
    /// The tactile sensors as episode metadata names them (left, right).
    pub(crate) fn sensor_names(&self) -> anyhow::Result<[String; 2]> {
        match self.xense.as_slice() {
            [l, r] => Ok([l.display().to_string(), r.display().to_string()]),
            _ => anyhow::bail!("--xense: two sockets (left, right)"),
        }
    }

    /// The cameras and tactile sensors, started.
    pub(crate) fn sensor_hub(&self) -> anyhow::Result<SensorHub> {
        anyhow::ensure!(self.cameras.len() == 2, "--cameras: two devices (overhead, wrist)");
        anyhow::ensure!(self.xense.len() == 2, "--xense: two sockets (left, right)");
        // Sizes are checked before any device opens: a bad flag must not half-start the rig.
        let (h, w) = parse_tactile_size(&self.tactile_size)?;
        let px = crate::sim_check::checked_camera_px(self.camera_px.unwrap_or(64))?;
        let cam = |d: &String| -> anyhow::Result<Box<dyn CameraSource>> {
            Ok(Box::new(V4l2Camera::open(d, (640, 480), (px, px))?))
        };
        let cameras = [cam(&self.cameras[0])?, cam(&self.cameras[1])?];
        let pad = |i: usize, side: Side| -> anyhow::Result<Box<dyn tactile_io::source::TactileSource + Send>> {
            let cfg = BridgeConfig {
                socket: self.xense[i].clone(),
                side,
                image_hw: (h, w),
                read_timeout: Duration::from_millis(200),
            };
            Ok(Box::new(XenseBridge::connect(cfg)?))
        };
        Ok(SensorHub::new(cameras, [pad(0, Side::Left)?, pad(1, Side::Right)?]))
    }

    /// The CAN bus.
    pub(crate) fn bus(&self) -> anyhow::Result<tactile_io::piper::bus::SocketCanBus> {
        Ok(tactile_io::piper::bus::SocketCanBus::open(&self.can)?)
    }
}

/// Largest tactile image side accepted, pixels (the Xense sensors stream at most 700 x 400).
const MAX_TACTILE_SIDE: u32 = 4096;

/// `--tactile-size HxW`: both sides positive and at most [`MAX_TACTILE_SIDE`].
fn parse_tactile_size(arg: &str) -> anyhow::Result<(u32, u32)> {
    let (h, w) = arg
        .split_once('x')
        .and_then(|(h, w)| Some((h.trim().parse::<u32>().ok()?, w.trim().parse::<u32>().ok()?)))
        .with_context(|| format!("--tactile-size {arg:?}: expected HxW, e.g. 112x64"))?;
    anyhow::ensure!(
        (1..=MAX_TACTILE_SIDE).contains(&h) && (1..=MAX_TACTILE_SIDE).contains(&w),
        "--tactile-size {arg:?}: each side must be 1 to {MAX_TACTILE_SIDE} px"
    );
    Ok((h, w))
}

/// An operator's key on the rig's terminal (read in raw mode, see [`RawMode`]): what `record`
/// and `eval-trials --robot piper` understand.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum OperatorKey {
    /// Space: start or stop recording.
    Toggle,
    /// `s`: the episode or trial succeeded.
    Success,
    /// `f`: it failed.
    Failure,
    /// `d`: discard the episode.
    Discard,
    /// `z`: re-zero the tactile sensors.
    Rezero,
    /// `q` or Esc.
    Quit,
    /// Ctrl-C (raw mode turns it into a key).
    Interrupt,
}

impl OperatorKey {
    /// What a key press means; `None` for any other key.
    pub(crate) fn of(code: KeyCode, modifiers: KeyModifiers) -> Option<Self> {
        Some(match code {
            KeyCode::Char('c') if modifiers.contains(KeyModifiers::CONTROL) => Self::Interrupt,
            KeyCode::Char(' ') => Self::Toggle,
            KeyCode::Char('s') => Self::Success,
            KeyCode::Char('f') => Self::Failure,
            KeyCode::Char('d') => Self::Discard,
            KeyCode::Char('z') => Self::Rezero,
            KeyCode::Char('q') | KeyCode::Esc => Self::Quit,
            _ => return None,
        })
    }

    /// The next key pressed within `wait` (zero: only one already waiting), skipping other
    /// terminal events; `None` when there is none, or it means nothing.
    pub(crate) fn next(wait: Duration) -> anyhow::Result<Option<Self>> {
        let mut wait = wait;
        while event::poll(wait)? {
            if let Event::Key(KeyEvent { code, modifiers, .. }) = event::read()? {
                return Ok(Self::of(code, modifiers));
            }
            wait = Duration::ZERO;
        }
        Ok(None)
    }
}

/// The terminal in raw mode (keys without Enter) for as long as the guard lives: dropping it,
/// on success, error or panic alike, gives the operator's shell its line mode back.
pub(crate) struct RawMode {
    restore: fn() -> std::io::Result<()>,
}

impl RawMode {
    /// Switches the terminal to raw mode.
    pub(crate) fn on() -> anyhow::Result<Self> {
        Self::switch(crossterm::terminal::enable_raw_mode, crossterm::terminal::disable_raw_mode)
    }

    /// `enable` now, `restore` when the guard drops; nothing to restore when `enable` fails.
    fn switch(
        enable: impl FnOnce() -> std::io::Result<()>,
        restore: fn() -> std::io::Result<()>,
    ) -> anyhow::Result<Self> {
        enable().map_err(|e| anyhow::Error::new(e).context("switching the terminal to raw mode"))?;
        Ok(Self { restore })
    }
}

impl Drop for RawMode {
    fn drop(&mut self) {
        // Nothing else can be done with a failure here: the process is leaving the mode anyway.
        let _ = (self.restore)();
    }
}

/// The operator at this terminal: Enter starts a trial (`q` Enter ends the session), then `s`
/// or `f` judges it and Ctrl-C judges it a failure and ends the session (keys in raw mode).
pub(crate) struct TerminalOperator;

/// An operator failure as the evaluation's error.
fn operator_error(e: impl Into<anyhow::Error>) -> eval::EvalError {
    eval::EvalError::Operator(e.into().into())
}

impl eval::operated::Operator for TerminalOperator {
    fn ready(&mut self, method: &str, task: tactile_io::tasks::TaskKind, trial: u32) -> Result<bool, eval::EvalError> {
        use std::io::BufRead;
        println!("{method} / {} / trial {trial}: reset the scene, then Enter (q Enter quits)", task.name());
        let mut line = String::new();
        std::io::stdin().lock().read_line(&mut line).map_err(operator_error)?;
        let go = line.trim() != "q";
        if go {
            println!("running: press s (success) or f (failure) to end the trial");
        }
        Ok(go)
    }

    fn watch(&mut self, verdict: eval::operated::Verdict) -> Result<Box<dyn eval::operated::Watch>, eval::EvalError> {
        let done = Arc::new(AtomicBool::new(false));
        let abort = Arc::new(AtomicBool::new(false));
        let (d, ab) = (done.clone(), abort.clone());
        let keys = std::thread::spawn(move || -> anyhow::Result<()> {
            // Restored however the thread ends (an event error returns early).
            let _raw = RawMode::on()?;
            while !d.load(Ordering::SeqCst) {
                let key = OperatorKey::next(Duration::from_millis(50))?;
                if key == Some(OperatorKey::Interrupt) {
                    ab.store(true, Ordering::SeqCst);
                }
                let success = match key {
                    Some(OperatorKey::Success) => true,
                    Some(OperatorKey::Failure | OperatorKey::Interrupt) => false,
                    _ => continue,
                };
                *verdict.lock().unwrap_or_else(|p| p.into_inner()) = Some(tactile_io::payload::EpisodeOutcome {
                    success: Some(success),
                    failure_reason: (!success).then(|| "operator: failure".to_string()),
                });
                break;
            }
            Ok(())
        });
        Ok(Box::new(KeyWatch { done, abort, keys }))
    }

    fn ended(&mut self, row: &eval::run::TrialRow) {
        let verdict = if row.success { "success" } else { "failure" };
        println!("  {verdict}: {}", row.failure_reason.clone().unwrap_or_default());
    }
}

/// The key thread of one trial.
struct KeyWatch {
    done: Arc<AtomicBool>,
    abort: Arc<AtomicBool>,
    keys: std::thread::JoinHandle<anyhow::Result<()>>,
}

impl eval::operated::Watch for KeyWatch {
    fn stop(self: Box<Self>) -> Result<bool, eval::EvalError> {
        self.done.store(true, Ordering::SeqCst);
        self.keys
            .join()
            .map_err(|_| operator_error(anyhow::anyhow!("the key thread panicked")))?
            .map_err(operator_error)?;
        let abort = self.abort.load(Ordering::SeqCst);
        if abort {
            println!("interrupted by the operator: the session ends with this trial");
        }
        Ok(abort)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn operator_keys_mean_what_the_screens_say() {
        let none = KeyModifiers::NONE;
        let cases = [
            (KeyCode::Char(' '), none, Some(OperatorKey::Toggle)),
            (KeyCode::Char('s'), none, Some(OperatorKey::Success)),
            (KeyCode::Char('f'), none, Some(OperatorKey::Failure)),
            (KeyCode::Char('d'), none, Some(OperatorKey::Discard)),
            (KeyCode::Char('z'), none, Some(OperatorKey::Rezero)),
            (KeyCode::Char('q'), none, Some(OperatorKey::Quit)),
            (KeyCode::Esc, none, Some(OperatorKey::Quit)),
            (KeyCode::Char('c'), KeyModifiers::CONTROL, Some(OperatorKey::Interrupt)),
            (KeyCode::Char('c'), none, None),
            (KeyCode::Enter, none, None),
        ];
        for (code, modifiers, meaning) in cases {
            assert_eq!(OperatorKey::of(code, modifiers), meaning, "{code:?} {modifiers:?}");
        }
    }

    #[test]
    fn the_terminal_leaves_raw_mode_on_error_and_on_panic_and_is_untouched_when_it_never_entered() {
        use std::sync::atomic::{AtomicI32, Ordering};
        static RAW: AtomicI32 = AtomicI32::new(0);
        let enable = || {
            RAW.fetch_add(1, Ordering::SeqCst);
            Ok(())
        };
        fn restore() -> std::io::Result<()> {
            RAW.fetch_sub(1, Ordering::SeqCst);
            Ok(())
        }
        // A key loop that fails part-way (an event error returned with `?`).
        let failing = || -> anyhow::Result<()> {
            let _raw = RawMode::switch(enable, restore)?;
            assert_eq!(RAW.load(Ordering::SeqCst), 1, "raw while the guard lives");
            anyhow::bail!("event stream closed")
        };
        assert!(failing().is_err());
        assert_eq!(RAW.load(Ordering::SeqCst), 0, "an error gives the line mode back");
        let panicking = std::panic::catch_unwind(|| {
            let _raw = RawMode::switch(enable, restore).expect("raw");
            panic!("operator thread panicked");
        });
        assert!(panicking.is_err());
        assert_eq!(RAW.load(Ordering::SeqCst), 0, "a panic gives the line mode back");
        let refused = RawMode::switch(|| Err(std::io::Error::other("not a terminal")), restore);
        let e = refused.err().expect("enable failed");
        assert!(format!("{e:#}").contains("raw mode") && format!("{e:#}").contains("not a terminal"), "{e:#}");
        assert_eq!(RAW.load(Ordering::SeqCst), 0, "nothing restored that was never entered");
    }

    fn hardware(camera_px: Option<u32>, tactile: &str) -> HardwareArgs {
        HardwareArgs {
            can: "can-none".into(),
            cameras: vec!["/dev/null-overhead".into(), "/dev/null-wrist".into()],
            xense: vec!["/nonexistent/left.sock".into(), "/nonexistent/right.sock".into()],
            camera_px,
            tactile_size: tactile.into(),
        }
    }

    fn error(args: &HardwareArgs) -> String {
        match args.sensor_hub() {
            Ok(_) => panic!("{args:?} started a sensor hub"),
            Err(e) => format!("{e:#}"),
        }
    }

    #[test]
    fn bad_sensor_sizes_are_refused_by_flag_before_any_device_opens() {
        // A camera size the appearance encoder cannot compress used to reach the runtime.
        let e = error(&hardware(Some(100), "112x64"));
        assert!(e.contains("--camera-px 100") && e.contains("multiple of 16"), "{e}");
        let e = error(&hardware(Some(0), "112x64"));
        assert!(e.contains("--camera-px 0"), "{e}");
        for bad in ["0x64", "112x0", "112", "112xw", "9000x64"] {
            let e = error(&hardware(None, bad));
            assert!(e.contains("--tactile-size") && e.contains(bad), "{bad}: {e}");
        }
        // Valid sizes get past the checks and fail on the (absent) camera device instead.
        let e = error(&hardware(Some(64), "112x64"));
        assert!(!e.contains("--camera-px") && !e.contains("--tactile-size"), "{e}");
        assert_eq!(parse_tactile_size("224x128").unwrap(), (224, 128));
    }
}
