//! `dppo compare --world`: the students of one world their teacher never saw (docs/STUDENT.md
//! "The student's world") against that teacher.
//!
//! Every run's final policy, the teacher on its clean scan and the teacher's own weights in the
//! students' world are evaluated on the same rows, on one evaluation seed, `--episodes` a row:
//! the hard rows (`--terrain`) at nominal and the robustness suite, each through the perception
//! the runs trained with (`--set` changes it for the evaluation, e.g. to the robot's camera),
//! each judged by the runs' own termination rule and by the strict one. Training difficulty
//! is read off each run's training-time evaluations: the env steps from which its success
//! stays at or above the teacher's weights' success in the same evaluation, and the area
//! under that learning curve. Out come `world.md`, `world.json`, `world_curves.png` (a band
//! per method) and `world_rows.png` / `world_rows_strict.png` (a bar chart per row).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use dppo_locomotion::RobotDescription;
use dppo_locomotion::eval::{self, EvalRow, SuiteConfig, wilson_ci95};
use dppo_locomotion::perturbation::Perturbation;
use dppo_metrics::plot::{Band, Bar, Panel, Series, band_chart, bar_grid};
use dppo_rl::algorithms::StudentMethod;
use dppo_rl::{OnPolicyRunner, checkpoint};
use serde::{Deserialize, Serialize};

use super::table::{Spread, steps_from_which};
use crate::config::Config;
use crate::run_dir::{self, CONFIG_FILE};

/// The hard rows when `--terrain` names none: the top level of the terrains where the
/// teacher itself is weakest.
pub const HARD_ROWS: [&str; 4] = ["stairs_up:9", "platform:9", "gap:9", "slope_up:9"];

/// How the policies are evaluated.
pub struct WorldOptions<'a> {
    /// Episodes a row.
    pub episodes: usize,
    /// The evaluation seed (one for every policy).
    pub seed: u64,
    /// `KEY=VALUE` overrides of the runs' configs for the evaluation.
    pub sets: &'a [String],
    /// The hard rows, `TYPE:LEVEL`.
    pub terrains: &'a [String],
}

impl WorldOptions<'_> {
    /// What a cached measurement must match to be reused.
    fn key(&self, policy: &str) -> String {
        format!(
            "{policy}; episodes {}; seed {}; set {:?}; rows {:?}",
            self.episodes, self.seed, self.sets, self.terrains
        )
    }
}

/// Which part of the evaluation a row belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Group {
    /// A hard row, at nominal.
    Hard,
    /// A row of the robustness suite.
    Suite,
}

/// One row's counts for one policy.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RowCount {
    /// Hard row or robustness suite.
    pub group: Group,
    /// `TYPE:LEVEL`.
    pub terrain: String,
    /// `nominal` or `NAME=VALUE`.
    pub perturbation: String,
    /// Episodes.
    pub episodes: usize,
    /// Successes under the run's own termination rule.
    pub successes: usize,
    /// Successes under the strict rule.
    pub strict_successes: usize,
    /// Wilson 95 % interval of the success rate.
    pub success_ci95: [f64; 2],
    /// Wilson 95 % interval of the strict success rate.
    pub strict_ci95: [f64; 2],
}

impl RowCount {
    fn of(group: Group, r: &EvalRow) -> Self {
        let n = r.episodes;
        let count = |rate: f64| (rate * n as f64).round() as usize;
        let (s, strict) = (count(r.success_rate), count(r.strict_success_rate));
        Self {
            group,
            terrain: format!("{}:{}", r.terrain, r.level),
            perturbation: match r.value {
                Some(v) => format!("{}={v}", r.perturbation),
                None => r.perturbation.clone(),
            },
            episodes: n,
            successes: s,
            strict_successes: strict,
            success_ci95: wilson_ci95(s, n),
            strict_ci95: wilson_ci95(strict, n),
        }
    }

    /// The row's name in the table.
    pub fn label(&self) -> String {
        match self.group {
            Group::Hard => self.terrain.clone(),
            Group::Suite => format!("{} {}", self.terrain, self.perturbation),
        }
    }

    /// Success rate under `rule`.
    pub fn rate(&self, rule: Rule) -> f64 {
        let s = match rule {
            Rule::Own => self.successes,
            Rule::Strict => self.strict_successes,
        };
        s as f64 / self.episodes.max(1) as f64
    }

