//! Stage 2 end to end on the built-in perceptive task ([`PitJumper`]): a teacher learns from
//! the clean scan, then the four student methods learn from the noisy one at one budget, and
//! the measured comparison over three seeds must show the paper's ordering at nominal noise:
//! D-PPO above distillation alone (which copies a teacher whose late, low jumps a noisy view
//! cannot copy safely) and above RL from scratch (which has not learned to jump reliably in
//! the budget).
//!
//! Measured with the example `pit_students` (teacher 100 iterations, students 50), success at
//! nominal noise on seeds 1–5: dppo 0.70 / 0.85 / 0.86 / 0.90 / 0.93, distill 0.10 / 0.75 /
//! 0.52 / 0.40 / 0.43, rl 0.63 / 0.52 / 0.79 / 0.61 / 0.87; with a build that differed only in
//! the ELU's rounding, dppo 0.94 / 0.90 / 0.82 / 0.85 / 0.95, distill 0.24 / 0.66 / 0.57 / 0.19
//! / 0.40, rl 0.37 / 0.61 / 0.66 / 0.60 / 0.91. One seed's gap between two methods moves by
//! up to 0.5 with rounding alone (dppo − rl on seed 1: 0.57, then 0.07), so the test asserts on
//! the means over seeds 1–3, with margins inside what both builds show there.

mod common;

use std::sync::Once;

use dppo_rl::OnPolicyRunner;
use dppo_rl::algorithms::{StudentConfig, StudentMethod};
use dppo_rl::tasks::pit_jumper::{self, PitJumper};
use dppo_vecenv::VecEnv;

const TEACHER_ITERATIONS: usize = 100;
const STUDENT_ITERATIONS: usize = 50;
const SEEDS: [u64; 3] = [1, 2, 3];
/// The noise scales (× nominal) of `dppo compare`'s robustness curve.
const NOISE_SCALES: [f64; 5] = [0.0, 0.5, 1.0, 2.0, 3.0];

/// What one student run measured.
struct RunResult {
    method: StudentMethod,
    /// Success at each of [`NOISE_SCALES`].
    success: Vec<f64>,
    /// Evaluation return at the end of the run (nominal noise).
    final_return: f64,
}

impl RunResult {
    fn success_at_nominal(&self) -> f64 {
        self.success[2]
    }

    /// Area under success against noise scale (trapezoids) over the scale range, as in
    /// `dppo compare`: 1 for a policy that never fails.
    fn robustness_auc(&self) -> f64 {
        let area: f64 = NOISE_SCALES
            .windows(2)
            .zip(self.success.windows(2))
            .map(|(k, s)| 0.5 * (s[0] + s[1]) * (k[1] - k[0]))
            .sum();
        area / (NOISE_SCALES[4] - NOISE_SCALES[0])
    }
}

fn init() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // SAFETY: called before any thread of this test binary touches candle or the
        // environment variables candle reads.
        unsafe {
            std::env::set_var("CANDLE_NUM_THREADS", "1");
            std::env::set_var("RAYON_NUM_THREADS", "1");
        }
        dppo_nn::memory::keep_freed_memory();
    });
}

/// `(success rate, mean return)` of the deterministic policy over 500 episodes.
fn evaluate(r: &OnPolicyRunner, scale: f64, seed: u64) -> (f64, f64) {
    let s = r
        .evaluate(&mut PitJumper::new(500, seed, scale), 1_000)
        .unwrap();
    (s.success_rate(), s.mean_return)
}

