//! Uncertainty of evaluation results: intervals for rates, paired tests for differences.
//!
//! Navigation results are per-episode outcomes (success 0/1, SPL in [0, 1]) on the same
//! episodes, so two agents are compared *paired*, episode by episode:
//!
//! - [`wilson`]: the Wilson score interval of a rate (SR, OS) from k successes in n
//!   episodes: `(p + z²/2n ± z sqrt(p(1-p)/n + z²/4n²)) / (1 + z²/n)`; unlike the normal
//!   interval it stays inside [0, 1] and keeps its coverage near 0 and 1.
//! - [`mcnemar`]: McNemar's test on paired successes. Only the discordant episodes count:
//!   b (A succeeds, B fails) and c (A fails, B succeeds); `z = (c - b) / sqrt(b + c)` and
//!   the exact two-sided p-value `min(1, 2 P(X <= min(b, c)))`, X ~ Binomial(b + c, 1/2).
//! - [`sign_test`]: the exact sign test on a paired continuous metric (SPL): episodes where
//!   B is higher against those where A is, ties dropped, the same binomial p-value.
//! - [`paired_bootstrap`]: the percentile interval of mean(B - A) over episodes resampled
//!   with replacement (the pairing is kept: each draw takes both agents' values of one
//!   episode), from a seeded ChaCha8 stream so the interval is reproducible.
//! - [`bootstrap_mean`]: the same percentile bootstrap for the mean of one agent's
//!   per-episode values (SPL, which has no closed-form interval like SR's Wilson one);
//!   `paired_bootstrap(a, b, r, s)` is exactly `bootstrap_mean(b - a, r, s)`.
//!
//! [`compare`] applies all of them to two agents' per-episode values.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// The normal quantile of a two-sided 95 % interval.
pub const Z95: f64 = 1.959_963_984_540_054;

/// A closed interval `[lo, hi]` around an estimate. Non-finite ends (no data) are written
/// to JSON as `"nan"` / `"inf"` strings ([`crate::record::non_finite`]), so they read back.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Interval {
    /// The point estimate.
    #[serde(with = "crate::record::non_finite")]
    pub estimate: f64,
    /// Lower end.
    #[serde(with = "crate::record::non_finite")]
    pub lo: f64,
    /// Upper end.
    #[serde(with = "crate::record::non_finite")]
    pub hi: f64,
}

impl Interval {
    /// The interval of no data: NaN estimate and ends.
    pub const NAN: Interval = Interval {
        estimate: f64::NAN,
        lo: f64::NAN,
        hi: f64::NAN,
    };

    /// Every value multiplied by `k` (e.g. 100 for a fraction in percent or points).
    pub fn scaled(&self, k: f64) -> Interval {
        Interval {
            estimate: k * self.estimate,
            lo: k * self.lo,
            hi: k * self.hi,
        }
    }

    /// Whether `v` lies in `[lo, hi]` (false when the ends are NaN).
    pub fn contains(&self, v: f64) -> bool {
        self.lo <= v && v <= self.hi
    }

    /// A rate in percent with its interval: `42.2 [39.2, 45.3]`.
    pub fn percent(&self) -> String {
        format!(
            "{:.1} [{:.1}, {:.1}]",
            100.0 * self.estimate,
            100.0 * self.lo,
            100.0 * self.hi
        )
    }

    /// A difference of rates in points with its interval: `+3.1 [+0.5, +5.8]`.
    pub fn points(&self) -> String {
        format!(
            "{:+.1} [{:+.1}, {:+.1}]",
            100.0 * self.estimate,
            100.0 * self.lo,
            100.0 * self.hi
        )
    }
}

/// A p-value for a table: 4 decimals, or scientific below 1e-4.
pub fn format_p(p: f64) -> String {
    if p < 1e-4 {
        format!("{p:.1e}")
    } else {
        format!("{p:.4}")
    }
}

/// The Wilson score interval of `successes` out of `n` at normal quantile `z`
/// ([`Z95`] for 95 %). `n = 0` gives NaN ends (no data, no rate).
pub fn wilson(successes: u64, n: u64, z: f64) -> Interval {
    if n == 0 {
        return Interval {
            estimate: f64::NAN,
            lo: f64::NAN,
            hi: f64::NAN,
        };
    }
    let n_f = n as f64;
    let p = successes as f64 / n_f;
    let z2 = z * z;
    let denom = 1.0 + z2 / n_f;
    let center = (p + z2 / (2.0 * n_f)) / denom;
    let half = z / denom * (p * (1.0 - p) / n_f + z2 / (4.0 * n_f * n_f)).sqrt();
    Interval {
        estimate: p,
        lo: (center - half).max(0.0),
        hi: (center + half).min(1.0),
    }
}

