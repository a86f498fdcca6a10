//! Every number of the game, in one documented config, with the `sim` and `real` profiles.
//!
//! The defaults follow `shared/spec/game.md` (sections 1-7 and 11), which follows the paper
//! (Sections 5.1, appendices A-B) and FortAttack v1 where the paper is silent.
//! Where this project chose a number the sources do not give, the field's doc says so.
//!
//! A config file is JSON: `{"profile": "real", "actions": {"rotation_step": 0.1}}` starts from the
//! named profile (default `sim`) and overrides only the fields it names. Unknown fields, wrong types
//! and out-of-range values are refused with a message that names the field (`world.dt`).

use serde::{Deserialize, Serialize};

/// The whole game configuration. Team sizes are not part of it: they are chosen per scenario.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GameConfig {
    /// Name of the profile this config was built from (`sim`, `real`, or a user's own name).
    pub profile: String,
    /// Arena, fort, agent bodies, integration.
    pub world: WorldConfig,
    /// The egocentric action set (game.md section 2).
    pub actions: ActionConfig,
    /// The tag predicate, shared by tagging and the Range concept.
    pub tagging: TagConfig,
    /// Where agents start.
    pub spawn: SpawnConfig,
    /// The scripted attackers' routes and noise (game.md section 4).
    pub attackers: AttackerConfig,
    /// Magnitudes of the defender reward terms (paper appendix B).
    pub rewards: RewardConfig,
    /// Scaling of the per-defender observations.
    pub observation: ObservationConfig,
    /// Scaling of the continuous concepts.
    pub concepts: ConceptConfig,
    /// The shifts that stand in for the paper's robots (game.md section 11); all off in `sim`.
    pub reality: RealityConfig,
}

/// Arena, fort, bodies and integration (game.md section 1).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WorldConfig {
    /// Arena bounds `[x_min, x_max]`.
    pub x_bounds: [f32; 2],
    /// Arena bounds `[y_min, y_max]` (y up; the fort is on the top wall).
    pub y_bounds: [f32; 2],
    /// Fort (goal) centre.
    pub fort_center: [f32; 2],
    /// Fort radius: an alive attacker whose centre is strictly inside wins.
    pub fort_radius: f32,
    /// Radius of every agent's disc.
    pub agent_radius: f32,
    /// Mass of every agent.
    pub agent_mass: f32,
    /// Seconds per step.
    pub dt: f32,
    /// Fraction of velocity lost per step, applied before forces.
    pub damping: f32,
    /// Speed cap (only contact forces can reach it; thrust alone gives `thrust * dt / damping`).
    pub max_speed: f32,
    /// Stiffness of the penalty spring between overlapping agents.
    pub contact_stiffness: f32,
    /// Episode limit in steps; reaching it is a defender win.
    pub max_steps: u32,
}

/// The egocentric actions `noop, forward, backward, rotate_left, rotate_right, tag`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActionConfig {
    /// Force along the heading for `forward`.
    pub forward_thrust: f32,
    /// Force against the heading for `backward`.
    pub backward_thrust: f32,
    /// Radians turned per `rotate_left` (counter-clockwise) or `rotate_right` step.
    pub rotation_step: f32,
}

/// Tag predicate: an opponent can be tagged when its centre is within `range` of the tagger's
/// centre and its bearing from the tagger's heading is within `half_angle` (paper appendix A:
/// 0.8 map units and pi/5 radians).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TagConfig {
    /// Centre-to-centre reach.
    pub range: f32,
    /// Largest absolute bearing, radians.
    pub half_angle: f32,
}

/// Spawn areas (game.md section 1).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SpawnConfig {
    /// Attackers' x range.
    pub attacker_x: [f32; 2],
    /// Attackers' y range (bottom strip); they face +y.
    pub attacker_y: [f32; 2],
    /// Half width of the defenders' strip around the fort's x (FortAttack: 0.06). The strip is
    /// widened to `n_defenders * defender_slot / 2` when that is wider; each defender spawns in its
    /// own slot of the strip (slots shuffled), so that spawns never overlap.
    pub defender_half_width: f32,
    /// Smallest width of one defender's slot (at least an agent's diameter plus `min_gap`).
    pub defender_slot: f32,
    /// Defenders' y range (top strip, inside the arena); they face -y.
    pub defender_y: [f32; 2],
    /// Extra gap kept between spawned discs (attackers: rejection sampling, bounded tries).
    pub min_gap: f32,
}

