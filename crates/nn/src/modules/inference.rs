//! A policy at inference: "normalise each group the actor reads, run the actor, take its mean"
//! in one place. Training's deterministic evaluation, a teacher labelling a student's states,
//! the robot-side controller and the export's reference vectors all act through
//! [`Inference::act`], so no runtime can normalise or feed the actor differently from training.

use candle_core::{Device, Tensor};

use super::{ActorCritic, ObsNormalizer};
use crate::kernels::no_backward;
use crate::util::copy_to_slice;
use crate::{Error, Result};

/// The buffers of one caller's inference (normalised copies of the actor's groups), kept
/// between calls so that acting allocates nothing once warm.
#[derive(Clone, Debug, Default)]
pub struct Inference {
    normalized: Vec<Vec<f32>>,
}

impl Inference {
    /// The mean action of `policy` (`[n × action_dim]`, into `out`) on the raw rows of the
    /// groups its actor reads: `rows[k]` is `[n × width]` of the actor's `k`-th group
    /// ([`ActorCritic::actor_inputs`] order), normalised with `normalizer`'s statistics of
    /// that group.
    pub fn act(
        &mut self,
        policy: &ActorCritic,
        normalizer: &ObsNormalizer,
        rows: &[&[f32]],
        out: &mut [f32],
    ) -> Result<()> {
        let actor = policy.actor_inputs();
        if rows.len() != actor.len() {
            return Err(Error::Config(format!(
                "the actor reads {} groups, {} were given",
                actor.len(),
                rows.len()
            )));
        }
        self.normalized.resize(actor.len(), Vec::new());
        let mut inputs = Vec::with_capacity(actor.len());
        for (k, &g) in actor.iter().enumerate() {
            let (name, d) = &policy.inputs()[g];
            let n = rows[k].len() / (*d).max(1);
            if rows[k].len() != n * d {
                return Err(Error::Config(format!(
                    "the actor's group `{name}` has {} values, not a multiple of its width {d}",
                    rows[k].len()
                )));
            }
            self.normalized[k].resize(n * d, 0.0);
            normalizer.normalize(g, rows[k], &mut self.normalized[k]);
            inputs.push(Tensor::from_slice(
                &self.normalized[k],
                (n, *d),
                &Device::Cpu,
            )?);
        }
        let mean = no_backward(|| policy.actor().forward(&inputs))?;
        copy_to_slice(&mean, out)
    }
}
