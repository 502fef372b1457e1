//! Where the time of the paper's networks goes on the CPU: forward and backward of every layer
//! of the actor and critic at one batch size, then whole-network throughput.
//!
//! `cargo run --release -p dppo-rl --example bench_networks -- [batch] [repeats]`
//!
//! Each line is the median over `repeats` of the forward (`fwd`) and of the backward of
//! `sum(y · probe)` (`bwd`, the forward not included), in milliseconds.

use std::time::Instant;

use candle_core::{DType, Device, Tensor, Var};
use dppo_nn::kernels::{ChainStage, Intermediates, conv_chain};
use dppo_nn::modules::{
    Activation, ActorCritic, ActorCriticConfig, Conv1d, HistoryEncoder, HistoryEncoderConfig,
    Linear, Mlp, ParamStore, ScanEncoder, ScanEncoderConfig,
};
use dppo_nn::optim::{Adam, AdamConfig};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn randn(shape: &[usize]) -> candle_core::Result<Tensor> {
    Tensor::randn(0f32, 1f32, shape, &Device::Cpu)
}

/// Times `f(x)` forward and the backward of `sum(f(x) · probe)`; `x` is a leaf that needs a
/// gradient when `grad_input` is set (as a hidden layer's input does).
fn time_layer(
    label: &str,
    x_shape: &[usize],
    grad_input: bool,
    reps: usize,
    f: impl Fn(&Tensor) -> dppo_nn::Result<Tensor>,
) -> dppo_rl::Result<(f64, f64)> {
    let x = randn(x_shape)?;
    let var = Var::from_tensor(&x)?;
    let x = if grad_input {
        var.as_tensor().clone()
    } else {
        x
    };
    let probe = randn(f(&x)?.dims())?;
    let (mut fwd, mut bwd) = (Vec::new(), Vec::new());
    for _ in 0..reps + 1 {
        let t0 = Instant::now();
        let y = f(&x)?;
        fwd.push(t0.elapsed().as_secs_f64() * 1e3);
        let loss = (y * &probe)?.sum_all()?;
        let t0 = Instant::now();
        let g = loss.backward()?;
        bwd.push(t0.elapsed().as_secs_f64() * 1e3);
        drop(g);
    }
    fwd.remove(0);
    bwd.remove(0);
    let (f, b) = (median(fwd), median(bwd));
    println!("  {label:<44} fwd {f:8.2} ms   bwd {b:8.2} ms");
    Ok((f, b))
}