/// Scripted attackers (paper Section 5.1, game.md section 4; routes, skills and noise are this
/// project's design, as no public code exists: see `fortattack-reference.md` section 12).
///
/// Every attacker is a threat: it commits towards the fort from its spawn (it spawns facing its
/// route's first waypoint, so there is no long turn into a lane), turns on and tags a defender in
/// its range with its own skill, and evades a defender that faces it within range. Ranges of the
/// form `[low, high]` are drawn per attacker at reset, uniformly.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AttackerConfig {
    /// The attackers' own thrust for `forward` and `backward` (terminal speed
    /// `thrust * dt / damping`); the defenders' is `actions.forward_thrust`.
    pub forward_thrust: f32,
    /// The attackers' own radians per rotation step.
    pub rotation_step: f32,
    /// `left` / `right`: |x| of the side waypoint, on the strategy's side.
    pub side_x: [f32; 2],
    /// y of the side waypoint.
    pub side_y: [f32; 2],
    /// |x| of the approach waypoint near the fort, on the strategy's side.
    pub approach_x: [f32; 2],
    /// y of the approach waypoint.
    pub approach_y: [f32; 2],
    /// `random`: number of random waypoints (uniform over `random_area_*`) before the fort.
    pub random_waypoints: u32,
    /// x range of random waypoints.
    pub random_area_x: [f32; 2],
    /// y range of random waypoints.
    pub random_area_y: [f32; 2],
    /// A waypoint counts as reached within this distance.
    pub waypoint_radius: f32,
    /// The attacker drives forward once its bearing to its goal is below this, else turns.
    pub turn_tolerance: f32,
    /// Per-attacker probability of a uniformly random action each step, for `left` / `right`.
    pub action_noise: [f32; 2],
    /// Per-attacker probability of a uniformly random action each step, for `random`.
    pub random_action_noise: [f32; 2],
    /// A defender closer than this is engaged: the attacker may turn on it (aim) or tag it.
    pub engage_range: f32,
    /// Only a defender within this bearing of the attacker's heading is aimed at (radians): an
    /// attacker does not turn round for a defender behind it.
    pub engage_half_angle: f32,
    /// Per-attacker probability, each step a defender is engaged, of turning on it instead of
    /// following the route (aiming skill).
    pub aim_skill: [f32; 2],
    /// Per-attacker probability of tagging, each step a defender is taggable (tagging skill).
    pub tag_probability: [f32; 2],
    /// Per-attacker probability, each step a defender faces it (within `evade_half_angle` of the
    /// defender's heading and `evade_range`), of evading: steering across that defender's line of
    /// fire, away from its heading, while advancing. The zone is wider than the tag cone, so that
    /// an attacker can dodge before it can be tagged.
    pub evade_probability: [f32; 2],
    /// Distance within which a facing defender is evaded.
    pub evade_range: f32,
    /// Bearing from a defender's heading within which it counts as facing the attacker (radians).
    pub evade_half_angle: f32,
}

/// Reward magnitudes: R = -R_ori - R_miss - R_tagged - R_lose + R_tag + R_win (paper appendix B,
/// which gives no magnitudes). The outcome terms dominate: the shaping terms of a whole episode
/// add up to less than one outcome term.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RewardConfig {
    /// Per step, times |bearing to the nearest alive opponent| / pi, while the defender is alive
    /// (not the oracle's Target, which would teach every model the Target concept through the
    /// reward; game.md section 5).
    pub orientation: f32,
    /// Per tag that hits nobody.
    pub miss: f32,
    /// When this defender is tagged.
    pub tagged: f32,
    /// To every defender when an attacker reaches the fort.
    pub lose: f32,
    /// Per attacker this defender tags.
    pub tag: f32,
    /// To every defender when the defenders win (all attackers tagged or time limit).
    pub win: f32,
}

