//! Every loss is differentiable: gradients exist and match their closed forms.

use burn::tensor::{Bool, Device, Tensor, TensorData};
use losses::objective::{
    Stage1Weights, Stage2Terms, Stage2Weights, TactileRecon, action_flow_loss, bce_with_logits, mse, smooth_l1,
    stage1_loss, tactile_flow_loss, video_flow_loss, weighted_mse,
};

fn dev() -> Device {
    Device::flex().autodiff()
}

fn grad_of<const D: usize>(x: &Tensor<D>, loss: Tensor<1>) -> Vec<f32> {
    let g = loss.backward();
    x.grad(&g).expect("gradient reaches the input").into_data().try_to_vec::<f32>().unwrap()
}

fn close(a: &[f32], b: &[f32]) {
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(b) {
        assert!((x - y).abs() < 1e-5, "{a:?} vs {b:?}");
    }
}

#[test]
fn weighted_mse_gradient_is_2_w_err_over_n() {
    let d = dev();
    let p = Tensor::<2>::from_floats([[1.0, 2.0], [0.0, 0.0]], &d).require_grad();
    let t = Tensor::<2>::from_floats([[0.0, 0.0], [1.0, 1.0]], &d);
    let w = Tensor::<1>::from_floats([2.0, 0.5], &d);
    let loss = weighted_mse(p.clone(), t, w, None);
    // loss = mean_b w_b mean_i e^2 -> d/dp = w_b * 2 e / (n_i * B)
    assert!((loss.clone().into_scalar::<f32>() - (2.0 * 2.5 + 0.5 * 1.0) / 2.0).abs() < 1e-6);
    close(&grad_of(&p, loss), &[1.0, 2.0, -0.25, -0.25]);
}

#[test]
fn padded_actions_get_no_gradient_and_do_not_count() {
    let d = dev();
    let p = Tensor::<3>::from_floats([[[1.0], [3.0], [100.0]]], &d).require_grad();
    let t = Tensor::<3>::zeros([1, 3, 1], &d);
    let w = Tensor::<1>::from_floats([1.0], &d);
    let pad = Tensor::<2, Bool>::from_data(TensorData::new(vec![false, false, true], [1, 3]), &d);
    let loss = action_flow_loss(p.clone(), t, w, Some(pad));
    assert!((loss.clone().into_scalar::<f32>() - 5.0).abs() < 1e-6);
    close(&grad_of(&p, loss), &[1.0, 3.0, 0.0]);
}

#[test]
fn anchors_are_excluded_from_video_and_tactile_losses() {
    let d = dev();
    let pv = Tensor::<5>::ones([1, 1, 3, 1, 1], &d).require_grad();
    let lv = video_flow_loss(pv.clone(), Tensor::<5>::zeros([1, 1, 3, 1, 1], &d), Tensor::<1>::ones([1], &d));
    close(&grad_of(&pv, lv), &[0.0, 1.0, 1.0]);
    let pt = Tensor::<3>::ones([1, 3, 1], &d).require_grad();
    let lt = tactile_flow_loss(pt.clone(), Tensor::<3>::zeros([1, 3, 1], &d), Tensor::<1>::ones([1], &d));
    close(&grad_of(&pt, lt), &[0.0, 1.0, 1.0]);
}

#[test]
fn smooth_l1_and_mse_gradients() {
    let d = dev();
    let p = Tensor::<1>::from_floats([0.5, -3.0, 2.0, 0.0], &d).require_grad();
    let t = Tensor::<1>::zeros([4], &d);
    let l = smooth_l1(p.clone(), t.clone(), 1.0);
    // values: 0.125, 2.5, 1.5, 0 -> mean 1.03125; grads: d (|d|<1) or sign(d), over n = 4.
    assert!((l.clone().into_scalar::<f32>() - 1.03125).abs() < 1e-6);
    close(&grad_of(&p, l), &[0.125, -0.25, 0.25, 0.0]);
    let p = Tensor::<1>::from_floats([1.0, 3.0], &d).require_grad();
    close(&grad_of(&p, mse(p.clone(), Tensor::<1>::zeros([2], &d))), &[1.0, 3.0]);
}

#[test]
fn bce_with_logits_is_stable_and_has_sigmoid_gradient() {
    let d = dev();
    let x = Tensor::<1>::from_floats([0.0, 2.0, -100.0, 100.0], &d).require_grad();
    let y = Tensor::<1>::from_floats([1.0, 0.0, 0.0, 1.0], &d);
    let l = bce_with_logits(x.clone(), y);
    let want = (2f32.ln() + (1.0 + 2f32.exp()).ln() + 0.0 + 0.0) / 4.0;
    assert!((l.clone().into_scalar::<f32>() - want).abs() < 1e-5);
    let sig = |v: f32| 1.0 / (1.0 + (-v).exp());
    close(&grad_of(&x, l), &[(sig(0.0) - 1.0) / 4.0, sig(2.0) / 4.0, 0.0, 0.0]);
}

#[test]
fn stage_objectives_sum_their_weighted_terms_and_backpropagate() {
    let d = dev();
    let force = Tensor::<5>::ones([1, 2, 35, 20, 3], &d).require_grad();
    let pred = TactileRecon {
        force: force.clone(),
        flow: Tensor::<5>::zeros([1, 2, 35, 20, 3], &d),
        wrench: Tensor::<2>::ones([1, 12], &d),
    };
    let target = TactileRecon {
        force: Tensor::<5>::zeros([1, 2, 35, 20, 3], &d),
        flow: Tensor::<5>::zeros([1, 2, 35, 20, 3], &d),
        wrench: Tensor::<2>::zeros([1, 12], &d),
    };
    let terms = stage1_loss(pred, target, Stage1Weights::paper());
    // force 0.5, wrench 0.5, flow 0 -> 1.0 * 0.5 + 1.5 * 0.5
    assert!((terms.total.clone().into_scalar::<f32>() - 1.25).abs() < 1e-6);
    assert!(grad_of(&force, terms.total).iter().all(|g| *g > 0.0));

    let a = Tensor::<1>::from_floats([1.0], &d).require_grad();
    let s2 = Stage2Terms::combine(
        Stage2Weights::paper(),
        Some(Tensor::<1>::from_floats([2.0], &d)),
        a.clone(),
        None,
        Some(Tensor::<1>::from_floats([4.0], &d)),
        Some(Tensor::<1>::from_floats([10.0], &d)),
    );
    let named = s2.named();
    assert_eq!(
        named.iter().map(|(n, _)| *n).collect::<Vec<_>>(),
        ["video", "tac_decoded", "contact", "action", "total"]
    );
    assert!((named.last().unwrap().1 - (2.0 + 1.0 + 2.0 + 1.0)).abs() < 1e-6);
    close(&grad_of(&a, s2.total), &[1.0]);
}
