//! Enums named once. A fieldless enum derives strum's `VariantArray` (its variants, in order)
//! and `IntoStaticStr` (their names, from `#[strum(serialize_all = ...)]`, the same case as its
//! serde names), and [`named!`](crate::named) gives it [`Named`], a `FromStr` whose error lists
//! the names, and `Display`. No enum writes out its names, its list or its parser by hand.

/// An enum whose variants have command-line, config and wire names.
pub trait Named: Copy + 'static + strum::VariantArray + Into<&'static str> {
    /// What one value is called in messages, such as "strategy".
    const WHAT: &'static str;

    /// Every variant, in declaration order.
    fn all() -> &'static [Self] {
        Self::VARIANTS
    }

    /// The variant's name.
    fn name(self) -> &'static str {
        self.into()
    }

    /// Every name, as "a, b or c".
    fn expected() -> String {
        let names: Vec<&str> = Self::VARIANTS.iter().map(|v| v.name()).collect();
        match names.split_last() {
            Some((last, [])) => last.to_string(),
            Some((last, rest)) => format!("{} or {last}", rest.join(", ")),
            None => String::new(),
        }
    }

    /// The variant named `s`, or an error naming what was expected.
    fn parse_name(s: &str) -> Result<Self, String> {
        Self::VARIANTS
            .iter()
            .copied()
            .find(|v| v.name() == s)
            .ok_or_else(|| {
                format!(
                    "unknown {} `{s}` (expected {})",
                    Self::WHAT,
                    Self::expected()
                )
            })
    }
}

/// Implements [`Named`] (with `WHAT`), `FromStr` and `Display` for an enum that derives
/// `strum::VariantArray` and `strum::IntoStaticStr`.
#[macro_export]
macro_rules! named {
    ($ty:ty, $what:literal) => {
        impl $crate::Named for $ty {
            const WHAT: &'static str = $what;
        }
        impl ::std::str::FromStr for $ty {
            type Err = String;
            fn from_str(s: &str) -> Result<Self, String> {
                <$ty as $crate::Named>::parse_name(s)
            }
        }
        impl ::std::fmt::Display for $ty {
            fn fmt(&self, f: &mut ::std::fmt::Formatter<'_>) -> ::std::fmt::Result {
                f.write_str($crate::Named::name(*self))
            }
        }
    };
}

#[cfg(test)]
mod tests {
    use crate::{Concept, Named, ObservationFrame, OracleMode, Strategy};

    #[test]
    fn names_parse_back_and_errors_list_them() {
        for s in Strategy::all() {
            assert_eq!(s.name().parse::<Strategy>(), Ok(*s));
            assert_eq!(s.to_string(), s.name());
        }
        assert_eq!(
            "up".parse::<Strategy>(),
            Err("unknown strategy `up` (expected left, right or random)".into())
        );
        assert_eq!(
            "mood".parse::<Concept>().unwrap_err(),
            "unknown concept `mood` (expected range, strategy, target, orientation or position)"
        );
        assert_eq!(OracleMode::expected(), "corrective or overwrite");
        assert_eq!(ObservationFrame::World.name(), "world");
    }
}
