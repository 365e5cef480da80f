//! The statistics LeRobot keeps per episode (`meta/episodes`) and for the dataset
//! (`meta/stats.json`), computed the way LeRobot 0.4 computes them: min, max, mean, population
//! std and count per value of the last axis; the 1, 10, 50, 90 and 99 % quantiles from a
//! 5000-bin histogram spanning `[min - 1e-10, max + 1e-10]`; images from a sample of frames
//! (`sample_indices`), per channel in `[0, 1]` with shape `[3, 1, 1]`; episodes merged with
//! count-weighted means, the parallel-variance rule and count-weighted quantiles.
//!
//! One deviation, on purpose: LeRobot 0.4.4 squares `uint8` pixels without widening them, so
//! the variance of an image feature wraps around and its std comes out near 0; here the std of
//! an image feature is the true std of its pixels.

use serde_json::{Value, json};

/// The quantiles LeRobot records, and their keys.
pub const QUANTILES: [(f64, &str); 5] = [(0.01, "q01"), (0.10, "q10"), (0.50, "q50"), (0.90, "q90"), (0.99, "q99")];
const BINS: usize = 5000;

/// One feature's statistics.
#[derive(Clone, Debug, PartialEq)]
pub struct FeatureStats {
    /// Shape of each statistic (`[d]`, `[1]` for scalars, `[3, 1, 1]` for images).
    pub shape: Vec<usize>,
    /// Whether min and max are integers (int64 features).
    pub integer: bool,
    /// Per value: minimum.
    pub min: Vec<f64>,
    /// Per value: maximum.
    pub max: Vec<f64>,
    /// Per value: mean.
    pub mean: Vec<f64>,
    /// Per value: population standard deviation.
    pub std: Vec<f64>,
    /// Frames (samples) behind the statistics.
    pub count: u64,
    /// Per quantile of [`QUANTILES`], per value.
    pub quantiles: Vec<Vec<f64>>,
}

/// `rows x dim` values (row-major) of `frames` frames: LeRobot's `get_feature_stats` on an
/// array reshaped to `(-1, dim)`.
pub fn of_values(values: &[f64], dim: usize, frames: u64, shape: Vec<usize>, integer: bool) -> FeatureStats {
    let rows = values.len() / dim.max(1);
    let col = |d: usize| values.iter().skip(d).step_by(dim).copied();
    let mut s = FeatureStats {
        shape,
        integer,
        min: Vec::with_capacity(dim),
        max: Vec::with_capacity(dim),
        mean: Vec::with_capacity(dim),
        std: Vec::with_capacity(dim),
        count: frames,
        quantiles: vec![Vec::with_capacity(dim); QUANTILES.len()],
    };
    for d in 0..dim {
        let (mut lo, mut hi, mut sum) = (f64::INFINITY, f64::NEG_INFINITY, 0.0);
        for x in col(d) {
            lo = lo.min(x);
            hi = hi.max(x);
            sum += x;
        }
        let mean = sum / rows as f64;
        let var = col(d).map(|x| (x - mean) * (x - mean)).sum::<f64>() / rows as f64;
        s.min.push(lo);
        s.max.push(hi);
        s.mean.push(mean);
        s.std.push(var.max(0.0).sqrt());
        if rows < 2 {
            // LeRobot's `_compute_basic_stats`: the quantiles are the mean.
            for q in &mut s.quantiles {
                q.push(mean);
            }
            continue;
        }
        let hist = Histogram::new(lo, hi, col(d));
        for (q, (p, _)) in s.quantiles.iter_mut().zip(QUANTILES) {
            q.push(hist.quantile(p * rows as f64));
        }
    }
    s
}

/// Per-channel statistics of sampled `height x width x 3` RGB frames (bytes), in `[0, 1]`.
pub fn of_images(frames: &[Vec<u8>]) -> FeatureStats {
    let values: Vec<f64> = frames.iter().flat_map(|f| f.iter().map(|&b| f64::from(b))).collect();
    let mut s = of_values(&values, 3, frames.len() as u64, vec![3, 1, 1], false);
    for v in [&mut s.min, &mut s.max, &mut s.mean, &mut s.std].into_iter().chain(s.quantiles.iter_mut()) {
        v.iter_mut().for_each(|x| *x /= 255.0);
    }
    s
}