    /// A perturbed row of the robustness suite.
    fn perturbed(&self) -> bool {
        self.group == Group::Suite && self.perturbation != "nominal"
    }
}

/// The termination rule a success is judged by.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Rule {
    /// The runs' own (`env.termination.penalise_only` bodies excused).
    Own,
    /// Every body of the robot's termination list ends the episode.
    Strict,
}

/// The mean success of `rows` selected by `pick`.
fn mean_of(rows: &[RowCount], rule: Rule, pick: fn(&RowCount) -> bool) -> f64 {
    let v: Vec<f64> = rows
        .iter()
        .filter(|r| pick(r))
        .map(|r| r.rate(rule))
        .collect();
    v.iter().sum::<f64>() / v.len() as f64
}

fn perturbed(r: &RowCount) -> bool {
    r.perturbed()
}

fn hard(r: &RowCount) -> bool {
    r.group == Group::Hard
}

/// What was measured of one student run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WorldRun {
    /// Its folder.
    pub name: String,
    /// Method.
    pub method: StudentMethod,
    /// The method as the table names it ([`label`]: α and β where they are not 0.5).
    pub label: String,
    /// Seed.
    pub seed: u64,
    /// Its final policy's rows.
    pub rows: Vec<RowCount>,
    /// `(env steps, training-time evaluation success)`, in step order.
    pub curve: Vec<(u64, f64)>,
    /// The teacher's weights' success in the same training-time evaluation (the run's seed).
    pub teacher_success: f64,
}

impl WorldRun {
    /// Env steps from which the training-time success stays at or above the teacher's.
    pub fn steps_to_teacher(&self) -> Option<u64> {
        steps_from_which(&self.curve, self.teacher_success)
    }

    /// Area under the training-time success curve (trapezoids) over its step range, divided
    /// by that range: the mean success over training, 1 for a run that never failed.
    pub fn curve_area(&self) -> f64 {
        let c = &self.curve;
        if c.len() < 2 {
            return c.first().map_or(f64::NAN, |p| p.1);
        }
        let area: f64 = c
            .windows(2)
            .map(|w| 0.5 * (w[0].1 + w[1].1) * (w[1].0 - w[0].0) as f64)
            .sum();
        area / (c[c.len() - 1].0 - c[0].0) as f64
    }
}

/// The table's name of a method with weights α (distillation) and β (PPO): `dppo` at the
/// paper's 0.5 / 0.5, `dppo α=A β=B` at others.
pub fn label(method: StudentMethod, alpha: f64, beta: f64) -> String {
    if method == StudentMethod::Dppo && (alpha, beta) != (0.5, 0.5) {
        format!("dppo α={alpha} β={beta}")
    } else {
        method.name().to_string()
    }
}

/// One method's measurements, over its seeds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WorldMethod {
    /// Method.
    pub method: StudentMethod,
    /// Its name in the table ([`label`]).
    pub label: String,
    /// Seeds.
    pub seeds: Vec<u64>,
    /// Success per row (the table's row order), own rule.
    pub success: Vec<Spread>,
    /// Success per row, strict rule.
    pub strict_success: Vec<Spread>,
    /// Mean success over the suite's perturbed rows, own and strict rule.
    pub perturbed: [Spread; 2],
    /// Mean success over the hard rows, own and strict rule.
    pub hard: [Spread; 2],
    /// Env steps to the teacher's training-time success, over the seeds that reached it.
    pub steps_to_teacher: Option<Spread>,
    /// Seeds that reached it.
    pub reached: usize,
    /// Area under the training-time success curve.
    pub curve_area: Spread,
}

/// The measured comparison of one world.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WorldTable {
    /// Row names, in order.
    pub rows: Vec<String>,
    /// The teacher on its clean scan, on the students' terrain.
    pub teacher_clean: Vec<RowCount>,
    /// The teacher's weights in the students' world.
    pub teacher_weights: Vec<RowCount>,
    /// One entry per method, in [`StudentMethod::ALL`] order.
    pub methods: Vec<WorldMethod>,
    /// Every run's measurements.
    pub runs: Vec<WorldRun>,
}

