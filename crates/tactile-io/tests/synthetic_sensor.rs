//! The synthetic pad against the closed forms of its thin-layer contact model, within 5% on the
//! 35 x 20 grid, plus friction, torque, symmetry, determinism and the no-contact frame.

use std::f64::consts::PI;

use tactile_io::payload::{GRID_COLS, GRID_ROWS, Side};
use tactile_io::source::TactileSource;
use tactile_io::synthetic::{Indenter, OpticsParams, PadParams, Slide, SyntheticSensor};

fn sensor(noise_std: f64, seed: u64) -> SyntheticSensor {
    SyntheticSensor::new(
        Side::Left,
        PadParams::default(),
        OpticsParams { noise_std, ..Default::default() },
        (64, 112),
        seed,
    )
}

fn rel(got: f64, want: f64) -> f64 {
    (got - want).abs() / want.abs()
}

#[test]
fn flat_punch_force_is_k_d_a() {
    let k = PadParams::default().normal_stiffness();
    let (side, d) = (6.0, 0.3);
    let punch = Indenter::Prism { center: [0.0, 0.0], half: [side / 2.0, side / 2.0], yaw: 0.0, bottom_z: -d };
    let m = sensor(0.0, 0).step(&[punch], Slide::default()).unwrap().mechanics;
    assert!(rel(m.wrench[2], k * d * side * side) < 0.05, "F {} vs {}", m.wrench[2], k * d * side * side);
    assert!(rel(m.contact_area_mm2, side * side) < 0.05, "area {}", m.contact_area_mm2);
    assert!(rel(m.peak_pressure_kpa, k * d * 1e3) < 0.01);
}

#[test]
fn sphere_contact_radius_and_force() {
    let k = PadParams::default().normal_stiffness();
    // The closed forms are the d << R (parabolic) limit: keep d / R <= 0.05.
    for (r, d) in [(10.0, 0.5), (6.0, 0.3), (12.5, 0.4)] {
        let ball = Indenter::Sphere { center: [0.0, 0.0, r - d], radius: r };
        let m = sensor(0.0, 0).step(&[ball], Slide::default()).unwrap().mechanics;
        let a = (2.0 * r * d).sqrt();
        assert!(
            rel(m.wrench[2], PI * k * r * d * d) < 0.05,
            "R {r} d {d}: F {} vs {}",
            m.wrench[2],
            PI * k * r * d * d
        );
        assert!(
            rel(m.contact_area_mm2, PI * a * a) < 0.05,
            "R {r} d {d}: area {} vs {}",
            m.contact_area_mm2,
            PI * a * a
        );
    }
}

#[test]
fn cylinder_across_the_pad() {
    // Axis along x (across the short side, 19 mm): F = k L (4/3) d sqrt(2 R d).
    let k = PadParams::default().normal_stiffness();
    let (r, d) = (4.0, 0.4);
    let pen = Indenter::Cylinder { point: [0.0, 0.0, r - d], axis_angle: 0.0, radius: r };
    let m = sensor(0.0, 0).step(&[pen], Slide::default()).unwrap().mechanics;
    let want = k * 19.0 * 4.0 / 3.0 * d * (2.0 * r * d).sqrt();
    assert!(rel(m.wrench[2], want) < 0.05, "F {} vs {want}", m.wrench[2]);
}

#[test]
fn shear_sticks_below_the_friction_cap_and_slips_above() {
    let p = PadParams::default();
    let punch = Indenter::Prism { center: [0.0, 0.0], half: [4.0, 4.0], yaw: 0.0, bottom_z: -0.4 };
    let mut s = sensor(0.0, 0);
    let pressed = s.step(&[punch], Slide::default()).unwrap().mechanics;
    let dx = 0.02;
    let m = s.step(&[punch], Slide { dx_mm: dx, ..Default::default() }).unwrap().mechanics;
    assert_eq!(m.n_slipping, 0);
    assert!(rel(m.wrench[0], p.shear_stiffness() * dx * pressed.contact_area_mm2) < 0.05, "Fx {}", m.wrench[0]);
    assert!(m.wrench[0].abs() < p.friction * m.wrench[2]);
    // A large slide saturates every node: the shear equals mu times the normal force.
    let m = s.step(&[punch], Slide { dx_mm: 5.0, ..Default::default() }).unwrap().mechanics;
    assert!(m.n_slipping > 0);
    assert!(rel(m.wrench[0], p.friction * m.wrench[2]) < 1e-9, "{} vs {}", m.wrench[0], p.friction * m.wrench[2]);
    // Lifting off releases the stick state: a new press starts with no shear.
    s.step(&[], Slide::default()).unwrap();
    let m = s.step(&[punch], Slide::default()).unwrap().mechanics;
    assert!(m.wrench[0].abs() < 1e-12);
}

