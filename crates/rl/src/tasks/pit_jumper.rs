//! A small perceptive task for stage 2: a point mass runs along a track at a commanded 1 m/s
//! and must jump the pits it sees in a height scan ahead of it. Fast enough (pure Rust, a few
//! µs per step) that a teacher, three students and their comparison run in the tests.
//!
//! It is built so that what the student perceives matters the way it does on the humanoid:
//!
//! * **Dynamics.** On the ground the action's first value sets the speed,
//!   `v = clamp(1 + 0.5·a₀, 0.2, 1.8)` m/s; a positive second value starts a jump with vertical
//!   speed `3·min(a₁, 1)` m/s, costing `0.5·min(a₁, 1)²`. In the air the mass is ballistic
//!   (`g = 9.81`, speed kept). Touching the ground inside a pit is a fall (terminated, reward −1).
//!   A full jump at 1 m/s clears 0.61 m; pits are 0.2–0.5 m wide, 1–2 m apart, so a jump must
//!   start within a few 0.05 m steps of the edge, and the cheapest one clears the pit by a hair.
//! * **Rewards.** `exp(−(v − 1)² / 0.09)` per step, minus the jump cost: a teacher that sees the
//!   track exactly learns to jump late and low, which a noisy view cannot copy safely.
//! * **Observations.** `proprio` (4): speed error, height, vertical speed / 3, airborne flag.
//!   `scan_clean` (24): the ground height (0, or −1 over a pit) at 0.05…1.2 m ahead.
//!   `scan` (24): the same as a perception stack reports it — the whole scan shifted by a
//!   per-episode offset (a localisation error, N(0, 0.05 m)), N(0, 0.1) per cell, and cells
//!   dropped to 0 (reading as ground) with probability 0.05 — every term × the noise scale.
//! * **Episodes** last 160 steps (8 s, about four pits); success is not falling.
//!
//! Each env has its own `ChaCha8Rng` stream of the task seed, so its tracks do not depend on how
//! many envs run beside it.

use dppo_vecenv::{EnvSpec, EpisodeEnd, EpisodeInfo, ObsGroupSpec, Observations, StepOut, VecEnv};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::algorithms::{LrSchedule, PpoConfig};
use crate::config::TrainConfig;
use dppo_nn::modules::{Activation, ActorCriticConfig, NetworkConfig, NormalizerConfig};

/// Seconds per step.
pub const DT: f64 = 0.05;
/// Steps per episode.
pub const EPISODE_STEPS: usize = 160;
/// Scan cells ahead of the mass.
pub const SCAN_CELLS: usize = 24;
/// Metres between scan cells (the first is one spacing ahead).
pub const SCAN_SPACING: f64 = 0.05;
/// Height the scan reports over a pit.
pub const PIT_HEIGHT: f32 = -1.0;

const G: f64 = 9.81;
const JUMP_SPEED: f64 = 3.0;
const JUMP_COST: f64 = 0.5;
const COMMAND: f64 = 1.0;
const FALL_REWARD: f32 = -1.0;
const TRACK_LENGTH: f64 = 30.0;

/// The nominal perception noise (scale 1).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ScanNoise {
    /// Std of the per-episode shift of the whole scan, m.
    pub offset_std: f64,
    /// Std of the per-cell height noise.
    pub height_std: f64,
    /// Probability that a cell reads as ground.
    pub dropout: f64,
}

/// The noise of [`ScanNoise`] at scale 1.
pub const NOMINAL_NOISE: ScanNoise = ScanNoise {
    offset_std: 0.05,
    height_std: 0.1,
    dropout: 0.05,
};

/// `num_envs` runners on their own tracks.
#[derive(Clone, Debug)]
pub struct PitJumper {
    spec: EnvSpec,
    noise_scale: f64,
    x: Vec<f64>,
    z: Vec<f64>,
    vz: Vec<f64>,
    v: Vec<f64>,
    airborne: Vec<bool>,
    offset: Vec<f64>,
    /// Pits of each env, `(start, end)` in m, sorted.
    pits: Vec<Vec<(f64, f64)>>,
    steps: Vec<usize>,
    returns: Vec<f64>,
    rngs: Vec<ChaCha8Rng>,
    obs: Observations,
    final_obs: Observations,
    rewards: Vec<f32>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
    invalid: Vec<bool>,
    episodes: Vec<EpisodeInfo>,
}

