//! [`ActionEncoding`]: how the generator's action stream encodes a chunk of joint targets, used
//! by the trainer to build the flow-matching targets and by the runtime to turn a sampled chunk
//! back into joint targets, so that the two agree by construction.
//!
//! - [`ActionEncoding::Absolute`] (the paper, FastWAM): each target `a_{t0+k}` normalized with
//!   the dataset's action statistics.
//! - [`ActionEncoding::Relative`]: each target relative to the joint position observed at the
//!   chunk's start, `(a_{t0+k} - q_{t0}) / scale`, with one `scale` per component measured on
//!   the training chunks (the root mean square of the offsets). A chunk that holds still is all
//!   zeros whatever the pose, so the network spends no capacity reproducing the absolute pose,
//!   and small motions (a gripper squeeze of tenths of a millimetre) are not dwarfed by the
//!   range of the whole dataset (a 45 mm opening). Relative joint chunks are what pi0 and UMI
//!   deploy; the measurements that chose them here are in `docs/policies.md`.
//! - [`ActionEncoding::RelativeGripper`]: the arm joints absolute (normalized, as
//!   [`ActionEncoding::Absolute`]), the gripper relative to its observed opening (as
//!   [`ActionEncoding::Relative`]): arm targets that cannot drift over re-plans, and a
//!   gripper whose "close a little more from here" does not need the absolute opening to a
//!   hundredth of a millimetre.
//! - [`ActionEncoding::RelativeArm`]: the arm joints relative (as [`ActionEncoding::Relative`]),
//!   the gripper absolute (normalized, as [`ActionEncoding::Absolute`]): RDP's encoding, whose
//!   relative actions leave the gripper width absolute.
//! - [`ActionEncoding::RelativeGripperLog`]: as [`ActionEncoding::RelativeGripper`] with the
//!   gripper's offset `d = a - q_t0` companded, `sign(d) ln(1 + |d| / knee) / scale` (the
//!   mu-law shape of audio codecs): resolution is finest where a held grip lives (tenths of a
//!   millimetre, where the twirling and wiping grips are decided) and coarsest for the tens
//!   of millimetres of a grasp's closing, whose RMS otherwise sets the linear scale (5.9 mm on
//!   the simulator's four tasks). Decoding inverts it exactly; an error `e` in the encoded value
//!   becomes `scale (knee + |d|) e` in the opening, i.e. proportional to the offset itself.

use serde::{Deserialize, Serialize};
use tactile_io::payload::N_JOINTS;
use tactile_io::stats::{DatasetStats, Quantity};

/// Smallest relative scale per component (rad or m): a component that never moves in the
/// training chunks still gets a finite, well-conditioned target.
pub const RELATIVE_SCALE_FLOOR: f32 = 1e-4;

/// Why actions could not be encoded or decoded.
#[derive(Debug, thiserror::Error)]
pub enum ActionError {
    /// A vector of the wrong length.
    #[error("{what}: {got} values, expected a multiple of {N_JOINTS} (and {N_JOINTS} for the joint state)")]
    Length {
        /// Which vector.
        what: &'static str,
        /// Its length.
        got: usize,
    },
    /// A relative scale that is not positive and finite.
    #[error("relative action scale {index}: {value} is not a positive finite number")]
    Scale {
        /// Component.
        index: usize,
        /// Value.
        value: f32,
    },
    /// The statistics could not normalize.
    #[error("normalizing actions: {0}")]
    Stats(#[source] tactile_io::stats::StatsError),
}

/// How a chunk of joint targets is encoded for the generator (see the module docs).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum ActionEncoding {
    /// Normalized with the dataset's action statistics.
    #[default]
    Absolute,
    /// `(a - q_t0) / scale` per component.
    Relative {
        /// Per component (J1..J6 in rad, the gripper in m).
        scale: Vec<f32>,
    },
    /// J1..J6 normalized with the dataset's action statistics; the gripper `(a - q_t0) / scale`.
    RelativeGripper {
        /// The gripper's scale, m.
        scale: f32,
    },
    /// J1..J6 as `(a - q_t0) / scale`; the gripper normalized with the dataset's action
    /// statistics.
    RelativeArm {
        /// Per arm joint (J1..J6), rad.
        scale: Vec<f32>,
    },
    /// J1..J6 normalized with the dataset's action statistics; the gripper's offset
    /// `d = a - q_t0` as `sign(d) ln(1 + |d| / knee) / scale`.
    RelativeGripperLog {
        /// Offset below which the encoding is nearly linear, m.
        knee: f32,
        /// RMS of `ln(1 + |d| / knee)` over the training offsets.
        scale: f32,
    },
    /// J1..J6 as `(a - q_t0) / scale` (as [`ActionEncoding::RelativeArm`]); the gripper's offset
    /// companded as in [`ActionEncoding::RelativeGripperLog`]: everything relative to the joints
    /// at the chunk's start, the width's small moves resolved.
    RelativeLog {
        /// Per arm joint (J1..J6), rad.
        scale: Vec<f32>,
        /// The gripper's knee, m.
        knee: f32,
        /// RMS of the companded gripper offsets.
        gripper_scale: f32,
    },
}

