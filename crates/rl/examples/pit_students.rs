//! Stage 2 on the built-in perceptive task: a PitJumper teacher, then the four student
//! methods at one budget, each evaluated at 0, 0.5, 1, 2 and 3 × nominal scan noise.
//!
//! `cargo run --release -p dppo-rl --example pit_students -- [TEACHER_IT] [STUDENT_IT] [SEED] [TRAIN_NOISE]`
//! (defaults 100, 50, 1, 1). Prints `success/mean return` per noise scale.
use dppo_rl::OnPolicyRunner;
use dppo_rl::algorithms::{StudentConfig, StudentMethod};
use dppo_rl::tasks::pit_jumper::{self, PitJumper};
use dppo_vecenv::VecEnv;

/// The noise scales of `dppo compare`'s robustness curve.
const NOISE_SCALES: [f64; 5] = [0.0, 0.5, 1.0, 2.0, 3.0];

fn eval(r: &OnPolicyRunner, scale: f64) -> String {
    let s = r
        .evaluate(&mut PitJumper::new(500, 99, scale), 1_000)
        .unwrap();
    format!("{:.2}/{:.1}", s.success_rate(), s.mean_return)
}

fn main() {
    dppo_nn::memory::keep_freed_memory();
    let arg = |i: usize, d: f64| std::env::args().nth(i).map_or(d, |s| s.parse().unwrap());
    let (t_it, s_it, seed, noise) = (
        arg(1, 100.0) as usize,
        arg(2, 50.0) as usize,
        arg(3, 1.0) as u64,
        arg(4, 1.0),
    );
    let t0 = std::time::Instant::now();
    let mut env = PitJumper::new(pit_jumper::NUM_ENVS, seed, 1.0);
    let mut teacher = OnPolicyRunner::new(env.spec(), pit_jumper::teacher_config(seed)).unwrap();
    teacher.learn(&mut env, t_it, |_| {}).unwrap();
    println!(
        "teacher ({t_it} iterations, {:.1} s): {}",
        t0.elapsed().as_secs_f64(),
        eval(&teacher, 1.0)
    );
    for method in StudentMethod::ALL {
        let t1 = std::time::Instant::now();
        let mut env = PitJumper::new(pit_jumper::NUM_ENVS, seed + 100, noise);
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
        }
        let stats = student.learn(&mut env, s_it, |_| {}).unwrap();
        let last = stats.last().unwrap();
        let by_scale: Vec<String> = NOISE_SCALES.iter().map(|&k| eval(&student, k)).collect();
        println!(
            "{:8} ({:.1} s) distillation loss {:.4}: {}",
            method.name(),
            t1.elapsed().as_secs_f64(),
            last.update.distillation_loss,
            by_scale.join("  ")
        );
    }
}
