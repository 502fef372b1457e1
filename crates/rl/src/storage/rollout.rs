//! The rollout buffer and generalised advantage estimation.
//!
//! One buffer per quantity, each a flat `Vec<f32>` laid out `[step × env × dim]` and allocated
//! once, when the runner is built: collecting a rollout writes into slots, never allocates. The
//! observations stored are the *normalised* network inputs (the normaliser is frozen during the
//! update, so normalising once at collection time is the same as normalising every epoch).
//!
//! Episode ends are told apart, because they mean different things for the return:
//!
//! * **terminated** (a failure): the value after the step is zero; nothing is bootstrapped.
//! * **truncated** (a time-out): the episode could have gone on, so the target bootstraps from
//!   `V(s_final)`, the value of the state the env was in *before* it was reset (the env hands
//!   those observations over as `final_obs`). rsl_rl approximates this with the value of the
//!   current state; we use the real one.
//! * **invalid** (an unstable simulation): the transition is dropped from the loss and the GAE
//!   chain is cut there; the step before it bootstraps from the value of the (valid) state the
//!   invalid step started from.
//!
//! In every one of these cases the advantage of the step before does not flow across the reset.

use std::sync::Arc;

/// Per-step flags of one transition.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct StepFlags {
    /// The episode failed on this step.
    pub terminated: bool,
    /// The episode hit its time limit on this step.
    pub truncated: bool,
    /// The transition must not reach the learner.
    pub invalid: bool,
}

/// Everything PPO needs about a rollout, `num_steps × num_envs` transitions.
#[derive(Clone, Debug)]
pub struct RolloutStorage {
    num_steps: usize,
    num_envs: usize,
    action_dim: usize,
    group_dims: Vec<usize>,
    step: usize,
    /// Normalised observations per input group, `[step × env × dim]`. Shared, so that an
    /// update's ops read a group's rows in place (`dppo_nn::IndexedRows`); written through
    /// `Arc::make_mut`, which copies only while an op still holds the buffer.
    pub obs: Vec<Arc<Vec<f32>>>,
    /// Actions taken (as sampled, before any clipping by the env), `[step × env × action]`.
    pub actions: Vec<f32>,
    /// Mean action of the behaviour policy, `[step × env × action]`.
    pub action_mean: Vec<f32>,
    /// `log π_old(a | s)`, `[step × env]`.
    pub log_probs: Vec<f32>,
    /// `V_old(s)`, `[step × env]`.
    pub values: Vec<f32>,
    /// Rewards, `[step × env]`.
    pub rewards: Vec<f32>,
    /// `V(s_final)` for truncated transitions (unspecified elsewhere), `[step × env]`.
    pub bootstrap_values: Vec<f32>,
    /// Episode-end flags, `[step × env]`.
    pub flags: Vec<StepFlags>,
    /// GAE advantages (normalised by the algorithm before use), `[step × env]`.
    pub advantages: Vec<f32>,
    /// Value targets `A + V_old`, `[step × env]`.
    pub returns: Vec<f32>,
    /// `log σ` of the behaviour policy (state-independent), `[action]`.
    pub log_std: Vec<f32>,
    /// The teacher's actions on the same states, `[step × env × action]`, for a student whose
    /// loss has a distillation term; empty otherwise (see [`with_teacher_actions`](Self::with_teacher_actions)).
    pub teacher_actions: Vec<f32>,
    /// 1 where an action entry took effect, 0 where the env ignored it (`StepOut::action_used`),
    /// `[step × env × action]`; empty while no step has reported ignored entries, and then
    /// [`log_probs`](Self::log_probs) are over the used entries only.
    pub action_mask: Vec<f32>,
}

impl RolloutStorage {
    /// Buffers for `num_steps × num_envs` transitions with the given observation-group widths.
    pub fn new(num_steps: usize, num_envs: usize, action_dim: usize, group_dims: &[usize]) -> Self {
        let n = num_steps * num_envs;
        Self {
            num_steps,
            num_envs,
            action_dim,
            group_dims: group_dims.to_vec(),
            step: 0,
            obs: group_dims
                .iter()
                .map(|d| Arc::new(vec![0.0; n * d]))
                .collect(),
            actions: vec![0.0; n * action_dim],
            action_mean: vec![0.0; n * action_dim],
            log_probs: vec![0.0; n],
            values: vec![0.0; n],
            rewards: vec![0.0; n],
            bootstrap_values: vec![0.0; n],
            flags: vec![StepFlags::default(); n],
            advantages: vec![0.0; n],
            returns: vec![0.0; n],
            log_std: vec![0.0; action_dim],
            teacher_actions: Vec::new(),
            action_mask: Vec::new(),
        }
    }

    /// Adds (or drops) the buffer of teacher actions.
    pub fn with_teacher_actions(mut self, on: bool) -> Self {
        let n = if on { self.len() * self.action_dim } else { 0 };
        self.teacher_actions = vec![0.0; n];
        self
    }

