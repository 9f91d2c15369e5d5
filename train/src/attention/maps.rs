//! The maps of a batch of frames from the policy itself: [`Backprojection::of`] reads the
//! weights VisualBackProp needs once, [`attention_maps`] runs the policy's own activations
//! ([`Policy::activations`], the kernels it trains with) through it, one frame per rayon task.

use candle_core::Tensor;

use super::{Backprojection, FrameActivations, Map, Sparse, Variant, visual_back_prop};
use crate::Policy;
use crate::error::Result;

/// The share of each layer's weights VisualBackProp keeps (the paper's top 10 %).
const KEEP: f64 = 0.1;

impl Backprojection {
    /// What VisualBackProp reads of `policy`'s weights: the convolutions' geometry and the
    /// sparse connections of the last convolution and the fully connected layers. An error
    /// unless the last convolution sees exactly its kernel's size without padding (then it is
    /// a fully connected layer, as in the paper's network).
    pub fn of(policy: &Policy) -> candle_core::Result<Backprojection> {
        let config = policy.config();
        let sizes = config.feature_sizes().map_err(candle_core::Error::msg)?;
        let last = config
            .convs
            .last()
            .ok_or_else(|| candle_core::Error::msg("no convolution"))?;
        let seen = match sizes.len() {
            0 | 1 => config.image_size,
            n => sizes[n - 2],
        };
        if seen != last.kernel || last.padding != 0 {
            candle_core::bail!(
                "the last convolution sees {seen}x{seen} with a {k}x{k} kernel and padding {p}: \
                 not a fully connected layer",
                k = last.kernel,
                p = last.padding
            )
        }
        let sparse = |w: &Tensor| -> candle_core::Result<Sparse> {
            let outputs = w.dim(0)?;
            let values: Vec<f32> = w.flatten_all()?.to_vec1()?;
            let inputs = values.len() / outputs.max(1);
            Ok(Sparse::top(&values, outputs, inputs, KEEP))
        };
        let conv_weights = policy.conv_weights();
        let last_weight = conv_weights
            .last()
            .ok_or_else(|| candle_core::Error::msg("no convolution"))?;
        Ok(Backprojection {
            input: (config.image_size, config.image_size),
            convs: config.convs.clone(),
            last_conv: sparse(last_weight)?,
            fcs: policy
                .fc_weights()
                .into_iter()
                .map(sparse)
                .collect::<candle_core::Result<_>>()?,
            means: config.action_dim,
        })
    }
}

impl Backprojection {
    /// An error unless the activations of `images` (`maps` per convolution but the last, as
    /// `(values, per frame, [c, h, w])`, then the neurons and each hidden layer per frame) have
    /// the shapes this backprojection was made for: one of another policy would index past
    /// them.
    fn check_fits(
        &self,
        images: &Tensor,
        maps: &[(Vec<f32>, usize, [usize; 3])],
        neurons: usize,
        hidden: &[(Vec<f32>, usize)],
    ) -> Result<()> {
        let (_, _, h, w) = images.dims4()?;
        let below: Vec<usize> = std::iter::once(neurons)
            .chain(hidden.iter().map(|h| h.1))
            .collect();
        let last_map = maps.last().map(|(_, _, [c, h, w])| c * h * w);
        let inputs: Vec<usize> = self.fcs.iter().map(|fc| fc.inputs).collect();
        let fits = self.input == (h, w)
            && maps.len() + 1 == self.convs.len()
            && self.last_conv.outputs == neurons
            && last_map.is_none_or(|n| n == self.last_conv.inputs)
            && inputs == below
            && self.fcs.last().is_some_and(|fc| fc.outputs >= self.means);
        if fits {
            return Ok(());
        }
        let widths = |w: &[usize]| {
            w.iter()
                .map(|n| n.to_string())
                .collect::<Vec<_>>()
                .join("-")
        };
        Err(crate::Error::Options(format!(
            "the attention maps' network ({} convolutions on {}x{}, fully connected inputs {}) \
             is not this policy's ({} convolutions on {h}x{w}, fully connected inputs {}): \
             make it with Backprojection::of(policy)",
            self.convs.len(),
            self.input.0,
            self.input.1,
            widths(&inputs),
            maps.len() + 1,
            widths(&below),
        )))
    }
}

