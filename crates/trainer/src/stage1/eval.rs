//! Evaluation of a Stage 1 checkpoint on its held-out episodes: reconstruction error per head in
//! physical units (against the mean predictor as a reference), and whether `z_tac` separates
//! contact from no-contact frames (nearest class centroid and a linear probe, both fitted on the
//! training frames and scored on the held-out ones).

use std::path::{Path, PathBuf};

use burn::tensor::Device;
use checkpoint::Checkpoint;
use serde::{Deserialize, Serialize};
use tactile_io::payload::{BILATERAL_WRENCH_LEN, ContactThreshold, GRID_CHANNELS, GRID_LEN, N_SENSORS};
use tactile_io::stats::{DatasetStats, Quantity};

use super::config::Stage1Config;
use super::data::{LoadOptions, TactileDataset, episode_files};
use super::train::{EvalLoss, Split, held_out_loss};
use crate::{TrainError, host_values, init};

/// Error of one reconstructed quantity over the held-out frames, in physical units.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HeadError {
    /// `force field`, `flow field`, `wrench force` or `wrench torque`.
    pub head: String,
    /// Unit of the errors.
    pub unit: String,
    /// Mean absolute error over every component of every held-out frame.
    pub mae: f64,
    /// Root mean squared error over the same.
    pub rmse: f64,
    /// MAE over contact frames only (where the signal is non-trivial); NaN if there are none.
    pub mae_contact: f64,
    /// MAE of predicting the training mean everywhere (what an untrained head achieves at best).
    pub mean_predictor_mae: f64,
}

/// How well `z_tac` separates contact from no-contact frames.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LatentCheck {
    /// Held-out frames and the fraction of them in contact.
    pub frames: usize,
    /// Fraction of held-out frames in contact.
    pub contact_fraction: f64,
    /// Accuracy of the nearest class centroid (centroids from the training frames).
    pub nearest_centroid_accuracy: f64,
    /// Mean of the per-class recalls of the same classifier.
    pub balanced_accuracy: f64,
    /// Accuracy of always answering the majority class.
    pub majority_baseline: f64,
    /// Separation `d'` of the held-out latents projected on the centroid difference.
    pub d_prime: f64,
    /// Held-out accuracy of a linear probe (class-balanced logistic regression on standardized
    /// latents, fitted on the training frames).
    pub probe_accuracy: f64,
    /// Mean per-class recall of the same probe.
    pub probe_balanced_accuracy: f64,
}

/// Fits a class-balanced, L2-regularized logistic regression on standardized `train` latents
/// by full-batch gradient descent and returns (accuracy, balanced accuracy) on `held`.
fn linear_probe(train: &[(Vec<f32>, bool)], held: &[(Vec<f32>, bool)]) -> (f64, f64) {
    let d = train[0].0.len();
    let n = train.len() as f64;
    let mut mean = vec![0.0f64; d];
    let mut var = vec![0.0f64; d];
    for (z, _) in train {
        for j in 0..d {
            mean[j] += f64::from(z[j]) / n;
        }
    }
    for (z, _) in train {
        for j in 0..d {
            var[j] += (f64::from(z[j]) - mean[j]).powi(2) / n;
        }
    }
    let sd: Vec<f64> = var.iter().map(|v| v.sqrt().max(1e-8)).collect();
    let x = |z: &[f32]| -> Vec<f64> { (0..d).map(|j| (f64::from(z[j]) - mean[j]) / sd[j]).collect() };
    let xs: Vec<(Vec<f64>, f64)> = train.iter().map(|(z, c)| (x(z), if *c { 1.0 } else { 0.0 })).collect();
    let n1 = xs.iter().filter(|p| p.1 > 0.5).count() as f64;
    let (w1, w0) = (0.5 * n / n1.max(1.0), 0.5 * n / (n - n1).max(1.0));
    let (mut w, mut b) = (vec![0.0f64; d], 0.0f64);
    for _ in 0..500 {
        let (mut gw, mut gb) = (vec![0.0f64; d], 0.0f64);
        for (v, y) in &xs {
            let logit = b + v.iter().zip(&w).map(|(a, c)| a * c).sum::<f64>();
            let p = 1.0 / (1.0 + (-logit).exp());
            let weight = if *y > 0.5 { w1 } else { w0 };
            let g = weight * (p - y) / n;
            gb += g;
            for j in 0..d {
                gw[j] += g * v[j];
            }
        }
        for j in 0..d {
            w[j] -= 0.5 * (gw[j] + 1e-3 * w[j]);
        }
        b -= 0.5 * gb;
    }
    let (mut right, mut right0, mut right1, mut n0h, mut n1h) = (0usize, 0usize, 0usize, 0usize, 0usize);
    for (z, c) in held {
        let v = x(z);
        let says = b + v.iter().zip(&w).map(|(a, c)| a * c).sum::<f64>() > 0.0;
        right += usize::from(says == *c);
        if *c {
            n1h += 1;
            right1 += usize::from(says);
        } else {
            n0h += 1;
            right0 += usize::from(!says);
        }
    }
    let recall = |r: usize, n: usize| if n == 0 { f64::NAN } else { r as f64 / n as f64 };
    (right as f64 / held.len().max(1) as f64, 0.5 * (recall(right0, n0h) + recall(right1, n1h)))
}