    /// Steps per env in a full rollout.
    pub fn num_steps(&self) -> usize {
        self.num_steps
    }

    /// Envs per step.
    pub fn num_envs(&self) -> usize {
        self.num_envs
    }

    /// Action width.
    pub fn action_dim(&self) -> usize {
        self.action_dim
    }

    /// Widths of the stored observation groups.
    pub fn group_dims(&self) -> &[usize] {
        &self.group_dims
    }

    /// Transitions in a full rollout.
    pub fn len(&self) -> usize {
        self.num_steps * self.num_envs
    }

    /// True for a zero-sized buffer.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Steps written since the last [`clear`](Self::clear).
    pub fn step(&self) -> usize {
        self.step
    }

    /// True once every step slot is written.
    pub fn is_full(&self) -> bool {
        self.step == self.num_steps
    }

    /// Marks the current step as written and moves to the next slot.
    pub fn advance(&mut self) {
        assert!(self.step < self.num_steps, "rollout storage overflow");
        self.step += 1;
    }

    /// Forgets the rollout (buffers are reused as they are).
    pub fn clear(&mut self) {
        self.step = 0;
        self.action_mask.fill(1.0);
    }

    /// Records which entries of step `t`'s actions took effect (`used`, `[env × action]`) and
    /// makes the step's log-probabilities those of the used entries.
    pub fn record_action_use(&mut self, t: usize, used: &[bool]) {
        let a = self.action_dim;
        if self.action_mask.is_empty() {
            self.action_mask = vec![1.0; self.actions.len()];
        }
        let (aslot, sslot) = (self.slot(t, a), self.slot(t, 1));
        for (e, u) in used.chunks_exact(a).enumerate() {
            let row = aslot.start + e * a..aslot.start + (e + 1) * a;
            for (m, &x) in self.action_mask[row.clone()].iter_mut().zip(u) {
                *m = if x { 1.0 } else { 0.0 };
            }
            if u.contains(&false) {
                self.log_probs[sslot.start + e] = dppo_nn::modules::gaussian_log_prob_row(
                    &self.actions[row.clone()],
                    &self.action_mean[row],
                    &self.log_std,
                    u,
                );
            }
        }
    }

    /// Range of step `t` in a `[step × env × width]` buffer.
    pub fn slot(&self, t: usize, width: usize) -> std::ops::Range<usize> {
        let n = self.num_envs * width;
        t * n..(t + 1) * n
    }

    /// Computes advantages and returns with [`gae`], `last_values` being `V` of the
    /// observations after the last step.
    pub fn compute_returns(&mut self, last_values: &[f32], gamma: f32, lambda: f32) {
        gae(
            &GaeInput {
                num_steps: self.num_steps,
                num_envs: self.num_envs,
                rewards: &self.rewards,
                values: &self.values,
                bootstrap_values: &self.bootstrap_values,
                flags: &self.flags,
                last_values,
                gamma,
                lambda,
            },
            &mut self.advantages,
            &mut self.returns,
        );
    }

    /// Indices (`t · num_envs + env`) of the transitions that may reach the loss.
    pub fn valid_indices(&self, out: &mut Vec<u32>) {
        out.clear();
        out.extend(
            self.flags
                .iter()
                .enumerate()
                .filter(|(_, f)| !f.invalid)
                .map(|(i, _)| i as u32),
        );
    }
}

/// What [`gae`] reads, all `[step × env]` except `last_values` (`[env]`).
#[derive(Clone, Copy, Debug)]
pub struct GaeInput<'a> {
    /// Steps.
    pub num_steps: usize,
    /// Envs.
    pub num_envs: usize,
    /// `r_t`.
    pub rewards: &'a [f32],
    /// `V(s_t)`.
    pub values: &'a [f32],
    /// `V(s_final)` where truncated.
    pub bootstrap_values: &'a [f32],
    /// Episode-end flags.
    pub flags: &'a [StepFlags],
    /// `V(s_T)`, the observations after the last step.
    pub last_values: &'a [f32],
    /// Discount.
    pub gamma: f32,
    /// GAE λ.
    pub lambda: f32,
}

