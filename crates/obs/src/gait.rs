//! The periodic gait: a clock per episode, per-leg phase offsets, a swing ratio ρ, and the
//! *expected* swing/stance indicators of Siekmann et al.'s periodic reward composition.
//!
//! A leg swings while its phase `φ_leg = (φ + θ_leg) mod 1` lies in `[0, ρ)` and stands for the
//! rest of the cycle. The phase boundaries are uncertain: each is von Mises distributed around its
//! nominal value with concentration κ, so the indicator of "in swing" is the probability
//! `P(A < φ < B)` with `A ~ VM(0, κ)`, `B ~ VM(ρ, κ)` — smooth in φ, which shapes the reward.

use std::f64::consts::PI;

/// The von Mises distribution's CDF on `[-π, π]` for a fixed concentration κ.
///
/// There is no closed form; we use the Fourier series
/// `F(x) = (x + π)/2π + (1/π) Σ_j I_j(κ)/I_0(κ) · sin(j x)/j`,
/// with the Bessel ratios from Miller's backward recurrence (stable for every κ) computed once,
/// and `sin(j x)` by the Chebyshev recurrence (one `sin_cos` per evaluation).
#[derive(Clone, Debug)]
pub struct VonMisesCdf {
    kappa: f64,
    /// `I_j(κ) / (j · I_0(κ))` for j = 1..=n.
    coeffs: Vec<f64>,
}

impl VonMisesCdf {
    /// Prepares the series for concentration `kappa` (> 0).
    pub fn new(kappa: f64) -> Self {
        assert!(
            kappa > 0.0 && kappa.is_finite(),
            "von Mises concentration must be > 0"
        );
        // Terms decay like exp(-j²/2κ); this many keeps the tail below 1e-16.
        let n = (12.0 + 9.0 * kappa.sqrt()).ceil() as usize;
        // Backward recurrence for r_j = I_j / I_{j-1}: r_j = 1 / (2j/κ + r_{j+1}), started well
        // past n so the seed r = 0 has died out.
        let start = n + 40 + (2.0 * kappa) as usize;
        let mut ratios = vec![0.0; n + 1];
        let mut r = 0.0;
        for j in (1..=start).rev() {
            r = 1.0 / (2.0 * j as f64 / kappa + r);
            if j <= n {
                ratios[j] = r;
            }
        }
        let mut coeffs = Vec::with_capacity(n);
        let mut prod = 1.0;
        for (j, r) in ratios.iter().enumerate().take(n + 1).skip(1) {
            prod *= r;
            coeffs.push(prod / j as f64);
        }
        Self { kappa, coeffs }
    }

    /// The concentration κ.
    pub fn kappa(&self) -> f64 {
        self.kappa
    }

    /// `P(X ≤ x)` for `X ~ VM(0, κ)` and `x ∈ [-π, π]` (clamped outside).
    pub fn cdf(&self, x: f64) -> f64 {
        let x = x.clamp(-PI, PI);
        let (s1, c1) = x.sin_cos();
        let two_c = 2.0 * c1;
        let (mut s_prev, mut s) = (0.0, s1);
        let mut sum = 0.0;
        for &c in &self.coeffs {
            sum += c * s;
            let next = two_c * s - s_prev;
            s_prev = s;
            s = next;
        }
        ((x + PI) / (2.0 * PI) + sum / PI).clamp(0.0, 1.0)
    }

    /// `P(A < φ)` for a boundary `A ~ VM(a, κ)` on the unit cycle (phases in cycles, not rad):
    /// the boundary counts as passed when it lies within the half cycle before φ.
    pub fn passed(&self, phase: f64, boundary: f64) -> f64 {
        self.cdf(wrap_half(phase - boundary) * 2.0 * PI)
    }

    /// Expected indicator of `φ ∈ (a, b)` on the cycle, with von Mises boundaries.
    /// Computed on the shorter of the arc and its complement, so arcs over half a cycle work.
    pub fn expected_in_arc(&self, phase: f64, a: f64, b: f64) -> f64 {
        let len = (b - a).rem_euclid(1.0);
        if len <= 0.5 {
            self.passed(phase, a) * (1.0 - self.passed(phase, b))
        } else {
            1.0 - self.passed(phase, b) * (1.0 - self.passed(phase, a))
        }
    }
}

/// Wraps a phase difference (cycles) into `[-0.5, 0.5)`.
pub fn wrap_half(d: f64) -> f64 {
    (d + 0.5).rem_euclid(1.0) - 0.5
}

/// Gait parameters of one episode.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GaitParams {
    /// Seconds per gait cycle.
    pub cycle_time: f64,
    /// Fraction of the cycle each leg swings (ρ).
    pub swing_ratio: f64,
}

