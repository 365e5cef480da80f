//! `cargo xtask sim-snapshot`: PNGs of the overhead view, the wrist view and the left tactile
//! image of a cherry grasp (the README's pictures).

use std::path::PathBuf;

use anyhow::Context;
use sim::demo_scene::cherry_grasp;
use sim::rig::Rig;
use sim::snapshot::save_png;
use tactile_io::payload::Side;
use tactile_io::synthetic::{OpticsParams, PadParams, Slide, SyntheticSensor};

#[derive(clap::Args)]
pub(crate) struct Args {
    /// Output folder.
    #[arg(long, default_value = "docs/images")]
    out: PathBuf,
    /// Camera resolution per view (square).
    #[arg(long, default_value_t = 224)]
    camera_px: u32,
    /// Overhead camera placement (wide, workspace); default: the simulator's.
    #[arg(long, default_value_t = sim::rig::Framing::default())]
    framing: sim::rig::Framing,
}

pub(crate) fn run(args: &Args) -> anyhow::Result<()> {
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let grasp = cherry_grasp()?;
    let overhead = Rig::overhead_camera_framed(args.framing, args.camera_px, args.camera_px).render(&grasp.scene);
    let wrist = grasp.rig.wrist_camera(args.camera_px, args.camera_px).render(&grasp.scene);
    let mut pad = SyntheticSensor::new(Side::Left, PadParams::default(), OpticsParams::default(), (128, 224), 0);
    let tactile = pad.step(&grasp.indenters[..1], Slide::default())?;
    for (name, img, scale) in
        [("overhead.png", &overhead, 1), ("wrist.png", &wrist, 1), ("tactile_left.png", &tactile.reading.image, 1)]
    {
        let path = args.out.join(name);
        save_png(&path, img, scale)?;
        println!("wrote {} ({} x {})", path.display(), img.width() * scale, img.height() * scale);
    }
    println!(
        "left pad: normal force {:.3} N, contact area {:.1} mm^2, peak pressure {:.1} kPa",
        tactile.mechanics.wrench[2], tactile.mechanics.contact_area_mm2, tactile.mechanics.peak_pressure_kpa
    );
    Ok(())
}
