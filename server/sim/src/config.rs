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
use std::fmt;
use std::path::Path;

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

/// Scripted attackers (paper Section 5.1; routes and noise are this project's design, as no public
/// code exists: see `fortattack-reference.md` section 12).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AttackerConfig {
    /// `left` / `right`: |x| of the lane along the side wall, per attacker.
    pub lane_x: [f32; 2],
    /// y of the first lane waypoint (low on the side).
    pub lane_low_y: [f32; 2],
    /// y of the second lane waypoint (high on the side).
    pub lane_high_y: [f32; 2],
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
    /// The attacker drives forward once its bearing to the waypoint is below this, else turns.
    pub turn_tolerance: f32,
    /// Per-attacker probability of a uniformly random action each step, for `left` / `right`.
    pub action_noise: [f32; 2],
    /// Per-attacker probability of a uniformly random action each step, for `random`.
    pub random_action_noise: [f32; 2],
    /// Per-attacker probability of tagging, each step a defender is taggable.
    pub tag_probability: [f32; 2],
}

/// Reward magnitudes: R = -R_ori - R_miss - R_tagged - R_lose + R_tag + R_win (paper appendix B,
/// which gives no magnitudes). The outcome terms dominate: the shaping terms of a whole episode
/// add up to less than one outcome term.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RewardConfig {
    /// Per step, times |bearing to the Target| / pi, while the defender and its Target are alive.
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
}

/// Continuous concept scaling.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConceptConfig {
    /// Distance mapped to Position = +1 (Position = 2 d / this - 1, clamped to [-1, 1]); the
    /// default is the arena diagonal.
    pub position_max_distance: f32,
}

/// The `real` profile's shifts (game.md section 11). Zero / false in `sim`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RealityConfig {
    /// Standard deviation of the multiplicative noise on each step's thrust and rotation.
    pub actuation_noise: f32,
    /// Steps between choosing an action and its execution (0 = none); the first steps run `noop`.
    pub action_latency: u32,
    /// Standard deviation of the observed position (motion capture), map units.
    pub pose_noise_position: f32,
    /// Standard deviation of the observed heading, radians.
    pub pose_noise_heading: f32,
    /// Observed velocities are finite differences of observed poses instead of the true ones.
    pub velocity_from_poses: bool,
    /// Tagged agents drive off the arena to the nearest side wall, an obstacle while they do.
    pub tagged_drive_off: bool,
    /// Speed at which tagged agents drive off.
    pub drive_off_speed: f32,
}

/// A config that was refused: the field (dotted path) and why.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ConfigError {
    /// Dotted path of the offending field, such as `world.dt`; empty for the whole document.
    pub field: String,
    /// What is wrong with it.
    pub message: String,
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.field.is_empty() {
            write!(f, "invalid game config: {}", self.message)
        } else {
            write!(
                f,
                "invalid game config: field `{}`: {}",
                self.field, self.message
            )
        }
    }
}

impl std::error::Error for ConfigError {}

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
                attacker_x: [-1.0, 1.0],
                attacker_y: [-0.8, -0.64],
                defender_half_width: 0.06,
                defender_slot: 0.15,
                defender_y: [0.64, 0.75],
                min_gap: 0.01,
            },
            attackers: AttackerConfig {
                lane_x: [0.6, 0.85],
                lane_low_y: [-0.45, -0.15],
                lane_high_y: [0.15, 0.45],
                approach_x: [0.15, 0.4],
                approach_y: [0.55, 0.7],
                random_waypoints: 2,
                random_area_x: [-0.9, 0.9],
                random_area_y: [-0.6, 0.45],
                waypoint_radius: 0.12,
                turn_tolerance: 0.25,
                action_noise: [0.05, 0.15],
                random_action_noise: [0.2, 0.4],
                tag_probability: [0.2, 0.4],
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
            },
            concepts: ConceptConfig {
                position_max_distance: 2.561_25,
            },
            reality: RealityConfig {
                actuation_noise: 0.0,
                action_latency: 0,
                pose_noise_position: 0.0,
                pose_noise_heading: 0.0,
                velocity_from_poses: false,
                tagged_drive_off: false,
                drive_off_speed: 0.6,
            },
        }
    }

    /// The shifted stand-in for the paper's robots (game.md section 11): slower acceleration and
    /// turning, actuation noise, one step of latency, noisy poses with finite-difference
    /// velocities, and tagged agents that drive off as temporary obstacles. Never trained on.
    pub fn real() -> Self {
        let mut c = Self::sim();
        c.profile = "real".into();
        c.actions.forward_thrust = 2.2;
        c.actions.backward_thrust = 2.2;
        c.actions.rotation_step = 0.13;
        c.reality = RealityConfig {
            actuation_noise: 0.2,
            action_latency: 1,
            pose_noise_position: 0.01,
            pose_noise_heading: 0.03,
            velocity_from_poses: true,
            tagged_drive_off: true,
            drive_off_speed: 0.6,
        };
        c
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

    /// Reads and parses a JSON config file (see [`GameConfig::from_json_str`]).
    pub fn from_file(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError {
            field: String::new(),
            message: format!("cannot read {}: {e}", path.display()),
        })?;
        Self::from_json_str(&text)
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
        for (name, r) in [
            ("attackers.lane_x", t.lane_x),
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
            ("attackers.lane_low_y", t.lane_low_y),
            ("attackers.lane_high_y", t.lane_high_y),
            ("attackers.approach_y", t.approach_y),
            ("attackers.random_area_y", t.random_area_y),
        ] {
            v.range_inside(name, r, w.y_bounds);
        }
        v.positive("attackers.waypoint_radius", t.waypoint_radius);
        v.within(
            "attackers.turn_tolerance",
            t.turn_tolerance,
            0.0,
            std::f32::consts::PI,
        );
        v.probability_range("attackers.action_noise", t.action_noise);
        v.probability_range("attackers.random_action_noise", t.random_action_noise);
        v.probability_range("attackers.tag_probability", t.tag_probability);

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
        v.non_negative("reality.actuation_noise", q.actuation_noise);
        v.check("reality.action_latency", q.action_latency <= 10, || {
            "must be at most 10 steps".into()
        });
        v.non_negative("reality.pose_noise_position", q.pose_noise_position);
        v.non_negative("reality.pose_noise_heading", q.pose_noise_heading);
        v.positive("reality.drive_off_speed", q.drive_off_speed);
        v.finish()
    }
}

/// Lays `patch` over `base`: objects merge key by key, anything else replaces.
fn merge(base: &mut serde_json::Value, patch: serde_json::Value) {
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
