//! The tokenizer's weights under RDP's state-dict names: the keys and shapes RDP's `VAE` has, a
//! round trip into a fresh tokenizer, PyTorch's GRU equations on the exported tensors giving
//! the decoder's output, and refusals that name the key.

use burn::tensor::{Device, Distribution, Tensor};
use rdp::{NamedTensor, RdpConfig};

static RNG: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn tokenizer(seed: u64) -> (rdp::Tokenizer, Device) {
    let device = backend::cpu();
    let _g = RNG.lock().unwrap_or_else(|p| p.into_inner());
    device.seed(seed);
    (RdpConfig::cpu(7, 30, 1, 37).tokenizer.init(&device).unwrap(), device)
}

fn host(t: Tensor<3>) -> Vec<f32> {
    t.into_data().convert::<f32>().try_into_vec::<f32>().unwrap()
}

#[test]
fn the_keys_and_shapes_are_rdps() {
    let (at, _) = tokenizer(1);
    let got: Vec<(String, Vec<usize>)> =
        at.reference_tensors().unwrap().into_iter().map(|t| (t.name, t.shape)).collect();
    let want: Vec<(&str, Vec<usize>)> = vec![
        ("encoder.encoder.0.weight", vec![32, 7, 5]),
        ("encoder.encoder.0.bias", vec![32]),
        ("encoder.encoder.2.weight", vec![8, 32, 5]),
        ("encoder.encoder.2.bias", vec![8]),
        ("decoder.rnn.weight_ih_l0", vec![96, 94]),
        ("decoder.rnn.weight_hh_l0", vec![96, 32]),
        ("decoder.rnn.bias_ih_l0", vec![96]),
        ("decoder.rnn.bias_hh_l0", vec![96]),
        ("decoder.fc.weight", vec![7, 32]),
        ("decoder.fc.bias", vec![7]),
        ("quant.weight", vec![32, 8, 1]),
        ("quant.bias", vec![32]),
        ("post_quant.weight", vec![8, 16, 1]),
        ("post_quant.bias", vec![8]),
    ];
    assert_eq!(got, want.into_iter().map(|(n, s)| (n.to_string(), s)).collect::<Vec<_>>());
}

#[test]
fn weights_round_trip_and_the_gru_follows_pytorchs_equations() {
    let (a, device) = tokenizer(2);
    let (b, _) = tokenizer(3);
    let tensors = a.reference_tensors().unwrap();
    let b = b.load_reference(&tensors).unwrap();
    let code = Tensor::<2>::random([2, 64], Distribution::Normal(0.0, 1.0), &device);
    let tac = Tensor::<3>::random([2, 5, 30], Distribution::Normal(0.0, 1.0), &device);
    let ya = host(a.decode(code.clone(), tac.clone()));
    assert_eq!(ya, host(b.decode(code.clone(), tac.clone())), "the loaded tokenizer decodes the same");
    // PyTorch's GRU (gates r, z, n stacked in that order), then the linear layer, on the host.
    let get = |n: &str| tensors.iter().find(|t| t.name == n).unwrap().values.clone();
    let (wih, whh, bih, bhh) = (
        get("decoder.rnn.weight_ih_l0"),
        get("decoder.rnn.weight_hh_l0"),
        get("decoder.rnn.bias_ih_l0"),
        get("decoder.rnn.bias_hh_l0"),
    );
    let (fcw, fcb) = (get("decoder.fc.weight"), get("decoder.fc.bias"));
    let codes = code.into_data().convert::<f32>().try_into_vec::<f32>().unwrap();
    let tacs = host(tac);
    let hdim = 32;
    let sig = |x: f32| 1.0 / (1.0 + (-x).exp());
    let mut want = Vec::new();
    for s in 0..2 {
        let mut h = vec![0.0f32; hdim];
        for t in 0..5 {
            let x: Vec<f32> = codes[s * 64..(s + 1) * 64]
                .iter()
                .chain(&tacs[(s * 5 + t) * 30..(s * 5 + t + 1) * 30])
                .copied()
                .collect();
            let gi = |row: usize| bih[row] + (0..94).map(|i| wih[row * 94 + i] * x[i]).sum::<f32>();
            let gh = |row: usize| bhh[row] + (0..hdim).map(|i| whh[row * hdim + i] * h[i]).sum::<f32>();
            let next: Vec<f32> = (0..hdim)
                .map(|j| {
                    let r = sig(gi(j) + gh(j));
                    let z = sig(gi(hdim + j) + gh(hdim + j));
                    let n = (gi(2 * hdim + j) + r * gh(2 * hdim + j)).tanh();
                    (1.0 - z) * n + z * h[j]
                })
                .collect();
            h = next;
            want.extend((0..7).map(|o| fcb[o] + (0..hdim).map(|i| fcw[o * hdim + i] * h[i]).sum::<f32>()));
        }
    }
    let worst = ya.iter().zip(&want).map(|(p, q)| (p - q).abs()).fold(0.0, f32::max);
    assert!(worst < 1e-5, "burn's decoder against PyTorch's equations: {worst}");
}

