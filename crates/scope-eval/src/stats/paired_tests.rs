//! The tests of the paired statistics: scipy values, degenerate differences, errors, and
//! properties (symmetry, p in [0, 1], shift invariance, the CI around the observed mean).

use super::*;
use proptest::prelude::*;

fn close(a: f64, b: f64, tol: f64) {
    assert!((a - b).abs() <= tol, "{a} vs {b} (tol {tol})");
}

/// Differences 1.1, 1.2, −0.9, 2.2, 0.3, 1.9, 1.4, −0.4: no ties, no zeros.
const A1: [f64; 8] = [12.1, 14.3, 11.0, 15.2, 13.8, 12.9, 16.0, 10.5];
const B1: [f64; 8] = [11.0, 13.1, 11.9, 13.0, 13.5, 11.0, 14.6, 10.9];

/// Differences 2, 0, −2, 3, 2, −2, 0, −2, 3, −1: two zeros and tied magnitudes.
const A2: [f64; 10] = [3.0, 5.0, 2.0, 7.0, 4.0, 4.0, 6.0, 1.0, 5.0, 2.0];
const B2: [f64; 10] = [1.0, 5.0, 4.0, 4.0, 2.0, 6.0, 6.0, 3.0, 2.0, 3.0];

/// 34 pairs, 31 non-zero differences with many ties: the normal approximation.
fn large() -> (Vec<f64>, Vec<f64>) {
    (0..34u32)
        .map(|i| (f64::from(i * 7 % 11), f64::from(i * 5 % 9)))
        .unzip()
}

#[test]
fn paired_t_matches_scipy() {
    // scipy.stats.ttest_rel(A1, B1) → t = 2.2025709851998245, p = 0.06348961582016037, df 7.
    let t = paired_t_test(&A1, &B1).unwrap();
    close(t.t, 2.202_570_985_199_824_5, 1e-12);
    close(t.df, 7.0, 0.0);
    close(t.p, 0.063_489_615_820_160_37, 1e-9);
    // scipy.stats.ttest_rel(B1, A1): the sign flips, p stays.
    let s = paired_t_test(&B1, &A1).unwrap();
    close(s.t, -t.t, 1e-12);
    close(s.p, t.p, 1e-15);
    // scipy.stats.ttest_rel(x, y) on large() → t = 1.524192394004162, p = 0.13698781232925167.
    let (x, y) = large();
    let t = paired_t_test(&x, &y).unwrap();
    close(t.t, 1.524_192_394_004_162, 1e-12);
    close(t.df, 33.0, 0.0);
    close(t.p, 0.136_987_812_329_251_67, 1e-9);
}

#[test]
fn paired_t_of_zero_variance_differences() {
    // All differences zero: nothing to tell apart.
    let same = paired_t_test(&[1.0, 2.0, 3.0], &[1.0, 2.0, 3.0]).unwrap();
    assert_eq!((same.t, same.df, same.p), (0.0, 2.0, 1.0));
    // One non-zero constant difference: the limit t = ±∞, p = 0.
    let up = paired_t_test(&[1.5, 2.5, 3.5], &[1.0, 2.0, 3.0]).unwrap();
    assert_eq!((up.t, up.p), (f64::INFINITY, 0.0));
    let down = paired_t_test(&[1.0, 2.0, 3.0], &[1.5, 2.5, 3.5]).unwrap();
    assert_eq!((down.t, down.p), (f64::NEG_INFINITY, 0.0));
}

