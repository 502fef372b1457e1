//! The on-policy training loop: collect a rollout from a [`VecEnv`], then update with PPO.
//!
//! Like rsl_rl's `OnPolicyRunner`, but the env is *handed in* at every call rather than owned,
//! so the same runner trains on a built-in toy task, on the MuJoCo locomotion env, or resumes
//! from a checkpoint with a fresh env, and knows nothing about any of them. One iteration is
//! [`OnPolicyRunner::collect`] (per step: `act → env.step → process_env_step`, then the returns)
//! followed by [`OnPolicyRunner::update`]; [`OnPolicyRunner::train`] is the one loop over both,
//! with a program's [`IterationHooks`] around each iteration (`dppo train`'s restart, log,
//! evaluate and save), and [`OnPolicyRunner::learn`] runs it with no hooks.
//!
//! A **student** (stage 2, `cfg.student`) is trained by the same loop: with a [`Teacher`]
//! attached ([`OnPolicyRunner::set_teacher`]) every state the student acts on is also labelled
//! with the teacher's action on its clean view, stored beside the rollout, and the update adds
//! the distillation term with the method's weights.
//!
//! All randomness comes from the config's seed through `ChaCha8Rng` streams: stream 0
//! initialises the weights, stream 1 samples actions, stream 2 shuffles minibatches. With the
//! same seed, env and thread count two runs give bit-identical weights; the sampling and
//! shuffling streams are saved in checkpoints so a resumed run continues the same sequence.
//!
//! Collection is batched over all envs (one actor and one critic forward per step) and writes
//! into the preallocated [`RolloutStorage`]; the only per-step allocations left are the input
//! tensors and candle's own intermediate results.

use std::collections::VecDeque;
use std::sync::Arc;
use std::time::Instant;

use candle_core::{DType, Device, Tensor};
use dppo_vecenv::{EnvSpec, EpisodeEnd, Observations, StepOut, VecEnv};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::algorithms::{PolicyMirror, Ppo, UpdateStats};
use crate::checkpoint::{CheckpointPaths, LearnerState, OptimizerState, seeded};
use crate::collective::{Collective, Solo};
use crate::config::TrainConfig;
use crate::storage::{RolloutStorage, StepFlags};
use crate::teacher::Teacher;
use crate::{Error, Result};
use dppo_nn::kernels::no_backward;
use dppo_nn::modules::actor_critic::sample_gaussian;
use dppo_nn::modules::{ActorCritic, Inference, ObsNormalizer};
use dppo_nn::util::{copy_to_slice, with_f32_slice};

/// Episodes kept for the running mean return / length (rsl_rl's window).
pub const EPISODE_WINDOW: usize = 100;

/// What one training iteration did.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct IterationStats {
    /// Iterations completed, this one included.
    pub iteration: u64,
    /// Env steps (over all envs) since the start of training.
    pub total_env_steps: u64,
    /// Mean undiscounted return of the last [`EPISODE_WINDOW`] finished episodes (NaN if none yet).
    pub mean_return: f64,
    /// Mean length of those episodes (NaN if none yet).
    pub mean_episode_length: f64,
    /// Episodes that finished during this iteration's rollout.
    pub episodes_finished: usize,
    /// Mean of each of the env's per-episode extras (`EpisodeInfo::extras`: reward terms per
    /// second, terrain level, …) over the episodes that finished in this rollout, in the order
    /// the env first reported them; empty if none finished.
    pub episode_extras: Vec<(String, f64)>,
    /// Transitions flagged invalid by the env in this rollout.
    pub invalid_transitions: usize,
    /// PPO's losses, KL, learning rate and skipped minibatches.
    pub update: UpdateStats,
    /// Mean policy standard deviation after the update.
    pub action_std: f64,
    /// Seconds spent collecting.
    pub collect_s: f64,
    /// Seconds spent updating.
    pub learn_s: f64,
    /// Env steps per second over the whole iteration.
    pub steps_per_s: f64,
}

/// What [`OnPolicyRunner::collect`] did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CollectStats {
    /// Episodes that finished.
    pub episodes_finished: usize,
    /// Sum of each per-episode extra over those episodes (divide by `episodes_finished`).
    pub episode_extras: Vec<(String, f64)>,
    /// Transitions flagged invalid.
    pub invalid_transitions: usize,
    /// Seconds.
    pub seconds: f64,
    /// Of those, seconds inside the env's `step` (the rest is the policy, the normaliser and
    /// the storage).
    pub env_seconds: f64,
}

/// Result of a deterministic evaluation.
#[derive(Clone, Debug, PartialEq)]
pub struct EvalStats {
    /// Mean return of the first episode of every env.
    pub mean_return: f64,
    /// Mean length of those episodes.
    pub mean_length: f64,
    /// Their returns, by env.
    pub returns: Vec<f64>,
    /// Whether each ended in failure (terminated), by env.
    pub failed: Vec<bool>,
}

