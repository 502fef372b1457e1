//! Empirical observation normalisation, one running mean / variance per observation group.
//!
//! As rsl_rl's `EmpiricalNormalization`: statistics are updated with every batch of raw
//! observations seen while collecting a rollout, frozen while the networks are updated, and
//! applied as `(x − mean) / (std + eps)` with `eps = 0.01` (a constant feature, e.g. a flat scan,
//! is then centred rather than blown up). The normaliser is part of the policy: deterministic
//! evaluation, export and deployment apply the same frozen statistics.
//!
//! Statistics are accumulated in f64 with Chan et al.'s parallel merge of the batch's mean and
//! variance into the running ones, which is exact for any batch size and does not drift over
//! millions of samples. The state serialises (count, mean, variance per group) so that resumed
//! training normalises exactly as the run that never stopped.

use dppo_vecenv::SignedPermutation;
use serde::{Deserialize, Serialize};

/// Options of the observation normaliser.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NormalizerConfig {
    /// Normalise observations at all.
    pub enabled: bool,
    /// Added to the standard deviation before dividing.
    pub eps: f32,
    /// Clip normalised values to ±clip; 0 disables clipping.
    pub clip: f32,
}

impl Default for NormalizerConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            eps: 1e-2,
            clip: 0.0,
        }
    }
}

/// Running mean and (population) variance of a `dim`-wide feature vector.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunningMeanStd {
    /// Samples merged so far.
    pub count: f64,
    /// Per-feature mean.
    pub mean: Vec<f64>,
    /// Per-feature population variance.
    pub var: Vec<f64>,
    #[serde(skip)]
    cache: Cache,
}

#[derive(Clone, Debug, Default, PartialEq)]
struct Cache {
    mean: Vec<f32>,
    inv_std: Vec<f32>,
    eps: f32,
}

impl RunningMeanStd {
    /// No samples yet: mean 0, variance 1.
    pub fn new(dim: usize) -> Self {
        let mut s = Self {
            count: 0.0,
            mean: vec![0.0; dim],
            var: vec![1.0; dim],
            cache: Cache::default(),
        };
        s.refresh(1e-2);
        s
    }

    /// Feature width.
    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// Merges the rows of `batch` (`[n × dim]`, row-major) into the statistics.
    pub fn update(&mut self, batch: &[f32], eps: f32) {
        let dim = self.dim();
        if dim == 0 || batch.is_empty() {
            return;
        }
        let n = batch.len() / dim;
        let nf = n as f64;
        let mut bmean = vec![0.0f64; dim];
        for row in batch.chunks_exact(dim) {
            for (m, &x) in bmean.iter_mut().zip(row) {
                *m += x as f64;
            }
        }
        bmean.iter_mut().for_each(|m| *m /= nf);
        let mut bvar = vec![0.0f64; dim];
        for row in batch.chunks_exact(dim) {
            for ((v, &x), &m) in bvar.iter_mut().zip(row).zip(&bmean) {
                let d = x as f64 - m;
                *v += d * d;
            }
        }
        bvar.iter_mut().for_each(|v| *v /= nf);
        self.merge(nf, bmean, bvar, eps);
    }

    /// Merges a batch of `n` samples with per-feature `mean` and population variance `var`
    /// (Chan et al.), e.g. the moments of several processes' batches summed together.
    pub fn merge(&mut self, n: f64, bmean: Vec<f64>, bvar: Vec<f64>, eps: f32) {
        let dim = self.dim();
        let nf = n;
        if dim == 0 || n <= 0.0 {
            return;
        }
        if self.count == 0.0 {
            self.mean = bmean;
            self.var = bvar;
        } else {
            let tot = self.count + nf;
            for i in 0..dim {
                let delta = bmean[i] - self.mean[i];
                let m2 =
                    self.var[i] * self.count + bvar[i] * nf + delta * delta * self.count * nf / tot;
                self.mean[i] += delta * nf / tot;
                self.var[i] = m2 / tot;
            }
        }
        self.count += nf;
        self.refresh(eps);
    }

