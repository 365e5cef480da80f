//! Does a learned policy's first chunk depend on where the object is? From the home pose the
//! first chunk of a trial has only the cameras to tell placements apart, so for `K` seeds of
//! one task this prints the policy's first chunk (its last target, J1-J3 and the gripper) next
//! to the expert's own target at the same frame, and the chunk's change when only the cameras
//! are swapped for another seed's:
//! `cargo run --release -p eval --example vision_probe -- runs/stage2/tacwam chip 8 [framing]`.

use deploy::{PolicyRuntime, RuntimeOptions};
use sim::env::{Env, EnvConfig};
use sim::expert::{Policy, Scripted};
use sim::tasks::TaskKind;

/// First observations and the expert's targets from each.
type Starts = (Vec<tactile_io::payload::Observation>, Vec<Vec<[f32; 7]>>);

/// The first observation of seeds `0..k` of `task`, and the expert's targets over its first 64
/// frames from each.
fn expert_starts(task: TaskKind, config: EnvConfig, k: u64) -> Result<Starts, Box<dyn std::error::Error>> {
    let mut observations = Vec::new();
    let mut experts = Vec::new();
    for seed in 0..k {
        let mut env = Env::new(task, config);
        observations.push(env.reset(seed));
        let mut ctrl = Scripted::new(Policy::Expert, &env, seed);
        let mut targets = Vec::new();
        for _ in 0..64 {
            let a = ctrl.act(&env);
            targets.push(a.target());
            if env.step_headless(&a)?.is_some() {
                break;
            }
        }
        experts.push(targets);
    }
    Ok((observations, experts))
}

