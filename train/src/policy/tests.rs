//! The policy against candle's kernels, across kernel sets, and its PyTorch names.

use super::*;
use candle_core::{DType, Device};
use candle_nn::VarMap;

/// Every kernel set of ours gives the reference network's outputs and gradients, for a
/// small batch and for one that the kernels split into several blocks (`Gemm` runs the
/// GEMM path on the policy's own layer shapes, `Avx512` the direct kernels on all of them,
/// `Auto` a mix).
///
/// Seeded weights and inputs, so the comparison is repeatable. With fresh random draws, now
/// and then a pre-activation lies within rounding of a ReLU's kink, falls on different sides
/// in the two kernel sets, and moves a kernel gradient by up to 2 % (about one run in six at
/// batch 37).
#[test]
fn every_kernel_set_matches_candle_kernels() -> Result<()> {
    let sets = [Kernels::Auto, Kernels::Avx512, Kernels::Gemm];
    for kernels in crate::kernels::sets_for_test("policy::every_kernel_set_matches", &sets) {
        for (batch, seed) in [(6, 1), (37, 2)] {
            matches_candle_kernels(kernels, batch, seed)?;
        }
    }
    Ok(())
}

fn matches_candle_kernels(kernels: Kernels, batch: usize, seed: u64) -> Result<()> {
    use rand::{Rng, SeedableRng};
    let dev = Device::Cpu;
    let vm = VarMap::new();
    let on = |kernels| PolicyConfig {
        kernels,
        ..PolicyConfig::paper()
    };
    let fast = Policy::new(&on(kernels), VarBuilder::from_varmap(&vm, DType::F32, &dev))?;
    let reference = Policy::new(
        &on(Kernels::Candle),
        VarBuilder::from_varmap(&vm, DType::F32, &dev),
    )?;
    init_weights(&vm, seed).map_err(candle_core::Error::wrap)?;
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let mut draw = |n: usize, lo: f32, hi: f32| -> Vec<f32> {
        (0..n).map(|_| rng.random_range(lo..hi)).collect()
    };
    let x = Tensor::from_vec(
        draw(batch * 3 * 96 * 96, 0.0, 1.0),
        (batch, 3, 96, 96),
        &dev,
    )?;
    let a = Tensor::from_vec(draw(batch * 2, -1.0, 1.0), (batch, 2), &dev)?;
    let loss = |p: &Policy| p.forward(&x)?.log_prob(&a)?.mean_all();
    let (lf, lr) = (loss(&fast)?, loss(&reference)?);
    let (vf, vr) = (lf.to_scalar::<f32>()?, lr.to_scalar::<f32>()?);
    assert!(
        (vf - vr).abs() <= 1e-4 * vr.abs().max(1.0),
        "{kernels}: {vf} vs {vr}"
    );
    let (gf, gr) = (lf.backward()?, lr.backward()?);
    let data = vm.data().lock().expect("lock");
    for (name, var) in data.iter() {
        let (Some(f), Some(r)) = (gf.get(var), gr.get(var)) else {
            panic!("{name}: gradient missing")
        };
        let diff = (f - r)?.abs()?.max_all()?.to_scalar::<f32>()?;
        let scale = r.abs()?.max_all()?.to_scalar::<f32>()?;
        let before_a_norm =
            name.starts_with("conv") && name.ends_with(".bias") && name != "conv5.bias";
        if before_a_norm {
            // An InstanceNorm removes the bias: its gradient is 0 up to rounding in both.
            let ours = f.abs()?.max_all()?.to_scalar::<f32>()?;
            assert!(ours < 1e-3 && scale < 1e-3, "{name}: {ours} and {scale}");
        } else {
            assert!(
                diff <= 1e-4 * scale + 1e-6,
                "{kernels}: {name} at batch {batch}: {diff} of {scale}"
            );
        }
    }
    Ok(())
}

