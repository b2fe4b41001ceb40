//! The tests of the unpaired statistics: scipy and Wikipedia values, degenerate samples, and
//! properties (p in [0, 1], symmetry, shift invariance).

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
        27.5, 21.0, 19.0, 23.6, 17.0, 17.9, 16.9, 20.1, 21.9, 22.6, 23.1, 19.6, 19.0, 21.7, 21.4,
    ];
    let a2 = [
        27.1, 22.0, 20.8, 23.4, 23.4, 23.5, 25.8, 22.0, 24.8, 20.2, 21.9, 22.1, 22.9, 20.5, 24.4,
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