impl ActionEncoding {
    /// The name used in configs (`absolute`, `relative`).
    pub fn name(&self) -> &'static str {
        match self {
            ActionEncoding::Absolute => "absolute",
            ActionEncoding::Relative { .. } => "relative",
            ActionEncoding::RelativeGripper { .. } => "relative_gripper",
            ActionEncoding::RelativeArm { .. } => "relative_arm",
            ActionEncoding::RelativeGripperLog { .. } => "relative_gripper_log",
            ActionEncoding::RelativeLog { .. } => "relative_log",
        }
    }

    /// A [`ActionEncoding::RelativeGripperLog`] encoding with knee `knee` (m) and the RMS of the
    /// companded gripper offsets (each `a - q_t0`, `N_JOINTS` values) as its scale.
    pub fn fit_relative_gripper_log<'a>(offsets: impl IntoIterator<Item = &'a [f32]>, knee: f32) -> Self {
        let (mut sum, mut n) = (0f64, 0u64);
        for d in offsets {
            let c = f64::from(compand(d[N_JOINTS - 1], knee));
            sum += c * c;
            n += 1;
        }
        let scale = if n == 0 { 1.0 } else { ((sum / n as f64).sqrt() as f32).max(RELATIVE_SCALE_FLOOR) };
        ActionEncoding::RelativeGripperLog { knee, scale }
    }

    /// A relative encoding with the root mean square of `offsets` (each `a - q_t0`, `N_JOINTS`
    /// values) per component as its scale, floored at [`RELATIVE_SCALE_FLOOR`].
    pub fn fit_relative<'a>(offsets: impl IntoIterator<Item = &'a [f32]>) -> Self {
        let (mut sum, mut n) = ([0f64; N_JOINTS], 0u64);
        for d in offsets {
            for (s, &v) in sum.iter_mut().zip(d) {
                *s += f64::from(v) * f64::from(v);
            }
            n += 1;
        }
        let scale = sum
            .iter()
            .map(|&s| if n == 0 { 1.0 } else { ((s / n as f64).sqrt() as f32).max(RELATIVE_SCALE_FLOOR) })
            .collect();
        ActionEncoding::Relative { scale }
    }

    /// A [`ActionEncoding::RelativeGripper`] encoding with the gripper's scale of
    /// [`ActionEncoding::fit_relative`] on the same offsets.
    pub fn fit_relative_gripper<'a>(offsets: impl IntoIterator<Item = &'a [f32]>) -> Self {
        match Self::fit_relative(offsets) {
            ActionEncoding::Relative { scale } => ActionEncoding::RelativeGripper { scale: scale[N_JOINTS - 1] },
            other => other,
        }
    }

    /// A [`ActionEncoding::RelativeArm`] encoding with the arm's scales of
    /// [`ActionEncoding::fit_relative`] on the same offsets.
    pub fn fit_relative_arm<'a>(offsets: impl IntoIterator<Item = &'a [f32]>) -> Self {
        match Self::fit_relative(offsets) {
            ActionEncoding::Relative { mut scale } => {
                scale.truncate(N_JOINTS - 1);
                ActionEncoding::RelativeArm { scale }
            }
            other => other,
        }
    }

    /// A [`ActionEncoding::RelativeLog`] encoding: the arm's scales of
    /// [`ActionEncoding::fit_relative_arm`] and the gripper's of
    /// [`ActionEncoding::fit_relative_gripper_log`] (knee `knee`, m), on the same offsets.
    pub fn fit_relative_log(offsets: &[[f32; N_JOINTS]], knee: f32) -> Self {
        let rows = || offsets.iter().map(|o| o.as_slice());
        match (Self::fit_relative_arm(rows()), Self::fit_relative_gripper_log(rows(), knee)) {
            (ActionEncoding::RelativeArm { scale }, ActionEncoding::RelativeGripperLog { knee, scale: g }) => {
                ActionEncoding::RelativeLog { scale, knee, gripper_scale: g }
            }
            (other, _) => other,
        }
    }

    /// Whether decoding needs the joints observed at the chunk's start.
    pub fn reads_joints(&self) -> bool {
        !matches!(self, ActionEncoding::Absolute)
    }

    fn check(&self, values: &[f32], q0: &[f32]) -> Result<(), ActionError> {
        if !values.len().is_multiple_of(N_JOINTS) {
            return Err(ActionError::Length { what: "action chunk", got: values.len() });
        }
        if q0.len() != N_JOINTS {
            return Err(ActionError::Length { what: "joint state", got: q0.len() });
        }
        if let ActionEncoding::Relative { scale } = self {
            if scale.len() != N_JOINTS {
                return Err(ActionError::Length { what: "relative action scale", got: scale.len() });
            }
            if let Some((index, &value)) = scale.iter().enumerate().find(|(_, s)| !(s.is_finite() && **s > 0.0)) {
                return Err(ActionError::Scale { index, value });
            }
        }
        if let ActionEncoding::RelativeArm { scale } | ActionEncoding::RelativeLog { scale, .. } = self {
            if scale.len() != N_JOINTS - 1 {
                return Err(ActionError::Length { what: "relative arm scale", got: scale.len() });
            }
            if let Some((index, &value)) = scale.iter().enumerate().find(|(_, s)| !(s.is_finite() && **s > 0.0)) {
                return Err(ActionError::Scale { index, value });
            }
        }
        if let ActionEncoding::RelativeGripper { scale } = self
            && !(scale.is_finite() && *scale > 0.0)
        {
            return Err(ActionError::Scale { index: N_JOINTS - 1, value: *scale });
        }
        if let ActionEncoding::RelativeGripperLog { knee, scale }
        | ActionEncoding::RelativeLog { knee, gripper_scale: scale, .. } = self
        {
            for v in [*knee, *scale] {
                if !(v.is_finite() && v > 0.0) {
                    return Err(ActionError::Scale { index: N_JOINTS - 1, value: v });
                }
            }
        }
        Ok(())
    }

    /// The gripper's encoded value for offset `d` (m) under the relative gripper encodings.
    fn gripper_encode(&self, d: f32) -> f32 {
        match self {
            ActionEncoding::RelativeGripperLog { knee, scale }
            | ActionEncoding::RelativeLog { knee, gripper_scale: scale, .. } => compand(d, *knee) / scale,
            ActionEncoding::RelativeGripper { scale } => d / scale,
            _ => d,
        }
    }

    /// The inverse of `gripper_encode`.
    fn gripper_decode(&self, y: f32) -> f32 {
        match self {
            ActionEncoding::RelativeGripperLog { knee, scale }
            | ActionEncoding::RelativeLog { knee, gripper_scale: scale, .. } => expand(y * scale, *knee),
            ActionEncoding::RelativeGripper { scale } => y * scale,
            _ => y,
        }
    }

    /// Encodes `values` (joint targets in physical units, `[H * 7]`) in place, given the joint
    /// position `q0` (physical) observed at the chunk's start.
    pub fn encode(&self, stats: &DatasetStats, values: &mut [f32], q0: &[f32]) -> Result<(), ActionError> {
        self.check(values, q0)?;
        match self {
            ActionEncoding::Absolute => stats.normalize(Quantity::Actions, values).map_err(ActionError::Stats),
            ActionEncoding::Relative { scale } => {
                for a in values.chunks_mut(N_JOINTS) {
                    for ((x, q), s) in a.iter_mut().zip(q0).zip(scale) {
                        *x = (*x - q) / s;
                    }
                }
                Ok(())
            }
            ActionEncoding::RelativeArm { scale } | ActionEncoding::RelativeLog { scale, .. } => {
                let arms: Vec<f32> = values
                    .chunks(N_JOINTS)
                    .flat_map(|a| a.iter().zip(q0).zip(scale).map(|((x, q), s)| (x - q) / s))
                    .collect();
                let grips: Vec<f32> =
                    values.chunks(N_JOINTS).map(|a| self.gripper_encode(a[N_JOINTS - 1] - q0[N_JOINTS - 1])).collect();
                stats.normalize(Quantity::Actions, values).map_err(ActionError::Stats)?;
                for ((a, arm), g) in values.chunks_mut(N_JOINTS).zip(arms.chunks(N_JOINTS - 1)).zip(grips) {
                    a[..N_JOINTS - 1].copy_from_slice(arm);
                    if let ActionEncoding::RelativeLog { .. } = self {
                        a[N_JOINTS - 1] = g;
                    }
                }
                Ok(())
            }
            ActionEncoding::RelativeGripper { .. } | ActionEncoding::RelativeGripperLog { .. } => {
                let grips: Vec<f32> =
                    values.chunks(N_JOINTS).map(|a| self.gripper_encode(a[N_JOINTS - 1] - q0[N_JOINTS - 1])).collect();
                stats.normalize(Quantity::Actions, values).map_err(ActionError::Stats)?;
                for (a, g) in values.chunks_mut(N_JOINTS).zip(grips) {
                    a[N_JOINTS - 1] = g;
                }
                Ok(())
            }
        }
    }

    /// The inverse of [`ActionEncoding::encode`]: generator output to physical joint targets.
    pub fn decode(&self, stats: &DatasetStats, values: &mut [f32], q0: &[f32]) -> Result<(), ActionError> {
        self.check(values, q0)?;
        match self {
            ActionEncoding::Absolute => stats.denormalize(Quantity::Actions, values).map_err(ActionError::Stats),
            ActionEncoding::Relative { scale } => {
                for a in values.chunks_mut(N_JOINTS) {
                    for ((x, q), s) in a.iter_mut().zip(q0).zip(scale) {
                        *x = *x * s + q;
                    }
                }
                Ok(())
            }
            ActionEncoding::RelativeArm { scale } | ActionEncoding::RelativeLog { scale, .. } => {
                let arms: Vec<f32> = values
                    .chunks(N_JOINTS)
                    .flat_map(|a| a.iter().zip(q0).zip(scale).map(|((x, q), s)| x * s + q))
                    .collect();
                let grips: Vec<f32> =
                    values.chunks(N_JOINTS).map(|a| self.gripper_decode(a[N_JOINTS - 1]) + q0[N_JOINTS - 1]).collect();
                stats.denormalize(Quantity::Actions, values).map_err(ActionError::Stats)?;
                for ((a, arm), g) in values.chunks_mut(N_JOINTS).zip(arms.chunks(N_JOINTS - 1)).zip(grips) {
                    a[..N_JOINTS - 1].copy_from_slice(arm);
                    if let ActionEncoding::RelativeLog { .. } = self {
                        a[N_JOINTS - 1] = g;
                    }
                }
                Ok(())
            }
            ActionEncoding::RelativeGripper { .. } | ActionEncoding::RelativeGripperLog { .. } => {
                let grips: Vec<f32> =
                    values.chunks(N_JOINTS).map(|a| self.gripper_decode(a[N_JOINTS - 1]) + q0[N_JOINTS - 1]).collect();
                stats.denormalize(Quantity::Actions, values).map_err(ActionError::Stats)?;
                for (a, g) in values.chunks_mut(N_JOINTS).zip(grips) {
                    a[N_JOINTS - 1] = g;
                }
                Ok(())
            }
        }
    }
}