    /// Makes the statistics those of the samples seen *and their mirror images* under `m`:
    /// `mean ← (mean + M·mean) / 2`, `var ← (var + P·var) / 2 + ((mean − M·mean) / 2)²` (`P` the
    /// permutation without signs). Normalising then commutes with the mirror, so a mirrored
    /// normalised row equals the normalised mirrored row.
    pub fn symmetrize(&mut self, m: &SignedPermutation, eps: f32) {
        debug_assert_eq!(m.len(), self.dim());
        // Each value and its partner (`src[src[i]] = i`, same sign) are updated together from
        // their old statistics, in place: this runs every step on the 3,500-wide history.
        for i in 0..self.dim() {
            let j = m.src[i];
            if j < i {
                continue;
            }
            let s = m.sign[i] as f64;
            let (mi, mj, vi, vj) = (self.mean[i], self.mean[j], self.var[i], self.var[j]);
            let (gap_i, gap_j) = (0.5 * (mi - s * mj), 0.5 * (mj - s * mi));
            self.mean[i] = 0.5 * (mi + s * mj);
            self.mean[j] = 0.5 * (mj + s * mi);
            self.var[i] = 0.5 * (vi + vj) + gap_i * gap_i;
            self.var[j] = 0.5 * (vj + vi) + gap_j * gap_j;
        }
        self.refresh(eps);
    }

    /// Recomputes the f32 factors used by [`normalize`](Self::normalize).
    pub fn refresh(&mut self, eps: f32) {
        self.cache.mean = self.mean.iter().map(|&m| m as f32).collect();
        self.cache.inv_std = self
            .var
            .iter()
            .map(|&v| 1.0 / (v.max(0.0).sqrt() as f32 + eps))
            .collect();
        self.cache.eps = eps;
    }

    /// Writes `(x − mean) / (std + eps)` (clipped to ±clip when clip > 0) of the rows of `x` into `out`.
    pub fn normalize(&self, x: &[f32], out: &mut [f32], clip: f32) {
        let dim = self.dim();
        debug_assert_eq!(x.len(), out.len());
        for (xr, or) in x.chunks_exact(dim).zip(out.chunks_exact_mut(dim)) {
            for i in 0..dim {
                let mut y = (xr[i] - self.cache.mean[i]) * self.cache.inv_std[i];
                if clip > 0.0 {
                    y = y.clamp(-clip, clip);
                }
                or[i] = y;
            }
        }
    }
}

/// One [`RunningMeanStd`] per observation group, applied to the groups the networks read.
#[derive(Clone, Debug, PartialEq)]
pub struct ObsNormalizer {
    cfg: NormalizerConfig,
    groups: Vec<(String, RunningMeanStd)>,
}

/// The serialisable state of an [`ObsNormalizer`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NormalizerState {
    /// Group name and its statistics, in the normaliser's order.
    pub groups: Vec<(String, RunningMeanStd)>,
}

impl ObsNormalizer {
    /// Fresh statistics for each `(group, dim)`.
    pub fn new(cfg: NormalizerConfig, groups: &[(String, usize)]) -> Self {
        let mut groups: Vec<(String, RunningMeanStd)> = groups
            .iter()
            .map(|(n, d)| (n.clone(), RunningMeanStd::new(*d)))
            .collect();
        for (_, s) in &mut groups {
            s.refresh(cfg.eps);
        }
        Self { cfg, groups }
    }

    /// The options.
    pub fn config(&self) -> &NormalizerConfig {
        &self.cfg
    }

    /// Statistics of group `i` (in construction order).
    pub fn stats(&self, i: usize) -> &RunningMeanStd {
        &self.groups[i].1
    }

    /// Updates group `i` with the rows of `raw` (no-op when normalisation is disabled).
    pub fn update(&mut self, i: usize, raw: &[f32]) {
        if self.cfg.enabled {
            let eps = self.cfg.eps;
            self.groups[i].1.update(raw, eps);
        }
    }

    /// Merges a batch's moments into group `i` (see [`RunningMeanStd::merge`]; no-op when
    /// normalisation is disabled).
    pub fn merge(&mut self, i: usize, n: f64, mean: Vec<f64>, var: Vec<f64>) {
        if self.cfg.enabled {
            let eps = self.cfg.eps;
            self.groups[i].1.merge(n, mean, var, eps);
        }
    }

    /// Symmetrises group `i` under the mirror `m` (see [`RunningMeanStd::symmetrize`]).
    pub fn symmetrize(&mut self, i: usize, m: &SignedPermutation) {
        if self.cfg.enabled {
            let eps = self.cfg.eps;
            self.groups[i].1.symmetrize(m, eps);
        }
    }

    /// Normalises the rows of `raw` for group `i` into `out` (a copy when disabled).
    pub fn normalize(&self, i: usize, raw: &[f32], out: &mut [f32]) {
        if self.cfg.enabled {
            self.groups[i].1.normalize(raw, out, self.cfg.clip);
        } else {
            out.copy_from_slice(raw);
        }
    }

