//! Contact mechanics of the elastomer pad on the 35 x 20 node grid: a thin elastic layer
//! (Winkler foundation) for normal pressure, stick-slip shear with a Coulomb cap, and a
//! stylized surface-displacement field.
//!
//! - Normal: pressure `p = k d` with `k = E / ((1 - nu^2) h)` (thin layer bonded to a rigid
//!   backing; penetration `d`). Each node integrates `p` over its cell with `S x S` sub-samples,
//!   so edges of a contact patch are resolved below the node pitch.
//! - Shear: every node in contact carries an elastic tangential displacement `e` that follows
//!   the object's sliding motion while it sticks; the traction is `k_t e` per area with the
//!   layer's shear stiffness `k_t = G / h = E / (2 (1 + nu) h)`, capped at `mu p` (Coulomb).
//!   Past the cap the node slips: `e` is shortened to the cap. Nodes that leave contact forget `e`.
//! - Surface displacement (mesh flow): inside the contact the surface follows the object
//!   (`-d`); around it the gel sags smoothly: the normal displacement is the larger of `d` and `d`
//!   blurred by a Gaussian of width `h / 2`, and the tangential displacement is `e` blurred the
//!   same way. This stands in for Boussinesq/Cerruti spreading at a fraction of the cost.

use super::PadParams;
use super::indenter::Indenter;
use crate::payload::{GRID_COLS, GRID_LEN, GRID_ROWS};

/// Rigid sliding of the object relative to the pad since the previous step (pad frame).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Slide {
    /// Translation along `x`, mm.
    pub dx_mm: f64,
    /// Translation along `y`, mm.
    pub dy_mm: f64,
    /// Rotation about the pad normal, rad.
    pub dtheta_rad: f64,
    /// Centre of that rotation in the pad plane, mm.
    pub about_mm: [f64; 2],
}

/// The mechanical outputs of one step.
#[derive(Clone, Debug, PartialEq)]
pub struct PadMechanics {
    /// Force per node `(fx, fy, fz)` N exerted by the object on the pad; `fz` > 0 presses in.
    pub force: Vec<f32>,
    /// Surface displacement per node `(u_x, u_y, -depth)`, mm.
    pub flow: Vec<f32>,
    /// `[Fx, Fy, Fz, Tx, Ty, Tz]`, N and N*m about the pad origin.
    pub wrench: [f64; 6],
    /// Area in contact, mm^2.
    pub contact_area_mm2: f64,
    /// Largest node pressure, kPa.
    pub peak_pressure_kpa: f64,
    /// Nodes that slipped in this step.
    pub n_slipping: usize,
}

/// Centre of node (`row`, `col`) in the pad frame, mm.
pub fn node_xy(params: &PadParams, row: usize, col: usize) -> (f64, f64) {
    let (px, py) = params.pitch_mm();
    ((col as f64 + 0.5) * px - params.short_mm / 2.0, (row as f64 + 0.5) * py - params.long_mm / 2.0)
}

/// The resultant wrench about the pad's origin of per-node forces (N): `[Fx, Fy, Fz]` and the
/// torques `[Tx, Ty, Tz]` in N*m of each node's force at its position on the pad
/// ([`node_xy`]), the pad's normal along z.
pub fn resultant(params: &PadParams, force: impl Fn(usize) -> [f64; 3]) -> [f64; 6] {
    let mut wrench = [0.0f64; 6];
    for r in 0..GRID_ROWS {
        for c in 0..GRID_COLS {
            let f = force(r * GRID_COLS + c);
            let (x, y) = node_xy(params, r, c);
            let (xm, ym) = (x * 1e-3, y * 1e-3);
            wrench[0] += f[0];
            wrench[1] += f[1];
            wrench[2] += f[2];
            wrench[3] += ym * f[2];
            wrench[4] += -xm * f[2];
            wrench[5] += xm * f[1] - ym * f[0];
        }
    }
    wrench
}

/// Stateful pad mechanics (the stick state of the shear springs).
#[derive(Clone, Debug)]
pub struct PadState {
    params: PadParams,
    /// Elastic tangential displacement per node, mm (x, y).
    stick: Vec<[f64; 2]>,
}

/// Penetration of the deepest of several objects.
pub(crate) fn depth(indenters: &[Indenter], x: f64, y: f64) -> f64 {
    indenters.iter().map(|i| i.penetration(x, y)).fold(0.0, f64::max)
}

/// The union of the objects' footprints (`None`: nothing touches the pad).
pub(crate) fn footprint(indenters: &[Indenter]) -> Option<[f64; 4]> {
    indenters
        .iter()
        .filter_map(Indenter::footprint)
        .reduce(|a, b| [a[0].min(b[0]), a[1].max(b[1]), a[2].min(b[2]), a[3].max(b[3])])
}

impl PadState {
    /// A pad at rest.
    pub fn new(params: PadParams) -> Self {
        Self { params, stick: vec![[0.0; 2]; GRID_ROWS * GRID_COLS] }
    }

    /// The parameters.
    pub fn params(&self) -> &PadParams {
        &self.params
    }

    /// Forget all stick state (a fresh contact).
    pub fn reset(&mut self) {
        self.stick.iter_mut().for_each(|e| *e = [0.0; 2]);
    }

