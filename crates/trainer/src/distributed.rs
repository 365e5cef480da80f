//! Data parallelism across processes: the ranks of a job, the split of every batch between
//! them, and the all-reduce of gradients and loss sums.
//!
//! The world is process-wide, as MPI's is: a binary launched by `mpirun` calls
//! `distributed::mpi::init` (cargo feature `mpi`, Open MPI through the `mpi` crate) once before training;
//! without it the world is this process alone ([`world`] returns a one-rank world and every
//! collective is the identity).
//!
//! The split: every rank assembles the same micro-batch and draws the same noise (both are
//! functions of the config and the step), then computes the gradients of its contiguous rows
//! ([`rank_rows`], the rule of `parallel::Workers`' shards), each shard's loss scaled by its
//! share of the *global* micro-batch. The all-reduced sum is then the gradient of the whole
//! batch, so N ranks make the update one process makes with the same global batch, to float
//! rounding; inside a rank the thread workers split its rows again.
//!
//! ```
//! use trainer::distributed::{rank_rows, world};
//! assert_eq!((world().rank(), world().size()), (0, 1), "not launched by mpirun: one rank");
//! assert_eq!(rank_rows(8, 1, 2), 4..8);
//! assert_eq!(rank_rows(3, 1, 4), 1..2);
//! assert!(rank_rows(3, 3, 4).is_empty(), "a batch smaller than the job leaves a rank idle");
//! ```

use std::ops::Range;
use std::sync::OnceLock;

use burn::module::{Module, ModuleVisitor, Param, ParamId};
use burn::optim::GradientsParams;
use burn::tensor::{Tensor, TensorData};

use crate::TrainError;

/// How long a collective waits for the other ranks before it names the ones missing.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Patience {
    /// Inside a training loop, where every rank does the same work between two collectives:
    /// a rank that is much later than the others has died, hung or fallen out of step.
    Step,
    /// Around a phase that one rank does alone while the others wait (rank 0 building the
    /// latent cache, recording demonstrations, running DAgger's take-overs).
    Phase,
}

/// The waits of [`Patience`], from the environment: `TACWAM_RANK_TIMEOUT_S` (default 600 s)
/// inside training loops, `TACWAM_PHASE_TIMEOUT_S` (default 86,400 s) around one rank's phase.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Timeouts {
    /// [`Patience::Step`].
    pub step: std::time::Duration,
    /// [`Patience::Phase`].
    pub phase: std::time::Duration,
}

impl Timeouts {
    /// The environment variable of [`Timeouts::step`].
    pub const STEP_VAR: &'static str = "TACWAM_RANK_TIMEOUT_S";
    /// The environment variable of [`Timeouts::phase`].
    pub const PHASE_VAR: &'static str = "TACWAM_PHASE_TIMEOUT_S";

    /// The defaults, overridden by the environment; a value that is not a positive number of
    /// seconds is refused, naming the variable.
    pub fn from_env() -> Result<Self, TrainError> {
        let read = |var: &str, default: f64| -> Result<std::time::Duration, TrainError> {
            let Some(raw) = std::env::var_os(var) else { return Ok(std::time::Duration::from_secs_f64(default)) };
            let text = raw.to_string_lossy();
            match text.trim().parse::<f64>() {
                Ok(s) if s.is_finite() && s > 0.0 => Ok(std::time::Duration::from_secs_f64(s)),
                _ => Err(TrainError::Data {
                    what: var.into(),
                    detail: format!("{text:?}: expected a positive number of seconds"),
                }),
            }
        };
        Ok(Self { step: read(Self::STEP_VAR, 600.0)?, phase: read(Self::PHASE_VAR, 86_400.0)? })
    }

    /// The wait of `patience`.
    pub fn of(&self, patience: Patience) -> std::time::Duration {
        match patience {
            Patience::Step => self.step,
            Patience::Phase => self.phase,
        }
    }
}

/// The collective operations training needs from a job's ranks. `what` names the operation in
/// the error a late or missing rank causes.
pub trait Collective: Send + Sync {
    /// This process's rank, `0..size`.
    fn rank(&self) -> usize;
    /// Ranks in the job.
    fn size(&self) -> usize;
    /// Replaces `values` on every rank by their element-wise sum over the ranks.
    fn all_reduce_sum_f32(&self, what: &str, values: &mut [f32]) -> Result<(), TrainError>;
    /// [`Collective::all_reduce_sum_f32`] in double precision (loss sums and counts).
    fn all_reduce_sum_f64(&self, what: &str, values: &mut [f64]) -> Result<(), TrainError>;
    /// Returns once every rank has called it, or names a rank that did not within the wait of
    /// `patience`.
    fn barrier(&self, what: &str, patience: Patience) -> Result<(), TrainError>;
    /// True on rank 0, the one that writes checkpoints, metrics and figures.
    fn is_root(&self) -> bool {
        self.rank() == 0
    }
}

