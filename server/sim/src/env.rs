//! One episode of the tag game: reset, step, tagging, physics, episode end, rewards,
//! observations and the oracle concepts (game.md sections 1-3 and 5-7, paper Section 5.1 and
//! appendices A-B).
//!
//! Agents are indexed defenders first (`0..n_defenders`), then attackers. One step:
//! 1. actions are chosen: the defenders' are given, the attackers' come from their scripts;
//! 2. with latency (`real`), the action executed is the one chosen `action_latency` steps earlier;
//!    reality's dynamics shifts (speed loss, each robot's turn-rate error, actuation noise, slip)
//!    scale the thrust and rotation each action gives;
//! 3. tags resolve simultaneously on the pre-motion state: each tagger removes the nearest
//!    taggable opponent, so two agents can tag each other;
//! 4. forces (thrust along the heading, contact springs between bodies), then integration
//!    (damping, force, speed cap, position), then the walls: the disc is kept wholly inside the
//!    arena and its outward velocity removed (a hard wall, so "agents stay in the arena" holds
//!    exactly; FortAttack's walls are soft springs);
//! 5. the episode-end check: fort reached, then all attackers tagged, then the step limit;
//! 6. the oracle concepts, rewards and observed poses of the new state (with reality's pose
//!    pipeline: motion-capture noise, a heading offset, the field's stretch, finite-difference
//!    velocities).
//!
//! Nothing allocates after [`Env::new`]: every buffer is sized for the team sizes there.

use crate::attackers::{AttackerScript, Threats, DRAWS_PER_STEP};
use crate::concepts::{Concept, ConceptValues};
use crate::config::{ConfigError, GameConfig, ObservationFrame};
use crate::named::Named;
use crate::rng::{derive_seed, Rng};
use crate::types::{Action, Outcome, Strategy, StrategyChoice, TagEvent, Teams};
use serde::Serialize;
use std::f32::consts::PI;

/// Floats per agent in an observation.
pub const OBS_PER_AGENT: usize = 7;

/// One agent's body.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Body {
    /// Centre position.
    pub pos: [f32; 2],
    /// Velocity.
    pub vel: [f32; 2],
    /// Heading, radians in (-pi, pi], counter-clockwise from +x.
    pub heading: f32,
    /// `(cos heading, sin heading)`.
    #[serde(skip)]
    pub dir: [f32; 2],
    /// In play (not tagged).
    pub alive: bool,
    /// Tagged and still driving off the arena (`real` profile): an obstacle to others.
    pub obstacle: bool,
}

impl Body {
    /// An alive body at rest at `pos`, facing `heading`.
    pub fn at(pos: [f32; 2], heading: f32) -> Self {
        Self {
            pos,
            vel: [0.0; 2],
            heading,
            dir: [heading.cos(), heading.sin()],
            alive: true,
            obstacle: false,
        }
    }

    /// Sets the heading (wrapped to (-pi, pi]) and its direction vector.
    pub fn set_heading(&mut self, heading: f32) {
        self.heading = wrap_angle(heading);
        self.dir = [self.heading.cos(), self.heading.sin()];
    }

    /// Takes part in contacts (alive, or an obstacle driving off).
    fn solid(&self) -> bool {
        self.alive || self.obstacle
    }
}

/// A defender's reward for one step, term by term (paper appendix B), signed as they enter R.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct RewardTerms {
    /// -R_ori: not facing the nearest alive opponent.
    pub orientation: f32,
    /// -R_miss: a tag that hit nobody.
    pub miss: f32,
    /// -R_tagged: this defender was tagged.
    pub tagged: f32,
    /// -R_lose: the attackers won.
    pub lose: f32,
    /// +R_tag: attackers this defender tagged.
    pub tag: f32,
    /// +R_win: the defenders won.
    pub win: f32,
}

impl RewardTerms {
    /// R, the sum of the terms.
    pub fn total(&self) -> f32 {
        self.orientation + self.miss + self.tagged + self.lose + self.tag + self.win
    }
}

/// A pose as the defenders observe it (noisy in the `real` profile).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct SeenPose {
    pos: [f32; 2],
    vel: [f32; 2],
    dir: [f32; 2],
}

/// One tag game.
#[derive(Clone, Debug)]
pub struct Env {
    cfg: GameConfig,
    teams: Teams,
    choice: StrategyChoice,
    seed: u64,
    strategy: Strategy,
    steps: u32,
    outcome: Option<Outcome>,
    bodies: Vec<Body>,
    scripts: Vec<AttackerScript>,
    attacker_rng: Rng,
    noise_rng: Rng,
    chosen: Vec<Action>,
    executed: Vec<Action>,
    /// Ring of chosen actions waiting for execution, `action_latency` rows of all agents.
    pending: Vec<Action>,
    pending_row: usize,
    tags: Vec<TagEvent>,
    tagged_now: Vec<bool>,
    forces: Vec<[f32; 2]>,
    turns: Vec<f32>,
    // Oracle concepts, defender-major: index d * n_attackers + j.
    in_range: Vec<bool>,
    bearing: Vec<f32>,
    position: Vec<f32>,
    targets: Vec<usize>,
    /// Per defender, the nearest alive opponent (`usize::MAX` when none), for R_ori.
    nearest: Vec<usize>,
    /// Per agent, its constant rotation gain (reality's turn-rate error), drawn at reset.
    turn_gain: Vec<f32>,
    rewards: Vec<RewardTerms>,
    seen: Vec<SeenPose>,
    /// Observations come from `seen` (noisy poses or finite differences) rather than the bodies.
    sensed: bool,
    tag_rule: TagRule,
    /// Cosines of the attackers' engage and evade half-angles.
    attacker_cones: (f32, f32),
}

