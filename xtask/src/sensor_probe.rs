//! `cargo xtask sensor-probe`: one synthetic pad pressed at its centre, as one JSON object, so
//! anyone can check the contact model against its closed forms (see `docs/sim.md`).

use tactile_io::payload::Side;
use tactile_io::synthetic::{Indenter, OpticsParams, PadParams, Slide, SyntheticSensor};

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum Shape {
    /// A sphere of radius `--size-mm`.
    Sphere,
    /// A square flat punch of side `--size-mm`.
    Flat,
    /// A cylinder of radius `--size-mm`, its axis across the pad's short side.
    Cylinder,
}

#[derive(clap::Args)]
pub(crate) struct Args {
    /// Indenter shape.
    #[arg(long)]
    indenter: Shape,
    /// Sphere radius, flat-punch side, or cylinder radius, mm.
    #[arg(long)]
    size_mm: f64,
    /// Penetration depth, mm.
    #[arg(long)]
    depth_mm: f64,
    /// Tangential slide along the pad's short side after pressing, mm.
    #[arg(long, default_value_t = 0.0)]
    shear_mm: f64,
}

pub(crate) fn run(args: &Args) -> anyhow::Result<()> {
    anyhow::ensure!(args.size_mm.is_finite() && args.size_mm > 0.0, "--size-mm must be a positive number");
    anyhow::ensure!(args.depth_mm.is_finite() && args.depth_mm >= 0.0, "--depth-mm must be a non-negative number");
    anyhow::ensure!(args.shear_mm.is_finite(), "--shear-mm must be a number");
    let (s, d) = (args.size_mm, args.depth_mm);
    let indenter = match args.indenter {
        Shape::Sphere => Indenter::Sphere { center: [0.0, 0.0, s - d], radius: s },
        Shape::Flat => Indenter::Prism { center: [0.0, 0.0], half: [s / 2.0, s / 2.0], yaw: 0.0, bottom_z: -d },
        Shape::Cylinder => Indenter::Cylinder { point: [0.0, 0.0, s - d], axis_angle: 0.0, radius: s },
    };
    let params = PadParams::default();
    let optics = OpticsParams { noise_std: 0.0, ..Default::default() };
    let mut sensor = SyntheticSensor::new(Side::Left, params, optics, (64, 112), 0);
    let mut frame = sensor.step(&[indenter], Slide::default())?;
    if args.shear_mm != 0.0 {
        frame = sensor.step(&[indenter], Slide { dx_mm: args.shear_mm, ..Default::default() })?;
    }
    let m = &frame.mechanics;
    let out = serde_json::json!({
        "normal_force_n": m.wrench[2],
        "contact_area_mm2": m.contact_area_mm2,
        "peak_pressure_kpa": m.peak_pressure_kpa,
        "wrench": m.wrench,
        "slipping_nodes": m.n_slipping,
        "model": "thin elastic layer (Winkler), k = E / ((1 - nu^2) h); Coulomb-capped stick-slip shear",
        "params": {
            "e_mpa": params.e_mpa,
            "nu": params.nu,
            "thickness_mm": params.thickness_mm,
            "pad_mm": [params.long_mm, params.short_mm],
            "friction": params.friction,
        },
    });
    println!("{out}");
    Ok(())
}