/// This process alone.
#[derive(Clone, Copy, Debug, Default)]
pub struct SingleProcess;

impl Collective for SingleProcess {
    fn rank(&self) -> usize {
        0
    }

    fn size(&self) -> usize {
        1
    }

    fn all_reduce_sum_f32(&self, _: &str, _: &mut [f32]) -> Result<(), TrainError> {
        Ok(())
    }

    fn all_reduce_sum_f64(&self, _: &str, _: &mut [f64]) -> Result<(), TrainError> {
        Ok(())
    }

    fn barrier(&self, _: &str, _: Patience) -> Result<(), TrainError> {
        Ok(())
    }
}

/// True when this process was started by an MPI launcher (Open MPI's `mpirun`, or a PMI /
/// PMIx launcher such as Slurm's `srun`), with or without the `mpi` feature: a binary built
/// without it refuses such a launch rather than train N copies side by side.
pub fn launched_by_mpi() -> bool {
    ["OMPI_COMM_WORLD_SIZE", "PMIX_RANK", "PMI_RANK", "PMI_SIZE"].iter().any(|k| std::env::var_os(k).is_some())
}

static WORLD: OnceLock<Box<dyn Collective>> = OnceLock::new();

/// Makes `world` this process's world, once; a second call is refused.
pub fn set_world(world: Box<dyn Collective>) -> Result<(), TrainError> {
    WORLD.set(world).map_err(|_| TrainError::Data {
        what: "distributed world".into(),
        detail: "already set: a process joins one job".into(),
    })
}

/// The process's world: the one [`set_world`] installed, else this process alone.
pub fn world() -> &'static dyn Collective {
    static SINGLE: SingleProcess = SingleProcess;
    WORLD.get().map_or(&SINGLE as &dyn Collective, |w| w.as_ref())
}

/// The contiguous rows of an `n`-sample batch that `rank` of `size` computes: sizes differ by
/// at most one, larger shards first (the rule of `parallel::Workers`' shards); empty for a rank
/// beyond the batch.
pub fn rank_rows(n: usize, rank: usize, size: usize) -> Range<usize> {
    let size = size.max(1);
    let (base, extra) = (n / size, n % size);
    let start = rank * base + rank.min(extra);
    let len = if rank < size { base + usize::from(rank < extra) } else { 0 };
    start.min(n)..(start + len).min(n)
}

/// Sums `grads` of `module`'s parameters over the ranks of `world`: every float parameter in
/// visiting order, a missing gradient counted as zeros, and a gradient registered afterwards
/// only where some rank had one (a parameter no rank touched stays without one, as in one
/// process). The identity on one rank.
pub fn all_reduce_gradients<M: Module>(
    module: &M,
    grads: GradientsParams,
    world: &dyn Collective,
) -> Result<GradientsParams, TrainError> {
    if world.size() == 1 {
        return Ok(grads);
    }
    let mut gather = Gather { grads: &grads, values: Vec::new(), present: Vec::new(), failed: None };
    module.visit(&mut gather);
    if let Some(e) = gather.failed {
        return Err(e);
    }
    let (mut values, mut present) = (gather.values, gather.present);
    world.all_reduce_sum_f32("the gradient all-reduce", &mut values)?;
    world.all_reduce_sum_f64("the gradient all-reduce", &mut present)?;
    let mut scatter = Scatter { grads, values: &values, present: &present, offset: 0, index: 0 };
    module.visit(&mut scatter);
    Ok(scatter.grads)
}

struct Gather<'a> {
    grads: &'a GradientsParams,
    values: Vec<f32>,
    present: Vec<f64>,
    failed: Option<TrainError>,
}

