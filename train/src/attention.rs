//! VisualBackProp (Bojarski et al. 2018) and the paper's modified form (Kobayashi & Enomoto,
//! section 4; DESIGN §8): where in the frame the policy looks, as a `[0, 1]` map of the input's
//! size, for the four variants of the paper's Fig. 10.
//!
//! What each variant reads, per frame (every activation is post-ReLU):
//! - **(a) [`Variant::Original`]**: the channel mean of each convolution's activation (after
//!   its norm and ReLU; for the last convolution, whose output is 1×1, the 128 neurons after
//!   LayerNorm and ReLU). From the deepest up, the mask is scaled up by a transposed convolution
//!   with all-ones weights and that layer's kernel, stride and padding (output padding chosen so
//!   the size matches the layer's input exactly), then multiplied point-wise by the next
//!   shallower mean map; after conv1 it has the input's size and is min-max normalised once.
//! - **(b) [`Variant::Normalised`]**: as (a), with every mean map min-max normalised to [0, 1]
//!   before its product (the paper's first change).
//! - **(c) [`Variant::FullyConnected`]**: the fully connected layers taken into account (the
//!   paper's second change). From the action-mean outputs (a vector of ones), back through each
//!   layer with its sparse connection matrix (1 where `|W|` is in the top 10 % of that layer,
//!   else 0), multiplied by the activation below: fc3 → fc2's output, fc2 → fc1's, fc1 → the
//!   neurons. The last convolution maps 3×3×128 to 1×1×128, so it is a fully connected layer
//!   too: back through it the same way gives a 3×3×128 mask, multiplied by conv4's activation;
//!   its channel mean continues the chain of (a) from conv4 up.
//! - **(d) [`Variant::Modified`]**: (b) and (c) together, every vector and map normalised
//!   before its product: the paper's modified VisualBackProp.
//!
//! Where this goes beyond the paper's text: min-max normalising a constant map (conv5's 1×1
//! channel mean always is one) is 0/0; it is defined as 1 where the constant is positive and
//! 0 where it is zero, so a map without spatial information passes the product through (or
//! blocks it) as the unnormalised product would. The sparse matrices are taken over all of a
//! layer's weights (for fc3, then restricted to the mean outputs' rows), ties at the threshold
//! included.

use crate::ConvSpec;

mod maps;
pub use maps::attention_maps;
/// The maps are planes of the dataset contract, so that closed-loop trials carry them too.
pub use qbc_schemas::Map;

/// The four maps of the paper's Fig. 10.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Variant {
    /// (a) Bojarski et al.'s VisualBackProp.
    Original,
    /// (b) with every averaged map normalised before its product.
    Normalised,
    /// (c) with the fully connected layers back-projected through sparse connections.
    FullyConnected,
    /// (d) both: the paper's modified VisualBackProp.
    Modified,
}

impl Variant {
    /// Every variant, in the paper's order.
    pub const ALL: [Variant; 4] = [
        Variant::Original,
        Variant::Normalised,
        Variant::FullyConnected,
        Variant::Modified,
    ];

    /// Its name in entity paths and file names.
    pub fn name(self) -> &'static str {
        match self {
            Variant::Original => "original",
            Variant::Normalised => "normalised",
            Variant::FullyConnected => "fully_connected",
            Variant::Modified => "modified",
        }
    }

    fn normalises(self) -> bool {
        matches!(self, Variant::Normalised | Variant::Modified)
    }

    fn through_fc(self) -> bool {
        matches!(self, Variant::FullyConnected | Variant::Modified)
    }
}

/// The activations of one frame, as VisualBackProp reads them (of the shapes its
/// [`Backprojection`] was made for: [`attention_maps`] checks them).
#[derive(Debug, Clone, Copy)]
pub(crate) struct FrameActivations<'a> {
    /// Each convolution but the last after its norm and ReLU: `(values [c][h][w], c, h, w)`.
    pub maps: &'a [(&'a [f32], usize, usize, usize)],
    /// The last convolution's 1×1 output after LayerNorm and ReLU (the 128 neurons).
    pub neurons: &'a [f32],
    /// Each hidden fully connected layer's output after LayerNorm and ReLU, first to last.
    pub hidden: &'a [&'a [f32]],
}

/// A layer's sparse connections: `keep[o·inputs + i]` where `|W[o][i]|` is in the layer's top
/// 10 %.
#[derive(Debug, Clone, PartialEq)]
pub struct Sparse {
    /// Output units.
    pub outputs: usize,
    /// Input units.
    pub inputs: usize,
    /// Row-major `outputs × inputs`.
    pub keep: Vec<bool>,
}