/// `ln C(n, k)`, summed term by term (exact enough for the counts of an evaluation).
fn ln_choose(n: u64, k: u64) -> f64 {
    let k = k.min(n - k);
    (0..k)
        .map(|i| ((n - i) as f64).ln() - ((i + 1) as f64).ln())
        .sum()
}

/// The exact two-sided binomial p-value of `k` or fewer (or as many or more) successes
/// out of `n` at probability 1/2: `min(1, 2 P(X <= min(k, n - k)))`; 1 for `n = 0`.
pub fn binomial_two_sided(k: u64, n: u64) -> f64 {
    if n == 0 {
        return 1.0;
    }
    let m = k.min(n - k);
    let ln_half_n = n as f64 * 0.5f64.ln();
    let tail: f64 = (0..=m).map(|i| (ln_choose(n, i) + ln_half_n).exp()).sum();
    (2.0 * tail).min(1.0)
}

/// McNemar's test on paired binary outcomes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct McNemar {
    /// Episodes A solves and B fails.
    pub a_only: u64,
    /// Episodes B solves and A fails.
    pub b_only: u64,
    /// `(b_only - a_only) / sqrt(a_only + b_only)`; 0 when no episode is discordant.
    pub z: f64,
    /// Exact two-sided p-value (binomial on the discordant episodes).
    pub p: f64,
}

/// McNemar's test of B against A on paired successes (`a[i]`, `b[i]` of episode i).
pub fn mcnemar(a: &[bool], b: &[bool]) -> McNemar {
    let a_only = a.iter().zip(b).filter(|(x, y)| **x && !**y).count() as u64;
    let b_only = a.iter().zip(b).filter(|(x, y)| !**x && **y).count() as u64;
    let n = a_only + b_only;
    McNemar {
        a_only,
        b_only,
        z: if n == 0 {
            0.0
        } else {
            (b_only as f64 - a_only as f64) / (n as f64).sqrt()
        },
        p: binomial_two_sided(a_only.min(b_only), n),
    }
}

/// The exact sign test of B against A on a paired metric.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SignTest {
    /// Episodes where A's value is higher.
    pub a_higher: u64,
    /// Episodes where B's value is higher.
    pub b_higher: u64,
    /// Episodes with equal values (not counted).
    pub ties: u64,
    /// Exact two-sided p-value.
    pub p: f64,
}

/// The sign test of B against A (`a[i]`, `b[i]` of episode i; ties dropped).
pub fn sign_test(a: &[f64], b: &[f64]) -> SignTest {
    let (mut a_higher, mut b_higher, mut ties) = (0u64, 0u64, 0u64);
    for (x, y) in a.iter().zip(b) {
        if y > x {
            b_higher += 1;
        } else if x > y {
            a_higher += 1;
        } else {
            ties += 1;
        }
    }
    SignTest {
        a_higher,
        b_higher,
        ties,
        p: binomial_two_sided(a_higher.min(b_higher), a_higher + b_higher),
    }
}

/// Bootstrap resamples of [`compare`] (and the default of `adanav compare`).
pub const BOOTSTRAP_RESAMPLES: usize = 10_000;

/// The 95 % percentile interval of `mean(b - a)` over `resamples` paired resamples of the
/// episodes, drawn from `seed`. The estimate is the observed mean difference. Identical to
/// [`bootstrap_mean`] of the differences `b[i] - a[i]` with the same arguments.
pub fn paired_bootstrap(a: &[f64], b: &[f64], resamples: usize, seed: u64) -> Interval {
    let d: Vec<f64> = a.iter().zip(b).map(|(x, y)| y - x).collect();
    bootstrap_mean(&d, resamples, seed)
}

/// The 95 % percentile bootstrap interval of the mean of `values`: `resamples` resamples of
/// `values.len()` draws with replacement from a ChaCha8 stream seeded with `seed` (the same
/// stream and draws as [`paired_bootstrap`]), each resample's mean sorted, and the ends
/// read at the 2.5 % and 97.5 % positions (`floor(q * resamples)`). The estimate is the
/// observed mean. Deterministic for a seed; NaN ends for no values or no resamples, and
/// NaN everywhere when a value is NaN.
pub fn bootstrap_mean(values: &[f64], resamples: usize, seed: u64) -> Interval {
    let n = values.len();
    if n == 0 || resamples == 0 {
        return Interval::NAN;
    }
    let estimate = values.iter().sum::<f64>() / n as f64;
    if estimate.is_nan() {
        return Interval::NAN;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut means: Vec<f64> = (0..resamples)
        .map(|_| (0..n).map(|_| values[rng.random_range(0..n)]).sum::<f64>() / n as f64)
        .collect();
    means.sort_by(f64::total_cmp);
    let at = |q: f64| means[((q * resamples as f64).floor() as usize).min(resamples - 1)];
    Interval {
        estimate,
        lo: at(0.025),
        hi: at(0.975),
    }
}

/// One agent's per-episode outcomes, in a fixed episode order.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Outcomes {
    /// Success (STOP within the success distance).
    pub success: Vec<bool>,
    /// Oracle success (ever within the success distance).
    pub oracle_success: Vec<bool>,
    /// SPL.
    pub spl: Vec<f64>,
}