/// `sign(d) ln(1 + |d| / knee)`.
fn compand(d: f32, knee: f32) -> f32 {
    d.signum() * (d.abs() / knee).ln_1p()
}

/// The inverse of [`compand`]: `sign(c) knee (exp(|c|) - 1)`.
fn expand(c: f32, knee: f32) -> f32 {
    c.signum() * knee * c.abs().exp_m1()
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::test_stats as stats;

    #[test]
    fn absolute_chunks_are_the_normalized_targets() {
        let stats = stats();
        let q0 = [0.0; 7];
        let truth: Vec<f32> = stats.actions.mean.iter().map(|m| m + 0.01).collect();
        let mut v = truth.clone();
        ActionEncoding::Absolute.encode(&stats, &mut v, &q0).unwrap();
        let mut want = truth.clone();
        stats.normalize(Quantity::Actions, &mut want).unwrap();
        assert_eq!(v, want);
        ActionEncoding::Absolute.decode(&stats, &mut v, &q0).unwrap();
        for (a, b) in v.iter().zip(&truth) {
            assert!((a - b).abs() < 1e-5, "{a} {b}");
        }
    }

    #[test]
    fn relative_arm_chunks_move_the_arm_relative_and_keep_the_gripper_absolute() {
        let stats = stats();
        let q0 = [0.1, 0.5, -0.4, 0.0, 0.3, -0.2, 0.04];
        let offsets: Vec<[f32; 7]> = vec![[0.01, -0.02, 0.0, 0.0, 0.02, 0.1, 0.002]; 3];
        let enc = ActionEncoding::fit_relative_arm(offsets.iter().map(|o| o.as_slice()));
        let ActionEncoding::RelativeArm { scale } = &enc else { unreachable!() };
        assert_eq!(scale.len(), 6, "one scale per arm joint");
        assert!((scale[0] - 0.01).abs() < 1e-7);
        let truth: Vec<f32> = q0.iter().zip(&offsets[0]).map(|(q, o)| q + o).collect();
        let mut v = truth.clone();
        enc.encode(&stats, &mut v, &q0).unwrap();
        assert!((v[0] - 1.0).abs() < 1e-5, "J1 one scale from the observed joint: {v:?}");
        let mut grip = truth.clone();
        stats.normalize(Quantity::Actions, &mut grip).unwrap();
        assert_eq!(v[6], grip[6], "the gripper is the normalized absolute width");
        enc.decode(&stats, &mut v, &q0).unwrap();
        for (a, b) in v.iter().zip(&truth) {
            assert!((a - b).abs() < 1e-5, "{a} {b}");
        }
        let bad = ActionEncoding::RelativeArm { scale: vec![0.01; 7] };
        assert!(bad.encode(&stats, &mut truth.clone(), &q0).is_err(), "seven arm scales are refused");
    }

    #[test]
    fn relative_log_chunks_move_the_arm_relative_and_compand_the_gripper_offset() {
        let stats = stats();
        let q0 = [0.1, 0.5, -0.4, 0.0, 0.3, -0.2, 0.04];
        let offsets: Vec<[f32; 7]> = vec![[0.01, -0.02, 0.0, 0.0, 0.02, 0.1, 0.002]; 3];
        let enc = ActionEncoding::fit_relative_log(&offsets, 5e-4);
        assert_eq!(enc.name(), "relative_log");
        let ActionEncoding::RelativeLog { scale, knee, gripper_scale } = &enc else { unreachable!() };
        assert_eq!((scale.len(), *knee), (6, 5e-4));
        // The gripper's scale is the companded offset's RMS: ln(1 + 2 mm / 0.5 mm).
        assert!((gripper_scale - 5f32.ln()).abs() < 1e-5, "{gripper_scale}");
        let truth: Vec<f32> = q0.iter().zip(&offsets[0]).map(|(q, o)| q + o).collect();
        let mut v = truth.clone();
        enc.encode(&stats, &mut v, &q0).unwrap();
        assert!((v[0] - 1.0).abs() < 1e-5 && (v[6] - 1.0).abs() < 1e-5, "one scale from the observed joints: {v:?}");
        enc.decode(&stats, &mut v, &q0).unwrap();
        for (a, b) in v.iter().zip(&truth) {
            assert!((a - b).abs() < 1e-5, "{a} {b}");
        }
        // Holding still encodes to zero everywhere, the width included.
        let mut still = q0.repeat(2);
        enc.encode(&stats, &mut still, &q0).unwrap();
        assert!(still.iter().all(|v| v.abs() < 1e-6), "{still:?}");
        let bad = ActionEncoding::RelativeLog { scale: vec![0.01; 6], knee: 0.0, gripper_scale: 1.0 };
        assert!(bad.encode(&stats, &mut truth.clone(), &q0).is_err(), "a zero knee is refused");
    }

    #[test]
    fn relative_chunks_round_trip_and_a_still_chunk_is_zero() {
        let stats = stats();
        let q0 = [0.1, 0.5, -0.4, 0.0, 0.3, -0.2, 0.04];
        let offsets: Vec<[f32; 7]> = vec![[0.01, -0.02, 0.0, 0.0, 0.02, 0.1, 0.002]; 3];
        let enc = ActionEncoding::fit_relative(offsets.iter().map(|o| o.as_slice()));
        let ActionEncoding::Relative { scale } = &enc else { unreachable!() };
        assert!((scale[0] - 0.01).abs() < 1e-7 && (scale[6] - 0.002).abs() < 1e-7);
        assert_eq!(scale[3], RELATIVE_SCALE_FLOOR, "a component that never moves gets the floor");
        let mut still: Vec<f32> = q0.repeat(2);
        enc.encode(&stats, &mut still, &q0).unwrap();
        assert!(still.iter().all(|v| v.abs() < 1e-6), "{still:?}");
        let truth: Vec<f32> = q0.iter().zip(&offsets[0]).map(|(q, o)| q + o).collect();
        let mut v = truth.clone();
        enc.encode(&stats, &mut v, &q0).unwrap();
        assert!((v[0] - 1.0).abs() < 1e-5 && (v[6] - 1.0).abs() < 1e-4, "{v:?}");
        enc.decode(&stats, &mut v, &q0).unwrap();
        for (a, b) in v.iter().zip(&truth) {
            assert!((a - b).abs() < 1e-6);
        }
    }

    #[test]
    fn relative_gripper_chunks_keep_the_arm_absolute_and_round_trip() {
        let stats = stats();
        let q0 = [0.1, 0.5, -0.4, 0.0, 0.3, -0.2, 0.04];
        let offsets: Vec<[f32; 7]> = vec![[0.01, -0.02, 0.0, 0.0, 0.02, 0.1, 0.002]; 3];
        let enc = ActionEncoding::fit_relative_gripper(offsets.iter().map(|o| o.as_slice()));
        assert_eq!(enc, ActionEncoding::RelativeGripper { scale: 0.002 });
        assert_eq!(enc.name(), "relative_gripper");
        let truth: Vec<f32> = q0.iter().zip(&offsets[0]).map(|(q, o)| q + o).collect();
        let mut v = truth.clone();
        enc.encode(&stats, &mut v, &q0).unwrap();
        let mut arm = truth.clone();
        stats.normalize(Quantity::Actions, &mut arm).unwrap();
        assert_eq!(&v[..6], &arm[..6], "the arm is encoded as absolute");
        assert!((v[6] - 1.0).abs() < 1e-4, "the gripper relative: {}", v[6]);
        enc.decode(&stats, &mut v, &q0).unwrap();
        for (a, b) in v.iter().zip(&truth) {
            assert!((a - b).abs() < 1e-5, "{a} {b}");
        }
        let e = ActionEncoding::RelativeGripper { scale: 0.0 }.decode(&stats, &mut v, &q0).unwrap_err();
        assert!(e.to_string().contains("scale 6"), "{e}");
    }

    #[test]
    fn companded_gripper_chunks_round_trip_and_resolve_a_held_grip_finer() {
        let stats = stats();
        let q0 = [0.1, 0.5, -0.4, 0.0, 0.3, -0.2, 0.03];
        // Offsets as the simulator's: mostly held grips (0.1 mm), some grasp closings (40 mm).
        let mut offsets: Vec<[f32; 7]> = vec![[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0001]; 9];
        offsets.push([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -0.04]);
        let log = ActionEncoding::fit_relative_gripper_log(offsets.iter().map(|o| o.as_slice()), 5e-4);
        let lin = ActionEncoding::fit_relative_gripper(offsets.iter().map(|o| o.as_slice()));
        let ActionEncoding::RelativeGripperLog { knee, scale } = log else { panic!("{log:?}") };
        assert_eq!(knee, 5e-4);
        let want = ((9.0 * (0.2f64).ln_1p().powi(2) + (80.0f64).ln_1p().powi(2)) / 10.0).sqrt();
        assert!((f64::from(scale) - want).abs() < 1e-5, "{scale} vs {want}");
        assert_eq!(log.name(), "relative_gripper_log");
        for d in [-0.04f32, -0.003, -1e-4, 0.0, 2e-5, 1e-4, 0.002, 0.035] {
            let mut truth = q0.to_vec();
            truth[6] = q0[6] + d;
            let mut v = truth.clone();
            log.encode(&stats, &mut v, &q0).unwrap();
            let mut arm = truth.clone();
            stats.normalize(Quantity::Actions, &mut arm).unwrap();
            assert_eq!(&v[..6], &arm[..6], "the arm is encoded as absolute");
            assert_eq!(v[6].signum(), d.signum(), "{d}: the sign of the offset is kept");
            log.decode(&stats, &mut v, &q0).unwrap();
            assert!((v[6] - truth[6]).abs() < 1e-7 + 1e-5 * d.abs(), "{d}: {} vs {}", v[6], truth[6]);
        }
        // The same error in the encoded value moves a held grip far less than under the
        // linear scale (set by the closings' RMS), and a closing proportionally to its size.
        let opening = |enc: &ActionEncoding, y: f32| {
            let mut v = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, y];
            enc.decode(&stats, &mut v, &q0).unwrap();
            v[6] - q0[6]
        };
        let (held_log, held_lin) = (opening(&log, 0.02), opening(&lin, 0.02));
        assert!(held_log < held_lin / 3.0, "0.02 encoded: {held_log} m (log) vs {held_lin} m (linear)");
        let e = ActionEncoding::RelativeGripperLog { knee: 0.0, scale: 1.0 }.decode(&stats, &mut [0.0; 7], &q0);
        assert!(e.unwrap_err().to_string().contains("scale 6"));
    }

    #[test]
    fn bad_lengths_and_scales_are_named() {
        let stats = stats();
        let enc = ActionEncoding::Relative { scale: vec![1.0; 7] };
        let e = enc.encode(&stats, &mut [0.0; 6], &[0.0; 7]).unwrap_err().to_string();
        assert!(e.contains("action chunk") && e.contains('6'), "{e}");
        let e = enc.decode(&stats, &mut [0.0; 7], &[0.0; 6]).unwrap_err().to_string();
        assert!(e.contains("joint state"), "{e}");
        let bad = ActionEncoding::Relative { scale: vec![1.0, 1.0, 0.0, 1.0, 1.0, 1.0, 1.0] };
        let e = bad.decode(&stats, &mut [0.0; 7], &[0.0; 7]).unwrap_err().to_string();
        assert!(e.contains("scale 2"), "{e}");
    }

    #[test]
    fn the_encoding_round_trips_through_json_and_defaults_to_absolute() {
        let enc = ActionEncoding::Relative { scale: vec![0.5; 7] };
        let json = serde_json::to_value(&enc).unwrap();
        assert_eq!(json["kind"], "relative");
        assert_eq!(serde_json::from_value::<ActionEncoding>(json).unwrap(), enc);
        assert_eq!(ActionEncoding::default().name(), "absolute");
    }
}