impl ModuleVisitor for Gather<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let len: usize = param.shape().num_elements();
        match self.grads.get::<D>(param.id) {
            Some(g) => match g.into_data().convert::<f32>().try_into_vec::<f32>() {
                Ok(v) if v.len() == len => {
                    self.values.extend(v);
                    self.present.push(1.0);
                }
                _ => {
                    self.failed.get_or_insert(TrainError::Data {
                        what: "gradient all-reduce".into(),
                        detail: format!("a gradient of {len} values could not be read back"),
                    });
                    self.values.extend(std::iter::repeat_n(0.0, len));
                    self.present.push(0.0);
                }
            },
            None => {
                self.values.extend(std::iter::repeat_n(0.0, len));
                self.present.push(0.0);
            }
        }
    }
}

struct Scatter<'a> {
    grads: GradientsParams,
    values: &'a [f32],
    present: &'a [f64],
    offset: usize,
    index: usize,
}

impl ModuleVisitor for Scatter<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let shape = param.shape();
        let len: usize = shape.num_elements();
        let values = &self.values[self.offset..self.offset + len];
        let present = self.present[self.index] > 0.0;
        self.offset += len;
        self.index += 1;
        let id: ParamId = param.id;
        self.grads.remove::<D>(id);
        if present {
            // Gradients live on the device without autodiff, as `backward` gives them.
            let device = param.val().device().without_autodiff();
            let g = Tensor::<D>::from_data(TensorData::new(values.to_vec(), shape), &device);
            self.grads.register::<D>(id, g);
        }
    }
}

/// Open MPI through the `mpi` crate (rsmpi): the world of a job launched by `mpirun` or `srun`.
///
/// Every collective starts with a rendezvous at rank 0: each rank reports its collective's
/// sequence number to rank 0 (a small point-to-point message), rank 0 waits for all of them
/// and releases the ranks. A rank that has not arrived within the wait of its [`Patience`]
/// (see [`Timeouts`]) is named in the error rank 0 returns; a rank that rank 0 does not release
/// in time names rank 0. A rank that dies is named by the launcher, which ends the job.
#[cfg(feature = "mpi")]
pub mod mpi {
    use std::sync::Mutex;
    use std::time::{Duration, Instant};

    use ::mpi::Tag;
    use ::mpi::collective::SystemOperation;
    use ::mpi::environment::Universe;
    use ::mpi::point_to_point::{Destination, Source};
    use ::mpi::topology::SimpleCommunicator;
    use ::mpi::traits::{Communicator, CommunicatorCollectives};

    use super::{Collective, Patience, Timeouts, TrainError};

    /// Tags of the rendezvous messages (point-to-point, apart from the collectives' own traffic).
    const ARRIVE: Tag = 0x7ac1;
    const RELEASE: Tag = 0x7ac2;

    pub use super::launched_by_mpi as launched;

    /// The MPI world as training sees it: its world communicator, used by one thread at a time
    /// (MPI initialized `MPI_THREAD_SERIALIZED`: training's collectives run on the thread of
    /// its loop, which is not the main thread; the lock, which also holds the collectives'
    /// sequence number, keeps two calls from overlapping).
    pub struct MpiWorld {
        seq: Mutex<u64>,
        rank: usize,
        size: usize,
        timeouts: Timeouts,
    }

    /// The MPI job of this process: keep it alive while training runs; dropping it finalizes
    /// MPI (`MPI_Finalize`, which every rank must reach for the job to end cleanly). A rank
    /// whose work failed ends the job with [`MpiJob::abort`] instead.
    pub struct MpiJob {
        /// This process's rank.
        pub rank: usize,
        /// Ranks in the job.
        pub size: usize,
        _universe: Universe,
    }

    impl MpiJob {
        /// Prints `error` as this rank's and ends the whole job (`MPI_Abort`): the other ranks
        /// may be waiting in a collective this rank will never reach.
        pub fn abort(&self, error: &dyn std::fmt::Display) -> ! {
            eprintln!("rank {} of {} stops the job: {error}", self.rank, self.size);
            SimpleCommunicator::world().abort(1)
        }
    }

    /// Initializes MPI and installs its world as the process's ([`super::set_world`]), with the
    /// waits of [`Timeouts::from_env`]. Refused where MPI cannot give serialized threading.
    pub fn init() -> Result<MpiJob, TrainError> {
        let timeouts = Timeouts::from_env()?;
        let (universe, threading) = ::mpi::initialize_with_threading(::mpi::Threading::Serialized)
            .ok_or_else(|| TrainError::Data { what: "MPI".into(), detail: "already initialized".into() })?;
        if threading < ::mpi::Threading::Serialized {
            return Err(TrainError::Data {
                what: "MPI".into(),
                detail: format!("the library gives {threading:?} threading; training needs Serialized"),
            });
        }
        let comm = universe.world();
        let (rank, size) = (comm.rank() as usize, comm.size() as usize);
        super::set_world(Box::new(MpiWorld { seq: Mutex::new(0), rank, size, timeouts }))?;
        Ok(MpiJob { rank, size, _universe: universe })
    }

