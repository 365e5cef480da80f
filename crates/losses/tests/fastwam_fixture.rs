//! Golden values from the FastWAM parity fixture (`fixtures/fastwam-parity/case.safetensors`):
//! shift map, 20-step schedule, scheduler weights, noising, targets and the training losses.

use std::path::PathBuf;

use burn::tensor::{Device, Tensor, TensorData};
use losses::flow::{FlowMatching, add_noise, velocity_target};
use losses::objective::{action_flow_loss, video_flow_loss};

fn fixture_path() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/fastwam-parity/case.safetensors")
}

struct Case(Vec<u8>);

impl Case {
    fn load() -> Self {
        let path = fixture_path();
        let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("parity fixture {}: {e}", path.display()));
        Case(bytes)
    }

    fn get(&self, name: &str) -> (Vec<f32>, Vec<usize>) {
        let st = safetensors::SafeTensors::deserialize(&self.0).unwrap();
        let t = st.tensor(name).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(t.dtype(), safetensors::Dtype::F32, "{name}");
        let v = t.data().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
        (v, t.shape().to_vec())
    }

    fn vec(&self, name: &str) -> Vec<f32> {
        self.get(name).0
    }

    fn tensor<const D: usize>(&self, name: &str, device: &Device) -> Tensor<D> {
        let (v, shape) = self.get(name);
        Tensor::from_data(TensorData::new(v, shape), device)
    }
}

fn assert_rel(got: &[f32], want: &[f32], tol: f32, what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        let err = (g - w).abs() / w.abs().max(1.0);
        assert!(err <= tol, "{what}[{i}]: got {g}, want {w} (rel {err:e})");
    }
}

fn values(t: Tensor<1>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().unwrap()
}

#[test]
fn shift_map() {
    let case = Case::load();
    let fm = FlowMatching::default();
    let got: Vec<f32> = case.vec("shift_u").iter().map(|&u| fm.phi(f64::from(u)) as f32).collect();
    assert_rel(&got, &case.vec("shift_phi"), 1e-6, "shift_phi");
}

#[test]
fn inference_schedule_20() {
    let case = Case::load();
    let s = FlowMatching::default().inference_schedule(20);
    assert_rel(&s.sigmas, &case.vec("schedule_sigmas_20"), 1e-6, "sigmas");
    assert_rel(&s.timesteps, &case.vec("schedule_timesteps_20"), 1e-6, "timesteps");
    assert_rel(&s.deltas, &case.vec("schedule_deltas_20"), 1e-6, "deltas");
    // The 4-step sampler of the fixture.
    let s4 = FlowMatching::default().inference_schedule(4);
    assert_rel(&s4.timesteps, &case.vec("sample_timesteps"), 1e-6, "sample_timesteps");
    assert_rel(&s4.deltas, &case.vec("sample_deltas"), 1e-6, "sample_deltas");
}

#[test]
fn scheduler_weights() {
    let case = Case::load();
    let fm = FlowMatching::default();
    let c = fm.weight_constants();
    assert_rel(&[c.y_min as f32], &case.vec("weight_y_min"), 1e-6, "y_min");
    assert_rel(&[c.norm as f32], &case.vec("weight_norm_const"), 1e-6, "norm");
    assert_rel(&fm.weights(&case.vec("weight_t")), &case.vec("weight_values"), 1e-6, "weight_values");
    assert_rel(&fm.weights(&case.vec("t_video")), &case.vec("loss_weight_video"), 1e-6, "w(t_video)");
    assert_rel(&fm.weights(&case.vec("t_action")), &case.vec("loss_weight_action"), 1e-6, "w(t_action)");
}

#[test]
fn noising_targets_and_losses() {
    let case = Case::load();
    let dev = Device::flex();
    let fm = FlowMatching::default();
    let tv = case.vec("t_video")[0];
    let ta = case.vec("t_action")[0];
    let sigma_v = Tensor::<1>::from_floats([tv / 1000.0], &dev);
    let sigma_a = Tensor::<1>::from_floats([ta / 1000.0], &dev);

    let x0v: Tensor<5> = case.tensor("x0_video", &dev);
    let epsv: Tensor<5> = case.tensor("noise_video", &dev);
    let mut xtv = add_noise(x0v.clone(), epsv.clone(), sigma_v);
    // The anchor frame is clean.
    let [b, c, _, h, w] = x0v.dims();
    xtv = xtv.slice_assign([0..b, 0..c, 0..1, 0..h, 0..w], x0v.clone().narrow(2, 0, 1));
    assert_rel(&xtv.into_data().try_to_vec::<f32>().unwrap(), &case.vec("x_t_video"), 1e-6, "x_t_video");

    let x0a: Tensor<3> = case.tensor("x0_action", &dev);
    let epsa: Tensor<3> = case.tensor("noise_action", &dev);
    let xta = add_noise(x0a.clone(), epsa.clone(), sigma_a);
    assert_rel(&xta.into_data().try_to_vec::<f32>().unwrap(), &case.vec("x_t_action"), 1e-6, "x_t_action");

    let target_v = velocity_target(x0v, epsv);
    let target_a = velocity_target(x0a, epsa);
    assert_rel(
        &target_v.clone().into_data().try_to_vec::<f32>().unwrap(),
        &case.vec("target_video"),
        1e-6,
        "target_video",
    );
    assert_rel(
        &target_a.clone().into_data().try_to_vec::<f32>().unwrap(),
        &case.vec("target_action"),
        1e-6,
        "target_action",
    );

    let wv = Tensor::<1>::from_floats(fm.weights(&[tv]).as_slice(), &dev);
    let wa = Tensor::<1>::from_floats(fm.weights(&[ta]).as_slice(), &dev);
    let lv = video_flow_loss(case.tensor("pred_video", &dev), target_v, wv);
    let la = action_flow_loss(case.tensor("pred_action", &dev), target_a, wa, None);
    let total = lv.clone() + la.clone();
    assert_rel(&values(lv), &case.vec("loss_video"), 1e-6, "loss_video");
    assert_rel(&values(la), &case.vec("loss_action"), 1e-6, "loss_action");
    assert_rel(&values(total), &case.vec("loss_total"), 1e-6, "loss_total");
}