/// Observation scaling (game.md section 6): divide by these to land in about [-1, 1].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObservationConfig {
    /// Scale of relative positions.
    pub position_scale: f32,
    /// Scale of velocities (own and relative).
    pub velocity_scale: f32,
    /// Frame the observations are expressed in (see [`ObservationFrame`]).
    pub frame: ObservationFrame,
}

/// The frame of the per-defender observations (game.md section 6).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[derive(strum::VariantArray, strum::IntoStaticStr)]
#[strum(serialize_all = "snake_case")]
pub enum ObservationFrame {
    /// Relative positions and velocities rotated into the defender's heading, relative headings
    /// as cos/sin (this project's first frame).
    #[default]
    Egocentric,
    /// FortAttack's world frame: absolute positions, velocities, heading as cos/sin, alive.
    World,
}

crate::named!(ObservationFrame, "observation frame");

/// Continuous concept scaling.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConceptConfig {
    /// Distance mapped to Position = +1 (Position = 2 d / this - 1, clamped to [-1, 1]); the
    /// default is the arena diagonal.
    pub position_max_distance: f32,
}

/// The shifts that stand in for the paper's robots (game.md section 11): four Khepera IV robots on
/// a 6' x 6' field, their poses from motion capture "converted into the model's expected
/// observation format".
///
/// Every magnitude below is the shift at `severity` 1; `severity` scales all of them linearly
/// (0 = `sim`, exactly; 1 = `real`; up to 2). The `sim` and `real` profiles differ only in
/// `severity`. Each shift is a physically plausible difference, documented at its field.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RealityConfig {
    /// How far from the simulation the world is: 0 = `sim`, 1 = `real`, at most 2.
    pub severity: f32,
    /// Fraction of thrust (so of top speed and acceleration) lost, for every agent: a Khepera IV
    /// tops out at 0.81 m/s, about 0.89 arena units/s on a 6' field mapped to the arena's 2 units,
    /// against the simulation's 1.2.
    pub speed_loss: f32,
    /// Standard deviation of each robot's own constant error on its rotation step (wheel diameter
    /// and wheel base calibration), drawn at reset.
    pub turn_rate_error: f32,
    /// Standard deviation of the multiplicative noise on each step's thrust and rotation.
    pub actuation_noise: f32,
    /// Largest fraction of a step's thrust lost to wheel slip (drawn uniformly each step).
    pub slip: f32,
    /// Steps between choosing an action and its execution (radio and motor controller), rounded
    /// after scaling; the first steps run `noop`.
    pub action_latency: u32,
    /// Standard deviation of the observed position (motion capture), map units.
    pub pose_noise_position: f32,
    /// Standard deviation of the observed heading, radians.
    pub pose_noise_heading: f32,
    /// Observed velocities are finite differences of consecutive observed poses at the capture
    /// rate (one pose per step) instead of the true ones (on when `severity` > 0).
    pub velocity_from_poses: bool,
    /// Offset of every observed heading, radians: the motion-capture rigid body's yaw zero is
    /// defined along the robot's left axis (a quarter turn, pi/2) instead of its forward axis,
    /// a heading-convention mismatch in the pose conversion.
    pub heading_offset: f32,
    /// Observed positions, per axis, are the true ones stretched about the arena's centre by these
    /// factors: the square 6' x 6' field is normalised by one side length, while the arena is
    /// 2.0 x 1.6, so y distances come out stretched by 2.0 / 1.6 = 1.25.
    pub field_stretch: [f32; 2],
    /// Tagged agents drive off the arena to the nearest side wall, an obstacle while they do (on
    /// when `severity` > 0), as the paper's tagged robots were driven out of play.
    pub tagged_drive_off: bool,
    /// Speed at which tagged agents drive off.
    pub drive_off_speed: f32,
}