/// The gait clock of one env.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GaitClock {
    /// Current parameters.
    pub params: GaitParams,
    /// Global phase φ ∈ [0, 1).
    pub phase: f64,
    /// How fast the clock runs relative to `params.cycle_time` (1 unless a policy sets it).
    pub rate: f64,
    /// A leg began its swing since the rate was last set: under a per-swing phase rate the
    /// next [`GaitClock::set_rate`] takes effect (true on a new clock, so the first one does).
    pub swing_began: bool,
}

impl GaitClock {
    /// A clock at phase 0, running at its nominal rate.
    pub fn new(params: GaitParams) -> Self {
        Self {
            params,
            phase: 0.0,
            rate: 1.0,
            swing_began: true,
        }
    }

    /// Advances the clock by `dt` seconds (less than a cycle) at its current rate, noting
    /// whether a leg with one of `leg_offsets` began its swing (its phase passed 0).
    pub fn advance(&mut self, dt: f64, leg_offsets: &[f64]) {
        let before = self.phase;
        self.phase = (before + self.rate * dt / self.params.cycle_time).rem_euclid(1.0);
        let leg = |phase: f64, offset: f64| (phase + offset).rem_euclid(1.0);
        self.swing_began |= leg_offsets
            .iter()
            .any(|&o| leg(self.phase, o) < leg(before, o));
    }

    /// Sets the rate from the policy's phase-rate action `a`: `clamp(1 + a, lo, hi)`, 1 if `a`
    /// is not finite. `per_swing`: only when a leg began its swing since the last rate was
    /// set (so at the first policy step after it began) — the rate then holds for the whole
    /// step, so one action sets one step's length. Returns whether `a` was taken (always,
    /// unless `per_swing` and no swing began).
    pub fn set_rate(&mut self, a: f64, [lo, hi]: [f64; 2], per_swing: bool) -> bool {
        if per_swing && !self.swing_began {
            return false;
        }
        self.rate = if a.is_finite() {
            (1.0 + a).clamp(lo, hi)
        } else {
            1.0
        };
        self.swing_began = false;
        true
    }

    /// Seconds per cycle at the current rate: what the `cycle time` observation reads.
    pub fn effective_cycle_time(&self) -> f64 {
        self.params.cycle_time / self.rate
    }

    /// Phase of a leg with offset `offset` (cycles).
    pub fn leg_phase(&self, offset: f64) -> f64 {
        (self.phase + offset).rem_euclid(1.0)
    }