#[test]
fn wilcoxon_exact_without_ties_matches_scipy() {
    // scipy.stats.wilcoxon(A1, B1, method="exact") → statistic 5.0, p = 0.078125. By hand: the
    // ranks of |d| are 4 5 3 8 1 7 6 2, W− = 3 + 2 = 5, W+ = 31; 10 of the 256 sign
    // assignments have W ≤ 5, p = 2 · 10/256.
    let w = wilcoxon_signed_rank(&A1, &B1).unwrap();
    assert_eq!((w.n, w.nonzero), (8, 8));
    assert_eq!((w.w_plus, w.w_minus, w.statistic), (31.0, 5.0, 5.0));
    assert!(w.exact && w.z.is_none());
    close(w.p, 0.078_125, 1e-15);
    let s = wilcoxon_signed_rank(&B1, &A1).unwrap();
    assert_eq!((s.w_plus, s.w_minus, s.statistic), (5.0, 31.0, 5.0));
    close(s.p, w.p, 1e-15);
}

#[test]
fn wilcoxon_with_zeros_and_ties_is_exact_over_the_observed_ranks() {
    // The two zeros are dropped (8 left); |d| = 2 2 3 2 2 2 3 1 → average ranks 4 4 7.5 4 4 4
    // 7.5 1, W+ = 4 + 7.5 + 4 + 7.5 = 23, W− = 13. Exact over the 2⁸ sign assignments:
    // scipy.stats.wilcoxon(A2, B2, method=scipy.stats.PermutationMethod()) → statistic 13.0,
    // p = 0.59375 (it enumerates all 2¹⁰ flips, since 1024 < its 9999 resamples).
    let w = wilcoxon_signed_rank(&A2, &B2).unwrap();
    assert_eq!((w.n, w.nonzero), (10, 8));
    assert_eq!((w.w_plus, w.w_minus, w.statistic), (23.0, 13.0, 13.0));
    assert!(w.exact);
    close(w.p, 0.593_75, 1e-15);
}

#[test]
fn wilcoxon_normal_approximation_matches_scipy() {
    // scipy.stats.wilcoxon(x, y, method="asymptotic", correction=True) on large() (default
    // zero_method="wilcox") → statistic 176.0, p = 0.15980871676783537,
    // zstatistic = −1.405715182453342 (scipy reports −|z|). By hand: 31 non-zero differences,
    // mean 248, tie groups 4 7 6 5 4 3 1 1, variance 2604 − 810/48 = 2587.125,
    // z = (320 − 248 − ½)/√2587.125.
    let (x, y) = large();
    let w = wilcoxon_signed_rank(&x, &y).unwrap();
    assert_eq!((w.n, w.nonzero), (34, 31));
    assert_eq!(w.statistic, 176.0);
    assert_eq!(w.w_plus + w.w_minus, 31.0 * 32.0 / 2.0);
    assert!(!w.exact);
    let z = w.z.unwrap();
    close(z.abs(), 1.405_715_182_453_342, 1e-12);
    // W+ = 320 is above its null mean 248, so z is positive.
    assert_eq!(w.w_plus, 320.0);
    assert!(z > 0.0);
    close(w.p, 0.159_808_716_767_835_37, 1e-9);
}

#[test]
fn wilcoxon_switches_to_the_approximation_above_the_exact_limit() {
    let n = WILCOXON_EXACT_MAX;
    let a: Vec<f64> = (1..=n + 1).map(|i| i as f64).collect();
    let zeros = vec![0.0; n + 1];
    let over = wilcoxon_signed_rank(&a, &zeros).unwrap();
    assert!(!over.exact);
    // 25 positive differences, exact: only the all-positive assignment has W+ = 325.
    let at = wilcoxon_signed_rank(&a[..n], &zeros[..n]).unwrap();
    assert!(at.exact);
    close(at.p, 2.0 / f64::from(1u32 << 25), 1e-18);
}

#[test]
fn wilcoxon_of_all_zero_differences() {
    let w = wilcoxon_signed_rank(&[1.0, 2.0, 3.0], &[1.0, 2.0, 3.0]).unwrap();
    assert_eq!((w.n, w.nonzero, w.statistic, w.p), (3, 0, 0.0, 1.0));
    // One non-zero difference among zeros: its sign is a coin flip, p = 1.
    let one = wilcoxon_signed_rank(&[1.0, 2.0, 4.0], &[1.0, 2.0, 3.0]).unwrap();
    assert_eq!((one.nonzero, one.w_plus, one.p), (1, 1.0, 1.0));
}

