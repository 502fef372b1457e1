//! `dppo demo`: the teacher env with every observation and reward on, driven by a zero action
//! (the PD default pose), reported once per simulated second. A quick look that the world, the
//! robot and the curriculum work before training.

use std::time::Instant;

use anyhow::Result;
use dppo_vecenv::VecEnv;
use rand::{Rng, SeedableRng};

use crate::{CommonArgs, runtime};

pub fn run(common: &CommonArgs, envs: usize, seconds: f64, action_noise: f64) -> Result<()> {
    if !(action_noise >= 0.0 && action_noise.is_finite()) {
        anyhow::bail!("--action-noise must be ≥ 0 (got {action_noise})");
    }
    runtime::check_mujoco()?;
    let threads = runtime::init_threads(common.threads)?;
    let mut cfg = common.config()?;
    cfg.env.num_envs = envs;
    let robot = runtime::robot(&cfg)?;
    let t0 = Instant::now();
    let mut env = runtime::env(&cfg, &robot)?;
    let spec = env.spec().clone();
    println!(
        "demo: {} envs, {} threads, {} actions, obs {}, built in {:.2} s",
        spec.num_envs,
        threads,
        spec.action_dim,
        spec.obs_groups
            .iter()
            .map(|g| format!("{}={}", g.name, g.dim))
            .collect::<Vec<_>>()
            .join(" "),
        t0.elapsed().as_secs_f64()
    );
    env.reset();
    let mut actions = vec![0.0f32; spec.num_envs * spec.action_dim];
    // Seeded from the run's seed, so the same command gives the same numbers.
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(cfg.seed ^ 0xD3E0);
    let (mut lengths, mut ended) = (0usize, 0usize);
    let per_second = (1.0 / spec.step_dt).round() as usize;
    let total = (seconds / spec.step_dt).round() as usize;
    let (mut reward_sum, mut episodes, mut steps) = (0.0f64, 0usize, 0usize);
    let mut causes = FallCauses::default();
    let t = Instant::now();
    for k in 1..=total {
        if action_noise > 0.0 {
            for a in actions.iter_mut() {
                let z: f64 = rng.sample(rand_distr::StandardNormal);
                *a = (action_noise * z) as f32;
            }
        }
        let out = env.step(&actions);
        reward_sum += out.rewards.iter().map(|&r| r as f64).sum::<f64>();
        episodes += out.episodes.len();
        for ep in out.episodes {
            causes.add(ep);
            lengths += ep.length;
            ended += 1;
        }
        steps += spec.num_envs;
        if k % per_second == 0 || k == total {
            let c = env.counters();
            println!(
                "t={:5.1}s  env steps/s {:8.0}  mean reward/step {:+.4}  episodes {:4} (mean {} steps)  falls {:4}{}  time-outs {:4}  unstable {}  terrain level {:.2}",
                k as f64 * spec.step_dt,
                steps as f64 / t.elapsed().as_secs_f64(),
                reward_sum / steps as f64,
                episodes,
                if ended > 0 {
                    format!("{:.0}", lengths as f64 / ended as f64)
                } else {
                    "–".to_string()
                },
                c.terminations,
                causes.describe(),
                c.time_outs,
                c.unstable_resets,
                env.curriculum().mean_level(),
            );
        }
    }
    Ok(())
}

/// Counts of why episodes failed, from the episodes' `fall_*` extras.
#[derive(Default)]
struct FallCauses {
    tilt: usize,
    height: usize,
    contact: std::collections::BTreeMap<String, usize>,
}

impl FallCauses {
    fn add(&mut self, ep: &dppo_vecenv::EpisodeInfo) {
        for (k, v) in &ep.extras {
            if *v < 0.5 {
                continue;
            }
            match k.as_str() {
                "fall_tilt" => self.tilt += 1,
                "fall_height" => self.height += 1,
                _ => {
                    if let Some(body) = k.strip_prefix("fall_contact/") {
                        *self.contact.entry(body.to_string()).or_default() += 1;
                    }
                }
            }
        }
    }

    /// ` (tilt 3, base height 1, contact: pelvis 2, knee_pitch_l_link 1)`, or nothing.
    fn describe(&self) -> String {
        let mut parts = Vec::new();
        if self.tilt > 0 {
            parts.push(format!("tilt {}", self.tilt));
        }
        if self.height > 0 {
            parts.push(format!("base height {}", self.height));
        }
        if !self.contact.is_empty() {
            let bodies: Vec<String> = self
                .contact
                .iter()
                .map(|(b, n)| format!("{b} {n}"))
                .collect();
            parts.push(format!("contact: {}", bodies.join(", ")));
        }
        if parts.is_empty() {
            String::new()
        } else {
            format!(" ({})", parts.join(", "))
        }
    }
}
