//! One corrective intervention, the unit that blame searches and replay applies: one defender's
//! concept group set to the truth wherever the model mispredicts it, over a window of steps. It
//! is the paper's corrective oracle (Section 6: a group is replaced only when its argmax is
//! wrong, or a continuous value is off by more than the tolerance) narrowed to one defender, one
//! group and a window.
//!
//! On the command line a correction is `DEFENDER:CONCEPT[.OPPONENT]:FROM-TO`, with the defender
//! and the opponent 0-based (as in the dashboard's protocol) and the steps inclusive: `1:range.0:14-21`
//! corrects defender 1's Range about opponent 0 from step 14 to step 21; `0:target:3-3` corrects
//! defender 0's Target at step 3 only.

use intervene_sim::{Concept, ConceptGroup, ConceptSchema, Named};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::ops::Range;
use std::str::FromStr;

/// One defender's concept group, corrected over `from_step..=to_step`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub struct Correction {
    /// The defender (0-based).
    pub defender: usize,
    /// The group's concept.
    pub concept: Concept,
    /// The opponent a per-opponent group is about (0-based); `None` for Strategy and Target.
    pub opponent: Option<usize>,
    /// First corrected step (the step the policy acts at, 0-based).
    pub from_step: u32,
    /// Last corrected step, inclusive.
    pub to_step: u32,
}

/// A correction that does not parse, or does not fit the model and game; names the field.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("correction `{input}`: {field}: {message}")]
pub struct CorrectionError {
    /// What was given.
    pub input: String,
    /// The part at fault: `defender`, `concept`, `opponent` or `steps`.
    pub field: &'static str,
    /// What is wrong with it.
    pub message: String,
}

impl Correction {
    /// Whether it is in force at `step`.
    pub fn active_at(&self, step: u32) -> bool {
        (self.from_step..=self.to_step).contains(&step)
    }

    /// In words, counting defenders and opponents from 1 as the dashboard's chips do (steps
    /// from 0, as the timeline does): `defender 1: orientation of opponent 2, steps 0-15`.
    pub fn describe(&self) -> String {
        let opp = self
            .opponent
            .map_or(String::new(), |j| format!(" of opponent {}", j + 1));
        let steps = if self.from_step == self.to_step {
            format!("step {}", self.from_step)
        } else {
            format!("steps {}-{}", self.from_step, self.to_step)
        };
        format!(
            "defender {}: {}{opp}, {steps}",
            self.defender + 1,
            self.concept
        )
    }

    /// Steps it covers.
    pub fn window(&self) -> u32 {
        self.to_step - self.from_step + 1
    }

    /// Its group in `schema`.
    pub fn group<'s>(&self, schema: &'s ConceptSchema) -> &'s ConceptGroup {
        schema
            .group(self.concept, self.opponent)
            .expect("a checked correction names a group of the schema")
    }

    /// Its nodes within one defender's row of `schema`.
    pub fn nodes(&self, schema: &ConceptSchema) -> Range<usize> {
        let g = self.group(schema);
        g.offset..g.offset + g.len
    }

    /// The group's name, such as `range.0` or `target` (the command line's spelling).
    pub fn group_key(&self) -> String {
        match self.opponent {
            Some(o) => format!("{}.{o}", self.concept.name()),
            None => self.concept.name().to_string(),
        }
    }

    /// Checks that it fits a model with `schema` playing `defenders` defenders: the group exists
    /// (per-opponent concepts need an opponent in range, the others take none), the defender
    /// exists, and the window is not empty.
    pub fn check(&self, schema: &ConceptSchema, defenders: usize) -> Result<(), CorrectionError> {
        let err = |field, message: String| CorrectionError {
            input: self.to_string(),
            field,
            message,
        };
        if self.defender >= defenders {
            return Err(err(
                "defender",
                format!(
                    "defender {} does not exist (0 to {})",
                    self.defender,
                    defenders - 1
                ),
            ));
        }
        if let Err(e) = schema.group(self.concept, self.opponent) {
            let field = if schema.concepts.contains(&self.concept) {
                "opponent"
            } else {
                "concept"
            };
            return Err(err(field, e.to_string()));
        }
        if self.from_step > self.to_step {
            return Err(err(
                "steps",
                format!("{} comes after {}", self.from_step, self.to_step),
            ));
        }
        Ok(())
    }
}