fn main() -> dppo_rl::Result<()> {
    dppo_nn::memory::keep_freed_memory();
    let args: Vec<String> = std::env::args().skip(1).collect();
    let n: usize = args.first().and_then(|s| s.parse().ok()).unwrap_or(6144);
    let reps: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(5);
    let threads = rayon::current_num_threads();
    println!("batch {n}, {threads} threads, median of {reps}");
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let mut store = ParamStore::new(DType::F32);
    let elu = Activation::Elu;

    println!("history encoder (50 × 70 → 32):");
    let embed = Linear::new(&mut store, "e", 70, 30, &mut rng)?;
    time_layer(
        "embed Linear 70→30 + ELU (n·50 rows)",
        &[n * 50, 70],
        false,
        reps,
        |x| elu.apply(&embed.forward(x)?),
    )?;
    let c0 = Conv1d::new(&mut store, "c0", 30, 20, 8, 4, 50, &mut rng)?;
    time_layer(
        "conv 30→20 k8 s4, 50→11, + ELU",
        &[n, 50, 30],
        true,
        reps,
        |x| c0.forward_act(x, elu),
    )?;
    let front_w = embed.weight().reshape((30, 70, 1))?;
    let front = [
        ChainStage {
            weight: &front_w,
            bias: embed.bias(),
            stride: 1,
        },
        ChainStage {
            weight: c0.weight(),
            bias: c0.bias(),
            stride: 4,
        },
    ];
    for (label, mode) in [
        (
            "embed + conv 30→20 as one op, recomputing the embedding",
            Intermediates::Recompute,
        ),
        (
            "embed + conv 30→20 as one op, the embedding kept (what runs)",
            Intermediates::Keep,
        ),
    ] {
        time_layer(label, &[n, 50, 70], false, reps, |x| {
            Ok(conv_chain(x, &front, elu, mode)?)
        })?;
    }
    let c1 = Conv1d::new(&mut store, "c1", 20, 10, 5, 1, 11, &mut rng)?;
    time_layer(
        "conv 20→10 k5 s1, 11→7, + ELU",
        &[n, 11, 20],
        true,
        reps,
        |x| c1.forward_act(x, elu),
    )?;
    let c2 = Conv1d::new(&mut store, "c2", 10, 10, 5, 1, 7, &mut rng)?;
    time_layer(
        "conv 10→10 k5 s1, 7→3, + ELU",
        &[n, 7, 10],
        true,
        reps,
        |x| c2.forward_act(x, elu),
    )?;
    let hout = Linear::new(&mut store, "ho", 30, 32, &mut rng)?;
    time_layer(
        "the three after the front, separately",
        &[n, 11, 20],
        true,
        reps,
        |x| {
            let h = c2.forward_act(&c1.forward_act(x, elu)?, elu)?;
            hout.forward_act(&dppo_nn::modules::layers::flatten_channels_first(&h)?, elu)
        },
    )?;
    time_layer(
        "the three after the front as one op (what runs)",
        &[n, 11, 20],
        true,
        reps,
        |x| {
            let w = hout.weight().reshape((32, 10, 3))?;
            let stages = [
                ChainStage {
                    weight: c1.weight(),
                    bias: c1.bias(),
                    stride: 1,
                },
                ChainStage {
                    weight: c2.weight(),
                    bias: c2.bias(),
                    stride: 1,
                },
                ChainStage {
                    weight: &w,
                    bias: hout.bias(),
                    stride: 3,
                },
            ];
            Ok(conv_chain(x, &stages, elu, Intermediates::Keep)?)
        },
    )?;
    let hist = HistoryEncoder::new(
        &mut store,
        "h",
        3500,
        &HistoryEncoderConfig::default(),
        &mut rng,
    )?;
    time_layer("whole history encoder", &[n, 3500], false, reps, |x| {
        hist.forward(x)
    })?;

    let y = randn(&[n, 512])?;
    time_layer("ELU alone on n × 512", &[n, 512], true, reps, |x| {
        elu.apply(&(x + &y)?)
    })?;

    println!("scan encoder (441 → 32):");
    let s0 = Conv1d::new(&mut store, "s0", 1, 16, 21, 21, 441, &mut rng)?;
    time_layer(
        "conv 1→16 k21 s21, 441→21, + ELU",
        &[n, 441, 1],
        false,
        reps,
        |x| s0.forward_act(x, elu),
    )?;
    let s1 = Conv1d::new(&mut store, "s1", 16, 16, 3, 2, 21, &mut rng)?;
    time_layer(
        "conv 16→16 k3 s2, 21→10, + ELU",
        &[n, 21, 16],
        true,
        reps,
        |x| s1.forward_act(x, elu),
    )?;
    let scan = ScanEncoder::new(
        &mut store,
        "s",
        441,
        &ScanEncoderConfig::default(),
        &mut rng,
    )?;
    time_layer("whole scan encoder", &[n, 441], false, reps, |x| {
        scan.forward(x)
    })?;

    println!("MLP (134 → 512 → 256 → 128 → 18, ELU):");
    for (i, (a, b)) in [(134, 512), (512, 256), (256, 128)].into_iter().enumerate() {
        let l = Linear::new(&mut store, &format!("m{i}"), a, b, &mut rng)?;
        time_layer(
            &format!("Linear {a}→{b} + ELU"),
            &[n, a],
            true,
            reps,
            |x| l.forward_act(x, elu),
        )?;
    }
    let last = Linear::new(&mut store, "m3", 128, 18, &mut rng)?;
    time_layer("Linear 128→18", &[n, 128], true, reps, |x| {
        last.forward(x)
    })?;
    let mlp = Mlp::new(&mut store, "mlp", 134, &[512, 256, 128], 18, elu, &mut rng)?;
    // Twice each, alternated: the machine's speed drifts within a run.
    for _ in 0..2 {
        time_layer(
            "whole MLP as separate layer ops",
            &[n, 134],
            true,
            reps,
            |x| {
                let last = mlp.layers().len() - 1;
                let mut h = x.clone();
                for (i, l) in mlp.layers().iter().enumerate() {
                    let act = if i < last { elu } else { Activation::Identity };
                    h = l.forward_act(&h, act)?;
                }
                Ok(h)
            },
        )?;
        time_layer(
            "whole MLP as one op (what runs)",
            &[n, 134],
            true,
            reps,
            |x| mlp.forward(x),
        )?;
    }

    println!("actor and critic (the default actor-critic, locomotion layout):");
    let spec = dppo_rl::bench::locomotion_spec(n);
    let ac = ActorCritic::new(&ActorCriticConfig::default(), &spec, DType::F32, &mut rng)?;
    let inputs: Vec<Tensor> = ac
        .inputs()
        .iter()
        .map(|(_, d)| randn(&[n, *d]))
        .collect::<candle_core::Result<_>>()?;
    let mut adam = Adam::new(ac.params().vars(), AdamConfig::default())?;
    let mut fwd = Vec::new();
    let mut train = Vec::new();
    for _ in 0..reps + 1 {
        let t0 = Instant::now();
        std::hint::black_box(dppo_nn::kernels::no_backward(|| ac.action_mean(&inputs))?);
        fwd.push(t0.elapsed().as_secs_f64());
        let t0 = Instant::now();
        let loss = (ac.action_mean(&inputs)?.sqr()?.mean_all()?
            + ac.value(&inputs)?.sqr()?.mean_all()?)?;
        let grads = loss.backward()?;
        adam.step(&grads, 1e-4, 1.0)?;
        train.push(t0.elapsed().as_secs_f64());
    }
    fwd.remove(0);
    train.remove(0);
    println!(
        "  actor forward {:.0} samples/s; actor + critic fwd + bwd + Adam {:.0} samples/s",
        n as f64 / median(fwd),
        n as f64 / median(train)
    );
    Ok(())
}