    /// `(E[I_swing], E[I_stance])` of a leg: swing is `[0, ρ)` of the leg's own phase.
    pub fn expected_indicators(&self, vm: &VonMisesCdf, offset: f64) -> (f64, f64) {
        let p = self.leg_phase(offset);
        let swing = vm.expected_in_arc(p, 0.0, self.params.swing_ratio);
        (swing, 1.0 - swing)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Reference values. κ < 50: scipy.stats.vonmises.cdf(x, κ). For κ ≥ 50 scipy switches to a
    /// normal approximation (off by ~3e-6), so those rows are adaptive quadrature of the density
    /// (scipy.integrate.quad, tolerance 1e-14).
    const REFERENCE: &[(f64, [f64; 8])] = &[
        (
            0.5,
            [
                0.012873844040111484,
                0.2715226591251791,
                0.45081600211939094,
                0.5,
                0.5123343484814336,
                0.5734725265508168,
                0.8161419605668438,
                0.9962240918325633,
            ],
        ),
        (
            2.0,
            [
                0.0013468622889360217,
                0.11042226304496744,
                0.3981795881553854,
                0.5,
                0.5257727941692231,
                0.6502649331069944,
                0.9571668483410242,
                0.9996067738234797,
            ],
        ),
        (
            10.0,
            [
                3.758492475580688e-10,
                0.0014108017064097256,
                0.2666172824250117,
                0.5,
                0.5619925766537855,
                0.8244824362995906,
                0.9999884638831653,
                0.9999999998929506,
            ],
        ),
        (
            50.0,
            [
                1.7715594808454923e-44,
                6.869235154586902e-12,
                0.0795243160683771,
                0.5,
                0.6378150493683008,
                0.9824837518194318,
                1.0,
                1.0,
            ],
        ),
        (
            200.0,
            [
                3.6198768164335594e-174,
                3.93637277741182e-42,
                0.0023867214501500627,
                0.5,
                0.760089384814429,
                0.9999880035826068,
                1.0,
                1.0,
            ],
        ),
    ];
    const XS: [f64; 8] = [-3.0, -1.0, -0.2, 0.0, 0.05, 0.3, 1.5, 3.1];

    #[test]
    fn von_mises_cdf_matches_reference_values() {
        for (kappa, values) in REFERENCE {
            let vm = VonMisesCdf::new(*kappa);
            for (x, want) in XS.iter().zip(values) {
                let got = vm.cdf(*x);
                assert!(
                    (got - want).abs() < 1e-6,
                    "κ={kappa} x={x}: {got} vs {want}"
                );
            }
        }
    }

    #[test]
    fn von_mises_cdf_is_monotone_and_bounded() {
        let vm = VonMisesCdf::new(25.0);
        let mut prev = 0.0;
        for i in 0..=1000 {
            let x = -PI + 2.0 * PI * i as f64 / 1000.0;
            let f = vm.cdf(x);
            assert!(f >= prev - 1e-12 && (0.0..=1.0).contains(&f));
            prev = f;
        }
        assert!(vm.cdf(-PI) < 1e-12 && vm.cdf(PI) > 1.0 - 1e-12);
    }

    #[test]
    fn indicators_follow_the_swing_window() {
        let vm = VonMisesCdf::new(50.0);
        let mut clock = GaitClock::new(GaitParams {
            cycle_time: 0.8,
            swing_ratio: 0.4,
        });
        clock.phase = 0.2; // middle of swing for offset 0
        let (sw, st) = clock.expected_indicators(&vm, 0.0);
        assert!(sw > 0.99 && st < 0.01, "{sw} {st}");
        clock.phase = 0.7; // middle of stance
        let (sw, _) = clock.expected_indicators(&vm, 0.0);
        assert!(sw < 0.01);
        // At a boundary the indicator is one half.
        clock.phase = 0.4;
        let (sw, _) = clock.expected_indicators(&vm, 0.0);
        assert!((sw - 0.5).abs() < 0.01, "{sw}");
        // The right leg, offset by half a cycle, is in stance while the left swings.
        clock.phase = 0.2;
        let (sw_r, _) = clock.expected_indicators(&vm, 0.5);
        assert!(sw_r < 0.01);
    }

    #[test]
    fn long_swing_arcs_are_handled() {
        let vm = VonMisesCdf::new(50.0);
        let clock = GaitClock {
            params: GaitParams {
                cycle_time: 0.5,
                swing_ratio: 0.7,
            },
            phase: 0.35,
            rate: 1.0,
            swing_began: false,
        };
        let (sw, _) = clock.expected_indicators(&vm, 0.0);
        assert!(sw > 0.99, "{sw}");
        let clock = GaitClock {
            phase: 0.85,
            ..clock
        };
        assert!(clock.expected_indicators(&vm, 0.0).0 < 0.01);
    }

    #[test]
    fn clock_advances_by_cycle_fraction() {
        let mut clock = GaitClock::new(GaitParams {
            cycle_time: 0.8,
            swing_ratio: 0.4,
        });
        for _ in 0..40 {
            clock.advance(0.02, &[0.0, 0.5]);
        }
        assert!(
            clock.phase.abs() < 1e-9 || (1.0 - clock.phase) < 1e-9,
            "{}",
            clock.phase
        );
    }

    #[test]
    fn a_slower_clock_stretches_the_cycle() {
        let mut clock = GaitClock::new(GaitParams {
            cycle_time: 0.8,
            swing_ratio: 0.4,
        });
        clock.rate = 0.5;
        assert!((clock.effective_cycle_time() - 1.6).abs() < 1e-12);
        for _ in 0..40 {
            clock.advance(0.02, &[0.0, 0.5]);
        }
        assert!((clock.phase - 0.5).abs() < 1e-9, "{}", clock.phase);
    }

    #[test]
    fn a_per_swing_rate_holds_until_the_next_swing_begins() {
        let offsets = [0.0, 0.5];
        let mut clock = GaitClock::new(GaitParams {
            cycle_time: 1.0,
            swing_ratio: 0.4,
        });
        clock.phase = 0.125;
        // A new clock takes the first rate.
        assert!(clock.set_rate(-0.5, [0.5, 1.5], true));
        assert_eq!(clock.rate, 0.5);
        // Held while no leg's swing begins: phase 0.125 → 0.4375 at half speed.
        for _ in 0..5 {
            clock.advance(0.125, &offsets);
            assert!(!clock.set_rate(0.4, [0.5, 1.5], true));
            assert_eq!(clock.rate, 0.5, "phase {}", clock.phase);
        }
        // The right leg (offset 0.5) begins its swing as the phase passes 0.5.
        clock.advance(0.125, &offsets);
        assert!(clock.swing_began && clock.phase == 0.5);
        assert!(clock.set_rate(0.4, [0.5, 1.5], true));
        assert_eq!(clock.rate, 1.4);
        // Every step without `per_swing`; a non-finite action runs the clock at 1.
        assert!(clock.set_rate(2.0, [0.5, 1.5], false));
        assert_eq!(clock.rate, 1.5);
        clock.set_rate(f64::NAN, [0.5, 1.5], false);
        assert_eq!(clock.rate, 1.0);
    }
}
