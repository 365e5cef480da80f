//! Cameras: the [`CameraSource`] trait (what the recorder and the Piper robot read), and V4L2
//! capture on Linux ([`V4l2Camera`], through the pure-Rust `linuxvideo` crate, so no system
//! library or bindgen is needed). Frames come as YUYV (every UVC camera offers it), are
//! converted to RGB (BT.601) and resized (nearest neighbour) to the size the policy was
//! trained at.

use std::time::Instant;

use crate::payload::{PayloadError, RgbImage, Timestamp};

/// Why a camera produced no image.
#[derive(Debug, thiserror::Error)]
pub enum CameraError {
    /// The device could not be opened or configured.
    #[error("camera {device}: {detail}")]
    Open {
        /// The device.
        device: String,
        /// Why.
        detail: String,
    },
    /// A V4L2 call failed (opening, setting the format, starting or reading the stream).
    #[error("camera {device}: {what}: {source}")]
    Device {
        /// The device.
        device: String,
        /// The step that failed.
        what: String,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// The frame is not an image of the expected size.
    #[error("camera {device}: {source}")]
    Invalid {
        /// The device.
        device: String,
        /// What was wrong.
        source: PayloadError,
    },
}

/// A source of RGB images.
pub trait CameraSource: Send {
    /// A name for errors and the recorder's status line.
    fn name(&self) -> &str;
    /// The next image with its capture time (host monotonic clock, ns since the source opened).
    fn next_image(&mut self) -> Result<(Timestamp, RgbImage), CameraError>;
}

/// YUYV 4:2:2 (`w x h`, 2 bytes per pixel) to RGB, BT.601 limited range.
pub fn yuyv_to_rgb(yuyv: &[u8], w: usize, h: usize) -> Vec<u8> {
    let mut out = Vec::with_capacity(w * h * 3);
    let px = |y: f32, u: f32, v: f32| {
        let c = 1.164 * (y - 16.0);
        let (d, e) = (u - 128.0, v - 128.0);
        [c + 1.596 * e, c - 0.392 * d - 0.813 * e, c + 2.017 * d].map(|x| x.round().clamp(0.0, 255.0) as u8)
    };
    for quad in yuyv.chunks_exact(4).take(w * h / 2) {
        let (y0, u, y1, v) = (f32::from(quad[0]), f32::from(quad[1]), f32::from(quad[2]), f32::from(quad[3]));
        out.extend_from_slice(&px(y0, u, v));
        out.extend_from_slice(&px(y1, u, v));
    }
    out
}

/// Nearest-neighbour resize of an RGB buffer.
pub fn resize_nearest(rgb: &[u8], w: usize, h: usize, to_w: usize, to_h: usize) -> Vec<u8> {
    let mut out = Vec::with_capacity(to_w * to_h * 3);
    for y in 0..to_h {
        let sy = (y * h / to_h.max(1)).min(h.saturating_sub(1));
        for x in 0..to_w {
            let sx = (x * w / to_w.max(1)).min(w.saturating_sub(1));
            let i = (sy * w + sx) * 3;
            out.extend_from_slice(rgb.get(i..i + 3).unwrap_or(&[0, 0, 0]));
        }
    }
    out
}

/// A V4L2 camera (`/dev/video0`, ...).
#[cfg(target_os = "linux")]
pub struct V4l2Camera {
    name: String,
    stream: linuxvideo::stream::ReadStream,
    size: (usize, usize),
    out: (u32, u32),
    opened: Instant,
}

#[cfg(target_os = "linux")]
impl V4l2Camera {
    /// Opens `device` and asks for YUYV at `capture_wh` (the driver picks the nearest size);
    /// images are delivered at `out_wh`.
    pub fn open(device: &str, capture_wh: (u32, u32), out_wh: (u32, u32)) -> Result<Self, CameraError> {
        use linuxvideo::format::{PixFormat, PixelFormat};
        let open = |detail: String| CameraError::Open { device: device.into(), detail };
        let call = |what: String| move |source| CameraError::Device { device: device.into(), what, source };
        let dev = linuxvideo::Device::open(std::path::Path::new(device)).map_err(call("opening".into()))?;
        let capture = dev
            .video_capture(PixFormat::new(capture_wh.0, capture_wh.1, PixelFormat::YUYV))
            .map_err(call(format!("setting YUYV {}x{}", capture_wh.0, capture_wh.1)))?;
        let f = capture.format();
        if f.pixel_format() != PixelFormat::YUYV {
            return Err(open(format!("the driver offers {:?}, not YUYV", f.pixel_format())));
        }
        let size = (f.width() as usize, f.height() as usize);
        let stream = capture.into_stream().map_err(call("starting the stream".into()))?;
        Ok(Self { name: device.into(), stream, size, out: out_wh, opened: Instant::now() })
    }
}

#[cfg(target_os = "linux")]
impl CameraSource for V4l2Camera {
    fn name(&self) -> &str {
        &self.name
    }

    fn next_image(&mut self) -> Result<(Timestamp, RgbImage), CameraError> {
        let (w, h) = self.size;
        let rgb = self.stream.dequeue(|buf| Ok(yuyv_to_rgb(&buf, w, h))).map_err(|source| CameraError::Device {
            device: self.name.clone(),
            what: "capturing".into(),
            source,
        })?;
        let t = Timestamp(self.opened.elapsed().as_nanos() as u64);
        let (ow, oh) = self.out;
        let data = resize_nearest(&rgb, w, h, ow as usize, oh as usize);
        let image =
            RgbImage::new(ow, oh, data).map_err(|source| CameraError::Invalid { device: self.name.clone(), source })?;
        Ok((t, image))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn yuyv_grey_and_colours_convert() {
        // Y = 235 (white), U = V = 128: white; Y = 16: black.
        let rgb = yuyv_to_rgb(&[235, 128, 16, 128], 2, 1);
        assert_eq!(rgb, vec![255, 255, 255, 0, 0, 0]);
        // Pure red in BT.601: Y 81, U 90, V 240.
        let red = yuyv_to_rgb(&[81, 90, 81, 240], 2, 1);
        assert!(red[0] > 250 && red[1] < 5 && red[2] < 5, "{red:?}");
        let img: Vec<u8> = (0..4 * 2 * 3).map(|i| i as u8).collect();
        let small = resize_nearest(&img, 4, 2, 2, 1);
        assert_eq!(small, vec![0, 1, 2, 6, 7, 8]);
    }

    #[cfg(target_os = "linux")]
    #[test]
    fn a_missing_device_is_a_clear_error() {
        let e = V4l2Camera::open("/dev/tacwam-no-video", (640, 480), (64, 64)).err().unwrap().to_string();
        assert!(e.contains("/dev/tacwam-no-video"), "{e}");
    }
}