impl WorldTable {
    /// Aggregates `runs` (at least one) per method; every policy must have the same rows.
    pub fn new(
        teacher_clean: Vec<RowCount>,
        teacher_weights: Vec<RowCount>,
        runs: Vec<WorldRun>,
    ) -> Result<Self> {
        let rows: Vec<String> = teacher_weights.iter().map(RowCount::label).collect();
        let same = |r: &[RowCount]| r.iter().map(RowCount::label).eq(rows.iter().cloned());
        if !same(&teacher_clean) {
            bail!("compare: the teacher on its clean scan was measured on other rows");
        }
        if let Some(r) = runs.iter().find(|r| !same(&r.rows)) {
            bail!("compare: run {} was measured on other rows", r.name);
        }
        // One entry per method and weights, methods in their order, weights as first seen.
        let mut labels: Vec<(StudentMethod, &str)> = Vec::new();
        for method in StudentMethod::ALL {
            for r in runs.iter().filter(|r| r.method == method) {
                if !labels.iter().any(|l| l.1 == r.label) {
                    labels.push((method, &r.label));
                }
            }
        }
        let mut methods = Vec::new();
        for (method, name) in labels {
            let mine: Vec<&WorldRun> = runs.iter().filter(|r| r.label == name).collect();
            let per_row = |rule: Rule| -> Vec<Spread> {
                (0..rows.len())
                    .map(|k| {
                        Spread::of(
                            &mine
                                .iter()
                                .map(|r| r.rows[k].rate(rule))
                                .collect::<Vec<_>>(),
                        )
                    })
                    .collect()
            };
            let over = |rule: Rule, pick: fn(&RowCount) -> bool| {
                Spread::of(
                    &mine
                        .iter()
                        .map(|r| mean_of(&r.rows, rule, pick))
                        .collect::<Vec<_>>(),
                )
            };
            let reach: Vec<f64> = mine
                .iter()
                .filter_map(|r| r.steps_to_teacher())
                .map(|s| s as f64)
                .collect();
            methods.push(WorldMethod {
                method,
                label: name.to_string(),
                seeds: mine.iter().map(|r| r.seed).collect(),
                success: per_row(Rule::Own),
                strict_success: per_row(Rule::Strict),
                perturbed: [over(Rule::Own, perturbed), over(Rule::Strict, perturbed)],
                hard: [over(Rule::Own, hard), over(Rule::Strict, hard)],
                reached: reach.len(),
                steps_to_teacher: (!reach.is_empty()).then(|| Spread::of(&reach)),
                curve_area: Spread::of(&mine.iter().map(|r| r.curve_area()).collect::<Vec<_>>()),
            });
        }
        Ok(Self {
            rows,
            teacher_clean,
            teacher_weights,
            methods,
            runs,
        })
    }

    /// The summary and the per-row tables (own rule, then strict), in Markdown.
    pub fn to_markdown(&self) -> String {
        use std::fmt::Write as _;
        let spread = |s: &Spread| {
            if s.mean.is_finite() {
                format!("{:.2} ± {:.2} [{:.2}–{:.2}]", s.mean, s.std, s.min, s.max)
            } else {
                "–".to_string()
            }
        };
        let mut s = String::from(
            "| policy | seeds | perturbed rows | perturbed rows, strict | hard rows | hard rows, strict | \
             env steps to the teacher's training-time success | area under the success curve |\n\
             |---|---|---|---|---|---|---|---|\n",
        );
        for (name, rows) in [
            ("teacher (clean scan)", &self.teacher_clean),
            ("teacher's weights (this world)", &self.teacher_weights),
        ] {
            let _ = writeln!(
                s,
                "| {name} | – | {:.2} | {:.2} | {:.2} | {:.2} | – | – |",
                mean_of(rows, Rule::Own, perturbed),
                mean_of(rows, Rule::Strict, perturbed),
                mean_of(rows, Rule::Own, hard),
                mean_of(rows, Rule::Strict, hard),
            );
        }
        for m in &self.methods {
            let reach = match &m.steps_to_teacher {
                Some(r) => format!("{:.2} M ({} of {})", r.mean / 1e6, m.reached, m.seeds.len()),
                None => format!("not reached (0 of {})", m.seeds.len()),
            };
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {} | {} | {reach} | {} |",
                m.label,
                m.seeds.len(),
                spread(&m.perturbed[0]),
                spread(&m.perturbed[1]),
                spread(&m.hard[0]),
                spread(&m.hard[1]),
                spread(&m.curve_area),
            );
        }
        for (rule, title) in [(Rule::Own, "own rule"), (Rule::Strict, "strict rule")] {
            let _ = write!(
                s,
                "\nSuccess per row, {title} (methods: mean [min–max] over seeds; \
                 references: the rate [Wilson 95 %]):\n\n| row | teacher (clean scan) | teacher's weights |"
            );
            for m in &self.methods {
                let _ = write!(s, " {} |", m.label);
            }
            s.push_str("\n|---|---|---|");
            s.push_str(&"---|".repeat(self.methods.len()));
            s.push('\n');
            for (k, row) in self.rows.iter().enumerate() {
                let reference = |r: &RowCount| {
                    let ci = match rule {
                        Rule::Own => r.success_ci95,
                        Rule::Strict => r.strict_ci95,
                    };
                    format!("{:.2} [{:.2}–{:.2}]", r.rate(rule), ci[0], ci[1])
                };
                let _ = write!(
                    s,
                    "| {row} | {} | {} |",
                    reference(&self.teacher_clean[k]),
                    reference(&self.teacher_weights[k])
                );
                for m in &self.methods {
                    let v = match rule {
                        Rule::Own => &m.success[k],
                        Rule::Strict => &m.strict_success[k],
                    };
                    let _ = write!(s, " {:.2} [{:.2}–{:.2}] |", v.mean, v.min, v.max);
                }
                s.push('\n');
            }
        }
        s
    }
}

