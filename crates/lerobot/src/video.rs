//! mp4 video through Debian's (or any) `ffmpeg` and `ffprobe` programs: the frames' presentation
//! times from the container's packets, a decoder that streams an episode's frames as RGB bytes
//! (swscale's default conversion, the one LeRobot's decoders use), and an encoder with
//! LeRobot's default settings (SVT-AV1, `yuv420p`, a keyframe every 2 frames, CRF 30).

use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};
use std::thread::JoinHandle;

use crate::error::LeRobotError;

/// What `ffprobe` says about a file's first video stream.
#[derive(Clone, Debug, PartialEq)]
pub struct Probe {
    /// Codec name (`av1`, `h264`, ...).
    pub codec: String,
    /// Frame width in pixels.
    pub width: u32,
    /// Frame height in pixels.
    pub height: u32,
    /// Pixel format (`yuv420p`, ...).
    pub pix_fmt: String,
    /// Presentation time of every frame in seconds, sorted.
    pub pts_s: Vec<f64>,
    /// The stream's start time in seconds (what ffmpeg's `-ss` counts from).
    pub start_s: f64,
}

fn tool_error(tool: &'static str, path: &Path, detail: impl Into<String>) -> LeRobotError {
    LeRobotError::Video { tool, path: path.to_path_buf(), detail: detail.into() }
}

fn spawn(tool: &'static str, path: &Path, cmd: &mut Command) -> Result<Child, LeRobotError> {
    cmd.spawn().map_err(|e| {
        let hint = if e.kind() == std::io::ErrorKind::NotFound {
            " (install FFmpeg: `apt-get install ffmpeg` on Debian and Ubuntu)"
        } else {
            ""
        };
        tool_error(tool, path, format!("could not start `{tool}`: {e}{hint}"))
    })
}

/// Whether the `ffmpeg` and `ffprobe` programs run on this machine.
pub fn available() -> bool {
    ["ffmpeg", "ffprobe"].iter().all(|t| Command::new(t).arg("-version").output().is_ok_and(|o| o.status.success()))
}

/// Reads the stream description and the packets' presentation times (no decoding).
pub fn probe(path: &Path) -> Result<Probe, LeRobotError> {
    if !path.is_file() {
        return Err(tool_error("ffprobe", path, "no such file"));
    }
    let out = spawn(
        "ffprobe",
        path,
        Command::new("ffprobe")
            .args(["-v", "error", "-select_streams", "v:0", "-show_entries"])
            .arg("stream=codec_name,width,height,pix_fmt,start_time:packet=pts_time")
            .args(["-of", "json"])
            .arg(path)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped()),
    )?
    .wait_with_output()
    .map_err(|e| tool_error("ffprobe", path, e.to_string()))?;
    if !out.status.success() {
        return Err(tool_error("ffprobe", path, String::from_utf8_lossy(&out.stderr).trim().to_string()));
    }
    let v: serde_json::Value =
        serde_json::from_slice(&out.stdout).map_err(|e| tool_error("ffprobe", path, format!("output: {e}")))?;
    let stream = v["streams"].get(0).ok_or_else(|| tool_error("ffprobe", path, "no video stream"))?;
    let num = |x: &serde_json::Value| x.as_str().and_then(|s| s.parse::<f64>().ok()).or_else(|| x.as_f64());
    let mut pts_s: Vec<f64> =
        v["packets"].as_array().map(|p| p.iter().filter_map(|p| num(&p["pts_time"])).collect()).unwrap_or_default();
    pts_s.sort_by(f64::total_cmp);
    Ok(Probe {
        codec: stream["codec_name"].as_str().unwrap_or("").to_string(),
        width: stream["width"].as_u64().unwrap_or(0) as u32,
        height: stream["height"].as_u64().unwrap_or(0) as u32,
        pix_fmt: stream["pix_fmt"].as_str().unwrap_or("").to_string(),
        start_s: num(&stream["start_time"]).unwrap_or(0.0),
        pts_s,
    })
}

/// Drains a child's stderr on a thread (so a chatty tool never blocks on a full pipe).
fn drain(child: &mut Child) -> Option<JoinHandle<String>> {
    let mut err = child.stderr.take()?;
    Some(std::thread::spawn(move || {
        let mut s = String::new();
        let _ = err.read_to_string(&mut s);
        s
    }))
}

