//! A `VecEnv` pass-through that keeps the per-term episode statistics the runner does not report
//! (the env's `EpisodeInfo::extras`: reward terms per second, terrain level), for the logs.

use dppo_vecenv::{EnvSpec, Observations, StepOut, VecEnv};

/// Wraps an env and averages the extras of the episodes that end, until [`take`](Self::take).
pub struct EpisodeLog<'a, E: VecEnv> {
    env: &'a mut E,
    sums: Vec<(String, f64)>,
    count: usize,
}

impl<'a, E: VecEnv> EpisodeLog<'a, E> {
    /// Wraps `env`.
    pub fn new(env: &'a mut E) -> Self {
        Self {
            env,
            sums: Vec::new(),
            count: 0,
        }
    }

    /// The wrapped env.
    pub fn inner(&self) -> &E {
        self.env
    }

    /// The wrapped env, mutably.
    pub fn inner_mut(&mut self) -> &mut E {
        self.env
    }

    /// Means of every extra over the episodes since the last call; empty if none ended.
    pub fn take(&mut self) -> Vec<(String, f64)> {
        let n = self.count.max(1) as f64;
        let out = if self.count == 0 {
            Vec::new()
        } else {
            self.sums.iter().map(|(k, s)| (k.clone(), s / n)).collect()
        };
        self.sums.iter_mut().for_each(|(_, s)| *s = 0.0);
        self.count = 0;
        out
    }
}

impl<E: VecEnv> VecEnv for EpisodeLog<'_, E> {
    fn spec(&self) -> &EnvSpec {
        self.env.spec()
    }

    fn reset(&mut self) -> &Observations {
        self.env.reset()
    }

    fn step(&mut self, actions: &[f32]) -> StepOut<'_> {
        let out = self.env.step(actions);
        for ep in out.episodes {
            for (k, v) in &ep.extras {
                match self.sums.iter_mut().find(|(n, _)| n == k) {
                    Some((_, s)) => *s += v,
                    None => self.sums.push((k.clone(), *v)),
                }
            }
            self.count += 1;
        }
        out
    }
}
