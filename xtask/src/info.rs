//! `cargo xtask info`: which device a run uses, proven with a small computation on it.

use backend::DeviceChoice;
use burn::tensor::{Distribution, Tensor};

#[derive(clap::Args)]
pub(crate) struct Args {
    /// Compute device: cpu (flex), wgpu (needs `--features gpu`), cuda (needs `--features cuda`).
    #[arg(long, default_value = "cpu")]
    device: DeviceChoice,
}

pub(crate) fn run(args: &Args) -> anyhow::Result<()> {
    for choice in DeviceChoice::ALL {
        println!("{choice:5} compiled: {}", if choice.is_compiled() { "yes" } else { "no" });
    }
    let device = args.device.device()?;
    let a = Tensor::<2>::random([256, 256], Distribution::Normal(0.0, 1.0), &device);
    let started = std::time::Instant::now();
    let b = a.clone().matmul(a.transpose());
    let trace: f32 = b.slice([0..256, 0..256]).sum().into_scalar();
    println!("device {} ({device:?}): 256x256 matmul ok in {:?} (sum {trace:.1})", args.device, started.elapsed());
    Ok(())
}