impl PitJumper {
    /// `num_envs` runners; env `i` draws its tracks and noise from stream `i` of `seed`; the
    /// student's `scan` carries `noise_scale` × [`NOMINAL_NOISE`].
    pub fn new(num_envs: usize, seed: u64, noise_scale: f64) -> Self {
        let group = |name: &str, dim| ObsGroupSpec {
            name: name.into(),
            dim,
        };
        let spec = EnvSpec {
            num_envs,
            action_dim: 2,
            obs_groups: vec![
                group("proprio", 4),
                group("scan_clean", SCAN_CELLS),
                group("scan", SCAN_CELLS),
            ],
            step_dt: DT,
            max_episode_steps: EPISODE_STEPS,
            mirror: None,
        };
        let rngs = (0..num_envs)
            .map(|i| {
                let mut r = ChaCha8Rng::seed_from_u64(seed);
                r.set_stream(i as u64);
                r
            })
            .collect();
        let obs = Observations::zeros(&spec);
        Self {
            noise_scale,
            x: vec![0.0; num_envs],
            z: vec![0.0; num_envs],
            vz: vec![0.0; num_envs],
            v: vec![COMMAND; num_envs],
            airborne: vec![false; num_envs],
            offset: vec![0.0; num_envs],
            pits: vec![Vec::new(); num_envs],
            steps: vec![0; num_envs],
            returns: vec![0.0; num_envs],
            rngs,
            final_obs: obs.clone(),
            obs,
            rewards: vec![0.0; num_envs],
            terminated: vec![false; num_envs],
            truncated: vec![false; num_envs],
            invalid: vec![false; num_envs],
            episodes: Vec::with_capacity(num_envs),
            spec,
        }
    }

    /// The noise scale of the student's scan.
    pub fn noise_scale(&self) -> f64 {
        self.noise_scale
    }

    /// Env `i`'s position along the track, m.
    pub fn position(&self, i: usize) -> f64 {
        self.x[i]
    }

    /// Env `i`'s pits, `(start, end)` in m.
    pub fn pits(&self, i: usize) -> &[(f64, f64)] {
        &self.pits[i]
    }

    /// Whether env `i` is in the air.
    pub fn airborne(&self, i: usize) -> bool {
        self.airborne[i]
    }

    fn reset_env(&mut self, i: usize) {
        let r = &mut self.rngs[i];
        let mut pits = std::mem::take(&mut self.pits[i]);
        pits.clear();
        let mut at = r.random_range(1.0..2.0);
        while at < TRACK_LENGTH {
            let w = r.random_range(0.2..0.5);
            pits.push((at, at + w));
            at += w + r.random_range(1.0..2.0);
        }
        self.pits[i] = pits;
        let n: f64 = StandardNormal.sample(r);
        self.offset[i] = n * NOMINAL_NOISE.offset_std * self.noise_scale;
        self.x[i] = 0.0;
        self.z[i] = 0.0;
        self.vz[i] = 0.0;
        self.v[i] = COMMAND;
        self.airborne[i] = false;
        self.steps[i] = 0;
        self.returns[i] = 0.0;
        self.write_obs(i);
    }

    fn in_pit(&self, i: usize, x: f64) -> bool {
        self.pits[i].iter().any(|&(a, b)| x > a && x < b)
    }

