//! The ranks of a data-parallel run: `mpirun -np N dppo train …` with the `mpi` feature, one
//! process otherwise.
//!
//! Every rank runs the same command. Each steps `env.num_envs / N` envs of its own (seeded by
//! rank) and learns from its own rollout; the learner sums each minibatch's gradient and KL and
//! the normaliser's moments over the ranks ([`dppo_rl::collective`]), so the weights stay the
//! same on every rank, which is checked from a hash at every checkpoint. Rank 0 alone holds the
//! run folder's lock and writes its logs, TensorBoard events and checkpoints; the curriculum
//! stays per rank and is saved per rank beside the checkpoint.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use anyhow::{Result, bail};
use dppo_rl::collective::{Collective, FNV_OFFSET, Solo, fnv1a};

/// The ranks of this process's run: the MPI world under `mpirun` (feature `mpi`), else one.
pub fn world() -> Result<Arc<dyn Collective>> {
    #[cfg(feature = "mpi")]
    {
        if let Some(w) = mpi_world::get() {
            return Ok(w);
        }
    }
    if let Some(n) = launched_ranks().filter(|&n| n > 1) {
        bail!(
            "started as one of {n} MPI ranks, but this dppo was built without MPI: build it with `cargo build --release --features mpi` (scripts/setup installs OpenMPI)"
        );
    }
    Ok(Arc::new(Solo))
}

/// A [`Collective`] that counts the time and bytes of the sums and gathers it passes on: what
/// data-parallel training spends communicating (`Perf/comm_s`, `Perf/comm_mb` per iteration).
#[derive(Debug)]
pub struct Metered {
    inner: Arc<dyn Collective>,
    nanos: AtomicU64,
    bytes: AtomicU64,
}

impl Metered {
    /// Counts the calls to `inner`.
    pub fn new(inner: Arc<dyn Collective>) -> Self {
        Self {
            inner,
            nanos: AtomicU64::new(0),
            bytes: AtomicU64::new(0),
        }
    }

    /// Seconds and megabytes (this rank's contribution) since the last call.
    pub fn take(&self) -> (f64, f64) {
        let ns = self.nanos.swap(0, Ordering::Relaxed);
        let b = self.bytes.swap(0, Ordering::Relaxed);
        (ns as f64 * 1e-9, b as f64 * 1e-6)
    }

    fn time<T>(&self, bytes: usize, f: impl FnOnce() -> T) -> T {
        let t = Instant::now();
        let out = f();
        self.nanos
            .fetch_add(t.elapsed().as_nanos() as u64, Ordering::Relaxed);
        self.bytes.fetch_add(bytes as u64, Ordering::Relaxed);
        out
    }
}

impl Collective for Metered {
    fn rank(&self) -> usize {
        self.inner.rank()
    }
    fn size(&self) -> usize {
        self.inner.size()
    }
    fn sum_f32(&self, values: &mut [f32]) {
        self.time(4 * values.len(), || self.inner.sum_f32(values))
    }
    fn sum_f64(&self, values: &mut [f64]) {
        self.time(8 * values.len(), || self.inner.sum_f64(values))
    }
    fn gather_u64(&self, value: u64) -> Vec<u64> {
        self.time(8, || self.inner.gather_u64(value))
    }
    fn gather_bytes(&self, bytes: &[u8]) -> Vec<Vec<u8>> {
        self.time(bytes.len(), || self.inner.gather_bytes(bytes))
    }
}

/// The rank count an MPI launcher announced in the environment (OpenMPI, MPICH, PMIx), if any.
fn launched_ranks() -> Option<usize> {
    ["OMPI_COMM_WORLD_SIZE", "PMI_SIZE", "PMIX_SIZE"]
        .iter()
        .find_map(|k| std::env::var(k).ok()?.parse().ok())
}

/// The seed rank `rank` of a run seeded `seed` builds and restarts its envs from: the run's own
/// for rank 0 (a run of one rank is the plain run), a derived one for the others.
pub fn env_seed(seed: u64, rank: usize) -> u64 {
    if rank == 0 {
        seed
    } else {
        seed ^ (rank as u64).wrapping_mul(0xD1B5_4A32_D192_ED03)
    }
}