/// Camera bytes give the policy (and its gradients) of the floats `byte / 255`, in every
/// kernel set: the trunk scales them itself, and its backward reads the scaled images.
#[test]
fn bytes_and_unit_floats_give_the_same_policy() -> Result<()> {
    use rand::{Rng, SeedableRng};
    let dev = Device::Cpu;
    let mut rng = rand::rngs::StdRng::seed_from_u64(7);
    let bytes: Vec<u8> = (0..4 * 3 * 96 * 96).map(|_| rng.random()).collect();
    let floats: Vec<f32> = bytes.iter().map(|b| *b as f32 / 255.0).collect();
    let xb = Tensor::from_vec(bytes, (4, 3, 96, 96), &dev)?;
    let xf = Tensor::from_vec(floats, (4, 3, 96, 96), &dev)?;
    let a = Tensor::from_vec(
        vec![0.3f32, -0.2, 0.0, 0.5, -0.7, 0.1, 0.9, 0.0],
        (4, 2),
        &dev,
    )?;
    let sets = [Kernels::Auto, Kernels::Gemm, Kernels::Candle];
    for kernels in crate::kernels::sets_for_test("policy::bytes_and_unit_floats", &sets) {
        let vm = VarMap::new();
        let config = PolicyConfig {
            kernels,
            ..PolicyConfig::paper()
        };
        let policy = Policy::new(&config, VarBuilder::from_varmap(&vm, DType::F32, &dev))?;
        init_weights(&vm, 3).map_err(candle_core::Error::wrap)?;
        let loss = |x: &Tensor| policy.forward(x)?.log_prob(&a)?.mean_all();
        let (lb, lf) = (loss(&xb)?, loss(&xf)?);
        let (vb, vf) = (lb.to_scalar::<f32>()?, lf.to_scalar::<f32>()?);
        assert!(
            (vb - vf).abs() <= 1e-5 * vf.abs().max(1.0),
            "{kernels}: {vb} vs {vf}"
        );
        let (gb, gf) = (lb.backward()?, lf.backward()?);
        let data = vm.data().lock().expect("lock");
        let w = &data["conv1.weight"];
        let (Some(b), Some(f)) = (gb.get(w), gf.get(w)) else {
            panic!("{kernels}: conv1 gradient missing")
        };
        let diff = (b - f)?.abs()?.max_all()?.to_scalar::<f32>()?;
        let scale = f.abs()?.max_all()?.to_scalar::<f32>()?;
        assert!(
            diff <= 1e-4 * scale + 1e-7,
            "{kernels}: conv1 gradient {diff} of {scale}"
        );
    }
    Ok(())
}

/// `Policy::activations` reports the same post-ReLU activations in every kernel set, with
/// the shapes VisualBackProp reads, and its last hidden layer gives `forward`'s output.
#[test]
fn activations_agree_across_kernel_sets() -> Result<()> {
    use rand::{Rng, SeedableRng};
    let dev = Device::Cpu;
    let mut rng = rand::rngs::StdRng::seed_from_u64(11);
    let bytes: Vec<u8> = (0..3 * 3 * 96 * 96).map(|_| rng.random()).collect();
    let x = Tensor::from_vec(bytes, (3, 3, 96, 96), &dev)?;
    let vm = VarMap::new();
    let on = |kernels| PolicyConfig {
        kernels,
        ..PolicyConfig::paper()
    };
    let reference = Policy::new(
        &on(Kernels::Candle),
        VarBuilder::from_varmap(&vm, DType::F32, &dev),
    )?;
    init_weights(&vm, 5).map_err(candle_core::Error::wrap)?;
    let want = reference.activations(&x)?;
    let dims: Vec<Vec<usize>> = want.maps.iter().map(|t| t.dims().to_vec()).collect();
    assert_eq!(
        dims,
        [
            [3, 16, 24, 24],
            [3, 32, 12, 12],
            [3, 64, 6, 6],
            [3, 128, 3, 3]
        ]
    );
    assert_eq!((want.neurons.dims(), want.hidden.len()), (&[3, 128][..], 2));
    let close = |a: &Tensor, b: &Tensor| -> Result<bool> {
        let diff = (a - b)?.abs()?.max_all()?.to_scalar::<f32>()?;
        let scale = b.abs()?.max_all()?.to_scalar::<f32>()?;
        Ok(diff <= 1e-4 * scale.max(1.0))
    };
    let sets = [Kernels::Auto, Kernels::Avx512, Kernels::Gemm];
    for kernels in crate::kernels::sets_for_test("policy::activations", &sets) {
        let fast = Policy::new(&on(kernels), VarBuilder::from_varmap(&vm, DType::F32, &dev))?;
        let got = fast.activations(&x)?;
        for (g, w) in got.maps.iter().zip(&want.maps) {
            assert!(close(g, w)?, "{kernels}: a conv activation differs");
        }
        assert!(close(&got.neurons, &want.neurons)?, "{kernels}: neurons");
        for (g, w) in got.hidden.iter().zip(&want.hidden) {
            assert!(close(g, w)?, "{kernels}: a hidden layer differs");
        }
    }
    Ok(())
}

/// Every reader of a policy (predictions, the viewer, the driver) takes `[forward, turn]`:
/// a configuration of another action count is refused when the policy is built, not a panic
/// later.
#[test]
fn a_policy_of_other_than_two_actions_is_refused() {
    for action_dim in [0, 1, 3] {
        let vm = VarMap::new();
        let vb = VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu);
        let config = PolicyConfig {
            action_dim,
            ..PolicyConfig::paper()
        };
        let e = Policy::new(&config, vb).err().map(|e| e.to_string());
        assert!(
            e.as_deref().is_some_and(|e| e.contains("action_dim is")),
            "{action_dim}: {e:?}"
        );
    }
}