impl Outcomes {
    /// Adds an episode: success and oracle success where their values exceed 0.5, SPL
    /// where finite (habitat gives NaN when the start is unreachable; it counts as 0).
    pub fn push(&mut self, m: &crate::EpisodeMetrics) {
        self.success.push(m.success > 0.5);
        self.oracle_success.push(m.oracle_success > 0.5);
        self.spl.push(if m.spl.is_finite() { m.spl } else { 0.0 });
    }

    /// Episodes.
    pub fn len(&self) -> usize {
        self.success.len()
    }

    /// Whether there are no episodes.
    pub fn is_empty(&self) -> bool {
        self.success.is_empty()
    }

    /// The 95 % Wilson interval of the success rate.
    pub fn sr(&self) -> Interval {
        rate(&self.success)
    }

    /// The 95 % Wilson interval of the oracle success rate.
    pub fn os(&self) -> Interval {
        rate(&self.oracle_success)
    }

    /// The 95 % percentile bootstrap interval of the mean SPL ([`bootstrap_mean`]).
    pub fn spl_interval(&self, resamples: usize, seed: u64) -> Interval {
        bootstrap_mean(&self.spl, resamples, seed)
    }
}

fn rate(v: &[bool]) -> Interval {
    wilson(v.iter().filter(|x| **x).count() as u64, v.len() as u64, Z95)
}

fn as_f64(v: &[bool]) -> Vec<f64> {
    v.iter().map(|&x| if x { 1.0 } else { 0.0 }).collect()
}

/// B against A on the same episodes: every interval and test of this module.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PairedComparison {
    /// Paired episodes.
    pub episodes: usize,
    /// SR of A and of B with their Wilson intervals.
    pub sr_a: Interval,
    /// SR of B.
    pub sr_b: Interval,
    /// OS of A.
    pub os_a: Interval,
    /// OS of B.
    pub os_b: Interval,
    /// SR(B) - SR(A), paired bootstrap interval.
    pub sr_diff: Interval,
    /// OS(B) - OS(A), paired bootstrap interval.
    pub os_diff: Interval,
    /// SPL(B) - SPL(A), paired bootstrap interval.
    pub spl_diff: Interval,
    /// McNemar on success.
    pub mcnemar: McNemar,
    /// Sign test on SPL.
    pub spl_sign: SignTest,
}