impl RealityConfig {
    /// `severity` times `x`.
    pub fn scaled(&self, x: f32) -> f32 {
        self.severity * x
    }

    /// Whether any shift is in force.
    pub fn active(&self) -> bool {
        self.severity > 0.0
    }

    /// The action latency in force, in steps.
    pub fn latency_steps(&self) -> usize {
        (self.severity * self.action_latency as f32).round() as usize
    }

    /// The per-axis stretch of observed positions in force.
    pub fn stretch(&self) -> [f32; 2] {
        [
            1.0 + self.severity * (self.field_stretch[0] - 1.0),
            1.0 + self.severity * (self.field_stretch[1] - 1.0),
        ]
    }
}

/// Largest `reality.severity`.
pub const MAX_SEVERITY: f32 = 2.0;

/// A config that was refused: the field (dotted path) and why.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("invalid game config: {}{message}", if field.is_empty() { String::new() } else { format!("field `{field}`: ") })]
pub struct ConfigError {
    /// Dotted path of the offending field, such as `world.dt`; empty for the whole document.
    pub field: String,
    /// What is wrong with it.
    pub message: String,
}

/// Names of the built-in profiles.
pub const PROFILES: [&str; 2] = ["sim", "real"];

impl GameConfig {
    /// The simulation profile: the defaults everything is trained on.
    pub fn sim() -> Self {
        Self {
            profile: "sim".into(),
            world: WorldConfig {
                x_bounds: [-1.0, 1.0],
                y_bounds: [-0.8, 0.8],
                fort_center: [0.0, 0.8],
                fort_radius: 0.15,
                agent_radius: 0.05,
                agent_mass: 1.0,
                dt: 0.1,
                damping: 0.25,
                max_speed: 3.0,
                contact_stiffness: 100.0,
                max_steps: 100,
            },
            actions: ActionConfig {
                forward_thrust: 3.0,
                backward_thrust: 3.0,
                rotation_step: 0.17,
            },
            tagging: TagConfig {
                range: 0.8,
                half_angle: std::f32::consts::PI / 5.0,
            },
            spawn: SpawnConfig {
                attacker_x: [-0.95, 0.95],
                attacker_y: [-0.75, -0.1],
                defender_half_width: 0.06,
                defender_slot: 0.15,
                defender_y: [0.64, 0.75],
                min_gap: 0.01,
            },
            attackers: AttackerConfig {
                forward_thrust: 4.0,
                rotation_step: 0.25,
                side_x: [0.45, 0.8],
                side_y: [-0.1, 0.3],
                approach_x: [0.15, 0.35],
                approach_y: [0.5, 0.65],
                random_waypoints: 2,
                random_area_x: [-0.9, 0.9],
                random_area_y: [-0.5, 0.45],
                waypoint_radius: 0.12,
                turn_tolerance: 0.25,
                action_noise: [0.0, 0.1],
                random_action_noise: [0.15, 0.3],
                engage_range: 1.1,
                engage_half_angle: 1.2,
                aim_skill: [0.6, 1.0],
                tag_probability: [0.7, 1.0],
                evade_probability: [0.3, 0.8],
                evade_range: 1.1,
                evade_half_angle: 0.9,
            },
            rewards: RewardConfig {
                orientation: 0.01,
                miss: 0.05,
                tagged: 1.0,
                lose: 10.0,
                tag: 1.0,
                win: 10.0,
            },
            observation: ObservationConfig {
                position_scale: 2.0,
                velocity_scale: 2.4,
                frame: ObservationFrame::Egocentric,
            },
            concepts: ConceptConfig {
                position_max_distance: 2.561_25,
            },
            reality: RealityConfig {
                severity: 0.0,
                speed_loss: 0.25,
                turn_rate_error: 0.2,
                actuation_noise: 0.15,
                slip: 0.2,
                action_latency: 1,
                pose_noise_position: 0.01,
                pose_noise_heading: 0.03,
                velocity_from_poses: true,
                heading_offset: std::f32::consts::FRAC_PI_2,
                field_stretch: [1.0, 1.25],
                tagged_drive_off: true,
                drive_off_speed: 0.6,
            },
        }
    }

