//! Statistics over seeds (METHOD.md §10: five seeds per configuration, unpaired two-tailed
//! t-test between methods).
//!
//! [`mean_std`] gives the mean and the sample standard deviation (n − 1) of a metric over seeds,
//! as the paper prints it (`70.1±1.9`). [`student_t_test`] is the paper's pooled-variance test;
//! [`welch_t_test`] drops the equal-variance assumption. Both are unpaired and two-tailed; their
//! p-values come from the Student's t distribution of `statrs`.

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
        /// Index of the offending value.
        index: usize,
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

/// The result of a two-sample t-test.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TTest {
    /// The t statistic (mean of `a` minus mean of `b`, over its standard error); ±∞ when both
    /// samples have zero variance and different means, 0 when they are identical constants.
    pub t: f64,
    /// Degrees of freedom (fractional for Welch).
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
        // Both samples are constant: identical means are indistinguishable (p = 1), different
        // ones are certainly different (p = 0).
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
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn close(a: f64, b: f64, tol: f64) {
        assert!((a - b).abs() <= tol, "{a} vs {b} (tol {tol})");
    }

    #[test]
    fn mean_std_of_known_values() {
        // 2, 4, 4, 4, 5, 5, 7, 9: mean 5, sum of squares 32, sample variance 32/7.
        let m = mean_std(&[2.0, 4.0, 4.0, 4.0, 5.0, 5.0, 7.0, 9.0]).unwrap();
        assert_eq!(m.n, 8);
        close(m.mean, 5.0, 1e-12);
        close(m.std, (32.0f64 / 7.0).sqrt(), 1e-12);
        let one = mean_std(&[3.5]).unwrap();
        assert_eq!((one.mean, one.std), (3.5, 0.0));
        assert_eq!(format!("{m}"), "5.0±2.1");
        assert!(matches!(mean_std(&[]), Err(StatsError::TooFew { .. })));
        assert!(matches!(
            mean_std(&[1.0, f64::NAN]),
            Err(StatsError::NotFinite { index: 1, .. })
        ));
    }

    #[test]
    fn scipy_example() {
        // scipy.stats.ttest_ind([1,2,3,4,5], [2,4,6,8,10]) → t = −1.8974, p = 0.0943 (df 8);
        // with equal_var=False: df = 6.25 / (0.0625 + 1) = 5.8824, p = 0.1075 (cross-checked by
        // Simpson integration of the t density).
        let a = [1.0, 2.0, 3.0, 4.0, 5.0];
        let b = [2.0, 4.0, 6.0, 8.0, 10.0];
        let s = student_t_test(&a, &b).unwrap();
        close(s.t, -1.897_366_6, 1e-6);
        close(s.df, 8.0, 0.0);
        close(s.p, 0.094_349_77, 1e-6);
        let w = welch_t_test(&a, &b).unwrap();
        close(w.t, -1.897_366_6, 1e-6);
        close(w.df, 5.882_352_9, 1e-6);
        close(w.p, 0.107_531_2, 1e-5);
    }

    #[test]
    fn wikipedia_welch_example_1() {
        // en.wikipedia.org "Welch's t-test", Examples, example 1 (equal sample sizes, unequal
        // variances): Student t = −2.46, ν = 28, p = 0.021; Welch t = −2.46, ν = 24.99,
        // p = 0.021. Four-digit values cross-checked by integrating the t density.
        let a1 = [
            27.5, 21.0, 19.0, 23.6, 17.0, 17.9, 16.9, 20.1, 21.9, 22.6, 23.1, 19.6, 19.0, 21.7,
            21.4,
        ];
        let a2 = [
            27.1, 22.0, 20.8, 23.4, 23.4, 23.5, 25.8, 22.0, 24.8, 20.2, 21.9, 22.1, 22.9, 20.5,
            24.4,
        ];
        let s = student_t_test(&a1, &a2).unwrap();
        close(s.t, -2.455_356, 1e-5);
        close(s.df, 28.0, 0.0);
        close(s.p, 0.020_544_5, 1e-5);
        let w = welch_t_test(&a1, &a2).unwrap();
        close(w.df, 24.988_53, 1e-4);
        close(w.p, 0.021_378_0, 1e-5);
    }

    #[test]
    fn degenerate_samples() {
        assert!(matches!(
            student_t_test(&[1.0], &[1.0, 2.0]),
            Err(StatsError::TooFew { got: 1, .. })
        ));
        assert!(matches!(
            welch_t_test(&[1.0, f64::INFINITY], &[1.0, 2.0]),
            Err(StatsError::NotFinite { .. })
        ));
        let same = student_t_test(&[2.0, 2.0, 2.0], &[2.0, 2.0]).unwrap();
        assert_eq!((same.t, same.p), (0.0, 1.0));
        let diff = welch_t_test(&[2.0, 2.0, 2.0], &[3.0, 3.0]).unwrap();
        assert_eq!(diff.p, 0.0);
        assert_eq!(diff.t, f64::NEG_INFINITY);
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        #[test]
        fn p_in_unit_interval_and_symmetric(
            a in proptest::collection::vec(-100.0f64..100.0, 2..8),
            b in proptest::collection::vec(-100.0f64..100.0, 2..8),
        ) {
            for test in [student_t_test, welch_t_test] {
                let ab = test(&a, &b).unwrap();
                let ba = test(&b, &a).unwrap();
                prop_assert!((0.0..=1.0).contains(&ab.p));
                prop_assert!((ab.p - ba.p).abs() < 1e-9);
                prop_assert!((ab.t + ba.t).abs() < 1e-9 || ab.t.is_infinite());
            }
            // Shifting both samples by the same amount changes nothing.
            let a2: Vec<f64> = a.iter().map(|x| x + 7.0).collect();
            let b2: Vec<f64> = b.iter().map(|x| x + 7.0).collect();
            let s1 = student_t_test(&a, &b).unwrap();
            let s2 = student_t_test(&a2, &b2).unwrap();
            prop_assert!((s1.p - s2.p).abs() < 1e-6);
        }
    }
}
