//! The rectified tactile image, rendered from the deformed height map with the three-light
//! Phong model of visuotactile simulators (TACTO, Taxim): smooth the depth map (the gel blurs),
//! take normals `n = normalize(-dh/dx, -dh/dy, 1)`, shade
//! `I = ka bg + sum_l colour_l (kd max(0, n.L_l) + ks (R_l.V)^alpha)` with three coloured
//! lights 120 degrees apart, add Gaussian pixel noise.

use super::PadParams;
use super::indenter::Indenter;
use super::mechanics::{depth, footprint};

/// Shading constants (ka 0.8, kd 0.5, ks 0.15, alpha 5, the Phong shading of TACTO and Taxim).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OpticsParams {
    /// Ambient weight.
    pub ka: f64,
    /// Diffuse weight.
    pub kd: f64,
    /// Specular weight.
    pub ks: f64,
    /// Specular exponent.
    pub alpha: f64,
    /// Elevation of the three lights above the gel plane, rad.
    pub light_elevation_rad: f64,
    /// Light colours (RGB, 0..1), at azimuths 90, 210, 330 degrees.
    pub light_colours: [[f64; 3]; 3],
    /// Flat-gel base colour (RGB, 0..1).
    pub background: [f64; 3],
    /// Gel blur (std of the Gaussian applied to the depth map), mm.
    pub blur_mm: f64,
    /// Std of the pixel noise, in 8-bit levels (0 = none).
    pub noise_std: f64,
}

impl Default for OpticsParams {
    fn default() -> Self {
        Self {
            ka: 0.8,
            kd: 0.5,
            ks: 0.15,
            alpha: 5.0,
            light_elevation_rad: 25f64.to_radians(),
            light_colours: [[0.55, 0.12, 0.12], [0.12, 0.55, 0.12], [0.12, 0.12, 0.55]],
            background: [0.45, 0.45, 0.5],
            blur_mm: 0.6,
            noise_std: 1.0,
        }
    }
}

/// Renders `width x height` RGB intensities on the 0..255 scale, without noise (rows along the
/// pad's long side, like the node grid).
pub(crate) fn render_clean(
    pad: &PadParams,
    optics: &OpticsParams,
    indenters: &[Indenter],
    width: usize,
    height: usize,
) -> Vec<f32> {
    let (mm_x, mm_y) = (pad.short_mm / width as f64, pad.long_mm / height as f64);
    let mut h = vec![0.0f64; width * height];
    let mut any = false;
    if let Some(b) = footprint(indenters) {
        for r in 0..height {
            let y = (r as f64 + 0.5) * mm_y - pad.long_mm / 2.0;
            if y < b[2] || y > b[3] {
                continue;
            }
            for c in 0..width {
                let x = (c as f64 + 0.5) * mm_x - pad.short_mm / 2.0;
                if x < b[0] || x > b[1] {
                    continue;
                }
                let d = depth(indenters, x, y);
                any |= d > 0.0;
                h[r * width + c] = -d;
            }
        }
    }
    if any {
        h = blur(&h, width, height, [optics.blur_mm / mm_x, optics.blur_mm / mm_y]);
    }
    let lights: Vec<[f64; 3]> = (0..3)
        .map(|i| {
            let az = (90.0 + 120.0 * i as f64).to_radians();
            let el = optics.light_elevation_rad;
            [el.cos() * az.cos(), el.cos() * az.sin(), el.sin()]
        })
        .collect();
    let flat = shade(optics, &lights, [0.0, 0.0, 1.0]);
    // Rows whose height map and both neighbours are flat shade flat: skip their gradients.
    let flat_row: Vec<bool> = (0..height).map(|r| h[r * width..(r + 1) * width].iter().all(|&x| x == 0.0)).collect();
    let mut out = Vec::with_capacity(width * height * 3);
    for r in 0..height {
        let row_flat = flat_row[r] && flat_row[r.saturating_sub(1)] && flat_row[(r + 1).min(height - 1)];
        for c in 0..width {
            let rgb = if any && !row_flat {
                let at = |rr: usize, cc: usize| h[rr.min(height - 1) * width + cc.min(width - 1)];
                let (cl, cr) = (c.saturating_sub(1), c + 1);
                let (ru, rd) = (r.saturating_sub(1), r + 1);
                let dhdx = (at(r, cr) - at(r, cl)) / (((cr.min(width - 1) - cl) as f64).max(1.0) * mm_x);
                let dhdy = (at(rd, c) - at(ru, c)) / (((rd.min(height - 1) - ru) as f64).max(1.0) * mm_y);
                if dhdx == 0.0 && dhdy == 0.0 {
                    flat // undeformed (or uniformly pressed) gel: the precomputed flat shade
                } else {
                    let norm = (dhdx * dhdx + dhdy * dhdy + 1.0).sqrt();
                    shade(optics, &lights, [-dhdx / norm, -dhdy / norm, 1.0 / norm])
                }
            } else {
                flat
            };
            out.extend(rgb.map(|v| (v * 255.0) as f32));
        }
    }
    out
}