impl EvalStats {
    /// Fraction of the episodes that did not fail.
    pub fn success_rate(&self) -> f64 {
        let n = self.failed.len().max(1) as f64;
        self.failed.iter().filter(|f| !**f).count() as f64 / n
    }
}

/// Scratch buffers reused every step.
#[derive(Clone, Debug, Default)]
struct Scratch {
    /// Per input group: normalised rows for critic-only passes (empty for groups the critic skips).
    critic_rows: Vec<Vec<f32>>,
    /// Envs whose bootstrap value is needed this step.
    rows: Vec<usize>,
    /// Values of those rows.
    values: Vec<f32>,
    /// `V` of the observations after the last step.
    last_values: Vec<f32>,
}

/// What a training program does around each iteration of [`OnPolicyRunner::train`].
pub trait IterationHooks<E: VecEnv> {
    /// The program's error type (it must hold the runner's).
    type Error: From<Error>;
    /// Before the next iteration collects (e.g. restart the env at a checkpoint boundary).
    fn before(
        &mut self,
        _runner: &mut OnPolicyRunner,
        _env: &mut E,
    ) -> std::result::Result<(), Self::Error> {
        Ok(())
    }
    /// After an iteration's update, with its stats (log, evaluate, save); `false` stops training.
    fn after(
        &mut self,
        runner: &OnPolicyRunner,
        env: &mut E,
        stats: &IterationStats,
    ) -> std::result::Result<bool, Self::Error>;
}

/// Collects rollouts and updates an actor-critic with PPO.
#[derive(Debug)]
pub struct OnPolicyRunner {
    pub(crate) cfg: TrainConfig,
    pub(crate) spec: EnvSpec,
    pub(crate) policy: ActorCritic,
    pub(crate) ppo: Ppo,
    pub(crate) normalizer: ObsNormalizer,
    pub(crate) sample_rng: ChaCha8Rng,
    pub(crate) shuffle_rng: ChaCha8Rng,
    pub(crate) iteration: u64,
    pub(crate) total_env_steps: u64,
    pub(crate) episode_returns: VecDeque<f64>,
    pub(crate) episode_lengths: VecDeque<f64>,
    storage: RolloutStorage,
    /// Raw observations of the input groups the next step acts on; `None` before the first reset.
    current: Option<Vec<Vec<f32>>>,
    scratch: Scratch,
    pending: Option<CollectStats>,
    teacher: Option<Teacher>,
    comm: Arc<dyn Collective>,
}

impl OnPolicyRunner {
    /// A runner for envs laid out as `spec`, weights initialised from `cfg.seed`.
    pub fn new(spec: &EnvSpec, cfg: TrainConfig) -> Result<Self> {
        Self::from_state(spec, LearnerState::new(spec, cfg)?)
    }

    /// A runner for envs laid out as `spec` that goes on from `state` (a checkpoint's, or a
    /// fresh one): its networks, statistics, optimiser, counters and RNG streams.
    pub fn from_state(spec: &EnvSpec, state: LearnerState) -> Result<Self> {
        let LearnerState {
            config: cfg,
            policy,
            normalizer,
            optimizer,
            iteration,
            total_env_steps,
            sample_rng,
            shuffle_rng,
            episode_returns,
            episode_lengths,
        } = state;
        cfg.validate()?;
        let fits = policy.inputs().iter().all(|(name, d)| {
            spec.obs_groups
                .iter()
                .any(|g| &g.name == name && g.dim == *d)
        });
        if policy.action_dim() != spec.action_dim || !fits {
            return Err(Error::Config(format!(
                "the learner's networks read {:?} and write {} actions; the env gives {:?} and {}",
                policy.inputs(),
                policy.action_dim(),
                spec.obs_groups
                    .iter()
                    .map(|g| (&g.name, g.dim))
                    .collect::<Vec<_>>(),
                spec.action_dim
            )));
        }
        let mut ppo = Ppo::new(cfg.ppo.clone(), &policy)?;
        if let Some(o) = optimizer {
            ppo.optimizer_mut().set_state(o.first, o.second, o.steps)?;
            ppo.set_learning_rate(o.learning_rate);
        }
        if cfg.ppo.mirror_augmentation {
            ppo.set_mirror(Some(policy_mirror(spec, &policy)?));
        }
        let labelled = cfg
            .student
            .as_ref()
            .is_some_and(|s| s.method.uses_teacher_labels());
        if let Some(s) = &cfg.student {
            ppo.set_loss_weights(s.loss_weights());
        }
        let dims: Vec<usize> = policy.inputs().iter().map(|g| g.1).collect();
        let storage =
            RolloutStorage::new(cfg.num_steps_per_env, spec.num_envs, spec.action_dim, &dims)
                .with_teacher_actions(labelled);
        let critic_set = policy.critic_inputs().to_vec();
        let scratch = Scratch {
            critic_rows: dims
                .iter()
                .enumerate()
                .map(|(i, d)| {
                    if critic_set.contains(&i) {
                        vec![0.0; d * spec.num_envs]
                    } else {
                        Vec::new()
                    }
                })
                .collect(),
            rows: Vec::with_capacity(spec.num_envs),
            values: vec![0.0; spec.num_envs],
            last_values: vec![0.0; spec.num_envs],
        };
        let window = |v: Vec<f64>| {
            let mut w = VecDeque::with_capacity(EPISODE_WINDOW);
            w.extend(v);
            w
        };
        Ok(Self {
            sample_rng,
            shuffle_rng,
            cfg,
            spec: spec.clone(),
            policy,
            ppo,
            normalizer,
            iteration,
            total_env_steps,
            episode_returns: window(episode_returns),
            episode_lengths: window(episode_lengths),
            storage,
            current: None,
            scratch,
            pending: None,
            teacher: None,
            comm: Arc::new(Solo),
        })
    }