    /// The shifted stand-in for the paper's robots (game.md section 11): the `sim` rules at
    /// `reality.severity` 1 (see [`RealityConfig`] for each shift). Never trained on.
    pub fn real() -> Self {
        Self::sim().with_severity(1.0)
    }

    /// The same rules at another severity (0 = `sim`, 1 = `real`, up to 2); the profile name
    /// becomes `sim` at 0, `real` at 1, and `real@S` otherwise. Validate before use.
    pub fn with_severity(mut self, severity: f32) -> Self {
        self.reality.severity = severity;
        if self.profile == "sim" || self.profile == "real" || self.profile.starts_with("real@") {
            self.profile = if severity == 0.0 {
                "sim".into()
            } else if severity == 1.0 {
                "real".into()
            } else {
                format!("real@{severity}")
            };
        }
        self
    }

    /// The same rules with observations in `frame`.
    pub fn with_frame(mut self, frame: ObservationFrame) -> Self {
        self.observation.frame = frame;
        self
    }

    /// A built-in profile by name.
    pub fn profile(name: &str) -> Result<Self, ConfigError> {
        match name {
            "sim" => Ok(Self::sim()),
            "real" => Ok(Self::real()),
            other => Err(ConfigError {
                field: "profile".into(),
                message: format!(
                    "unknown profile `{other}` (expected one of: {})",
                    PROFILES.join(", ")
                ),
            }),
        }
    }

    /// Parses a JSON config: the built-in profile named by `"profile"` (default `sim`) with the
    /// document's fields laid over it, then validated.
    pub fn from_json_str(text: &str) -> Result<Self, ConfigError> {
        let doc: serde_json::Value = serde_json::from_str(text).map_err(|e| ConfigError {
            field: String::new(),
            message: format!("not valid JSON: {e}"),
        })?;
        let serde_json::Value::Object(overrides) = doc else {
            return Err(ConfigError {
                field: String::new(),
                message: "expected a JSON object".into(),
            });
        };
        let base_name = match overrides.get("profile") {
            None => "sim",
            Some(serde_json::Value::String(s)) => s.as_str(),
            Some(_) => {
                return Err(ConfigError {
                    field: "profile".into(),
                    message: "expected a string".into(),
                })
            }
        };
        // A file may name its own profile; it is based on `sim` unless it names a built-in one.
        let base = Self::profile(base_name).unwrap_or_else(|_| Self::sim());
        let mut merged = serde_json::to_value(&base).expect("a config always serialises");
        merge(&mut merged, serde_json::Value::Object(overrides));
        let config: Self = serde_path_to_error::deserialize(merged).map_err(|e| ConfigError {
            field: e.path().to_string().trim_start_matches('.').to_string(),
            message: e.inner().to_string(),
        })?;
        config.validate()?;
        Ok(config)
    }

    /// The config as pretty JSON, complete (every field), loadable by [`GameConfig::from_json_str`].
    pub fn to_json_pretty(&self) -> String {
        serde_json::to_string_pretty(self).expect("a config always serialises")
    }

    /// Checks every field against its meaning; the error names the first bad field.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let mut v = Validator::default();
        let w = &self.world;
        v.ordered("world.x_bounds", w.x_bounds);
        v.ordered("world.y_bounds", w.y_bounds);
        v.positive("world.fort_radius", w.fort_radius);
        v.positive("world.agent_radius", w.agent_radius);
        v.positive("world.agent_mass", w.agent_mass);
        v.positive("world.dt", w.dt);
        v.within("world.damping", w.damping, 0.0, 1.0);
        v.positive("world.max_speed", w.max_speed);
        v.non_negative("world.contact_stiffness", w.contact_stiffness);
        v.check("world.max_steps", w.max_steps > 0, || {
            "must be at least 1".into()
        });
        v.check(
            "world.agent_radius",
            2.0 * w.agent_radius
                < (w.x_bounds[1] - w.x_bounds[0]).min(w.y_bounds[1] - w.y_bounds[0]),
            || "an agent must fit inside the arena".into(),
        );
        let inside = |p: [f32; 2]| {
            p[0] >= w.x_bounds[0]
                && p[0] <= w.x_bounds[1]
                && p[1] >= w.y_bounds[0]
                && p[1] <= w.y_bounds[1]
        };
        v.check("world.fort_center", inside(w.fort_center), || {
            "must lie inside the arena (the wall counts)".into()
        });
        v.check("world.fort_radius", w.fort_radius > w.agent_radius * 0.5, || {
            "must exceed half the agent radius, or attackers pressed against the wall could never reach it".into()
        });