/// The frames LeRobot samples from an episode of `len` frames for its image statistics.
pub fn sample_indices(len: usize) -> Vec<usize> {
    if len == 0 {
        return Vec::new();
    }
    let min = 100.min(len);
    let n = min.max(((len as f64).powf(0.75) as usize).min(10_000));
    if n == 1 {
        return vec![0];
    }
    let step = (len - 1) as f64 / (n - 1) as f64;
    (0..n).map(|i| (i as f64 * step).round_ties_even() as usize).collect()
}

/// LeRobot's `auto_downsample_height_width`: frames of 300 px or more on a side are strided
/// down to about 150 px. Returns the strided `(height, width)` and the frame.
pub fn downsample(rgb: &[u8], height: usize, width: usize) -> Vec<u8> {
    if height.max(width) < 300 {
        return rgb.to_vec();
    }
    let f = if width > height { width / 150 } else { height / 150 }.max(1);
    let mut out = Vec::new();
    for y in (0..height).step_by(f) {
        for x in (0..width).step_by(f) {
            out.extend_from_slice(&rgb[(y * width + x) * 3..(y * width + x) * 3 + 3]);
        }
    }
    out
}

struct Histogram {
    edges: Vec<f64>,
    cumsum: Vec<f64>,
}

impl Histogram {
    fn new(lo: f64, hi: f64, values: impl Iterator<Item = f64>) -> Self {
        let (a, b) = (lo - 1e-10, hi + 1e-10);
        let step = (b - a) / BINS as f64;
        let mut edges: Vec<f64> = (0..=BINS).map(|i| a + i as f64 * step).collect();
        edges[BINS] = b;
        let mut counts = vec![0.0f64; BINS];
        for x in values {
            // numpy's rule: bin i holds edges[i] <= x < edges[i + 1], the last bin closed.
            let i = edges.partition_point(|&e| e <= x).saturating_sub(1).min(BINS - 1);
            counts[i] += 1.0;
        }
        let mut acc = 0.0;
        let cumsum = counts
            .iter()
            .map(|c| {
                acc += c;
                acc
            })
            .collect();
        Self { edges, cumsum }
    }

    fn quantile(&self, target: f64) -> f64 {
        let idx = self.cumsum.partition_point(|&c| c < target);
        if idx == 0 {
            return self.edges[0];
        }
        if idx >= self.cumsum.len() {
            return self.edges[BINS];
        }
        let before = self.cumsum[idx - 1];
        let inside = self.cumsum[idx] - before;
        if inside == 0.0 {
            return self.edges[idx];
        }
        self.edges[idx] + (target - before) / inside * (self.edges[idx + 1] - self.edges[idx])
    }
}

/// LeRobot's `aggregate_feature_stats`: the statistics of the union of episodes.
pub fn aggregate(list: &[FeatureStats]) -> Option<FeatureStats> {
    let first = list.first()?;
    let dim = first.mean.len();
    let total: u64 = list.iter().map(|s| s.count).sum();
    let t = total.max(1) as f64;
    let per = |f: &dyn Fn(&FeatureStats, usize) -> f64, fold: &dyn Fn(f64, f64) -> f64, init: f64| {
        (0..dim).map(|d| list.iter().fold(init, |acc, s| fold(acc, f(s, d)))).collect::<Vec<f64>>()
    };
    let mean =
        per(&|s, d| s.mean[d] * s.count as f64, &|a, b| a + b, 0.0).into_iter().map(|m| m / t).collect::<Vec<_>>();
    let var = (0..dim)
        .map(|d| {
            list.iter().map(|s| (s.std[d].powi(2) + (s.mean[d] - mean[d]).powi(2)) * s.count as f64).sum::<f64>() / t
        })
        .collect::<Vec<_>>();
    Some(FeatureStats {
        shape: first.shape.clone(),
        integer: first.integer,
        min: per(&|s, d| s.min[d], &f64::min, f64::INFINITY),
        max: per(&|s, d| s.max[d], &f64::max, f64::NEG_INFINITY),
        std: var.iter().map(|v| v.sqrt()).collect(),
        mean,
        count: total,
        quantiles: (0..QUANTILES.len())
            .map(|q| {
                (0..dim).map(|d| list.iter().map(|s| s.quantiles[q][d] * s.count as f64).sum::<f64>() / t).collect()
            })
            .collect(),
    })
}