    /// The learner's state as a checkpoint holds it. Its policy shares the runner's weights
    /// (a handle, not a copy: write it before training on).
    pub fn learner_state(&self) -> LearnerState {
        let adam = self.ppo.optimizer();
        LearnerState {
            config: self.cfg.clone(),
            policy: self.policy.clone(),
            normalizer: self.normalizer.clone(),
            optimizer: Some(OptimizerState {
                first: adam.first_moments().to_vec(),
                second: adam.second_moments().to_vec(),
                steps: adam.steps().to_vec(),
                learning_rate: self.ppo.learning_rate(),
            }),
            iteration: self.iteration,
            total_env_steps: self.total_env_steps,
            sample_rng: self.sample_rng.clone(),
            shuffle_rng: self.shuffle_rng.clone(),
            episode_returns: self.episode_returns.iter().copied().collect(),
            episode_lengths: self.episode_lengths.iter().copied().collect(),
        }
    }

    /// Trains as one rank of `comm` (see [`crate::collective`]): the normaliser's statistics,
    /// each minibatch's gradient and KL are summed over the ranks, and the env-step count is
    /// the run's (every rank's envs). Call it on every rank before the first iteration.
    pub fn set_collective(&mut self, comm: Arc<dyn Collective>) {
        self.ppo.set_collective(comm.clone());
        self.comm = comm;
    }

    /// The ranks this runner trains with.
    pub fn collective(&self) -> &dyn Collective {
        &*self.comm
    }

    /// Puts the action-sampling and minibatch-shuffle streams at `(seed, 1)` and `(seed, 2)`:
    /// each rank of a run draws its own actions and minibatches from a stream derived from the
    /// run's seed, its rank and the iteration (see `dppo train`), so a run resumed at any
    /// checkpoint draws as the one that never stopped.
    pub fn reseed_streams(&mut self, seed: u64) {
        self.sample_rng = seeded(seed, 1);
        self.shuffle_rng = seeded(seed, 2);
    }

    /// Writes a checkpoint (see [`crate::checkpoint`]).
    pub fn save_checkpoint(&self, stem: impl AsRef<std::path::Path>) -> Result<CheckpointPaths> {
        self.learner_state().write(stem)
    }

    /// A runner from the checkpoint `stem` for envs laid out as `spec`, with the config saved
    /// in it. The next collect resets the env (or call [`Self::set_observations`] to continue
    /// a running one).
    pub fn load_checkpoint(stem: impl AsRef<std::path::Path>, spec: &EnvSpec) -> Result<Self> {
        Self::from_state(spec, LearnerState::read(stem, spec, None)?)
    }

    /// A frozen teacher with a copy of this runner's policy, statistics and optimiser state
    /// (copied, so training the runner further does not change the teacher).
    pub fn to_teacher(&self) -> Result<Teacher> {
        let mut state = self.learner_state();
        let copy = ActorCritic::new(
            self.policy.config(),
            &self.spec,
            DType::F32,
            &mut seeded(0, 0),
        )?;
        copy.params().copy_from(self.policy.params())?;
        state.policy = copy;
        Ok(Teacher::from_state(state))
    }

    /// Attaches the teacher that labels the states of a student whose method learns from it
    /// (`cfg.student.method` `dppo` or `distill`); the labels are taken on the teacher's own
    /// groups of the same env steps. Attach it again after loading a student's checkpoint.
    pub fn set_teacher(&mut self, teacher: Teacher) -> Result<()> {
        if self.storage.teacher_actions.is_empty() {
            return Err(Error::Config(
                "a teacher labels only a student whose method learns from it (student.method dppo or distill)"
                    .into(),
            ));
        }
        if teacher.policy().action_dim() != self.spec.action_dim {
            return Err(Error::Config(format!(
                "the teacher has {} actions, the student {}",
                teacher.policy().action_dim(),
                self.spec.action_dim
            )));
        }
        self.teacher = Some(teacher);
        // The teacher must see the states the next step acts on: restart the rollout there.
        self.current = None;
        Ok(())
    }