impl Env {
    /// A game with these rules and team sizes, reset with seed 0.
    pub fn new(cfg: GameConfig, teams: Teams, choice: StrategyChoice) -> Result<Self, ConfigError> {
        cfg.validate()?;
        if teams.defenders == 0
            || teams.attackers == 0
            || teams.defenders > Teams::MAX_PER_TEAM
            || teams.attackers > Teams::MAX_PER_TEAM
        {
            return Err(ConfigError {
                field: "teams".into(),
                message: format!(
                    "each team needs 1 to {} agents (got {teams})",
                    Teams::MAX_PER_TEAM
                ),
            });
        }
        let n = teams.total();
        let pairs = teams.defenders * teams.attackers;
        let mut env = Self {
            teams,
            choice,
            seed: 0,
            strategy: Strategy::Left,
            steps: 0,
            outcome: None,
            bodies: vec![Body::at([0.0; 2], 0.0); n],
            scripts: vec![AttackerScript::default(); teams.attackers],
            attacker_rng: Rng::new(0),
            noise_rng: Rng::new(0),
            chosen: vec![Action::Noop; n],
            executed: vec![Action::Noop; n],
            pending: vec![Action::Noop; cfg.reality.latency_steps() * n],
            pending_row: 0,
            tags: vec![TagEvent::None; n],
            tagged_now: vec![false; n],
            forces: vec![[0.0; 2]; n],
            turns: vec![0.0; n],
            in_range: vec![false; pairs],
            bearing: vec![0.0; pairs],
            position: vec![0.0; pairs],
            targets: vec![0; teams.defenders],
            nearest: vec![usize::MAX; teams.defenders],
            turn_gain: vec![1.0; n],
            rewards: vec![RewardTerms::default(); teams.defenders],
            seen: vec![SeenPose::default(); n],
            sensed: cfg.reality.active(),
            tag_rule: TagRule {
                range: cfg.tagging.range,
                cos_half_angle: cfg.tagging.half_angle.cos(),
            },
            attacker_cones: (
                cfg.attackers.engage_half_angle.cos(),
                cfg.attackers.evade_half_angle.cos(),
            ),
            cfg,
        };
        env.reset(0);
        Ok(env)
    }

    /// Starts a new episode; everything random in it follows from `seed`.
    pub fn reset(&mut self, seed: u64) {
        self.seed = seed;
        let mut spawn_rng = Rng::new(derive_seed(seed, 0));
        self.attacker_rng = Rng::new(derive_seed(seed, 1));
        self.noise_rng = Rng::new(derive_seed(seed, 2));
        self.strategy = match self.choice {
            StrategyChoice::Sampled => Strategy::all()[spawn_rng.below(Strategy::all().len())],
            StrategyChoice::Fixed(s) => s,
        };
        self.steps = 0;
        self.outcome = None;
        self.spawn(&mut spawn_rng);
        let nd = self.teams.defenders;
        let fort = self.cfg.world.fort_center;
        for (j, script) in self.scripts.iter_mut().enumerate() {
            *script = AttackerScript::sample(self.strategy, &self.cfg.attackers, &mut spawn_rng);
            let b = &mut self.bodies[nd + j];
            b.set_heading(script.initial_heading(b.pos, fort));
        }
        // Reality: each robot's own rotation error, from the noise stream (none in `sim`).
        let q = &self.cfg.reality;
        let sd = q.scaled(q.turn_rate_error);
        for g in &mut self.turn_gain {
            *g = if sd > 0.0 {
                (1.0 + sd * self.noise_rng.normal()).max(0.2)
            } else {
                1.0
            };
        }
        self.chosen.fill(Action::Noop);
        self.executed.fill(Action::Noop);
        self.pending.fill(Action::Noop);
        self.pending_row = 0;
        self.tags.fill(TagEvent::None);
        self.tagged_now.fill(false);
        self.rewards.fill(RewardTerms::default());
        self.update_concepts(true);
        self.observe_poses(true);
    }

    fn spawn(&mut self, rng: &mut Rng) {
        let (w, s) = (&self.cfg.world, &self.cfg.spawn);
        let r = w.agent_radius;
        let nd = self.teams.defenders;
        // Defenders: one slot each across the strip, shuffled, jittered within the slot.
        let half = s.defender_half_width.max(nd as f32 * s.defender_slot / 2.0);
        let slot = 2.0 * half / nd as f32;
        let jitter = 0.5 * (slot - 2.0 * r - s.min_gap).max(0.0);
        let mut order = [0usize; Teams::MAX_PER_TEAM];
        for (k, o) in order.iter_mut().enumerate() {
            *o = k;
        }
        for k in (1..nd).rev() {
            order.swap(k, rng.below(k + 1));
        }
        for (i, &k) in order[..nd].iter().enumerate() {
            let x =
                w.fort_center[0] - half + slot * (k as f32 + 0.5) + rng.uniform(-jitter, jitter);
            let pos = self.clamp_inside([x, rng.in_range(s.defender_y)]);
            self.bodies[i] = Body::at(pos, -PI / 2.0);
        }
        // Attackers: uniform over their strip, redrawn (bounded) while overlapping an earlier agent.
        let clear = (2.0 * r + s.min_gap).powi(2);
        for i in nd..self.teams.total() {
            let mut pos = [0.0; 2];
            for _try in 0..100 {
                pos = self.clamp_inside([rng.in_range(s.attacker_x), rng.in_range(s.attacker_y)]);
                if self.bodies[..i].iter().all(|b| dist2(b.pos, pos) >= clear) {
                    break;
                }
            }
            self.bodies[i] = Body::at(pos, PI / 2.0);
        }
    }

