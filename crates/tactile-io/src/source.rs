//! The `TactileSource` trait: what the simulator's synthetic sensor and a hardware driver both are.

use crate::payload::{PayloadError, SensorReading, Side, Timestamp};

/// Why a tactile source could not produce a reading.
#[derive(Debug, thiserror::Error)]
pub enum TactileSourceError {
    /// The sensor produced a reading that fails validation (wrong shape, NaN, ...).
    #[error("{sensor}: invalid frame: {source}")]
    InvalidFrame {
        /// The sensor.
        sensor: String,
        /// What was wrong.
        source: PayloadError,
    },
    /// The sensor's transport broke its protocol (bad header, wrong sizes, a broken link).
    #[error("{sensor}: protocol error: {detail}")]
    Protocol {
        /// The sensor.
        sensor: String,
        /// What was wrong.
        detail: String,
    },
    /// The link to the sensor failed (connecting, writing, or a read that was not a timeout).
    #[error("{sensor}: {what}: {source}")]
    Link {
        /// The sensor.
        sensor: String,
        /// What was being done.
        what: String,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// A frame's header or layout is not the transport's format.
    #[error("{sensor}: {source}")]
    Frame {
        /// The sensor.
        sensor: String,
        /// What is wrong with the frame.
        #[source]
        source: crate::xense::FrameError,
    },
    /// The sensor stopped delivering frames.
    #[error("{sensor}: stream stalled: {detail}")]
    Stalled {
        /// The sensor.
        sensor: String,
        /// Since when, why.
        detail: String,
    },
}

/// A source of visuotactile readings for one side of the gripper: the synthetic pad in
/// [`crate::synthetic`], or a hardware driver (the Xense bridge). Each call returns the next
/// reading with its time.
pub trait TactileSource {
    /// Which side this sensor is mounted on.
    fn side(&self) -> Side;

    /// A human-readable identifier (serial number, `synthetic-left`, ...).
    fn name(&self) -> &str;

    /// The next reading, stamped with its sample time.
    fn next_reading(&mut self, now: Timestamp) -> Result<(Timestamp, SensorReading), TactileSourceError>;

    /// Takes a new zero (the gel must be free). `Ok(false)`: this source has no zero to take
    /// (the default; a synthetic pad reads its model exactly).
    fn rezero(&mut self) -> Result<bool, TactileSourceError> {
        Ok(false)
    }
}