impl FeatureStats {
    /// The statistic named `key` (`min`, `max`, `mean`, `std`, `q01`, ...) as numbers.
    pub fn get(&self, key: &str) -> Option<&[f64]> {
        match key {
            "min" => Some(&self.min),
            "max" => Some(&self.max),
            "mean" => Some(&self.mean),
            "std" => Some(&self.std),
            _ => QUANTILES.iter().position(|(_, k)| *k == key).map(|i| self.quantiles[i].as_slice()),
        }
    }

    /// The names of the statistics in LeRobot's order (without `count`).
    pub const KEYS: [&'static str; 9] = ["min", "max", "mean", "std", "q01", "q10", "q50", "q90", "q99"];

    /// As `stats.json` writes it: each statistic nested to its shape, `count` as `[n]`.
    pub fn to_json(&self) -> Value {
        let mut m = serde_json::Map::new();
        for key in ["min", "max", "mean", "std"] {
            let int = self.integer && matches!(key, "min" | "max");
            m.insert(key.into(), nest(self.get(key).unwrap_or(&[]), &self.shape, int));
        }
        m.insert("count".into(), json!([self.count]));
        for (i, (_, key)) in QUANTILES.iter().enumerate() {
            m.insert((*key).into(), nest(&self.quantiles[i], &self.shape, false));
        }
        Value::Object(m)
    }
}

fn nest(v: &[f64], shape: &[usize], int: bool) -> Value {
    match shape {
        [] | [_] => Value::Array(v.iter().map(|&x| if int { json!(x as i64) } else { json!(x) }).collect()),
        [n, rest @ ..] => {
            let inner: usize = rest.iter().product();
            Value::Array((0..*n).map(|i| nest(&v[i * inner..(i + 1) * inner], rest, int)).collect())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sampling_follows_lerobot() {
        assert_eq!(sample_indices(5), vec![0, 1, 2, 3, 4]);
        let s = sample_indices(1000);
        assert_eq!(s.len(), 177);
        assert_eq!((s[0], s[176]), (0, 999));
    }

    #[test]
    fn frame_index_stats_match_the_fixture() {
        // Episode 1 of fixtures/lerobot-v3 (25 frames): LeRobot wrote these numbers.
        let v: Vec<f64> = (0..25).map(f64::from).collect();
        let s = of_values(&v, 1, 25, vec![1], true);
        assert_eq!((s.min[0], s.max[0], s.mean[0]), (0.0, 24.0, 12.0));
        assert!((s.std[0] - 7.211102550927978).abs() < 1e-12);
        assert_eq!(s.quantiles[0][0], -1e-10);
        assert!((s.quantiles[1][0] - 1.9991999999166599).abs() < 1e-9, "{}", s.quantiles[1][0]);
        assert!((s.quantiles[2][0] - 12.00240000000002).abs() < 1e-9, "{}", s.quantiles[2][0]);
        assert!((s.quantiles[4][0] - 23.99880000009999).abs() < 1e-9, "{}", s.quantiles[4][0]);
        assert_eq!(s.to_json()["min"], json!([0]));
    }

    #[test]
    fn aggregation_is_the_pooled_statistic() {
        let a: Vec<f64> = (0..10).map(f64::from).collect();
        let b: Vec<f64> = (10..30).map(f64::from).collect();
        let all: Vec<f64> = (0..30).map(f64::from).collect();
        let agg = aggregate(&[of_values(&a, 1, 10, vec![1], false), of_values(&b, 1, 20, vec![1], false)]).unwrap();
        let whole = of_values(&all, 1, 30, vec![1], false);
        assert!((agg.mean[0] - whole.mean[0]).abs() < 1e-12);
        assert!((agg.std[0] - whole.std[0]).abs() < 1e-12);
        assert_eq!((agg.min[0], agg.max[0], agg.count), (0.0, 29.0, 30));
    }
}
