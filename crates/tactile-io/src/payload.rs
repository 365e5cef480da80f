//! Payload types: what one sample of each stream is, validated at construction.
//!
//! Every constructor checks shape and finiteness and returns a [`PayloadError`] that names the
//! quantity; nothing here panics on external data. Layouts match the paper's streams:
//!
//! | type | layout |
//! |---|---|
//! | [`RgbImage`] | `height x width x 3` u8, row-major, interleaved RGB (tensor code makes `3 x H x W`) |
//! | [`NodeField`] | `35 x 20 x 3` f32, row-major (`row, col, channel`) |
//! | [`Wrench`] | `Fx, Fy, Fz` (N), `Tx, Ty, Tz` (N*m) about the sensor origin |
//! | [`TactileFrame`] | left then right sensor (index 0 = left, 1 = right) |
//! | [`JointState`] / [`Action`] | 6 arm joints (rad) + gripper opening (m) |

use serde::{Deserialize, Serialize};

/// Rows of the tactile node grid (along the pad's long side).
pub const GRID_ROWS: usize = 35;
/// Columns of the tactile node grid.
pub const GRID_COLS: usize = 20;
/// Channels per node (x, y, z).
pub const GRID_CHANNELS: usize = 3;
/// Values in one node field: 35 x 20 x 3.
pub const GRID_LEN: usize = GRID_ROWS * GRID_COLS * GRID_CHANNELS;
/// Visuotactile sensors on the gripper (left, right).
pub const N_SENSORS: usize = 2;
/// Joint-space dimension: 6 arm joints + gripper opening.
pub const N_JOINTS: usize = 7;
/// Values in one sensor's resultant wrench.
pub const WRENCH_LEN: usize = 6;
/// Values in the bilateral wrench `r` (left then right).
pub const BILATERAL_WRENCH_LEN: usize = N_SENSORS * WRENCH_LEN;

/// What was wrong with a payload.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PayloadError {
    /// A buffer had the wrong number of elements, or an image the wrong size.
    #[error("{what}: expected {expected}, got {got}")]
    Shape {
        /// The quantity, e.g. `force field`.
        what: &'static str,
        /// The expected shape or length, in words.
        expected: String,
        /// What was found.
        got: String,
    },
    /// A value was NaN or infinite.
    #[error("{what}: element {index} is {value} (values must be finite)")]
    NonFinite {
        /// The quantity.
        what: &'static str,
        /// Flat index of the first offending element.
        index: usize,
        /// The offending value.
        value: f32,
    },
    /// A stream's timestamps went backwards or repeated.
    #[error("{stream}: timestamp {got_ns} ns does not follow {previous_ns} ns (timestamps must increase)")]
    NonMonotonic {
        /// The stream (topic).
        stream: String,
        /// The previous timestamp.
        previous_ns: u64,
        /// The offending timestamp.
        got_ns: u64,
    },
    /// A stream that must be present is absent.
    #[error("stream `{stream}` is missing")]
    MissingStream {
        /// The stream (topic).
        stream: String,
    },
}

fn check_finite(what: &'static str, values: &[f32]) -> Result<(), PayloadError> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(index) => Err(PayloadError::NonFinite { what, index, value: values[index] }),
    }
}

fn check_len(what: &'static str, expected: usize, got: usize) -> Result<(), PayloadError> {
    if expected == got {
        Ok(())
    } else {
        Err(PayloadError::Shape { what, expected: format!("{expected} values"), got: format!("{got} values") })
    }
}

/// Time of a sample in nanoseconds (MCAP log time; Unix epoch on hardware, episode-relative in sim).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub struct Timestamp(pub u64);

impl Timestamp {
    /// Nanoseconds.
    pub fn ns(self) -> u64 {
        self.0
    }

    /// Seconds as f64.
    pub fn secs(self) -> f64 {
        self.0 as f64 * 1e-9
    }
}

/// Checks that a stream's timestamps strictly increase; one per stream.
#[derive(Clone, Debug)]
pub struct MonotonicClock {
    stream: String,
    last: Option<Timestamp>,
}