/// Streams consecutive frames of a video as `height x width x 3` RGB bytes.
pub struct Decoder {
    path: PathBuf,
    child: Child,
    stdout: ChildStdout,
    stderr: Option<JoinHandle<String>>,
    frame_bytes: usize,
    left: usize,
}

impl Decoder {
    /// Decodes `count` frames starting with the frame presented at `probe.pts_s[first]`.
    pub fn open(path: &Path, probe: &Probe, first: usize, count: usize) -> Result<Self, LeRobotError> {
        let Some(&t0) = probe.pts_s.get(first) else {
            return Err(tool_error("ffmpeg", path, format!("frame {first} asked of {} frames", probe.pts_s.len())));
        };
        // Seek to just before the first frame (half-way from the previous one), so that
        // ffmpeg's accurate seek keeps exactly the frames from `first` on.
        let before = if first > 0 { 0.5 * (probe.pts_s[first - 1] + t0) } else { t0 - 1e-3 };
        let ss = (before - probe.start_s).max(0.0);
        let mut cmd = Command::new("ffmpeg");
        cmd.args(["-nostdin", "-v", "error"]);
        if first > 0 {
            cmd.args(["-ss", &format!("{ss:.6}")]);
        }
        cmd.arg("-i")
            .arg(path)
            .args(["-map", "0:v:0", "-fps_mode", "passthrough", "-frames:v", &count.to_string()])
            .args(["-f", "rawvideo", "-pix_fmt", "rgb24", "pipe:1"])
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        let mut child = spawn("ffmpeg", path, &mut cmd)?;
        let stderr = drain(&mut child);
        let stdout = child.stdout.take().ok_or_else(|| tool_error("ffmpeg", path, "no output pipe"))?;
        Ok(Self {
            path: path.to_path_buf(),
            child,
            stdout,
            stderr,
            frame_bytes: probe.width as usize * probe.height as usize * 3,
            left: count,
        })
    }

    /// The next frame's RGB bytes, or an error when the video ends early.
    pub fn next_frame(&mut self) -> Result<Vec<u8>, LeRobotError> {
        if self.left == 0 {
            return Err(tool_error("ffmpeg", &self.path, "read past the frames asked for"));
        }
        let mut buf = vec![0u8; self.frame_bytes];
        if let Err(e) = self.stdout.read_exact(&mut buf) {
            let msg = self.stderr.take().and_then(|h| h.join().ok()).unwrap_or_default();
            let _ = self.child.kill();
            let _ = self.child.wait();
            return Err(tool_error(
                "ffmpeg",
                &self.path,
                format!("the stream ended {} frame(s) early ({e}) {}", self.left, msg.trim()),
            ));
        }
        self.left -= 1;
        Ok(buf)
    }
}

impl Drop for Decoder {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// An encoder ffmpeg offers, in LeRobot's order of preference.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Codec {
    /// `libsvtav1` (LeRobot's default).
    SvtAv1,
    /// `libaom-av1`.
    AomAv1,
    /// `libx264`.
    H264,
}

impl Codec {
    /// The codec name `info.json` records.
    pub fn name(self) -> &'static str {
        match self {
            Codec::SvtAv1 | Codec::AomAv1 => "av1",
            Codec::H264 => "h264",
        }
    }

    fn args(self) -> &'static [&'static str] {
        match self {
            // LeRobot's `encode_video_frames` defaults: g=2, crf=30, preset 12.
            Codec::SvtAv1 => &["-c:v", "libsvtav1", "-g", "2", "-crf", "30", "-preset", "12"],
            Codec::AomAv1 => &["-c:v", "libaom-av1", "-g", "2", "-crf", "30", "-cpu-used", "8", "-row-mt", "1"],
            Codec::H264 => &["-c:v", "libx264", "-g", "2", "-crf", "23", "-preset", "veryfast"],
        }
    }

    /// The best encoder this machine's ffmpeg has (SVT-AV1, else libaom, else x264).
    pub fn available() -> Result<Codec, LeRobotError> {
        let here = Path::new("ffmpeg");
        let out = spawn(
            "ffmpeg",
            here,
            Command::new("ffmpeg")
                .args(["-hide_banner", "-encoders"])
                .stdin(Stdio::null())
                .stdout(Stdio::piped())
                .stderr(Stdio::null()),
        )?
        .wait_with_output()
        .map_err(|e| tool_error("ffmpeg", here, e.to_string()))?;
        let list = String::from_utf8_lossy(&out.stdout);
        let has = |name: &str| list.lines().any(|l| l.split_whitespace().nth(1) == Some(name));
        [("libsvtav1", Codec::SvtAv1), ("libaom-av1", Codec::AomAv1), ("libx264", Codec::H264)]
            .into_iter()
            .find(|(n, _)| has(n))
            .map(|(_, c)| c)
            .ok_or_else(|| tool_error("ffmpeg", here, "has none of the encoders libsvtav1, libaom-av1, libx264"))
    }
}