    /// Polls `ready` until it holds or `limit` has passed (false), sleeping between polls
    /// (from 10 us, doubling to 1 ms).
    fn wait_until(limit: Duration, mut ready: impl FnMut() -> Result<bool, TrainError>) -> Result<bool, TrainError> {
        let (started, mut pause) = (Instant::now(), Duration::from_micros(10));
        loop {
            if ready()? {
                return Ok(true);
            }
            if started.elapsed() > limit {
                return Ok(false);
            }
            std::thread::sleep(pause);
            pause = (pause * 2).min(Duration::from_millis(1));
        }
    }

    impl MpiWorld {
        /// Runs collective `f` on the world communicator (a handle to `MPI_COMM_WORLD`, rebuilt
        /// per call: the handle is a raw pointer, not sendable between threads) under the lock,
        /// once every rank has arrived at it.
        fn collective<T>(
            &self,
            what: &str,
            patience: Patience,
            f: impl FnOnce(&SimpleCommunicator) -> T,
        ) -> Result<T, TrainError> {
            // A poisoned lock means a collective panicked mid-call: the job is lost either way.
            let mut seq = self.seq.lock().unwrap_or_else(|p| p.into_inner());
            *seq += 1;
            let comm = SimpleCommunicator::world();
            self.rendezvous(&comm, *seq, what, patience)?;
            Ok(f(&comm))
        }

        fn rendezvous(
            &self,
            comm: &SimpleCommunicator,
            seq: u64,
            what: &str,
            patience: Patience,
        ) -> Result<(), TrainError> {
            let limit = self.timeouts.of(patience);
            let fault = |rank: usize, detail: String| TrainError::Rank { rank, size: self.size, detail };
            let out_of_step = |rank: usize, theirs: u64| {
                fault(
                    rank,
                    format!(
                        "reached collective #{theirs} while rank 0 is at #{seq} ({what}): the ranks run different code paths"
                    ),
                )
            };
            if self.rank == 0 {
                let mut missing: Vec<usize> = (1..self.size).collect();
                let mut wrong = None;
                let arrived = wait_until(limit, || {
                    missing.retain(|&r| {
                        let p = comm.process_at_rank(r as i32);
                        if p.immediate_probe_with_tag(ARRIVE).is_none() {
                            return true;
                        }
                        let (theirs, _) = p.receive_with_tag::<u64>(ARRIVE);
                        if theirs != seq {
                            wrong.get_or_insert((r, theirs));
                        }
                        false
                    });
                    Ok(missing.is_empty() || wrong.is_some())
                })?;
                if let Some((r, theirs)) = wrong {
                    return Err(out_of_step(r, theirs));
                }
                if !arrived {
                    let others = match &missing[1..] {
                        [] => String::new(),
                        rest => format!(" (nor did ranks {rest:?})"),
                    };
                    return Err(fault(
                        missing[0],
                        format!(
                            "did not reach {what} (collective #{seq}) within {:.0} s{others}: it died, hung or fell behind ({})",
                            limit.as_secs_f64(),
                            match patience {
                                Patience::Step => Timeouts::STEP_VAR,
                                Patience::Phase => Timeouts::PHASE_VAR,
                            }
                        ),
                    ));
                }
                for r in 1..self.size {
                    comm.process_at_rank(r as i32).send_with_tag(&seq, RELEASE);
                }
                return Ok(());
            }
            let root = comm.process_at_rank(0);
            root.send_with_tag(&seq, ARRIVE);
            let mut released = None;
            // Rank 0 names a missing rank first: this rank waits a little longer.
            let grace = limit + limit / 10 + Duration::from_secs(1);
            wait_until(grace, || {
                if root.immediate_probe_with_tag(RELEASE).is_some() {
                    released = Some(root.receive_with_tag::<u64>(RELEASE).0);
                }
                Ok(released.is_some())
            })?;
            match released {
                Some(s) if s == seq => Ok(()),
                Some(s) => Err(out_of_step(0, s)),
                None => Err(fault(
                    0,
                    format!(
                        "did not release {what} (collective #{seq}) within {:.0} s: rank 0 hung, or waits for another rank",
                        grace.as_secs_f64()
                    ),
                )),
            }
        }
    }