    /// The attached teacher.
    pub fn teacher(&self) -> Option<&Teacher> {
        self.teacher.as_ref()
    }

    /// Starts the networks and the observation statistics from `teacher`'s (the student has
    /// the teacher's architecture; its groups take the statistics of the teacher's groups in
    /// their place, e.g. `scan` those of `scan_clean`); the optimiser continues the teacher's
    /// (Adam's moments and the learning rate, see [`Teacher`]).
    pub fn start_from(&mut self, teacher: &Teacher) -> Result<()> {
        let state = teacher.initialize(&self.policy, &self.normalizer.state())?;
        self.normalizer
            .set_state(state)
            .map_err(|e| Error::Config(format!("the student's normaliser: {e}")))?;
        teacher.continue_optimizer(&mut self.ppo)
    }

    /// The configuration.
    pub fn config(&self) -> &TrainConfig {
        &self.cfg
    }

    /// The env layout the runner was built for.
    pub fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    /// The actor-critic being trained.
    pub fn policy(&self) -> &ActorCritic {
        &self.policy
    }

    /// The PPO learner (optimiser state, learning rate).
    pub fn ppo(&self) -> &Ppo {
        &self.ppo
    }

    /// The observation normaliser.
    pub fn normalizer(&self) -> &ObsNormalizer {
        &self.normalizer
    }

    /// Iterations completed.
    pub fn iteration(&self) -> u64 {
        self.iteration
    }

    /// Env steps collected so far.
    pub fn total_env_steps(&self) -> u64 {
        self.total_env_steps
    }

    /// The raw observations (input groups, in [`ActorCritic::inputs`] order) the next step will
    /// act on; `None` until the first [`collect`](Self::collect) resets the env.
    pub fn observations(&self) -> Option<&[Vec<f32>]> {
        self.current.as_deref()
    }

    /// Continues from the given env observations instead of resetting the env at the next
    /// collect (e.g. after loading a checkpoint while keeping a running env).
    pub fn set_observations(&mut self, obs: &Observations) -> Result<()> {
        let mut cur = Vec::new();
        copy_groups(&self.policy, obs, self.spec.num_envs, &mut cur)?;
        if let Some(t) = &mut self.teacher {
            t.observe(obs, self.spec.num_envs)?;
        }
        self.current = Some(cur);
        Ok(())
    }

    /// Forgets the current observations: the next collect resets the env.
    pub fn clear_observations(&mut self) {
        self.current = None;
    }

    fn check_env(&self, spec: &EnvSpec) -> Result<()> {
        if spec.num_envs != self.spec.num_envs || spec.action_dim != self.spec.action_dim {
            return Err(Error::Env(format!(
                "env has {} envs × {} actions, the runner was built for {} × {}",
                spec.num_envs, spec.action_dim, self.spec.num_envs, self.spec.action_dim
            )));
        }
        for (name, d) in self.policy.inputs() {
            match spec.group_dim(name) {
                Some(x) if x == *d => {}
                Some(x) => {
                    return Err(dppo_nn::Error::GroupShape {
                        group: name.clone(),
                        reason: format!("env gives width {x}, the networks expect {d}"),
                    }
                    .into());
                }
                None => {
                    return Err(dppo_nn::Error::MissingGroup {
                        group: name.clone(),
                        network: "policy".into(),
                        available: spec
                            .obs_groups
                            .iter()
                            .map(|g| g.name.as_str())
                            .collect::<Vec<_>>()
                            .join(", "),
                    }
                    .into());
                }
            }
        }
        Ok(())
    }

    /// Runs the policy in `env` for `num_steps_per_env` steps, filling the rollout storage and
    /// computing advantages. The env is reset on the first call only. Each step is rsl_rl's
    /// `act → env.step → process_env_step`; the rollout ends with the returns.
    pub fn collect(&mut self, env: &mut dyn VecEnv) -> Result<CollectStats> {
        let t0 = Instant::now();
        self.check_env(env.spec())?;
        if !self.storage.teacher_actions.is_empty() && self.teacher.is_none() {
            return Err(Error::Config(
                "this student learns from a teacher but none is attached (set_teacher)".into(),
            ));
        }
        if self.current.is_none() {
            let obs = env.reset();
            let mut cur = Vec::new();
            copy_groups(&self.policy, obs, self.spec.num_envs, &mut cur)?;
            if let Some(t) = &mut self.teacher {
                t.observe(obs, self.spec.num_envs)?;
            }
            self.current = Some(cur);
        }
        let mut stats = CollectStats::default();
        self.storage.clear();
        with_f32_slice(self.policy.log_std(), |ls| {
            self.storage.log_std.copy_from_slice(ls)
        })?;
        for t in 0..self.cfg.num_steps_per_env {
            self.act(t)?;
            let t_env = Instant::now();
            let out = env.step(&self.storage.actions[self.storage.slot(t, self.spec.action_dim)]);
            stats.env_seconds += t_env.elapsed().as_secs_f64();
            self.process_env_step(t, out, &mut stats)?;
            self.storage.advance();
        }
        self.compute_returns()?;
        self.total_env_steps +=
            (self.cfg.num_steps_per_env * self.spec.num_envs * self.comm.size()) as u64;
        stats.seconds = t0.elapsed().as_secs_f64();
        self.pending = Some(stats.clone());
        Ok(stats)
    }