#[test]
fn a_missing_misshapen_or_unknown_key_is_named() {
    let (a, _) = tokenizer(4);
    let good = a.reference_tensors().unwrap();
    let load = |t: Vec<NamedTensor>| tokenizer(5).0.load_reference(&t).map(|_| ()).unwrap_err().to_string();
    let missing: Vec<NamedTensor> = good.iter().filter(|t| t.name != "quant.bias").cloned().collect();
    assert!(load(missing).contains("missing key quant.bias"));
    let mut bad = good.clone();
    bad[0].shape = vec![32, 7, 4];
    assert!(load(bad).contains("encoder.encoder.0.weight has shape [32, 7, 4]"));
    let mut extra = good;
    extra.push(NamedTensor { name: "vq_embedding.x".into(), shape: vec![1], values: vec![0.0] });
    assert!(load(extra).contains("unexpected key vq_embedding.x"));
}

/// A small latent policy: one camera, UNet levels 16 / 32, latent `[4, 8]`, step embedding 8.
fn ldp(seed: u64) -> (rdp::LatentDiffusionPolicy, rdp::LdpConfig, Device) {
    let device = backend::cpu();
    let _g = RNG.lock().unwrap_or_else(|p| p.into_inner());
    device.seed(seed);
    let mut cfg = RdpConfig::cpu(7, 30, 1, 3).ldp;
    cfg.camera.widths = vec![8];
    cfg.down_dims = vec![16, 32];
    cfg.step_embed_dim = 8;
    cfg.latent_steps = 4;
    cfg.latent_channels = 8;
    (cfg.init(&device).unwrap(), cfg, device)
}

