//! A synthetic Xense-like visuotactile sensor: the simulator's stand-in for the hardware,
//! behind the same [`TactileSource`] trait.
//!
//! The pad is a thin elastomer layer (33 x 19 mm, 35 x 20 nodes) on a rigid backing. Given the
//! contacting objects in the pad frame ([`Indenter`]) and their sliding since the last frame
//! ([`Slide`]), it computes per node the penetration, the normal pressure of the thin-layer
//! (Winkler) model, stick-slip shear capped by Coulomb friction, and the surface displacement;
//! sums them into the resultant wrench; and renders the rectified image from the deformed height
//! map. Formulas and parameter sources: [`mechanics`], [`optics`], `docs/sim.md`.
//!
//! ```
//! use tactile_io::synthetic::{Indenter, PadParams, Slide, SyntheticSensor};
//! use tactile_io::payload::Side;
//! let mut sensor = SyntheticSensor::new(Side::Left, PadParams::default(), Default::default(), (64, 112), 7);
//! let ball = Indenter::Sphere { center: [0.0, 0.0, 10.0 - 0.5], radius: 10.0 }; // 0.5 mm deep
//! let out = sensor.step(&[ball], Slide::default()).unwrap();
//! let k = PadParams::default().normal_stiffness();
//! let closed_form = std::f64::consts::PI * k * 10.0 * 0.5 * 0.5; // F = pi k R d^2
//! assert!((out.mechanics.wrench[2] - closed_form).abs() / closed_form < 0.05);
//! ```

pub mod indenter;
pub mod mechanics;
pub mod optics;

pub use indenter::Indenter;
pub use mechanics::{PadMechanics, PadState, Slide};
pub use optics::OpticsParams;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::payload::{GRID_COLS, GRID_ROWS, NodeField, PayloadError, RgbImage, SensorReading, Side, Timestamp, Wrench};
use crate::source::{TactileSource, TactileSourceError};

/// Mechanical parameters of the pad. Defaults: an Xense GS-PS class gel (its published 2-5 mm gel, silicone gels' 0.1-0.3 MPa; E, nu and h
/// inside the published ranges, friction an estimate).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct PadParams {
    /// Young's modulus, MPa (0.1-0.3 for silicone gels; default 0.2).
    pub e_mpa: f64,
    /// Poisson ratio (nearly incompressible: 0.48).
    pub nu: f64,
    /// Gel thickness, mm (2-5; default 3).
    pub thickness_mm: f64,
    /// Active area along the long side (rows), mm (33, est. from 623 mm^2).
    pub long_mm: f64,
    /// Active area along the short side (columns), mm (19).
    pub short_mm: f64,
    /// Coulomb friction coefficient between gel and object (est. 0.8 for silicone).
    pub friction: f64,
    /// Sub-samples per node side used to integrate pressure over a node's cell.
    pub subsamples: usize,
}

impl Default for PadParams {
    fn default() -> Self {
        Self { e_mpa: 0.2, nu: 0.48, thickness_mm: 3.0, long_mm: 33.0, short_mm: 19.0, friction: 0.8, subsamples: 8 }
    }
}

impl PadParams {
    /// Thin-layer normal stiffness per area `k = E / ((1 - nu^2) h)`, N/mm^3.
    pub fn normal_stiffness(&self) -> f64 {
        self.e_mpa / ((1.0 - self.nu * self.nu) * self.thickness_mm)
    }

    /// Thin-layer shear stiffness per area `k_t = E / (2 (1 + nu) h)`, N/mm^3.
    pub fn shear_stiffness(&self) -> f64 {
        self.e_mpa / (2.0 * (1.0 + self.nu) * self.thickness_mm)
    }

    /// Node pitch (along columns, along rows), mm.
    pub fn pitch_mm(&self) -> (f64, f64) {
        (self.short_mm / GRID_COLS as f64, self.long_mm / GRID_ROWS as f64)
    }