impl MonotonicClock {
    /// A clock for the named stream.
    pub fn new(stream: impl Into<String>) -> Self {
        Self { stream: stream.into(), last: None }
    }

    /// Accepts `t` if it is later than every earlier one.
    pub fn accept(&mut self, t: Timestamp) -> Result<(), PayloadError> {
        if let Some(prev) = self.last
            && t <= prev
        {
            return Err(PayloadError::NonMonotonic { stream: self.stream.clone(), previous_ns: prev.0, got_ns: t.0 });
        }
        self.last = Some(t);
        Ok(())
    }
}

/// An 8-bit RGB image, `height x width x 3`, row-major, interleaved.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RgbImage {
    width: u32,
    height: u32,
    data: Vec<u8>,
}

impl RgbImage {
    /// Wraps `data` (`height * width * 3` bytes).
    pub fn new(width: u32, height: u32, data: Vec<u8>) -> Result<Self, PayloadError> {
        if width == 0 || height == 0 {
            return Err(PayloadError::Shape {
                what: "image",
                expected: "non-zero width and height".into(),
                got: format!("{width} x {height}"),
            });
        }
        let expected = width as usize * height as usize * 3;
        if data.len() != expected {
            return Err(PayloadError::Shape {
                what: "image",
                expected: format!("{expected} bytes for {width} x {height} x 3"),
                got: format!("{} bytes", data.len()),
            });
        }
        Ok(Self { width, height, data })
    }

    /// An image of one colour.
    pub fn filled(width: u32, height: u32, rgb: [u8; 3]) -> Result<Self, PayloadError> {
        let n = width as usize * height as usize;
        Self::new(width, height, rgb.iter().copied().cycle().take(n * 3).collect())
    }

    /// Width in pixels.
    pub fn width(&self) -> u32 {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> u32 {
        self.height
    }

    /// The pixel bytes, `height x width x 3`.
    pub fn data(&self) -> &[u8] {
        &self.data
    }

    /// Gives back the pixel bytes.
    pub fn into_data(self) -> Vec<u8> {
        self.data
    }
}

/// A per-node vector field on the 35 x 20 tactile grid (force in N, or mesh flow in mm).
#[derive(Clone, Debug, PartialEq)]
pub struct NodeField {
    data: Vec<f32>,
}

impl NodeField {
    /// Wraps `data` (35 x 20 x 3 values, row-major); `what` names the quantity in errors.
    pub fn new(what: &'static str, data: Vec<f32>) -> Result<Self, PayloadError> {
        check_len(what, GRID_LEN, data.len())?;
        check_finite(what, &data)?;
        Ok(Self { data })
    }

    /// All zeros (a no-contact frame).
    pub fn zeros() -> Self {
        Self { data: vec![0.0; GRID_LEN] }
    }

    /// The values, `35 x 20 x 3` row-major.
    pub fn as_slice(&self) -> &[f32] {
        &self.data
    }

    /// The vector at node (`row`, `col`), or `None` outside the grid.
    pub fn node(&self, row: usize, col: usize) -> Option<[f32; 3]> {
        if row >= GRID_ROWS || col >= GRID_COLS {
            return None;
        }
        let i = (row * GRID_COLS + col) * GRID_CHANNELS;
        Some([self.data[i], self.data[i + 1], self.data[i + 2]])
    }
}

/// One sensor's resultant wrench: `[Fx, Fy, Fz]` in N and `[Tx, Ty, Tz]` in N*m about its origin.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Wrench {
    values: [f32; WRENCH_LEN],
}

impl Wrench {
    /// Validates finiteness.
    pub fn new(values: [f32; WRENCH_LEN]) -> Result<Self, PayloadError> {
        check_finite("wrench", &values)?;
        Ok(Self { values })
    }

    /// From a slice that must hold exactly 6 values.
    pub fn from_slice(values: &[f32]) -> Result<Self, PayloadError> {
        let arr: [f32; WRENCH_LEN] = values.try_into().map_err(|_| PayloadError::Shape {
            what: "wrench",
            expected: format!("{WRENCH_LEN} values"),
            got: format!("{} values", values.len()),
        })?;
        Self::new(arr)
    }