#[test]
fn the_latent_policys_denoiser_has_diffusion_policys_keys_and_shapes() {
    let (p, cfg, _) = ldp(4);
    let bytes = p.reference_safetensors().unwrap();
    let file = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut got: std::collections::BTreeMap<String, Vec<usize>> =
        file.tensors().into_iter().map(|(n, v)| (n, v.shape().to_vec())).collect();
    assert!(got.keys().all(|k| k.starts_with("model.") || k.starts_with("obs_encoder.cameras.0.")), "{got:?}");
    got.retain(|k, _| k.starts_with("model."));
    let cond = 8 + cfg.global_cond_dim();
    // Diffusion Policy's ConditionalUnet1D(input_dim 8, down_dims [16, 32], step embedding 8,
    // kernel 3 as RDP sets it for its short latent sequence).
    let res = |p: &str, i: usize, o: usize| {
        let mut v = vec![
            (format!("{p}.blocks.0.block.0.weight"), vec![o, i, 3]),
            (format!("{p}.blocks.0.block.0.bias"), vec![o]),
            (format!("{p}.blocks.0.block.1.weight"), vec![o]),
            (format!("{p}.blocks.0.block.1.bias"), vec![o]),
            (format!("{p}.blocks.1.block.0.weight"), vec![o, o, 3]),
            (format!("{p}.blocks.1.block.0.bias"), vec![o]),
            (format!("{p}.blocks.1.block.1.weight"), vec![o]),
            (format!("{p}.blocks.1.block.1.bias"), vec![o]),
            (format!("{p}.cond_encoder.1.weight"), vec![2 * o, cond]),
            (format!("{p}.cond_encoder.1.bias"), vec![2 * o]),
        ];
        if i != o {
            v.push((format!("{p}.residual_conv.weight"), vec![o, i, 1]));
            v.push((format!("{p}.residual_conv.bias"), vec![o]));
        }
        v
    };
    let mut want: Vec<(String, Vec<usize>)> = vec![
        ("model.diffusion_step_encoder.1.weight".into(), vec![32, 8]),
        ("model.diffusion_step_encoder.1.bias".into(), vec![32]),
        ("model.diffusion_step_encoder.3.weight".into(), vec![8, 32]),
        ("model.diffusion_step_encoder.3.bias".into(), vec![8]),
        ("model.down_modules.0.2.conv.weight".into(), vec![16, 16, 3]),
        ("model.down_modules.0.2.conv.bias".into(), vec![16]),
        ("model.up_modules.0.2.conv.weight".into(), vec![16, 16, 4]),
        ("model.up_modules.0.2.conv.bias".into(), vec![16]),
        ("model.final_conv.0.block.0.weight".into(), vec![16, 16, 3]),
        ("model.final_conv.0.block.0.bias".into(), vec![16]),
        ("model.final_conv.0.block.1.weight".into(), vec![16]),
        ("model.final_conv.0.block.1.bias".into(), vec![16]),
        ("model.final_conv.1.weight".into(), vec![8, 16, 1]),
        ("model.final_conv.1.bias".into(), vec![8]),
    ];
    want.extend(res("model.down_modules.0.0", 8, 16));
    want.extend(res("model.down_modules.0.1", 16, 16));
    want.extend(res("model.down_modules.1.0", 16, 32));
    want.extend(res("model.down_modules.1.1", 32, 32));
    want.extend(res("model.mid_modules.0", 32, 32));
    want.extend(res("model.mid_modules.1", 32, 32));
    want.extend(res("model.up_modules.0.0", 64, 16));
    want.extend(res("model.up_modules.0.1", 16, 16));
    let want: std::collections::BTreeMap<String, Vec<usize>> = want.into_iter().collect();
    assert_eq!(got, want);
}

#[test]
fn the_latent_policy_round_trips_through_the_reference_names_and_refuses_other_shapes() {
    let (a, _, device) = ldp(5);
    let (b, _, _) = ldp(6);
    let bytes = a.reference_safetensors().unwrap();
    let b = b.load_reference_safetensors(&bytes).unwrap();
    let img = vec![Tensor::<5>::random([2, 2, 3, 16, 16], Distribution::Normal(0.0, 1.0), &device)];
    let low = Tensor::<3>::random([2, 2, 3], Distribution::Normal(0.0, 1.0), &device);
    let noise = Tensor::<3>::random([2, 4, 8], Distribution::Normal(0.0, 1.0), &device);
    let run = |p: &rdp::LatentDiffusionPolicy| host(p.sample(noise.clone(), p.condition(&img, low.clone()).unwrap()));
    assert_eq!(run(&a), run(&b), "the loaded policy generates the same latent");
    // A policy of other sizes refuses the file, naming a key.
    let (_, mut cfg, _) = ldp(7);
    cfg.down_dims = vec![16, 24];
    let other = cfg.init(&device).unwrap();
    let e = other.load_reference_safetensors(&bytes).unwrap_err().to_string();
    assert!(e.contains("model.down_modules.1.0.blocks.0.block.0.weight has shape [32, 16, 3]"), "{e}");
}