impl Sparse {
    /// The top `fraction` of `|weights|` (`outputs × inputs`, row-major) of a layer.
    pub fn top(weights: &[f32], outputs: usize, inputs: usize, fraction: f64) -> Sparse {
        let mut magnitudes: Vec<f32> = weights.iter().map(|w| w.abs()).collect();
        magnitudes.sort_by(|a, b| b.total_cmp(a));
        let count =
            ((weights.len() as f64 * fraction).ceil() as usize).clamp(1, weights.len().max(1));
        let threshold = magnitudes.get(count - 1).copied().unwrap_or(f32::INFINITY);
        Sparse {
            outputs,
            inputs,
            keep: weights.iter().map(|w| w.abs() >= threshold).collect(),
        }
    }

    /// `Sᵀ · r` restricted to the first `rows` outputs: each input's sum of the relevance of
    /// the outputs it is kept for.
    fn back(&self, r: &[f32], rows: usize) -> Vec<f32> {
        let mut out = vec![0f32; self.inputs];
        for (o, &ro) in r.iter().enumerate().take(rows.min(self.outputs)) {
            let row = &self.keep[o * self.inputs..(o + 1) * self.inputs];
            for (d, &k) in out.iter_mut().zip(row) {
                if k {
                    *d += ro;
                }
            }
        }
        out
    }
}

/// The fixed parts of the network VisualBackProp reads: the convolutions' geometry and the
/// sparse connections of the last convolution and the fully connected layers. Made only by
/// [`Backprojection::of`], so its parts agree with each other and with a policy.
#[derive(Debug, Clone, PartialEq)]
pub struct Backprojection {
    /// Input height and width.
    input: (usize, usize),
    /// Every convolution, first to last (the last gives 1×1).
    convs: Vec<ConvSpec>,
    /// The last convolution as a fully connected layer, `out × (c·k·k)`.
    last_conv: Sparse,
    /// The fully connected layers, first to last (the output layer last).
    fcs: Vec<Sparse>,
    /// Outputs of the output layer that are the action means (the first ones).
    means: usize,
}

/// Min-max normalisation to [0, 1]; a constant becomes 1 where positive, else 0 (see the
/// module doc).
fn normalise(v: &mut [f32]) {
    let (lo, hi) = v
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &x| {
            (lo.min(x), hi.max(x))
        });
    // Also catches an empty or non-finite map (the fold stays at ±∞ or NaN).
    if hi.partial_cmp(&lo) != Some(std::cmp::Ordering::Greater) {
        v.iter_mut()
            .for_each(|x| *x = if *x > 0.0 { 1.0 } else { 0.0 });
        return;
    }
    let scale = 1.0 / (hi - lo);
    v.iter_mut().for_each(|x| *x = (*x - lo) * scale);
}

/// The channel mean of `[c][h][w]` values.
fn channel_mean(values: &[f32], c: usize, h: usize, w: usize) -> Map {
    let mut mean = vec![0f32; h * w];
    for plane in values.chunks_exact(h * w).take(c) {
        mean.iter_mut().zip(plane).for_each(|(m, v)| *m += v);
    }
    let inv = 1.0 / c.max(1) as f32;
    mean.iter_mut().for_each(|m| *m *= inv);
    Map {
        height: h,
        width: w,
        values: mean,
    }
}

/// The transposed convolution of `m` with an all-ones `k × k` kernel, stride `s` and padding
/// `p`, cut or zero-extended (output padding) to exactly `height × width`: every output pixel
/// sums the mask values of the outputs whose patch covers it.
pub(crate) fn deconvolve_ones(m: &Map, spec: &ConvSpec, height: usize, width: usize) -> Map {
    let (k, s, p) = (spec.kernel, spec.stride, spec.padding);
    let mut out = vec![0f32; height * width];
    for i in 0..m.height {
        for j in 0..m.width {
            let v = m.values[i * m.width + j];
            if v == 0.0 {
                continue;
            }
            for ki in 0..k {
                let Some(y) = (i * s + ki).checked_sub(p).filter(|y| *y < height) else {
                    continue;
                };
                for kj in 0..k {
                    if let Some(x) = (j * s + kj).checked_sub(p).filter(|x| *x < width) {
                        out[y * width + x] += v;
                    }
                }
            }
        }
    }
    Map {
        height,
        width,
        values: out,
    }
}