    /// Step `t`'s half before the env: normalises the current observations into the storage
    /// (updating the normaliser first), runs actor and critic, and samples the actions.
    fn act(&mut self, t: usize) -> Result<()> {
        let e_n = self.spec.num_envs;
        let a_n = self.spec.action_dim;
        let cur = self.current.as_ref().expect("observations present");
        let mut inputs = Vec::with_capacity(cur.len());
        let ranks = self.comm.size() > 1;
        if ranks {
            update_over_ranks(&mut self.normalizer, &*self.comm, self.policy.inputs(), cur);
        }
        for (g, (_, d)) in self.policy.inputs().iter().enumerate() {
            if !ranks {
                self.normalizer.update(g, &cur[g]);
            }
            if let Some(m) = self.ppo.mirror() {
                self.normalizer.symmetrize(g, &m.inputs[g]);
            }
            let slot = self.storage.slot(t, *d);
            let stored = Arc::make_mut(&mut self.storage.obs[g]);
            self.normalizer
                .normalize(g, &cur[g], &mut stored[slot.clone()]);
            inputs.push(Tensor::from_slice(
                &self.storage.obs[g][slot],
                (e_n, *d),
                &Device::Cpu,
            )?);
        }
        let (mean, values) = no_backward(|| -> Result<_> {
            Ok((
                self.policy.action_mean(&inputs)?,
                self.policy.value(&inputs)?,
            ))
        })?;
        let (aslot, sslot) = (self.storage.slot(t, a_n), self.storage.slot(t, 1));
        copy_to_slice(&mean, &mut self.storage.action_mean[aslot.clone()])?;
        copy_to_slice(&values, &mut self.storage.values[sslot.clone()])?;
        if let Some(teacher) = &mut self.teacher {
            teacher.label(&mut self.storage.teacher_actions[aslot.clone()])?;
        }
        let s = &mut self.storage;
        sample_gaussian(
            &s.action_mean[aslot.clone()],
            &s.log_std,
            &mut self.sample_rng,
            &mut s.actions[aslot],
            &mut s.log_probs[sslot],
        );
        Ok(())
    }

    /// Step `t`'s half after the env: flags and rewards into the storage, the value of the
    /// final state of every env that timed out (its bootstrap), finished episodes into the
    /// running means, and the next observations.
    fn process_env_step(
        &mut self,
        t: usize,
        out: StepOut<'_>,
        stats: &mut CollectStats,
    ) -> Result<()> {
        let e_n = self.spec.num_envs;
        if out.rewards.len() != e_n
            || out.terminated.len() != e_n
            || out.truncated.len() != e_n
            || out.invalid.len() != e_n
        {
            return Err(Error::Env(format!(
                "step returned buffers of the wrong length for {e_n} envs"
            )));
        }
        if let (Some(used), true) = (out.action_used, self.cfg.ppo.mask_unused_actions) {
            if used.len() != e_n * self.spec.action_dim {
                return Err(Error::Env(format!(
                    "step returned an action_used buffer of the wrong length for {e_n} envs"
                )));
            }
            self.storage.record_action_use(t, used);
        }
        let sslot = self.storage.slot(t, 1);
        self.scratch.rows.clear();
        for e in 0..e_n {
            let i = sslot.start + e;
            let f = StepFlags {
                terminated: out.terminated[e],
                truncated: out.truncated[e],
                invalid: out.invalid[e],
            };
            self.storage.flags[i] = f;
            self.storage.rewards[i] = out.rewards[e] * self.cfg.reward_scale;
            if f.invalid {
                stats.invalid_transitions += 1;
            } else if f.truncated && !f.terminated {
                self.scratch.rows.push(e);
            }
        }
        if !self.scratch.rows.is_empty() {
            let k = self.scratch.rows.len();
            let mut ts = Vec::with_capacity(self.policy.critic_inputs().len());
            for &g in self.policy.critic_inputs() {
                let (name, d) = &self.policy.inputs()[g];
                let src = read_group(
                    out.final_obs,
                    name,
                    e_n,
                    *d,
                    "a truncated env's `final_obs`",
                )?;
                let buf = &mut self.scratch.critic_rows[g];
                for (r, &e) in self.scratch.rows.iter().enumerate() {
                    self.normalizer.normalize(
                        g,
                        &src[e * d..(e + 1) * d],
                        &mut buf[r * d..(r + 1) * d],
                    );
                }
                ts.push(Tensor::from_slice(&buf[..k * d], (k, *d), &Device::Cpu)?);
            }
            let v = no_backward(|| self.policy.critic().forward(&ts))?;
            copy_to_slice(&v, &mut self.scratch.values[..k])?;
            for (r, &e) in self.scratch.rows.iter().enumerate() {
                self.storage.bootstrap_values[sslot.start + e] = self.scratch.values[r];
            }
        }
        for ep in out.episodes {
            stats.episodes_finished += 1;
            for (k, v) in &ep.extras {
                match stats.episode_extras.iter_mut().find(|(n, _)| n == k) {
                    Some((_, s)) => *s += v,
                    None => stats.episode_extras.push((k.clone(), *v)),
                }
            }
            if self.episode_returns.len() == EPISODE_WINDOW {
                self.episode_returns.pop_front();
                self.episode_lengths.pop_front();
            }
            self.episode_returns.push_back(ep.return_);
            self.episode_lengths.push_back(ep.length as f64);
        }
        if let Some(t) = &mut self.teacher {
            t.observe(out.obs, e_n)?;
        }
        let cur = self.current.as_mut().expect("observations present");
        for (g, (name, d)) in self.policy.inputs().iter().enumerate() {
            cur[g].copy_from_slice(read_group(
                out.obs,
                name,
                e_n,
                *d,
                "the step's observations",
            )?);
        }
        Ok(())
    }