    /// Checks the parameters are physical.
    pub fn validate(&self) -> Result<(), PayloadError> {
        let ok = self.e_mpa > 0.0
            && (0.0..0.5).contains(&self.nu)
            && self.thickness_mm > 0.0
            && self.long_mm > 0.0
            && self.short_mm > 0.0
            && self.friction >= 0.0
            && self.subsamples >= 1;
        if ok {
            Ok(())
        } else {
            Err(PayloadError::Shape {
                what: "pad parameters",
                expected: "E > 0, 0 <= nu < 0.5, h > 0, pad size > 0, friction >= 0, subsamples >= 1".into(),
                got: format!("{self:?}"),
            })
        }
    }
}

/// What one step of the synthetic sensor produced.
#[derive(Clone, Debug, PartialEq)]
pub struct SyntheticFrame {
    /// The reading in payload form (what a hardware driver would deliver).
    pub reading: SensorReading,
    /// The mechanics behind it (f64 wrench, contact area, peak pressure, slipping nodes).
    pub mechanics: PadMechanics,
}

/// One synthetic sensor: pad mechanics, optics, noise, and the contact set by the simulator.
#[derive(Clone, Debug)]
pub struct SyntheticSensor {
    side: Side,
    name: String,
    pad: PadState,
    optics: OpticsParams,
    image_wh: (usize, usize),
    rng: ChaCha8Rng,
    /// Standard normals drawn once from the seed; each frame reads them from a random offset.
    noise: Vec<f32>,
    contact: (Vec<Indenter>, Slide),
}

/// Length of the per-sensor noise table (a power of two).
const NOISE_TABLE: usize = 1 << 16;

