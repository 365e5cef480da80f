//! The Agilex Piper over CAN (protocol V2 of agilexrobotics/piper_sdk; `docs/hardware.md`): the protocol as typed messages and pure
//! encode/decode functions ([`protocol`]), the transport ([`bus`]: the [`bus::CanBus`] trait,
//! an in-memory bus, SocketCAN), the driver ([`arm`]: enable sequence, 200 Hz control cycle,
//! feedback cache with staleness, e-stop on fatal errors, disable on drop) and, behind the
//! `test-support` feature, a simulated firmware (`peer`) that lets all of it be tested without
//! an arm.
//!
//! **Decision:** written here rather than on the `piper-sdk` crate (0.0.3). That crate is a
//! pre-release split over four crates with its own I/O threads and builder API, defaults to a
//! libusb (`rusb`) backend that needs a system library, and documents its API mostly in
//! Chinese; the protocol subset this project needs is small and documented in `docs/hardware.md`, and
//! owning it lets every decoder be fuzzed and every frame be tested against byte vectors
//! worked out from the layout. `docs/hardware.md` records the evaluation.

pub mod arm;
pub mod bus;
pub mod listen;
#[cfg(feature = "test-support")]
pub mod peer;
pub mod protocol;
#[cfg(unix)]
pub mod robot;

pub use arm::{ArmConfig, ArmError, ArmFault, ArmState, PiperArm};
pub use bus::{BusError, CanBus, MemoryBus};
pub use listen::{BusListener, Teleop};
#[cfg(feature = "test-support")]
pub use peer::{Faults, SimulatedPiper};
pub use protocol::{CanFrame, Command, Feedback, ProtocolError};
