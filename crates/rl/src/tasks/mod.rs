//! Small built-in tasks implementing [`VecEnv`](dppo_vecenv::VecEnv), pure Rust and seeded, so
//! that the learners are tested and benchmarked in seconds without a simulator.

pub mod pendulum;
pub mod pit_jumper;

pub use pendulum::Pendulum;
pub use pit_jumper::PitJumper;