/// A student run as [`super::run`] found it.
pub struct Found {
    /// Its folder.
    pub dir: PathBuf,
    /// Its config.
    pub cfg: Config,
    /// Its newest checkpoint.
    pub stem: PathBuf,
    /// Its method.
    pub method: StudentMethod,
    /// Its name in the table ([`label`]).
    pub label: String,
}

/// What a run folder's `world.json` caches.
#[derive(Serialize, Deserialize)]
struct Cached {
    key: String,
    rows: Vec<RowCount>,
    teacher_success: f64,
}

const CACHE_FILE: &str = "world.json";

/// Measures and tabulates `runs` (all of one world, one teacher) into `out`.
pub fn run(
    runs: &[Found],
    teacher: &Path,
    robot: &RobotDescription,
    opts: &WorldOptions<'_>,
    out: &Path,
) -> Result<WorldTable> {
    let first = &runs[0];
    for r in runs {
        if r.cfg.env != first.cfg.env || r.cfg.terrain != first.cfg.terrain {
            bail!(
                "{} trained in another world than {} (its [env] or [terrain] differs): compare runs of one world",
                r.dir.display(),
                first.dir.display()
            );
        }
    }
    let world = with_sets(&first.dir, opts.sets)?;
    let teacher_name = teacher.display().to_string();
    // The references, cached in the output folder.
    let refs_key = opts.key(&format!(
        "teacher {teacher_name}; world {}",
        toml::to_string(&(&world.env, &world.terrain)).unwrap_or_default()
    ));
    let refs_file = out.join("world_references.json");
    let cached: Option<(String, Vec<RowCount>, Vec<RowCount>)> = std::fs::read(&refs_file)
        .ok()
        .and_then(|b| serde_json::from_slice(&b).ok());
    let (teacher_clean, teacher_weights) = match cached {
        Some((k, clean, weights)) if k == refs_key => (clean, weights),
        _ => {
            let mut clean_cfg = teacher_config(teacher)?;
            clean_cfg.terrain = world.terrain.clone();
            let clean = measure(
                &clean_cfg,
                &crate::policy::load_policy(&clean_cfg, robot, teacher)?,
                robot,
                opts,
                "the teacher on its clean scan",
            )?;
            let weights = measure(
                &world,
                &crate::policy::load_policy(&world, robot, teacher)?,
                robot,
                opts,
                "the teacher's weights in the students' world",
            )?;
            run_dir::write_atomic(
                &refs_file,
                &serde_json::to_vec_pretty(&(&refs_key, &clean, &weights))?,
            )?;
            (clean, weights)
        }
    };
    let mut measured = Vec::new();
    for r in runs {
        let name = r
            .stem
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let key = opts.key(&format!("{name}; teacher {teacher_name}"));
        let cache = r.dir.join(CACHE_FILE);
        let hit = std::fs::read(&cache)
            .ok()
            .and_then(|b| serde_json::from_slice::<Cached>(&b).ok())
            .filter(|c| c.key == key);
        let c = match hit {
            Some(c) => c,
            None => {
                let cfg = with_sets(&r.dir, opts.sets)?;
                let rows = measure(
                    &cfg,
                    &crate::policy::load_policy(&cfg, robot, &r.stem)?,
                    robot,
                    opts,
                    &r.dir.display().to_string(),
                )?;
                // The training-time evaluation as the run made it: its own config and seed.
                let own = crate::policy::load_policy(&r.cfg, robot, teacher)?;
                let teacher_success =
                    crate::train::evaluate(&r.cfg, robot, &own, 1.0)?.success_rate;
                let c = Cached {
                    key,
                    rows,
                    teacher_success,
                };
                run_dir::write_atomic(&cache, &serde_json::to_vec_pretty(&c)?)?;
                c
            }
        };
        measured.push(WorldRun {
            name: r.dir.display().to_string(),
            method: r.method,
            label: r.label.clone(),
            seed: r.cfg.seed,
            rows: c.rows,
            curve: success_curve(&r.dir)?,
            teacher_success: c.teacher_success,
        });
    }
    let table = WorldTable::new(teacher_clean, teacher_weights, measured)?;
    plots(out, &table)?;
    Ok(table)
}

