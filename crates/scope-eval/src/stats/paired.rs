//! Paired tests: the same episodes scored under two variants, compared difference by difference
//! (`a[i] − b[i]`).
//!
//! - [`paired_t_test`]: Student's t on the differences, df = n − 1 (`scipy.stats.ttest_rel`).
//! - [`wilcoxon_signed_rank`]: Wilcoxon's signed-rank test; zero differences are dropped
//!   (Wilcoxon's method, scipy's `zero_method="wilcox"`), tied |differences| share their average
//!   rank, the p-value is exact up to [`WILCOXON_EXACT_MAX`] non-zero differences (the null
//!   distribution of W+ over the 2ⁿ sign assignments of the observed ranks, enumerated by
//!   counting) and from the normal approximation with tie and continuity correction above.
//!
//! Both are two-tailed.

use super::{StatsError, TTest, check_finite, finish, mean_var};
use serde::{Deserialize, Serialize};
use statrs::distribution::{ContinuousCDF, Normal};

/// Up to this many non-zero differences the Wilcoxon p-value is exact; above, it comes from the
/// normal approximation.
pub const WILCOXON_EXACT_MAX: usize = 25;

/// The result of Wilcoxon's signed-rank test.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Wilcoxon {
    /// Pairs given.
    pub n: usize,
    /// Pairs with a non-zero difference: the ones ranked (zero differences are dropped).
    pub nonzero: usize,
    /// W+: the sum of the ranks of the positive differences (`a` above `b`).
    pub w_plus: f64,
    /// W−: the sum of the ranks of the negative differences.
    pub w_minus: f64,
    /// The two-tailed statistic min(W+, W−), as `scipy.stats.wilcoxon` reports it.
    pub statistic: f64,
    /// The z of the normal approximation (tie- and continuity-corrected, the sign of W+ minus
    /// its null mean); `None` when the p-value is exact.
    pub z: Option<f64>,
    /// Whether `p` is exact (at most [`WILCOXON_EXACT_MAX`] non-zero differences).
    pub exact: bool,
    /// Two-tailed p-value in [0, 1]; 1 when every difference is zero.
    pub p: f64,
}

/// The differences `a[i] − b[i]` after the checks every paired statistic makes.
pub(super) fn differences(
    what: &'static str,
    a: &[f64],
    b: &[f64],
) -> Result<Vec<f64>, StatsError> {
    if a.len() != b.len() {
        return Err(StatsError::UnequalLengths {
            what,
            a: a.len(),
            b: b.len(),
        });
    }
    if a.len() < 2 {
        return Err(StatsError::TooFewPairs {
            what,
            needed: 2,
            got: a.len(),
        });
    }
    check_finite(what, a)?;
    check_finite(what, b)?;
    let d: Vec<f64> = a.iter().zip(b).map(|(x, y)| x - y).collect();
    // Two finite values can still differ by more than f64 holds.
    check_finite(what, &d)?;
    Ok(d)
}

/// The paired two-tailed t-test: t = d̄ / (s_d / √n) over the differences d = a − b, df = n − 1
/// (`scipy.stats.ttest_rel(a, b)`).
///
/// Differences of zero variance have no standard error; the test takes its limit: when they
/// are all zero, t = 0 and p = 1; when they are one non-zero constant, t = ±∞ (the sign of the
/// difference) and p = 0.
///
/// # Errors
/// [`StatsError::UnequalLengths`] when `a` and `b` differ in length, [`StatsError::TooFewPairs`]
/// with fewer than 2 pairs, [`StatsError::NotFinite`] for NaN or ±∞ (or a difference that
/// overflows).
pub fn paired_t_test(a: &[f64], b: &[f64]) -> Result<TTest, StatsError> {
    let d = differences("paired t-test", a, b)?;
    let n = d.len() as f64;
    let (mean, var) = mean_var(&d);
    // All-equal differences have exactly zero variance, whatever rounding the sum of squares
    // would otherwise leave.
    let constant = d.iter().all(|x| *x == d[0]);
    let se = if constant { 0.0 } else { (var / n).sqrt() };
    Ok(finish(mean, se, n - 1.0))
}

/// Average ranks (1-based) of `xs`, ties sharing the mean of their positions; returned doubled
/// so they are integers (2 × rank = first + last position), with the size of each tie group.
fn doubled_ranks(xs: &[f64]) -> (Vec<usize>, Vec<usize>) {
    let mut order: Vec<usize> = (0..xs.len()).collect();
    order.sort_by(|&i, &j| xs[i].total_cmp(&xs[j]));
    let mut ranks = vec![0usize; xs.len()];
    let mut ties = Vec::new();
    let mut start = 0;
    while start < order.len() {
        let mut end = start;
        while end + 1 < order.len() && xs[order[end + 1]] == xs[order[start]] {
            end += 1;
        }
        // Positions start+1 ..= end+1 share (start + 1 + end + 1) / 2.
        let doubled = start + end + 2;
        for &i in &order[start..=end] {
            ranks[i] = doubled;
        }
        ties.push(end - start + 1);
        start = end + 1;
    }
    (ranks, ties)
}

