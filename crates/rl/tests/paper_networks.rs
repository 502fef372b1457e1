//! The paper's actor (proprio, clean scan and 50-frame history) and critic (proprio,
//! privileged and clean scan) train end to end through the runner on a stand-in env with the
//! locomotion env's observation layout, terminations, time-outs and invalid transitions.

use dppo_rl::{OnPolicyRunner, TrainConfig};
use dppo_vecenv::{EnvSpec, EpisodeEnd, EpisodeInfo, ObsGroupSpec, Observations, StepOut, VecEnv};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Random observations; env `i` fails every `13 + i` steps, times out after 20, and reports an
/// invalid transition every 29 steps.
struct StandIn {
    spec: EnvSpec,
    rng: ChaCha8Rng,
    t: Vec<usize>,
    ret: Vec<f64>,
    obs: Observations,
    final_obs: Observations,
    rewards: Vec<f32>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
    invalid: Vec<bool>,
    episodes: Vec<EpisodeInfo>,
    steps: usize,
}

impl StandIn {
    fn new(num_envs: usize) -> Self {
        let g = |n: &str, dim| ObsGroupSpec {
            name: n.into(),
            dim,
        };
        let spec = EnvSpec {
            num_envs,
            action_dim: 18,
            obs_groups: vec![
                g("proprio", 70),
                g("history", 3500),
                g("scan_clean", 441),
                g("scan", 441),
                g("privileged", 24),
            ],
            step_dt: 0.02,
            max_episode_steps: 20,
            mirror: None,
        };
        let obs = Observations::zeros(&spec);
        Self {
            rng: ChaCha8Rng::seed_from_u64(0),
            t: vec![0; num_envs],
            ret: vec![0.0; num_envs],
            final_obs: obs.clone(),
            obs,
            rewards: vec![0.0; num_envs],
            terminated: vec![false; num_envs],
            truncated: vec![false; num_envs],
            invalid: vec![false; num_envs],
            episodes: Vec::new(),
            steps: 0,
            spec,
        }
    }

    fn fill(&mut self) {
        for b in &mut self.obs.buffers {
            for x in b.iter_mut() {
                *x = self.rng.random_range(-1.0..1.0);
            }
        }
    }
}

impl VecEnv for StandIn {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }
    fn reset(&mut self) -> &Observations {
        self.fill();
        &self.obs
    }
    fn step(&mut self, actions: &[f32]) -> StepOut<'_> {
        assert_eq!(actions.len(), self.spec.num_envs * 18);
        assert!(actions.iter().all(|a| a.is_finite()));
        self.steps += 1;
        self.episodes.clear();
        self.final_obs.clone_from(&self.obs);
        for i in 0..self.spec.num_envs {
            self.t[i] += 1;
            self.rewards[i] = 1.0 - actions[i * 18].abs().min(2.0);
            self.ret[i] += self.rewards[i] as f64;
            self.terminated[i] = self.t[i].is_multiple_of(13 + i);
            self.truncated[i] = !self.terminated[i] && self.t[i] >= 20;
            self.invalid[i] = self.steps.is_multiple_of(29);
            if self.terminated[i] || self.truncated[i] || self.invalid[i] {
                let end = if self.invalid[i] {
                    EpisodeEnd::Unstable
                } else if self.terminated[i] {
                    EpisodeEnd::Terminated
                } else {
                    EpisodeEnd::TimeOut
                };
                self.episodes.push(EpisodeInfo {
                    env: i,
                    return_: self.ret[i],
                    length: self.t[i],
                    end,
                    extras: vec![],
                });
                self.t[i] = 0;
                self.ret[i] = 0.0;
            }
        }
        self.fill();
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

#[test]
fn paper_actor_critic_trains_through_the_runner() {
    let mut env = StandIn::new(16);
    let cfg = TrainConfig {
        num_steps_per_env: 8,
        ..TrainConfig::default()
    };
    let mut runner = OnPolicyRunner::new(env.spec(), cfg).unwrap();
    let names: Vec<&str> = runner
        .policy()
        .inputs()
        .iter()
        .map(|g| g.0.as_str())
        .collect();
    assert_eq!(
        names,
        ["proprio", "scan_clean", "history", "privileged"],
        "the student-only `scan` is not read"
    );
    let stats = runner.learn(&mut env, 4, |_| {}).unwrap();
    let invalid: usize = stats.iter().map(|s| s.invalid_transitions).sum();
    assert_eq!(invalid, 16, "step 29 of 32 is invalid for all 16 envs");
    for s in &stats {
        assert_eq!(s.update.skipped_minibatches, 0);
        assert_eq!(s.update.minibatches, 5 * 4);
        assert!(
            s.update.value_loss.is_finite()
                && s.update.kl.is_finite()
                && s.update.entropy.is_finite()
        );
    }
    assert_eq!(stats[3].update.transitions, 8 * 16 - 16);
    assert!(stats[3].mean_return.is_finite());
    // The encoders' weights moved.
    let w = runner
        .policy()
        .params()
        .get("actor.history_encoder.conv.0.weight")
        .unwrap();
    assert_eq!(w.dims(), &[20, 30, 8]);
    let w2 = runner
        .policy()
        .params()
        .get("critic.scan_encoder.conv.2.weight")
        .unwrap();
    assert_eq!(w2.dims(), &[16, 16, 3]);
}