/// A paired statistic with its result dropped.
type Paired = fn(&[f64], &[f64]) -> Result<(), StatsError>;

#[test]
fn bad_inputs_name_the_count() {
    let tests: [(&str, Paired); 3] = [
        ("paired t-test", |a, b| paired_t_test(a, b).map(|_| ())),
        ("Wilcoxon signed-rank test", |a, b| {
            wilcoxon_signed_rank(a, b).map(|_| ())
        }),
        ("paired bootstrap", |a, b| {
            bootstrap_mean_diff_ci(a, b, 10, 0.95, 1).map(|_| ())
        }),
    ];
    for (what, test) in tests {
        let e = test(&[1.0], &[2.0]).unwrap_err();
        assert_eq!(
            e,
            StatsError::TooFewPairs {
                what,
                needed: 2,
                got: 1
            }
        );
        assert_eq!(
            e.to_string(),
            format!("{what} needs at least 2 pairs, got 1")
        );
        let e = test(&[1.0, 2.0, 3.0], &[2.0, 3.0]).unwrap_err();
        assert_eq!(e, StatsError::UnequalLengths { what, a: 3, b: 2 });
        assert!(e.to_string().contains("3 and 2"), "{e}");
        let e = test(&[1.0, 2.0], &[2.0, f64::NAN]).unwrap_err();
        assert_eq!(e, StatsError::NotFinite { what, index: 1 });
        // Finite values whose difference overflows.
        let e = test(&[f64::MAX, 0.0], &[-f64::MAX, 0.0]).unwrap_err();
        assert_eq!(e, StatsError::NotFinite { what, index: 0 });
    }
    for (resamples, level) in [(0, 0.95), (10, 0.0), (10, 1.0), (10, f64::NAN)] {
        let e = bootstrap_mean_diff_ci(&A1, &B1, resamples, level, 1).unwrap_err();
        assert!(matches!(e, StatsError::BadParameter { .. }), "{e}");
    }
}

#[test]
fn bootstrap_is_deterministic_and_close_to_scipy() {
    // d_i = ((37 i) mod 23) / 4 − 2 for i < 40, mean 0.7:
    // scipy.stats.bootstrap((d,), np.mean, method="percentile", n_resamples=10000) gives
    // [0.18, 1.21] (0.181–0.200 and 1.2125–1.219 over five numpy seeds).
    let d: Vec<f64> = (0..40u32)
        .map(|i| f64::from(i * 37 % 23) / 4.0 - 2.0)
        .collect();
    let zeros = vec![0.0; d.len()];
    let ci =
        bootstrap_mean_diff_ci(&d, &zeros, DEFAULT_RESAMPLES, CI_LEVEL, BOOTSTRAP_SEED).unwrap();
    close(ci.mean_diff, 0.7, 1e-12);
    close(ci.lo, 0.19, 0.04);
    close(ci.hi, 1.215, 0.04);
    assert_eq!(
        (ci.n, ci.resamples, ci.level, ci.seed),
        (40, DEFAULT_RESAMPLES, CI_LEVEL, BOOTSTRAP_SEED)
    );
    // The same seed gives the same interval; another seed moves it a little.
    let again =
        bootstrap_mean_diff_ci(&d, &zeros, DEFAULT_RESAMPLES, CI_LEVEL, BOOTSTRAP_SEED).unwrap();
    assert_eq!(again, ci);
    let other = bootstrap_mean_diff_ci(&d, &zeros, DEFAULT_RESAMPLES, CI_LEVEL, 7).unwrap();
    assert_ne!((other.lo, other.hi), (ci.lo, ci.hi));
    close(other.lo, ci.lo, 0.05);
    // A wider level gives a wider interval.
    let wide = bootstrap_mean_diff_ci(&d, &zeros, DEFAULT_RESAMPLES, 0.99, BOOTSTRAP_SEED).unwrap();
    assert!(wide.lo < ci.lo && wide.hi > ci.hi);
    // All-equal differences: an interval of width zero at them.
    let flat = bootstrap_mean_diff_ci(&[3.0, 4.0, 5.0], &[1.0, 2.0, 3.0], 100, 0.95, 1).unwrap();
    assert_eq!((flat.mean_diff, flat.lo, flat.hi), (2.0, 2.0, 2.0));
}

