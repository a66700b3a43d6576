//! Benchmarks: exid side by side with a reference on the same machine, in one run, as ratios.

pub mod bridge;
pub mod learners;
pub mod numerics;
pub mod pack;
pub mod reduce;
pub mod rules;
pub mod suite;

/// Median, minimum and maximum of a sample.
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct Summary {
    pub median: f64,
    pub min: f64,
    pub max: f64,
}

impl Summary {
    pub fn of(values: &[f64]) -> Summary {
        assert!(!values.is_empty(), "a summary needs at least one value");
        let mut sorted = values.to_vec();
        sorted.sort_by(f64::total_cmp);
        let n = sorted.len();
        let median = if n % 2 == 1 { sorted[n / 2] } else { (sorted[n / 2 - 1] + sorted[n / 2]) / 2.0 };
        Summary { median, min: sorted[0], max: sorted[n - 1] }
    }

    /// "1.23 [1.10, 1.40]": the median, then the range.
    pub fn show(&self, decimals: usize) -> String {
        format!("{:.*} [{:.*}, {:.*}]", decimals, self.median, decimals, self.min, decimals, self.max)
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn median_of_odd_and_even_samples() {
        let s = super::Summary::of(&[3.0, 1.0, 2.0]);
        assert_eq!((s.median, s.min, s.max), (2.0, 1.0, 3.0));
        assert_eq!(super::Summary::of(&[4.0, 1.0, 2.0, 3.0]).median, 2.5);
    }
}