    /// Advances one step with the objects at their current poses and their slide since the last step.
    pub fn step(&mut self, indenters: &[Indenter], slide: Slide) -> PadMechanics {
        let p = self.params;
        let (px, py) = p.pitch_mm();
        let s = p.subsamples.max(1);
        let sub_area = px * py / (s * s) as f64;
        let k = p.normal_stiffness();
        let kt = p.shear_stiffness();
        let n_nodes = GRID_ROWS * GRID_COLS;
        let mut mean_depth = vec![0.0f64; n_nodes];
        let mut fz = vec![0.0f64; n_nodes];
        let mut node_area = vec![0.0f64; n_nodes];
        let mut area = 0.0;
        let bounds = footprint(indenters);
        for r in 0..GRID_ROWS {
            for c in 0..GRID_COLS {
                let (x0, y0) = node_xy(&p, r, c);
                // Cells entirely outside every footprint have no contact: skip their sub-samples.
                let touches = bounds.is_some_and(|b| {
                    x0 + px / 2.0 >= b[0] && x0 - px / 2.0 <= b[1] && y0 + py / 2.0 >= b[2] && y0 - py / 2.0 <= b[3]
                });
                if !touches {
                    continue;
                }
                let mut sum = 0.0;
                let mut n_in = 0.0;
                // Fast path: with one object, a cell whose corners and centre share one depth lies
                // inside a flat, convex face (prism, disc, flat face): integrate it exactly
                // without sub-samples. (Curved shapes never give five equal depths.)
                let corners = [(-0.5, -0.5), (0.5, -0.5), (-0.5, 0.5), (0.5, 0.5), (0.0, 0.0)]
                    .map(|(a, b)| depth(indenters, x0 + a * px, y0 + b * py));
                if indenters.len() == 1 && corners[0] > 0.0 && corners.iter().all(|&d| d == corners[0]) {
                    let n = r * GRID_COLS + c;
                    let count = (s * s) as f64;
                    area += count * sub_area;
                    mean_depth[n] = corners[0];
                    fz[n] = k * corners[0] * count * sub_area;
                    node_area[n] = count * sub_area;
                    continue;
                }
                for i in 0..s {
                    for j in 0..s {
                        let x = x0 + ((j as f64 + 0.5) / s as f64 - 0.5) * px;
                        let y = y0 + ((i as f64 + 0.5) / s as f64 - 0.5) * py;
                        let d = depth(indenters, x, y);
                        if d > 0.0 {
                            area += sub_area;
                            n_in += 1.0;
                            sum += d;
                        }
                    }
                }
                let n = r * GRID_COLS + c;
                mean_depth[n] = sum / (s * s) as f64;
                fz[n] = k * sum * sub_area;
                node_area[n] = n_in * sub_area;
            }
        }
        // Shear: stick springs follow the slide over each node's area in contact, capped by friction.
        let mut shear = vec![[0.0f64; 2]; n_nodes];
        let mut n_slipping = 0;
        let (sin_t, cos_t) = slide.dtheta_rad.sin_cos();
        for r in 0..GRID_ROWS {
            for c in 0..GRID_COLS {
                let n = r * GRID_COLS + c;
                if fz[n] <= 0.0 {
                    self.stick[n] = [0.0; 2];
                    continue;
                }
                let (x, y) = node_xy(&p, r, c);
                let (rx, ry) = (x - slide.about_mm[0], y - slide.about_mm[1]);
                let du = [slide.dx_mm + cos_t * rx - sin_t * ry - rx, slide.dy_mm + sin_t * rx + cos_t * ry - ry];
                let e = &mut self.stick[n];
                e[0] += du[0];
                e[1] += du[1];
                let t = kt * node_area[n] * (e[0] * e[0] + e[1] * e[1]).sqrt();
                let cap = p.friction * fz[n];
                if t > cap {
                    let scale = cap / t;
                    e[0] *= scale;
                    e[1] *= scale;
                    n_slipping += 1;
                }
                shear[n] = [kt * node_area[n] * e[0], kt * node_area[n] * e[1]];
            }
        }
        // Surface displacement: follow the object inside the contact, sag smoothly around it.
        let sigma_nodes = [0.5 * p.thickness_mm / px, 0.5 * p.thickness_mm / py];
        let blur = |v: &[f64]| super::optics::blur(v, GRID_COLS, GRID_ROWS, sigma_nodes);
        let sag = blur(&mean_depth);
        let ux = blur(&self.stick.iter().map(|e| e[0]).collect::<Vec<_>>());
        let uy = blur(&self.stick.iter().map(|e| e[1]).collect::<Vec<_>>());

        let mut force = vec![0.0f32; GRID_LEN];
        let mut flow = vec![0.0f32; GRID_LEN];
        let mut peak = 0.0f64;
        for r in 0..GRID_ROWS {
            for c in 0..GRID_COLS {
                let n = r * GRID_COLS + c;
                let f = [shear[n][0], shear[n][1], fz[n]];
                force[3 * n..3 * n + 3].copy_from_slice(&[f[0] as f32, f[1] as f32, f[2] as f32]);
                let depth = mean_depth[n].max(sag[n]);
                flow[3 * n..3 * n + 3].copy_from_slice(&[ux[n] as f32, uy[n] as f32, -depth as f32]);
                peak = peak.max(k * mean_depth[n] * 1e3);
            }
        }
        let wrench = resultant(&p, |n| [shear[n][0], shear[n][1], fz[n]]);
        PadMechanics { force, flow, wrench, contact_area_mm2: area, peak_pressure_kpa: peak, n_slipping }
    }
}
