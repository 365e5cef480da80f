//! Prints a trial's state every few frames: `cargo run -p sim --example trace_trial -- chip 3 expert`;
//! a fourth and fifth argument perturb the executed actions as `gen-demos --noise N --detour R`
//! does (`-- chip 2005 observable 1 0.06`).

use sim::env::{Env, EnvConfig};
use sim::expert::{Policy, Scripted};
use sim::tasks::TaskKind;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let usage = "usage: trace_trial [task] [seed] [policy] [noise] [detour]";
    let task: TaskKind = args.get(1).map_or("chip", String::as_str).parse()?;
    let seed: u64 = args.get(2).map_or(Ok(0), |s| s.parse()).map_err(|e| format!("seed: {e} ({usage})"))?;
    let policy: Policy = args.get(3).map_or("expert", String::as_str).parse()?;
    let arg = |i: usize, what: &str| -> Result<f64, String> {
        args.get(i).map_or(Ok(0.0), |s| s.parse::<f64>().map_err(|e| format!("{what} {s:?}: {e} ({usage})")))
    };
    let noise = sim::trial::ActionNoise::scaled(arg(4, "noise")?).with_detour(arg(5, "detour")?);
    let mut env = Env::new(task, EnvConfig::tiny());
    env.reset(seed);
    let mut ctrl = Scripted::new(policy, &env, seed);
    let mut perturbation = sim::trial::Perturbation::new(task, seed, noise);
    println!("{:?}", env.trial().params);
    loop {
        let a = perturbation.apply(ctrl.act(&env), env.frame())?;
        let done = env.step_headless(&a)?;
        let s = &env.trial().state;
        let tcp = sim::piper::tcp_pose(&env.rig().arm.arm()).translation.vector;
        if env.frame().is_multiple_of(10) || done.is_some() || s.grip.force_n > 0.0 {
            println!(
                "f {:3} tcp ({:6.1} {:6.1} {:6.1}) open {:6.2} grip {:6.3} N board {:5.2} N obj {:?} twirl {:.2} cov {:.2}",
                env.frame(),
                tcp.x,
                tcp.y,
                tcp.z,
                env.rig().opening_mm(),
                s.grip.force_n,
                s.board_force_n,
                s.object,
                s.twirl_rad,
                env.trial().wipe_coverage()
            );
        }
        if let Some(o) = done {
            println!("outcome {o:?}");
            return Ok(());
        }
    }
}
