//! `dppo export`: a checkpoint's actor as ONNX, with golden test vectors beside it, and/or as a
//! policy bundle for the robot-side controller (`dppo-deploy`).

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::json;

use crate::policy::{load_policy, resolve_checkpoint, run_config};
use crate::{CommonArgs, runtime};

/// Options of `dppo export`.
#[derive(Args)]
pub struct ExportArgs {
    #[command(flatten)]
    pub common: CommonArgs,
    /// A checkpoint (`model_N`, or any of its files), a run folder (its newest checkpoint), or
    /// `teacher` / `teacher-robust` / `student`: the built-in ones.
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// The ONNX file to write; the golden vectors go beside it as `OUT.vectors.json`.
    #[arg(long, required_unless_present = "deploy")]
    pub onnx: Option<PathBuf>,
    /// A folder to write the policy bundle of `dppo-deploy`'s controller into (`deploy.json`,
    /// `policy.safetensors`).
    #[arg(long, value_name = "DIR")]
    pub deploy: Option<PathBuf>,
}

/// Input sets of the golden vectors: all zeros, and two seeded random draws.
const VECTOR_SEEDS: [u64; 2] = [1, 2];

pub fn run(args: &ExportArgs) -> Result<()> {
    runtime::check_mujoco()?;
    let stem = resolve_checkpoint(&args.checkpoint)?;
    let cfg = run_config(&args.common, &stem)?;
    let robot = runtime::robot(&cfg)?;
    let runner = load_policy(&cfg, &robot, &stem)?;
    if let Some(dir) = &args.deploy {
        let bundle = crate::deploy::bundle(&cfg, &robot, &runner, &stem)?;
        bundle
            .save(dir)
            .with_context(|| format!("--deploy {}", dir.display()))?;
        println!(
            "wrote the policy bundle of {} (iteration {}) to {}",
            stem.display(),
            runner.iteration(),
            dir.display()
        );
    }
    let Some(onnx) = &args.onnx else {
        return Ok(());
    };
    let policy = runner.policy();
    let model = dppo_export::actor_model(policy, runner.normalizer())?;
    let bytes = dppo_export::encode(&model);
    let vectors = onnx.with_extension("vectors.json");
    if let Some(dir) = onnx.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    dppo_nn::weights::write_atomic(onnx, &bytes)?;

    // Golden vectors: raw observation groups in, the Rust forward pass's actions out.
    let actor = policy.actor();
    let mut sets = Vec::new();
    for (name, seed) in [
        ("zeros", None),
        ("random_1", Some(VECTOR_SEEDS[0])),
        ("random_2", Some(VECTOR_SEEDS[1])),
    ] {
        let mut rng = seed.map(ChaCha8Rng::seed_from_u64);
        let raw: Vec<(String, Vec<f32>)> = actor
            .groups()
            .iter()
            .map(|(g, d)| {
                let v = match rng.as_mut() {
                    Some(r) => (0..*d).map(|_| r.random_range(-1.0..1.0)).collect(),
                    None => vec![0.0; *d],
                };
                (g.clone(), v)
            })
            .collect();
        let mut actions = vec![0.0f32; policy.action_dim()];
        // The learner reads every group of actor and critic; the critic's alone do not change
        // the actions.
        let obs = dppo_vecenv::Observations {
            names: policy.inputs().iter().map(|g| g.0.clone()).collect(),
            dims: policy.inputs().iter().map(|g| g.1).collect(),
            buffers: policy
                .inputs()
                .iter()
                .map(|(g, d)| {
                    raw.iter()
                        .find(|r| &r.0 == g)
                        .map_or_else(|| vec![0.0; *d], |r| r.1.clone())
                })
                .collect(),
        };
        runner.act_deterministic(&obs, &mut actions)?;
        let inputs: serde_json::Map<String, serde_json::Value> =
            raw.into_iter().map(|(g, v)| (g, json!(v))).collect();
        sets.push(json!({"name": name, "inputs": inputs, "actions": actions}));
    }
    let text = serde_json::to_string_pretty(&json!({
        "model": onnx.file_name().map(|f| f.to_string_lossy().to_string()),
        "checkpoint": stem.display().to_string(),
        "iteration": runner.iteration(),
        "tolerance": 1e-5,
        "sets": sets,
    }))?;
    dppo_nn::weights::write_atomic(&vectors, text.as_bytes())?;
    println!(
        "exported {} (iteration {}) to {} ({} bytes, inputs {}; opset {}) and {}",
        stem.display(),
        runner.iteration(),
        onnx.display(),
        bytes.len(),
        actor
            .groups()
            .iter()
            .map(|(g, d)| format!("{g}[{d}]"))
            .collect::<Vec<_>>()
            .join(", "),
        dppo_export::OPSET,
        vectors.display()
    );
    Ok(())
}