    /// The value of the observations after the last step and the rollout's GAE returns (the
    /// observations are normalised with the current statistics, which the next rollout's first
    /// step will update with these same observations).
    fn compute_returns(&mut self) -> Result<()> {
        let e_n = self.spec.num_envs;
        let cur = self.current.as_ref().expect("observations present");
        let mut ts = Vec::with_capacity(self.policy.critic_inputs().len());
        for &g in self.policy.critic_inputs() {
            let d = self.policy.inputs()[g].1;
            let buf = &mut self.scratch.critic_rows[g];
            self.normalizer.normalize(g, &cur[g], &mut buf[..e_n * d]);
            ts.push(Tensor::from_slice(&buf[..e_n * d], (e_n, d), &Device::Cpu)?);
        }
        let v = no_backward(|| self.policy.critic().forward(&ts))?;
        copy_to_slice(&v, &mut self.scratch.last_values)?;
        let (gamma, lambda) = (self.cfg.ppo.gamma, self.cfg.ppo.lambda);
        self.storage
            .compute_returns(&self.scratch.last_values, gamma, lambda);
        Ok(())
    }

    /// Updates the networks from the collected rollout; call after [`collect`](Self::collect).
    pub fn update(&mut self) -> Result<IterationStats> {
        let collect = self
            .pending
            .take()
            .ok_or_else(|| Error::Config("update() called without a collected rollout".into()))?;
        let t0 = Instant::now();
        let update = self
            .ppo
            .update(&self.policy, &mut self.storage, &mut self.shuffle_rng)?;
        let learn_s = t0.elapsed().as_secs_f64();
        self.iteration += 1;
        let action_std = with_f32_slice(self.policy.log_std(), |ls| {
            ls.iter().map(|l| l.exp() as f64).sum::<f64>() / ls.len().max(1) as f64
        })?;
        let mean = |q: &VecDeque<f64>| {
            if q.is_empty() {
                f64::NAN
            } else {
                q.iter().sum::<f64>() / q.len() as f64
            }
        };
        let steps = (self.cfg.num_steps_per_env * self.spec.num_envs) as f64;
        Ok(IterationStats {
            iteration: self.iteration,
            total_env_steps: self.total_env_steps,
            mean_return: mean(&self.episode_returns),
            mean_episode_length: mean(&self.episode_lengths),
            episodes_finished: collect.episodes_finished,
            episode_extras: collect
                .episode_extras
                .iter()
                .map(|(k, v)| (k.clone(), v / collect.episodes_finished as f64))
                .collect(),
            invalid_transitions: collect.invalid_transitions,
            update,
            action_std,
            collect_s: collect.seconds,
            learn_s,
            steps_per_s: steps / (collect.seconds + learn_s).max(1e-9),
        })
    }

    /// The training loop: until `until` iterations are done (or a hook stops it),
    /// `hooks.before` → [`collect`](Self::collect) → [`update`](Self::update) → `hooks.after`.
    /// What a training program does around the iterations (restarts, logs, evaluation,
    /// checkpoints) lives in its hooks; the loop is this one.
    pub fn train<E: VecEnv, H: IterationHooks<E>>(
        &mut self,
        env: &mut E,
        until: u64,
        hooks: &mut H,
    ) -> std::result::Result<(), H::Error> {
        while self.iteration < until {
            hooks.before(self, env)?;
            self.collect(env)?;
            let stats = self.update()?;
            if !hooks.after(self, env, &stats)? {
                break;
            }
        }
        Ok(())
    }

