//! Small built-in tasks implementing [`VecEnv`](dppo_vecenv::VecEnv), pure Rust and seeded, so
//! that the learners are tested and benchmarked in seconds without a simulator. They are public
//! tasks, not test doubles: `dppo train --task pit-jumper` trains the whole two-stage method on
//! [`PitJumper`] (a perceptive toy where the student's noisy scan matters), and the crate's
//! tests, examples and benchmarks run on both.

pub mod pendulum;
pub mod pit_jumper;

pub use pendulum::Pendulum;
pub use pit_jumper::PitJumper;