/// The attention map of one frame for `variant`, of the input's size, in [0, 1].
pub(crate) fn visual_back_prop(
    net: &Backprojection,
    frame: &FrameActivations,
    variant: Variant,
) -> Map {
    let layers = net.convs.len();
    // The input size of every convolution: the image, then each map's.
    let mut sizes = vec![net.input];
    sizes.extend(frame.maps.iter().map(|&(_, _, h, w)| (h, w)));
    let normed = |mut m: Map| {
        if variant.normalises() {
            normalise(&mut m.values);
        }
        m
    };
    // The mask at the output of the deepest convolution still to be scaled up, and its index.
    let (mut mask, mut layer) = if variant.through_fc() {
        (fc_mask(net, frame, variant.normalises()), layers - 1)
    } else {
        let mean = frame.neurons.iter().sum::<f32>() / frame.neurons.len().max(1) as f32;
        let deepest = Map {
            height: 1,
            width: 1,
            values: vec![mean],
        };
        (normed(deepest), layers)
    };
    while layer > 0 {
        let (h, w) = sizes[layer - 1];
        mask = deconvolve_ones(&mask, &net.convs[layer - 1], h, w);
        if layer > 1 {
            let (values, c, mh, mw) = frame.maps[layer - 2];
            let mean = normed(channel_mean(values, c, mh, mw));
            mask.values
                .iter_mut()
                .zip(&mean.values)
                .for_each(|(m, a)| *m *= a);
        }
        layer -= 1;
    }
    normalise(&mut mask.values);
    mask
}

/// The FC variants' mask at the output of the next-to-last convolution (3×3 for the paper's
/// network): relevance from the action means back through the sparse fully connected layers
/// and the last convolution, each multiplied by the activation below, then the channel mean.
fn fc_mask(net: &Backprojection, frame: &FrameActivations, normalise_each: bool) -> Map {
    let times = |mut r: Vec<f32>, activation: &[f32]| {
        let mut a = activation.to_vec();
        if normalise_each {
            normalise(&mut a);
        }
        r.iter_mut().zip(&a).for_each(|(r, a)| *r *= a);
        r
    };
    // Activations below each FC layer: the neurons, then the hidden layers' outputs.
    let mut below: Vec<&[f32]> = vec![frame.neurons];
    below.extend(frame.hidden.iter().copied());
    let mut r = vec![1f32; net.means];
    let mut rows = net.means;
    for (fc, activation) in net.fcs.iter().zip(&below).rev() {
        r = times(fc.back(&r, rows), activation);
        rows = fc.inputs;
    }
    let Some(&(values, c, h, w)) = frame.maps.last() else {
        return Map {
            height: 1,
            width: 1,
            values: r,
        };
    };
    let r = times(net.last_conv.back(&r, rows), values);
    channel_mean(&r, c, h, w)
}

/// The share of `map`'s mass inside `mask` (same size, row-major): 0 for an empty map.
pub fn attention_mass(map: &Map, mask: &[bool]) -> f64 {
    let total: f64 = map.values.iter().map(|v| *v as f64).sum();
    if total <= 0.0 {
        return 0.0;
    }
    let inside: f64 = map
        .values
        .iter()
        .zip(mask)
        .filter(|(_, m)| **m)
        .map(|(v, _)| *v as f64)
        .sum();
    inside / total
}