    /// Advances one step with the defenders' actions; the attackers act by script.
    /// Returns the outcome once the episode has ended (stepping an ended episode does nothing).
    pub fn step(&mut self, defender_actions: &[Action]) -> Option<Outcome> {
        assert_eq!(
            defender_actions.len(),
            self.teams.defenders,
            "one action per defender"
        );
        if self.outcome.is_some() {
            return self.outcome;
        }
        let nd = self.teams.defenders;
        self.chosen[..nd].copy_from_slice(defender_actions);
        for j in 0..self.teams.attackers {
            let i = nd + j;
            let b = self.bodies[i];
            let fort = self.cfg.world.fort_center;
            let threats = self.threats(i);
            let a = self.scripts[j].act(
                b.pos,
                b.dir,
                fort,
                &threats,
                &self.cfg.attackers,
                &mut self.attacker_rng,
            );
            self.chosen[i] = if b.alive { a } else { Action::Noop };
        }
        self.advance();
        self.outcome
    }

    /// Advances one step with every agent's action given (defenders then attackers), bypassing
    /// the attackers' scripts: for tests, and for attackers driven from outside.
    pub fn step_all(&mut self, actions: &[Action]) -> Option<Outcome> {
        assert_eq!(actions.len(), self.teams.total(), "one action per agent");
        if self.outcome.is_some() {
            return self.outcome;
        }
        self.chosen.copy_from_slice(actions);
        // The attackers' stream advances as if they had chosen, so both paths stay in step.
        for _ in 0..self.teams.attackers * DRAWS_PER_STEP {
            self.attacker_rng.next_u64();
        }
        self.advance();
        self.outcome
    }

    /// What attacker `i` sees of the defenders (true state).
    fn threats(&self, i: usize) -> Threats {
        let me = &self.bodies[i];
        if !me.alive {
            return Threats::default();
        }
        let t = &self.cfg.attackers;
        let (cos_engage, cos_evade) = self.attacker_cones;
        let mut out = Threats::default();
        let (mut best_engaged, mut best_threat) = (f32::INFINITY, f32::INFINITY);
        for d in &self.bodies[..self.teams.defenders] {
            if !d.alive {
                continue;
            }
            // One distance per pair: the defender sees the attacker along `-rel`.
            let r = relation(me, d);
            let seen_along =
                -(d.dir[0] * (d.pos[0] - me.pos[0]) + d.dir[1] * (d.pos[1] - me.pos[1]));
            out.can_tag |= self.tag_rule.taggable(r);
            let facing_me = r.dist <= t.evade_range && seen_along >= r.dist * cos_evade;
            // A defender that is not facing this attacker is the better prey: rank it first.
            let rank = r.dist + if facing_me { t.engage_range } else { 0.0 };
            if r.dist <= t.engage_range && r.along >= r.dist * cos_engage && rank < best_engaged {
                best_engaged = rank;
                out.engaged = Some(d.pos);
            }
            // Evade a defender that faces this attacker while the attacker cannot face it back
            // in time (it is outside the attacker's own engage cone); one it faces is duelled.
            let in_my_cone = r.along >= r.dist * cos_engage;
            if facing_me && !in_my_cone && r.dist < best_threat {
                best_threat = r.dist;
                out.threatened_by = Some((d.pos, d.dir));
            }
        }
        out
    }

    fn advance(&mut self) {
        let n = self.teams.total();
        // Latency: execute what was chosen `action_latency` steps ago.
        if self.pending.is_empty() {
            self.executed.copy_from_slice(&self.chosen);
        } else {
            let row = &mut self.pending[self.pending_row * n..(self.pending_row + 1) * n];
            self.executed.copy_from_slice(row);
            row.copy_from_slice(&self.chosen);
            self.pending_row = (self.pending_row + 1) % self.cfg.reality.latency_steps();
        }
        for i in 0..n {
            if !self.bodies[i].alive {
                self.executed[i] = Action::Noop;
            }
        }
        self.resolve_tags();
        self.move_bodies();
        self.steps += 1;
        self.outcome = self.check_end();
        self.update_concepts(false);
        self.compute_rewards();
        self.observe_poses(false);
    }

    fn resolve_tags(&mut self) {
        let n = self.teams.total();
        self.tagged_now.fill(false);
        for i in 0..n {
            self.tags[i] = if self.executed[i] == Action::Tag {
                match self.nearest_taggable(i) {
                    Some(t) => TagEvent::Hit(t),
                    None => TagEvent::Miss,
                }
            } else {
                TagEvent::None
            };
        }
        // Removal after every tag is resolved on the same pre-tag state: tags are simultaneous.
        for i in 0..n {
            if let TagEvent::Hit(t) = self.tags[i] {
                self.tagged_now[t] = true;
            }
        }
        let drive_off = self.cfg.reality.tagged_drive_off && self.cfg.reality.active();
        for t in 0..n {
            if self.tagged_now[t] {
                let exit = self.exit_direction(self.bodies[t].pos);
                let speed = self.cfg.reality.drive_off_speed;
                let b = &mut self.bodies[t];
                b.alive = false;
                if drive_off {
                    b.obstacle = true;
                    b.set_heading(exit[1].atan2(exit[0]));
                    b.vel = [exit[0] * speed, exit[1] * speed];
                } else {
                    b.vel = [0.0; 2];
                }
            }
        }
    }

