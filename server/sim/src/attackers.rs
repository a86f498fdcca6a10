//! Scripted attackers (paper Section 5.1, game.md section 4).
//!
//! At reset the team's strategy is fixed (sampled or given); each attacker then draws its own route,
//! skills and noise, so trajectories of one strategy vary but stay on their side. `left` / `right`
//! drive to a side waypoint on that side, then an approach waypoint beside the fort, then the fort;
//! `random` drives through individually random waypoints with many random actions. Every attacker
//! spawns facing its first waypoint, so it commits from the start.
//!
//! Attackers are a threat, not targets. Each step, in this order:
//! 1. a defender is taggable: tag, with the attacker's tagging skill;
//! 2. a defender faces the attacker (a zone a little wider than its tag cone) while the attacker
//!    does not face it (outside its engage cone, so it would lose the duel): evade with the
//!    attacker's evasion skill,
//!    steering across that defender's line of fire, away from its heading, while advancing;
//! 3. a defender is engaged (within `engage_range`, within `engage_half_angle` of the heading):
//!    turn on it with the attacker's aiming skill;
//! 4. with the attacker's action noise, a uniformly random action;
//! 5. otherwise follow the route.
//!
//! Deviation from game.md, written down: game.md's `random` takes uniformly random actions, but an
//! agent taking uniformly random egocentric actions never reaches the fort in 100 steps (forward
//! and backward cancel out), which would hand every third episode to the defenders. Our `random`
//! keeps the paper's unpredictability (random routes, 15-30% random actions) while still attacking.
//!
//! Each attacker consumes exactly [`DRAWS_PER_STEP`] draws of the attackers' stream per step, alive
//! or not, so that the stream does not depend on what the defenders do (twins stay comparable).

use crate::config::AttackerConfig;
use crate::rng::Rng;
use crate::types::{Action, Strategy};

/// Most waypoints a route holds before the fort.
pub const MAX_WAYPOINTS: usize = 4;

/// Random numbers each attacker draws per step, whatever it does.
pub const DRAWS_PER_STEP: usize = 5;

/// One attacker's individually sampled route, skills and noise.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct AttackerScript {
    waypoints: [[f32; 2]; MAX_WAYPOINTS],
    n_waypoints: usize,
    next: usize,
    /// Probability of a uniformly random action each step.
    pub action_noise: f32,
    /// Probability of tagging, each step a defender is taggable.
    pub tag_probability: f32,
    /// Probability of turning on an engaged defender, each step one is engaged.
    pub aim_skill: f32,
    /// Probability of evading, each step a defender faces this attacker within range.
    pub evade_probability: f32,
}

/// What an attacker sees of the defenders this step (true state; computed by the env).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Threats {
    /// A defender can be tagged now.
    pub can_tag: bool,
    /// Position of the nearest alive defender within `engage_range` and `engage_half_angle`.
    pub engaged: Option<[f32; 2]>,
    /// Position and heading direction of the nearest alive defender that faces this attacker
    /// (within `evade_range` and `evade_half_angle` of its heading).
    pub threatened_by: Option<([f32; 2], [f32; 2])>,
}

