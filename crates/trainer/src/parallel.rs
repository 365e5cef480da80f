//! Data-parallel gradients on CPU cores: a batch is split into contiguous shards, each shard's
//! forward and backward pass runs on its own OS thread, in its own rayon pool, on its own replica
//! of the model, and the shard gradients are summed in shard order.
//!
//! Why: flex runs the small matrices of the `tiny` preset on one core (gemm splits work only above
//! about 192^3 multiply-adds, and every elementwise op handed to a second thread waits for it), so
//! a two-thread pool trains no faster than one. Two independent shards use both cores fully.
//!
//! A replica is [`crate::precision::replica`]: the same weights (cast to the run's precision) and
//! parameter ids as new autodiff leaves, so each shard records its own graph and the gradients
//! map back onto the model by id (cast back to f32 under bf16).
//! The split depends only on the batch size and the number of workers, and the sum runs in shard
//! order, so a run stays a pure function of its config (the worker count is part of it).
//!
//! Every loss here is a batch mean of per-sample terms, so the shard `s` of `n_s` samples scales
//! its loss by `n_s / n` and the summed gradient is the full batch's.
//!
//! ```
//! use burn::module::Module;
//! use burn::nn::LinearConfig;
//! use burn::tensor::{Device, Tensor};
//! use trainer::parallel::Workers;
//! use trainer::precision::Precision;
//!
//! let device = Device::flex().autodiff();
//! let model = LinearConfig::new(3, 1).init(&device);
//! let x = Tensor::<2>::ones([8, 3], &device);
//! let workers = Workers::new(2, 1).unwrap();
//! let (grads, sizes) = workers
//!     .gradients(&model, 8, Precision::F32, |replica, rows| {
//!         let n = rows.len();
//!         let loss = replica.forward(x.clone().narrow(0, rows.start, n)).square().mean();
//!         Ok::<_, String>((loss.mul_scalar(n as f64 / 8.0), n))
//!     })
//!     .unwrap();
//! assert_eq!(sizes, vec![4, 4]);
//! assert!(grads.get::<2>(model.weight.id).is_some());
//! ```

use std::ops::Range;

use burn::module::Module;
use burn::optim::{GradientsAccumulator, GradientsParams};
use burn::tensor::Tensor;

use crate::TrainError;
use crate::precision::{Precision, grads_to_f32, replica};

/// The data-parallel workers of a run: one single- or multi-thread rayon pool each.
pub struct Workers {
    pools: Vec<rayon::ThreadPool>,
}

impl std::fmt::Debug for Workers {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Workers").field("workers", &self.pools.len()).finish()
    }
}

impl Workers {
    /// `workers` workers (at least 1) with `threads` threads each (0 = all cores shared out).
    pub fn new(workers: usize, threads: usize) -> Result<Self, TrainError> {
        if workers == 0 {
            return Err(TrainError::Data { what: "train.workers".into(), detail: "must be at least 1".into() });
        }
        let threads = match threads {
            0 => (std::thread::available_parallelism().map_or(1, usize::from) / workers).max(1),
            t => t,
        };
        let pools = (0..workers)
            .map(|i| {
                rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .thread_name(move |t| format!("train-worker{i}-{t}"))
                    .build()
                    .map_err(crate::caused("train.threads"))
            })
            .collect::<Result<_, _>>()?;
        Ok(Self { pools })
    }

    /// How many workers.
    pub fn len(&self) -> usize {
        self.pools.len()
    }

    /// Always false: there is at least one worker.
    pub fn is_empty(&self) -> bool {
        self.pools.is_empty()
    }

    /// `n` samples in at most `len()` contiguous, non-empty shards whose sizes differ by at most
    /// one (larger shards first).
    pub fn shards(&self, n: usize) -> Vec<Range<usize>> {
        shard_ranges(n, self.pools.len())
    }