    /// Direction to the nearest of the left, right and bottom walls (the top holds the fort).
    fn exit_direction(&self, p: [f32; 2]) -> [f32; 2] {
        let w = &self.cfg.world;
        let (l, r, b) = (
            p[0] - w.x_bounds[0],
            w.x_bounds[1] - p[0],
            p[1] - w.y_bounds[0],
        );
        if l <= r && l <= b {
            [-1.0, 0.0]
        } else if r <= b {
            [1.0, 0.0]
        } else {
            [0.0, -1.0]
        }
    }

    fn move_bodies(&mut self) {
        let n = self.teams.total();
        let (w, act, q) = (&self.cfg.world, &self.cfg.actions, &self.cfg.reality);
        let att = &self.cfg.attackers;
        let nd = self.teams.defenders;
        let noise = q.scaled(q.actuation_noise);
        let slip = q.scaled(q.slip);
        let keep_thrust = 1.0 - q.scaled(q.speed_loss);
        for i in 0..n {
            let b = &self.bodies[i];
            let (fwd, back, rot) = if i < nd {
                (act.forward_thrust, act.backward_thrust, act.rotation_step)
            } else {
                (att.forward_thrust, att.forward_thrust, att.rotation_step)
            };
            let (mut thrust, mut turn) = match self.executed[i] {
                Action::Forward => (fwd, 0.0),
                Action::Backward => (-back, 0.0),
                Action::RotateLeft => (0.0, rot),
                Action::RotateRight => (0.0, -rot),
                Action::Noop | Action::Tag => (0.0, 0.0),
            };
            thrust *= keep_thrust;
            turn *= self.turn_gain[i];
            if noise > 0.0 {
                thrust *= (1.0 + noise * self.noise_rng.normal()).max(0.0);
                turn *= (1.0 + noise * self.noise_rng.normal()).max(0.0);
            }
            if slip > 0.0 {
                thrust *= 1.0 - slip * self.noise_rng.unit();
            }
            if !b.alive {
                (thrust, turn) = (0.0, 0.0);
            }
            self.forces[i] = [b.dir[0] * thrust, b.dir[1] * thrust];
            self.turns[i] = turn;
        }
        // Contact springs between solid bodies; obstacles push but are not pushed.
        let min_d = 2.0 * w.agent_radius;
        for i in 0..n {
            if !self.bodies[i].solid() {
                continue;
            }
            for j in i + 1..n {
                if !self.bodies[j].solid() {
                    continue;
                }
                let (pi, pj) = (self.bodies[i].pos, self.bodies[j].pos);
                let delta = [pi[0] - pj[0], pi[1] - pj[1]];
                let d2 = delta[0] * delta[0] + delta[1] * delta[1];
                if d2 >= min_d * min_d {
                    continue;
                }
                let d = d2.sqrt();
                // Coincident centres: push apart along x, lower index to the left.
                let normal = if d > 1e-6 {
                    [delta[0] / d, delta[1] / d]
                } else {
                    [-1.0, 0.0]
                };
                let f = w.contact_stiffness * (min_d - d);
                let (fx, fy) = (normal[0] * f, normal[1] * f);
                self.forces[i][0] += fx;
                self.forces[i][1] += fy;
                self.forces[j][0] -= fx;
                self.forces[j][1] -= fy;
            }
        }
        let keep = 1.0 - w.damping;
        let scale = w.dt / w.agent_mass;
        let r = w.agent_radius;
        for i in 0..n {
            let b = &mut self.bodies[i];
            if b.alive {
                if self.turns[i] != 0.0 {
                    b.set_heading(b.heading + self.turns[i]);
                }
                let mut v = [
                    b.vel[0] * keep + self.forces[i][0] * scale,
                    b.vel[1] * keep + self.forces[i][1] * scale,
                ];
                let speed2 = v[0] * v[0] + v[1] * v[1];
                if speed2 > w.max_speed * w.max_speed {
                    let k = w.max_speed / speed2.sqrt();
                    v = [v[0] * k, v[1] * k];
                }
                let mut p = [b.pos[0] + v[0] * w.dt, b.pos[1] + v[1] * w.dt];
                for (axis, bounds) in [w.x_bounds, w.y_bounds].into_iter().enumerate() {
                    if p[axis] < bounds[0] + r {
                        p[axis] = bounds[0] + r;
                        v[axis] = v[axis].max(0.0);
                    } else if p[axis] > bounds[1] - r {
                        p[axis] = bounds[1] - r;
                        v[axis] = v[axis].min(0.0);
                    }
                }
                b.pos = p;
                b.vel = v;
            } else if b.obstacle {
                b.pos = [b.pos[0] + b.vel[0] * w.dt, b.pos[1] + b.vel[1] * w.dt];
                let out = b.pos[0] < w.x_bounds[0] - r
                    || b.pos[0] > w.x_bounds[1] + r
                    || b.pos[1] < w.y_bounds[0] - r;
                if out {
                    b.obstacle = false;
                    b.vel = [0.0; 2];
                }
            }
        }
    }

