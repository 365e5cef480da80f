//! Writes the overhead and wrist views at the start of each task, in both overhead framings, as
//! PNGs: `cargo run --release -p sim --example framing -- OUT_DIR [camera_px] [seed]`.

use sim::env::{Env, EnvConfig};
use sim::rig::Framing;
use sim::snapshot::save_png;
use sim::tasks::TaskKind;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let out = std::path::PathBuf::from(args.next().ok_or("usage: framing OUT_DIR [camera_px] [seed]")?);
    let px: u32 = args.next().map_or(Ok(64), |s| s.parse())?;
    let seed: u64 = args.next().map_or(Ok(0), |s| s.parse())?;
    std::fs::create_dir_all(&out)?;
    for framing in [Framing::Wide, Framing::Workspace] {
        for task in TaskKind::ALL {
            let mut env = Env::new(task, EnvConfig { camera_px: px, framing, ..EnvConfig::tiny() });
            let obs = env.reset(seed);
            let scale = (224 / px).max(1);
            save_png(
                out.join(format!("{}_{}_overhead.png", framing.name(), task.name())),
                &obs.cameras.overhead,
                scale,
            )?;
            save_png(out.join(format!("{}_{}_wrist.png", framing.name(), task.name())), &obs.cameras.wrist, scale)?;
        }
    }
    println!("wrote {}", out.display());
    Ok(())
}