/// A pixel box `[x0, x1) × [y0, y1)` as a mask of a `width × height` map (clipped to it).
pub fn box_mask(
    width: usize,
    height: usize,
    (x0, y0, x1, y1): (usize, usize, usize, usize),
) -> Vec<bool> {
    (0..height)
        .flat_map(|y| {
            (0..width)
                .map(move |x| (x0..x1.min(width)).contains(&x) && (y0..y1.min(height)).contains(&y))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(kernel: usize, stride: usize, padding: usize) -> ConvSpec {
        ConvSpec {
            out: 2,
            kernel,
            stride,
            padding,
        }
    }

    #[test]
    fn ones_deconvolution_spreads_each_value_over_its_patch() {
        let one = Map {
            height: 1,
            width: 1,
            values: vec![2.0],
        };
        // conv5's shape: 3×3 kernel, no padding, 1×1 → 3×3.
        assert_eq!(
            deconvolve_ones(&one, &spec(3, 1, 0), 3, 3).values,
            vec![2.0; 9]
        );
        // Stride 2, kernel 3, padding 1 on 2×2 → 4×4 (the last row and column only by the
        // output padding): overlaps sum.
        let m = Map {
            height: 2,
            width: 2,
            values: vec![1.0, 0.0, 0.0, 0.0],
        };
        let up = deconvolve_ones(&m, &spec(3, 2, 1), 4, 4);
        assert_eq!(
            up.values,
            vec![
                1., 1., 0., 0., 1., 1., 0., 0., 0., 0., 0., 0., 0., 0., 0., 0.
            ]
        );
        let all = Map {
            height: 2,
            width: 2,
            values: vec![1.0; 4],
        };
        let up = deconvolve_ones(&all, &spec(3, 2, 1), 4, 4);
        assert_eq!(up.values[5], 4.0, "the centre is under all four patches");
        assert_eq!(
            up.values[3 * 4 + 3],
            1.0,
            "the output-padding corner under one"
        );
    }

    #[test]
    fn normalisation_and_its_constant_case() {
        let mut v = vec![1.0, 3.0, 2.0];
        normalise(&mut v);
        assert_eq!(v, vec![0.0, 1.0, 0.5]);
        let mut c = vec![0.7; 3];
        normalise(&mut c);
        assert_eq!(c, vec![1.0; 3]);
        let mut z = vec![0.0; 2];
        normalise(&mut z);
        assert_eq!(z, vec![0.0; 2]);
    }

    #[test]
    fn sparse_keeps_the_largest_magnitudes_and_projects_back() {
        let w = [0.1, -0.9, 0.2, 0.8, -0.05, 0.3];
        let s = Sparse::top(&w, 2, 3, 1.0 / 3.0);
        assert_eq!(s.keep, vec![false, true, false, true, false, false]);
        // Output 0 keeps input 1, output 1 keeps input 0.
        assert_eq!(s.back(&[2.0, 5.0], 2), vec![5.0, 2.0, 0.0]);
        assert_eq!(s.back(&[2.0, 5.0], 1), vec![0.0, 2.0, 0.0]);
    }

    #[test]
    fn attention_mass_on_hand_made_masks() {
        let m = Map {
            height: 2,
            width: 2,
            values: vec![0.0, 1.0, 1.0, 2.0],
        };
        assert_eq!(attention_mass(&m, &[false, true, false, true]), 0.75);
        assert_eq!(attention_mass(&m, &box_mask(2, 2, (0, 1, 2, 2))), 0.75);
        assert_eq!(attention_mass(&m, &box_mask(2, 2, (5, 5, 9, 9))), 0.0);
        let empty = Map {
            height: 1,
            width: 1,
            values: vec![0.0],
        };
        assert_eq!(attention_mass(&empty, &[true]), 0.0);
        assert_eq!(
            box_mask(3, 2, (1, 0, 3, 1)),
            vec![false, true, true, false, false, false]
        );
    }

    /// The four variants by hand, on three convolutions over a 2×2 input (1×1, 1×1, then 2×2
    /// to the two neurons) and one output layer (two action means and a third output whose
    /// kept weight must be ignored). Channel means: conv1 `M1 = [1, 2, 2, 3]`, conv2
    /// `M2 = [2, 4, 4, 2]`; neurons `[0.5, 1]`.
    /// - (a) `0.75 · M2 · M1 = [1.5, 6, 6, 4.5]`, normalised `[0, 1, 1, 2/3]`;
    /// - (b) `norm(M2) · norm(M1) = [0, 1, 1, 0] · [0, ½, ½, 1]`, normalised `[0, 1, 1, 0]`;
    /// - (c) the means back through the output layer `[2, 1]`, times the neurons `[1, 1]`,
    ///   back through conv3's kept weights `[1, 1, 0, 1]`, times conv2 `[2, 4, 0, 2]`, times
    ///   `M1` `[2, 8, 0, 6]`, normalised `[¼, 1, 0, ¾]`;
    /// - (d) `[2, 1] · norm(neurons) = [0, 1]`, back `[0, 1, 0, 1]`, times `norm(M2)` and
    ///   `norm(M1)` `[0, ½, 0, 0]`, normalised `[0, 1, 0, 0]`.
    #[test]
    fn each_variant_matches_its_hand_computed_map() {
        let a1 = [1.0, 2.0, 3.0, 4.0, 1.0, 2.0, 1.0, 2.0];
        let a2 = [2.0, 4.0, 4.0, 2.0];
        let maps = [(a1.as_slice(), 2, 2, 2), (a2.as_slice(), 1, 2, 2)];
        let net = Backprojection {
            input: (2, 2),
            convs: vec![spec(1, 1, 0), spec(1, 1, 0), spec(2, 1, 0)],
            last_conv: Sparse {
                outputs: 2,
                inputs: 4,
                keep: vec![true, false, false, false, false, true, false, true],
            },
            fcs: vec![Sparse {
                outputs: 3,
                inputs: 2,
                keep: vec![true, false, true, true, false, true],
            }],
            means: 2,
        };
        let frame = FrameActivations {
            maps: &maps,
            neurons: &[0.5, 1.0],
            hidden: &[],
        };
        for (v, want) in [
            (Variant::Original, [0.0, 1.0, 1.0, 2.0 / 3.0]),
            (Variant::Normalised, [0.0, 1.0, 1.0, 0.0]),
            (Variant::FullyConnected, [0.25, 1.0, 0.0, 0.75]),
            (Variant::Modified, [0.0, 1.0, 0.0, 0.0]),
        ] {
            let m = visual_back_prop(&net, &frame, v);
            assert_eq!((m.height, m.width), (2, 2), "{v:?}");
            let close = m.values.iter().zip(want).all(|(g, w)| (g - w).abs() < 1e-6);
            assert!(close, "{v:?}: {:?}, not {want:?}", m.values);
        }
    }

    /// A hand-built network on an odd input (21×21, strides 2 and 3): activations that are
    /// non-zero only above one image region, and fully connected layers whose kept weights all
    /// lead there. Every variant's map has the input's size, lies in [0, 1] and peaks in that
    /// region.
    #[test]
    fn every_variant_peaks_on_the_only_region_that_matters() {
        let convs = vec![spec(5, 2, 1), spec(4, 3, 0), spec(3, 1, 0)];
        // Sizes: 21 → 10 → 3 → 1. The region: input rows/cols 6..11 ↔ conv1 cells 3..5 ↔
        // conv2 cell 1 (the centre of its 3×3 output).
        let c = 2;
        let mut a1 = vec![0.0; c * 10 * 10];
        for ch in 0..c {
            for y in 3..5 {
                for x in 3..5 {
                    a1[ch * 100 + y * 10 + x] = 1.0 + ch as f32;
                }
            }
        }
        let mut a2 = vec![0.05; c * 9];
        for ch in 0..c {
            a2[ch * 9 + 4] = 2.0;
        }
        let maps = [(a1.as_slice(), c, 10, 10), (a2.as_slice(), c, 3, 3)];
        let neurons = [0.5, 1.0];
        let hidden = [[0.0, 1.0, 0.3]];
        let hidden_refs: Vec<&[f32]> = hidden.iter().map(|h| h.as_slice()).collect();
        // The last convolution keeps only the weights from the centre cell; fc1 and fc2 keep
        // everything.
        let mut last = vec![false; 2 * c * 9];
        for o in 0..2 {
            for ch in 0..c {
                last[o * c * 9 + ch * 9 + 4] = true;
            }
        }
        let net = Backprojection {
            input: (21, 21),
            convs,
            last_conv: Sparse {
                outputs: 2,
                inputs: c * 9,
                keep: last,
            },
            fcs: vec![
                Sparse {
                    outputs: 3,
                    inputs: 2,
                    keep: vec![true; 6],
                },
                Sparse {
                    outputs: 4,
                    inputs: 3,
                    keep: vec![true; 12],
                },
            ],
            means: 2,
        };
        let frame = FrameActivations {
            maps: &maps,
            neurons: &neurons,
            hidden: &hidden_refs,
        };
        for v in Variant::ALL {
            let m = visual_back_prop(&net, &frame, v);
            assert_eq!((m.height, m.width), (21, 21), "{v:?}");
            assert!(m.values.iter().all(|x| (0.0..=1.0).contains(x)), "{v:?}");
            let Some((y, x)) = m.peak() else {
                panic!("{v:?}: empty map")
            };
            assert!(
                (5..12).contains(&y) && (5..12).contains(&x),
                "{v:?} peaks at {y},{x}"
            );
            let inside = attention_mass(&m, &box_mask(21, 21, (4, 4, 13, 13)));
            assert!(inside > 0.9, "{v:?}: {inside:.3} of the mass on the region");
        }
    }
}
