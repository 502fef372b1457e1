//! Action entries an env reports as ignored (`StepOut::action_used`) leave PPO's likelihood:
//! the ignored entry's output weights get no policy gradient, and the behaviour
//! log-probabilities the rollout keeps are those of the used entries (so the first ratio is 1).

use dppo_rl::tasks::pendulum::{Pendulum, ppo_config};
use dppo_rl::{OnPolicyRunner, TrainConfig};
use dppo_vecenv::{EnvSpec, Observations, StepOut, VecEnv};

/// The pendulum with a second action entry that the env ignores, reported as unused when
/// `report` is on.
struct IgnoredSecondAction {
    inner: Pendulum,
    spec: EnvSpec,
    first: Vec<f32>,
    used: Vec<bool>,
    report: bool,
}

impl IgnoredSecondAction {
    fn new(num_envs: usize, report: bool) -> Self {
        let inner = Pendulum::new(num_envs, 3);
        let mut spec = inner.spec().clone();
        spec.action_dim = 2;
        Self {
            inner,
            spec,
            first: vec![0.0; num_envs],
            used: (0..2 * num_envs).map(|i| i % 2 == 0).collect(),
            report,
        }
    }
}

impl VecEnv for IgnoredSecondAction {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }
    fn reset(&mut self) -> &Observations {
        self.inner.reset()
    }
    fn step(&mut self, actions: &[f32]) -> StepOut<'_> {
        for (f, a) in self.first.iter_mut().zip(actions.chunks_exact(2)) {
            *f = a[0];
        }
        let out = self.inner.step(&self.first);
        StepOut {
            action_used: self.report.then_some(self.used.as_slice()),
            ..out
        }
    }
}

/// The actor's output weights and bias, row by action entry.
fn output_rows(runner: &OnPolicyRunner) -> Vec<[Vec<f32>; 2]> {
    let params = runner.policy().params();
    let out = |suffix: &str| {
        let name = params
            .names()
            .into_iter()
            .filter(|n| n.starts_with("actor") && n.ends_with(suffix))
            .max_by_key(|n| n.clone())
            .unwrap_or_else(|| panic!("no actor {suffix} in {:?}", params.names()));
        let t = params.get(&name).unwrap().as_tensor().clone();
        t.flatten_all().unwrap().to_vec1::<f32>().unwrap()
    };
    let (w, b) = (out("weight"), out("bias"));
    assert_eq!(b.len(), 2);
    let k = w.len() / 2;
    (0..2)
        .map(|j| [w[j * k..(j + 1) * k].to_vec(), vec![b[j]]])
        .collect()
}

/// One rollout and one single-minibatch update; returns the update's surrogate loss and
/// whether each action entry's output row changed.
fn one_update(report: bool, mask: bool) -> (f64, [bool; 2]) {
    let mut env = IgnoredSecondAction::new(64, report);
    let mut cfg: TrainConfig = ppo_config(0);
    cfg.num_steps_per_env = 16;
    cfg.ppo.num_learning_epochs = 1;
    cfg.ppo.num_mini_batches = 1;
    cfg.ppo.mask_unused_actions = mask;
    let mut runner = OnPolicyRunner::new(env.spec(), cfg).unwrap();
    let before = output_rows(&runner);
    runner.collect(&mut env).unwrap();
    let stats = runner.update().unwrap();
    let after = output_rows(&runner);
    let changed = [0, 1].map(|j| before[j] != after[j]);
    (stats.update.surrogate_loss, changed)
}

#[test]
fn an_ignored_action_entry_gets_no_policy_gradient() {
    let (surrogate, changed) = one_update(true, true);
    assert_eq!(changed, [true, false]);
    // One minibatch, measured before its step: every ratio is 1 and the normalised advantages
    // average 0 — unless the stored log-probabilities counted the ignored entry.
    assert!(surrogate.abs() < 1e-4, "surrogate {surrogate}");
}

#[test]
fn without_the_mask_the_ignored_entry_is_learned_from_noise() {
    for (report, mask) in [(true, false), (false, true)] {
        let (surrogate, changed) = one_update(report, mask);
        assert_eq!(changed, [true, true], "report {report}, mask {mask}");
        assert!(surrogate.abs() < 1e-4, "surrogate {surrogate}");
    }
}
