//! Statistics of Intervene's evaluations and of its reproduction study, in one leaf crate.
//!
//! - [`episodes`]: one checkpoint's episodes (Wilson intervals, Fisher, McNemar, the paired
//!   comparison of two arms on the same episodes) and Holm's correction;
//! - [`seeds`]: models compared with the training seed as the unit (Welch, permutation tests,
//!   stratified bootstrap intervals, probability of improvement, IQM, Brown-Forsythe, Gehan);
//! - [`special`]: the distribution tails behind their p-values.

pub mod episodes;
pub mod seeds;
pub mod special;

pub use episodes::{
    fisher_exact, holm, mcnemar_exact, mcnemar_paired, paired_arms, PairedArms, Proportion,
};
