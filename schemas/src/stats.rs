//! Feature statistics in LeRobot's `stats.json` form, per episode and aggregated.

use serde::{Deserialize, Serialize};

/// The quantiles LeRobot v3.0 stores, with their key names.
pub const QUANTILES: [(&str, f64); 5] = [
    ("q01", 0.01),
    ("q10", 0.10),
    ("q50", 0.50),
    ("q90", 0.90),
    ("q99", 0.99),
];

/// Statistics of one feature, one value per component (flattened; images have 3 channels).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FeatureStats {
    /// Per-component minimum.
    pub min: Vec<f64>,
    /// Per-component maximum.
    pub max: Vec<f64>,
    /// Per-component mean.
    pub mean: Vec<f64>,
    /// Per-component population standard deviation.
    pub std: Vec<f64>,
    /// Number of samples (frames; for images, frames too, as LeRobot counts them).
    pub count: u64,
    /// Quantiles in the order of [`QUANTILES`], each per component.
    pub quantiles: [Vec<f64>; 5],
}

impl FeatureStats {
    /// The statistic called `name` (`min`, `q50`, …), or `None` for an unknown name.
    pub fn get(&self, name: &str) -> Option<&[f64]> {
        Some(match name {
            "min" => &self.min,
            "max" => &self.max,
            "mean" => &self.mean,
            "std" => &self.std,
            _ => {
                let i = QUANTILES.iter().position(|(q, _)| *q == name)?;
                &self.quantiles[i]
            }
        })
    }

    /// Names of every statistic except `count`, in LeRobot's order.
    pub fn names() -> impl Iterator<Item = &'static str> {
        ["min", "max", "mean", "std"]
            .into_iter()
            .chain(QUANTILES.iter().map(|(q, _)| *q))
    }

    /// Builds from statistic name → values (the inverse of [`FeatureStats::get`]); `None`
    /// when a statistic is missing, the statistics differ in length (or are empty), or a value
    /// is not finite: pooling indexes every statistic by the first one's dimensions.
    pub fn from_named(count: u64, get: impl Fn(&str) -> Option<Vec<f64>>) -> Option<Self> {
        let q = |i: usize| get(QUANTILES[i].0);
        let stats = FeatureStats {
            min: get("min")?,
            max: get("max")?,
            mean: get("mean")?,
            std: get("std")?,
            count,
            quantiles: [q(0)?, q(1)?, q(2)?, q(3)?, q(4)?],
        };
        let dims = stats.mean.len();
        let sound = dims > 0
            && stats.vectors().all(|v| v.len() == dims)
            && stats.vectors().flatten().all(|v| v.is_finite());
        sound.then_some(stats)
    }

    /// Every statistic's values: min, max, mean, std, then the quantiles.
    fn vectors(&self) -> impl Iterator<Item = &Vec<f64>> {
        [&self.min, &self.max, &self.mean, &self.std]
            .into_iter()
            .chain(&self.quantiles)
    }

    /// Pools per-episode statistics into dataset statistics: exact count-weighted mean, min, max
    /// and pooled variance; quantiles as the count-weighted mean of the episode quantiles (what
    /// LeRobot's `aggregate_stats` does, since exact quantiles would need every sample again).
    /// `None` when no part has a count, the parts differ in dimensions, or the counts overflow.
    pub fn aggregate<'a>(
        parts: impl IntoIterator<Item = &'a FeatureStats>,
    ) -> Option<FeatureStats> {
        let parts: Vec<&FeatureStats> = parts.into_iter().filter(|p| p.count > 0).collect();
        let first = parts.first()?;
        let dims = first.mean.len();
        if !parts.iter().all(|p| p.vectors().all(|v| v.len() == dims)) {
            return None;
        }
        let total = parts.iter().try_fold(0u64, |t, p| t.checked_add(p.count))?;
        let w = |p: &FeatureStats| p.count as f64 / total as f64;
        let per_dim = |f: &dyn Fn(usize) -> f64| (0..dims).map(f).collect::<Vec<f64>>();
        let mean = per_dim(&|d| parts.iter().map(|p| w(p) * p.mean[d]).sum());
        let std = per_dim(&|d| {
            let var: f64 = parts
                .iter()
                .map(|p| w(p) * (p.std[d].powi(2) + (p.mean[d] - mean[d]).powi(2)))
                .sum();
            var.max(0.0).sqrt()
        });
        let quantile =
            |i: usize| per_dim(&|d| parts.iter().map(|p| w(p) * p.quantiles[i][d]).sum());
        Some(FeatureStats {
            min: per_dim(&|d| parts.iter().map(|p| p.min[d]).fold(f64::INFINITY, f64::min)),
            max: per_dim(&|d| {
                parts
                    .iter()
                    .map(|p| p.max[d])
                    .fold(f64::NEG_INFINITY, f64::max)
            }),
            mean,
            std,
            count: total,
            quantiles: [
                quantile(0),
                quantile(1),
                quantile(2),
                quantile(3),
                quantile(4),
            ],
        })
    }
}

