//! The Wilson score interval for a success rate.

/// The two-sided 95% Wilson score interval of `successes` out of `n` trials, as fractions.
/// `n = 0` gives the uninformative `[0, 1]`.
pub fn wilson95(successes: u32, n: u32) -> (f64, f64) {
    wilson(successes, n, 1.959_963_984_540_054)
}

/// The Wilson score interval at normal quantile `z`.
pub fn wilson(successes: u32, n: u32, z: f64) -> (f64, f64) {
    if n == 0 {
        return (0.0, 1.0);
    }
    let n = f64::from(n);
    let p = f64::from(successes.min(n as u32)) / n;
    let z2 = z * z;
    let centre = (p + z2 / (2.0 * n)) / (1.0 + z2 / n);
    let half = z / (1.0 + z2 / n) * (p * (1.0 - p) / n + z2 / (4.0 * n * n)).sqrt();
    ((centre - half).max(0.0), (centre + half).min(1.0))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_published_values() {
        // 18 / 20: Wilson 95% [0.699, 0.972] (e.g. statsmodels proportion_confint method="wilson").
        let (lo, hi) = wilson95(18, 20);
        assert!((lo - 0.6990).abs() < 5e-4 && (hi - 0.9721).abs() < 5e-4, "{lo} {hi}");
        // 0 / 20: [0, 0.161]; 20 / 20: [0.839, 1].
        let (lo, hi) = wilson95(0, 20);
        assert!(lo == 0.0 && (hi - 0.1611).abs() < 5e-4, "{hi}");
        let (lo, hi) = wilson95(20, 20);
        assert!((lo - 0.8389).abs() < 5e-4 && (hi - 1.0).abs() < 1e-12, "{lo}");
        assert_eq!(wilson95(0, 0), (0.0, 1.0));
    }
}
