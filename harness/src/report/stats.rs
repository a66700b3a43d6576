//! Statistics for few-seed results (Agarwal et al. 2021, "Deep RL at the edge of the statistical
//! precipice"): the interquartile mean, stratified-bootstrap confidence intervals and
//! performance profiles, with the same conventions as their `rliable` library.

use rand::RngExt;

/// Interquartile mean: the mean of what remains after cutting ⌊n/4⌋ values from each end of the
/// sorted scores (scipy's `trim_mean(x, 0.25)`, as rliable computes it).
pub fn iqm(values: &[f64]) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    let cut = values.len() / 4;
    let kept = &sorted[cut..sorted.len() - cut];
    kept.iter().sum::<f64>() / kept.len() as f64
}

pub fn mean(values: &[f64]) -> f64 {
    values.iter().sum::<f64>() / values.len() as f64
}

/// The `q`-th quantile (0–1) with linear interpolation between order statistics (numpy's default).
pub fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let position = q * (sorted.len() - 1) as f64;
    let (low, high) = (position.floor() as usize, position.ceil() as usize);
    sorted[low] + (sorted[high] - sorted[low]) * (position - low as f64)
}

/// Percentile 95% interval of `statistic` over stratified bootstrap resamples: every replicate
/// redraws each task's runs with replacement (keeping its count), pools them and applies the
/// statistic. With one task this is the plain bootstrap over seeds.
pub fn bootstrap_ci(tasks: &[Vec<f64>], statistic: fn(&[f64]) -> f64, replicates: usize, seed: u64) -> (f64, f64) {
    let runs: usize = tasks.iter().map(Vec::len).sum();
    if runs == 0 || tasks.iter().any(Vec::is_empty) {
        return (f64::NAN, f64::NAN);
    }
    let mut rng = crate::seed::rng(seed, "report-bootstrap");
    let mut pooled = Vec::with_capacity(runs);
    let mut estimates = Vec::with_capacity(replicates);
    for _ in 0..replicates {
        pooled.clear();
        for task in tasks {
            for _ in 0..task.len() {
                pooled.push(task[rng.random_range(0..task.len())]);
            }
        }
        estimates.push(statistic(&pooled));
    }
    estimates.sort_by(f64::total_cmp);
    (quantile(&estimates, 0.025), quantile(&estimates, 0.975))
}

/// Percentile 95% interval of mean(a*) − mean(b*), a* and b* drawn with replacement from `a` and
/// `b` (keeping their sizes).
pub fn difference_ci(a: &[f64], b: &[f64], replicates: usize, seed: u64) -> (f64, f64) {
    if a.is_empty() || b.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let mut rng = crate::seed::rng(seed, "report-difference");
    let mut draw = |values: &[f64]| (0..values.len()).map(|_| values[rng.random_range(0..values.len())]).sum::<f64>() / values.len() as f64;
    let mut estimates: Vec<f64> = (0..replicates).map(|_| draw(a) - draw(b)).collect();
    estimates.sort_by(f64::total_cmp);
    (quantile(&estimates, 0.025), quantile(&estimates, 0.975))
}

/// Replicates of every bootstrap in reports (rliable's default is 2,000; more narrows the
/// Monte-Carlo error of the interval ends, at no real cost for these sizes).
pub const REPLICATES: usize = 5_000;

