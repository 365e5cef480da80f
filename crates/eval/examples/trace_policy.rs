//! Prints a learned policy's closed-loop trial every few frames, in the same columns as
//! `sim`'s `trace_trial` example prints the expert's (no safety layer: the raw policy):
//! `cargo run --release -p eval --example trace_policy -- runs/stage2/tacwam cherry 3 [n_action_steps] [framing] [fast|joint] [samples] [touch_delta_n]`.
//! A line per ten frames and one per chunk (marked `*`); `touch_delta_n` cuts a chunk as
//! `deploy::TouchReplan` does (after one action).

use deploy::{PolicyRuntime, RuntimeOptions};
use sim::env::{Env, EnvConfig};
use sim::tasks::TaskKind;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let usage =
        "usage: trace_policy <policy> <task> <seed> [n_action_steps] [framing] [fast|joint] [samples] [touch_delta_n]";
    let policy = args.get(1).ok_or(usage)?;
    let task: TaskKind = args.get(2).ok_or(usage)?.parse()?;
    let seed: u64 = args.get(3).ok_or(usage)?.parse()?;
    let n_steps: usize = args.get(4).map_or(Ok(8), |s| s.parse())?;
    let framing: sim::rig::Framing = args.get(5).map_or(Ok(Default::default()), |s| s.parse())?;
    // `joint`: sample every chunk with the joint sampler (video, tactile and actions denoised
    // together) instead of the action-only fast path.
    let predict_tactile = match args.get(6).map(String::as_str) {
        None | Some("fast") => false,
        Some("joint") => true,
        Some(other) => return Err(format!("sampler `{other}`: expected fast or joint ({usage})").into()),
    };
    let samples: usize = args.get(7).map_or(Ok(1), |s| s.parse())?;
    let touch = match args.get(8) {
        Some(s) => Some(deploy::TouchReplan { force_delta_n: s.parse()?, min_steps: 1 }),
        None => None,
    };
    let device = backend::cpu();
    let options = RuntimeOptions { predict_tactile, samples, ..RuntimeOptions::default() };
    let mut rt = PolicyRuntime::load(std::path::Path::new(policy), &device, options)?;
    let mut env = Env::new(task, EnvConfig { framing, ..EnvConfig::tiny() });
    let mut obs = env.reset(seed);
    rt.reset(task.prompt())?;
    println!("{:?}", env.trial().params);
    let mut queue = std::collections::VecDeque::new();
    let mut planned_from = deploy::control::sensor_forces(&obs);
    loop {
        let fired = touch.is_some_and(|t| t.fires(&planned_from, &deploy::control::sensor_forces(&obs)));
        let new_chunk = queue.is_empty() || fired;
        if new_chunk {
            queue.clear();
            let chunk = rt.infer(&obs, env.frame() as u64)?;
            queue.extend(chunk.actions.into_iter().take(n_steps));
            planned_from = deploy::control::sensor_forces(&obs);
        } else {
            rt.observe(&obs)?;
        }
        let a = queue.pop_front().ok_or("empty chunk")?;
        let r = env.step(&a)?;
        obs = r.obs;
        let s = &env.trial().state;
        let tcp = sim::piper::tcp_pose(&env.rig().arm.arm()).translation.vector;
        if env.frame().is_multiple_of(10) || r.done || new_chunk {
            println!(
                "{}f {:3} tcp ({:6.1} {:6.1} {:6.1}) open {:6.2} cmd {:6.2} grip {:6.3} N board {:5.2} N obj {:?} twirl {:.2} cov {:.2}",
                if new_chunk { "*" } else { " " },
                env.frame(),
                tcp.x,
                tcp.y,
                tcp.z,
                env.rig().opening_mm(),
                a.target()[6] * 1000.0,
                s.grip.force_n,
                s.board_force_n,
                s.object,
                s.twirl_rad,
                env.trial().wipe_coverage()
            );
        }
        if r.done {
            println!("outcome {:?}", r.outcome);
            break;
        }
    }
    Ok(())
}