    /// The six values.
    pub fn values(&self) -> [f32; WRENCH_LEN] {
        self.values
    }

    /// Magnitude of the resultant force `|(Fx, Fy, Fz)|` in N.
    pub fn force_norm(&self) -> f32 {
        let [fx, fy, fz, ..] = self.values;
        (fx * fx + fy * fy + fz * fz).sqrt()
    }
}

/// Everything one visuotactile sensor reports for one instant.
#[derive(Clone, Debug, PartialEq)]
pub struct SensorReading {
    /// Rectified tactile image `I_rect` (one side of the `2 x 3 x H x W` tensor).
    pub image: RgbImage,
    /// Dense force field, N per node.
    pub force: NodeField,
    /// Mesh deformation flow, mm per node.
    pub flow: NodeField,
    /// Resultant wrench about the sensor origin (supervision only).
    pub wrench: Wrench,
}

/// Which sensor of the pair.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum Side {
    /// Index 0.
    Left,
    /// Index 1.
    Right,
}

impl Side {
    /// Both sides in tensor order.
    pub const BOTH: [Side; 2] = [Side::Left, Side::Right];

    /// Index in the `2 x ...` tensors.
    pub fn index(self) -> usize {
        match self {
            Side::Left => 0,
            Side::Right => 1,
        }
    }

    /// Lower-case name used in topics.
    pub fn name(self) -> &'static str {
        match self {
            Side::Left => "left",
            Side::Right => "right",
        }
    }
}

/// Both sensors' readings for one frame: `I_rect` 2x3xHxW, `F` 2x35x20x3, `M_flow` 2x35x20x3, `r` 12.
#[derive(Clone, Debug, PartialEq)]
pub struct TactileFrame {
    sensors: [SensorReading; N_SENSORS],
}

impl TactileFrame {
    /// Pairs the two readings; both tactile images must have the same size.
    pub fn new(left: SensorReading, right: SensorReading) -> Result<Self, PayloadError> {
        let (l, r) = (&left.image, &right.image);
        if (l.width(), l.height()) != (r.width(), r.height()) {
            return Err(PayloadError::Shape {
                what: "right tactile image",
                expected: format!("{} x {} like the left one", l.width(), l.height()),
                got: format!("{} x {}", r.width(), r.height()),
            });
        }
        Ok(Self { sensors: [left, right] })
    }

    /// One side's reading.
    pub fn sensor(&self, side: Side) -> &SensorReading {
        &self.sensors[side.index()]
    }

    /// Both readings, left first.
    pub fn sensors(&self) -> &[SensorReading; N_SENSORS] {
        &self.sensors
    }

    /// The bilateral resultant wrench `r` (left `Fx..Tz`, then right).
    pub fn bilateral_wrench(&self) -> [f32; BILATERAL_WRENCH_LEN] {
        let mut out = [0.0; BILATERAL_WRENCH_LEN];
        for (i, s) in self.sensors.iter().enumerate() {
            out[i * WRENCH_LEN..(i + 1) * WRENCH_LEN].copy_from_slice(&s.wrench.values());
        }
        out
    }

    /// The contact flag under `threshold` (see [`ContactThreshold`]).
    pub fn contact(&self, threshold: ContactThreshold) -> bool {
        threshold.is_contact(self)
    }
}

/// Contact rule: in contact when either sensor's resultant force magnitude exceeds the threshold.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ContactThreshold {
    /// Threshold on `|F_resultant|` in N (default 0.5 N).
    pub force_n: f32,
}

impl Default for ContactThreshold {
    fn default() -> Self {
        Self { force_n: 0.5 }
    }
}

impl ContactThreshold {
    /// Whether `frame` counts as contact.
    pub fn is_contact(&self, frame: &TactileFrame) -> bool {
        frame.sensors.iter().any(|s| s.wrench.force_norm() > self.force_n)
    }
}

fn joint_vector(what: &'static str, values: &[f32]) -> Result<[f32; N_JOINTS], PayloadError> {
    let arr: [f32; N_JOINTS] = values.try_into().map_err(|_| PayloadError::Shape {
        what,
        expected: format!("{N_JOINTS} values (6 joints in rad + gripper in m)"),
        got: format!("{} values", values.len()),
    })?;
    check_finite(what, &arr)?;
    Ok(arr)
}

