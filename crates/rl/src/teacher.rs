//! The frozen teacher of stage 2: a trained policy that labels the states a student visits with
//! its deterministic action on the clean view of each state, and whose weights and observation
//! statistics a student starts from.
//!
//! The teacher reads its own observation groups (e.g. `scan_clean`) from the same env step the
//! student reads its groups (e.g. `scan`) from, so both see one state, each through its own
//! sensors. Its normaliser is frozen at the statistics it was trained with.
//!
//! A student that starts from the teacher also continues its optimiser: Adam's moments and the
//! adaptive learning rate the teacher ended with. With fresh moments, Adam's first step moves
//! every weight by the full learning rate (`m̂/√v̂ = ±1`), which on a trained network is a jump:
//! measured on the humanoid, a student from the paper-rewards teacher saw a KL of 22.8 in its
//! first update and its learning rate fell to the floor (1e-5).

use std::path::Path;

use dppo_vecenv::{EnvSpec, Observations};

use crate::checkpoint::{LearnerState, OptimizerState};
use crate::{Error, Result};
use dppo_nn::modules::{ActorCritic, Inference, NormalizerState, ObsNormalizer};

/// A frozen policy and its observation statistics.
#[derive(Debug)]
pub struct Teacher {
    policy: ActorCritic,
    normalizer: ObsNormalizer,
    /// Raw rows of each actor group (actor order) for the states to label, `[n × dim]`.
    rows: Vec<Vec<f32>>,
    /// Inference's buffers.
    inference: Inference,
    /// The optimiser state the teacher ended with.
    optimizer: OptimizerState,
}

impl Teacher {
    /// The policy of the checkpoint `stem`, built for envs laid out as `spec`.
    pub fn from_checkpoint(stem: impl AsRef<Path>, spec: &EnvSpec) -> Result<Self> {
        Ok(Self::from_state(LearnerState::read(stem, spec, None)?))
    }

    /// The teacher of a learner's state: its policy, statistics and optimiser.
    pub fn from_state(state: LearnerState) -> Self {
        Self::new(
            state.policy,
            state.normalizer,
            state.optimizer.unwrap_or_default(),
        )
    }

    fn new(policy: ActorCritic, normalizer: ObsNormalizer, optimizer: OptimizerState) -> Self {
        let n = policy.actor_inputs().len();
        Self {
            policy,
            normalizer,
            rows: vec![Vec::new(); n],
            inference: Inference::default(),
            optimizer,
        }
    }

    /// The learning rate the teacher ended with (a student that starts from it starts there).
    pub fn learning_rate(&self) -> f64 {
        self.optimizer.learning_rate
    }

    /// Starts `ppo`'s optimiser where the teacher's ended (same parameters, same order).
    pub(crate) fn continue_optimizer(&self, ppo: &mut crate::Ppo) -> Result<()> {
        let o = &self.optimizer;
        ppo.optimizer_mut()
            .set_state(o.first.clone(), o.second.clone(), o.steps.clone())?;
        ppo.set_learning_rate(o.learning_rate);
        Ok(())
    }

    /// The teacher's networks.
    pub fn policy(&self) -> &ActorCritic {
        &self.policy
    }

    /// Its observation statistics.
    pub fn normalizer(&self) -> &ObsNormalizer {
        &self.normalizer
    }

    /// The groups the teacher's actor reads (name, width), in its order.
    pub fn groups(&self) -> Vec<(String, usize)> {
        self.policy.actor().groups().to_vec()
    }

    /// Reads the teacher's groups of `n` envs from `obs`: the states [`label`](Self::label)
    /// labels next.
    pub fn observe(&mut self, obs: &Observations, n: usize) -> Result<()> {
        for (k, &g) in self.policy.actor_inputs().iter().enumerate() {
            let (name, d) = &self.policy.inputs()[g];
            let src = obs.group(name).ok_or_else(|| {
                Error::Env(format!(
                    "the teacher reads the group `{name}`, which the env does not give"
                ))
            })?;
            if src.len() != n * d {
                return Err(Error::Env(format!(
                    "the teacher's group `{name}` has {} values, expected {n} × {d}",
                    src.len()
                )));
            }
            self.rows[k].clear();
            self.rows[k].extend_from_slice(src);
        }
        Ok(())
    }

    /// The teacher's mean actions `[n × action_dim]` on the states last
    /// [`observe`](Self::observe)d, into `out`.
    pub fn label(&mut self, out: &mut [f32]) -> Result<()> {
        let rows: Vec<&[f32]> = self.rows.iter().map(Vec::as_slice).collect();
        Ok(self
            .inference
            .act(&self.policy, &self.normalizer, &rows, out)?)
    }

    /// Copies the teacher's weights into `student` (same architecture; the student's actor
    /// may read other groups, e.g. `scan` for `scan_clean`) and returns the normaliser state
    /// that gives each student group the statistics of the teacher group in its place.
    pub fn initialize(
        &self,
        student: &ActorCritic,
        current: &NormalizerState,
    ) -> Result<NormalizerState> {
        student.params().copy_from(self.policy.params()).map_err(|e| {
            Error::Config(format!(
                "the student cannot start from the teacher: {e} (the two must have the same networks)"
            ))
        })?;
        // Student group ↔ teacher group, paired by position in each network's inputs.
        let mut pairs: Vec<(String, String)> = Vec::new();
        for (s, t) in [
            (student.actor().groups(), self.policy.actor().groups()),
            (student.critic().groups(), self.policy.critic().groups()),
        ] {
            for ((sn, sd), (tn, td)) in s.iter().zip(t) {
                if sd != td {
                    return Err(Error::Config(format!(
                        "the student's group `{sn}` has width {sd}, the teacher's `{tn}` in its \
                         place {td}"
                    )));
                }
                if !pairs.iter().any(|p| p.0 == *sn) {
                    pairs.push((sn.clone(), tn.clone()));
                }
            }
        }
        let teacher = self.normalizer.state();
        let mut state = current.clone();
        for (name, stats) in &mut state.groups {
            let from = pairs.iter().find(|p| p.0 == *name).map(|p| &p.1);
            if let Some(t) = from.and_then(|f| teacher.groups.iter().find(|g| g.0 == *f)) {
                *stats = t.1.clone();
            }
        }
        Ok(state)
    }
}