        let a = &self.actions;
        v.non_negative("actions.forward_thrust", a.forward_thrust);
        v.non_negative("actions.backward_thrust", a.backward_thrust);
        v.within(
            "actions.rotation_step",
            a.rotation_step,
            0.0,
            std::f32::consts::PI,
        );

        v.positive("tagging.range", self.tagging.range);
        v.within(
            "tagging.half_angle",
            self.tagging.half_angle,
            0.0,
            std::f32::consts::PI,
        );

        let s = &self.spawn;
        v.range_inside("spawn.attacker_x", s.attacker_x, w.x_bounds);
        v.range_inside("spawn.attacker_y", s.attacker_y, w.y_bounds);
        v.non_negative("spawn.defender_half_width", s.defender_half_width);
        v.check(
            "spawn.defender_slot",
            s.defender_slot.is_finite() && s.defender_slot >= 2.0 * w.agent_radius + s.min_gap,
            || {
                format!(
                    "must be at least an agent's diameter plus spawn.min_gap (got {})",
                    s.defender_slot
                )
            },
        );
        v.range_inside("spawn.defender_y", s.defender_y, w.y_bounds);
        v.non_negative("spawn.min_gap", s.min_gap);

        let t = &self.attackers;
        v.non_negative("attackers.forward_thrust", t.forward_thrust);
        v.within(
            "attackers.rotation_step",
            t.rotation_step,
            0.0,
            std::f32::consts::PI,
        );
        for (name, r) in [
            ("attackers.side_x", t.side_x),
            ("attackers.approach_x", t.approach_x),
            ("attackers.random_area_x", t.random_area_x),
        ] {
            v.ordered(name, r);
            v.check(
                name,
                r[0].abs() <= w.x_bounds[1].max(-w.x_bounds[0])
                    && r[1].abs() <= w.x_bounds[1].max(-w.x_bounds[0]),
                || "must lie inside the arena".into(),
            );
        }
        for (name, r) in [
            ("attackers.side_y", t.side_y),
            ("attackers.approach_y", t.approach_y),
            ("attackers.random_area_y", t.random_area_y),
        ] {
            v.range_inside(name, r, w.y_bounds);
        }
        v.check(
            "attackers.random_waypoints",
            t.random_waypoints as usize <= crate::attackers::MAX_WAYPOINTS,
            || {
                format!(
                    "must be at most {} (got {})",
                    crate::attackers::MAX_WAYPOINTS,
                    t.random_waypoints
                )
            },
        );
        v.positive("attackers.waypoint_radius", t.waypoint_radius);
        v.within(
            "attackers.turn_tolerance",
            t.turn_tolerance,
            0.0,
            std::f32::consts::PI,
        );
        v.probability_range("attackers.action_noise", t.action_noise);
        v.probability_range("attackers.random_action_noise", t.random_action_noise);
        v.non_negative("attackers.engage_range", t.engage_range);
        v.within(
            "attackers.engage_half_angle",
            t.engage_half_angle,
            0.0,
            std::f32::consts::PI,
        );
        v.probability_range("attackers.aim_skill", t.aim_skill);
        v.probability_range("attackers.tag_probability", t.tag_probability);
        v.probability_range("attackers.evade_probability", t.evade_probability);
        v.non_negative("attackers.evade_range", t.evade_range);
        v.within(
            "attackers.evade_half_angle",
            t.evade_half_angle,
            0.0,
            std::f32::consts::PI,
        );

