//! The Xense sensors through an SDK bridge. The SDK (`xensesdk`) is closed and Python/C++ only,
//! so a small sidecar (`tools/xense_bridge.py`) calls it and serves frames over a local Unix
//! socket; [`XenseBridge`] is the Rust end, a [`TactileSource`] like the synthetic pad.
//!
//! Bridge protocol, version 2 (one socket per sensor):
//! 1. the client sends one JSON line: `{"version": 2, "image_height": H, "image_width": W}`;
//! 2. the sidecar answers one JSON line: `{"version": 2, "sensor": "<serial>", "fps": 30,
//!    "units": "..."}` (or `{"error": "..."}` and closes: a serial that is not connected, an
//!    image size the sensor was not opened with);
//! 3. then frames, each a 32-byte little-endian header and a payload;
//! 4. at any time the client may send `{"command": "rezero"}` (one line): the sidecar takes a
//!    new zero (the gel must be free) and flags the next frame ([`FLAG_REZEROED`]).
//!
//! | offset | size | field |
//! |---|---|---|
//! | 0 | 4 | magic `XBF1` |
//! | 4 | 2 | header length (32) |
//! | 6 | 2 | flags ([`FLAG_REZEROED`]) |
//! | 8 | 8 | sequence number: the frame's slot on the sidecar's `fps` grid of capture times (a gap is a slot the sensor produced no frame for) |
//! | 16 | 8 | capture time stamp, ns, on the sidecar's monotonic clock |
//! | 24 | 2 | image height |
//! | 26 | 2 | image width |
//! | 28 | 4 | payload length = `H*W*3 + 4206*4` |
//!
//! Payload: the rectified image (RGB, row-major, u8), then force `35x20x3`, mesh flow
//! `35x20x3` and the resultant `[Fx, Fy, Fz, Tx, Ty, Tz]`, all f32 little-endian, in the
//! payload conventions (`crate::payload`): forces in N with pressing as +z, flow in mm, torques
//! in N m about the pad centre. The sidecar converts the SDK's (pressing as -z, Mesh3DFlow in
//! cm; `docs/hardware.md`).
//!
//! Every frame is validated (magic, version, sizes, finiteness, strictly increasing time);
//! sequence gaps are counted as dropped frames; a broken link is reconnected once per read.

use std::io::{BufRead, BufReader, Read, Write};
use std::os::unix::net::UnixStream;
use std::path::PathBuf;
use std::time::Duration;

use crate::payload::{GRID_LEN, NodeField, RgbImage, SensorReading, Side, Timestamp, Wrench};
use crate::source::{TactileSource, TactileSourceError};

/// Frame magic.
pub const MAGIC: &[u8; 4] = b"XBF1";
/// Protocol version.
pub const VERSION: u32 = 2;
/// Header flag: the first frame after a re-zero (`TactileSource::rezero`).
pub const FLAG_REZEROED: u16 = 1;
/// Header bytes.
pub const HEADER_LEN: usize = 32;
const FLOATS: usize = 2 * GRID_LEN + 6;
const MAX_PAYLOAD: usize = 64 << 20;

/// A parsed frame header.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FrameHeader {
    /// Flags ([`FLAG_REZEROED`]).
    pub flags: u16,
    /// Sequence number.
    pub seq: u64,
    /// Sensor time, ns.
    pub t_ns: u64,
    /// Image height and width.
    pub image_hw: (u32, u32),
    /// Payload bytes that follow.
    pub payload_len: usize,
}

