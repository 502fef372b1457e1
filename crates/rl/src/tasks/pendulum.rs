//! Gymnasium's `Pendulum-v1`, vectorised: the standard first check that a continuous-control
//! learner works.
//!
//! Dynamics, reward, limits and start distribution are Gymnasium's (`g = 10`, `m = l = 1`,
//! `dt = 0.05`, torque clipped to ±2, speed clipped to ±8,
//! `r = −(angle_normalize(θ)² + 0.1 θ̇² + 0.001 u²)`, start `θ ~ U(−π, π)`, `θ̇ ~ U(−1, 1)`),
//! computed in f64 as NumPy does, with the `TimeLimit` wrapper's 200 steps as a *truncation*:
//! the pendulum never fails, every episode ends in a time-out whose value is bootstrapped.
//! Observations `[cos θ, sin θ, θ̇]` come in the group `proprio`. The action is the torque; the
//! env clips it, as Gymnasium does. "Solved" is a mean return of at least −200 ([`SOLVED_RETURN`]).
//!
//! Each env has its own `ChaCha8Rng` stream of the task seed, so its episodes do not depend on
//! how many envs run beside it.

use std::f64::consts::PI;

use dppo_vecenv::{EnvSpec, EpisodeEnd, EpisodeInfo, ObsGroupSpec, Observations, StepOut, VecEnv};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::algorithms::{LrSchedule, PpoConfig};
use crate::config::TrainConfig;
use dppo_nn::modules::{Activation, ActorCriticConfig, NetworkConfig, NormalizerConfig};

/// Gymnasium's usual threshold for a solved Pendulum-v1.
pub const SOLVED_RETURN: f64 = -200.0;

const G: f64 = 10.0;
const M: f64 = 1.0;
const L: f64 = 1.0;
const DT: f64 = 0.05;
const MAX_SPEED: f64 = 8.0;
const MAX_TORQUE: f64 = 2.0;