    fn write_obs(&mut self, i: usize) {
        let p = &mut self.obs.buffers[0][4 * i..4 * i + 4];
        p[0] = (self.v[i] - COMMAND) as f32;
        p[1] = self.z[i] as f32;
        p[2] = (self.vz[i] / JUMP_SPEED) as f32;
        p[3] = self.airborne[i] as u8 as f32;
        let s = self.noise_scale;
        for c in 0..SCAN_CELLS {
            let at = self.x[i] + SCAN_SPACING * (c + 1) as f64;
            let clean = if self.in_pit(i, at) { PIT_HEIGHT } else { 0.0 };
            let seen = self.in_pit(i, at + self.offset[i]);
            let r = &mut self.rngs[i];
            let n: f64 = StandardNormal.sample(r);
            let dropped = s > 0.0 && r.random_bool((NOMINAL_NOISE.dropout * s).min(1.0));
            let noisy = if dropped {
                0.0
            } else {
                (if seen { PIT_HEIGHT as f64 } else { 0.0 }) + n * NOMINAL_NOISE.height_std * s
            };
            self.obs.buffers[1][SCAN_CELLS * i + c] = clean;
            self.obs.buffers[2][SCAN_CELLS * i + c] = noisy as f32;
        }
    }

    /// Advances env `i` by one step under `action`; returns the reward and whether it fell.
    fn advance(&mut self, i: usize, action: &[f32]) -> (f64, bool) {
        let mut reward = 0.0;
        if !self.airborne[i] {
            self.v[i] = (COMMAND + 0.5 * action[0] as f64).clamp(0.2, 1.8);
            let jump = (action[1] as f64).min(1.0);
            if jump > 0.0 {
                self.airborne[i] = true;
                self.vz[i] = JUMP_SPEED * jump;
                reward -= JUMP_COST * jump * jump;
            }
        }
        self.x[i] += self.v[i] * DT;
        if self.airborne[i] {
            self.z[i] += self.vz[i] * DT - 0.5 * G * DT * DT;
            self.vz[i] -= G * DT;
            if self.z[i] <= 0.0 {
                self.z[i] = 0.0;
                self.vz[i] = 0.0;
                self.airborne[i] = false;
            }
        }
        let e = self.v[i] - COMMAND;
        reward += (-e * e / 0.09).exp();
        let fell = !self.airborne[i] && self.in_pit(i, self.x[i]);
        (reward, fell)
    }
}

impl VecEnv for PitJumper {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self) -> &Observations {
        for i in 0..self.spec.num_envs {
            self.reset_env(i);
        }
        &self.obs
    }

    fn step(&mut self, actions: &[f32]) -> StepOut<'_> {
        assert_eq!(actions.len(), 2 * self.spec.num_envs, "two actions per env");
        self.episodes.clear();
        for i in 0..self.spec.num_envs {
            let (reward, fell) = self.advance(i, &actions[2 * i..2 * i + 2]);
            let reward = if fell { FALL_REWARD as f64 } else { reward };
            self.rewards[i] = reward as f32;
            self.returns[i] += reward;
            self.steps[i] += 1;
            self.terminated[i] = fell;
            self.truncated[i] = !fell && self.steps[i] >= EPISODE_STEPS;
            self.write_obs(i);
            if fell || self.truncated[i] {
                for g in 0..3 {
                    let d = self.obs.dims[g];
                    let (o, f) = (&self.obs.buffers[g], &mut self.final_obs.buffers[g]);
                    f[d * i..d * (i + 1)].copy_from_slice(&o[d * i..d * (i + 1)]);
                }
                self.episodes.push(EpisodeInfo {
                    env: i,
                    return_: self.returns[i],
                    length: self.steps[i],
                    end: if fell {
                        EpisodeEnd::Terminated
                    } else {
                        EpisodeEnd::TimeOut
                    },
                    extras: vec![("distance_m".into(), self.x[i])],
                });
                self.reset_env(i);
            }
        }
        StepOut {
            obs: &self.obs,
            rewards: &self.rewards,
            terminated: &self.terminated,
            truncated: &self.truncated,
            invalid: &self.invalid,
            final_obs: &self.final_obs,
            episodes: &self.episodes,
            action_used: None,
        }
    }
}

/// Envs per rollout of [`teacher_config`] and [`student_config`].
pub const NUM_ENVS: usize = 256;