/// Why a frame's bytes are not a frame.
#[derive(Debug, thiserror::Error)]
pub enum FrameError {
    /// The header does not start with the frame magic.
    #[error("bad magic {found:02X?} (expected XBF1)")]
    Magic {
        /// The first four bytes.
        found: [u8; 4],
    },
    /// The header length field is not this protocol's.
    #[error("header length {got} (expected {HEADER_LEN})")]
    HeaderLen {
        /// The length field.
        got: u16,
    },
    /// The payload length does not fit the image size (or is beyond any sane frame).
    #[error("frame {seq}: payload {got} bytes, expected {expected} for a {h} x {w} image")]
    PayloadLen {
        /// Sequence number.
        seq: u64,
        /// The header's payload length.
        got: usize,
        /// What the image size implies.
        expected: usize,
        /// Image height.
        h: u32,
        /// Image width.
        w: u32,
    },
    /// The image size is not the stream's.
    #[error("frame {seq}: image {h} x {w}, expected {expected:?}")]
    ImageSize {
        /// Sequence number.
        seq: u64,
        /// Image height.
        h: u32,
        /// Image width.
        w: u32,
        /// The stream's (height, width).
        expected: (u32, u32),
    },
    /// The payload handed in is not as long as the header says.
    #[error("frame {seq}: {got} payload bytes, header says {header}")]
    PayloadBytes {
        /// Sequence number.
        seq: u64,
        /// Bytes handed in.
        got: usize,
        /// The header's payload length.
        header: usize,
    },
    /// A value fails validation (NaN, ...).
    #[error(transparent)]
    Invalid(#[from] crate::payload::PayloadError),
}

impl FrameHeader {
    /// Parses and checks the 32 header bytes.
    pub fn parse(header: &[u8; HEADER_LEN]) -> Result<Self, FrameError> {
        if &header[0..4] != MAGIC {
            return Err(FrameError::Magic { found: [header[0], header[1], header[2], header[3]] });
        }
        let u16_at = |o: usize| u16::from_le_bytes([header[o], header[o + 1]]);
        let u64_at = |o: usize| {
            let mut b = [0u8; 8];
            b.copy_from_slice(&header[o..o + 8]);
            u64::from_le_bytes(b)
        };
        if usize::from(u16_at(4)) != HEADER_LEN {
            return Err(FrameError::HeaderLen { got: u16_at(4) });
        }
        let (seq, t_ns) = (u64_at(8), u64_at(16));
        let (h, w) = (u32::from(u16_at(24)), u32::from(u16_at(26)));
        let len = u32::from_le_bytes([header[28], header[29], header[30], header[31]]) as usize;
        let expected = (h as usize) * (w as usize) * 3 + FLOATS * 4;
        if len != expected || len > MAX_PAYLOAD {
            return Err(FrameError::PayloadLen { seq, got: len, expected, h, w });
        }
        Ok(Self { flags: u16_at(6), seq, t_ns, image_hw: (h, w), payload_len: len })
    }

    /// The reading in `payload` (which must be `payload_len` bytes), for a stream of
    /// `image_hw` images.
    pub fn reading(&self, payload: &[u8], image_hw: (u32, u32)) -> Result<SensorReading, FrameError> {
        let (h, w) = self.image_hw;
        if (h, w) != image_hw {
            return Err(FrameError::ImageSize { seq: self.seq, h, w, expected: image_hw });
        }
        if payload.len() != self.payload_len {
            return Err(FrameError::PayloadBytes { seq: self.seq, got: payload.len(), header: self.payload_len });
        }
        let n_img = (h as usize) * (w as usize) * 3;
        let floats: Vec<f32> =
            payload[n_img..].chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
        let image = RgbImage::new(w, h, payload[..n_img].to_vec())?;
        let force = NodeField::new("force field", floats[..GRID_LEN].to_vec())?;
        let flow = NodeField::new("flow field", floats[GRID_LEN..2 * GRID_LEN].to_vec())?;
        let wrench = Wrench::from_slice(&floats[2 * GRID_LEN..])?;
        Ok(SensorReading { image, force, flow, wrench })
    }
}

/// Where and how to reach one sidecar.
#[derive(Clone, Debug, PartialEq)]
pub struct BridgeConfig {
    /// The sidecar's socket.
    pub socket: PathBuf,
    /// Which side the sensor is mounted on.
    pub side: Side,
    /// Image height and width the sidecar must serve.
    pub image_hw: (u32, u32),
    /// Longest wait for a frame before the stream counts as stalled.
    pub read_timeout: Duration,
}

/// One Xense sensor through its sidecar.
pub struct XenseBridge {
    config: BridgeConfig,
    name: String,
    reader: Option<BufReader<UnixStream>>,
    last_seq: Option<u64>,
    last_t: Option<u64>,
    dropped: u64,
    reconnects: u64,
    rezeroes: u64,
}

impl XenseBridge {
    /// Connects and handshakes.
    pub fn connect(config: BridgeConfig) -> Result<Self, TactileSourceError> {
        let mut b = Self {
            name: format!("xense-{}@{}", config.side.name(), config.socket.display()),
            config,
            reader: None,
            last_seq: None,
            last_t: None,
            dropped: 0,
            reconnects: 0,
            rezeroes: 0,
        };
        b.open()?;
        Ok(b)
    }

    /// Frames the sidecar reported produced but never delivered (sequence gaps).
    pub fn dropped(&self) -> u64 {
        self.dropped
    }

    /// Reconnections so far.
    pub fn reconnects(&self) -> u64 {
        self.reconnects
    }

    /// Frames so far that arrived flagged as the first after a re-zero.
    pub fn rezeroes(&self) -> u64 {
        self.rezeroes
    }

    fn err(&self, detail: impl Into<String>) -> TactileSourceError {
        TactileSourceError::Protocol { sensor: self.name.clone(), detail: detail.into() }
    }

