//! The paper's table "Comparison of Different Methods" of `dppo compare`, measured: for every stage-2 method,
//! over its seeds, **training difficulty** (env steps from which the evaluation return stays at ≥ 90 % of the teacher's
//! return at nominal noise), **control performance** (success and tracking error at nominal
//! noise) and **noise robustness** (success at 0, 0.5, 1, 2 and 3 × nominal noise and the area
//! under that curve); where measured, the mean success over each family of the robustness
//! suite's perturbations (friction, payload, motor, latency, noise, push).
//!
//! The measurements of each run come in as a [`RunResult`]; [`Comparison::new`] checks that the
//! runs are complete and comparable (one budget, the same noise scales) and aggregates them per
//! method as mean ± sample standard deviation over seeds.

use std::fmt::Write as _;

use serde::{Deserialize, Serialize};

use anyhow::{Result, bail};
use dppo_rl::algorithms::StudentMethod;

/// The noise scales (× nominal) of the robustness curve.
pub const NOISE_SCALES: [f64; 5] = [0.0, 0.5, 1.0, 2.0, 3.0];

/// Fraction of the teacher's return that counts as "trained".
pub const REACH_FRACTION: f64 = 0.9;

/// What was measured of one finished student run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunResult {
    /// Method.
    pub method: StudentMethod,
    /// Seed.
    pub seed: u64,
    /// Env steps the run was given.
    pub budget_env_steps: u64,
    /// Env steps the run collected (equal to the budget when finished).
    pub env_steps: u64,
    /// `(env steps, evaluation return at nominal noise)` during training, in step order.
    pub curve: Vec<(u64, f64)>,
    /// `(noise scale, success rate, mean return)` of the final policy.
    pub robustness: Vec<(f64, f64, f64)>,
    /// Velocity-tracking error at nominal noise (m/s), where the task tracks a command.
    pub tracking_error: Option<f64>,
    /// Success at nominal settings with the scan read from the simulated elevation map
    /// (depth camera → map) instead of the noise model, where the task has one.
    #[serde(default)]
    pub map_success: Option<f64>,
    /// `(perturbation family, mean success over its rows)` of the robustness suite, where
    /// the task has one (`nominal` first, then the families in the suite's order).
    #[serde(default)]
    pub family_success: Vec<(String, f64)>,
}

impl RunResult {
    /// Env steps from which the evaluation return stays at or above `target` to the end of
    /// the run (`None`: it ends below). A run that reaches the target and falls back has not
    /// been trained to it.
    pub fn steps_to_reach(&self, target: f64) -> Option<u64> {
        steps_from_which(&self.curve, target)
    }

    /// Success rate at `scale` × nominal noise.
    pub fn success_at(&self, scale: f64) -> Option<f64> {
        self.robustness
            .iter()
            .find(|r| (r.0 - scale).abs() < 1e-9)
            .map(|r| r.1)
    }

    /// Area under the success-vs-noise-scale curve (trapezoids), divided by the scale range:
    /// 1 for a policy that never fails at any noise level.
    pub fn robustness_auc(&self) -> f64 {
        let r = &self.robustness;
        if r.len() < 2 {
            return r.first().map_or(f64::NAN, |x| x.1);
        }
        let area: f64 = r
            .windows(2)
            .map(|w| 0.5 * (w[0].1 + w[1].1) * (w[1].0 - w[0].0))
            .sum();
        area / (r[r.len() - 1].0 - r[0].0)
    }
}

/// The env steps of `curve` (`(env steps, value)` in step order) from which its value stays
/// at or above `target` to its end (`None`: it ends below). A curve that reaches the target
/// and falls back has not reached it.
pub fn steps_from_which(curve: &[(u64, f64)], target: f64) -> Option<u64> {
    // NaN counts as below.
    let below = curve
        .iter()
        .rposition(|(_, r)| r.partial_cmp(&target).is_none_or(|o| o.is_lt()));
    match below {
        None => curve.first().map(|c| c.0),
        Some(k) => curve.get(k + 1).map(|c| c.0),
    }
}

/// Mean, sample standard deviation (0 for one value), least and greatest over seeds.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Spread {
    /// Mean.
    pub mean: f64,
    /// Sample standard deviation.
    pub std: f64,
    /// Values it summarises.
    pub n: usize,
    /// Least value (NaN for none).
    #[serde(default = "nan")]
    pub min: f64,
    /// Greatest value (NaN for none).
    #[serde(default = "nan")]
    pub max: f64,
}

