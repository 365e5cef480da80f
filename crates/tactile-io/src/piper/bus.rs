//! The transport under the Piper driver: the [`CanBus`] trait, an in-memory bus for tests and
//! the simulated firmware, and SocketCAN (Linux) for the real adapter.

use std::sync::mpsc;
use std::time::Duration;

use super::protocol::CanFrame;

/// Why the bus failed.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    /// The interface could not be opened.
    #[error(
        "CAN interface {interface}: {source} (is it up? `ip link set {interface} type can bitrate 1000000 && ip link set {interface} up`)"
    )]
    Open {
        /// The interface.
        interface: String,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// Sending or receiving failed.
    #[error("CAN interface {interface}: {source}")]
    Io {
        /// The interface.
        interface: String,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// A frame cannot go on a classic CAN bus (an extended id, more than 8 bytes).
    #[error("CAN interface {interface}: {detail}")]
    Frame {
        /// The interface.
        interface: String,
        /// What is wrong with the frame.
        detail: String,
    },
    /// A received frame is not a valid Piper frame.
    #[error("CAN interface {interface}: received {source}")]
    Received {
        /// The interface.
        interface: String,
        /// Why the frame was refused.
        #[source]
        source: super::protocol::ProtocolError,
    },
    /// The other end of an in-memory bus is gone.
    #[error("{0}: the other end of the bus is closed")]
    Closed(String),
}

/// A CAN bus carrying classic frames.
pub trait CanBus: Send {
    /// A name for errors (`can0`, `memory`).
    fn name(&self) -> &str;
    /// Sends one frame.
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError>;
    /// The next frame, waiting at most `timeout`; `Ok(None)` when none came.
    fn recv(&mut self, timeout: Duration) -> Result<Option<CanFrame>, BusError>;
}

/// One end of an in-memory bus: what one end sends, the other receives.
pub struct MemoryBus {
    name: String,
    tx: mpsc::Sender<CanFrame>,
    rx: mpsc::Receiver<CanFrame>,
}

impl MemoryBus {
    /// Two connected ends (host, device).
    pub fn pair() -> (MemoryBus, MemoryBus) {
        let (a_tx, b_rx) = mpsc::channel();
        let (b_tx, a_rx) = mpsc::channel();
        (
            MemoryBus { name: "memory-host".into(), tx: a_tx, rx: a_rx },
            MemoryBus { name: "memory-device".into(), tx: b_tx, rx: b_rx },
        )
    }
}

impl CanBus for MemoryBus {
    fn name(&self) -> &str {
        &self.name
    }

    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        self.tx.send(*frame).map_err(|_| BusError::Closed(self.name.clone()))
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<CanFrame>, BusError> {
        match self.rx.recv_timeout(timeout) {
            Ok(f) => Ok(Some(f)),
            Err(mpsc::RecvTimeoutError::Timeout) => Ok(None),
            Err(mpsc::RecvTimeoutError::Disconnected) => Err(BusError::Closed(self.name.clone())),
        }
    }
}

/// A SocketCAN interface (`can0`, or `vcan0` for a virtual one).
#[cfg(target_os = "linux")]
pub struct SocketCanBus {
    name: String,
    socket: socketcan::CanSocket,
}

#[cfg(target_os = "linux")]
impl SocketCanBus {
    /// Opens `interface`.
    pub fn open(interface: &str) -> Result<Self, BusError> {
        use socketcan::Socket;
        let socket = socketcan::CanSocket::open(interface)
            .map_err(|source| BusError::Open { interface: interface.into(), source })?;
        Ok(Self { name: interface.into(), socket })
    }
}

#[cfg(target_os = "linux")]
impl CanBus for SocketCanBus {
    fn name(&self) -> &str {
        &self.name
    }

    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        use socketcan::{EmbeddedFrame, Socket, StandardId};
        let bad = |detail: String| BusError::Frame { interface: self.name.clone(), detail };
        let id = StandardId::new(frame.id()).ok_or_else(|| bad(format!("id 0x{:X} is not standard", frame.id())))?;
        let f = socketcan::CanFrame::new(id, frame.data()).ok_or_else(|| bad("frame too long".into()))?;
        self.socket.write_frame(&f).map_err(|source| BusError::Io { interface: self.name.clone(), source })
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<CanFrame>, BusError> {
        use socketcan::{EmbeddedFrame, Frame, Socket};
        let io = |source: std::io::Error| BusError::Io { interface: self.name.clone(), source };
        self.socket.set_read_timeout(timeout).map_err(io)?;
        loop {
            match self.socket.read_frame() {
                Ok(f) => {
                    // Extended-id, remote and error frames are not the Piper's: skip them.
                    if f.is_extended() || f.is_remote_frame() || f.is_error_frame() {
                        continue;
                    }
                    let id = f.raw_id() as u16;
                    return CanFrame::new(id, f.data())
                        .map(Some)
                        .map_err(|source| BusError::Received { interface: self.name.clone(), source });
                }
                Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) => {
                    return Ok(None);
                }
                Err(e) => return Err(io(e)),
            }
        }
    }
}