    fn open(&mut self) -> Result<(), TactileSourceError> {
        let link = |what: &str| {
            let sensor = self.name.clone();
            let what = what.to_string();
            move |source| TactileSourceError::Link { sensor, what, source }
        };
        let stream = UnixStream::connect(&self.config.socket).map_err(link(&format!(
            "connecting to {} (is tools/xense_bridge.py running?)",
            self.config.socket.display()
        )))?;
        stream.set_read_timeout(Some(self.config.read_timeout)).map_err(link("setting the read timeout"))?;
        let mut w = stream.try_clone().map_err(link("cloning the socket"))?;
        let (h, wd) = self.config.image_hw;
        let hello = format!("{{\"version\": {VERSION}, \"image_height\": {h}, \"image_width\": {wd}}}\n");
        w.write_all(hello.as_bytes()).map_err(link("sending the request"))?;
        let mut reader = BufReader::new(stream);
        let mut line = String::new();
        reader.read_line(&mut line).map_err(link("reading the hello"))?;
        let v: serde_json::Value =
            serde_json::from_str(line.trim()).map_err(|e| self.err(format!("hello {:?}: {e}", line.trim())))?;
        if let Some(e) = v.get("error") {
            return Err(self.err(format!("the sidecar refused: {e}")));
        }
        if v.get("version").and_then(serde_json::Value::as_u64) != Some(u64::from(VERSION)) {
            return Err(self.err(format!("hello {}: protocol version {VERSION} expected", line.trim())));
        }
        if let Some(s) = v.get("sensor").and_then(serde_json::Value::as_str) {
            self.name = format!("xense-{}:{s}", self.config.side.name());
        }
        self.reader = Some(reader);
        Ok(())
    }

    fn read_frame(&mut self) -> Result<(FrameHeader, SensorReading), TactileSourceError> {
        let name = self.name.clone();
        let Some(reader) = self.reader.as_mut() else { return Err(self.err("not connected")) };
        let io = |what: &str, e: std::io::Error| {
            if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) {
                TactileSourceError::Stalled {
                    sensor: name.clone(),
                    detail: format!("no {what} within the read timeout"),
                }
            } else {
                TactileSourceError::Link { sensor: name.clone(), what: format!("reading the {what}"), source: e }
            }
        };
        let mut header = [0u8; HEADER_LEN];
        reader.read_exact(&mut header).map_err(|e| io("frame header", e))?;
        let head = FrameHeader::parse(&header)
            .map_err(|source| TactileSourceError::Frame { sensor: self.name.clone(), source })?;
        let mut payload = vec![0u8; head.payload_len];
        let Some(reader) = self.reader.as_mut() else { return Err(self.err("not connected")) };
        reader.read_exact(&mut payload).map_err(|e| io("frame payload", e))?;
        let reading = head.reading(&payload, self.config.image_hw).map_err(|e| match e {
            FrameError::Invalid(source) => TactileSourceError::InvalidFrame { sensor: self.name.clone(), source },
            layout => TactileSourceError::Frame { sensor: self.name.clone(), source: layout },
        })?;
        Ok((head, reading))
    }
}

impl TactileSource for XenseBridge {
    fn side(&self) -> Side {
        self.config.side
    }

    fn name(&self) -> &str {
        &self.name
    }

    /// Asks the sidecar to take a new zero (the gel must be free: the SDK's `calibrateSensor`);
    /// the first frame after it carries [`FLAG_REZEROED`] ([`XenseBridge::rezeroes`]).
    fn rezero(&mut self) -> Result<bool, TactileSourceError> {
        let sensor = self.name.clone();
        let Some(reader) = self.reader.as_mut() else { return Err(self.err("not connected")) };
        let mut stream: &UnixStream = reader.get_ref();
        stream.write_all(b"{\"command\": \"rezero\"}\n").map_err(|source| TactileSourceError::Link {
            sensor,
            what: "sending the re-zero request".into(),
            source,
        })?;
        Ok(true)
    }

    fn next_reading(&mut self, _now: Timestamp) -> Result<(Timestamp, SensorReading), TactileSourceError> {
        let r = match self.read_frame() {
            Err(TactileSourceError::Link { .. }) => {
                // The link broke (sidecar restarted): reconnect once, then read again.
                self.reader = None;
                self.open()?;
                self.reconnects += 1;
                // A restarted sidecar starts a new stream: time and sequence start over.
                self.last_t = None;
                self.last_seq = None;
                self.read_frame()
            }
            other => other,
        };
        let (head, reading) = r?;
        let (seq, t_ns) = (head.seq, head.t_ns);
        if head.flags & FLAG_REZEROED != 0 {
            self.rezeroes += 1;
        }
        if let Some(prev) = self.last_t
            && t_ns <= prev
        {
            return Err(self.err(format!("frame {seq}: time {t_ns} ns not after the previous {prev} ns")));
        }
        if let Some(prev) = self.last_seq
            && seq > prev + 1
        {
            self.dropped += seq - prev - 1;
        }
        self.last_seq = Some(seq);
        self.last_t = Some(t_ns);
        Ok((Timestamp(t_ns), reading))
    }
}