/// The attention maps of a batch of frames (`[n, 3, h, w]`, bytes or floats as
/// [`Policy::forward`] takes them): per frame, one map per variant of `variants`, each of the
/// input's size in [0, 1]. `net` is `Backprojection::of(policy)`, made once for all batches
/// (its sparse matrices sort every weight of their layers).
pub fn attention_maps(
    policy: &Policy,
    net: &Backprojection,
    images: &Tensor,
    variants: &[Variant],
) -> Result<Vec<Vec<Map>>> {
    let a = policy.activations(images)?;
    let n = images.dim(0)?;
    let per_frame = |t: &Tensor| -> Result<(Vec<f32>, usize)> {
        let values: Vec<f32> = t.flatten_all()?.to_vec1()?;
        let len = values.len() / n.max(1);
        Ok((values, len))
    };
    let maps: Vec<(Vec<f32>, usize, [usize; 3])> = a
        .maps
        .iter()
        .map(|t| {
            let (_, c, h, w) = t.dims4()?;
            let (values, len) = per_frame(t)?;
            Ok((values, len, [c, h, w]))
        })
        .collect::<Result<_>>()?;
    let neurons = per_frame(&a.neurons)?;
    let hidden: Vec<(Vec<f32>, usize)> = a.hidden.iter().map(per_frame).collect::<Result<_>>()?;
    net.check_fits(images, &maps, neurons.1, &hidden)?;
    // Frames are independent: one per rayon task.
    use rayon::prelude::*;
    Ok((0..n)
        .into_par_iter()
        .map(|i| {
            let frame_maps: Vec<(&[f32], usize, usize, usize)> = maps
                .iter()
                .map(|(v, len, [c, h, w])| (&v[i * len..(i + 1) * len], *c, *h, *w))
                .collect();
            let frame_hidden: Vec<&[f32]> = hidden
                .iter()
                .map(|(v, len)| &v[i * len..(i + 1) * len])
                .collect();
            let frame = FrameActivations {
                maps: &frame_maps,
                neurons: &neurons.0[i * neurons.1..(i + 1) * neurons.1],
                hidden: &frame_hidden,
            };
            variants
                .iter()
                .map(|&v| visual_back_prop(net, &frame, v))
                .collect()
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::PolicyConfig;
    use crate::attention::{attention_mass, box_mask};
    use candle_core::{DType, Device};
    use candle_nn::{VarBuilder, VarMap};

    /// The paper's network with weights that make one image region matter: convolutions 1-4
    /// sum their patch with equal positive weights (after each InstanceNorm only the bright
    /// part stays positive), conv5 and the fully connected layers have fixed varied weights.
    /// On a dark frame with one bright square, every variant's map peaks on the square.
    #[test]
    fn every_variant_finds_the_bright_square() -> Result<()> {
        let dev = Device::Cpu;
        let vm = VarMap::new();
        let policy = Policy::new(
            &PolicyConfig::paper(),
            VarBuilder::from_varmap(&vm, DType::F32, &dev),
        )?;
        for (name, var) in vm.data().lock().expect("lock").iter() {
            let n = var.elem_count();
            let varied = |i: usize| ((i * 7919 % 211) as f32 / 211.0 - 0.5) * 0.2;
            let values: Vec<f32> = match name.as_str() {
                "conv5.weight" => (0..n).map(varied).collect(),
                w if w.starts_with("conv") && w.ends_with(".weight") => vec![0.01; n],
                w if w.starts_with("fc") && w.ends_with(".weight") => (0..n).map(varied).collect(),
                w if w.contains("norm") && w.ends_with(".weight") => vec![1.0; n],
                _ => vec![0.0; n],
            };
            var.set(&Tensor::from_vec(values, var.shape(), &dev)?)?;
        }
        let mut image = vec![10u8; 3 * 96 * 96];
        for c in 0..3 {
            for y in 40..56 {
                for x in 16..32 {
                    image[c * 96 * 96 + y * 96 + x] = 250;
                }
            }
        }
        let frames = Tensor::from_vec(image, (1, 3, 96, 96), &dev)?;
        let net = Backprojection::of(&policy)?;
        let maps = attention_maps(&policy, &net, &frames, &Variant::ALL)?;
        let square = box_mask(96, 96, (8, 32, 40, 64));
        for (v, m) in Variant::ALL.iter().zip(&maps[0]) {
            assert_eq!((m.height, m.width), (96, 96));
            let Some((y, x)) = m.peak() else {
                panic!("{v:?}: empty map")
            };
            assert!(square[y * 96 + x], "{v:?} peaks at row {y}, column {x}");
            let mass = attention_mass(m, &square);
            assert!(mass > 0.5, "{v:?}: {mass:.3} of the mass on the square");
        }
        Ok(())
    }

    /// The backprojection of one policy with another's activations (other hidden layers) is
    /// an error naming both networks, not an index past their end.
    #[test]
    fn another_policys_backprojection_is_refused() -> Result<()> {
        let dev = Device::Cpu;
        let make = |config: &PolicyConfig| -> Result<Policy> {
            let vm = VarMap::new();
            Ok(Policy::new(
                config,
                VarBuilder::from_varmap(&vm, DType::F32, &dev),
            )?)
        };
        let paper = make(&PolicyConfig::paper())?;
        let wider = make(&PolicyConfig {
            hidden: vec![64],
            ..PolicyConfig::paper()
        })?;
        let frames = Tensor::zeros((1, 3, 96, 96), DType::U8, &dev)?;
        let net = Backprojection::of(&paper)?;
        assert_eq!(
            attention_maps(&paper, &net, &frames, &Variant::ALL)?.len(),
            1
        );
        let e = attention_maps(&wider, &net, &frames, &Variant::ALL).err();
        assert!(
            e.as_ref()
                .is_some_and(|e| e.to_string().contains("is not this policy's")
                    && e.to_string().contains("-128-128) is not")
                    && e.to_string()
                        .ends_with("-64): make it with Backprojection::of(policy)")),
            "{e:?}"
        );
        Ok(())
    }

    /// `Backprojection::of` refuses a network whose last convolution is not fully connected.
    #[test]
    fn a_last_convolution_with_padding_is_refused() -> candle_core::Result<()> {
        let mut config = PolicyConfig::paper();
        if let Some(last) = config.convs.last_mut() {
            (last.kernel, last.padding) = (5, 1);
        }
        let vm = VarMap::new();
        let policy = Policy::new(
            &config,
            VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu),
        )?;
        assert!(Backprojection::of(&policy).is_err());
        Ok(())
    }
}
