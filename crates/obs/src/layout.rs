//! The observation layout of the locomotion env: group names, their order and widths as
//! functions of the robot (joints, feet) and the scan grid — the contract between the env, which
//! fills the groups, and the networks, which are sized from them. What each value *is* is
//! written in [`observations`](crate::observations); this module holds only the widths, so crates
//! without MuJoCo (networks, benchmarks, export, the robot-side controller) derive the same shapes.

use dppo_vecenv::ObsGroupSpec;

/// Frames in `history`.
pub const HISTORY_LEN: usize = 50;

/// Group names, in buffer order.
pub const GROUPS: [&str; 5] = ["proprio", "history", "scan_clean", "scan", "privileged"];

/// Indices of the groups in the observation buffers.
pub mod group {
    /// `proprio`.
    pub const PROPRIO: usize = 0;
    /// `history`.
    pub const HISTORY: usize = 1;
    /// `scan_clean`.
    pub const SCAN_CLEAN: usize = 2;
    /// `scan`.
    pub const SCAN: usize = 3;
    /// `privileged`.
    pub const PRIVILEGED: usize = 4;
}

/// Widths of the groups for a robot with `joints` actuated joints and `feet` feet.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ObsLayout {
    /// Actuated joints.
    pub joints: usize,
    /// Feet.
    pub feet: usize,
    /// Scan dots.
    pub dots: usize,
}

impl ObsLayout {
    /// Width of `proprio`.
    pub fn proprio(&self) -> usize {
        16 + 3 * self.joints
    }
    /// Width of `history`.
    pub fn history(&self) -> usize {
        HISTORY_LEN * self.proprio()
    }
    /// Width of `privileged`.
    pub fn privileged(&self) -> usize {
        9 + self.joints + self.feet
    }
    /// Group specs in buffer order.
    pub fn groups(&self) -> Vec<ObsGroupSpec> {
        let dims = [
            self.proprio(),
            self.history(),
            self.dots,
            self.dots,
            self.privileged(),
        ];
        GROUPS
            .iter()
            .zip(dims)
            .map(|(n, d)| ObsGroupSpec {
                name: n.to_string(),
                dim: d,
            })
            .collect()
    }
}

impl ObsLayout {
    /// The built-in humanoid (18 actuated joints, 2 feet) with the default 21 × 21 scan grid;
    /// `dppo-locomotion` tests that its env reports exactly these groups.
    pub const DEFAULT_ROBOT: ObsLayout = ObsLayout {
        joints: 18,
        feet: 2,
        dots: 441,
    };
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_robot_widths() {
        let l = ObsLayout::DEFAULT_ROBOT;
        let dims: Vec<usize> = l.groups().iter().map(|g| g.dim).collect();
        assert_eq!(dims, [70, 3500, 441, 441, 29]);
        assert_eq!(l.groups()[group::PRIVILEGED].name, "privileged");
    }
}
