//! Data-parallel minibatches: the rows of one minibatch split into contiguous shards, each
//! shard's forward and backward run on its own single-threaded pool, the gradients summed
//! weighted by shard size.
//!
//! Why: at two threads every layer's gemm, bias pass and element-wise op is split across both
//! cores and joined at a barrier, hundreds of times per minibatch, and the narrow layers (18–32
//! outputs) hardly split at all. Two single-threaded updates side by side learned 1.42× the
//! samples per second of one two-threaded update (`dppo bench learn`, 24.1k against 16.9k, same
//! machine, other jobs paused): each shard keeps one core busy from its first layer to its last.
//!
//! Every loss of the update is a mean over rows, so `Σ_s (n_s / n) · ∇L_s` is the gradient of the
//! whole minibatch's loss; a row-independent term (the entropy bonus) enters every shard once and
//! the weights sum to one. The result differs from the unsharded gradient by float rounding only,
//! and depends on the number of shards, which is fixed by the thread count: the same seed and
//! thread count give the same run.

use std::ops::Range;

use candle_core::backprop::GradStore;
use candle_core::{Tensor, Var};

use crate::{Error, Result};

/// Fewest rows per shard: below this the per-shard overhead outweighs the parallelism.
pub const MIN_SHARD_ROWS: usize = 512;

/// One single-threaded rayon pool per shard, built by [`ShardPools::ensure`].
#[derive(Debug, Default)]
pub struct ShardPools {
    pools: Vec<rayon::ThreadPool>,
}

impl ShardPools {
    /// How many shards `rows` rows split into on the current rayon pool: one per thread, each
    /// at least [`MIN_SHARD_ROWS`] rows (so one for a single thread or a small minibatch).
    pub fn shards_for(rows: usize) -> usize {
        rayon::current_num_threads()
            .min(rows / MIN_SHARD_ROWS)
            .max(1)
    }

    /// Makes sure there are pools for `shards` shards (built once, kept for later calls).
    pub fn ensure(&mut self, shards: usize) -> Result<()> {
        while self.pools.len() < shards {
            let shard = self.pools.len();
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(1)
                .thread_name(move |_| format!("dppo-shard-{shard}"))
                .build()
                .map_err(|e| Error::Config(format!("cannot start a shard thread: {e}")))?;
            self.pools.push(pool);
        }
        Ok(())
    }

    /// Runs `f` on every range of `ranges` at once, each on its own single-threaded pool (so the
    /// kernels inside see one thread), and returns the results in range order. One range runs on
    /// the calling thread's pool, as an unsharded call would.
    ///
    /// # Panics
    /// If there are more ranges than pools ([`ShardPools::ensure`]).
    pub fn run<T, F>(&self, ranges: &[Range<usize>], f: F) -> Result<Vec<T>>
    where
        T: Send,
        F: Fn(Range<usize>) -> Result<T> + Sync,
    {
        if ranges.len() <= 1 {
            return ranges.iter().map(|r| f(r.clone())).collect();
        }
        let pools = &self.pools[..ranges.len()];
        let f = &f;
        std::thread::scope(|s| {
            let rest: Vec<_> = ranges[1..]
                .iter()
                .zip(&pools[1..])
                .map(|(r, pool)| s.spawn(move || pool.install(|| f(r.clone()))))
                .collect();
            let mut out = vec![pools[0].install(|| f(ranges[0].clone()))];
            for h in rest {
                out.push(h.join().unwrap_or_else(|p| std::panic::resume_unwind(p)));
            }
            out.into_iter().collect()
        })
    }
}

/// `rows` split into `shards` contiguous ranges whose lengths differ by at most one.
pub fn shard_ranges(rows: usize, shards: usize) -> Vec<Range<usize>> {
    let k = shards.max(1);
    (0..k).map(|s| s * rows / k..(s + 1) * rows / k).collect()
}

/// `Σ_s w_s · g_s` for every var, written into the first store (a var missing from a shard's
/// store contributes zero there). With a single store it is returned unchanged.
pub fn combine_grads(
    mut stores: Vec<GradStore>,
    weights: &[f64],
    vars: &[Var],
) -> Result<GradStore> {
    if stores.len() <= 1 {
        return stores
            .pop()
            .ok_or_else(|| Error::Config("no gradients to combine".into()));
    }
    let mut first = stores.remove(0);
    for v in vars {
        let t = v.as_tensor();
        let mut sum: Option<Tensor> = match first.get(t) {
            Some(g) => Some((g * weights[0])?),
            None => None,
        };
        for (store, &w) in stores.iter().zip(&weights[1..]) {
            if let Some(g) = store.get(t) {
                let g = (g * w)?;
                sum = Some(match sum {
                    Some(s) => (s + g)?,
                    None => g,
                });
            }
        }
        if let Some(s) = sum {
            first.insert(t, s);
        }
    }
    Ok(first)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_cover_the_rows_once_and_evenly() {
        let r = shard_ranges(10, 3);
        assert_eq!(r, vec![0..3, 3..6, 6..10]);
        assert_eq!(shard_ranges(7, 1), vec![0..7]);
        assert_eq!(shard_ranges(0, 2), vec![0..0, 0..0]);
    }

    #[test]
    fn each_shard_runs_on_one_thread_and_results_keep_their_order() {
        let mut pools = ShardPools::default();
        let ranges = shard_ranges(9, 3);
        pools.ensure(3).unwrap();
        let out = pools
            .run(&ranges, |r| Ok((r.start, rayon::current_num_threads())))
            .unwrap();
        assert_eq!(out, vec![(0, 1), (3, 1), (6, 1)]);
    }

    #[test]
    fn an_error_in_any_shard_is_returned() {
        let mut pools = ShardPools::default();
        let ranges = shard_ranges(4, 2);
        pools.ensure(2).unwrap();
        let out: Result<Vec<()>> = pools.run(&ranges, |r| {
            if r.start == 2 {
                Err(Error::Config("shard 1 failed".into()))
            } else {
                Ok(())
            }
        });
        assert!(out.unwrap_err().to_string().contains("shard 1 failed"));
    }
}