/// A configuration read from a file may hold any number: sizes that overflow are an error,
/// and the parameter bound that `Run::open` checks against the checkpoint's bytes is exact
/// for the weights and saturates to `None`.
#[test]
fn configurations_from_a_file_are_sized_without_overflow() {
    let paper = PolicyConfig::paper();
    // 16·3·8·8 + 32·16·4·4 + 64·32·4·4 + 128·64·4·4 + 128·128·3·3 + 128·128 + 128·128 + 128·4
    assert_eq!(paper.min_parameters(), Some(355_840));
    let mut padded = paper.clone();
    padded.convs[0].padding = usize::MAX;
    assert!(padded.feature_sizes().is_err());
    let mut wide = paper.clone();
    wide.convs[0].out = usize::MAX;
    assert_eq!(wide.min_parameters(), None);
}

#[test]
fn paper_network_has_the_pytorch_names_and_shapes() {
    let vm = VarMap::new();
    let vb = VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu);
    let policy = Policy::new(&PolicyConfig::paper(), vb).expect("policy");
    assert_eq!(
        PolicyConfig::paper().feature_sizes(),
        Ok(vec![24, 12, 6, 3, 1])
    );
    let x = Tensor::zeros((2, 3, 96, 96), DType::F32, &Device::Cpu).expect("x");
    let g = policy.forward(&x).expect("forward");
    assert_eq!(g.mean.dims(), &[2, 2]);
    assert_eq!(g.log_std.dims(), &[2, 2]);
    let data = vm.data().lock().expect("lock");
    let mut names: Vec<&String> = data.keys().collect();
    names.sort();
    let expected = [
        "conv1.bias",
        "conv1.weight",
        "conv2.bias",
        "conv2.weight",
        "conv3.bias",
        "conv3.weight",
        "conv4.bias",
        "conv4.weight",
        "conv5.bias",
        "conv5.weight",
        "fc1.bias",
        "fc1.weight",
        "fc2.bias",
        "fc2.weight",
        "fc3.bias",
        "fc3.weight",
        "fcnorm1.bias",
        "fcnorm1.weight",
        "fcnorm2.bias",
        "fcnorm2.weight",
        "norm1.bias",
        "norm1.weight",
        "norm2.bias",
        "norm2.weight",
        "norm3.bias",
        "norm3.weight",
        "norm4.bias",
        "norm4.weight",
        "norm5.bias",
        "norm5.weight",
    ];
    assert_eq!(names, expected);
    assert_eq!(data["conv1.weight"].dims(), &[16, 3, 8, 8]);
    assert_eq!(data["fc3.weight"].dims(), &[4, 128]);
}

#[test]
fn log_prob_is_the_diagonal_gaussian_density() {
    let dev = Device::Cpu;
    let g = Gaussian {
        mean: Tensor::new(&[[0.5f32, -0.2]], &dev).expect("m"),
        log_std: Tensor::new(&[[-1.0f32, 0.3]], &dev).expect("s"),
    };
    let a = Tensor::new(&[[0.7f32, 0.1]], &dev).expect("a");
    let got: Vec<f32> = g.log_prob(&a).expect("logp").to_vec1().expect("v");
    let pdf = |x: f64, m: f64, ls: f64| {
        let s = ls.exp();
        -0.5 * ((x - m) / s).powi(2) - ls - 0.5 * (2.0 * std::f64::consts::PI).ln()
    };
    let want = pdf(0.7, 0.5, -1.0) + pdf(0.1, -0.2, 0.3);
    assert!((got[0] as f64 - want).abs() < 1e-5, "{} vs {want}", got[0]);
}

#[test]
fn norms_normalise_and_pass_gradients() {
    let dev = Device::Cpu;
    let vm = VarMap::new();
    let vb = VarBuilder::from_varmap(&vm, DType::F32, &dev);
    let ln = LayerNorm::new(4, 1e-5, vb.pp("ln")).expect("ln");
    let x = candle_core::Var::new(&[[1.0f32, 2.0, 3.0, 6.0]], &dev).expect("x");
    let y = ln.forward(x.as_tensor()).expect("y");
    let v: Vec<f32> = y.flatten_all().expect("f").to_vec1().expect("v");
    assert!(v.iter().sum::<f32>().abs() < 1e-5);
    let grads = (y.sqr().expect("sq") * Tensor::new(&[[1.0f32, 0.0, 0.0, 0.0]], &dev).expect("w"))
        .expect("mul")
        .sum_all()
        .expect("sum")
        .backward()
        .expect("backward");
    let g = grads
        .get(x.as_tensor())
        .expect("gradient reaches the input");
    assert!(
        g.abs()
            .expect("abs")
            .sum_all()
            .expect("s")
            .to_scalar::<f32>()
            .expect("scalar")
            > 0.0
    );
    let inorm = InstanceNorm::new(2, 1e-5, vb.pp("in")).expect("in");
    let img = Tensor::arange(0f32, 16.0, &dev)
        .expect("a")
        .reshape((1, 2, 2, 4))
        .expect("r");
    let out: Vec<f32> = inorm
        .forward(&img)
        .expect("in")
        .flatten_all()
        .expect("f")
        .to_vec1()
        .expect("v");
    let first: f32 = out[..8].iter().sum();
    assert!(first.abs() < 1e-4, "per-channel mean {first}");
}