    fn check_end(&self) -> Option<Outcome> {
        let w = &self.cfg.world;
        let attackers = &self.bodies[self.teams.defenders..];
        if attackers
            .iter()
            .any(|b| b.alive && dist2(b.pos, w.fort_center) < w.fort_radius * w.fort_radius)
        {
            Some(Outcome::FortReached)
        } else if attackers.iter().all(|b| !b.alive) {
            Some(Outcome::AllTagged)
        } else if self.steps >= w.max_steps {
            Some(Outcome::TimeLimit)
        } else {
            None
        }
    }

    /// Recomputes the oracle concepts from the true state; Targets are kept unless `fresh`
    /// (reset) or their opponent is no longer alive.
    fn update_concepts(&mut self, fresh: bool) {
        let (nd, na) = (self.teams.defenders, self.teams.attackers);
        let scale = 2.0 / self.cfg.concepts.position_max_distance;
        for d in 0..nd {
            let me = self.bodies[d];
            let mut nearest = (f32::INFINITY, usize::MAX);
            for j in 0..na {
                let k = d * na + j;
                let o = &self.bodies[nd + j];
                if o.alive {
                    let r = relation(&me, o);
                    let dist = r.dist;
                    self.in_range[k] = me.alive && self.tag_rule.taggable(r);
                    self.bearing[k] = fast_atan2(r.across, r.along);
                    self.position[k] = (dist * scale - 1.0).clamp(-1.0, 1.0);
                    if dist < nearest.0 {
                        nearest = (dist, j);
                    }
                } else {
                    self.in_range[k] = false;
                    self.bearing[k] = 0.0;
                    self.position[k] = 1.0;
                }
            }
            self.nearest[d] = nearest.1;
            let target_gone = !self.bodies[nd + self.targets[d]].alive;
            if (fresh || target_gone) && nearest.1 != usize::MAX {
                self.targets[d] = nearest.1;
            }
        }
    }

    fn compute_rewards(&mut self) {
        let (nd, na) = (self.teams.defenders, self.teams.attackers);
        let r = &self.cfg.rewards;
        for d in 0..nd {
            let mut t = RewardTerms::default();
            // Judged on the pose the step produced: the defender turned (or not) towards the
            // nearest alive opponent (not the oracle's Target: game.md section 5).
            let nearest = self.nearest[d];
            if self.bodies[d].alive && nearest != usize::MAX {
                t.orientation = -r.orientation * self.bearing[d * na + nearest].abs() / PI;
            }
            match self.tags[d] {
                TagEvent::Miss => t.miss = -r.miss,
                TagEvent::Hit(_) => t.tag = r.tag,
                TagEvent::None => {}
            }
            if self.tagged_now[d] {
                t.tagged = -r.tagged;
            }
            match self.outcome {
                Some(o) if o.defenders_win() => t.win = r.win,
                Some(_) => t.lose = -r.lose,
                None => {}
            }
            self.rewards[d] = t;
        }
    }

    /// Samples the poses the defenders observe: the truth in `sim`; in `real`, the motion-capture
    /// pipeline: noisy poses, the heading offset, the field's stretch about the arena's centre, and
    /// velocities finite-differenced from consecutive observed poses.
    fn observe_poses(&mut self, fresh: bool) {
        if !self.sensed {
            return;
        }
        let q = &self.cfg.reality;
        let w = &self.cfg.world;
        let dt = w.dt;
        let (pn, hn) = (
            q.scaled(q.pose_noise_position),
            q.scaled(q.pose_noise_heading),
        );
        let offset = q.scaled(q.heading_offset);
        let stretch = q.stretch();
        let centre = [
            0.5 * (w.x_bounds[0] + w.x_bounds[1]),
            0.5 * (w.y_bounds[0] + w.y_bounds[1]),
        ];
        for (b, s) in self.bodies.iter().zip(self.seen.iter_mut()) {
            let mut p = [
                centre[0] + (b.pos[0] - centre[0]) * stretch[0],
                centre[1] + (b.pos[1] - centre[1]) * stretch[1],
            ];
            let mut h = b.heading + offset;
            if pn > 0.0 {
                p[0] += pn * self.noise_rng.normal();
                p[1] += pn * self.noise_rng.normal();
            }
            if hn > 0.0 {
                h += hn * self.noise_rng.normal();
            }
            let vel = if !q.velocity_from_poses {
                [b.vel[0] * stretch[0], b.vel[1] * stretch[1]]
            } else if fresh {
                [0.0; 2]
            } else {
                [(p[0] - s.pos[0]) / dt, (p[1] - s.pos[1]) / dt]
            };
            *s = SeenPose {
                pos: p,
                vel,
                dir: [h.cos(), h.sin()],
            };
        }
    }

    /// The nearest alive opponent that agent `i` can tag now, if any.
    pub fn nearest_taggable(&self, i: usize) -> Option<usize> {
        self.tag_rule.nearest(&self.bodies, self.teams, i)
    }

    /// The rules this game runs on.
    pub fn config(&self) -> &GameConfig {
        &self.cfg
    }

    /// Team sizes.
    pub fn teams(&self) -> Teams {
        self.teams
    }