/// The evaluation of one checkpoint.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Stage1Eval {
    /// The checkpoint.
    pub checkpoint: PathBuf,
    /// Its step.
    pub step: u64,
    /// Held-out episodes evaluated.
    pub episodes: Vec<String>,
    /// Held-out frames.
    pub frames: usize,
    /// Normalized-unit loss terms (the training objective).
    pub loss: EvalLoss,
    /// Physical-unit errors per head.
    pub heads: Vec<HeadError>,
    /// The latent-space check (absent when the held-out or training frames lack one class).
    pub latent: Option<LatentCheck>,
}

#[derive(Default)]
struct Acc {
    abs: f64,
    sq: f64,
    n: f64,
    abs_contact: f64,
    n_contact: f64,
    abs_mean: f64,
}

impl Acc {
    fn add(&mut self, pred: f32, truth: f32, mean: f32, contact: bool) {
        let e = f64::from(pred - truth);
        self.abs += e.abs();
        self.sq += e * e;
        self.n += 1.0;
        self.abs_mean += f64::from(mean - truth).abs();
        if contact {
            self.abs_contact += e.abs();
            self.n_contact += 1.0;
        }
    }

    fn finish(&self, head: &str, unit: &str) -> HeadError {
        let n = self.n.max(1.0);
        HeadError {
            head: head.into(),
            unit: unit.into(),
            mae: self.abs / n,
            rmse: (self.sq / n).sqrt(),
            mae_contact: if self.n_contact > 0.0 { self.abs_contact / self.n_contact } else { f64::NAN },
            mean_predictor_mae: self.abs_mean / n,
        }
    }
}

/// Channels-first `2 x 3 x 35 x 20` normalized field -> physical `35 x 20 x 3` per side.
fn field_physical(stats: &DatasetStats, q: Quantity, normalized: &[f32]) -> Result<Vec<f32>, TrainError> {
    let cells = GRID_LEN / GRID_CHANNELS;
    let mut out = vec![0.0; normalized.len()];
    for s in 0..N_SENSORS {
        for c in 0..GRID_CHANNELS {
            for n in 0..cells {
                out[s * GRID_LEN + n * GRID_CHANNELS + c] = normalized[s * GRID_LEN + c * cells + n];
            }
        }
    }
    stats.denormalize(q, &mut out)?;
    Ok(out)
}

