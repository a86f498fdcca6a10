//! Scripted attackers (paper Section 5.1, game.md section 4).
//!
//! At reset the team's strategy is fixed (sampled or given); each attacker then draws its own route
//! and noise, so trajectories of one strategy vary but stay on their side. `left` / `right` drive a
//! lane along that side wall (two lane waypoints, then an approach waypoint beside the fort, then
//! the fort); `random` drives through individually random waypoints with many random actions.
//!
//! Deviation from game.md, written down: game.md's `random` takes uniformly random actions, but an
//! agent taking uniformly random egocentric actions never reaches the fort in 100 steps (forward
//! and backward cancel out), which would hand every third episode to the defenders and make the
//! game "won for free", against the paper's premise. Our `random` therefore keeps the paper's
//! unpredictability (random routes, 20-40% random actions) while still attacking.
//!
//! Each attacker consumes exactly three draws of the attackers' stream per step, alive or not, so
//! that the stream does not depend on what the defenders do (twins stay comparable).

use crate::config::AttackerConfig;
use crate::rng::Rng;
use crate::types::{Action, Strategy};

/// Most waypoints a route holds before the fort.
pub const MAX_WAYPOINTS: usize = 4;

/// One attacker's individually sampled route and noise.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct AttackerScript {
    waypoints: [[f32; 2]; MAX_WAYPOINTS],
    n_waypoints: usize,
    next: usize,
    /// Probability of a uniformly random action each step.
    pub action_noise: f32,
    /// Probability of tagging, each step a defender is taggable.
    pub tag_probability: f32,
}

impl AttackerScript {
    /// Draws a route and noise for one attacker of a team following `strategy`.
    pub fn sample(strategy: Strategy, cfg: &AttackerConfig, rng: &mut Rng) -> Self {
        let mut s = Self::default();
        match strategy {
            Strategy::Left | Strategy::Right => {
                let side = if strategy == Strategy::Left {
                    -1.0
                } else {
                    1.0
                };
                let lane = rng.in_range(cfg.lane_x);
                s.push([side * lane, rng.in_range(cfg.lane_low_y)]);
                s.push([
                    side * (lane + rng.uniform(-0.05, 0.05)).min(cfg.lane_x[1]),
                    rng.in_range(cfg.lane_high_y),
                ]);
                s.push([
                    side * rng.in_range(cfg.approach_x),
                    rng.in_range(cfg.approach_y),
                ]);
                s.action_noise = rng.in_range(cfg.action_noise);
            }
            Strategy::Random => {
                for _ in 0..cfg.random_waypoints.min(MAX_WAYPOINTS as u32) {
                    s.push([
                        rng.in_range(cfg.random_area_x),
                        rng.in_range(cfg.random_area_y),
                    ]);
                }
                s.action_noise = rng.in_range(cfg.random_action_noise);
            }
        }
        s.tag_probability = rng.in_range(cfg.tag_probability);
        s
    }

    fn push(&mut self, p: [f32; 2]) {
        self.waypoints[self.n_waypoints] = p;
        self.n_waypoints += 1;
    }

    /// The route's remaining waypoints, the next one first (the fort comes after them).
    pub fn remaining(&self) -> &[[f32; 2]] {
        &self.waypoints[self.next..self.n_waypoints]
    }

    /// Chooses this step's action. `pos`/`dir` are the attacker's true pose, `fort` the goal,
    /// `can_tag` says whether a defender is taggable now (asked only when the tag draw succeeds).
    pub fn act(
        &mut self,
        pos: [f32; 2],
        dir: [f32; 2],
        fort: [f32; 2],
        can_tag: impl FnOnce() -> bool,
        cfg: &AttackerConfig,
        rng: &mut Rng,
    ) -> Action {
        let u_tag = rng.unit();
        let u_noise = rng.unit();
        let random_action = Action::from_index(rng.below(Action::COUNT));
        if u_tag < self.tag_probability && can_tag() {
            return Action::Tag;
        }
        if u_noise < self.action_noise {
            return random_action;
        }
        while self.next < self.n_waypoints
            && dist2(pos, self.waypoints[self.next]) < cfg.waypoint_radius * cfg.waypoint_radius
        {
            self.next += 1;
        }
        let goal = if self.next < self.n_waypoints {
            self.waypoints[self.next]
        } else {
            fort
        };
        let to = [goal[0] - pos[0], goal[1] - pos[1]];
        let bearing = (dir[0] * to[1] - dir[1] * to[0]).atan2(dir[0] * to[0] + dir[1] * to[1]);
        if bearing > cfg.turn_tolerance {
            Action::RotateLeft
        } else if bearing < -cfg.turn_tolerance {
            Action::RotateRight
        } else {
            Action::Forward
        }
    }
}

fn dist2(a: [f32; 2], b: [f32; 2]) -> f32 {
    (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::GameConfig;

    #[test]
    fn lanes_stay_on_their_side() {
        let cfg = GameConfig::sim().attackers;
        let mut rng = Rng::new(5);
        for _ in 0..200 {
            let l = AttackerScript::sample(Strategy::Left, &cfg, &mut rng);
            let r = AttackerScript::sample(Strategy::Right, &cfg, &mut rng);
            assert!(l.remaining().iter().all(|p| p[0] < 0.0));
            assert!(r.remaining().iter().all(|p| p[0] > 0.0));
        }
    }

    #[test]
    fn steering_turns_toward_the_waypoint_then_drives() {
        let cfg = GameConfig::sim().attackers;
        let mut s = AttackerScript::default();
        s.push([1.0, 0.0]);
        let mut rng = Rng::new(1);
        // Facing +y, waypoint on the right: turn clockwise.
        assert_eq!(
            s.act([0.0, 0.0], [0.0, 1.0], [0.0, 0.8], || false, &cfg, &mut rng),
            Action::RotateRight
        );
        // Facing it: drive.
        assert_eq!(
            s.act([0.0, 0.0], [1.0, 0.0], [0.0, 0.8], || false, &cfg, &mut rng),
            Action::Forward
        );
        // Reached: the next goal is the fort, up and to the left: turn counter-clockwise.
        assert_eq!(
            s.act([1.0, 0.0], [1.0, 0.0], [0.0, 0.8], || false, &cfg, &mut rng),
            Action::RotateLeft
        );
    }

    #[test]
    fn draws_three_numbers_per_step_whatever_it_does() {
        let cfg = GameConfig::sim().attackers;
        let mut s = AttackerScript::default();
        s.tag_probability = 1.0;
        let (mut a, mut b) = (Rng::new(9), Rng::new(9));
        s.act([0.0, 0.0], [1.0, 0.0], [0.0, 0.8], || true, &cfg, &mut a);
        s.act([0.0, 0.0], [1.0, 0.0], [0.0, 0.8], || false, &cfg, &mut b);
        assert_eq!(a, b);
    }
}