/// Per joint J1-J3 over the seeds, from the policy's and the expert's targets at the end of
/// each first chunk.
fn print_explained(chunks: &[Vec<[f32; 7]>], experts: &[Vec<[f32; 7]>], deg: f32) {
    // Over the seeds, per joint: the spread of the expert's targets, the policy's, and the share
    // of the expert's variance the policy's targets explain (1 - MSE / variance: 1 follows every
    // placement, 0 or less ignores them).
    // (policy, expert) target pairs at the chunk's end.
    type Ends = ([f32; 7], [f32; 7]);
    let ends: Vec<Ends> =
        chunks.iter().zip(experts).filter_map(|(c, e)| Some((*c.last()?, *e.get(c.len() - 1).or(e.last())?))).collect();
    let n = ends.len() as f32;
    for j in 0..3 {
        let mean = |f: &dyn Fn(&Ends) -> f32| ends.iter().map(f).sum::<f32>() / n;
        let (mp, mx) = (mean(&|e| e.0[j]), mean(&|e| e.1[j]));
        let var_x = mean(&|e| (e.1[j] - mx).powi(2));
        let var_p = mean(&|e| (e.0[j] - mp).powi(2));
        let mse = mean(&|e| (e.0[j] - e.1[j]).powi(2));
        let cov = mean(&|e| (e.0[j] - mp) * (e.1[j] - mx));
        println!(
            "J{}: expert std {:.3} deg, policy std {:.3} deg, correlation {:.3}, explained {:.3}",
            j + 1,
            var_x.sqrt() * deg,
            var_p.sqrt() * deg,
            cov / (var_x * var_p).sqrt().max(1e-12),
            1.0 - mse / var_x.max(1e-12)
        );
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let usage = "usage: vision_probe <policy> <task> <seeds> [framing]";
    let policy = args.get(1).ok_or(usage)?;
    let task: TaskKind = args.get(2).ok_or(usage)?.parse()?;
    let k: u64 = args.get(3).map_or(Ok(8), |s| s.parse())?;
    let framing: sim::rig::Framing = args.get(4).map_or(Ok(Default::default()), |s| s.parse())?;
    let device = backend::cpu();
    let mut rt = PolicyRuntime::load(std::path::Path::new(policy), &device, RuntimeOptions::default())?;
    let config = EnvConfig { framing, ..EnvConfig::tiny() };
    let (observations, experts) = expert_starts(task, config, k)?;
    // `VISION_PROBE_DUMP=FILE`: one CSV row per seed, the expert's target at the chunk's end
    // (J1-J3, rad) then the video anchor's values, for a linear probe of what the latent holds.
    if let Ok(path) = std::env::var("VISION_PROBE_DUMP") {
        let mut out = String::new();
        for (obs, e) in observations.iter().zip(&experts) {
            let x = e.get(31).or(e.last()).ok_or("no expert action")?;
            let a = rt.anchor_inputs(obs)?;
            let row: Vec<String> = x[..3].iter().chain(&a.video).map(|v| v.to_string()).collect();
            out.push_str(&row.join(","));
            out.push('\n');
            rt.reset(task.prompt())?;
        }
        std::fs::write(&path, out)?;
    }
    let mut chunks = Vec::new();
    for obs in &observations {
        rt.reset(task.prompt())?;
        let c = rt.infer(obs, 0)?;
        chunks.push(c.actions.iter().map(|a| a.target()).collect::<Vec<_>>());
    }
    let deg = 180.0 / std::f32::consts::PI;
    println!(
        "seed | policy J1 J2 J3 (deg) grip (mm) | expert J1 J2 J3 grip | swap cameras with seed 0: max |dJ| (deg)"
    );
    for (i, (c, e)) in chunks.iter().zip(&experts).enumerate() {
        let p = c.last().ok_or("empty chunk")?;
        let x = e.get(c.len() - 1).or(e.last()).ok_or("no expert action")?;
        // The observation of seed i with the cameras of seed 0.
        let mut swapped = observations[i].clone();
        swapped.cameras = observations[0].cameras.clone();
        rt.reset(task.prompt())?;
        let s = rt.infer(&swapped, 0)?;
        let dmax = s
            .actions
            .iter()
            .zip(c)
            .flat_map(|(a, b)| (0..6).map(move |j| (a.target()[j] - b[j]).abs() * deg))
            .fold(0.0, f32::max);
        println!(
            "{i:4} | {:7.2} {:7.2} {:7.2} {:6.2} | {:7.2} {:7.2} {:7.2} {:6.2} | {dmax:.3}",
            p[0] * deg,
            p[1] * deg,
            p[2] * deg,
            p[6] * 1000.0,
            x[0] * deg,
            x[1] * deg,
            x[2] * deg,
            x[6] * 1000.0
        );
    }
    print_explained(&chunks, &experts, deg);
    // The route's sensitivity: seed 0 with black cameras, and with uniform noise in place of
    // both images.
    let base = &chunks[0];
    let change = |rt: &mut PolicyRuntime,
                  cameras: tactile_io::payload::CameraFrame|
     -> Result<f32, Box<dyn std::error::Error>> {
        let mut obs = observations[0].clone();
        obs.cameras = cameras;
        rt.reset(task.prompt())?;
        let c = rt.infer(&obs, 0)?;
        Ok(c.actions
            .iter()
            .zip(base)
            .flat_map(|(a, b)| (0..6).map(move |j| (a.target()[j] - b[j]).abs() * deg))
            .fold(0.0, f32::max))
    };
    let (o, w) = (&observations[0].cameras.overhead, &observations[0].cameras.wrist);
    let black = tactile_io::payload::CameraFrame {
        overhead: tactile_io::payload::RgbImage::filled(o.width(), o.height(), [0, 0, 0])?,
        wrist: tactile_io::payload::RgbImage::filled(w.width(), w.height(), [0, 0, 0])?,
    };
    let mut state = 0x2545_f491_4f6c_dd1d_u64;
    let mut noise = |img: &tactile_io::payload::RgbImage| {
        let n = (img.width() * img.height() * 3) as usize;
        let data = (0..n)
            .map(|_| {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                (state >> 56) as u8
            })
            .collect();
        tactile_io::payload::RgbImage::new(img.width(), img.height(), data)
    };
    let noisy = tactile_io::payload::CameraFrame { overhead: noise(o)?, wrist: noise(w)? };
    println!("seed 0, black cameras: max |dJ| {:.3} deg", change(&mut rt, black)?);
    println!("seed 0, noise cameras: max |dJ| {:.3} deg", change(&mut rt, noisy)?);
    Ok(())
}