fn nan() -> f64 {
    f64::NAN
}

impl Spread {
    /// Of `values` (NaN mean for none).
    pub fn of(values: &[f64]) -> Self {
        let n = values.len();
        let mean = values.iter().sum::<f64>() / n as f64;
        let std = if n > 1 {
            (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt()
        } else {
            0.0
        };
        let min = values.iter().copied().fold(f64::NAN, f64::min);
        let max = values.iter().copied().fold(f64::NAN, f64::max);
        Self {
            mean,
            std,
            n,
            min,
            max,
        }
    }
}

/// One method's row of the table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MethodRow {
    /// Method.
    pub method: StudentMethod,
    /// Seeds it ran with.
    pub seeds: Vec<u64>,
    /// Env steps to reach [`REACH_FRACTION`] of the teacher's return, over the seeds that did.
    pub steps_to_reach: Option<Spread>,
    /// Seeds that reached it within the budget.
    pub reached: usize,
    /// Success at nominal noise.
    pub success: Spread,
    /// Tracking error at nominal noise, where measured.
    pub tracking_error: Option<Spread>,
    /// Success through the elevation-map pipeline, where measured.
    pub map_success: Option<Spread>,
    /// Success per noise scale (the order of [`Comparison::noise_scales`]).
    pub success_by_scale: Vec<Spread>,
    /// Area under the success-vs-noise curve.
    pub robustness_auc: Spread,
    /// Success per perturbation family of the robustness suite (empty unless every run of
    /// the table measured the same families).
    #[serde(default)]
    pub success_by_family: Vec<(String, Spread)>,
}

/// The measured comparison.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Comparison {
    /// The teacher's evaluation return at nominal noise (the reference of training difficulty).
    pub teacher_return: f64,
    /// Env-step budget every run had.
    pub budget_env_steps: u64,
    /// Noise scales of the robustness columns.
    pub noise_scales: Vec<f64>,
    /// One row per method, in [`StudentMethod::ALL`] order.
    pub rows: Vec<MethodRow>,
}

impl Comparison {
    /// Aggregates `runs` (at least one); fails on unfinished runs, different budgets or
    /// different noise scales, naming the run.
    pub fn new(runs: &[(String, RunResult)], teacher_return: f64) -> Result<Self> {
        let Some((first_name, first)) = runs.first() else {
            bail!("compare: no runs given");
        };
        if !teacher_return.is_finite() {
            bail!("compare: the teacher's return is not finite");
        }
        let scales: Vec<f64> = first.robustness.iter().map(|r| r.0).collect();
        for (name, r) in runs {
            if r.env_steps < r.budget_env_steps {
                bail!(
                    "compare: run {name} is incomplete ({} of {} env steps)",
                    r.env_steps,
                    r.budget_env_steps
                );
            }
            if r.budget_env_steps != first.budget_env_steps {
                bail!(
                    "compare: run {name} had a budget of {} env steps, {first_name} {}: \
                     methods must be compared at one budget",
                    r.budget_env_steps,
                    first.budget_env_steps
                );
            }
            let s: Vec<f64> = r.robustness.iter().map(|x| x.0).collect();
            if s != scales || s.is_empty() {
                bail!(
                    "compare: run {name} was measured at noise scales {s:?}, {first_name} at {scales:?}"
                );
            }
            if r.success_at(1.0).is_none() {
                bail!("compare: run {name} has no measurement at nominal noise (scale 1)");
            }
        }
        // The robustness families, when every run has the same ones.
        let families: Vec<String> = first.family_success.iter().map(|f| f.0.clone()).collect();
        let families = if runs
            .iter()
            .all(|(_, r)| r.family_success.iter().map(|f| &f.0).eq(families.iter()))
        {
            families
        } else {
            Vec::new()
        };
        let target = REACH_FRACTION * teacher_return;
        let mut rows = Vec::new();
        for method in StudentMethod::ALL {
            let mine: Vec<&RunResult> = runs
                .iter()
                .map(|(_, r)| r)
                .filter(|r| r.method == method)
                .collect();
            if mine.is_empty() {
                continue;
            }
            let reach: Vec<f64> = mine
                .iter()
                .filter_map(|r| r.steps_to_reach(target))
                .map(|s| s as f64)
                .collect();
            let tracking: Vec<f64> = mine.iter().filter_map(|r| r.tracking_error).collect();
            let map: Vec<f64> = mine.iter().filter_map(|r| r.map_success).collect();
            rows.push(MethodRow {
                method,
                seeds: mine.iter().map(|r| r.seed).collect(),
                reached: reach.len(),
                steps_to_reach: (!reach.is_empty()).then(|| Spread::of(&reach)),
                success: Spread::of(
                    &mine
                        .iter()
                        .map(|r| r.success_at(1.0).unwrap_or(f64::NAN))
                        .collect::<Vec<_>>(),
                ),
                tracking_error: (tracking.len() == mine.len()).then(|| Spread::of(&tracking)),
                map_success: (map.len() == mine.len()).then(|| Spread::of(&map)),
                success_by_scale: (0..scales.len())
                    .map(|k| {
                        Spread::of(&mine.iter().map(|r| r.robustness[k].1).collect::<Vec<_>>())
                    })
                    .collect(),
                robustness_auc: Spread::of(
                    &mine.iter().map(|r| r.robustness_auc()).collect::<Vec<_>>(),
                ),
                success_by_family: families
                    .iter()
                    .enumerate()
                    .map(|(k, f)| {
                        let v: Vec<f64> = mine.iter().map(|r| r.family_success[k].1).collect();
                        (f.clone(), Spread::of(&v))
                    })
                    .collect(),
            });
        }
        Ok(Self {
            teacher_return,
            budget_env_steps: first.budget_env_steps,
            noise_scales: scales,
            rows,
        })
    }