impl AttackerScript {
    /// Draws a route, skills and noise for one attacker of a team following `strategy`.
    pub fn sample(strategy: Strategy, cfg: &AttackerConfig, rng: &mut Rng) -> Self {
        let mut s = Self::default();
        match strategy {
            Strategy::Left | Strategy::Right => {
                let side = if strategy == Strategy::Left {
                    -1.0
                } else {
                    1.0
                };
                s.push([side * rng.in_range(cfg.side_x), rng.in_range(cfg.side_y)]);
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
        s.aim_skill = rng.in_range(cfg.aim_skill);
        s.evade_probability = rng.in_range(cfg.evade_probability);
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

    /// The heading (radians) from `pos` to the route's first goal: attackers spawn facing it.
    pub fn initial_heading(&self, pos: [f32; 2], fort: [f32; 2]) -> f32 {
        let goal = self.remaining().first().copied().unwrap_or(fort);
        (goal[1] - pos[1]).atan2(goal[0] - pos[0])
    }

    /// Chooses this step's action. `pos`/`dir` are the attacker's true pose, `fort` the goal,
    /// `threats` what it sees of the defenders.
    pub fn act(
        &mut self,
        pos: [f32; 2],
        dir: [f32; 2],
        fort: [f32; 2],
        threats: &Threats,
        cfg: &AttackerConfig,
        rng: &mut Rng,
    ) -> Action {
        let u_tag = rng.unit();
        let u_evade = rng.unit();
        let u_aim = rng.unit();
        let u_noise = rng.unit();
        let random_action = Action::from_index(rng.below(Action::COUNT));
        while self.next < self.n_waypoints
            && dist2(pos, self.waypoints[self.next]) < cfg.waypoint_radius * cfg.waypoint_radius
        {
            self.next += 1;
        }
        if threats.can_tag && u_tag < self.tag_probability {
            return Action::Tag;
        }
        if let Some((dpos, ddir)) = threats.threatened_by {
            if u_evade < self.evade_probability {
                // Across the defender's line of fire, on the side the attacker already is, and
                // forward towards the fort: the sum of the two unit directions.
                let rel = [pos[0] - dpos[0], pos[1] - dpos[1]];
                let side = if ddir[0] * rel[1] - ddir[1] * rel[0] >= 0.0 {
                    1.0
                } else {
                    -1.0
                };
                let across = [-ddir[1] * side, ddir[0] * side];
                let to_fort = unit([fort[0] - pos[0], fort[1] - pos[1]]);
                let goal = [
                    pos[0] + across[0] + to_fort[0],
                    pos[1] + across[1] + to_fort[1],
                ];
                return steer(pos, dir, goal, cfg.turn_tolerance);
            }
        }
        if let Some(target) = threats.engaged {
            if u_aim < self.aim_skill {
                return steer(pos, dir, target, cfg.turn_tolerance);
            }
        }
        if u_noise < self.action_noise {
            return random_action;
        }
        let goal = if self.next < self.n_waypoints {
            self.waypoints[self.next]
        } else {
            fort
        };
        steer(pos, dir, goal, cfg.turn_tolerance)
    }
}

/// Turn towards `goal` until within `tolerance` of it, then drive forward.
fn steer(pos: [f32; 2], dir: [f32; 2], goal: [f32; 2], tolerance: f32) -> Action {
    let to = [goal[0] - pos[0], goal[1] - pos[1]];
    let bearing = (dir[0] * to[1] - dir[1] * to[0]).atan2(dir[0] * to[0] + dir[1] * to[1]);
    if bearing > tolerance {
        Action::RotateLeft
    } else if bearing < -tolerance {
        Action::RotateRight
    } else {
        Action::Forward
    }
}

fn unit(v: [f32; 2]) -> [f32; 2] {
    let n = (v[0] * v[0] + v[1] * v[1]).sqrt();
    if n > 1e-6 {
        [v[0] / n, v[1] / n]
    } else {
        [0.0, 1.0]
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
            assert_eq!(l.remaining().len(), 2);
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
        let none = Threats::default();
        // Facing +y, waypoint on the right: turn clockwise.
        assert_eq!(
            s.act([0.0, 0.0], [0.0, 1.0], [0.0, 0.8], &none, &cfg, &mut rng),
            Action::RotateRight
        );
        // Facing it: drive.
        assert_eq!(
            s.act([0.0, 0.0], [1.0, 0.0], [0.0, 0.8], &none, &cfg, &mut rng),
            Action::Forward
        );
        // Reached: the next goal is the fort, up and to the left: turn counter-clockwise.
        assert_eq!(
            s.act([1.0, 0.0], [1.0, 0.0], [0.0, 0.8], &none, &cfg, &mut rng),
            Action::RotateLeft
        );
    }

    #[test]
    fn draws_the_same_numbers_per_step_whatever_it_does() {
        let cfg = GameConfig::sim().attackers;
        let mut s = AttackerScript::default();
        s.tag_probability = 1.0;
        s.evade_probability = 1.0;
        let tag = Threats {
            can_tag: true,
            ..Threats::default()
        };
        let evade = Threats {
            threatened_by: Some(([0.0, 1.0], [0.0, -1.0])),
            ..Threats::default()
        };
        let (mut a, mut b, mut c) = (Rng::new(9), Rng::new(9), Rng::new(9));
        s.act([0.0, 0.0], [1.0, 0.0], [0.0, 0.8], &tag, &cfg, &mut a);
        s.act([0.0, 0.0], [1.0, 0.0], [0.0, 0.8], &evade, &cfg, &mut b);
        s.act(
            [0.0, 0.0],
            [1.0, 0.0],
            [0.0, 0.8],
            &Threats::default(),
            &cfg,
            &mut c,
        );
        assert_eq!(a, b);
        assert_eq!(b, c);
        let mut d = Rng::new(9);
        for _ in 0..DRAWS_PER_STEP {
            d.next_u64();
        }
        assert_eq!(a, d);
    }

    #[test]
    fn a_skilled_attacker_tags_a_taggable_defender() {
        let cfg = GameConfig::sim().attackers;
        let mut s = AttackerScript::default();
        s.push([0.0, 0.5]);
        s.tag_probability = 1.0;
        let t = Threats {
            can_tag: true,
            ..Threats::default()
        };
        let mut rng = Rng::new(3);
        assert_eq!(
            s.act([0.0, 0.0], [0.0, 1.0], [0.0, 0.8], &t, &cfg, &mut rng),
            Action::Tag
        );
    }

    #[test]
    fn an_attacker_turns_on_an_engaged_defender_and_evades_one_that_faces_it() {
        let cfg = GameConfig::sim().attackers;
        let mut s = AttackerScript::default();
        s.push([0.0, 0.5]);
        s.aim_skill = 1.0;
        s.evade_probability = 1.0;
        s.action_noise = 0.0;
        let mut rng = Rng::new(4);
        // A defender ahead-left: turn on it (counter-clockwise).
        let engaged = Threats {
            engaged: Some([-0.3, 0.3]),
            ..Threats::default()
        };
        assert_eq!(
            s.act([0.0, 0.0], [0.0, 1.0], [0.0, 0.8], &engaged, &cfg, &mut rng),
            Action::RotateLeft
        );
        // A defender straight ahead facing it, the attacker slightly to its left (from the
        // defender's view, which faces -y: its left is +x): steer to +x, away from the line.
        let threat = Threats {
            threatened_by: Some(([0.0, 0.5], [0.0, -1.0])),
            ..Threats::default()
        };
        assert_eq!(
            s.act([0.05, 0.0], [0.0, 1.0], [0.0, 0.8], &threat, &cfg, &mut rng),
            Action::RotateRight
        );
    }
}