/// `num_envs` pendulums stepped together.
#[derive(Clone, Debug)]
pub struct Pendulum {
    spec: EnvSpec,
    theta: Vec<f64>,
    theta_dot: Vec<f64>,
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

/// Gymnasium's `angle_normalize`: `((x + π) mod 2π) − π`.
pub fn angle_normalize(x: f64) -> f64 {
    (x + PI).rem_euclid(2.0 * PI) - PI
}

impl Pendulum {
    /// `num_envs` pendulums; env `i` draws its start states from stream `i` of `seed`.
    pub fn new(num_envs: usize, seed: u64) -> Self {
        let spec = EnvSpec {
            num_envs,
            action_dim: 1,
            obs_groups: vec![ObsGroupSpec {
                name: "proprio".into(),
                dim: 3,
            }],
            step_dt: DT,
            max_episode_steps: 200,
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
            theta: vec![0.0; num_envs],
            theta_dot: vec![0.0; num_envs],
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

    /// Sets env `i`'s state (tests, demonstrations).
    pub fn set_state(&mut self, i: usize, theta: f64, theta_dot: f64) {
        self.theta[i] = theta;
        self.theta_dot[i] = theta_dot;
        write_obs(&mut self.obs.buffers[0], i, theta, theta_dot);
    }

    /// The current observations (those the next step acts on).
    pub fn observations(&self) -> &Observations {
        &self.obs
    }

    /// Env `i`'s `(θ, θ̇)`.
    pub fn state(&self, i: usize) -> (f64, f64) {
        (self.theta[i], self.theta_dot[i])
    }

    fn reset_env(&mut self, i: usize) {
        let r = &mut self.rngs[i];
        self.theta[i] = r.random_range(-PI..PI);
        self.theta_dot[i] = r.random_range(-1.0..1.0);
        self.steps[i] = 0;
        self.returns[i] = 0.0;
        write_obs(
            &mut self.obs.buffers[0],
            i,
            self.theta[i],
            self.theta_dot[i],
        );
    }
}

fn write_obs(buf: &mut [f32], i: usize, theta: f64, theta_dot: f64) {
    buf[3 * i] = theta.cos() as f32;
    buf[3 * i + 1] = theta.sin() as f32;
    buf[3 * i + 2] = theta_dot as f32;
}

impl VecEnv for Pendulum {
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
        assert_eq!(actions.len(), self.spec.num_envs, "one torque per pendulum");
        self.episodes.clear();
        for i in 0..self.spec.num_envs {
            let u = (actions[i] as f64).clamp(-MAX_TORQUE, MAX_TORQUE);
            let (th, thdot) = (self.theta[i], self.theta_dot[i]);
            let cost = angle_normalize(th).powi(2) + 0.1 * thdot * thdot + 0.001 * u * u;
            let mut new_thdot =
                thdot + (3.0 * G / (2.0 * L) * th.sin() + 3.0 / (M * L * L) * u) * DT;
            new_thdot = new_thdot.clamp(-MAX_SPEED, MAX_SPEED);
            let new_th = th + new_thdot * DT;
            self.theta[i] = new_th;
            self.theta_dot[i] = new_thdot;
            self.rewards[i] = -cost as f32;
            self.returns[i] -= cost;
            self.steps[i] += 1;
            write_obs(&mut self.obs.buffers[0], i, new_th, new_thdot);
            self.truncated[i] = self.steps[i] >= self.spec.max_episode_steps;
            if self.truncated[i] {
                let (o, f) = (&self.obs.buffers[0], &mut self.final_obs.buffers[0]);
                f[3 * i..3 * i + 3].copy_from_slice(&o[3 * i..3 * i + 3]);
                self.episodes.push(EpisodeInfo {
                    env: i,
                    return_: self.returns[i],
                    length: self.steps[i],
                    end: EpisodeEnd::TimeOut,
                    extras: Vec::new(),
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

/// The PPO setup the learning test uses: 64-64 ELU MLPs for actor and critic, 256 envs × 32
/// steps per rollout, a shorter horizon (γ = 0.95, λ = 0.99), a fixed learning rate of 1e-3, no
/// entropy bonus, an unclipped value loss and rewards scaled by 0.1 (returns near −1000 would
/// otherwise take the clipped value loss hundreds of iterations to reach). Tuned on seeds 0–5:
/// the adaptive-KL schedule reaches −200 as fast but swings between 1e-5 and 1e-2 on this task
/// and some seeds collapse afterwards; the fixed rate stays on the plateau (−140 … −190).
pub fn ppo_config(seed: u64) -> TrainConfig {
    TrainConfig {
        seed,
        num_steps_per_env: 32,
        reward_scale: 0.1,
        policy: ActorCriticConfig {
            actor: NetworkConfig::mlp(&["proprio"], &[64, 64], Activation::Elu),
            critic: NetworkConfig::mlp(&["proprio"], &[64, 64], Activation::Elu),
            init_noise_std: 1.0,
            actor_output_init_scale: 1.0,
        },
        ppo: PpoConfig {
            gamma: 0.95,
            lambda: 0.99,
            num_learning_epochs: 5,
            num_mini_batches: 4,
            learning_rate: 1e-3,
            schedule: LrSchedule::Fixed,
            entropy_coef: 0.0,
            use_clipped_value_loss: false,
            ..PpoConfig::default()
        },
        normalizer: NormalizerConfig::default(),
        student: None,
    }
}

/// Envs per rollout used with [`ppo_config`].
pub const PPO_NUM_ENVS: usize = 256;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_step_matches_gymnasium_by_hand() {
        let mut env = Pendulum::new(2, 0);
        env.reset();
        env.set_state(0, 1.0, 0.5);
        env.set_state(1, 1.5, 7.9);
        let out = env.step(&[5.0, 0.5]);
        // env 0: u clipped to 2; cost = 1 + 0.1·0.25 + 0.001·4 = 1.029
        assert!((out.rewards[0] as f64 + 1.029).abs() < 1e-6);
        let thdot0 = 0.5 + (15.0 * 1f64.sin() + 3.0 * 2.0) * 0.05;
        let (th, thd) = env.state(0);
        assert!((thd - thdot0).abs() < 1e-12);
        assert!((th - (1.0 + thdot0 * 0.05)).abs() < 1e-12);
        // env 1: speed clipped to 8
        let (_, thd1) = env.state(1);
        assert_eq!(thd1, 8.0);
        assert!((angle_normalize(3.5) - (3.5 - 2.0 * PI)).abs() < 1e-12);
        assert!((angle_normalize(-PI - 0.1) - (PI - 0.1)).abs() < 1e-12);
    }

    #[test]
    fn episodes_time_out_after_200_steps_with_final_obs() {
        let mut env = Pendulum::new(3, 1);
        env.reset();
        for t in 1..=200 {
            let before = env.state(0);
            let out = env.step(&[0.0; 3]);
            if t < 200 {
                assert!(out.truncated.iter().all(|&x| !x));
                assert!(out.episodes.is_empty());
            } else {
                assert!(out.truncated.iter().all(|&x| x));
                assert!(out.terminated.iter().all(|&x| !x));
                assert_eq!(out.episodes.len(), 3);
                assert_eq!(out.episodes[0].length, 200);
                assert_eq!(out.episodes[0].end, EpisodeEnd::TimeOut);
                // final_obs is the state after the last step, obs the new episode's start.
                let thdot = (before.1 + (15.0 * before.0.sin()) * 0.05).clamp(-8.0, 8.0);
                assert!((out.final_obs.row("proprio", 0).unwrap()[2] as f64 - thdot).abs() < 1e-5);
                assert!(out.obs.row("proprio", 0).unwrap()[2].abs() <= 1.0);
            }
        }
    }

    #[test]
    fn envs_do_not_depend_on_their_neighbours() {
        let mut a = Pendulum::new(1, 5);
        let mut b = Pendulum::new(4, 5);
        a.reset();
        b.reset();
        assert_eq!(a.state(0), b.state(0));
    }
}