/// Writes RGB frames into an mp4 (`yuv420p`, constant `fps`, the moov atom at the front).
pub struct Encoder {
    path: PathBuf,
    partial: PathBuf,
    child: Child,
    stdin: Option<ChildStdin>,
    stderr: Option<JoinHandle<String>>,
    frame_bytes: usize,
    frames: u64,
}

impl Encoder {
    /// Starts encoding `width x height` frames into `path` (written as `path.partial` until
    /// [`Encoder::finish`]).
    pub fn create(path: &Path, width: u32, height: u32, fps: u32, codec: Codec) -> Result<Self, LeRobotError> {
        if width % 2 == 1 || height % 2 == 1 {
            return Err(tool_error("ffmpeg", path, format!("{width} x {height}: yuv420p needs even sizes")));
        }
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(LeRobotError::io(dir, "creating the video folder"))?;
        }
        let partial = crate::partial_path(path);
        let mut cmd = Command::new("ffmpeg");
        cmd.args(["-nostdin", "-v", "error", "-y", "-f", "rawvideo", "-pix_fmt", "rgb24"])
            .args(["-s", &format!("{width}x{height}"), "-r", &fps.to_string(), "-i", "pipe:0"])
            .args(codec.args())
            .args(["-pix_fmt", "yuv420p", "-movflags", "+faststart", "-f", "mp4"])
            .arg(&partial)
            .stdin(Stdio::piped())
            .stdout(Stdio::null())
            .stderr(Stdio::piped());
        let mut child = spawn("ffmpeg", path, &mut cmd)?;
        let stderr = drain(&mut child);
        let stdin = child.stdin.take();
        Ok(Self {
            path: path.to_path_buf(),
            partial,
            child,
            stdin,
            stderr,
            frame_bytes: width as usize * height as usize * 3,
            frames: 0,
        })
    }

    /// Frames written so far.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// Bytes of the file so far (what ffmpeg has flushed).
    pub fn bytes(&self) -> u64 {
        std::fs::metadata(&self.partial).map(|m| m.len()).unwrap_or(0)
    }

    /// Appends one `height x width x 3` RGB frame.
    pub fn push(&mut self, rgb: &[u8]) -> Result<(), LeRobotError> {
        if rgb.len() != self.frame_bytes {
            return Err(tool_error(
                "ffmpeg",
                &self.path,
                format!("frame {} has {} bytes, the video {}", self.frames, rgb.len(), self.frame_bytes),
            ));
        }
        let Some(stdin) = self.stdin.as_mut() else {
            return Err(tool_error("ffmpeg", &self.path, "already finished"));
        };
        if let Err(e) = stdin.write_all(rgb) {
            let msg = self.stderr.take().and_then(|h| h.join().ok()).unwrap_or_default();
            return Err(tool_error("ffmpeg", &self.path, format!("frame {}: {e} {}", self.frames, msg.trim())));
        }
        self.frames += 1;
        Ok(())
    }

    /// Closes the stream, waits for ffmpeg and moves the file into place.
    pub fn finish(mut self) -> Result<u64, LeRobotError> {
        drop(self.stdin.take());
        let status = self.child.wait().map_err(|e| tool_error("ffmpeg", &self.path, e.to_string()))?;
        let msg = self.stderr.take().and_then(|h| h.join().ok()).unwrap_or_default();
        if !status.success() {
            return Err(tool_error("ffmpeg", &self.path, format!("{status}: {}", msg.trim())));
        }
        std::fs::rename(&self.partial, &self.path)
            .map_err(LeRobotError::io(&self.path, "moving the video into place"))?;
        Ok(self.frames)
    }
}

impl Drop for Encoder {
    fn drop(&mut self) {
        if self.stdin.is_some() {
            let _ = self.child.kill();
            let _ = self.child.wait();
            let _ = std::fs::remove_file(&self.partial);
        }
    }
}
