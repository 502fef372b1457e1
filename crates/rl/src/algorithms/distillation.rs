//! Stage 2: the student's loss, `L = α · ‖π_teacher(s) − π_student(s)‖² + β · L_PPO` (the
//! paper's Eq. for `L_total`), and the methods it is compared with.
//!
//! The teacher's action on a state is its deterministic mean action on the clean (privileged)
//! view of that state; the student's is its mean action on its own (noisy) view. The squared
//! norm is summed over the action dimensions and averaged over the minibatch's rows, as the
//! paper writes it (rsl_rl's distillation averages over the dimensions too, which would weigh the
//! term 1/18 as much on the humanoid).
//!
//! | method    | starts from          | teacher labels | loss                       |
//! |-----------|----------------------|----------------|----------------------------|
//! | `dppo`    | the teacher          | yes            | `α · L_distill + β · L_PPO` |
//! | `distill` | the teacher          | yes            | `L_distill` (DAgger)       |
//! | `rl`      | a fresh init (seed)  | no             | `L_PPO`                    |
//! | `rl-init` | the teacher          | no             | `L_PPO`                    |
//!
//! In every method the student acts in the env (on-policy, DAgger-style: the states labelled are
//! those the student visits), sampling with its Gaussian σ, and the learning rate follows PPO's
//! adaptive-KL schedule, so the methods differ only in their loss and their start.

use candle_core::Tensor;
use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// Which stage-2 method trains the student.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum StudentMethod {
    /// Distillation-PPO: the teacher's supervision plus PPO, from the teacher's weights.
    #[default]
    Dppo,
    /// Distillation only (DAgger): the student acts, the teacher labels, MSE only.
    Distill,
    /// PPO alone from a fresh initialisation, no teacher.
    Rl,
    /// PPO alone from the teacher's weights: separates initialisation from regularisation.
    RlInit,
}

impl StudentMethod {
    /// Every method, in table order.
    pub const ALL: [StudentMethod; 4] = [Self::Dppo, Self::Distill, Self::Rl, Self::RlInit];

    /// The name used in configs and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Self::Dppo => "dppo",
            Self::Distill => "distill",
            Self::Rl => "rl",
            Self::RlInit => "rl-init",
        }
    }

    /// Parses [`name`](Self::name).
    pub fn from_name(s: &str) -> Result<Self> {
        Self::ALL
            .into_iter()
            .find(|m| m.name() == s)
            .ok_or_else(|| {
                Error::Config(format!(
                    "unknown student method `{s}` (expected one of dppo, distill, rl, rl-init)"
                ))
            })
    }

    /// Whether the teacher labels the student's states.
    pub fn uses_teacher_labels(self) -> bool {
        matches!(self, Self::Dppo | Self::Distill)
    }

    /// Whether the student starts from the teacher's weights and normaliser.
    pub fn starts_from_teacher(self) -> bool {
        !matches!(self, Self::Rl)
    }
}

/// The stage-2 settings of a training config (absent for a teacher).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StudentConfig {
    /// The method.
    pub method: StudentMethod,
    /// The teacher's checkpoint (labels and initialisation); empty for `rl`.
    pub teacher: String,
    /// α, the weight of the distillation term in `dppo`.
    pub distill_weight: f64,
    /// β, the weight of the PPO loss in `dppo`.
    pub ppo_weight: f64,
}

impl Default for StudentConfig {
    fn default() -> Self {
        Self {
            method: StudentMethod::Dppo,
            teacher: String::new(),
            distill_weight: 0.5,
            ppo_weight: 0.5,
        }
    }
}

impl StudentConfig {
    /// Checks ranges.
    pub fn validate(&self) -> Result<()> {
        let ok = |x: f64| x.is_finite() && x >= 0.0;
        if !ok(self.distill_weight) || !ok(self.ppo_weight) {
            return Err(Error::Config(
                "student: distill_weight and ppo_weight must be finite and ≥ 0".into(),
            ));
        }
        if self.method == StudentMethod::Dppo && self.distill_weight + self.ppo_weight == 0.0 {
            return Err(Error::Config(
                "student: distill_weight and ppo_weight are both 0, nothing would be learned"
                    .into(),
            ));
        }
        Ok(())
    }

    /// The loss weights the method trains with.
    pub fn loss_weights(&self) -> LossWeights {
        match self.method {
            StudentMethod::Dppo => LossWeights {
                distill: self.distill_weight,
                ppo: self.ppo_weight,
            },
            StudentMethod::Distill => LossWeights {
                distill: 1.0,
                ppo: 0.0,
            },
            StudentMethod::Rl | StudentMethod::RlInit => LossWeights::PPO_ONLY,
        }
    }
}

/// `α` and `β` of `α · L_distill + β · L_PPO`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LossWeights {
    /// α.
    pub distill: f64,
    /// β (on the whole PPO loss: surrogate, value and entropy terms).
    pub ppo: f64,
}

impl LossWeights {
    /// Plain PPO (a teacher, or a student without supervision).
    pub const PPO_ONLY: LossWeights = LossWeights {
        distill: 0.0,
        ppo: 1.0,
    };
}

/// `mean over rows of Σ_j (teacher_j − student_j)²`; both `[n, action_dim]`.
pub fn distillation_loss(student_mean: &Tensor, teacher_actions: &Tensor) -> Result<Tensor> {
    Ok(student_mean
        .sub(teacher_actions)?
        .sqr()?
        .sum(1)?
        .mean_all()?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device};
    use dppo_nn::modules::testing::{assert_grads_match_fd, random_tensor};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn the_loss_is_the_squared_norm_averaged_over_rows() {
        let s = Tensor::new(&[[1.0f64, 2.0], [0.0, -1.0]], &Device::Cpu).unwrap();
        let t = Tensor::new(&[[0.0f64, 0.0], [3.0, -1.0]], &Device::Cpu).unwrap();
        // row 0: 1 + 4 = 5; row 1: 9 + 0 = 9; mean 7
        let l = distillation_loss(&s, &t)
            .unwrap()
            .to_scalar::<f64>()
            .unwrap();
        assert!((l - 7.0).abs() < 1e-12, "{l}");
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let x = random_tensor(&[3, 4], DType::F64, &mut rng);
        let t = random_tensor(&[3, 4], DType::F64, &mut rng);
        assert_grads_match_fd(&[x], |v| Ok(distillation_loss(&v[0], &t).unwrap()));
    }

    #[test]
    fn methods_name_their_losses() {
        for m in StudentMethod::ALL {
            assert_eq!(StudentMethod::from_name(m.name()).unwrap(), m);
        }
        let err = StudentMethod::from_name("dagger").unwrap_err().to_string();
        assert!(err.contains("dagger") && err.contains("rl-init"), "{err}");
        let cfg = |method| StudentConfig {
            method,
            ..Default::default()
        };
        assert_eq!(
            cfg(StudentMethod::Dppo).loss_weights(),
            LossWeights {
                distill: 0.5,
                ppo: 0.5
            }
        );
        assert_eq!(cfg(StudentMethod::Distill).loss_weights().ppo, 0.0);
        assert_eq!(cfg(StudentMethod::Rl).loss_weights(), LossWeights::PPO_ONLY);
        assert!(!StudentMethod::Rl.starts_from_teacher());
        assert!(!StudentMethod::RlInit.uses_teacher_labels());
        let bad = StudentConfig {
            distill_weight: -1.0,
            ..Default::default()
        };
        assert!(bad.validate().is_err());
    }
}
