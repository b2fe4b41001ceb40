//! Statistics over seeds and over paired episodes (METHOD.md §10: five seeds per
//! configuration).
//!
//! [`mean_std`] gives the mean and the sample standard deviation (n − 1) of a metric over seeds,
//! as the paper prints it (`70.1±1.9`). [`student_t_test`] is the paper's pooled-variance test;
//! [`welch_t_test`] drops the equal-variance assumption. Both are unpaired and two-tailed; their
//! p-values come from the Student's t distribution of `statrs`.
//!
//! Runs of different seeds share houses, so their numbers are not independent samples; the
//! paired statistics compare two variants on the same episodes instead, difference by
//! difference: [`paired_t_test`], [`wilcoxon_signed_rank`] (exact up to
//! [`WILCOXON_EXACT_MAX`] non-zero differences) and [`bootstrap_mean_diff_ci`], the paired
//! percentile bootstrap CI of the mean difference (deterministic for a seed;
//! [`DEFAULT_RESAMPLES`], [`BOOTSTRAP_SEED`] and [`CI_LEVEL`] are `scope compare`'s settings).

mod bootstrap;
mod paired;

pub use bootstrap::{
    BOOTSTRAP_SEED, BootstrapCi, CI_LEVEL, DEFAULT_RESAMPLES, bootstrap_mean_diff_ci,
};
pub use paired::{WILCOXON_EXACT_MAX, Wilcoxon, paired_t_test, wilcoxon_signed_rank};

use serde::{Deserialize, Serialize};
use statrs::distribution::{ContinuousCDF, StudentsT};

/// Errors of the statistics.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum StatsError {
    /// A sample is too small for the statistic.
    #[error("{what} needs at least {needed} values per sample, got {got}")]
    TooFew {
        /// The statistic.
        what: &'static str,
        /// Values needed.
        needed: usize,
        /// Values given.
        got: usize,
    },
    /// A value is NaN or infinite.
    #[error("{what}: value {index} is not finite")]
    NotFinite {
        /// The statistic.
        what: &'static str,
        /// Index of the offending value (for a paired statistic: of the pair).
        index: usize,
    },
    /// A paired statistic was given too few pairs.
    #[error("{what} needs at least {needed} pairs, got {got}")]
    TooFewPairs {
        /// The statistic.
        what: &'static str,
        /// Pairs needed.
        needed: usize,
        /// Pairs given.
        got: usize,
    },
    /// A paired statistic was given samples of different lengths.
    #[error("{what} needs paired samples of equal length, got {a} and {b} values")]
    UnequalLengths {
        /// The statistic.
        what: &'static str,
        /// Values of the first sample.
        a: usize,
        /// Values of the second sample.
        b: usize,
    },
    /// A parameter of the statistic is outside its domain.
    #[error("{what}: {name} = {value} is outside {domain}")]
    BadParameter {
        /// The statistic.
        what: &'static str,
        /// The parameter.
        name: &'static str,
        /// Its value.
        value: f64,
        /// Where it must lie.
        domain: &'static str,
    },
}

/// Mean and sample standard deviation of a metric over seeds.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct MeanStd {
    /// Number of values.
    pub n: usize,
    /// Arithmetic mean (unit of the metric).
    pub mean: f64,
    /// Sample standard deviation (divisor n − 1); 0 for a single value.
    pub std: f64,
}

impl std::fmt::Display for MeanStd {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:.1}±{:.1}", self.mean, self.std)
    }
}

/// The result of a two-sample t-test, unpaired or paired.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TTest {
    /// The t statistic (mean of `a` minus mean of `b`, over its standard error); ±∞ when both
    /// samples have zero variance and different means, 0 when they are identical constants.
    /// For [`paired_t_test`]: the mean difference over its standard error, ±∞ for one non-zero
    /// constant difference, 0 when every difference is zero.
    pub t: f64,
    /// Degrees of freedom (fractional for Welch; pairs − 1 when paired).
    pub df: f64,
    /// Two-tailed p-value in [0, 1].
    pub p: f64,
}

fn check_finite(what: &'static str, xs: &[f64]) -> Result<(), StatsError> {
    match xs.iter().position(|x| !x.is_finite()) {
        Some(index) => Err(StatsError::NotFinite { what, index }),
        None => Ok(()),
    }
}

