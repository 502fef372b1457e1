//! Everything the envs share and only read while stepping: config, terrain, model variants,
//! resolved robot indices and precomputed constants.

use dppo_perception::ScanGrid;
use dppo_terrain::Terrain;

use super::readout::BodyRole;
use crate::config::EnvConfig;
use crate::domain_rand::Variant;
use crate::gait::VonMisesCdf;
use crate::observations::ObsLayout;
use crate::robot::RobotIndex;
use dppo_obs::action::ActionDecoder;

/// Read-only context of a batch of envs.
pub struct World {
    /// The env config.
    pub cfg: EnvConfig,
    /// The terrain the model's heightfield was built from.
    pub terrain: Terrain,
    /// Model variants (domain randomisation of friction and mass).
    pub variants: Vec<Variant>,
    /// Resolved robot indices (valid for every variant).
    pub index: RobotIndex,
    /// Body id → role in contacts.
    pub roles: Vec<BodyRole>,
    /// Scan-dot pattern.
    pub grid: ScanGrid,
    /// Von Mises CDF of the gait's phase boundaries.
    pub vm: VonMisesCdf,
    /// Observation widths.
    pub layout: ObsLayout,
    /// Soft joint limits, policy order.
    pub soft_limits: Vec<[f64; 2]>,
    /// Default pose, policy order.
    pub q_default: Vec<f64>,
    /// What an action row means (joint targets, the clock's rate): the code the robot-side
    /// controller decodes with too.
    pub decoder: ActionDecoder,
    /// Base height at reset, above the terrain.
    pub base_init_height: Option<f64>,
    /// Total mass times gravity (N), the unit of foot forces.
    pub body_weight: f64,
    /// Env steps per episode.
    pub max_steps: usize,
    /// Policy period (s).
    pub dt: f64,
    /// Longest gait cycle in env steps (the velocity-average window's capacity).
    pub max_cycle_steps: usize,
    /// Body names by MuJoCo id (for episode reports).
    pub body_names: Vec<String>,
}

impl World {
    /// Whether a base at `pos` is so close to the terrain's edge that its scan would read past
    /// it: the episode then ends as a time-out (bootstrapped, not a failure), as in mjlab.
    pub fn out_of_bounds(&self, pos: [f64; 3]) -> bool {
        let scan = &self.cfg.scan;
        let reach = 0.5 * (scan.num_x.max(scan.num_y) as f64 - 1.0) * scan.spacing
            + scan.forward_offset.abs();
        let margin = reach.max(0.5) + 0.25;
        let [ex, ey] = self.terrain.field().extent();
        pos[0] < margin || pos[1] < margin || pos[0] > ex - margin || pos[1] > ey - margin
    }

    /// The name of body `id` (`body<id>` for an unnamed one).
    pub fn body_name(&self, id: usize) -> &str {
        self.body_names.get(id).map_or("?", String::as_str)
    }

    /// Soft limits: the middle `fraction` of each joint's range (legged_gym's `soft_dof_pos_limit`).
    pub fn soft_limits(index: &RobotIndex, fraction: f64) -> Vec<[f64; 2]> {
        index
            .joints
            .iter()
            .map(|j| {
                let [lo, hi] = j.range;
                if !(lo.is_finite() && hi.is_finite()) {
                    return [lo, hi];
                }
                let (m, r) = (0.5 * (lo + hi), 0.5 * (hi - lo) * fraction);
                [m - r, m + r]
            })
            .collect()
    }
}
