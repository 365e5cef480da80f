//! Open-loop check of a trained policy on a recorded episode: feed the episode's observations
//! to the runtime, infer a chunk every 32 frames, and compare it with the actions the
//! demonstrator took (per joint, in physical units). A policy that tracks its training data
//! shows small errors here; a mismatch between training and deployment features shows large
//! ones.
//!
//! `cargo run --release -p deploy --example replay_check -- runs/stage2/tacwam runs/demos/chip_00000.mcap`

use std::path::PathBuf;

use deploy::{PolicyRuntime, RuntimeOptions};
use tactile_io::episode::{EpisodeReader, SyncConfig};
use tactile_io::payload::Observation;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let policy = PathBuf::from(args.next().ok_or("usage: replay_check <policy> <episode.mcap>")?);
    let episode = PathBuf::from(args.next().ok_or("usage: replay_check <policy> <episode.mcap>")?);
    let device = backend::cpu();
    let mut rt = PolicyRuntime::load(&policy, &device, RuntimeOptions::default())?;
    let reader = EpisodeReader::open(&episode)?;
    rt.reset(&reader.index().meta.prompt)?;
    let frames: Vec<_> = reader.frames(SyncConfig::default())?.collect::<Result<_, _>>()?;
    println!(
        "{} on {} ({} frames): max |error| per joint over each chunk",
        rt.variant(),
        episode.display(),
        frames.len()
    );
    println!("t0    J1..J6 (deg)                                   gripper (mm)");
    for (t, f) in frames.iter().enumerate() {
        let obs = Observation {
            time: f.time,
            cameras: f.cameras.clone(),
            tactile: f.tactile.clone(),
            joints: f.joints,
            contact: false,
        };
        rt.observe(&obs)?;
        if t % 32 != 0 {
            continue;
        }
        let chunk = rt.infer(&obs, t as u64)?;
        let mut err = [0f32; 7];
        for (k, a) in chunk.actions.iter().enumerate() {
            let Some(truth) = frames.get(t + k) else { break };
            for (j, (p, q)) in a.target().iter().zip(truth.action.target()).enumerate() {
                err[j] = err[j].max((p - q).abs());
            }
        }
        let deg: Vec<String> = err[..6].iter().map(|e| format!("{:6.2}", e.to_degrees())).collect();
        println!("{t:<5} {}   {:6.2}", deg.join(" "), err[6] * 1000.0);
    }
    Ok(())
}