fn mean_var(xs: &[f64]) -> (f64, f64) {
    let n = xs.len() as f64;
    let mean = xs.iter().sum::<f64>() / n;
    if xs.len() < 2 {
        return (mean, 0.0);
    }
    let ss: f64 = xs.iter().map(|x| (x - mean) * (x - mean)).sum();
    (mean, ss / (n - 1.0))
}

/// Mean and sample standard deviation of `xs`.
///
/// # Errors
/// [`StatsError::TooFew`] for an empty slice, [`StatsError::NotFinite`] for NaN or ±∞.
pub fn mean_std(xs: &[f64]) -> Result<MeanStd, StatsError> {
    if xs.is_empty() {
        return Err(StatsError::TooFew {
            what: "mean ± std",
            needed: 1,
            got: 0,
        });
    }
    check_finite("mean ± std", xs)?;
    let (mean, var) = mean_var(xs);
    Ok(MeanStd {
        n: xs.len(),
        mean,
        std: var.sqrt(),
    })
}

fn inputs(what: &'static str, a: &[f64], b: &[f64]) -> Result<(), StatsError> {
    let got = a.len().min(b.len());
    if got < 2 {
        return Err(StatsError::TooFew {
            what,
            needed: 2,
            got,
        });
    }
    check_finite(what, a)?;
    check_finite(what, b)
}

/// t, df → the test, with the degenerate zero-standard-error case handled as its limit.
fn finish(diff: f64, se: f64, df: f64) -> TTest {
    if se <= 0.0 || !se.is_finite() {
        // Both samples (or, paired, the differences) are constant: identical means are
        // indistinguishable (p = 1), different ones are certainly different (p = 0).
        return if diff == 0.0 {
            TTest { t: 0.0, df, p: 1.0 }
        } else {
            TTest {
                t: diff.signum() * f64::INFINITY,
                df,
                p: 0.0,
            }
        };
    }
    let t = diff / se;
    let p = match StudentsT::new(0.0, 1.0, df) {
        Ok(dist) => (2.0 * dist.sf(t.abs())).clamp(0.0, 1.0),
        // df > 0 always holds here (n ≥ 2 per sample, se > 0); keep a defined value anyway.
        Err(_) => 1.0,
    };
    TTest { t, df, p }
}

/// Student's unpaired two-tailed t-test with pooled variance (the paper's test):
/// t = (ā − b̄) / √(s_p² (1/n_a + 1/n_b)), df = n_a + n_b − 2.
///
/// # Errors
/// [`StatsError::TooFew`] when a sample has fewer than 2 values, [`StatsError::NotFinite`].
pub fn student_t_test(a: &[f64], b: &[f64]) -> Result<TTest, StatsError> {
    inputs("Student's t-test", a, b)?;
    let (ma, va) = mean_var(a);
    let (mb, vb) = mean_var(b);
    let (na, nb) = (a.len() as f64, b.len() as f64);
    let df = na + nb - 2.0;
    let pooled = ((na - 1.0) * va + (nb - 1.0) * vb) / df;
    let se = (pooled * (1.0 / na + 1.0 / nb)).sqrt();
    Ok(finish(ma - mb, se, df))
}

/// Welch's unpaired two-tailed t-test (unequal variances):
/// t = (ā − b̄) / √(s_a²/n_a + s_b²/n_b), df by Welch–Satterthwaite.
///
/// # Errors
/// [`StatsError::TooFew`] when a sample has fewer than 2 values, [`StatsError::NotFinite`].
pub fn welch_t_test(a: &[f64], b: &[f64]) -> Result<TTest, StatsError> {
    inputs("Welch's t-test", a, b)?;
    let (ma, va) = mean_var(a);
    let (mb, vb) = mean_var(b);
    let (na, nb) = (a.len() as f64, b.len() as f64);
    let (qa, qb) = (va / na, vb / nb);
    let se2 = qa + qb;
    let denom = qa * qa / (na - 1.0) + qb * qb / (nb - 1.0);
    let df = if denom > 0.0 {
        se2 * se2 / denom
    } else {
        na + nb - 2.0
    };
    Ok(finish(ma - mb, se2.sqrt(), df))
}

#[cfg(test)]
mod paired_tests;
#[cfg(test)]
mod tests;