impl SyntheticSensor {
    /// A sensor on `side` rendering `image_wh` = (width, height) images; `seed` drives the noise.
    pub fn new(side: Side, pad: PadParams, optics: OpticsParams, image_wh: (u32, u32), seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ (side.index() as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15));
        let noise = if optics.noise_std > 0.0 { normal_table(&mut rng, NOISE_TABLE) } else { Vec::new() };
        Self {
            side,
            name: format!("synthetic-{}", side.name()),
            pad: PadState::new(pad),
            optics,
            image_wh: (image_wh.0.max(1) as usize, image_wh.1.max(1) as usize),
            rng,
            noise,
            contact: (Vec::new(), Slide::default()),
        }
    }

    /// The pad parameters.
    pub fn pad(&self) -> &PadParams {
        self.pad.params()
    }

    /// Sets the objects touching the pad and their slide since the last reading (used by
    /// [`TactileSource::next_reading`]).
    pub fn set_contact(&mut self, indenters: Vec<Indenter>, slide: Slide) {
        self.contact = (indenters, slide);
    }

    /// Advances the pad and renders one reading.
    ///
    /// # Errors
    /// [`TactileSourceError::InvalidFrame`] naming this sensor when the mechanics produced a
    /// non-finite force, flow or wrench (from a non-finite indenter or slide): the frame is
    /// refused, never replaced by zeros.
    pub fn step(&mut self, indenters: &[Indenter], slide: Slide) -> Result<SyntheticFrame, TactileSourceError> {
        self.check_contact(indenters, slide)?;
        let mechanics = self.pad.step(indenters, slide);
        let (w, h) = self.image_wh;
        let clean = optics::render_clean(self.pad.params(), &self.optics, indenters, w, h);
        self.frame_from(mechanics, &clean)
    }

    /// Steps this sensor and `other` for a symmetric grasp, where both pads touch the same
    /// contact (same objects in their own pad frames, same slide): the mechanics and the
    /// noiseless image are computed once, `other` takes over this pad's state, and each sensor
    /// adds its own noise. Equal to stepping both, at half the cost. Both must share pad, optics
    /// and image parameters; otherwise each is stepped on its own.
    pub fn step_symmetric(
        &mut self,
        other: &mut SyntheticSensor,
        indenters: &[Indenter],
        slide: Slide,
    ) -> Result<[SyntheticFrame; 2], TactileSourceError> {
        let same =
            self.pad.params() == other.pad.params() && self.optics == other.optics && self.image_wh == other.image_wh;
        if !same {
            return Ok([self.step(indenters, slide)?, other.step(indenters, slide)?]);
        }
        self.check_contact(indenters, slide)?;
        let mechanics = self.pad.step(indenters, slide);
        other.pad.clone_from(&self.pad);
        let (w, h) = self.image_wh;
        let clean = optics::render_clean(self.pad.params(), &self.optics, indenters, w, h);
        Ok([self.frame_from(mechanics.clone(), &clean)?, other.frame_from(mechanics, &clean)?])
    }

    /// Refuses a non-finite contact before it reaches the pad state: the mechanics' comparisons
    /// would read a NaN object as "no contact" and return zeros, silently.
    fn check_contact(&self, indenters: &[Indenter], slide: Slide) -> Result<(), TactileSourceError> {
        let invalid = |what, index, value: f64| TactileSourceError::InvalidFrame {
            sensor: self.name.clone(),
            source: PayloadError::NonFinite { what, index, value: value as f32 },
        };
        for ind in indenters {
            if let Some((i, v)) = ind.numbers().into_iter().enumerate().find(|(_, v)| !v.is_finite()) {
                return Err(invalid("synthetic contact: indenter", i, v));
            }
        }
        let s = [slide.dx_mm, slide.dy_mm, slide.dtheta_rad, slide.about_mm[0], slide.about_mm[1]];
        match s.iter().position(|v| !v.is_finite()) {
            Some(i) => Err(invalid("synthetic contact: slide (dx, dy, dtheta, about x, about y)", i, s[i])),
            None => Ok(()),
        }
    }

    /// The reading for `mechanics` and a noiseless image, with this sensor's noise.
    fn frame_from(&mut self, mechanics: PadMechanics, clean: &[f32]) -> Result<SyntheticFrame, TactileSourceError> {
        let (w, h) = self.image_wh;
        // Pixel noise: consecutive entries of the seeded normal table from a random offset (and a
        // random odd stride), so frames get different, reproducible noise at table-lookup cost.
        let (mut at, stride) = (self.rng.random::<u32>() as usize, (self.rng.random::<u32>() as usize) | 1);
        let table = &self.noise;
        let mut normal = || {
            at = at.wrapping_add(stride);
            table.get(at & (NOISE_TABLE - 1)).map_or(0.0, |&z| f64::from(z))
        };
        let pixels = optics::quantize(clean, self.optics.noise_std, &mut normal);
        let w6 = mechanics.wrench.map(|v| v as f32);
        // The model only produces finite values from finite inputs; a NaN pose surfaces here, as
        // an error naming the sensor and the field.
        let invalid = |source| TactileSourceError::InvalidFrame { sensor: self.name.clone(), source };
        let reading = SensorReading {
            image: RgbImage::new(w as u32, h as u32, pixels).map_err(invalid)?,
            force: NodeField::new("synthetic force", mechanics.force.clone()).map_err(invalid)?,
            flow: NodeField::new("synthetic flow", mechanics.flow.clone()).map_err(invalid)?,
            wrench: Wrench::new(w6).map_err(invalid)?,
        };
        Ok(SyntheticFrame { reading, mechanics })
    }
}

/// `n` standard normals (Box-Muller, both outputs used).
fn normal_table(rng: &mut ChaCha8Rng, n: usize) -> Vec<f32> {
    let mut out = Vec::with_capacity(n);
    while out.len() < n {
        let u1: f64 = rng.random::<f64>().max(f64::MIN_POSITIVE);
        let u2: f64 = rng.random::<f64>();
        let (s, c) = (std::f64::consts::TAU * u2).sin_cos();
        let r = (-2.0 * u1.ln()).sqrt();
        out.push((r * c) as f32);
        out.push((r * s) as f32);
    }
    out.truncate(n);
    out
}

impl TactileSource for SyntheticSensor {
    fn side(&self) -> Side {
        self.side
    }

    fn name(&self) -> &str {
        &self.name
    }

    fn next_reading(&mut self, now: Timestamp) -> Result<(Timestamp, SensorReading), TactileSourceError> {
        let (indenters, slide) = std::mem::take(&mut self.contact);
        let frame = self.step(&indenters, slide);
        // The objects stay where they are until the simulator moves them; the slide was consumed.
        self.contact = (indenters, Slide::default());
        Ok((now, frame?.reading))
    }
}