impl fmt::Display for Correction {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{}:{}:{}-{}",
            self.defender,
            self.group_key(),
            self.from_step,
            self.to_step
        )
    }
}

impl FromStr for Correction {
    type Err = CorrectionError;

    fn from_str(s: &str) -> Result<Self, CorrectionError> {
        let err = |field, message: String| CorrectionError {
            input: s.to_string(),
            field,
            message,
        };
        let parts: Vec<&str> = s.trim().split(':').collect();
        let [defender, group, steps] = parts[..] else {
            return Err(err(
                "steps",
                "expected DEFENDER:CONCEPT[.OPPONENT]:FROM-TO, such as 1:range.0:14-21".into(),
            ));
        };
        let defender = defender
            .parse()
            .map_err(|_| err("defender", format!("`{defender}` is not a defender index")))?;
        let (concept, opponent) = match group.split_once('.') {
            Some((c, o)) => (
                c,
                Some(
                    o.parse()
                        .map_err(|_| err("opponent", format!("`{o}` is not an opponent index")))?,
                ),
            ),
            None => (group, None),
        };
        let concept = Concept::parse_name(concept).map_err(|m| err("concept", m))?;
        let (from, to) = steps
            .split_once('-')
            .ok_or_else(|| err("steps", format!("`{steps}` is not FROM-TO")))?;
        let step = |x: &str| {
            x.parse::<u32>()
                .map_err(|_| err("steps", format!("`{x}` is not a step")))
        };
        let (from_step, to_step) = (step(from)?, step(to)?);
        if from_step > to_step {
            return Err(err("steps", format!("{from_step} comes after {to_step}")));
        }
        Ok(Self {
            defender,
            concept,
            opponent,
            from_step,
            to_step,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_correction_reads_in_words_counting_from_1() {
        let c: Correction = "0:orientation.1:0-15".parse().unwrap();
        assert_eq!(
            c.describe(),
            "defender 1: orientation of opponent 2, steps 0-15"
        );
        let t: Correction = "1:target:4-4".parse().unwrap();
        assert_eq!(t.describe(), "defender 2: target, step 4");
    }

    #[test]
    fn corrections_parse_print_and_check() {
        let c: Correction = "1:range.0:14-21".parse().unwrap();
        assert_eq!(
            c,
            Correction {
                defender: 1,
                concept: Concept::Range,
                opponent: Some(0),
                from_step: 14,
                to_step: 21
            }
        );
        assert_eq!(c.to_string(), "1:range.0:14-21");
        assert_eq!(c.window(), 8);
        assert!(c.active_at(14) && c.active_at(21) && !c.active_at(22) && !c.active_at(13));
        let t: Correction = "0:target:3-3".parse().unwrap();
        assert_eq!(t.opponent, None);
        let schema = ConceptSchema::hard(2);
        assert!(c.check(&schema, 2).is_ok());
        assert_eq!(
            c.nodes(&schema),
            c.group(&schema).offset..c.group(&schema).offset + 2
        );
        let field = |s: &str| s.parse::<Correction>().unwrap_err().field;
        assert_eq!(field("x:range.0:1-2"), "defender");
        assert_eq!(field("0:speed:1-2"), "concept");
        assert_eq!(field("0:range.x:1-2"), "opponent");
        assert_eq!(field("0:range.0:5-2"), "steps");
        assert_eq!(field("0:range.0:5"), "steps");
        assert_eq!(field("0:range.0"), "steps");
        let checked = |s: &str, defenders| {
            s.parse::<Correction>()
                .unwrap()
                .check(&schema, defenders)
                .unwrap_err()
                .field
        };
        assert_eq!(checked("2:range.0:1-2", 2), "defender");
        assert_eq!(checked("0:range.2:1-2", 2), "opponent");
        assert_eq!(checked("0:range:1-2", 2), "opponent");
        assert_eq!(checked("0:strategy.1:1-2", 2), "opponent");
        // Soft models have no Orientation.
        let soft = ConceptSchema::soft(2);
        let o: Correction = "0:orientation.0:1-2".parse().unwrap();
        assert_eq!(o.check(&soft, 2).unwrap_err().field, "concept");
    }
}