/// Measured joint state `q`: 6 arm joints (rad) + gripper opening (m).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointState {
    position: [f32; N_JOINTS],
}

impl JointState {
    /// From exactly 7 finite values.
    pub fn new(position: &[f32]) -> Result<Self, PayloadError> {
        Ok(Self { position: joint_vector("joint state", position)? })
    }

    /// The 7 values.
    pub fn position(&self) -> [f32; N_JOINTS] {
        self.position
    }
}

/// Commanded action `a_t = q_{t+1}^target`: the joint-position target for the next step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Action {
    target: [f32; N_JOINTS],
}

impl Action {
    /// From exactly 7 finite values.
    pub fn new(target: &[f32]) -> Result<Self, PayloadError> {
        Ok(Self { target: joint_vector("action", target)? })
    }

    /// The 7 values.
    pub fn target(&self) -> [f32; N_JOINTS] {
        self.target
    }
}

/// Which camera.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum Camera {
    /// Fixed overhead view.
    Overhead,
    /// Wrist-mounted view.
    Wrist,
}

impl Camera {
    /// Both cameras, in the order they are concatenated for the video expert.
    pub const BOTH: [Camera; 2] = [Camera::Overhead, Camera::Wrist];

    /// Lower-case name used in topics.
    pub fn name(self) -> &'static str {
        match self {
            Camera::Overhead => "overhead",
            Camera::Wrist => "wrist",
        }
    }
}

/// Both camera images of one frame.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CameraFrame {
    /// Overhead RGB.
    pub overhead: RgbImage,
    /// Wrist RGB.
    pub wrist: RgbImage,
}

impl CameraFrame {
    /// One camera's image.
    pub fn image(&self, camera: Camera) -> &RgbImage {
        match camera {
            Camera::Overhead => &self.overhead,
            Camera::Wrist => &self.wrist,
        }
    }
}

/// One synchronized 30 Hz frame with every stream.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// Slot index from the episode start.
    pub index: u32,
    /// Slot time (the nominal 30 Hz grid time; samples lie within the sync tolerance of it).
    pub time: Timestamp,
    /// Camera images.
    pub cameras: CameraFrame,
    /// Both tactile sensors.
    pub tactile: TactileFrame,
    /// Measured joints.
    pub joints: JointState,
    /// Commanded action.
    pub action: Action,
}

impl Frame {
    /// The observation the robot reported for this frame (the recorded action left out; the
    /// contact flag recomputed under the default threshold), as a policy replaying the episode
    /// sees it.
    pub fn observation(&self) -> Observation {
        Observation {
            time: self.time,
            cameras: self.cameras.clone(),
            tactile: self.tactile.clone(),
            joints: self.joints,
            contact: self.tactile.contact(ContactThreshold::default()),
        }
    }
}

/// What a robot (real or simulated) reports each 30 Hz step: every observation stream the policy reads.
#[derive(Clone, Debug, PartialEq)]
pub struct Observation {
    /// Sample time.
    pub time: Timestamp,
    /// Camera images.
    pub cameras: CameraFrame,
    /// Both tactile sensors.
    pub tactile: TactileFrame,
    /// Measured joints.
    pub joints: JointState,
    /// Contact flag under the default threshold.
    pub contact: bool,
}

/// Outcome of an episode, known when it ends.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct EpisodeOutcome {
    /// Whether the task succeeded (`None` when not judged, e.g. a raw teleop recording).
    pub success: Option<bool>,
    /// Why it failed (`broken`, `dropped`, `crushed`, `lost contact`, `timeout`, ...).
    pub failure_reason: Option<String>,
}

/// Who, what and how of one episode; stored in the MCAP metadata record `tacwam.episode`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeMeta {
    /// Task identifier (e.g. `chip_grasp`).
    pub task: String,
    /// Language prompt given to the policy.
    pub prompt: String,
    /// Seed of the trial (simulator) or 0 on hardware.
    pub seed: u64,
    /// Robot description (e.g. `agilex-piper`, `sim-piper`).
    pub robot: String,
    /// Tactile sensor description, left then right (e.g. serial numbers).
    pub sensors: [String; N_SENSORS],
    /// Nominal frame rate in Hz (30 for every TacWAM recording).
    pub fps: f64,
}