/// Two-tailed exact p of W+ (doubled: `w2`) given the doubled ranks: the share of the 2ⁿ sign
/// assignments whose W+ is at least as far into either tail, 2 · min(P(W ≤ w), P(W ≥ w)).
fn exact_p(ranks: &[usize], w2: usize) -> f64 {
    let total: usize = ranks.iter().sum();
    // ways[s]: sign assignments whose doubled W+ is s (a subset-sum count; at most 2^25).
    let mut ways = vec![0u64; total + 1];
    ways[0] = 1;
    let mut reach = 0;
    for &r in ranks {
        for s in (0..=reach).rev() {
            ways[s + r] += ways[s];
        }
        reach += r;
    }
    let all = ways.iter().sum::<u64>() as f64;
    let w = w2.min(total);
    let below = ways[..=w].iter().sum::<u64>() as f64 / all;
    let above = ways[w..].iter().sum::<u64>() as f64 / all;
    (2.0 * below.min(above)).clamp(0.0, 1.0)
}

/// Wilcoxon's two-tailed signed-rank test on the differences d = a − b.
///
/// Zero differences are dropped before ranking (Wilcoxon's method; scipy's default
/// `zero_method="wilcox"`), tied |d| share their average rank. With at most
/// [`WILCOXON_EXACT_MAX`] non-zero differences the p-value is exact: the null distribution of
/// W+ over every sign assignment of the observed ranks is enumerated (by counting subset sums),
/// so it stays exact with ties — `scipy.stats.wilcoxon(a, b, method="exact")` without ties, and
/// `method=scipy.stats.PermutationMethod()` with them. Above that, p comes from the normal
/// approximation of W+ with mean n(n+1)/4, variance n(n+1)(2n+1)/24 − Σ(t³ − t)/48 over tie
/// groups of size t, and a continuity correction of ½ towards the mean
/// (`method="asymptotic"`, `correction=True`). When every difference is zero, W+ = W− = 0 and
/// p = 1 (scipy returns NaN there).
///
/// # Errors
/// [`StatsError::UnequalLengths`] when `a` and `b` differ in length, [`StatsError::TooFewPairs`]
/// with fewer than 2 pairs, [`StatsError::NotFinite`] for NaN or ±∞.
pub fn wilcoxon_signed_rank(a: &[f64], b: &[f64]) -> Result<Wilcoxon, StatsError> {
    let d = differences("Wilcoxon signed-rank test", a, b)?;
    let n = d.len();
    let nonzero: Vec<f64> = d.into_iter().filter(|x| *x != 0.0).collect();
    let m = nonzero.len();
    let magnitudes: Vec<f64> = nonzero.iter().map(|x| x.abs()).collect();
    let (ranks, ties) = doubled_ranks(&magnitudes);
    let w2: usize = ranks
        .iter()
        .zip(&nonzero)
        .filter(|(_, x)| **x > 0.0)
        .map(|(r, _)| *r)
        .sum();
    let total2: usize = ranks.iter().sum();
    let w_plus = w2 as f64 / 2.0;
    let w_minus = (total2 - w2) as f64 / 2.0;
    let mut out = Wilcoxon {
        n,
        nonzero: m,
        w_plus,
        w_minus,
        statistic: w_plus.min(w_minus),
        z: None,
        exact: true,
        p: 1.0,
    };
    if m == 0 {
        return Ok(out);
    }
    if m <= WILCOXON_EXACT_MAX {
        out.p = exact_p(&ranks, w2);
        return Ok(out);
    }
    let mf = m as f64;
    let mean = mf * (mf + 1.0) / 4.0;
    let tie_term: f64 = ties.iter().map(|&t| (t * t * t - t) as f64).sum::<f64>() / 48.0;
    let var = mf * (mf + 1.0) * (2.0 * mf + 1.0) / 24.0 - tie_term;
    let dev = w_plus - mean;
    // The continuity correction moves W+ half a unit towards the mean (never past it: W+ and
    // the mean are both multiples of ½, so a non-zero deviation is at least ½).
    let z = if dev == 0.0 {
        0.0
    } else {
        (dev - dev.signum() * 0.5) / var.sqrt()
    };
    out.exact = false;
    out.z = Some(z);
    out.p = match Normal::new(0.0, 1.0) {
        Ok(normal) => (2.0 * normal.sf(z.abs())).clamp(0.0, 1.0),
        // The standard normal always exists; keep a defined value anyway.
        Err(_) => 1.0,
    };
    Ok(out)
}