/// Nearest-centroid contact classification of latents.
fn latent_check(train: &[(Vec<f32>, bool)], held: &[(Vec<f32>, bool)]) -> Option<LatentCheck> {
    let centroid = |set: &[(Vec<f32>, bool)], class: bool| -> Option<Vec<f64>> {
        let members: Vec<&Vec<f32>> = set.iter().filter(|(_, c)| *c == class).map(|(z, _)| z).collect();
        let first = members.first()?;
        let mut m = vec![0.0; first.len()];
        for z in &members {
            for (a, &b) in m.iter_mut().zip(z.iter()) {
                *a += f64::from(b);
            }
        }
        Some(m.into_iter().map(|x| x / members.len() as f64).collect())
    };
    let (c0, c1) = (centroid(train, false)?, centroid(train, true)?);
    let n1 = held.iter().filter(|(_, c)| *c).count();
    let n0 = held.len() - n1;
    if n0 == 0 || n1 == 0 {
        return None;
    }
    let dist = |z: &[f32], c: &[f64]| z.iter().zip(c).map(|(&a, &b)| (f64::from(a) - b).powi(2)).sum::<f64>();
    let w: Vec<f64> = c1.iter().zip(&c0).map(|(a, b)| a - b).collect();
    let (mut right0, mut right1) = (0usize, 0usize);
    let (mut p0, mut p1) = (Vec::new(), Vec::new());
    for (z, contact) in held {
        let says_contact = dist(z, &c1) < dist(z, &c0);
        let proj: f64 = z.iter().zip(&w).map(|(&a, &b)| f64::from(a) * b).sum();
        if *contact {
            right1 += usize::from(says_contact);
            p1.push(proj);
        } else {
            right0 += usize::from(!says_contact);
            p0.push(proj);
        }
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let var = |v: &[f64]| {
        let m = mean(v);
        v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len() as f64
    };
    let pooled = ((var(&p0) + var(&p1)) / 2.0).sqrt().max(1e-12);
    let (probe_accuracy, probe_balanced_accuracy) = linear_probe(train, held);
    Some(LatentCheck {
        frames: held.len(),
        contact_fraction: n1 as f64 / held.len() as f64,
        nearest_centroid_accuracy: (right0 + right1) as f64 / held.len() as f64,
        balanced_accuracy: 0.5 * (right0 as f64 / n0 as f64 + right1 as f64 / n1 as f64),
        majority_baseline: n0.max(n1) as f64 / held.len() as f64,
        d_prime: (mean(&p1) - mean(&p0)) / pooled,
        probe_accuracy,
        probe_balanced_accuracy,
    })
}

/// Evaluates a Stage 1 checkpoint on the held-out episodes saved with it, reading them from
/// `data_dir` (default: the run's `data.dir`).
pub fn evaluate(checkpoint_dir: &Path, data_dir: Option<&Path>, device: &Device) -> Result<Stage1Eval, TrainError> {
    let ckpt = Checkpoint::open(checkpoint_dir)?;
    let cfg: Stage1Config = toml::from_str(&ckpt.config_toml)
        .map_err(crate::caused(checkpoint_dir.join(checkpoint::CONFIG_FILE).display().to_string()))?;
    let split: Split = serde_json::from_value(ckpt.info.extra["split"].clone()).map_err(crate::caused(format!(
        "{}: no train/held-out split",
        checkpoint_dir.join(checkpoint::INFO_FILE).display()
    )))?;
    let (appearance, _) = super::train::checkpoint_appearance(&ckpt, &cfg.model.appearance, device)?;
    let dir = data_dir.map(Path::to_path_buf).unwrap_or_else(|| PathBuf::from(&cfg.data.dir));
    let files = episode_files(&dir)?;
    let pick = |names: &[String]| -> Result<Vec<PathBuf>, TrainError> {
        names
            .iter()
            .map(|n| {
                files.iter().find(|f| f.file_name().is_some_and(|x| x.to_string_lossy() == *n)).cloned().ok_or_else(
                    || TrainError::Data {
                        what: dir.display().to_string(),
                        detail: format!("episode {n} of the split is missing"),
                    },
                )
            })
            .collect()
    };
    let held_paths = pick(&split.held_out)?;
    if held_paths.is_empty() {
        return Err(TrainError::Data { what: "split".into(), detail: "the run has no held-out episodes".into() });
    }
    let train_paths = pick(&split.train)?;
    let options = LoadOptions {
        contact: ContactThreshold { force_n: cfg.data.contact_threshold_n },
        stride: cfg.data.frame_stride as usize,
    };
    let stats = &ckpt.stats;
    let held = TactileDataset::load(&held_paths, stats, options, |_, _| {})?;
    let train = TactileDataset::load(&train_paths, stats, options, |_, _| {})?;

    let model = init::with_path_ids(ckpt.load_weights(cfg.saf().init_autoencoder(device))?);
    let all: Vec<usize> = (0..held.len()).collect();
    let loss = held_out_loss(&model, &appearance, &held, &all, cfg.weights(), device);

    let (mut force, mut flow, mut wforce, mut wtorque) =
        (Acc::default(), Acc::default(), Acc::default(), Acc::default());
    let zero_field = vec![0.0f32; N_SENSORS * GRID_LEN];
    let mean_force = field_physical(stats, Quantity::Force, &zero_field)?;
    let mean_flow = field_physical(stats, Quantity::Flow, &zero_field)?;
    let mut mean_wrench = vec![0.0f32; BILATERAL_WRENCH_LEN];
    stats.denormalize(Quantity::Wrench, &mut mean_wrench)?;
    let mut held_latents = Vec::new();
    for chunk in all.chunks(64) {
        let batch = held.batch(chunk, device);
        let (z, recon) = model.forward(&appearance, batch.input);
        let z = host_values(z, "the held-out latents")?;
        let (pf, pm, pw) = (
            host_values(recon.force, "the reconstructed force")?,
            host_values(recon.flow, "the reconstructed flow")?,
            host_values(recon.wrench, "the reconstructed wrench")?,
        );
        let latent = z.len() / chunk.len();
        for (k, &i) in chunk.iter().enumerate() {
            let contact = held.samples[i].contact;
            let fl = N_SENSORS * GRID_LEN;
            let p = field_physical(stats, Quantity::Force, &pf[k * fl..(k + 1) * fl])?;
            let t = field_physical(stats, Quantity::Force, held.force(i))?;
            for j in 0..fl {
                force.add(p[j], t[j], mean_force[j], contact);
            }
            let p = field_physical(stats, Quantity::Flow, &pm[k * fl..(k + 1) * fl])?;
            let t = field_physical(stats, Quantity::Flow, held.flow(i))?;
            for j in 0..fl {
                flow.add(p[j], t[j], mean_flow[j], contact);
            }
            let mut p = pw[k * BILATERAL_WRENCH_LEN..(k + 1) * BILATERAL_WRENCH_LEN].to_vec();
            let mut t = held.wrench(i).to_vec();
            stats.denormalize(Quantity::Wrench, &mut p)?;
            stats.denormalize(Quantity::Wrench, &mut t)?;
            for j in 0..BILATERAL_WRENCH_LEN {
                let acc = if j % 6 < 3 { &mut wforce } else { &mut wtorque };
                acc.add(p[j], t[j], mean_wrench[j], contact);
            }
            held_latents.push((z[k * latent..(k + 1) * latent].to_vec(), contact));
        }
    }
    let train_idx: Vec<usize> = (0..train.len()).collect();
    let mut train_latents = Vec::new();
    for chunk in train_idx.chunks(64) {
        let batch = train.batch(chunk, device);
        let z = host_values(model.encoder.forward(&appearance, batch.input), "the training latents")?;
        let latent = z.len() / chunk.len();
        for (k, &i) in chunk.iter().enumerate() {
            train_latents.push((z[k * latent..(k + 1) * latent].to_vec(), train.samples[i].contact));
        }
    }
    Ok(Stage1Eval {
        checkpoint: checkpoint_dir.to_path_buf(),
        step: ckpt.info.step,
        episodes: split.held_out,
        frames: held.len(),
        loss,
        heads: vec![
            force.finish("force field", "N per node component"),
            flow.finish("flow field", "mm per node component"),
            wforce.finish("wrench force", "N"),
            wtorque.finish("wrench torque", "N*m"),
        ],
        latent: latent_check(&train_latents, &held_latents),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn latent_check_separates_and_can_fail() {
        let pts = |n: usize, c: bool, off: f32| -> Vec<(Vec<f32>, bool)> {
            (0..n).map(|i| (vec![off + (i % 3) as f32 * 0.1, 0.0], c)).collect()
        };
        let train = [pts(10, false, 0.0), pts(10, true, 5.0)].concat();
        let held = [pts(6, false, 0.0), pts(4, true, 5.0)].concat();
        let r = latent_check(&train, &held).unwrap();
        assert_eq!(r.nearest_centroid_accuracy, 1.0);
        assert_eq!(r.majority_baseline, 0.6);
        assert!(r.d_prime > 10.0);
        assert_eq!((r.probe_accuracy, r.probe_balanced_accuracy), (1.0, 1.0));
        // Latents that carry no contact information give chance-level balanced accuracy.
        let mixed: Vec<(Vec<f32>, bool)> = (0..20).map(|i| (vec![(i % 2) as f32, 0.0], i % 4 < 2)).collect();
        let r = latent_check(&mixed, &mixed).unwrap();
        assert!((r.balanced_accuracy - 0.5).abs() < 1e-9, "{r:?}");
        assert!((r.probe_balanced_accuracy - 0.5).abs() < 1e-9, "{r:?}");
        assert!(latent_check(&train, &pts(3, true, 5.0)).is_none(), "one class only");
    }

    #[test]
    fn acc_reports_mae_rmse_and_contact_subset() {
        let mut a = Acc::default();
        a.add(1.0, 0.0, 0.0, false);
        a.add(3.0, 0.0, 1.0, true);
        let e = a.finish("h", "u");
        assert_eq!((e.mae, e.mae_contact, e.mean_predictor_mae), (2.0, 3.0, 0.5));
        assert!((e.rmse - 5f64.sqrt()).abs() < 1e-12);
    }
}