impl EpisodeMeta {
    /// Validates what a reader relies on: a task name and a positive finite frame rate.
    pub fn validate(&self) -> Result<(), PayloadError> {
        if self.task.trim().is_empty() {
            return Err(PayloadError::Shape { what: "episode task", expected: "a name".into(), got: "empty".into() });
        }
        if !(self.fps.is_finite() && self.fps > 0.0) {
            return Err(PayloadError::Shape {
                what: "episode fps",
                expected: "a positive frame rate".into(),
                got: self.fps.to_string(),
            });
        }
        Ok(())
    }

    /// Nominal frame period in nanoseconds.
    pub fn period_ns(&self) -> f64 {
        1e9 / self.fps
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn image_size_is_checked() {
        let err = RgbImage::new(4, 2, vec![0; 23]).unwrap_err();
        assert!(matches!(err, PayloadError::Shape { what: "image", .. }), "{err}");
        assert!(err.to_string().contains("24 bytes"), "{err}");
        assert!(RgbImage::new(0, 2, vec![]).is_err());
        assert_eq!(RgbImage::new(4, 2, vec![7; 24]).unwrap().data().len(), 24);
    }

    #[test]
    fn node_field_rejects_wrong_length_and_nan() {
        let err = NodeField::new("force field", vec![0.0; GRID_LEN - 1]).unwrap_err();
        assert_eq!(err.to_string(), "force field: expected 2100 values, got 2099 values");
        let mut v = vec![0.0; GRID_LEN];
        v[17] = f32::NAN;
        let err = NodeField::new("force field", v).unwrap_err();
        assert!(matches!(err, PayloadError::NonFinite { index: 17, .. }), "{err}");
    }

    #[test]
    fn node_indexing_is_row_major() {
        let v: Vec<f32> = (0..GRID_LEN).map(|i| i as f32).collect();
        let f = NodeField::new("flow", v).unwrap();
        assert_eq!(f.node(0, 1), Some([3.0, 4.0, 5.0]));
        assert_eq!(f.node(1, 0), Some([60.0, 61.0, 62.0]));
        assert_eq!(f.node(35, 0), None);
    }

    #[test]
    fn joint_vectors_need_seven_finite_values() {
        assert!(JointState::new(&[0.0; 6]).is_err());
        assert!(Action::new(&[0.0, 0.0, 0.0, 0.0, 0.0, f32::INFINITY, 0.0]).is_err());
        assert_eq!(Action::new(&[1.0; 7]).unwrap().target(), [1.0; 7]);
    }

    #[test]
    fn clock_rejects_repeats_and_reversals() {
        let mut c = MonotonicClock::new("/joint_state");
        c.accept(Timestamp(10)).unwrap();
        let err = c.accept(Timestamp(10)).unwrap_err();
        assert!(err.to_string().contains("/joint_state"), "{err}");
        assert!(c.accept(Timestamp(5)).is_err());
        c.accept(Timestamp(11)).unwrap();
    }

    fn reading(w: u32, fz: f32) -> SensorReading {
        SensorReading {
            image: RgbImage::filled(w, 4, [1, 2, 3]).unwrap(),
            force: NodeField::zeros(),
            flow: NodeField::zeros(),
            wrench: Wrench::new([0.0, 0.0, fz, 0.0, 0.0, 0.0]).unwrap(),
        }
    }

    #[test]
    fn tactile_frame_pairs_equal_sizes_and_flags_contact() {
        assert!(TactileFrame::new(reading(4, 0.0), reading(5, 0.0)).is_err());
        let f = TactileFrame::new(reading(4, 0.2), reading(4, -0.7)).unwrap();
        assert!(f.contact(ContactThreshold::default()));
        assert!(!f.contact(ContactThreshold { force_n: 1.0 }));
        assert_eq!(f.bilateral_wrench()[2], 0.2);
        assert_eq!(f.bilateral_wrench()[8], -0.7);
    }
}