    /// How strategies are chosen at reset.
    pub fn strategy_choice(&self) -> StrategyChoice {
        self.choice
    }

    /// The seed of the current episode.
    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// The attacking team's strategy this episode.
    pub fn strategy(&self) -> Strategy {
        self.strategy
    }

    /// Steps taken this episode.
    pub fn steps(&self) -> u32 {
        self.steps
    }

    /// How the episode ended, once it has.
    pub fn outcome(&self) -> Option<Outcome> {
        self.outcome
    }

    /// Every agent's body, defenders first.
    pub fn bodies(&self) -> &[Body] {
        &self.bodies
    }

    /// Mutable bodies, to stage situations (tests, scenario editing); call [`Env::refresh`] after.
    pub fn bodies_mut(&mut self) -> &mut [Body] {
        &mut self.bodies
    }

    /// Recomputes the concepts (keeping Targets unless gone) and observed poses after the bodies were edited.
    pub fn refresh(&mut self) {
        self.update_concepts(false);
        self.observe_poses(true);
    }

    /// Re-picks every defender's Target as at reset (the closest opponent), after staging bodies.
    pub fn retarget(&mut self) {
        self.update_concepts(true);
    }

    /// The scripted attackers' routes and noise.
    pub fn attacker_scripts(&self) -> &[AttackerScript] {
        &self.scripts
    }

    /// Actions chosen in the last step (defenders then attackers).
    pub fn chosen_actions(&self) -> &[Action] {
        &self.chosen
    }

    /// Actions executed in the last step (after latency; `noop` for tagged agents).
    pub fn executed_actions(&self) -> &[Action] {
        &self.executed
    }

    /// What each agent's tag did in the last step.
    pub fn tag_events(&self) -> &[TagEvent] {
        &self.tags
    }

    /// Agents tagged in the last step.
    pub fn tagged_last_step(&self) -> &[bool] {
        &self.tagged_now
    }

    /// Each defender's reward terms for the last step.
    pub fn rewards(&self) -> &[RewardTerms] {
        &self.rewards
    }

