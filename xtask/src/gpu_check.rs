//! `cargo xtask gpu-check --device cuda|wgpu`: one command for a machine with a GPU. It runs the
//! FastWAM parity fixture on the device, then times the generator (TacWAM's tri-modal MoT, AGT
//! attention, with touch) at each preset: one training step (forward, the three flow losses,
//! backward, global-norm clip, AdamW) and one 20-step action-only chunk (prefill and fast path,
//! batch 1), and prints one JSON line with the timings, the device memory its allocator holds,
//! and the parity errors. A preset that fails (out of memory, say) is reported with its error and
//! the others still run.
//!
//! Runs on `--device cpu` too (`--presets tiny` is what the test of this command runs).

use std::panic::AssertUnwindSafe;
use std::time::Instant;

use agt_mask::Variant;
use anyhow::Context;
use backend::DeviceChoice;
use burn::module::Module;
use burn::optim::GradientsParams;
use burn::tensor::{Device, Distribution, Tensor};
use losses::flow::{FlowMatching, add_noise, velocity_target};
use losses::objective::{action_flow_loss, tactile_flow_loss, video_flow_loss};
use mot_generator::config::MotConfig;
use mot_generator::model::{JointInput, Mixing, MotModel};
use mot_generator::sampler::{ActionQuery, sample_actions};
use serde_json::{Value, json};
use trainer::precision::{Precision, grads_to_f32, replica, to_f32};

#[derive(clap::Args)]
pub(crate) struct Args {
    /// Compute device: cuda (`--features cuda`), wgpu (`--features gpu`) or cpu.
    #[arg(long, default_value = "cuda")]
    device: DeviceChoice,
    /// Generator presets to time, comma-separated: tiny, small (hidden 1024 / 512, 12 layers,
    /// 371 M parameters), paper (hidden 3072 / 1024, 30 layers, 7.0 B).
    #[arg(long, default_value = "tiny,small,paper")]
    presets: String,
    /// Compute precision of the timed steps: f32, bf16 (bf16 forward and backward, f32 master
    /// weights, as training does) or auto (bf16 where the device computes it, not on the CPU).
    #[arg(long, default_value = "auto")]
    precision: String,
    /// Training batch of every preset (default: 8 for tiny and small, 1 for paper).
    #[arg(long)]
    batch: Option<usize>,
    /// Timed repetitions of each measurement after one warm-up; the median is reported.
    #[arg(long, default_value_t = 5)]
    repeats: usize,
    /// Skip the parity fixture.
    #[arg(long)]
    no_parity: bool,
}

pub(crate) fn run(args: &Args) -> anyhow::Result<()> {
    println!("{}", report(args)?);
    Ok(())
}

/// The JSON line `run` prints.
fn report(args: &Args) -> anyhow::Result<Value> {
    let device = args.device.device()?;
    let precision = Precision::resolve(&args.precision, &device)?;
    let parity = if args.no_parity { Value::Null } else { parity(&device)? };
    let mut presets = Vec::new();
    for name in args.presets.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        let cfg = MotConfig::preset(name)
            .with_context(|| format!("--presets: `{name}` is not a generator preset (tiny, small, paper)"))?;
        let batch = args.batch.unwrap_or(if name == "paper" { 1 } else { 8 });
        anyhow::ensure!(batch > 0 && args.repeats > 0, "--batch and --repeats must be at least 1");
        // A preset the device cannot hold panics inside the backend: report it, go on.
        let timed =
            std::panic::catch_unwind(AssertUnwindSafe(|| time_preset(cfg, name, batch, precision, &device, args)));
        presets.push(match timed {
            Ok(Ok(v)) => v,
            Ok(Err(e)) => json!({ "preset": name, "batch": batch, "error": format!("{e:#}") }),
            Err(panic) => json!({ "preset": name, "batch": batch, "error": panic_text(panic.as_ref()) }),
        });
        device.memory_cleanup();
    }
    Ok(json!({
        "device": args.device.to_string(),
        "precision": precision.to_string(),
        "parity": parity,
        "presets": presets,
    }))
}

fn panic_text(panic: &(dyn std::any::Any + Send)) -> String {
    let text = panic.downcast_ref::<String>().cloned().or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()));
    format!("panicked: {}", text.unwrap_or_else(|| "(no message)".into()))
}

/// The parity fixture on `device`: every output's max abs difference, and how many exceed
/// their tolerance.
fn parity(device: &Device) -> anyhow::Result<Value> {
    let dir = crate::workspace_root().join("fixtures/fastwam-parity");
    let read = |f: &str| std::fs::read(dir.join(f)).with_context(|| dir.join(f).display().to_string());
    let results = mot_generator::parity::check(&read("weights.safetensors")?, &read("case.safetensors")?, device)?;
    let failed = results.iter().filter(|r| !r.passes()).count();
    let worst = results.iter().max_by(|a, b| (a.max_abs / a.tolerance).total_cmp(&(b.max_abs / b.tolerance)));
    let outputs: serde_json::Map<String, Value> = results.iter().map(|r| (r.name.clone(), json!(r.max_abs))).collect();
    Ok(json!({
        "outputs": results.len(),
        "failed": failed,
        "worst": worst.map(|w| json!({ "name": w.name, "max_abs": w.max_abs, "tolerance": w.tolerance })),
        "max_abs": outputs,
    }))
}

/// Random generator inputs at batch `b`: the video latents of a 64 x 128 camera pair at `tiny`
/// (9 x 4 x 8), of a 224 x 448 pair otherwise (9 x 14 x 28).
fn input(cfg: &MotConfig, preset: &str, b: usize, device: &Device) -> JointInput {
    JointInput::random(cfg, b, 9, if preset == "tiny" { [4, 8] } else { [14, 28] }, device)
}