        let r = &self.rewards;
        for (name, x) in [
            ("rewards.orientation", r.orientation),
            ("rewards.miss", r.miss),
            ("rewards.tagged", r.tagged),
            ("rewards.lose", r.lose),
            ("rewards.tag", r.tag),
            ("rewards.win", r.win),
        ] {
            v.non_negative(name, x);
        }
        v.positive(
            "observation.position_scale",
            self.observation.position_scale,
        );
        v.positive(
            "observation.velocity_scale",
            self.observation.velocity_scale,
        );
        v.positive(
            "concepts.position_max_distance",
            self.concepts.position_max_distance,
        );

        let q = &self.reality;
        v.within("reality.severity", q.severity, 0.0, MAX_SEVERITY);
        v.within("reality.speed_loss", q.speed_loss, 0.0, 0.45);
        v.within("reality.turn_rate_error", q.turn_rate_error, 0.0, 0.5);
        v.within("reality.actuation_noise", q.actuation_noise, 0.0, 0.5);
        v.within("reality.slip", q.slip, 0.0, 0.45);
        v.check("reality.action_latency", q.action_latency <= 5, || {
            "must be at most 5 steps (10 at severity 2)".into()
        });
        v.within(
            "reality.pose_noise_position",
            q.pose_noise_position,
            0.0,
            0.1,
        );
        v.within("reality.pose_noise_heading", q.pose_noise_heading, 0.0, 0.5);
        v.within(
            "reality.heading_offset",
            q.heading_offset,
            -std::f32::consts::PI,
            std::f32::consts::PI,
        );
        for k in 0..2 {
            v.within("reality.field_stretch", q.field_stretch[k], 0.5, 2.0);
        }
        v.positive("reality.drive_off_speed", q.drive_off_speed);
        v.finish()
    }
}

/// Lays `patch` over `base`: objects merge key by key, anything else replaces (the patch rule of
/// every config file: a game config here, a training config in `intervene-train`).
pub fn merge(base: &mut serde_json::Value, patch: serde_json::Value) {
    match (base, patch) {
        (serde_json::Value::Object(b), serde_json::Value::Object(p)) => {
            for (k, v) in p {
                match b.get_mut(&k) {
                    Some(slot) => merge(slot, v),
                    None => {
                        b.insert(k, v);
                    }
                }
            }
        }
        (slot, v) => *slot = v,
    }
}

/// Collects the first failed check.
#[derive(Default)]
struct Validator {
    error: Option<ConfigError>,
}

