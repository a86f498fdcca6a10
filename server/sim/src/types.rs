//! The small shared vocabulary of the game: actions, attacker strategies, team sizes, outcomes.

use crate::named::Named;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// One agent's action for one step: the paper's egocentric set (Section 5.1), game.md section 2.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
#[repr(u8)]
pub enum Action {
    /// Do nothing (the body keeps coasting, damped).
    #[default]
    Noop = 0,
    /// Thrust along the heading.
    Forward = 1,
    /// Thrust against the heading.
    Backward = 2,
    /// Turn counter-clockwise by the rotation step.
    RotateLeft = 3,
    /// Turn clockwise by the rotation step.
    RotateRight = 4,
    /// Tag the nearest taggable opponent (a miss when there is none).
    Tag = 5,
}

impl Action {
    /// Number of actions (the width of a policy's action distribution).
    pub const COUNT: usize = 6;
    /// Every action, in index order.
    pub const ALL: [Action; 6] = [
        Action::Noop,
        Action::Forward,
        Action::Backward,
        Action::RotateLeft,
        Action::RotateRight,
        Action::Tag,
    ];

    /// The action with index `i` (`i < COUNT`).
    pub fn from_index(i: usize) -> Self {
        Self::ALL[i]
    }

    /// Index of the action in [`Action::ALL`].
    pub fn index(self) -> usize {
        self as usize
    }

    /// The action's wire and display name.
    pub fn name(self) -> &'static str {
        [
            "noop",
            "forward",
            "backward",
            "rotate_left",
            "rotate_right",
            "tag",
        ][self as usize]
    }
}

/// The attacking team's strategy, sampled per episode (paper Section 5.1).
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[derive(strum::VariantArray, strum::IntoStaticStr)]
#[strum(serialize_all = "snake_case")]
pub enum Strategy {
    /// Sweep along the left side (x < 0) towards the fort.
    Left = 0,
    /// Sweep along the right side (x > 0) towards the fort.
    Right = 1,
    /// Individually random routes and many random actions.
    Random = 2,
}

impl Strategy {
    /// Index in `Strategy::all()` (the Strategy concept's node).
    pub fn index(self) -> usize {
        self as usize
    }
}

crate::named!(Strategy, "strategy");

/// How the attackers' strategy is chosen at each reset.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum StrategyChoice {
    /// Uniformly from left, right, random (the paper's training distribution).
    #[default]
    Sampled,
    /// Always this one.
    Fixed(Strategy),
}

impl StrategyChoice {
    /// Every choice: `sampled`, then each strategy fixed.
    pub fn all() -> impl Iterator<Item = StrategyChoice> {
        std::iter::once(Self::Sampled).chain(Strategy::all().iter().copied().map(Self::Fixed))
    }
}

impl FromStr for StrategyChoice {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        if s == "sampled" {
            Ok(Self::Sampled)
        } else {
            s.parse()
                .map(Self::Fixed)
                .map_err(|e| format!("{e}, or sampled"))
        }
    }
}

impl fmt::Display for StrategyChoice {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Sampled => f.write_str("sampled"),
            Self::Fixed(s) => s.fmt(f),
        }
    }
}

/// Team sizes, written `2v2` (defenders first). Unequal sizes are allowed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct Teams {
    /// Number of defenders (the learning team).
    pub defenders: usize,
    /// Number of attackers (scripted).
    pub attackers: usize,
}

impl Teams {
    /// The most agents per team this simulator accepts.
    pub const MAX_PER_TEAM: usize = 16;

    /// `n` versus `n`.
    pub fn equal(n: usize) -> Self {
        Self {
            defenders: n,
            attackers: n,
        }
    }

    /// All agents.
    pub fn total(self) -> usize {
        self.defenders + self.attackers
    }

    /// Floats in one defender's observation: [`crate::OBS_PER_AGENT`] per agent.
    pub fn obs_len(self) -> usize {
        crate::OBS_PER_AGENT * self.total()
    }
}

impl FromStr for Teams {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || {
            format!(
                "team sizes `{s}` should look like 2v2 (defenders v attackers, each 1 to {})",
                Teams::MAX_PER_TEAM
            )
        };
        let (d, a) = s.split_once('v').ok_or_else(bad)?;
        let d: usize = d.trim().parse().map_err(|_| bad())?;
        let a: usize = a.trim().parse().map_err(|_| bad())?;
        if d == 0 || a == 0 || d > Teams::MAX_PER_TEAM || a > Teams::MAX_PER_TEAM {
            return Err(bad());
        }
        Ok(Teams {
            defenders: d,
            attackers: a,
        })
    }
}

impl fmt::Display for Teams {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}v{}", self.defenders, self.attackers)
    }
}

/// Why an episode ended (game.md section 3).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    /// An alive attacker's centre entered the fort: attackers win.
    FortReached,
    /// Every attacker was tagged: defenders win.
    AllTagged,
    /// The step limit was reached: defenders win.
    TimeLimit,
}

impl Outcome {
    /// Whether the defenders won.
    pub fn defenders_win(self) -> bool {
        !matches!(self, Outcome::FortReached)
    }

    /// Display name.
    pub fn name(self) -> &'static str {
        match self {
            Outcome::FortReached => "fort_reached",
            Outcome::AllTagged => "all_tagged",
            Outcome::TimeLimit => "time_limit",
        }
    }
}

/// What an agent's tag did this step.
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum TagEvent {
    /// The agent did not tag.
    #[default]
    None,
    /// The agent tagged and nobody was taggable.
    Miss,
    /// The agent tagged the opponent with this agent index.
    Hit(usize),
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn teams_parse_and_refuse() {
        assert_eq!("3v3".parse::<Teams>().unwrap(), Teams::equal(3));
        assert_eq!(
            "2v5".parse::<Teams>().unwrap(),
            Teams {
                defenders: 2,
                attackers: 5
            }
        );
        for bad in ["", "3", "0v2", "2v0", "av2", "2v99"] {
            assert!(bad.parse::<Teams>().is_err(), "{bad}");
        }
    }

    #[test]
    fn strategy_choice_parses() {
        assert_eq!(
            "sampled".parse::<StrategyChoice>().unwrap(),
            StrategyChoice::Sampled
        );
        assert_eq!(
            "left".parse::<StrategyChoice>().unwrap(),
            StrategyChoice::Fixed(Strategy::Left)
        );
        assert!("up".parse::<StrategyChoice>().is_err());
    }
}