    /// Sums the gradients of `loss(replica, rows)` over the shards of `n` samples. The closure
    /// returns the shard's (already scaled) loss and a value handed back per shard, in shard
    /// order. One f32 shard runs on the calling thread on `model` itself.
    pub fn gradients<M, T, E, F>(
        &self,
        model: &M,
        n: usize,
        precision: Precision,
        loss: F,
    ) -> Result<(GradientsParams, Vec<T>), E>
    where
        M: Module + Clone + Send + Sync,
        T: Send,
        E: Send,
        F: Fn(&M, Range<usize>) -> Result<(Tensor<1>, T), E> + Sync,
    {
        let shards = self.shards(n);
        let run = |replica: &M, rows: Range<usize>| -> Result<(GradientsParams, T), E> {
            let (l, out) = loss(replica, rows)?;
            let mut grads = GradientsParams::from_grads(l.backward(), replica);
            if precision.is_mixed() {
                grads_to_f32(replica, &mut grads);
            }
            Ok((grads, out))
        };
        let results: Vec<Result<(GradientsParams, T), E>> = if shards.len() <= 1 {
            // f32 runs on the model itself; bf16 needs its cast replica even for one shard.
            let cast = precision.is_mixed().then(|| replica(model, precision));
            shards.into_iter().map(|rows| run(cast.as_ref().unwrap_or(model), rows)).collect()
        } else {
            std::thread::scope(|scope| {
                let handles: Vec<_> = shards
                    .into_iter()
                    .zip(&self.pools)
                    .map(|(rows, pool)| {
                        let replica = replica(model, precision);
                        let run = &run;
                        scope.spawn(move || pool.install(|| run(&replica, rows)))
                    })
                    .collect();
                handles.into_iter().map(|h| h.join().unwrap_or_else(|panic| std::panic::resume_unwind(panic))).collect()
            })
        };
        let mut acc = GradientsAccumulator::<M>::new();
        let mut outs = Vec::with_capacity(results.len());
        for r in results {
            let (grads, out) = r?;
            acc.accumulate(model, grads);
            outs.push(out);
        }
        Ok((acc.grads(), outs))
    }
}

fn shard_ranges(n: usize, workers: usize) -> Vec<Range<usize>> {
    let k = workers.min(n).max(1);
    let (base, extra) = (n / k, n % k);
    let mut start = 0;
    (0..k)
        .map(|i| {
            let len = base + usize::from(i < extra);
            let r = start..start + len;
            start += len;
            r
        })
        .filter(|r| !r.is_empty())
        .collect()
}

#[cfg(test)]
mod tests {
    use burn::module::Module;
    use burn::nn::{Linear, LinearConfig};
    use burn::tensor::{Device, Distribution, Tensor};

    use super::*;

    #[test]
    fn shards_cover_the_batch_evenly() {
        assert_eq!(shard_ranges(8, 2), vec![0..4, 4..8]);
        assert_eq!(shard_ranges(7, 2), vec![0..4, 4..7]);
        assert_eq!(shard_ranges(1, 2), vec![0..1]);
        assert_eq!(shard_ranges(5, 3), vec![0..2, 2..4, 4..5]);
        assert!(shard_ranges(0, 2).is_empty());
    }

    fn grads_of(workers: usize, model: &Linear, x: &Tensor<2>, y: &Tensor<2>) -> Vec<f32> {
        let w = Workers::new(workers, 1).unwrap();
        let n = x.dims()[0];
        let (grads, _) = w
            .gradients(model, n, Precision::F32, |m, rows| {
                let k = rows.len();
                let (xs, ys) = (x.clone().narrow(0, rows.start, k), y.clone().narrow(0, rows.start, k));
                let loss = (m.forward(xs) - ys).square().mean().mul_scalar(k as f64 / n as f64);
                Ok::<_, String>((loss, ()))
            })
            .unwrap();
        let g = grads.get::<2>(model.weight.id).unwrap();
        g.into_data().try_to_vec::<f32>().unwrap()
    }

    #[test]
    fn sharded_gradients_equal_the_full_batch_gradient() {
        let device = Device::flex().autodiff();
        let model = LinearConfig::new(5, 3).init(&device);
        let x = Tensor::<2>::random([7, 5], Distribution::Normal(0.0, 1.0), &device);
        let y = Tensor::<2>::random([7, 3], Distribution::Normal(0.0, 1.0), &device);
        let one = grads_of(1, &model, &x, &y);
        for workers in [2, 3] {
            let many = grads_of(workers, &model, &x, &y);
            for (a, b) in one.iter().zip(&many) {
                assert!((a - b).abs() < 1e-6, "{workers} workers: {a} vs {b}");
            }
            assert_eq!(many, grads_of(workers, &model, &x, &y), "same split, same sum");
        }
        // The replicas leave the model's own parameters untouched and ungraphed.
        let again = grads_of(1, &model.clone().fork(&device), &x, &y);
        assert_eq!(one, again);
    }

    #[test]
    fn a_shard_error_is_returned() {
        let device = Device::flex().autodiff();
        let model = LinearConfig::new(2, 1).init(&device);
        let w = Workers::new(2, 1).unwrap();
        let r = w.gradients(&model, 4, Precision::F32, |m, rows| {
            if rows.start > 0 {
                return Err(format!("bad shard {rows:?}"));
            }
            Ok((m.forward(Tensor::<2>::ones([rows.len(), 2], &device)).mean(), ()))
        });
        assert_eq!(r.err().as_deref(), Some("bad shard 2..4"));
        assert!(Workers::new(0, 1).is_err());
    }
}
