//! Left–right mirror maps of an env's observations and actions.
//!
//! A bipedal robot that is symmetric about its sagittal plane gives, for every transition
//! `(s, a)`, an equally valid mirrored one `(M_s s, M_a a)`: the same motion seen in a mirror.
//! Learners use this to double their data (rsl_rl's symmetry augmentation for bipeds) and so
//! learn a symmetric gait. Every map here is a *signed permutation*, `y[i] = sign[i] · x[src[i]]`,
//! which covers everything a reflection does to a robot's signals: left and right joints trade
//! places, roll and yaw angles change sign, lateral velocities flip, the gait clock of a
//! two-legged alternating gait moves by half a cycle (`sin`, `cos` change sign).

use std::collections::BTreeMap;

/// `y[i] = sign[i] · x[src[i]]` over vectors of one width.
#[derive(Clone, Debug, PartialEq)]
pub struct SignedPermutation {
    /// Source index of every output value.
    pub src: Vec<usize>,
    /// Sign of every output value (±1).
    pub sign: Vec<f32>,
}

impl SignedPermutation {
    /// The identity of width `n`.
    pub fn identity(n: usize) -> Self {
        Self {
            src: (0..n).collect(),
            sign: vec![1.0; n],
        }
    }

    /// Width of the vectors it maps.
    pub fn len(&self) -> usize {
        self.src.len()
    }

    /// True for the empty map.
    pub fn is_empty(&self) -> bool {
        self.src.is_empty()
    }

    /// Appends `other` acting on the next `other.len()` values (block-diagonal concatenation).
    pub fn append(&mut self, other: &SignedPermutation) {
        let at = self.src.len();
        self.src.extend(other.src.iter().map(|&s| s + at));
        self.sign.extend_from_slice(&other.sign);
    }

    /// The same map repeated `times` times side by side (e.g. over the frames of a history).
    pub fn repeat(&self, times: usize) -> Self {
        let mut out = Self {
            src: Vec::with_capacity(self.len() * times),
            sign: Vec::with_capacity(self.len() * times),
        };
        for _ in 0..times {
            out.append(self);
        }
        out
    }

    /// Checks that it is a signed permutation that undoes itself (a reflection applied twice is
    /// the identity): `src` is a permutation with `src[src[i]] = i`, signs are ±1 and agree on
    /// both ends of a swap.
    pub fn validate(&self) -> Result<(), String> {
        let n = self.src.len();
        if self.sign.len() != n {
            return Err(format!("{} sources but {} signs", n, self.sign.len()));
        }
        for (i, (&s, &g)) in self.src.iter().zip(&self.sign).enumerate() {
            if s >= n {
                return Err(format!("value {i} reads index {s} of a width-{n} vector"));
            }
            if g != 1.0 && g != -1.0 {
                return Err(format!("value {i} has sign {g}, not ±1"));
            }
            if self.src[s] != i || self.sign[s] != g {
                return Err(format!(
                    "value {i} reads {s}, which does not map back to {i} with the same sign"
                ));
            }
        }
        Ok(())
    }

    /// `out = M · x` for one vector (`x` and `out` of width [`len`](Self::len)).
    pub fn apply(&self, x: &[f32], out: &mut [f32]) {
        debug_assert_eq!(x.len(), self.len());
        debug_assert_eq!(out.len(), self.len());
        for ((o, &s), &g) in out.iter_mut().zip(&self.src).zip(&self.sign) {
            *o = g * x[s];
        }
    }

    /// `M · x` for every row of the row-major `[rows × len]` buffer `x`, into `out`.
    pub fn apply_rows(&self, x: &[f32], out: &mut [f32]) {
        let w = self.len();
        if w == 0 {
            return;
        }
        for (xr, or) in x.chunks_exact(w).zip(out.chunks_exact_mut(w)) {
            self.apply(xr, or);
        }
    }
}

/// The mirror maps of an env: one per observation group (by name) and one for the actions.
#[derive(Clone, Debug, PartialEq)]
pub struct Mirror {
    /// Map of each observation group, by group name.
    pub groups: BTreeMap<String, SignedPermutation>,
    /// Map of the actions.
    pub actions: SignedPermutation,
}

impl Mirror {
    /// The map of group `name`.
    pub fn group(&self, name: &str) -> Option<&SignedPermutation> {
        self.groups.get(name)
    }

    /// Checks every map (see [`SignedPermutation::validate`]), naming the one at fault.
    pub fn validate(&self) -> Result<(), String> {
        self.actions
            .validate()
            .map_err(|e| format!("mirror of the actions: {e}"))?;
        for (name, m) in &self.groups {
            m.validate()
                .map_err(|e| format!("mirror of group `{name}`: {e}"))?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn swap_with_sign() -> SignedPermutation {
        // [a, b, c] → [b, a, −c]
        SignedPermutation {
            src: vec![1, 0, 2],
            sign: vec![1.0, 1.0, -1.0],
        }
    }

    #[test]
    fn applies_and_undoes_itself() {
        let m = swap_with_sign();
        m.validate().unwrap();
        let x = [1.0, 2.0, 3.0];
        let mut y = [0.0; 3];
        m.apply(&x, &mut y);
        assert_eq!(y, [2.0, 1.0, -3.0]);
        let mut z = [0.0; 3];
        m.apply(&y, &mut z);
        assert_eq!(z, x);
    }

    #[test]
    fn repeat_and_rows_act_per_block() {
        let m = swap_with_sign().repeat(2);
        m.validate().unwrap();
        let x = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
        let mut y = [0.0; 6];
        m.apply(&x, &mut y);
        assert_eq!(y, [2.0, 1.0, -3.0, 5.0, 4.0, -6.0]);
        let mut r = [0.0; 6];
        swap_with_sign().apply_rows(&x, &mut r);
        assert_eq!(r, y);
    }

    #[test]
    fn rejects_maps_that_are_not_reflections() {
        let cycle = SignedPermutation {
            src: vec![1, 2, 0],
            sign: vec![1.0; 3],
        };
        assert!(cycle.validate().unwrap_err().contains("does not map back"));
        let mixed = SignedPermutation {
            src: vec![1, 0],
            sign: vec![1.0, -1.0],
        };
        assert!(mixed.validate().is_err());
        let out_of_range = SignedPermutation {
            src: vec![0, 5],
            sign: vec![1.0, 1.0],
        };
        assert!(out_of_range.validate().unwrap_err().contains("index 5"));
        assert!(SignedPermutation::identity(4).validate().is_ok());
    }
}