    /// The serialisable state.
    pub fn state(&self) -> NormalizerState {
        NormalizerState {
            groups: self.groups.clone(),
        }
    }

    /// Restores a state saved by [`state`](Self::state); group names and widths must match.
    pub fn set_state(&mut self, state: NormalizerState) -> Result<(), String> {
        if state.groups.len() != self.groups.len() {
            return Err(format!(
                "normaliser has {} groups, the saved state {}",
                self.groups.len(),
                state.groups.len()
            ));
        }
        for ((name, cur), (sname, s)) in self.groups.iter().zip(&state.groups) {
            if name != sname || cur.dim() != s.dim() || s.var.len() != s.dim() {
                return Err(format!(
                    "normaliser group `{name}` (width {}) does not match saved `{sname}` (width {})",
                    cur.dim(),
                    s.dim()
                ));
            }
            if !s.count.is_finite() || s.mean.iter().chain(&s.var).any(|v| !v.is_finite()) {
                return Err(format!(
                    "normaliser group `{sname}` holds non-finite statistics"
                ));
            }
        }
        self.groups = state.groups;
        let eps = self.cfg.eps;
        for (_, s) in &mut self.groups {
            s.refresh(eps);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn symmetrized_statistics_are_those_of_the_rows_and_their_mirror_images() {
        let m = SignedPermutation {
            src: vec![1, 0, 2],
            sign: vec![1.0, 1.0, -1.0],
        };
        let rows: Vec<f32> = (0..30).map(|i| ((i * 13) % 7) as f32 * 0.3 + 0.2).collect();
        let mut mirrored = vec![0.0; rows.len()];
        m.apply_rows(&rows, &mut mirrored);
        let mut both = RunningMeanStd::new(3);
        both.update(&rows, 0.01);
        both.update(&mirrored, 0.01);
        let mut sym = RunningMeanStd::new(3);
        sym.update(&rows, 0.01);
        sym.symmetrize(&m, 0.01);
        for d in 0..3 {
            assert!((sym.mean[d] - both.mean[d]).abs() < 1e-9, "mean {d}");
            assert!((sym.var[d] - both.var[d]).abs() < 1e-9, "var {d}");
        }
        // Normalising now commutes with the mirror.
        let (mut a, mut b, mut c) = (vec![0.0; 3], vec![0.0; 3], vec![0.0; 3]);
        sym.normalize(&rows[..3], &mut a, 0.0);
        m.apply(&a, &mut b);
        m.apply(&rows[..3], &mut a);
        sym.normalize(&a, &mut c, 0.0);
        for d in 0..3 {
            assert!((b[d] - c[d]).abs() < 1e-5);
        }
    }

    #[test]
    fn chan_merge_equals_statistics_of_all_rows() {
        let rows: Vec<f32> = (0..40)
            .map(|i| ((i * 37) % 11) as f32 * 0.5 - 1.0)
            .collect();
        let mut s = RunningMeanStd::new(2);
        s.update(&rows[..6], 0.01);
        s.update(&rows[6..20], 0.01);
        s.update(&rows[20..], 0.01);
        for d in 0..2 {
            let col: Vec<f64> = rows.iter().skip(d).step_by(2).map(|&x| x as f64).collect();
            let m = col.iter().sum::<f64>() / col.len() as f64;
            let v = col.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / col.len() as f64;
            assert!((s.mean[d] - m).abs() < 1e-12);
            assert!((s.var[d] - v).abs() < 1e-12);
        }
        assert_eq!(s.count, 20.0);
    }

    #[test]
    fn normalize_uses_std_plus_eps_and_state_round_trips() {
        let mut n = ObsNormalizer::new(NormalizerConfig::default(), &[("a".into(), 1)]);
        n.update(0, &[1.0, 3.0]);
        let mut out = [0.0f32; 2];
        n.normalize(0, &[3.0, 2.0], &mut out);
        assert!((out[0] - 1.0 / 1.01).abs() < 1e-6);
        assert_eq!(out[1], 0.0);
        let json = serde_json::to_string(&n.state()).unwrap();
        let mut m = ObsNormalizer::new(NormalizerConfig::default(), &[("a".into(), 1)]);
        m.set_state(serde_json::from_str(&json).unwrap()).unwrap();
        let mut out2 = [0.0f32; 2];
        m.normalize(0, &[3.0, 2.0], &mut out2);
        assert_eq!(out, out2);
        let mut bad = ObsNormalizer::new(NormalizerConfig::default(), &[("b".into(), 1)]);
        assert!(bad.set_state(n.state()).is_err());
    }
}