/// Generalised advantage estimation with time-outs bootstrapped from `V(s_final)`:
///
/// ```text
/// δ_t = r_t + γ·V_next − V(s_t)     A_t = δ_t + γλ·A_{t+1}·[t+1 continues the episode]
/// ```
///
/// where `V_next` is `V(s_{t+1})` (or `last_values` after the last step) when the episode goes
/// on, `V(s_final)` on a time-out and `0` on a termination; time-outs and terminations also cut
/// the `A_{t+1}` term. An invalid transition gets `A = 0`, `R = V` (it is masked out of the
/// loss) and cuts the chain: the step before it bootstraps from `V(s_t)` of the invalid step.
/// Computed in f64, written as f32.
pub fn gae(inp: &GaeInput<'_>, advantages: &mut [f32], returns: &mut [f32]) {
    let (t_n, e_n) = (inp.num_steps, inp.num_envs);
    let (gamma, lambda) = (inp.gamma as f64, inp.lambda as f64);
    for e in 0..e_n {
        let mut next_value = inp.last_values[e] as f64;
        let mut next_adv = 0.0f64;
        for t in (0..t_n).rev() {
            let i = t * e_n + e;
            let f = inp.flags[i];
            let v = inp.values[i] as f64;
            let adv = if f.invalid {
                // Masked: the step before bootstraps from this (valid) start state, no GAE tail.
                next_value = v;
                next_adv = 0.0;
                advantages[i] = 0.0;
                returns[i] = v as f32;
                continue;
            } else if f.terminated {
                inp.rewards[i] as f64 - v
            } else if f.truncated {
                inp.rewards[i] as f64 + gamma * inp.bootstrap_values[i] as f64 - v
            } else {
                inp.rewards[i] as f64 + gamma * next_value - v + gamma * lambda * next_adv
            };
            advantages[i] = adv as f32;
            returns[i] = (adv + v) as f32;
            next_value = v;
            next_adv = adv;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One env, five steps: a plain step, a time-out, a plain step, a termination, a plain
    /// step bootstrapped from the last value. γ = 0.5, λ = 0.5.
    #[test]
    fn gae_bootstraps_timeouts_not_terminations() {
        let rewards = [1.0, 2.0, 0.0, -1.0, 3.0];
        let values = [0.5, 1.0, 2.0, 4.0, 1.0];
        let mut boot = [0.0; 5];
        boot[1] = 10.0; // V(s_final) of the time-out at t = 1
        let f = |terminated, truncated| StepFlags {
            terminated,
            truncated,
            invalid: false,
        };
        let flags = [
            f(false, false),
            f(false, true),
            f(false, false),
            f(true, false),
            f(false, false),
        ];
        let last = [2.0];
        let mut adv = [0.0; 5];
        let mut ret = [0.0; 5];
        gae(
            &GaeInput {
                num_steps: 5,
                num_envs: 1,
                rewards: &rewards,
                values: &values,
                bootstrap_values: &boot,
                flags: &flags,
                last_values: &last,
                gamma: 0.5,
                lambda: 0.5,
            },
            &mut adv,
            &mut ret,
        );
        // t=4: δ = 3 + 0.5·2 − 1 = 3;                       A = 3
        // t=3: terminated: δ = −1 − 4 = −5;                  A = −5
        // t=2: δ = 0 + 0.5·4 − 2 = 0; A = 0 + 0.25·(−5) = −1.25
        // t=1: time-out: δ = 2 + 0.5·10 − 1 = 6;             A = 6 (no tail across the reset)
        // t=0: δ = 1 + 0.5·1 − 0.5 = 1; A = 1 + 0.25·6 = 2.5
        let want = [2.5, 6.0, -1.25, -5.0, 3.0];
        for i in 0..5 {
            assert!(
                (adv[i] - want[i]).abs() < 1e-6,
                "A[{i}] = {} want {}",
                adv[i],
                want[i]
            );
            assert!((ret[i] - (want[i] + values[i])).abs() < 1e-6);
        }
    }

    #[test]
    fn invalid_transitions_are_masked_and_cut_the_chain() {
        // Two envs interleaved; env 1 has an invalid step at t = 1.
        let rewards = [1.0, 1.0, 1.0, 100.0, 1.0, 1.0];
        let values = [0.0, 0.0, 0.0, 3.0, 0.0, 0.0];
        let boot = [0.0; 6];
        let mut flags = [StepFlags::default(); 6];
        flags[3].invalid = true; // t = 1, env 1
        let last = [0.0, 0.0];
        let mut adv = [0.0; 6];
        let mut ret = [0.0; 6];
        gae(
            &GaeInput {
                num_steps: 3,
                num_envs: 2,
                rewards: &rewards,
                values: &values,
                bootstrap_values: &boot,
                flags: &flags,
                last_values: &last,
                gamma: 1.0,
                lambda: 1.0,
            },
            &mut adv,
            &mut ret,
        );
        // env 0: plain sums of rewards: 3, 2, 1.
        assert_eq!([adv[0], adv[2], adv[4]], [3.0, 2.0, 1.0]);
        // env 1: t=2: 1; t=1 invalid: 0 (its reward of 100 never reaches anyone);
        // t=0: δ = 1 + V(s_1) = 1 + 3, no tail.
        assert_eq!([adv[1], adv[3], adv[5]], [4.0, 0.0, 1.0]);
        let s = RolloutStorage {
            flags: flags.to_vec(),
            ..RolloutStorage::new(3, 2, 1, &[])
        };
        let mut idx = Vec::new();
        s.valid_indices(&mut idx);
        assert_eq!(idx, [0, 1, 2, 4, 5]);
    }
}
