//! What a locomotion policy observes, computed the same way in simulation and on the robot:
//! the observation groups and their widths ([`layout`]), the writers ([`observations`]), their
//! scales ([`config`]), what its action row means ([`action`]), the periodic gait clock the
//! policy is driven by ([`gait`]), the gait-cycle velocity average ([`velocity_window`]) and the
//! frame conversions of the base state ([`math`]). Pure Rust with no simulator: the MuJoCo env
//! and the robot-side controller both build on it, so the two cannot drift apart.
#![warn(missing_docs)]

pub mod action;
pub mod config;
pub mod gait;
pub mod layout;
pub mod math;
pub mod observations;
pub mod velocity_window;

pub use config::ObservationConfig;
