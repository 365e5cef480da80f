//! Prints a trial's state every few frames: `cargo run -p sim --example trace_trial -- chip 3 expert`;
//! a fourth and fifth argument perturb the executed actions as `gen-demos --noise N --detour R`
//! does (`-- chip 2005 observable 1 0.06`).

use sim::env::{Env, EnvConfig};
use sim::expert::{Policy, Scripted};
use sim::tasks::TaskKind;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let task: TaskKind = args.get(1).map_or("chip", String::as_str).parse().expect("task");
    let seed: u64 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(0);
    let policy: Policy = args.get(3).map_or("expert", String::as_str).parse().expect("policy");
    let arg = |i: usize| args.get(i).map_or(0.0, |s| s.parse::<f64>().expect("noise and detour: numbers"));
    let noise = sim::trial::ActionNoise::scaled(arg(4)).with_detour(arg(5));
    let mut env = Env::new(task, EnvConfig::tiny());
    env.reset(seed);
    let mut ctrl = Scripted::new(policy, &env, seed);
    let mut perturbation = sim::trial::Perturbation::new(task, seed, noise);
    println!("{:?}", env.trial().params);
    loop {
        let a = perturbation.apply(ctrl.act(&env), env.frame()).expect("finite actions");
        let done = env.step_headless(&a).expect("step");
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
            break;
        }
    }
}
