//! The processes that train one policy together (data-parallel PPO), as the learner sees them.
//!
//! Each process (a *rank*) steps its own envs and learns from its own rollout; what makes them
//! one run is a handful of sums over ranks: the gradient of every minibatch (weighted by its
//! rows), the minibatch's KL for the adaptive learning rate and whether any rank's gradient was
//! non-finite, and the observation normaliser's batch moments. Every rank gets the same sums, so
//! every rank takes the same optimiser step and the weights stay identical — which
//! [`check_same`] verifies from a hash. The runner never talks to MPI itself: `dppo train`
//! hands it an implementation of [`Collective`] (`dppo-cli`'s `mpi` feature), and [`Solo`] —
//! one rank, every sum the value itself — leaves a single process's numbers untouched.

use std::fmt::Debug;

use crate::{Error, Result};

/// Sums and gathers over the ranks of a run. Every call is collective: every rank makes the
/// same calls in the same order, and each returns only when all have made it.
pub trait Collective: Debug + Send + Sync {
    /// This process's rank, `0..size()`.
    fn rank(&self) -> usize;
    /// Number of ranks.
    fn size(&self) -> usize;
    /// Replaces `values` by their element-wise sum over ranks (the same on every rank).
    fn sum_f32(&self, values: &mut [f32]);
    /// Replaces `values` by their element-wise sum over ranks (the same on every rank).
    fn sum_f64(&self, values: &mut [f64]);
    /// Every rank's `value`, in rank order, on every rank.
    fn gather_u64(&self, value: u64) -> Vec<u64>;
    /// Every rank's `bytes`, in rank order, on every rank.
    fn gather_bytes(&self, bytes: &[u8]) -> Vec<Vec<u8>>;
}

/// A run of one process: every sum is the value itself.
#[derive(Clone, Copy, Debug, Default)]
pub struct Solo;

impl Collective for Solo {
    fn rank(&self) -> usize {
        0
    }
    fn size(&self) -> usize {
        1
    }
    fn sum_f32(&self, _: &mut [f32]) {}
    fn sum_f64(&self, _: &mut [f64]) {}
    fn gather_u64(&self, value: u64) -> Vec<u64> {
        vec![value]
    }
    fn gather_bytes(&self, bytes: &[u8]) -> Vec<Vec<u8>> {
        vec![bytes.to_vec()]
    }
}

/// Checks that every rank holds the same `value` (a hash of its `what`: "weights", "config");
/// the error names the first rank that differs from rank 0. Collective.
pub fn check_same(comm: &dyn Collective, value: u64, what: &str) -> Result<()> {
    let all = comm.gather_u64(value);
    match all.iter().position(|&v| v != all[0]) {
        None => Ok(()),
        Some(r) => Err(Error::Config(format!(
            "rank {r} differs from rank 0 in its {what} (hash {:016x} against {:016x})",
            all[r], all[0]
        ))),
    }
}

/// FNV-1a over `bytes`, continuing from `hash` (start from [`FNV_OFFSET`]): a hash that is the
/// same on every host, for [`check_same`].
pub fn fnv1a(hash: u64, bytes: &[u8]) -> u64 {
    bytes.iter().fold(hash, |h, &b| {
        (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// The starting value of [`fnv1a`].
pub const FNV_OFFSET: u64 = 0xcbf2_9ce4_8422_2325;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_rank_sums_and_gathers_itself() {
        let mut v = [1.5f32, -2.0];
        Solo.sum_f32(&mut v);
        assert_eq!(v, [1.5, -2.0]);
        assert_eq!(Solo.gather_u64(7), [7]);
        assert_eq!(Solo.gather_bytes(b"ab"), [b"ab".to_vec()]);
        check_same(&Solo, 3, "weights").unwrap();
        assert_ne!(fnv1a(FNV_OFFSET, b"a"), fnv1a(FNV_OFFSET, b"b"));
    }
}