    /// The row of `method`.
    #[cfg(test)]
    pub fn row(&self, method: StudentMethod) -> Option<&MethodRow> {
        self.rows.iter().find(|r| r.method == method)
    }

    /// The table as Markdown: the paper's three columns, then success at every noise scale.
    pub fn to_markdown(&self) -> String {
        let pm = |s: &Spread, digits: usize| format!("{:.digits$} ± {:.digits$}", s.mean, s.std);
        let mut out = String::new();
        let _ = writeln!(
            out,
            "Budget {} env steps per run; training difficulty = env steps from which the evaluation return stays at ≥ {:.0} % of the \
             teacher's evaluation return ({:.2}) at nominal noise; mean ± std over seeds.\n",
            self.budget_env_steps,
            REACH_FRACTION * 100.0,
            self.teacher_return
        );
        let mut head = "| method | seeds | training difficulty (env steps) | success at nominal | \
                        success through the elevation map | tracking error (m/s) | \
                        noise robustness (AUC) |"
            .to_string();
        let mut rule = "|---|---|---|---|---|---|---|".to_string();
        for s in &self.noise_scales {
            let _ = write!(head, " success ×{s} |");
            rule.push_str("---|");
        }
        let families: Vec<&str> = self
            .rows
            .first()
            .map(|r| r.success_by_family.iter().map(|f| f.0.as_str()).collect())
            .unwrap_or_default();
        for f in &families {
            let _ = write!(head, " robustness: {f} |");
            rule.push_str("---|");
        }
        let _ = writeln!(out, "{head}\n{rule}");
        for r in &self.rows {
            let difficulty = match &r.steps_to_reach {
                Some(s) if r.reached == r.seeds.len() => format!("{:.0} ± {:.0}", s.mean, s.std),
                Some(s) => format!(
                    "{:.0} ± {:.0} ({} of {} seeds; the rest not reached)",
                    s.mean,
                    s.std,
                    r.reached,
                    r.seeds.len()
                ),
                None => "not reached".into(),
            };
            let _ = write!(
                out,
                "| {} | {} | {} | {} | {} | {} | {} |",
                r.method.name(),
                r.seeds.len(),
                difficulty,
                pm(&r.success, 2),
                r.map_success.as_ref().map_or("–".into(), |t| pm(t, 2)),
                r.tracking_error.as_ref().map_or("–".into(), |t| pm(t, 3)),
                pm(&r.robustness_auc, 2)
            );
            for s in &r.success_by_scale {
                let _ = write!(out, " {} |", pm(s, 2));
            }
            for (_, s) in &r.success_by_family {
                let _ = write!(out, " {} |", pm(s, 2));
            }
            out.push('\n');
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(method: StudentMethod, seed: u64, curve: &[(u64, f64)], success: [f64; 5]) -> RunResult {
        RunResult {
            method,
            seed,
            budget_env_steps: 1000,
            env_steps: 1000,
            curve: curve.to_vec(),
            robustness: NOISE_SCALES
                .iter()
                .zip(success)
                .map(|(&k, s)| (k, s, 0.0))
                .collect(),
            tracking_error: None,
            map_success: None,
            family_success: Vec::new(),
        }
    }

    #[test]
    fn rows_aggregate_seeds_and_the_auc_is_the_mean_success() {
        let a = run(
            StudentMethod::Dppo,
            1,
            &[(0, 9.5), (100, 5.0), (200, 9.5)],
            [1.0; 5],
        );
        let b = run(
            StudentMethod::Dppo,
            2,
            &[(100, 9.0), (200, 9.9)],
            [1.0, 1.0, 0.8, 0.6, 0.2],
        );
        // Reached at once, then lost: not trained to the target.
        let c = run(StudentMethod::Distill, 1, &[(0, 9.5), (100, 1.0)], [0.5; 5]);
        assert_eq!(a.robustness_auc(), 1.0);
        // trapezoids: (1+1)/2·0.5 + (1+0.8)/2·0.5 + (0.8+0.6)/2 + (0.6+0.2)/2 = 2.05, / 3
        assert!((b.robustness_auc() - 2.05 / 3.0).abs() < 1e-12);
        let runs = vec![("a".into(), a), ("b".into(), b), ("c".into(), c)];
        let t = Comparison::new(&runs, 10.0).unwrap();
        let d = t.row(StudentMethod::Dppo).unwrap();
        assert_eq!(d.reached, 2);
        let s = d.steps_to_reach.unwrap();
        assert_eq!((s.mean, s.n), (150.0, 2));
        assert!((s.std - 5000f64.sqrt()).abs() < 1e-9, "{}", s.std);
        assert_eq!(d.success.mean, 0.9);
        let di = t.row(StudentMethod::Distill).unwrap();
        assert_eq!((di.reached, di.steps_to_reach), (0, None));
        let md = t.to_markdown();
        assert!(
            md.contains("| distill | 1 | not reached | 0.50 ± 0.00 |"),
            "{md}"
        );
        assert!(md.contains("success ×3 |"), "{md}");
    }

    /// The robustness suite's families become columns, one spread over the seeds each.
    #[test]
    fn robustness_families_are_columns_of_the_table() {
        let with = |seed, push: f64| {
            let mut r = run(StudentMethod::Dppo, seed, &[], [1.0; 5]);
            r.family_success = vec![("nominal".into(), 1.0), ("push".into(), push)];
            r
        };
        let runs = vec![("a".into(), with(1, 0.5)), ("b".into(), with(2, 0.7))];
        let t = Comparison::new(&runs, 1.0).unwrap();
        let fam = &t.row(StudentMethod::Dppo).unwrap().success_by_family;
        assert_eq!(fam.len(), 2);
        assert_eq!(fam[1].0, "push");
        assert!((fam[1].1.mean - 0.6).abs() < 1e-12);
        let md = t.to_markdown();
        assert!(
            md.contains("robustness: push |") && md.contains("0.60 ± 0.14 |"),
            "{md}"
        );
        // A run without the suite drops the columns rather than mixing runs.
        let runs = vec![
            ("a".into(), with(1, 0.5)),
            ("b".into(), run(StudentMethod::Dppo, 2, &[], [1.0; 5])),
        ];
        let t = Comparison::new(&runs, 1.0).unwrap();
        assert!(t.rows[0].success_by_family.is_empty());
    }

    #[test]
    fn incomplete_or_unequal_runs_are_refused_by_name() {
        let a = run(StudentMethod::Dppo, 1, &[], [1.0; 5]);
        let mut short = run(StudentMethod::Rl, 1, &[], [1.0; 5]);
        short.env_steps = 400;
        let err = Comparison::new(&[("a".into(), a.clone()), ("runs/rl-1".into(), short)], 1.0)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("runs/rl-1") && err.contains("incomplete"),
            "{err}"
        );
        let mut other = run(StudentMethod::Rl, 1, &[], [1.0; 5]);
        other.budget_env_steps = 2000;
        other.env_steps = 2000;
        let err = Comparison::new(&[("a".into(), a), ("b".into(), other)], 1.0)
            .unwrap_err()
            .to_string();
        assert!(err.contains("budget"), "{err}");
        assert!(Comparison::new(&[], 1.0).is_err());
    }
}