fn train_student(method: StudentMethod, teacher: &OnPolicyRunner, seed: u64) -> RunResult {
    let mut env = PitJumper::new(pit_jumper::NUM_ENVS, seed + 100, 1.0);
    let cfg = pit_jumper::student_config(
        seed,
        StudentConfig {
            method,
            ..Default::default()
        },
    );
    let mut student = OnPolicyRunner::new(env.spec(), cfg).unwrap();
    let t = teacher.to_teacher().unwrap();
    if method.starts_from_teacher() {
        student.start_from(&t).unwrap();
    }
    if method.uses_teacher_labels() {
        student.set_teacher(t).unwrap();
    } else {
        assert!(
            student.set_teacher(t).is_err(),
            "{} takes no labels",
            method.name()
        );
    }
    for _ in 0..STUDENT_ITERATIONS {
        student.collect(&mut env).unwrap();
        let s = student.update().unwrap();
        assert_eq!(s.update.skipped_minibatches, 0);
        assert_eq!(
            s.update.distillation_loss > 0.0,
            method.uses_teacher_labels(),
            "{}",
            method.name()
        );
    }
    assert_eq!(
        student.total_env_steps(),
        (STUDENT_ITERATIONS * pit_jumper::NUM_ENVS * 32) as u64
    );
    RunResult {
        method,
        success: NOISE_SCALES
            .iter()
            .map(|&k| evaluate(&student, k, 99).0)
            .collect(),
        final_return: evaluate(&student, 1.0, 7).1,
    }
}

/// One seed: the teacher (which must learn the task), then every student method from it.
fn run_seed(seed: u64) -> (f64, Vec<RunResult>) {
    let mut env = PitJumper::new(pit_jumper::NUM_ENVS, seed, 1.0);
    let mut teacher = OnPolicyRunner::new(env.spec(), pit_jumper::teacher_config(seed)).unwrap();
    teacher.learn(&mut env, TEACHER_ITERATIONS, |_| {}).unwrap();
    let (teacher_success, teacher_return) = evaluate(&teacher, 1.0, 99);
    assert!(
        teacher_success >= 0.95,
        "seed {seed}: teacher success {teacher_success}"
    );
    let runs = StudentMethod::ALL
        .iter()
        .map(|&m| train_student(m, &teacher, seed))
        .collect();
    (teacher_return, runs)
}

#[test]
fn dppo_beats_distillation_and_rl_from_scratch_under_noise() {
    init();
    let per_seed: Vec<(f64, Vec<RunResult>)> = common::each_seed(&SEEDS, run_seed);
    let teacher_return = per_seed.iter().map(|r| r.0).sum::<f64>() / per_seed.len() as f64;
    let runs: Vec<RunResult> = per_seed.into_iter().flat_map(|r| r.1).collect();
    let of = |m: StudentMethod| runs.iter().filter(move |r| r.method == m);
    let mean = |m: StudentMethod, f: &dyn Fn(&RunResult) -> f64| {
        of(m).map(f).sum::<f64>() / of(m).count() as f64
    };
    for m in StudentMethod::ALL {
        eprintln!(
            "{}: success by noise scale {:?}, AUC {:.2}",
            m.name(),
            of(m).map(|r| r.success.clone()).collect::<Vec<_>>(),
            mean(m, &RunResult::robustness_auc)
        );
    }
    let success = |m| mean(m, &RunResult::success_at_nominal);
    let (dppo, distill, rl) = (
        success(StudentMethod::Dppo),
        success(StudentMethod::Distill),
        success(StudentMethod::Rl),
    );
    assert!(dppo >= 0.75, "D-PPO mean success at nominal noise {dppo}");
    assert!(
        dppo >= distill + 0.1,
        "D-PPO {dppo} vs distillation {distill}"
    );
    assert!(dppo >= rl + 0.05, "D-PPO {dppo} vs RL from scratch {rl}");
    let auc = |m| mean(m, &RunResult::robustness_auc);
    assert!(auc(StudentMethod::Dppo) > auc(StudentMethod::Distill));
    // D-PPO ends trained (at 90 % of the teacher's return or more) on most seeds.
    let trained = of(StudentMethod::Dppo)
        .filter(|r| r.final_return >= 0.9 * teacher_return)
        .count();
    assert!(trained >= 2, "D-PPO trained on {trained} of 3 seeds");
}
