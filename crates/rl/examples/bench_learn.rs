//! One full PPO update and actor inference of the paper's networks on random data (what
//! `dppo bench learn` reports), printed as JSON.
//!
//! `cargo run --release -p dppo-rl --example bench_learn -- [update_runs] [inference_runs]`

fn main() -> dppo_rl::Result<()> {
    dppo_nn::memory::keep_freed_memory();
    let args: Vec<usize> = std::env::args()
        .skip(1)
        .filter_map(|s| s.parse().ok())
        .collect();
    let mut cfg = dppo_rl::bench::LearnBenchConfig::default();
    if let Some(&n) = args.first() {
        cfg.update_runs = n;
    }
    if let Some(&n) = args.get(1) {
        cfg.inference_runs = n;
    }
    let r = dppo_rl::bench::learn_benchmark(&cfg)?;
    println!(
        "{}",
        serde_json::to_string_pretty(&r).expect("serialisable")
    );
    Ok(())
}