/// Median of `repeats` runs of `f` after one warm-up, ms; `f` must wait for the device.
fn median_ms(repeats: usize, mut f: impl FnMut() -> anyhow::Result<()>) -> anyhow::Result<f64> {
    f()?;
    let mut ms = Vec::with_capacity(repeats);
    for _ in 0..repeats {
        let t0 = Instant::now();
        f()?;
        ms.push(t0.elapsed().as_secs_f64() * 1e3);
    }
    ms.sort_by(f64::total_cmp);
    Ok(ms[ms.len() / 2])
}

fn time_preset(
    cfg: MotConfig,
    name: &str,
    batch: usize,
    precision: Precision,
    device: &Device,
    args: &Args,
) -> anyhow::Result<Value> {
    let mixing = Mixing::new(Variant::Agt);
    let mut reserved = 0u64;
    let mut note_memory = |d: &Device| {
        if let Some(u) = d.memory_pool_usage() {
            reserved = reserved.max(u.bytes_reserved);
        }
    };

    // The action chunk: 20 flow steps through the anchors' prefill, batch 1, on the plain device.
    let model = MotModel::new(cfg, device);
    let params = model.num_params();
    let model = if precision.is_mixed() { replica(&model, precision) } else { model };
    let x = input(&cfg, name, 1, device);
    let query = ActionQuery::anchors_of(&x);
    let schedule = FlowMatching::default().inference_schedule(20);
    let chunk_ms = median_ms(args.repeats, || {
        let actions = sample_actions(&model, query.clone(), &schedule, mixing)?;
        actions.into_data();
        Ok(())
    })?;
    note_memory(device);
    drop((model, x, query));

    // One training step on f32 master weights (a bf16 replica computes forward and backward).
    let ad = device.clone().autodiff();
    let mut model = MotModel::new(cfg, &ad);
    let mut optim = trainer::optim::OptimConfig::paper().adamw();
    let xb = input(&cfg, name, batch, &ad);
    let fm = FlowMatching::default();
    let w = Tensor::<1>::from_floats(fm.weights(&vec![500.0; batch]).as_slice(), &ad);
    let sigma = Tensor::<1>::from_floats(vec![0.5f32; batch].as_slice(), &ad);
    let mut loss_value = f32::NAN;
    let step_ms = median_ms(args.repeats, || {
        let compute = if precision.is_mixed() { replica(&model, precision) } else { model.clone() };
        let mut y = xb.clone();
        let eps_a = Tensor::<3>::random(y.action.dims(), Distribution::Normal(0.0, 1.0), &ad);
        let target_a = velocity_target(y.action.clone(), eps_a.clone());
        y.action = add_noise(y.action.clone(), eps_a, sigma.clone());
        let target_v = velocity_target(y.video.clone(), Tensor::zeros(y.video.dims(), &ad));
        let out = compute.forward(y.clone(), mixing)?;
        let mut loss = video_flow_loss(to_f32(out.video), target_v, w.clone())
            + action_flow_loss(to_f32(out.action), target_a, w.clone(), None);
        if let (Some(p), Some(t)) = (out.tactile, y.tactile) {
            loss = loss + tactile_flow_loss(to_f32(p), t, w.clone());
        }
        let mut grads = GradientsParams::from_grads(loss.backward(), &compute);
        if precision.is_mixed() {
            grads_to_f32(&compute, &mut grads);
        }
        trainer::optim::clip_global_norm(&model, &mut grads, 1.0);
        model = optim.step(1e-5, model.clone(), grads);
        // Waits for the device: the step's loss, then every queued update.
        loss_value = loss.into_scalar::<f32>();
        ad.sync().map_err(|e| anyhow::anyhow!("device sync: {e:?}"))?;
        Ok(())
    })?;
    note_memory(device);
    anyhow::ensure!(loss_value.is_finite(), "{name}: the training loss is {loss_value}");
    Ok(json!({
        "preset": name,
        "parameters": params,
        "batch": batch,
        "train_step_ms": step_ms,
        "train_samples_per_s": batch as f64 * 1e3 / step_ms,
        "action_chunk_ms": chunk_ms,
        "device_reserved_bytes": (reserved > 0).then_some(reserved),
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn on_the_cpu_the_parity_passes_and_tiny_is_timed() {
        let args = Args {
            device: DeviceChoice::Cpu,
            presets: "tiny".into(),
            precision: "f32".into(),
            batch: Some(2),
            repeats: 1,
            no_parity: false,
        };
        let r = report(&args).unwrap();
        assert_eq!(r["parity"]["failed"], 0, "{r}");
        assert!(r["parity"]["outputs"].as_u64().unwrap() > 0);
        let tiny = &r["presets"][0];
        assert_eq!(tiny["preset"], "tiny");
        assert!(tiny["error"].is_null(), "{tiny}");
        assert_eq!(
            tiny["parameters"].as_u64().unwrap() as usize,
            MotModel::new(MotConfig::tiny(), &Device::flex()).num_params()
        );
        for k in ["train_step_ms", "action_chunk_ms"] {
            assert!(tiny[k].as_f64().unwrap() > 0.0, "{k}: {tiny}");
        }
    }

    #[test]
    fn an_unknown_preset_is_named() {
        let args = Args {
            device: DeviceChoice::Cpu,
            presets: "huge".into(),
            precision: "f32".into(),
            batch: None,
            repeats: 1,
            no_parity: true,
        };
        let e = report(&args).unwrap_err().to_string();
        assert!(e.contains("`huge`"), "{e}");
    }
}
