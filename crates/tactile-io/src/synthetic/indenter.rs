//! Contacting object geometry in the pad frame, as the lowest object point above each surface
//! point: `x` along the pad's short side (columns), `y` along its long side (rows), `z` the
//! outward surface normal, origin at the centre of the undeformed surface, millimetres.

/// One contacting object, described in the pad frame (mm).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Indenter {
    /// A sphere (a cherry, a ball probe).
    Sphere {
        /// Centre.
        center: [f64; 3],
        /// Radius.
        radius: f64,
    },
    /// A rectangular flat face parallel to the pad (a box, a square flat punch).
    Prism {
        /// Centre of the face in the pad plane.
        center: [f64; 2],
        /// Half extents along its own axes.
        half: [f64; 2],
        /// Rotation of its axes about the pad normal, rad.
        yaw: f64,
        /// Height of the face: negative = pressed into the pad.
        bottom_z: f64,
    },
    /// A circular flat face parallel to the pad (a thin disc, a chip lying flat).
    Disc {
        /// Centre in the pad plane.
        center: [f64; 2],
        /// Radius.
        radius: f64,
        /// Height of the face.
        bottom_z: f64,
    },
    /// A cylinder lying on the pad, its axis parallel to the surface (a pen).
    Cylinder {
        /// A point on the axis (its `z` is the axis height).
        point: [f64; 3],
        /// Direction of the axis in the pad plane, rad from the `x` axis.
        axis_angle: f64,
        /// Radius.
        radius: f64,
    },
    /// An unbounded flat face parallel to the pad (a whiteboard, a table).
    FlatFace {
        /// Height of the face.
        bottom_z: f64,
    },
}

impl Indenter {
    /// Every number that defines the object (centre, extents, angles, heights).
    pub fn numbers(&self) -> Vec<f64> {
        match *self {
            Indenter::Sphere { center, radius } => vec![center[0], center[1], center[2], radius],
            Indenter::Prism { center, half, yaw, bottom_z } => {
                vec![center[0], center[1], half[0], half[1], yaw, bottom_z]
            }
            Indenter::Disc { center, radius, bottom_z } => vec![center[0], center[1], radius, bottom_z],
            Indenter::Cylinder { point, axis_angle, radius } => vec![point[0], point[1], point[2], axis_angle, radius],
            Indenter::FlatFace { bottom_z } => vec![bottom_z],
        }
    }

    /// The lowest point of the object on the surface normal line through `(x, y)`, or `None` if
    /// the line misses it.
    pub fn z_low(&self, x: f64, y: f64) -> Option<f64> {
        match *self {
            Indenter::Sphere { center, radius } => {
                let rho2 = (x - center[0]).powi(2) + (y - center[1]).powi(2);
                (rho2 < radius * radius).then(|| center[2] - (radius * radius - rho2).sqrt())
            }
            Indenter::Prism { center, half, yaw, bottom_z } => {
                let (s, c) = if yaw == 0.0 { (0.0, 1.0) } else { yaw.sin_cos() };
                let (dx, dy) = (x - center[0], y - center[1]);
                let (u, v) = (c * dx + s * dy, -s * dx + c * dy);
                (u.abs() <= half[0] && v.abs() <= half[1]).then_some(bottom_z)
            }
            Indenter::Disc { center, radius, bottom_z } => {
                let rho2 = (x - center[0]).powi(2) + (y - center[1]).powi(2);
                (rho2 <= radius * radius).then_some(bottom_z)
            }
            Indenter::Cylinder { point, axis_angle, radius } => {
                let (s, c) = if axis_angle == 0.0 { (0.0, 1.0) } else { axis_angle.sin_cos() };
                // Distance from the axis, measured in the pad plane perpendicular to it.
                let perp = -s * (x - point[0]) + c * (y - point[1]);
                (perp.abs() < radius).then(|| point[2] - (radius * radius - perp * perp).sqrt())
            }
            Indenter::FlatFace { bottom_z } => Some(bottom_z),
        }
    }

    /// A box `[x_min, x_max, y_min, y_max]` in the pad plane outside which this object cannot
    /// penetrate the surface, or `None` if it penetrates nowhere. Unbounded shapes give infinite
    /// bounds.
    pub fn footprint(&self) -> Option<[f64; 4]> {
        const ALL: [f64; 4] = [f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY];
        match *self {
            Indenter::Sphere { center, radius } => (center[2] < radius).then(|| {
                let r = if center[2] > 0.0 { (radius * radius - center[2] * center[2]).sqrt() } else { radius };
                [center[0] - r, center[0] + r, center[1] - r, center[1] + r]
            }),
            Indenter::Prism { center, half, yaw, bottom_z } => (bottom_z < 0.0).then(|| {
                // The rotated rectangle's exact axis-aligned box.
                let (s, c) = yaw.sin_cos();
                let hx = c.abs() * half[0] + s.abs() * half[1];
                let hy = s.abs() * half[0] + c.abs() * half[1];
                [center[0] - hx, center[0] + hx, center[1] - hy, center[1] + hy]
            }),
            Indenter::Disc { center, radius, bottom_z } => (bottom_z < 0.0)
                .then(|| [center[0] - radius, center[0] + radius, center[1] - radius, center[1] + radius]),
            Indenter::Cylinder { point, axis_angle, radius } => (point[2] < radius).then(|| {
                // Half-width of the band the cylinder presses, perpendicular to its axis.
                let w = if point[2] > 0.0 { (radius * radius - point[2] * point[2]).sqrt() } else { radius };
                if axis_angle == 0.0 { [f64::NEG_INFINITY, f64::INFINITY, point[1] - w, point[1] + w] } else { ALL }
            }),
            Indenter::FlatFace { bottom_z } => (bottom_z < 0.0).then_some(ALL),
        }
    }

    /// Penetration into the undeformed surface at `(x, y)` (mm, >= 0).
    pub fn penetration(&self, x: f64, y: f64) -> f64 {
        self.z_low(x, y).map_or(0.0, |z| (-z).max(0.0))
    }

    /// The same object mirrored across the pad's `x = 0` plane (for symmetry checks).
    pub fn mirrored_x(&self) -> Self {
        match *self {
            Indenter::Sphere { center, radius } => {
                Indenter::Sphere { center: [-center[0], center[1], center[2]], radius }
            }
            Indenter::Prism { center, half, yaw, bottom_z } => {
                Indenter::Prism { center: [-center[0], center[1]], half, yaw: -yaw, bottom_z }
            }
            Indenter::Disc { center, radius, bottom_z } => {
                Indenter::Disc { center: [-center[0], center[1]], radius, bottom_z }
            }
            Indenter::Cylinder { point, axis_angle, radius } => Indenter::Cylinder {
                point: [-point[0], point[1], point[2]],
                axis_angle: std::f64::consts::PI - axis_angle,
                radius,
            },
            Indenter::FlatFace { bottom_z } => Indenter::FlatFace { bottom_z },
        }
    }
}
