//! What one episode has added up so far, and the [`EpisodeInfo`] it is reported as.

use dppo_vecenv::{EpisodeEnd, EpisodeInfo};

use super::state::TRACKING_ERROR_NAMES;
use super::task::FallCause;
use super::world::World;
use crate::rewards::{NUM_TERMS, TERM_NAMES};

/// Running sums of an episode: steps, return, reward terms, tracking errors, distances and how
/// it ended.
#[derive(Clone, Debug)]
pub struct EpisodeTally {
    /// Steps taken.
    pub step: usize,
    /// Steps after which the episode times out: the env's episode length, or less for a
    /// shortened first episode.
    pub time_limit: usize,
    /// Undiscounted return.
    pub ret: f64,
    /// Σ over steps of each reward term × dt.
    pub term_sums: [f64; NUM_TERMS],
    /// Σ over steps of `|command − velocity|` for vx, vy, ωz.
    pub tracking_error_sums: [f64; 3],
    /// Why the episode failed, on its last step.
    pub fall: Option<FallCause>,
    /// The base came within [`World::out_of_bounds`]'s margin of the terrain's edge.
    pub out_of_bounds: bool,
    /// Planar distance from the spawn point (for the curriculum).
    pub distance_walked: f64,
    /// The farthest [`Self::distance_walked`] of the episode: whether the robot left its tile
    /// before it fell (evaluation).
    pub max_distance: f64,
    /// Distance the commands asked for (for the curriculum).
    pub commanded_distance: f64,
    /// [`Self::max_distance`] at the first step an excused body touched the terrain: where
    /// the strict rule (every body of the robot's termination list ends the episode) would
    /// have ended it. The run is the same up to that step under either rule.
    pub max_distance_at_excused_touch: Option<f64>,
    /// The current stall window (`env.termination.stall_seconds`): where the base was when
    /// it began, the distance commanded since and its steps.
    pub stall_origin: [f64; 2],
    /// Distance the commands asked for in the current stall window.
    pub stall_commanded: f64,
    /// Steps of the current stall window.
    pub stall_steps: usize,
}

impl EpisodeTally {
    /// A fresh episode of at most `time_limit` steps.
    pub fn new(time_limit: usize) -> Self {
        Self {
            step: 0,
            time_limit,
            ret: 0.0,
            term_sums: [0.0; NUM_TERMS],
            tracking_error_sums: [0.0; 3],
            fall: None,
            out_of_bounds: false,
            distance_walked: 0.0,
            max_distance: 0.0,
            commanded_distance: 0.0,
            max_distance_at_excused_touch: None,
            stall_origin: [0.0; 2],
            stall_commanded: 0.0,
            stall_steps: 0,
        }
    }

    /// Closes a step of the stall window `window` steps long with the base at `pos` and
    /// `commanded` metres asked for in it: true when the window ends having covered less than
    /// `fraction` of what its commands asked for.
    pub fn stalled(&mut self, pos: [f64; 2], commanded: f64, window: usize, fraction: f64) -> bool {
        self.stall_commanded += commanded;
        self.stall_steps += 1;
        if self.stall_steps < window {
            return false;
        }
        let moved = (pos[0] - self.stall_origin[0]).hypot(pos[1] - self.stall_origin[1]);
        let asked = self.stall_commanded;
        (self.stall_origin, self.stall_commanded, self.stall_steps) = (pos, 0.0, 0);
        asked > 0.0 && moved < fraction * asked
    }

    /// Adds one step's reward, weighted reward terms and absolute tracking errors.
    pub fn add(&mut self, reward: f64, terms: &[f64; NUM_TERMS], dt: f64, errors: [f64; 3]) {
        self.ret += reward;
        for (s, v) in self.term_sums.iter_mut().zip(terms) {
            *s += v * dt;
        }
        for (s, e) in self.tracking_error_sums.iter_mut().zip(errors) {
            *s += e;
        }
    }

    /// The report of the episode (env `env`, on curriculum level `level`) that ended as `end`.
    /// Per-term sums are reported per second of episode, as legged_gym logs them.
    pub fn info(&self, world: &World, env: usize, level: usize, end: EpisodeEnd) -> EpisodeInfo {
        let secs = (self.step as f64 * world.dt).max(world.dt);
        let mut extras: Vec<(String, f64)> = TERM_NAMES
            .iter()
            .zip(&self.term_sums)
            .map(|(n, s)| (format!("rew_{n}"), s / secs))
            .collect();
        extras.push(("terrain_level".into(), level as f64));
        extras.push(("distance_m".into(), self.distance_walked));
        extras.push(("max_distance_m".into(), self.max_distance));
        extras.push((
            "excused_touch".into(),
            f64::from(u8::from(self.max_distance_at_excused_touch.is_some())),
        ));
        extras.push((
            "max_distance_strict_m".into(),
            self.max_distance_at_excused_touch
                .unwrap_or(self.max_distance),
        ));
        extras.push((
            "out_of_bounds".into(),
            f64::from(u8::from(self.out_of_bounds)),
        ));
        // 0/1 per episode, so their means over episodes are the shares of each cause.
        for (name, cause) in [
            ("fall_tilt", Some(FallCause::Tilt)),
            ("fall_height", Some(FallCause::Height)),
            ("fall_contact", None),
            ("fall_stall", Some(FallCause::Stall)),
        ] {
            let hit = match (self.fall, cause) {
                (Some(FallCause::Contact(_)), None) => true,
                (Some(f), Some(c)) => f == c,
                _ => false,
            };
            extras.push((name.into(), f64::from(u8::from(hit))));
        }
        if let Some(FallCause::Contact(body)) = self.fall {
            let name = world.body_name(body);
            extras.push((format!("fall_contact/{name}"), 1.0));
        }
        let steps = self.step.max(1) as f64;
        for (name, sum) in TRACKING_ERROR_NAMES.iter().zip(self.tracking_error_sums) {
            extras.push((name.to_string(), sum / steps));
        }
        EpisodeInfo {
            env,
            return_: self.ret,
            length: self.step,
            end,
            extras,
        }
    }
}
