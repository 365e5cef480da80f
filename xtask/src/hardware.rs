//! The real rig's command-line options, shared by `record` and `eval-trials --robot piper`.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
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
    /// The cameras and tactile sensors, started.
    pub(crate) fn sensor_hub(&self) -> anyhow::Result<SensorHub> {
        anyhow::ensure!(self.cameras.len() == 2, "--cameras: two devices (overhead, wrist)");
        anyhow::ensure!(self.xense.len() == 2, "--xense: two sockets (left, right)");
        let (h, w) = self
            .tactile_size
            .split_once('x')
            .and_then(|(h, w)| Some((h.parse::<u32>().ok()?, w.parse::<u32>().ok()?)))
            .with_context(|| format!("--tactile-size {:?}: expected HxW, e.g. 112x64", self.tactile_size))?;
        let px = self.camera_px.unwrap_or(64);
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