#[test]
fn torque_of_an_off_centre_load_is_r_cross_f() {
    let (x, y) = (3.0, 5.0);
    let ball = Indenter::Sphere { center: [x, y, 8.0 - 0.5], radius: 8.0 };
    let m = sensor(0.0, 0).step(&[ball], Slide::default()).unwrap().mechanics;
    let fz = m.wrench[2];
    assert!(rel(m.wrench[3], y * 1e-3 * fz) < 0.02, "Tx {} vs {}", m.wrench[3], y * 1e-3 * fz);
    assert!(rel(m.wrench[4], -x * 1e-3 * fz) < 0.02, "Ty {} vs {}", m.wrench[4], -x * 1e-3 * fz);
    assert!(m.wrench[5].abs() < 1e-12);
}

#[test]
fn mirrored_contact_gives_mirrored_outputs() {
    let ball = Indenter::Sphere { center: [2.5, -4.0, 7.0 - 0.6], radius: 7.0 };
    let slide = Slide { dx_mm: 0.01, dy_mm: 0.02, ..Default::default() };
    let mut a = sensor(0.0, 0);
    let mut b = sensor(0.0, 0);
    a.step(&[ball], Slide::default()).unwrap();
    b.step(&[ball.mirrored_x()], Slide::default()).unwrap();
    let fa = a.step(&[ball], slide).unwrap();
    let fb = b.step(&[ball.mirrored_x()], Slide { dx_mm: -slide.dx_mm, ..slide }).unwrap();
    let (ma, mb) = (&fa.mechanics, &fb.mechanics);
    for r in 0..GRID_ROWS {
        for c in 0..GRID_COLS {
            let i = (r * GRID_COLS + c) * 3;
            let j = (r * GRID_COLS + (GRID_COLS - 1 - c)) * 3;
            for (arr, sign) in [(&ma.force, [-1.0f32, 1.0, 1.0]), (&ma.flow, [-1.0, 1.0, 1.0])] {
                let other = if std::ptr::eq(arr, &ma.force) { &mb.force } else { &mb.flow };
                for ch in 0..3 {
                    assert!((arr[i + ch] - sign[ch] * other[j + ch]).abs() < 1e-6, "node ({r},{c}) ch {ch}");
                }
            }
        }
    }
    assert!((ma.wrench[0] + mb.wrench[0]).abs() < 1e-9 && (ma.wrench[2] - mb.wrench[2]).abs() < 1e-9);
    // The three lights are symmetric under the mirror with the green and blue ones swapped, so
    // the light added to the (flat-gel) background is mirrored with G and B exchanged.
    let (ia, ib) = (fa.reading.image.data(), fb.reading.image.data());
    let bg = sensor(0.0, 0).step(&[], Slide::default()).unwrap().reading.image.data()[..3].to_vec();
    let lit = |img: &[u8], p: usize, ch: usize| i32::from(img[p + ch]) - i32::from(bg[ch]);
    let w = 64;
    let mut max_diff = 0i32;
    for r in 0..112 {
        for c in 0..w {
            let pa = (r * w + c) * 3;
            let pb = (r * w + (w - 1 - c)) * 3;
            for (cha, chb) in [(0, 0), (1, 2), (2, 1)] {
                max_diff = max_diff.max((lit(ia, pa, cha) - lit(ib, pb, chb)).abs());
            }
        }
    }
    // Rounding to 8 bits happens on both sides of the comparison: at most 2 levels apart.
    assert!(max_diff <= 2, "mirrored images differ by {max_diff} levels");
}

