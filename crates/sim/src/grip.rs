//! The grasp contact model shared by the tasks: how much a closing gripper compresses the pads
//! and the object, and with what force.
//!
//! Both pads and the object are springs in series: the opening deficit (object width minus
//! opening) is taken up by the two pads' penetration `d` and the object's own compression
//! `F / k_obj`: `deficit = 2 d + F / k_obj`, with the pad force `F(d)` from the thin-layer
//! closed forms of `tactile_io::synthetic` (flat patch `k A d`, sphere `pi k R d^2`, `n`
//! cylinders across the pad `n (4/3) k L d sqrt(2 R d)`). Solved by bisection.

use tactile_io::synthetic::{Indenter, PadParams};

/// How an object touches each pad.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum PadContact {
    /// A flat face of area `area_mm2`, centred on the pad, `half` its half extents (x, y).
    Flat {
        /// Half extents on the pad, mm.
        half: [f64; 2],
    },
    /// A sphere of radius `r_mm` centred on the pad.
    Sphere {
        /// Radius, mm.
        r_mm: f64,
    },
    /// `n` parallel cylinders of radius `r_mm` lying across the pad's short side, `pitch_mm` apart.
    Cylinders {
        /// Radius, mm.
        r_mm: f64,
        /// How many.
        n: usize,
        /// Centre-to-centre distance, mm.
        pitch_mm: f64,
    },
}

impl PadContact {
    /// Pad force at penetration `d` (closed form), N.
    pub fn force(&self, pad: &PadParams, d: f64) -> f64 {
        let k = pad.normal_stiffness();
        let d = d.max(0.0);
        match *self {
            PadContact::Flat { half } => k * 4.0 * half[0] * half[1] * d,
            PadContact::Sphere { r_mm } => std::f64::consts::PI * k * r_mm * d * d,
            PadContact::Cylinders { r_mm, n, .. } => {
                n as f64 * (4.0 / 3.0) * k * pad.short_mm * d * (2.0 * r_mm * d).sqrt()
            }
        }
    }

    /// The contact as indenters in the pad frame at penetration `d` (none when `d <= 0`).
    pub fn indenters(&self, d: f64) -> Vec<Indenter> {
        if d <= 0.0 {
            return Vec::new();
        }
        match *self {
            PadContact::Flat { half } => vec![Indenter::Prism { center: [0.0, 0.0], half, yaw: 0.0, bottom_z: -d }],
            PadContact::Sphere { r_mm } => vec![Indenter::Sphere { center: [0.0, 0.0, r_mm - d], radius: r_mm }],
            PadContact::Cylinders { r_mm, n, pitch_mm } => (0..n)
                .map(|i| {
                    let y = (i as f64 - (n as f64 - 1.0) / 2.0) * pitch_mm;
                    Indenter::Cylinder { point: [0.0, y, r_mm - d], axis_angle: 0.0, radius: r_mm }
                })
                .collect(),
        }
    }
}

/// Result of closing on an object.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Grip {
    /// Normal force on each pad, N.
    pub force_n: f64,
    /// Penetration of each pad, mm.
    pub pad_depth_mm: f64,
}

/// Solves the series-spring grasp for an opening deficit (mm) and object stiffness (N/mm).
pub fn solve(contact: &PadContact, pad: &PadParams, k_obj: f64, deficit_mm: f64) -> Grip {
    if deficit_mm <= 0.0 {
        return Grip { force_n: 0.0, pad_depth_mm: 0.0 };
    }
    let (mut lo, mut hi) = (0.0, deficit_mm / 2.0);
    for _ in 0..60 {
        let d = 0.5 * (lo + hi);
        let g = 2.0 * d + contact.force(pad, d) / k_obj - deficit_mm;
        if g > 0.0 {
            hi = d;
        } else {
            lo = d;
        }
    }
    let d = 0.5 * (lo + hi);
    Grip { force_n: contact.force(pad, d), pad_depth_mm: d }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn series_springs_share_the_deficit() {
        let pad = PadParams::default();
        let c = PadContact::Flat { half: [9.5, 8.0] };
        let g = solve(&c, &pad, 40.0, 0.3);
        assert!((2.0 * g.pad_depth_mm + g.force_n / 40.0 - 0.3).abs() < 1e-9);
        assert!((g.force_n - c.force(&pad, g.pad_depth_mm)).abs() < 1e-12);
        // A rigid object: the pads take everything.
        let g = solve(&PadContact::Sphere { r_mm: 10.0 }, &pad, 1e12, 1.0);
        assert!((g.pad_depth_mm - 0.5).abs() < 1e-6);
        assert_eq!(solve(&c, &pad, 40.0, -1.0).force_n, 0.0);
    }
}