/// Compares B against A (the same episodes in the same order; the caller pairs them).
/// `seed` drives the bootstrap.
pub fn compare(a: &Outcomes, b: &Outcomes, resamples: usize, seed: u64) -> PairedComparison {
    PairedComparison {
        episodes: a.len().min(b.len()),
        sr_a: a.sr(),
        sr_b: b.sr(),
        os_a: a.os(),
        os_b: b.os(),
        sr_diff: paired_bootstrap(&as_f64(&a.success), &as_f64(&b.success), resamples, seed),
        os_diff: paired_bootstrap(
            &as_f64(&a.oracle_success),
            &as_f64(&b.oracle_success),
            resamples,
            seed.wrapping_add(1),
        ),
        spl_diff: paired_bootstrap(&a.spl, &b.spl, resamples, seed.wrapping_add(2)),
        mcnemar: mcnemar(&a.success, &b.success),
        spl_sign: sign_test(&a.spl, &b.spl),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wilson_matches_the_closed_form_worked_by_hand() {
        // k = 42, n = 100, z = 1.96: center (0.42 + 0.019208) / 1.038416 = 0.422973...,
        // half 1.96 / 1.038416 * sqrt(0.002436 + 0.00009604) = 0.0950...
        let i = wilson(42, 100, 1.96);
        let (n, p, z): (f64, f64, f64) = (100.0, 0.42, 1.96);
        let c = (p + z * z / (2.0 * n)) / (1.0 + z * z / n);
        let h = z / (1.0 + z * z / n) * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt();
        assert!((i.lo - (c - h)).abs() < 1e-12 && (i.hi - (c + h)).abs() < 1e-12);
        assert!(
            (i.lo - 0.3275).abs() < 1e-3 && (i.hi - 0.5183).abs() < 1e-3,
            "{i:?}"
        );
        // All or nothing stays inside [0, 1] with a non-empty interval.
        let all = wilson(10, 10, Z95);
        assert!((all.hi - 1.0).abs() < 1e-12);
        assert!(all.lo > 0.6 && all.lo < 0.75);
        let none = wilson(0, 10, Z95);
        assert_eq!(none.lo, 0.0);
        assert!((none.hi - (1.0 - all.lo)).abs() < 1e-12);
        assert!(wilson(0, 0, Z95).lo.is_nan());
    }

    #[test]
    fn binomial_p_values_are_the_exact_tail_sums() {
        // n = 10, k = 1: 2 * (1 + 10) / 1024.
        assert!((binomial_two_sided(1, 10) - 22.0 / 1024.0).abs() < 1e-12);
        // n = 5, k = 0: 2 / 32.
        assert!((binomial_two_sided(0, 5) - 2.0 / 32.0).abs() < 1e-12);
        // Symmetric, and a balanced split is p = 1.
        assert_eq!(binomial_two_sided(9, 10), binomial_two_sided(1, 10));
        assert_eq!(binomial_two_sided(5, 10), 1.0);
        assert_eq!(binomial_two_sided(0, 0), 1.0);
        // Large n against the normal approximation: 162 vs 37 of 199 (z = 8.86) is far
        // below 1e-10, and 112 vs 107 (z = -0.34) is about 0.79.
        assert!(binomial_two_sided(37, 199) < 1e-10);
        let p = binomial_two_sided(107, 219);
        assert!((p - 0.787).abs() < 0.01, "{p}");
    }

    #[test]
    fn mcnemar_counts_only_discordant_episodes() {
        let a = [true, true, false, false, true, false];
        let b = [true, false, true, true, true, true];
        let m = mcnemar(&a, &b);
        assert_eq!((m.a_only, m.b_only), (1, 3));
        assert!((m.z - 2.0 / 2.0).abs() < 1e-12);
        assert!((m.p - binomial_two_sided(1, 4)).abs() < 1e-12);
        assert!((m.p - 10.0 / 16.0).abs() < 1e-12);
        let same = mcnemar(&a, &a);
        assert_eq!((same.z, same.p), (0.0, 1.0));
    }

    #[test]
    fn sign_test_drops_ties() {
        let a = [0.5, 0.2, 0.0, 0.9, 0.3];
        let b = [0.6, 0.2, 0.1, 0.8, 0.4];
        let s = sign_test(&a, &b);
        assert_eq!((s.a_higher, s.b_higher, s.ties), (1, 3, 1));
        assert!((s.p - 10.0 / 16.0).abs() < 1e-12);
    }

    #[test]
    fn paired_bootstrap_is_seeded_centred_and_keeps_the_pairing() {
        // B = A + 0.1 on every episode: every resample's mean difference is exactly 0.1,
        // however noisy A is (an unpaired bootstrap would spread).
        let a: Vec<f64> = (0..200).map(|i| ((i * 37) % 100) as f64 / 100.0).collect();
        let b: Vec<f64> = a.iter().map(|x| x + 0.1).collect();
        let i = paired_bootstrap(&a, &b, 2000, 3);
        assert!((i.estimate - 0.1).abs() < 1e-12);
        assert!(
            (i.lo - 0.1).abs() < 1e-9 && (i.hi - 0.1).abs() < 1e-9,
            "{i:?}"
        );
        // A 0/1 difference: the interval brackets the estimate, is reproducible from the
        // seed, and has about the width of 2 * 1.96 * sd / sqrt(n).
        let a: Vec<f64> = (0..400).map(|i| (i % 2) as f64).collect();
        let b: Vec<f64> = (0..400).map(|i| ((i % 4) != 0) as u8 as f64).collect();
        let i1 = paired_bootstrap(&a, &b, 4000, 9);
        let i2 = paired_bootstrap(&a, &b, 4000, 9);
        assert_eq!(i1, i2);
        assert!(i1.lo < i1.estimate && i1.estimate < i1.hi);
        let d: Vec<f64> = a.iter().zip(&b).map(|(x, y)| y - x).collect();
        let m = d.iter().sum::<f64>() / 400.0;
        let sd = (d.iter().map(|x| (x - m).powi(2)).sum::<f64>() / 399.0).sqrt();
        let want = 2.0 * Z95 * sd / 20.0;
        let got = i1.hi - i1.lo;
        assert!(
            (got - want).abs() < 0.2 * want,
            "width {got} against {want}"
        );
    }

    #[test]
    fn bootstrap_of_a_constant_is_a_point() {
        // Every resample of a constant vector has the constant as its mean.
        for c in [0.0, 0.3, 0.8125, 1.0] {
            let v = vec![c; 37];
            let i = bootstrap_mean(&v, 500, 11);
            for x in [i.estimate, i.lo, i.hi] {
                assert!((x - c).abs() < 1e-12, "{c}: {i:?}");
            }
        }
        assert!(bootstrap_mean(&[], 100, 0).lo.is_nan());
        assert!(bootstrap_mean(&[1.0], 0, 0).hi.is_nan());
        assert!(bootstrap_mean(&[1.0, f64::NAN], 100, 0).estimate.is_nan());
    }

    #[test]
    fn bootstrap_of_a_rate_is_close_to_the_wilson_and_normal_intervals() {
        // 120 successes of 400. The bootstrap mean of a 0/1 vector is Binomial(400, 0.3) /
        // 400, whose 2.5 % / 97.5 % quantiles are near the normal interval
        // 0.3 +- 1.96 sqrt(0.3 * 0.7 / 400) = [0.2551, 0.3449]; Wilson (shrunk towards 1/2)
        // is [0.2572, 0.3466]. Tolerance 0.006 on each end: the Wilson-normal gap (<= 0.0022
        // here) + one lattice step of the resample mean (1/400 = 0.0025) + the Monte Carlo
        // error of a 2.5 % quantile from 10,000 resamples (sd about
        // sqrt(0.025 * 0.975 / 10^4) / density = 0.0016 / 2.55 = 0.0006).
        let v: Vec<f64> = (0..400).map(|i| (i % 10 < 3) as u8 as f64).collect();
        let b = bootstrap_mean(&v, BOOTSTRAP_RESAMPLES, 5);
        assert!((b.estimate - 0.3).abs() < 1e-12);
        let half = Z95 * (0.3f64 * 0.7 / 400.0).sqrt();
        let w = wilson(120, 400, Z95);
        for (lo, hi) in [(0.3 - half, 0.3 + half), (w.lo, w.hi)] {
            assert!(
                (b.lo - lo).abs() < 0.006 && (b.hi - hi).abs() < 0.006,
                "bootstrap {b:?} against [{lo}, {hi}]"
            );
        }
        // The ends are resample means: multiples of 1/400.
        assert!((b.lo * 400.0 - (b.lo * 400.0).round()).abs() < 1e-9);
    }

    #[test]
    fn bootstrap_is_deterministic_for_a_seed_and_matches_the_paired_one() {
        let v: Vec<f64> = (0..300).map(|i| ((i * 53) % 97) as f64 / 97.0).collect();
        let a = bootstrap_mean(&v, 2000, 42);
        assert_eq!(a, bootstrap_mean(&v, 2000, 42));
        assert_ne!(a, bootstrap_mean(&v, 2000, 43));
        assert!(a.lo < a.estimate && a.estimate < a.hi);
        // The paired bootstrap is the bootstrap of the differences, draw for draw.
        let w: Vec<f64> = v.iter().map(|x| (x * 7.0) % 1.0).collect();
        let d: Vec<f64> = v.iter().zip(&w).map(|(x, y)| y - x).collect();
        assert_eq!(
            paired_bootstrap(&v, &w, 2000, 8),
            bootstrap_mean(&d, 2000, 8)
        );
        let o = Outcomes {
            success: vec![true; 300],
            oracle_success: vec![true; 300],
            spl: v.clone(),
        };
        assert_eq!(o.spl_interval(2000, 42), a);
    }

    #[test]
    fn intervals_with_no_data_round_trip_through_json() {
        let text = serde_json::to_string(&Interval::NAN).unwrap();
        assert_eq!(text, r#"{"estimate":"nan","lo":"nan","hi":"nan"}"#);
        let back: Interval = serde_json::from_str(&text).unwrap();
        assert!(back.estimate.is_nan() && back.lo.is_nan() && back.hi.is_nan());
        let i = Interval {
            estimate: 0.5,
            lo: 0.25,
            hi: 0.75,
        };
        assert_eq!(
            serde_json::to_string(&i).unwrap(),
            r#"{"estimate":0.5,"lo":0.25,"hi":0.75}"#
        );
        assert_eq!(
            i.scaled(100.0),
            Interval {
                estimate: 50.0,
                lo: 25.0,
                hi: 75.0
            }
        );
        assert!(i.contains(0.25) && i.contains(0.75) && !i.contains(0.8));
        assert!(!Interval::NAN.contains(0.0));
    }
}