#[test]
fn deterministic_per_seed() {
    let ball = Indenter::Sphere { center: [0.0, 0.0, 9.5], radius: 10.0 };
    let a = sensor(2.0, 11).step(&[ball], Slide::default()).unwrap();
    let b = sensor(2.0, 11).step(&[ball], Slide::default()).unwrap();
    let c = sensor(2.0, 12).step(&[ball], Slide::default()).unwrap();
    assert_eq!(a, b);
    assert_ne!(a.reading.image, c.reading.image);
    assert_eq!(a.reading.force, c.reading.force);
}

#[test]
fn no_contact_is_the_background_with_zero_force() {
    let mut s = sensor(0.0, 0);
    let (_, reading) = s.next_reading(tactile_io::payload::Timestamp(5)).unwrap();
    assert!(reading.force.as_slice().iter().all(|&v| v == 0.0));
    assert!(reading.flow.as_slice().iter().all(|&v| v == 0.0));
    assert_eq!(reading.wrench.values(), [0.0; 6]);
    let px = &reading.image.data()[..3];
    assert!(reading.image.data().chunks(3).all(|p| p == px), "background is uniform");
    // A contact changes the image where the gel is deformed, and only there.
    let ball = Indenter::Sphere { center: [0.0, 0.0, 9.5], radius: 10.0 };
    s.set_contact(vec![ball], Slide::default());
    let (_, pressed) = s.next_reading(tactile_io::payload::Timestamp(6)).unwrap();
    let changed = pressed.image.data().chunks(3).filter(|p| *p != px).count();
    assert!(changed > 50 && changed < 64 * 112 / 2, "{changed} pixels changed");
    assert!(pressed.wrench.force_norm() > 0.1);
}

#[test]
fn a_symmetric_step_equals_stepping_both_pads() {
    let ball = Indenter::Sphere { center: [0.5, 1.0, 9.4], radius: 10.0 };
    let slide = Slide { dx_mm: 0.01, ..Default::default() };
    let mk = |side| SyntheticSensor::new(side, PadParams::default(), OpticsParams::default(), (64, 112), 9);
    let (mut a, mut b) = (mk(Side::Left), mk(Side::Right));
    let (mut c, mut d) = (mk(Side::Left), mk(Side::Right));
    for _ in 0..3 {
        let [x, y] = a.step_symmetric(&mut b, &[ball], slide).unwrap();
        let (u, v) = (c.step(&[ball], slide).unwrap(), d.step(&[ball], slide).unwrap());
        assert_eq!((x, y), (u, v));
    }
}

#[test]
fn a_non_finite_contact_is_refused_naming_the_sensor_and_the_pad_keeps_its_state() {
    use tactile_io::source::TactileSourceError;
    let ball = Indenter::Sphere { center: [0.0, 0.0, 8.0 - 0.5], radius: 8.0 };
    let mut s = sensor(0.0, 0);
    let before = s.step(&[ball], Slide::default()).unwrap().mechanics;
    // A NaN object would read as "no contact" (every comparison with NaN is false): zeros.
    let nan_ball = Indenter::Sphere { center: [f64::NAN, 0.0, 7.5], radius: 8.0 };
    let err = s.step(&[nan_ball], Slide::default()).unwrap_err();
    let msg = err.to_string();
    assert!(matches!(err, TactileSourceError::InvalidFrame { .. }), "{err:?}");
    assert!(msg.contains("synthetic-left") && msg.contains("indenter") && msg.contains("NaN"), "{msg}");
    let err = s.step(&[ball], Slide { dy_mm: f64::INFINITY, ..Default::default() }).unwrap_err().to_string();
    assert!(err.contains("slide") && err.contains("element 1"), "{err}");
    // Refused frames leave the pad as it was: the next valid press reads as before.
    let after = s.step(&[ball], Slide::default()).unwrap().mechanics;
    assert_eq!(before.wrench, after.wrench);
}