/// Exact statistics of a vector feature: keeps the samples (a few per frame) and sorts once.
#[derive(Debug, Clone)]
pub struct VectorStats {
    columns: Vec<Vec<f64>>,
}

impl VectorStats {
    /// Statistics over `dims`-component samples.
    pub fn new(dims: usize) -> Self {
        VectorStats {
            columns: vec![Vec::new(); dims],
        }
    }

    /// Adds one sample; `value.len()` must equal `dims`.
    pub fn push(&mut self, value: &[f64]) {
        for (column, v) in self.columns.iter_mut().zip(value) {
            column.push(*v);
        }
    }

    /// The statistics (`count` is the number of samples).
    pub fn finish(mut self) -> FeatureStats {
        let count = self.columns.first().map_or(0, Vec::len) as u64;
        let mut stats = empty(self.columns.len(), count);
        for column in &mut self.columns {
            column.sort_by(f64::total_cmp);
            let n = column.len().max(1) as f64;
            let mean = column.iter().sum::<f64>() / n;
            let var = column.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
            stats.min.push(column.first().copied().unwrap_or(0.0));
            stats.max.push(column.last().copied().unwrap_or(0.0));
            stats.mean.push(mean);
            stats.std.push(var.sqrt());
            for (slot, (_, q)) in stats.quantiles.iter_mut().zip(QUANTILES) {
                slot.push(quantile_sorted(column.len(), q, |i| column[i]));
            }
        }
        stats
    }
}

/// Exact statistics of RGB8 images, scaled to [0, 1] as LeRobot stores them: a 256-bin
/// histogram per channel is exact for 8-bit pixels and costs no memory per frame.
#[derive(Debug, Clone)]
pub struct ImageStats {
    histogram: [[u64; 256]; 3],
    frames: u64,
}

impl Default for ImageStats {
    fn default() -> Self {
        ImageStats {
            histogram: [[0; 256]; 3],
            frames: 0,
        }
    }
}

/// One image's per-channel counts of each 8-bit value, computed where the image is encoded
/// (any thread) and added to its episode's [`ImageStats`] in order.
#[derive(Debug, Clone, PartialEq)]
pub struct Histogram(Box<[[u32; 256]; 3]>);

impl Histogram {
    /// Bytes its counts take on the heap.
    pub fn heap_bytes(&self) -> usize {
        std::mem::size_of_val(&*self.0)
    }

    /// The counts of an interleaved RGB8 image (a frame has far fewer than 2^32 pixels).
    pub fn of(rgb: &[u8]) -> Histogram {
        // Even and odd pixels count into separate tables, so that neighbouring equal values
        // (most of a camera frame) do not wait on each other's increment.
        let mut h = Box::new([[[0u32; 256]; 3]; 2]);
        let mut pairs = rgb.chunks_exact(6);
        for p in &mut pairs {
            for c in 0..3 {
                h[0][c][p[c] as usize] += 1;
                h[1][c][p[3 + c] as usize] += 1;
            }
        }
        if let Some(p) = pairs.remainder().chunks_exact(3).next() {
            for (c, v) in p.iter().enumerate() {
                h[0][c][*v as usize] += 1;
            }
        }
        let [mut even, odd] = *h;
        for (e, o) in even.iter_mut().zip(&odd) {
            for (a, b) in e.iter_mut().zip(o) {
                *a += b;
            }
        }
        Histogram(Box::new(even))
    }
}

impl ImageStats {
    /// Adds one interleaved RGB8 image.
    pub fn push(&mut self, rgb: &[u8]) {
        self.add(&Histogram::of(rgb));
    }

    /// Adds one image by its histogram.
    pub fn add(&mut self, image: &Histogram) {
        for (total, counts) in self.histogram.iter_mut().zip(image.0.iter()) {
            for (t, c) in total.iter_mut().zip(counts) {
                *t += u64::from(*c);
            }
        }
        self.frames += 1;
    }