/// The run's saved config with `sets` on top.
fn with_sets(dir: &Path, sets: &[String]) -> Result<Config> {
    Config::load(Some(&dir.join(CONFIG_FILE)), sets)
        .with_context(|| format!("{}", dir.join(CONFIG_FILE).display()))
}

/// The config the teacher trained with (its folder's), or the defaults for a bare checkpoint.
fn teacher_config(stem: &Path) -> Result<Config> {
    let file = stem
        .parent()
        .map(|d| d.join(CONFIG_FILE))
        .filter(|p| p.is_file());
    if file.is_none() {
        checkpoint::read_meta(stem)?;
    }
    Config::load(file.as_deref(), &[])
}

/// `policy`'s rows under `cfg` (its seed replaced by the evaluation's).
fn measure(
    cfg: &Config,
    policy: &OnPolicyRunner,
    robot: &RobotDescription,
    opts: &WorldOptions<'_>,
    what: &str,
) -> Result<Vec<RowCount>> {
    let t0 = std::time::Instant::now();
    let mut cfg = cfg.clone();
    cfg.seed = opts.seed;
    let hard = crate::eval::parse_cases(opts.terrains, &cfg)?;
    let (suite, perturbations) =
        crate::eval::suite_rows(crate::eval::Suite::Robustness, &[], &[], &cfg)?;
    let mut out = Vec::new();
    for (group, cases, perturbations) in [
        (Group::Hard, hard, vec![Perturbation::nominal()]),
        (Group::Suite, suite, perturbations),
    ] {
        let suite = SuiteConfig {
            cases,
            episodes: opts.episodes,
            commands: eval::DEFAULT_COMMANDS.to_vec(),
            noise_scale: 1.0,
            seed: cfg.seed,
            perturbations,
        };
        let rows = eval::evaluate(&cfg.env, &cfg.terrain, robot, &suite, |obs, actions| {
            policy
                .act_deterministic(obs, actions)
                .map_err(|e| e.to_string())
        })?;
        out.extend(rows.iter().map(|r| RowCount::of(group, r)));
    }
    eprintln!(
        "{what}: {} rows × {} episodes in {:.0} s",
        out.len(),
        opts.episodes,
        t0.elapsed().as_secs_f64()
    );
    Ok(out)
}

/// `(env steps, training-time evaluation success)` of the run.
fn success_curve(dir: &Path) -> Result<Vec<(u64, f64)>> {
    let table = crate::plot::read_progress(dir)?;
    Ok(table
        .values()
        .filter_map(|row| {
            let steps = *row.get("Train/total_env_steps")?;
            let s = *row.get("Eval/success_rate")?;
            (steps.is_finite() && s.is_finite()).then_some((steps as u64, s))
        })
        .collect())
}