    /// `iterations` more iterations with no hooks but `on_iteration`, which sees each
    /// iteration's stats; returns them all.
    pub fn learn<E: VecEnv>(
        &mut self,
        env: &mut E,
        iterations: usize,
        on_iteration: impl FnMut(&IterationStats),
    ) -> Result<Vec<IterationStats>> {
        struct Collect<F> {
            on_iteration: F,
            all: Vec<IterationStats>,
        }
        impl<E: VecEnv, F: FnMut(&IterationStats)> IterationHooks<E> for Collect<F> {
            type Error = Error;
            fn after(&mut self, _: &OnPolicyRunner, _: &mut E, s: &IterationStats) -> Result<bool> {
                (self.on_iteration)(s);
                self.all.push(s.clone());
                Ok(true)
            }
        }
        let mut hooks = Collect {
            on_iteration,
            all: Vec::with_capacity(iterations),
        };
        let until = self.iteration + iterations as u64;
        self.train(env, until, &mut hooks)?;
        Ok(hooks.all)
    }

    /// Mean actions (no sampling) for `obs`, normalised with the frozen statistics; `actions`
    /// is `[num_envs × action_dim]` for the env count of `obs`.
    pub fn act_deterministic(&self, obs: &Observations, actions: &mut [f32]) -> Result<()> {
        let a_n = self.policy.action_dim();
        let n = actions.len() / a_n.max(1);
        let mut rows = Vec::with_capacity(self.policy.actor_inputs().len());
        for &g in self.policy.actor_inputs() {
            let (name, d) = &self.policy.inputs()[g];
            rows.push(read_group(obs, name, n, *d, "the observations")?);
        }
        Ok(Inference::default().act(&self.policy, &self.normalizer, &rows, actions)?)
    }

    /// Runs the deterministic policy in `env` (reset first) until every env has finished one
    /// episode (or `max_steps` steps pass) and reports the returns of those first episodes.
    pub fn evaluate(&self, env: &mut dyn VecEnv, max_steps: usize) -> Result<EvalStats> {
        let n = env.spec().num_envs;
        let a_n = env.spec().action_dim;
        let mut actions = vec![0.0; n * a_n];
        let mut returns: Vec<Option<(f64, usize, bool)>> = vec![None; n];
        let obs = env.reset().clone();
        self.act_deterministic(&obs, &mut actions)?;
        let mut obs = obs;
        for _ in 0..max_steps {
            let out = env.step(&actions);
            for ep in out.episodes {
                if ep.env < n && returns[ep.env].is_none() {
                    returns[ep.env] =
                        Some((ep.return_, ep.length, ep.end == EpisodeEnd::Terminated));
                }
            }
            for (dst, src) in obs.buffers.iter_mut().zip(&out.obs.buffers) {
                dst.copy_from_slice(src);
            }
            if returns.iter().all(Option::is_some) {
                break;
            }
            self.act_deterministic(&obs, &mut actions)?;
        }
        let done: Vec<(f64, usize, bool)> = returns.iter().flatten().copied().collect();
        if done.is_empty() {
            return Err(Error::Env(format!(
                "no episode finished within {max_steps} steps"
            )));
        }
        let k = done.len() as f64;
        Ok(EvalStats {
            mean_return: done.iter().map(|r| r.0).sum::<f64>() / k,
            mean_length: done.iter().map(|r| r.1 as f64).sum::<f64>() / k,
            returns: done.iter().map(|r| r.0).collect(),
            failed: done.iter().map(|r| r.2).collect(),
        })
    }
}

/// The `[n × d]` rows of group `name` in `obs` (`what` names the observations in errors).
fn read_group<'a>(
    obs: &'a Observations,
    name: &str,
    n: usize,
    d: usize,
    what: &str,
) -> Result<&'a [f32]> {
    let src = obs
        .group(name)
        .ok_or_else(|| Error::Env(format!("{what} have no `{name}` group")))?;
    if src.len() != n * d {
        return Err(Error::Env(format!(
            "{what}: `{name}` has {} values, expected {n} × {d}",
            src.len()
        )));
    }
    Ok(src)
}

fn copy_groups(
    policy: &ActorCritic,
    obs: &Observations,
    n: usize,
    out: &mut Vec<Vec<f32>>,
) -> Result<()> {
    out.clear();
    for (name, d) in policy.inputs() {
        out.push(read_group(obs, name, n, *d, "the env's observations")?.to_vec());
    }
    Ok(())
}