    impl Collective for MpiWorld {
        fn rank(&self) -> usize {
            self.rank
        }

        fn size(&self) -> usize {
            self.size
        }

        fn all_reduce_sum_f32(&self, what: &str, values: &mut [f32]) -> Result<(), TrainError> {
            let send = values.to_vec();
            self.collective(what, Patience::Step, |c| c.all_reduce_into(&send[..], values, SystemOperation::sum()))
        }

        fn all_reduce_sum_f64(&self, what: &str, values: &mut [f64]) -> Result<(), TrainError> {
            let send = values.to_vec();
            self.collective(what, Patience::Step, |c| c.all_reduce_into(&send[..], values, SystemOperation::sum()))
        }

        fn barrier(&self, what: &str, patience: Patience) -> Result<(), TrainError> {
            self.collective(what, patience, |c| c.barrier())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rank_rows_cover_the_batch_like_the_worker_shards() {
        for (n, size) in [(8, 2), (7, 2), (5, 3), (1, 2), (0, 3), (9, 4)] {
            let rows: Vec<Range<usize>> = (0..size).map(|r| rank_rows(n, r, size)).collect();
            let covered: Vec<usize> = rows.iter().flat_map(|r| r.clone()).collect();
            assert_eq!(covered, (0..n).collect::<Vec<_>>(), "{n} rows over {size} ranks");
            let lens: Vec<usize> = rows.iter().map(|r| r.len()).collect();
            assert!(lens.windows(2).all(|w| w[0] >= w[1] && w[0] - w[1] <= 1), "{lens:?}");
        }
        assert_eq!(rank_rows(7, 0, 2), 0..4);
        assert_eq!(rank_rows(7, 1, 2), 4..7);
    }

    #[test]
    fn on_one_rank_the_all_reduce_is_the_identity() {
        use burn::nn::LinearConfig;
        let device = burn::tensor::Device::flex().autodiff();
        let m = LinearConfig::new(3, 2).init(&device);
        let y = m.forward(Tensor::<2>::ones([4, 3], &device)).sum();
        let grads = GradientsParams::from_grads(y.backward(), &m);
        let before = grads.get::<2>(m.weight.id).unwrap().into_data();
        let after = all_reduce_gradients(&m, grads, world()).unwrap();
        assert_eq!(after.get::<2>(m.weight.id).unwrap().into_data(), before);
    }

    /// A two-rank world inside one process: rank 1's contribution is fixed.
    struct Pretend {
        other_f32: Vec<f32>,
        other_f64: Vec<f64>,
    }

    impl Collective for Pretend {
        fn rank(&self) -> usize {
            0
        }
        fn size(&self) -> usize {
            2
        }
        fn all_reduce_sum_f32(&self, _: &str, v: &mut [f32]) -> Result<(), TrainError> {
            v.iter_mut().zip(&self.other_f32).for_each(|(a, b)| *a += b);
            Ok(())
        }
        fn all_reduce_sum_f64(&self, _: &str, v: &mut [f64]) -> Result<(), TrainError> {
            v.iter_mut().zip(&self.other_f64).for_each(|(a, b)| *a += b);
            Ok(())
        }
        fn barrier(&self, _: &str, _: Patience) -> Result<(), TrainError> {
            Ok(())
        }
    }

    #[test]
    fn gradients_are_summed_in_visiting_order_and_untouched_parameters_stay_without_one() {
        use burn::nn::LinearConfig;
        let device = burn::tensor::Device::flex().autodiff();
        let m = LinearConfig::new(2, 1).init(&device);
        // Weight [2, 1] then bias [1]; this rank has the weight's gradient only.
        let mut grads = GradientsParams::new();
        grads.register::<2>(m.weight.id, Tensor::from_floats([[1.0], [2.0]], &device).inner());
        let other = Pretend { other_f32: vec![10.0, 20.0, 0.0], other_f64: vec![1.0, 0.0] };
        let out = all_reduce_gradients(&m, grads, &other).unwrap();
        let w = out.get::<2>(m.weight.id).unwrap().into_data().convert::<f32>().try_into_vec::<f32>().unwrap();
        assert_eq!(w, [11.0, 22.0]);
        assert!(out.get::<1>(m.bias.as_ref().unwrap().id).is_none(), "no rank had a bias gradient");
    }
}
