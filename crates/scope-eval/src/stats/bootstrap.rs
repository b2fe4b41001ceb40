//! The paired percentile bootstrap of a mean difference: resample the pairs (with replacement,
//! keeping each pair together), take the mean of `a − b` of every resample, and read the CI off
//! the percentiles of those means. Deterministic for a seed (ChaCha8).

use super::StatsError;
use super::paired::differences;
use rand::{Rng as _, SeedableRng as _};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Bootstrap resamples `scope compare` draws by default (its `--resamples`).
pub const DEFAULT_RESAMPLES: usize = 10_000;

/// The seed of `scope compare`'s bootstrap: the same runs always give the same interval.
pub const BOOTSTRAP_SEED: u64 = 0x5C0_9E57;

/// The confidence level of `scope compare`'s intervals (95 %).
pub const CI_LEVEL: f64 = 0.95;

/// A bootstrap confidence interval of the mean difference `a − b`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct BootstrapCi {
    /// Pairs.
    pub n: usize,
    /// The observed mean of the differences.
    pub mean_diff: f64,
    /// Lower end: the (1 − level)/2 percentile of the resampled means.
    pub lo: f64,
    /// Upper end: the (1 + level)/2 percentile of the resampled means.
    pub hi: f64,
    /// Confidence level in (0, 1).
    pub level: f64,
    /// Resamples drawn.
    pub resamples: usize,
    /// The seed of the resampling.
    pub seed: u64,
}

/// The q-quantile of sorted values with linear interpolation between order statistics (numpy's
/// default, which `scipy.stats.bootstrap(method="percentile")` uses).
fn quantile(sorted: &[f64], q: f64) -> f64 {
    let h = (sorted.len() - 1) as f64 * q;
    let lo = h.floor() as usize;
    let hi = (lo + 1).min(sorted.len() - 1);
    sorted[lo] + (h - lo as f64) * (sorted[hi] - sorted[lo])
}

/// The paired percentile bootstrap CI of mean(a − b): `resamples` resamples of the n pairs with
/// replacement (indices drawn by a ChaCha8 generator seeded with `seed`, so the interval is the
/// same for the same inputs and seed), the mean difference of each, and their (1 − level)/2 and
/// (1 + level)/2 percentiles (linear interpolation). Differences that are all equal give the
/// interval [d, d].
///
/// # Errors
/// [`StatsError::UnequalLengths`] when `a` and `b` differ in length, [`StatsError::TooFewPairs`]
/// with fewer than 2 pairs, [`StatsError::NotFinite`] for NaN or ±∞,
/// [`StatsError::BadParameter`] for zero resamples or a level outside (0, 1).
pub fn bootstrap_mean_diff_ci(
    a: &[f64],
    b: &[f64],
    resamples: usize,
    level: f64,
    seed: u64,
) -> Result<BootstrapCi, StatsError> {
    const WHAT: &str = "paired bootstrap";
    let d = differences(WHAT, a, b)?;
    if resamples == 0 {
        return Err(StatsError::BadParameter {
            what: WHAT,
            name: "resamples",
            value: 0.0,
            domain: "1 or more",
        });
    }
    if !(level > 0.0 && level < 1.0) {
        return Err(StatsError::BadParameter {
            what: WHAT,
            name: "level",
            value: level,
            domain: "(0, 1)",
        });
    }
    let n = d.len();
    let mean_diff = d.iter().sum::<f64>() / n as f64;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut means: Vec<f64> = (0..resamples)
        .map(|_| (0..n).map(|_| d[rng.random_range(0..n)]).sum::<f64>() / n as f64)
        .collect();
    means.sort_by(f64::total_cmp);
    let tail = (1.0 - level) / 2.0;
    Ok(BootstrapCi {
        n,
        mean_diff,
        lo: quantile(&means, tail),
        hi: quantile(&means, 1.0 - tail),
        level,
        resamples,
        seed,
    })
}