/// `curve` at `x`, linearly between its points (`None` outside them).
fn at(curve: &[(u64, f64)], x: f64) -> Option<f64> {
    let k = curve.iter().position(|p| p.0 as f64 >= x)?;
    let (x1, y1) = (curve[k].0 as f64, curve[k].1);
    if x1 == x || k == 0 {
        return (x1 == x).then_some(y1);
    }
    let (x0, y0) = (curve[k - 1].0 as f64, curve[k - 1].1);
    Some(y0 + (y1 - y0) * (x - x0) / (x1 - x0))
}

/// `(x, min, mean, max)` over `curves` at the first one's points where all are defined.
fn band(curves: &[&[(u64, f64)]]) -> Vec<(f64, f64, f64, f64)> {
    let Some(first) = curves.first() else {
        return Vec::new();
    };
    first
        .iter()
        .filter_map(|&(x, _)| {
            let v: Option<Vec<f64>> = curves.iter().map(|c| at(c, x as f64)).collect();
            let s = Spread::of(&v?);
            Some((x as f64, s.min, s.mean, s.max))
        })
        .collect()
}

fn plots(out: &Path, t: &WorldTable) -> Result<()> {
    let names: Vec<&str> = t.methods.iter().map(|m| m.label.as_str()).collect();
    let bands: Vec<Vec<(f64, f64, f64, f64)>> = t
        .methods
        .iter()
        .map(|m| {
            let curves: Vec<&[(u64, f64)]> = t
                .runs
                .iter()
                .filter(|r| r.label == m.label)
                .map(|r| r.curve.as_slice())
                .collect();
            band(&curves)
        })
        .collect();
    let last = t
        .runs
        .iter()
        .flat_map(|r| r.curve.last())
        .map(|p| p.0)
        .max()
        .unwrap_or(1) as f64;
    let teacher =
        t.runs.iter().map(|r| r.teacher_success).sum::<f64>() / t.runs.len().max(1) as f64;
    let level = [(0.0, teacher), (last, teacher)];
    band_chart(
        &out.join("world_curves.png"),
        "Training-time success (min–max over seeds)",
        "env steps",
        "success rate",
        &names
            .iter()
            .zip(&bands)
            .map(|(n, b)| Band { name: n, points: b })
            .collect::<Vec<_>>(),
        &[Series {
            name: "the teacher's weights",
            points: &level,
        }],
    )?;
    let mut legend = vec!["teacher (clean scan)", "teacher's weights"];
    legend.extend(&names);
    for (rule, file, title) in [
        (
            Rule::Own,
            "world_rows.png",
            "Success per row (whiskers: Wilson 95 % / min–max over seeds)",
        ),
        (
            Rule::Strict,
            "world_rows_strict.png",
            "Success per row, strict rule",
        ),
    ] {
        let reference = |r: &RowCount| {
            let ci = match rule {
                Rule::Own => r.success_ci95,
                Rule::Strict => r.strict_ci95,
            };
            Bar {
                value: r.rate(rule),
                lower: ci[0],
                upper: ci[1],
            }
        };
        let panels: Vec<Panel> = t
            .rows
            .iter()
            .enumerate()
            .map(|(k, row)| {
                let mut bars = vec![
                    reference(&t.teacher_clean[k]),
                    reference(&t.teacher_weights[k]),
                ];
                bars.extend(t.methods.iter().map(|m| {
                    let s = match rule {
                        Rule::Own => m.success[k],
                        Rule::Strict => m.strict_success[k],
                    };
                    Bar {
                        value: s.mean,
                        lower: s.min,
                        upper: s.max,
                    }
                }));
                Panel {
                    title: row.clone(),
                    bars,
                }
            })
            .collect();
        bar_grid(&out.join(file), title, &legend, (0.0, 1.05), &panels, 6)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(group: Group, terrain: &str, p: &str, s: usize, strict: usize) -> RowCount {
        RowCount {
            group,
            terrain: terrain.into(),
            perturbation: p.into(),
            episodes: 10,
            successes: s,
            strict_successes: strict,
            success_ci95: wilson_ci95(s, 10),
            strict_ci95: wilson_ci95(strict, 10),
        }
    }

    fn rows(k: usize) -> Vec<RowCount> {
        vec![
            row(Group::Hard, "gap:9", "nominal", k, k / 2),
            row(Group::Suite, "flat:0", "nominal", 10, 10),
            row(Group::Suite, "flat:0", "friction=0.3", k, k),
        ]
    }

    fn run(method: StudentMethod, seed: u64, k: usize, curve: &[(u64, f64)]) -> WorldRun {
        WorldRun {
            name: format!("{}-{seed}", method.name()),
            method,
            label: method.name().to_string(),
            seed,
            rows: rows(k),
            curve: curve.to_vec(),
            teacher_success: 0.5,
        }
    }

    #[test]
    fn methods_aggregate_over_seeds_per_row_and_rule() {
        let up = [(0, 0.0), (100, 0.6), (200, 0.6)];
        let never = [(0, 0.0), (100, 0.2), (200, 0.4)];
        let t = WorldTable::new(
            rows(5),
            rows(4),
            vec![
                run(StudentMethod::Dppo, 1, 8, &up),
                run(StudentMethod::Dppo, 2, 6, &up),
                run(StudentMethod::Distill, 1, 2, &never),
            ],
        )
        .unwrap();
        assert_eq!(t.rows, ["gap:9", "flat:0 nominal", "flat:0 friction=0.3"]);
        let dppo = &t.methods[0];
        assert_eq!(dppo.method, StudentMethod::Dppo);
        assert_eq!(dppo.seeds, [1, 2]);
        // gap:9: 0.8 and 0.6 (own), 0.4 and 0.3 (strict).
        assert!((dppo.success[0].mean - 0.7).abs() < 1e-12);
        assert_eq!((dppo.success[0].min, dppo.success[0].max), (0.6, 0.8));
        assert!((dppo.strict_success[0].mean - 0.35).abs() < 1e-12);
        // The one perturbed row; the nominal suite row is not in it.
        assert!((dppo.perturbed[0].mean - 0.7).abs() < 1e-12);
        assert!((dppo.hard[1].mean - 0.35).abs() < 1e-12);
        // dppo holds the teacher's 0.5 from step 100; distill never reaches it.
        assert_eq!(dppo.steps_to_teacher.unwrap().mean, 100.0);
        assert_eq!((dppo.reached, t.methods[1].reached), (2, 0));
        assert!(t.methods[1].steps_to_teacher.is_none());
        // Area: (0.3·100 + 0.6·100) / 200.
        assert!((dppo.curve_area.mean - 0.45).abs() < 1e-12);
        let md = t.to_markdown();
        assert!(
            md.contains("| teacher's weights (this world) | – | 0.40 | 0.40 | 0.40 | 0.20 |"),
            "{md}"
        );
        assert!(md.contains("| flat:0 friction=0.3 | 0.50 ["), "{md}");
        assert!(md.contains("not reached (0 of 1)"), "{md}");
    }

    #[test]
    fn other_weights_of_dppo_are_rows_of_their_own() {
        let mut other = run(StudentMethod::Dppo, 1, 2, &[]);
        other.label = label(StudentMethod::Dppo, 0.25, 0.75);
        let t = WorldTable::new(
            rows(5),
            rows(4),
            vec![
                other,
                run(StudentMethod::Distill, 1, 3, &[]),
                run(StudentMethod::Dppo, 1, 8, &[]),
            ],
        )
        .unwrap();
        let names: Vec<&str> = t.methods.iter().map(|m| m.label.as_str()).collect();
        assert_eq!(names, ["dppo α=0.25 β=0.75", "dppo", "distill"]);
        assert_eq!(t.methods[1].success[0].mean, 0.8);
        assert_eq!(label(StudentMethod::Distill, 0.25, 0.75), "distill");
    }

    #[test]
    fn policies_measured_on_other_rows_are_refused_by_name() {
        let mut other = run(StudentMethod::Rl, 1, 3, &[]);
        other.rows.pop();
        let e = WorldTable::new(rows(5), rows(4), vec![other]).unwrap_err();
        assert!(e.to_string().contains("rl-1"), "{e}");
    }

    #[test]
    fn bands_interpolate_the_seeds_at_the_first_ones_points() {
        let a = [(0, 0.0), (10, 1.0)];
        let b = [(0, 0.5), (5, 0.5), (10, 0.5)];
        let band = band(&[&a, &b]);
        assert_eq!(band, [(0.0, 0.0, 0.25, 0.5), (10.0, 0.5, 0.75, 1.0)]);
        assert_eq!(at(&a, 5.0), Some(0.5));
        assert_eq!(at(&a, 11.0), None);
    }
}