    /// Per-channel statistics in [0, 1]; `count` is the number of frames.
    pub fn finish(&self) -> FeatureStats {
        let mut stats = empty(3, self.frames);
        for hist in &self.histogram {
            let n: u64 = hist.iter().sum();
            let nf = n.max(1) as f64;
            let value = |bin: usize| bin as f64 / 255.0;
            let mean = hist
                .iter()
                .enumerate()
                .map(|(b, c)| value(b) * *c as f64)
                .sum::<f64>()
                / nf;
            let var = hist
                .iter()
                .enumerate()
                .map(|(b, c)| (value(b) - mean).powi(2) * *c as f64)
                .sum::<f64>()
                / nf;
            stats
                .min
                .push(hist.iter().position(|c| *c > 0).map_or(0.0, value));
            stats
                .max
                .push(hist.iter().rposition(|c| *c > 0).map_or(0.0, value));
            stats.mean.push(mean);
            stats.std.push(var.sqrt());
            // The k-th smallest sample is the bin where the cumulative count passes k.
            let kth = |k: usize| {
                let mut seen = 0u64;
                for (b, c) in hist.iter().enumerate() {
                    seen += c;
                    if seen > k as u64 {
                        return value(b);
                    }
                }
                1.0
            };
            for (slot, (_, q)) in stats.quantiles.iter_mut().zip(QUANTILES) {
                slot.push(quantile_sorted(n as usize, q, kth));
            }
        }
        stats
    }
}

fn empty(dims: usize, count: u64) -> FeatureStats {
    let v = || Vec::with_capacity(dims);
    FeatureStats {
        min: v(),
        max: v(),
        mean: v(),
        std: v(),
        count,
        quantiles: [v(), v(), v(), v(), v()],
    }
}

/// numpy's default (linear) quantile of `n` sorted samples, the k-th of which is `kth(k)`.
fn quantile_sorted(n: usize, q: f64, kth: impl Fn(usize) -> f64) -> f64 {
    if n == 0 {
        return 0.0;
    }
    let pos = q * (n - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = (lo + 1).min(n - 1);
    let frac = pos - lo as f64;
    kth(lo) * (1.0 - frac) + kth(hi) * frac
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vector_stats_match_numpy_conventions() {
        let mut s = VectorStats::new(1);
        for v in [1.0, 2.0, 3.0, 4.0] {
            s.push(&[v]);
        }
        let st = s.finish();
        assert_eq!(st.count, 4);
        assert_eq!(st.mean, vec![2.5]);
        assert!((st.std[0] - 1.118_033_988_749_895).abs() < 1e-12);
        // np.quantile([1,2,3,4], 0.1) == 1.3
        assert!((st.quantiles[1][0] - 1.3).abs() < 1e-12);
        assert_eq!(st.quantiles[2], vec![2.5]);
    }

    #[test]
    fn image_histogram_equals_exact_statistics() {
        // An even and an odd number of pixels (the histogram counts them in pairs).
        for bytes in [300u32, 303] {
            image_histogram_matches(&(0..bytes).map(|i| (i * 37 % 256) as u8).collect::<Vec<_>>());
        }
    }

    fn image_histogram_matches(pixels: &[u8]) {
        let mut img = ImageStats::default();
        img.push(pixels);
        let mut exact = VectorStats::new(3);
        for px in pixels.chunks_exact(3) {
            exact.push(&px.iter().map(|v| *v as f64 / 255.0).collect::<Vec<_>>());
        }
        let (a, b) = (img.finish(), exact.finish());
        for name in FeatureStats::names() {
            for (x, y) in a
                .get(name)
                .unwrap_or_default()
                .iter()
                .zip(b.get(name).unwrap_or_default())
            {
                assert!((x - y).abs() < 1e-9, "{name}: {x} vs {y}");
            }
        }
    }

    #[test]
    fn aggregate_pools_mean_and_variance_exactly() {
        let (mut a, mut b, mut all) = (
            VectorStats::new(1),
            VectorStats::new(1),
            VectorStats::new(1),
        );
        for v in [0.0, 1.0, 5.0] {
            a.push(&[v]);
            all.push(&[v]);
        }
        for v in [2.0, 9.0] {
            b.push(&[v]);
            all.push(&[v]);
        }
        let (a, b, all) = (a.finish(), b.finish(), all.finish());
        let pooled = FeatureStats::aggregate([&a, &b]).expect("non-empty");
        assert_eq!(pooled.count, 5);
        assert!((pooled.mean[0] - all.mean[0]).abs() < 1e-12);
        assert!((pooled.std[0] - all.std[0]).abs() < 1e-12);
        assert_eq!((pooled.min[0], pooled.max[0]), (0.0, 9.0));
    }
}