    /// Defender `d`'s oracle concepts for the current state.
    pub fn concepts(&self, d: usize) -> ConceptValues<'_> {
        let na = self.teams.attackers;
        let span = d * na..(d + 1) * na;
        ConceptValues {
            in_range: &self.in_range[span.clone()],
            strategy: self.strategy,
            target: self.targets[d],
            bearing: &self.bearing[span.clone()],
            position: &self.position[span],
        }
    }

    /// Nodes in the full concept layout (5n + 3 for n attackers).
    pub fn concept_len(&self) -> usize {
        5 * self.teams.attackers + 3
    }

    /// Writes defender `d`'s concepts in the full layout ([`crate::ConceptSchema::full`]).
    pub fn write_concepts(&self, d: usize, out: &mut [f32]) {
        self.concepts(d).write_full(out);
    }

    /// Writes, in the full layout, 1 where defender `d`'s oracle concept carries information and 0
    /// where it is a constant of a tagged agent: every node of a tagged defender, and the Range,
    /// Orientation and Position nodes of a tagged opponent. The concept loss and the reported
    /// concept errors leave the zeros out (appendix B; game.md section 8).
    pub fn write_concept_mask(&self, d: usize, out: &mut [f32]) {
        let (nd, na) = (self.teams.defenders, self.teams.attackers);
        debug_assert_eq!(out.len(), 5 * na + 3);
        let me = self.bodies[d].alive as u8 as f32;
        out.fill(me);
        if me == 0.0 {
            return;
        }
        for j in 0..na {
            if !self.bodies[nd + j].alive {
                for c in [Concept::Orientation, Concept::Position] {
                    out[c.full_offset(na) + j] = 0.0;
                }
                let r = Concept::Range.full_offset(na) + 2 * j;
                out[r] = 0.0;
                out[r + 1] = 0.0;
            }
        }
    }

    /// Floats in one defender's observation.
    pub fn observation_len(&self) -> usize {
        OBS_PER_AGENT * self.teams.total()
    }

    /// Writes defender `d`'s observation (game.md section 6) in the config's frame.
    pub fn write_observation(&self, d: usize, out: &mut [f32]) {
        self.write_observation_in(self.cfg.observation.frame, d, out);
    }

    /// Writes defender `d`'s observation in `frame` (a model reads the frame it was trained on,
    /// whatever the config says), from the observed poses, in the order self, teammates by
    /// index, opponents by index:
    /// - egocentric: self `[alive, x, y, cos h, sin h, v_forward, v_left]` (x, y relative to the
    ///   arena's centre and half sizes), then each other agent
    ///   `[alive, forward, left, v_forward, v_left, cos dh, sin dh]` relative to the defender;
    /// - world (FortAttack's): every agent `[alive, x, y, v_x, v_y, cos h, sin h]`, positions
    ///   relative to the arena's centre and half sizes.
    pub fn write_observation_in(&self, frame: ObservationFrame, d: usize, out: &mut [f32]) {
        debug_assert_eq!(out.len(), self.observation_len());
        let (w, o) = (&self.cfg.world, &self.cfg.observation);
        let (ps, vs) = (1.0 / o.position_scale, 1.0 / o.velocity_scale);
        let pose = |i: usize| {
            if self.sensed {
                self.seen[i]
            } else {
                SeenPose {
                    pos: self.bodies[i].pos,
                    vel: self.bodies[i].vel,
                    dir: self.bodies[i].dir,
                }
            }
        };
        let cx = 0.5 * (w.x_bounds[0] + w.x_bounds[1]);
        let cy = 0.5 * (w.y_bounds[0] + w.y_bounds[1]);
        let hx = 0.5 * (w.x_bounds[1] - w.x_bounds[0]);
        let hy = 0.5 * (w.y_bounds[1] - w.y_bounds[0]);
        let nd = self.teams.defenders;
        if frame == ObservationFrame::World {
            let order = std::iter::once(d)
                .chain((0..nd).filter(|&i| i != d))
                .chain(nd..self.teams.total());
            for (slot, i) in out.chunks_exact_mut(OBS_PER_AGENT).zip(order) {
                let p = pose(i);
                slot.copy_from_slice(&[
                    self.bodies[i].alive as u8 as f32,
                    (p.pos[0] - cx) / hx,
                    (p.pos[1] - cy) / hy,
                    p.vel[0] * vs,
                    p.vel[1] * vs,
                    p.dir[0],
                    p.dir[1],
                ]);
            }
            return;
        }
        let me = pose(d);
        let [c, s] = me.dir;
        out[..OBS_PER_AGENT].copy_from_slice(&[
            self.bodies[d].alive as u8 as f32,
            (me.pos[0] - cx) / hx,
            (me.pos[1] - cy) / hy,
            c,
            s,
            (me.vel[0] * c + me.vel[1] * s) * vs,
            (-me.vel[0] * s + me.vel[1] * c) * vs,
        ]);
        let others = (0..nd).filter(|&i| i != d).chain(nd..self.teams.total());
        for (slot, i) in out[OBS_PER_AGENT..]
            .chunks_exact_mut(OBS_PER_AGENT)
            .zip(others)
        {
            let other = pose(i);
            let rel = [other.pos[0] - me.pos[0], other.pos[1] - me.pos[1]];
            let rv = [other.vel[0] - me.vel[0], other.vel[1] - me.vel[1]];
            let [oc, os] = other.dir;
            slot.copy_from_slice(&[
                self.bodies[i].alive as u8 as f32,
                (rel[0] * c + rel[1] * s) * ps,
                (-rel[0] * s + rel[1] * c) * ps,
                (rv[0] * c + rv[1] * s) * vs,
                (-rv[0] * s + rv[1] * c) * vs,
                oc * c + os * s,
                os * c - oc * s,
            ]);
        }
    }

    /// Whether `other` is in exactly this state: every field a future step reads (the bodies and
    /// scripts, the three streams, the action pipeline, the tags, the concepts, the rewards and
    /// the sensed poses) is equal, so that both will play the same steps given the same actions.
    /// The rules and teams are assumed to be the same (both copies of one game).
    pub fn same_state(&self, other: &Env) -> bool {
        self.seed == other.seed
            && self.strategy == other.strategy
            && self.steps == other.steps
            && self.outcome == other.outcome
            && self.bodies == other.bodies
            && self.scripts == other.scripts
            && self.attacker_rng == other.attacker_rng
            && self.noise_rng == other.noise_rng
            && self.chosen == other.chosen
            && self.executed == other.executed
            && self.pending == other.pending
            && self.pending_row == other.pending_row
            && self.tags == other.tags
            && self.tagged_now == other.tagged_now
            && self.forces == other.forces
            && self.turns == other.turns
            && self.in_range == other.in_range
            && self.bearing == other.bearing
            && self.position == other.position
            && self.targets == other.targets
            && self.nearest == other.nearest
            && self.turn_gain == other.turn_gain
            && self.rewards == other.rewards
            && self.seen == other.seen
    }

    /// Bytes one copy of it holds: its own size and its heap buffers (what a snapshot of a step
    /// costs).
    pub fn footprint(&self) -> usize {
        fn heap<T>(v: &Vec<T>) -> usize {
            v.capacity() * std::mem::size_of::<T>()
        }
        std::mem::size_of::<Self>()
            + self.cfg.profile.capacity()
            + heap(&self.bodies)
            + heap(&self.scripts)
            + heap(&self.chosen)
            + heap(&self.executed)
            + heap(&self.pending)
            + heap(&self.tags)
            + heap(&self.tagged_now)
            + heap(&self.forces)
            + heap(&self.turns)
            + heap(&self.in_range)
            + heap(&self.bearing)
            + heap(&self.position)
            + heap(&self.targets)
            + heap(&self.nearest)
            + heap(&self.turn_gain)
            + heap(&self.rewards)
            + heap(&self.seen)
    }

    /// A hash of the episode so far (bodies, step, outcome), for determinism checks.
    pub fn state_hash(&self) -> u64 {
        let mut h = Fnv::default();
        h.write_u64(self.steps as u64);
        for b in &self.bodies {
            for x in [b.pos[0], b.pos[1], b.vel[0], b.vel[1], b.heading] {
                h.write_u64(x.to_bits() as u64);
            }
            h.write_u64(b.alive as u64 | (b.obstacle as u64) << 1);
        }
        h.write_u64(self.outcome.map_or(0, |o| o as u64 + 1));
        h.finish()
    }
}

/// The tag predicate (game.md section 2), shared by tagging and the Range concept.
#[derive(Clone, Copy, Debug)]
struct TagRule {
    range: f32,
    cos_half_angle: f32,
}