/// The teacher's setup: 64-64 ELU MLPs; the actor reads `proprio` and `scan_clean`, the
/// critic the same (the clean scan is privileged); 256 envs × 32 steps, rsl_rl's PPO with
/// γ = 0.98.
pub fn teacher_config(seed: u64) -> TrainConfig {
    let net = |groups: &[&str]| NetworkConfig::mlp(groups, &[64, 64], Activation::Elu);
    TrainConfig {
        seed,
        num_steps_per_env: 32,
        reward_scale: 1.0,
        policy: ActorCriticConfig {
            actor: net(&["proprio", "scan_clean"]),
            critic: net(&["proprio", "scan_clean"]),
            init_noise_std: 0.5,
            actor_output_init_scale: 1.0,
        },
        ppo: PpoConfig {
            gamma: 0.98,
            learning_rate: 1e-3,
            schedule: LrSchedule::Adaptive,
            entropy_coef: 0.0,
            ..PpoConfig::default()
        },
        normalizer: NormalizerConfig::default(),
        student: None,
    }
}

/// The student's setup: the teacher's, with the actor reading the noisy `scan` instead of
/// `scan_clean` (the critic keeps the clean view), trained by `student`'s method.
pub fn student_config(seed: u64, student: crate::algorithms::StudentConfig) -> TrainConfig {
    let mut cfg = teacher_config(seed);
    cfg.policy.actor = NetworkConfig::mlp(&["proprio", "scan"], &[64, 64], Activation::Elu);
    cfg.student = Some(student);
    cfg
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn walking_into_a_pit_is_a_fall_and_jumping_clears_it() {
        let mut env = PitJumper::new(2, 3, 0.0);
        env.reset();
        let (a, b) = env.pits(0)[0];
        // Walk at 1 m/s: the first step whose end lies inside the pit ends the episode.
        let mut fell_at = None;
        for k in 0..60 {
            let out = env.step(&[0.0, -1.0, 0.0, -1.0]);
            if out.terminated[0] {
                fell_at = Some(k + 1);
                assert_eq!(out.rewards[0], FALL_REWARD);
                break;
            }
        }
        let k = fell_at.expect("walking into the pit ends the episode") as f64;
        assert!(
            k * 0.05 > a && (k - 1.0) * 0.05 <= a,
            "fell at step {k}, pit at {a}–{b}"
        );
        // A full jump from just before the edge clears it.
        let mut env = PitJumper::new(1, 3, 0.0);
        env.reset();
        let (a, b) = env.pits(0)[0];
        assert!(b - a < 0.5);
        while env.position(0) + 0.05 < a {
            assert!(!env.step(&[0.0, -1.0]).terminated[0]);
        }
        let out = env.step(&[0.0, 1.0]);
        assert!(!out.terminated[0]);
        assert!((out.rewards[0] - (1.0 - JUMP_COST as f32)).abs() < 1e-6);
        let mut landed_at = None;
        for _ in 0..20 {
            let out = env.step(&[0.0, -1.0]);
            assert!(!out.terminated[0], "the jump clears the pit");
            if !env.airborne(0) {
                landed_at = Some(env.position(0));
                break;
            }
        }
        assert!(landed_at.unwrap() > b);
    }

    #[test]
    fn the_clean_scan_shows_the_pit_and_the_noisy_one_follows_the_scale() {
        let mut env = PitJumper::new(64, 5, 0.0);
        let obs = env.reset().clone();
        for i in 0..64 {
            let (a, _) = env.pits(i)[0];
            let clean = obs.row("scan_clean", i).unwrap();
            for (c, &h) in clean.iter().enumerate() {
                let at = 0.05 * (c + 1) as f64;
                assert_eq!(h < 0.0, env.in_pit(i, at));
            }
            assert!(a >= 1.0 && clean[..19].iter().all(|&h| h == 0.0));
            assert_eq!(clean, obs.row("scan", i).unwrap(), "scale 0 is clean");
        }
        let mut noisy = PitJumper::new(256, 5, 2.0);
        let o = noisy.reset();
        let (c, n) = (o.group("scan_clean").unwrap(), o.group("scan").unwrap());
        let diff: f64 = c
            .iter()
            .zip(n)
            .map(|(a, b)| ((a - b) as f64).powi(2))
            .sum::<f64>()
            / c.len() as f64;
        // Per-cell std 0.2 at scale 2 (plus offsets and dropouts at pit edges).
        assert!(diff > 0.03 && diff < 0.2, "{diff}");
    }
}