/// The seed of rank `rank`'s action-sampling and shuffle streams after `it` iterations, in a
/// run of several ranks (they are put there at every checkpoint boundary).
pub fn stream_seed(seed: u64, rank: usize, it: u64) -> u64 {
    fnv1a(
        fnv1a(
            fnv1a(FNV_OFFSET, &seed.to_le_bytes()),
            &(rank as u64).to_le_bytes(),
        ),
        &it.to_le_bytes(),
    )
}

/// A hash of the running binary's bytes: ranks started from different builds are refused.
pub fn binary_hash() -> Result<u64> {
    let exe = std::env::current_exe()?;
    let bytes = std::fs::read(&exe)?;
    Ok(fnv1a(FNV_OFFSET, &bytes))
}

#[cfg(feature = "mpi")]
pub mod mpi_world {
    //! [`Collective`] over the MPI world.

    use std::sync::{Arc, OnceLock};

    use dppo_rl::collective::Collective;
    use mpi::collective::SystemOperation;
    use mpi::topology::SimpleCommunicator;
    use mpi::traits::*;

    /// The world communicator. MPI is initialised with `Threading::Funneled` and only the main
    /// thread calls it (the learner's collectives run between its parallel sections), so the
    /// handle may be shared with the worker threads that never use it.
    pub struct World(SimpleCommunicator);

    // SAFETY: see `World`: every MPI call is made on the main thread.
    unsafe impl Send for World {}
    // SAFETY: as above.
    unsafe impl Sync for World {}

    impl std::fmt::Debug for World {
        fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            write!(f, "MPI rank {} of {}", self.0.rank(), self.0.size())
        }
    }

    static WORLD: OnceLock<Arc<World>> = OnceLock::new();

    /// Initialises MPI; the universe it returns must live until the program ends (it finalises
    /// MPI when dropped).
    pub fn init() -> Option<mpi::environment::Universe> {
        let (universe, _) = mpi::initialize_with_threading(mpi::Threading::Funneled)?;
        let _ = WORLD.set(Arc::new(World(universe.world())));
        Some(universe)
    }

    /// The world, once [`init`] ran.
    pub fn get() -> Option<Arc<dyn Collective>> {
        WORLD.get().map(|w| w.clone() as Arc<dyn Collective>)
    }

    /// Ends every rank of the run (after this one printed why).
    pub fn abort() -> ! {
        match WORLD.get() {
            Some(w) => w.0.abort(1),
            None => std::process::exit(1),
        }
    }

    impl Collective for World {
        fn rank(&self) -> usize {
            self.0.rank() as usize
        }
        fn size(&self) -> usize {
            self.0.size() as usize
        }
        fn sum_f32(&self, values: &mut [f32]) {
            let local = values.to_vec();
            self.0
                .all_reduce_into(&local[..], values, SystemOperation::sum());
        }
        fn sum_f64(&self, values: &mut [f64]) {
            let local = values.to_vec();
            self.0
                .all_reduce_into(&local[..], values, SystemOperation::sum());
        }
        fn gather_u64(&self, value: u64) -> Vec<u64> {
            let mut all = vec![0u64; self.size()];
            self.0.all_gather_into(&value, &mut all[..]);
            all
        }
        fn gather_bytes(&self, bytes: &[u8]) -> Vec<Vec<u8>> {
            let lens = self.gather_u64(bytes.len() as u64);
            let longest = lens.iter().copied().max().unwrap_or(0) as usize;
            let mut padded = bytes.to_vec();
            padded.resize(longest, 0);
            let mut all = vec![0u8; longest * self.size()];
            self.0.all_gather_into(&padded[..], &mut all[..]);
            all.chunks(longest.max(1))
                .zip(&lens)
                .map(|(c, &n)| c[..n as usize].to_vec())
                .collect()
        }
    }
}