impl TagRule {
    /// Within range, and |bearing| <= half_angle, tested as `along >= dist * cos(half_angle)`
    /// (cos falls monotonically on [0, pi], so the two agree up to rounding, with no arctangent).
    fn taggable(self, r: Relation) -> bool {
        r.dist <= self.range && r.along >= r.dist * self.cos_half_angle
    }

    /// The nearest alive opponent of agent `i` that it can tag, if any.
    fn nearest(self, bodies: &[Body], teams: Teams, i: usize) -> Option<usize> {
        let me = &bodies[i];
        if !me.alive {
            return None;
        }
        let nd = teams.defenders;
        let opponents = if i < nd { nd..teams.total() } else { 0..nd };
        let mut best: Option<(f32, usize)> = None;
        for j in opponents {
            let o = &bodies[j];
            if !o.alive {
                continue;
            }
            let r = relation(me, o);
            if self.taggable(r) && best.is_none_or(|(bd, _)| r.dist < bd) {
                best = Some((r.dist, j));
            }
        }
        best.map(|(_, j)| j)
    }
}

/// Where `other` lies as seen from `me`: distance, and the offset along and across `me`'s heading
/// (the bearing is `across.atan2(along)`).
#[derive(Clone, Copy, Debug)]
struct Relation {
    dist: f32,
    along: f32,
    across: f32,
}

fn relation(me: &Body, other: &Body) -> Relation {
    let rel = [other.pos[0] - me.pos[0], other.pos[1] - me.pos[1]];
    Relation {
        dist: (rel[0] * rel[0] + rel[1] * rel[1]).sqrt(),
        along: me.dir[0] * rel[0] + me.dir[1] * rel[1],
        across: me.dir[0] * rel[1] - me.dir[1] * rel[0],
    }
}

/// atan2 in (-pi, pi], within 2e-6 rad of the standard library's, about four times faster
/// (Cephes' atanf polynomial after reduction to [0, tan(pi/8)]). The bearings of the concepts are
/// the simulator's hottest arithmetic.
#[inline]
pub fn fast_atan2(y: f32, x: f32) -> f32 {
    use std::f32::consts::{FRAC_PI_2, FRAC_PI_4};
    let (ax, ay) = (x.abs(), y.abs());
    if ax == 0.0 && ay == 0.0 {
        return 0.0;
    }
    let swap = ay > ax;
    let mut t = if swap { ax / ay } else { ay / ax };
    let mut a = 0.0;
    if t > 0.414_213_57 {
        a = FRAC_PI_4;
        t = (t - 1.0) / (t + 1.0);
    }
    let z = t * t;
    a += (((8.053_744_5e-2 * z - 1.387_768_5e-1) * z + 1.997_771_1e-1) * z - 3.333_295e-1) * z * t
        + t;
    if swap {
        a = FRAC_PI_2 - a;
    }
    if x < 0.0 {
        a = PI - a;
    }
    if y < 0.0 {
        -a
    } else {
        a
    }
}

/// Wraps an angle to (-pi, pi].
pub fn wrap_angle(a: f32) -> f32 {
    let mut a = a % (2.0 * PI);
    if a <= -PI {
        a += 2.0 * PI;
    } else if a > PI {
        a -= 2.0 * PI;
    }
    a
}

fn dist2(a: [f32; 2], b: [f32; 2]) -> f32 {
    (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)
}

/// FNV-1a over 64-bit words (the standard library's hasher is not stable across releases).
#[derive(Clone, Copy)]
struct Fnv(u64);

impl Default for Fnv {
    fn default() -> Self {
        Fnv(0xcbf2_9ce4_8422_2325)
    }
}

impl Fnv {
    fn write_u64(&mut self, x: u64) {
        for byte in x.to_le_bytes() {
            self.0 ^= byte as u64;
            self.0 = self.0.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    fn finish(self) -> u64 {
        self.0
    }
}

impl Env {
    fn clamp_inside(&self, p: [f32; 2]) -> [f32; 2] {
        let w = &self.cfg.world;
        let r = w.agent_radius;
        [
            p[0].clamp(w.x_bounds[0] + r, w.x_bounds[1] - r),
            p[1].clamp(w.y_bounds[0] + r, w.y_bounds[1] - r),
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_atan2_matches_the_standard_library() {
        let mut worst = 0.0f32;
        for i in 0..=400 {
            for j in 0..=400 {
                let (x, y) = (-2.0 + i as f32 * 0.01, -2.0 + j as f32 * 0.01);
                if x == 0.0 && y == 0.0 {
                    continue;
                }
                worst = worst.max((fast_atan2(y, x) - y.atan2(x)).abs());
            }
        }
        assert!(worst < 2e-6, "worst error {worst}");
        assert_eq!(fast_atan2(0.0, -1.0), PI);
        assert_eq!(fast_atan2(0.0, 0.0), 0.0);
        assert!((fast_atan2(1e-30, 1.0)).abs() < 1e-20);
    }

    #[test]
    fn wrap_angle_lands_in_the_half_open_interval() {
        for a in [-10.0, -PI, -3.0, 0.0, 3.0, PI, 4.0, 10.0f32] {
            let w = wrap_angle(a);
            assert!(w > -PI && w <= PI, "{a} -> {w}");
            assert!(((w - a) / (2.0 * PI)).round() * 2.0 * PI - (w - a) < 1e-5);
        }
    }
}