/// Pairs of quarter-integers, so differences and shifts are exact in f64.
fn pairs() -> impl Strategy<Value = (Vec<f64>, Vec<f64>)> {
    proptest::collection::vec((-400i32..400, -400i32..400), 2..40).prop_map(|v| {
        v.into_iter()
            .map(|(x, y)| (f64::from(x) / 4.0, f64::from(y) / 4.0))
            .unzip()
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]
    #[test]
    fn paired_tests_are_symmetric_bounded_and_shift_invariant(
        (a, b) in pairs(),
        shift in -50i32..50,
    ) {
        let t_ab = paired_t_test(&a, &b).unwrap();
        let t_ba = paired_t_test(&b, &a).unwrap();
        prop_assert!((0.0..=1.0).contains(&t_ab.p));
        prop_assert!((t_ab.p - t_ba.p).abs() < 1e-12);
        prop_assert!(t_ab.t == -t_ba.t);
        let w_ab = wilcoxon_signed_rank(&a, &b).unwrap();
        let w_ba = wilcoxon_signed_rank(&b, &a).unwrap();
        prop_assert!((0.0..=1.0).contains(&w_ab.p));
        prop_assert!((w_ab.p - w_ba.p).abs() < 1e-12);
        prop_assert_eq!((w_ab.w_plus, w_ab.w_minus), (w_ba.w_minus, w_ba.w_plus));
        prop_assert_eq!(w_ab.statistic, w_ba.statistic);
        if let (Some(z1), Some(z2)) = (w_ab.z, w_ba.z) {
            prop_assert!(z1 == -z2);
        }
        // Shifting both samples by one constant leaves every difference, so everything, as is.
        let c = f64::from(shift) / 4.0;
        let a2: Vec<f64> = a.iter().map(|x| x + c).collect();
        let b2: Vec<f64> = b.iter().map(|x| x + c).collect();
        prop_assert_eq!(paired_t_test(&a2, &b2).unwrap(), t_ab);
        prop_assert_eq!(wilcoxon_signed_rank(&a2, &b2).unwrap(), w_ab);
        prop_assert_eq!(
            bootstrap_mean_diff_ci(&a2, &b2, 200, 0.95, 3).unwrap(),
            bootstrap_mean_diff_ci(&a, &b, 200, 0.95, 3).unwrap()
        );
    }

    #[test]
    fn the_bootstrap_ci_holds_the_observed_mean_difference((a, b) in pairs(), seed in 0u64..1000) {
        let d: Vec<f64> = a.iter().zip(&b).map(|(x, y)| x - y).collect();
        // Non-degenerate: at least two distinct differences.
        prop_assume!(d.iter().any(|x| *x != d[0]));
        let ci = bootstrap_mean_diff_ci(&a, &b, 999, 0.95, seed).unwrap();
        prop_assert!(ci.lo <= ci.mean_diff && ci.mean_diff <= ci.hi, "{:?}", ci);
        prop_assert!(ci.lo < ci.hi);
        let lo = d.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = d.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        prop_assert!(lo <= ci.lo && ci.hi <= hi);
        // The swapped pairs give the mirrored interval (the same resampled indices).
        let back = bootstrap_mean_diff_ci(&b, &a, 999, 0.95, seed).unwrap();
        prop_assert!((back.lo + ci.hi).abs() < 1e-9 && (back.hi + ci.lo).abs() < 1e-9);
    }
}