/// The env's mirror maps for the policy's input groups, in its input order.
fn policy_mirror(spec: &EnvSpec, policy: &ActorCritic) -> Result<PolicyMirror> {
    let m = spec.mirror.as_ref().ok_or_else(|| {
        Error::Config(
            "ppo.mirror_augmentation is on but the env gives no mirror maps (its robot or gait \
             is not left-right symmetric)"
                .into(),
        )
    })?;
    let inputs = policy
        .inputs()
        .iter()
        .map(|(name, d)| match m.group(name) {
            Some(g) if g.len() == *d => Ok(g.clone()),
            _ => Err(Error::Config(format!(
                "ppo.mirror_augmentation: the env has no mirror map of width {d} for group `{name}`"
            ))),
        })
        .collect::<Result<Vec<_>>>()?;
    if m.actions.len() != spec.action_dim {
        return Err(Error::Config(
            "ppo.mirror_augmentation: the env's action mirror has the wrong width".into(),
        ));
    }
    Ok(PolicyMirror {
        inputs,
        actions: m.actions.clone(),
    })
}

/// Merges the batch of every rank (`cur[g]`: this rank's rows of group `g`) into the
/// normaliser, each group's moments summed over ranks: the same statistics on every rank.
fn update_over_ranks(
    normalizer: &mut ObsNormalizer,
    comm: &dyn Collective,
    groups: &[(String, usize)],
    cur: &[Vec<f32>],
) {
    // Rows and per-feature sums first (all groups in one sum), then squared deviations from
    // the global means: the two-pass variance, as a single process computes it.
    let mut sums = Vec::new();
    for (g, (_, d)) in groups.iter().enumerate() {
        let mut feature = vec![0.0f64; *d];
        for row in cur[g].chunks_exact((*d).max(1)) {
            for (m, &x) in feature.iter_mut().zip(row) {
                *m += x as f64;
            }
        }
        sums.push((cur[g].len() / (*d).max(1)) as f64);
        sums.extend(feature);
    }
    comm.sum_f64(&mut sums);
    let mut means = Vec::with_capacity(groups.len());
    let mut deviations = Vec::with_capacity(sums.len());
    let mut at = 0;
    for (g, (_, d)) in groups.iter().enumerate() {
        let n = sums[at];
        let mean: Vec<f64> = sums[at + 1..at + 1 + d]
            .iter()
            .map(|s| s / n.max(1.0))
            .collect();
        let mut dev = vec![0.0f64; *d];
        for row in cur[g].chunks_exact((*d).max(1)) {
            for ((v, &x), &m) in dev.iter_mut().zip(row).zip(&mean) {
                let e = x as f64 - m;
                *v += e * e;
            }
        }
        deviations.extend(dev);
        means.push((n, mean));
        at += 1 + d;
    }
    comm.sum_f64(&mut deviations);
    let mut at = 0;
    for (g, (n, mean)) in means.into_iter().enumerate() {
        let d = mean.len();
        let var = deviations[at..at + d]
            .iter()
            .map(|s| s / n.max(1.0))
            .collect();
        normalizer.merge(g, n, mean, var);
        at += d;
    }
}

#[cfg(test)]
mod tests {
    use dppo_vecenv::{EnvSpec, Observations, StepOut, VecEnv};

    use super::OnPolicyRunner;
    use crate::tasks::pit_jumper::{self, PitJumper};

    /// The toy task, noting the extras of every episode that ends.
    struct Noting {
        env: PitJumper,
        seen: Vec<f64>,
    }

    impl VecEnv for Noting {
        fn spec(&self) -> &EnvSpec {
            self.env.spec()
        }
        fn reset(&mut self) -> &Observations {
            self.env.reset()
        }
        fn step(&mut self, actions: &[f32]) -> StepOut<'_> {
            let out = self.env.step(actions);
            for ep in out.episodes {
                assert_eq!(ep.extras[0].0, "distance_m");
                self.seen.push(ep.extras[0].1);
            }
            out
        }
    }

    #[test]
    fn an_iteration_reports_the_mean_extras_of_its_finished_episodes() {
        let mut env = Noting {
            env: PitJumper::new(32, 3, 1.0),
            seen: Vec::new(),
        };
        let mut runner = OnPolicyRunner::new(env.spec(), pit_jumper::teacher_config(3)).unwrap();
        let mut before = 0;
        for _ in 0..8 {
            runner.collect(&mut env).unwrap();
            let s = runner.update().unwrap();
            let mine = &env.seen[before..];
            before = env.seen.len();
            assert_eq!(s.episodes_finished, mine.len());
            if mine.is_empty() {
                assert!(s.episode_extras.is_empty());
                continue;
            }
            let mean = mine.iter().sum::<f64>() / mine.len() as f64;
            assert_eq!(s.episode_extras.len(), 1);
            assert_eq!(s.episode_extras[0].0, "distance_m");
            assert!((s.episode_extras[0].1 - mean).abs() < 1e-12, "{s:?}");
        }
        assert!(before > 0, "no episode ended");
    }
}