/// Performance profile: for each threshold τ, the fraction of runs scoring above τ, averaged over
/// tasks so that every task weighs the same (rliable's `run_score_distribution`).
pub fn profile(tasks: &[Vec<f64>], thresholds: &[f64]) -> Vec<f64> {
    thresholds
        .iter()
        .map(|&tau| {
            let fractions: Vec<f64> = tasks.iter().map(|runs| runs.iter().filter(|&&s| s > tau).count() as f64 / runs.len() as f64).collect();
            mean(&fractions)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn iqm_trims_a_quarter_from_each_end() {
        // n = 8: cut 2 each side -> mean of 3, 4, 5, 6.
        assert_eq!(iqm(&[8.0, 1.0, 3.0, 100.0, 4.0, 5.0, 6.0, -50.0]), 4.5);
        // n = 3: nothing is cut (⌊3/4⌋ = 0), as scipy.stats.trim_mean does.
        assert_eq!(iqm(&[1.0, 2.0, 9.0]), 4.0);
        // n = 5: cut 1 each side.
        assert_eq!(iqm(&[5.0, 1.0, 2.0, 3.0, 40.0]), 10.0 / 3.0);
    }

    #[test]
    fn quantiles_interpolate_like_numpy() {
        let sorted = [1.0, 2.0, 4.0, 8.0];
        assert_eq!(quantile(&sorted, 0.0), 1.0);
        assert_eq!(quantile(&sorted, 1.0), 8.0);
        assert!((quantile(&sorted, 0.5) - 3.0).abs() < 1e-12);
        assert!((quantile(&sorted, 0.025) - 1.075).abs() < 1e-12);
    }

    /// The exact bootstrap distribution of a small stratified sample, enumerated: every way of
    /// redrawing each task's runs. The Monte-Carlo interval must land on its quantiles.
    #[test]
    fn bootstrap_interval_matches_exact_enumeration() {
        let tasks = vec![vec![0.1, 0.5, 0.9, 0.2], vec![1.5, 0.7, 1.1]];
        let mut exact = Vec::new();
        let choices_a: Vec<Vec<usize>> = (0..4usize.pow(4)).map(|mut c| (0..4).map(|_| { let d = c % 4; c /= 4; d }).collect()).collect();
        let choices_b: Vec<Vec<usize>> = (0..3usize.pow(3)).map(|mut c| (0..3).map(|_| { let d = c % 3; c /= 3; d }).collect()).collect();
        for a in &choices_a {
            for b in &choices_b {
                let pooled: Vec<f64> = a.iter().map(|&i| tasks[0][i]).chain(b.iter().map(|&i| tasks[1][i])).collect();
                exact.push(iqm(&pooled));
            }
        }
        exact.sort_by(f64::total_cmp);
        let (exact_low, exact_high) = (quantile(&exact, 0.025), quantile(&exact, 0.975));
        let (low, high) = bootstrap_ci(&tasks, iqm, 200_000, 3);
        assert!((low - exact_low).abs() < 0.02 && (high - exact_high).abs() < 0.02, "bootstrap ({low}, {high}) vs exact ({exact_low}, {exact_high})");
        assert!(low < iqm(&[tasks[0].clone(), tasks[1].clone()].concat()) && high > low);
    }

    #[test]
    fn the_same_seed_gives_the_same_interval() {
        let tasks = vec![vec![3.0, 1.0, 4.0, 1.0, 5.0]];
        assert_eq!(bootstrap_ci(&tasks, mean, 1000, 9), bootstrap_ci(&tasks, mean, 1000, 9));
    }

    #[test]
    fn profiles_weigh_tasks_equally() {
        let tasks = vec![vec![0.0, 1.0], vec![0.5, 0.5, 0.5, 2.0]];
        // τ = 0.75: task 1 has 1/2 above, task 2 has 1/4 above -> 0.375.
        assert_eq!(profile(&tasks, &[0.75, -1.0, 5.0]), vec![0.375, 1.0, 0.0]);
    }

    /// Two samples whose every resample keeps them apart: the interval is that of the exact
    /// bootstrap, and it excludes 0.
    #[test]
    fn the_difference_interval_brackets_the_difference() {
        let a = [10.0, 12.0, 11.0, 13.0, 9.0];
        let b = [1.0, 2.0, 0.0, 3.0, 1.5];
        let (low, high) = difference_ci(&a, &b, 20_000, 4);
        let difference = mean(&a) - mean(&b);
        assert!(low < difference && difference < high, "{low} < {difference} < {high}");
        // Extremes: every a* ≥ 9 and every b* ≤ 3, so the difference is at least 6.
        assert!(low >= 6.0 && high <= 13.0);
        assert_eq!(difference_ci(&a, &b, 1000, 4), difference_ci(&a, &b, 1000, 4), "a seed fixes the interval");
        assert!(difference_ci(&a, &[], 1000, 4).0.is_nan());
    }

    /// Identical samples: the interval straddles 0 symmetrically enough to leave it unresolved.
    #[test]
    fn equal_samples_are_not_resolved() {
        let a = [3.0, 5.0, 4.0, 6.0, 2.0];
        let (low, high) = difference_ci(&a, &a, 5000, 1);
        assert!(low < 0.0 && high > 0.0);
    }
}