/// 8-bit pixels from a clean render (0..255 scale) plus Gaussian noise of `noise_std` levels;
/// `noise` draws one standard normal per call.
pub(crate) fn quantize(clean: &[f32], noise_std: f64, noise: &mut impl FnMut() -> f64) -> Vec<u8> {
    clean
        .iter()
        .map(|&v| {
            let n = if noise_std > 0.0 { noise_std * noise() } else { 0.0 };
            // Clamped to [0, 255] first, so adding 0.5 and truncating rounds half up like `round`.
            ((f64::from(v) + n).clamp(0.0, 255.0) + 0.5) as u8
        })
        .collect()
}

/// `x^alpha`, by repeated multiplication when `alpha` is a small integer (5 by default).
fn spec_pow(x: f64, alpha: f64) -> f64 {
    if alpha.fract() == 0.0 && (0.0..=16.0).contains(&alpha) { x.powi(alpha as i32) } else { x.powf(alpha) }
}

fn shade(o: &OpticsParams, lights: &[[f64; 3]], n: [f64; 3]) -> [f64; 3] {
    let mut rgb = [o.ka * o.background[0], o.ka * o.background[1], o.ka * o.background[2]];
    for (l, colour) in lights.iter().zip(&o.light_colours) {
        let ndl = n[0] * l[0] + n[1] * l[1] + n[2] * l[2];
        let diffuse = o.kd * ndl.max(0.0);
        // Reflection of the light about the normal, seen from straight above (V = z).
        let rz = 2.0 * ndl * n[2] - l[2];
        let spec = if ndl > 0.0 { o.ks * spec_pow(rz.max(0.0), o.alpha) } else { 0.0 };
        for ch in 0..3 {
            rgb[ch] += colour[ch] * (diffuse + spec);
        }
    }
    rgb
}

/// Separable Gaussian blur of a row-major `w x h` field with edge clamping; `sigma` in cells (x, y).
pub(crate) fn blur(v: &[f64], w: usize, h: usize, sigma: [f64; 2]) -> Vec<f64> {
    let kernel = |s: f64| -> Vec<f64> {
        let radius = (3.0 * s).ceil().max(1.0) as i64;
        let k: Vec<f64> = (-radius..=radius).map(|i| (-((i * i) as f64) / (2.0 * s * s)).exp()).collect();
        let sum: f64 = k.iter().sum();
        k.into_iter().map(|x| x / sum).collect()
    };
    let (kx, ky) = (kernel(sigma[0].max(1e-3)), kernel(sigma[1].max(1e-3)));
    let (rx, ry) = ((kx.len() / 2) as i64, (ky.len() / 2) as i64);
    let mut tmp = vec![0.0; v.len()];
    // Rows that are all zero stay zero through the horizontal pass; the vertical pass skips output
    // rows whose whole kernel window is such rows. (A contact rarely covers every row.)
    let zero_row: Vec<bool> = (0..h).map(|r| v[r * w..(r + 1) * w].iter().all(|&x| x == 0.0)).collect();
    for r in 0..h {
        if zero_row[r] {
            continue;
        }
        let row = &v[r * w..(r + 1) * w];
        for c in 0..w {
            let mut acc = 0.0;
            for (i, k) in kx.iter().enumerate() {
                acc += k * row[(c as i64 + i as i64 - rx).clamp(0, w as i64 - 1) as usize];
            }
            tmp[r * w + c] = acc;
        }
    }
    let mut out = vec![0.0; v.len()];
    for r in 0..h {
        let (lo, hi) = ((r as i64 - ry).max(0) as usize, ((r as i64 + ry) as usize).min(h - 1));
        if zero_row[lo..=hi].iter().all(|&z| z) {
            continue;
        }
        for (i, k) in ky.iter().enumerate() {
            let rr = (r as i64 + i as i64 - ry).clamp(0, h as i64 - 1) as usize;
            let src = &tmp[rr * w..(rr + 1) * w];
            for (o, s) in out[r * w..(r + 1) * w].iter_mut().zip(src) {
                *o += k * s;
            }
        }
    }
    out
}