impl Validator {
    fn check(&mut self, field: &str, ok: bool, message: impl FnOnce() -> String) {
        if !ok && self.error.is_none() {
            self.error = Some(ConfigError {
                field: field.into(),
                message: message(),
            });
        }
    }
    fn positive(&mut self, field: &str, x: f32) {
        self.check(field, x.is_finite() && x > 0.0, || {
            format!("must be a finite number > 0 (got {x})")
        });
    }
    fn non_negative(&mut self, field: &str, x: f32) {
        self.check(field, x.is_finite() && x >= 0.0, || {
            format!("must be a finite number >= 0 (got {x})")
        });
    }
    fn within(&mut self, field: &str, x: f32, lo: f32, hi: f32) {
        self.check(field, x.is_finite() && x >= lo && x <= hi, || {
            format!("must lie in [{lo}, {hi}] (got {x})")
        });
    }
    fn ordered(&mut self, field: &str, r: [f32; 2]) {
        self.check(
            field,
            r[0].is_finite() && r[1].is_finite() && r[0] <= r[1],
            || {
                format!(
                    "must be [low, high] with low <= high (got [{}, {}])",
                    r[0], r[1]
                )
            },
        );
    }
    fn range_inside(&mut self, field: &str, r: [f32; 2], bounds: [f32; 2]) {
        self.ordered(field, r);
        self.check(field, r[0] >= bounds[0] && r[1] <= bounds[1], || {
            format!(
                "[{}, {}] must lie inside the arena's [{}, {}]",
                r[0], r[1], bounds[0], bounds[1]
            )
        });
    }
    fn probability_range(&mut self, field: &str, r: [f32; 2]) {
        self.ordered(field, r);
        self.check(field, r[0] >= 0.0 && r[1] <= 1.0, || {
            format!(
                "probabilities must lie in [0, 1] (got [{}, {}])",
                r[0], r[1]
            )
        });
    }
    fn finish(self) -> Result<(), ConfigError> {
        self.error.map_or(Ok(()), Err)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn built_in_profiles_are_valid() {
        for name in PROFILES {
            GameConfig::profile(name).unwrap().validate().unwrap();
        }
    }

    #[test]
    fn file_overrides_only_the_named_fields_of_its_profile() {
        let c =
            GameConfig::from_json_str(r#"{"profile": "real", "actions": {"rotation_step": 0.1}}"#)
                .unwrap();
        let mut expected = GameConfig::real();
        expected.actions.rotation_step = 0.1;
        assert_eq!(c, expected);
    }

    #[test]
    fn full_dump_round_trips() {
        let real = GameConfig::real();
        assert_eq!(
            GameConfig::from_json_str(&real.to_json_pretty()).unwrap(),
            real
        );
    }

    #[test]
    fn unknown_field_is_named() {
        let e = GameConfig::from_json_str(r#"{"world": {"dtt": 0.1}}"#).unwrap_err();
        assert_eq!(e.field, "world.dtt");
        assert!(e.message.contains("unknown field"), "{e}");
    }

    #[test]
    fn wrong_type_is_named() {
        let e = GameConfig::from_json_str(r#"{"tagging": {"range": "far"}}"#).unwrap_err();
        assert_eq!(e.field, "tagging.range");
    }

    #[test]
    fn out_of_range_values_are_named() {
        for (doc, field) in [
            (r#"{"world": {"dt": -0.1}}"#, "world.dt"),
            (r#"{"world": {"damping": 1.5}}"#, "world.damping"),
            (r#"{"world": {"max_steps": 0}}"#, "world.max_steps"),
            (r#"{"world": {"x_bounds": [1.0, -1.0]}}"#, "world.x_bounds"),
            (
                r#"{"spawn": {"attacker_y": [-0.9, -0.6]}}"#,
                "spawn.attacker_y",
            ),
            (
                r#"{"attackers": {"tag_probability": [0.2, 1.5]}}"#,
                "attackers.tag_probability",
            ),
            (r#"{"tagging": {"half_angle": 4.0}}"#, "tagging.half_angle"),
            (r#"{"rewards": {"win": -1.0}}"#, "rewards.win"),
            (
                r#"{"reality": {"action_latency": 99}}"#,
                "reality.action_latency",
            ),
            (r#"{"reality": {"severity": 2.5}}"#, "reality.severity"),
            (r#"{"reality": {"severity": -0.1}}"#, "reality.severity"),
            (
                r#"{"attackers": {"aim_skill": [0.5, 1.2]}}"#,
                "attackers.aim_skill",
            ),
            (
                r#"{"attackers": {"random_waypoints": 9}}"#,
                "attackers.random_waypoints",
            ),
            (
                r#"{"observation": {"frame": "polar"}}"#,
                "observation.frame",
            ),
        ] {
            let e = GameConfig::from_json_str(doc).unwrap_err();
            assert_eq!(e.field, field, "{doc}: {e}");
            assert!(e.to_string().contains(field));
        }
    }

    #[test]
    fn malformed_documents_are_refused() {
        assert!(GameConfig::from_json_str("{")
            .unwrap_err()
            .message
            .contains("not valid JSON"));
        assert!(GameConfig::from_json_str("[1]")
            .unwrap_err()
            .message
            .contains("object"));
        assert_eq!(
            GameConfig::from_json_str(r#"{"profile": 3}"#)
                .unwrap_err()
                .field,
            "profile"
        );
    }

    #[test]
    fn unknown_built_in_profile_is_refused() {
        assert_eq!(GameConfig::profile("mars").unwrap_err().field, "profile");
    }
}
