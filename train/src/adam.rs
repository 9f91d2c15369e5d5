//! Adam (Kingma & Ba), as PyTorch's `torch.optim.Adam` with no weight decay.
//!
//! Written here rather than using `candle_nn::AdamW`: that optimiser keeps its moment estimates
//! private, so a run resumed from a checkpoint could not continue to the same weights; these
//! moments are saved beside the model.

use std::collections::HashMap;
use std::path::Path;

use candle_core::backprop::GradStore;
use candle_core::{Result, Tensor, Var};

/// Adam hyper-parameters.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AdamConfig {
    /// Learning rate.
    pub lr: f64,
    /// First-moment decay.
    pub beta1: f64,
    /// Second-moment decay.
    pub beta2: f64,
    /// Denominator epsilon.
    pub eps: f64,
}

impl AdamConfig {
    /// PyTorch's defaults with learning rate `lr`.
    pub fn with_lr(lr: f64) -> Self {
        AdamConfig {
            lr,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        }
    }
}

/// The optimiser over named variables.
pub struct Adam {
    config: AdamConfig,
    vars: Vec<(String, Var)>,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
    step: u64,
}

impl Adam {
    /// An optimiser over `vars`, moments at zero.
    pub fn new(mut vars: Vec<(String, Var)>, config: AdamConfig) -> Result<Self> {
        vars.sort_by(|a, b| a.0.cmp(&b.0));
        let zeros = |v: &Var| v.as_tensor().zeros_like();
        let m = vars
            .iter()
            .map(|(_, v)| zeros(v))
            .collect::<Result<Vec<_>>>()?;
        let v = vars
            .iter()
            .map(|(_, v)| zeros(v))
            .collect::<Result<Vec<_>>>()?;
        Ok(Adam {
            config,
            vars,
            m,
            v,
            step: 0,
        })
    }

    /// Steps taken.
    pub fn steps(&self) -> u64 {
        self.step
    }

    /// One update from `grads`; variables without a gradient are left alone.
    pub fn step(&mut self, grads: &GradStore) -> Result<()> {
        self.step += 1;
        let AdamConfig {
            lr,
            beta1,
            beta2,
            eps,
        } = self.config;
        let bc1 = 1.0 - beta1.powi(self.step as i32);
        let bc2 = 1.0 - beta2.powi(self.step as i32);
        for (i, (_, var)) in self.vars.iter().enumerate() {
            let Some(g) = grads.get(var.as_tensor()) else {
                continue;
            };
            self.m[i] = ((&self.m[i] * beta1)? + (g * (1.0 - beta1))?)?;
            self.v[i] = ((&self.v[i] * beta2)? + (g.sqr()? * (1.0 - beta2))?)?;
            let denom = ((&self.v[i] / bc2)?.sqrt()? + eps)?;
            let update = ((&self.m[i] / bc1)? / denom)?;
            var.set(&(var.as_tensor() - (update * lr)?)?)?;
        }
        Ok(())
    }

    /// Saves the moments and the step count (safetensors) to `path`.
    pub fn save(&self, path: &Path) -> Result<()> {
        let mut tensors: HashMap<String, Tensor> = HashMap::new();
        for (i, (name, _)) in self.vars.iter().enumerate() {
            tensors.insert(format!("m.{name}"), self.m[i].clone());
            tensors.insert(format!("v.{name}"), self.v[i].clone());
        }
        let device = self
            .m
            .first()
            .map(|t| t.device().clone())
            .unwrap_or(candle_core::Device::Cpu);
        tensors.insert("step".into(), Tensor::new(&[self.step as i64], &device)?);
        candle_core::safetensors::save(&tensors, path)
    }

    /// Restores what [`Adam::save`] wrote.
    pub fn load(&mut self, path: &Path) -> Result<()> {
        let device = self
            .m
            .first()
            .map(|t| t.device().clone())
            .unwrap_or(candle_core::Device::Cpu);
        let tensors = candle_core::safetensors::load(path, &device)?;
        let get = |k: &str| {
            tensors
                .get(k)
                .cloned()
                .ok_or_else(|| candle_core::Error::msg(format!("{}: no {k}", path.display())))
        };
        // Moments of another shape or type would fail the first step, naming no file.
        let like = |k: &str, var: &Tensor| {
            let t = get(k)?;
            match (t.dims() == var.dims(), t.dtype() == var.dtype()) {
                (true, true) => Ok(t),
                _ => Err(candle_core::Error::msg(format!(
                    "{}: {k} is {:?} {:?}, the parameter {:?} {:?}",
                    path.display(),
                    t.dtype(),
                    t.dims(),
                    var.dtype(),
                    var.dims()
                ))),
            }
        };
        for (i, (name, var)) in self.vars.iter().enumerate() {
            self.m[i] = like(&format!("m.{name}"), var.as_tensor())?;
            self.v[i] = like(&format!("v.{name}"), var.as_tensor())?;
        }
        self.step = get("step")?
            .to_vec1::<i64>()?
            .first()
            .copied()
            .unwrap_or(0)
            .max(0) as u64;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device};

    #[test]
    fn first_steps_match_pytorch() {
        // torch.optim.Adam([p], lr=0.1) on loss = sum(p^2) from p = [1, -2], by hand from its
        // documented update: step 1 moves each by lr (m̂/√v̂ = ±1), step 2 by
        // 0.1 * (0.36/0.19) / sqrt(0.007236/0.001999) = 0.0995878 and 0.1 * 3.894737/3.901232.
        let p = Var::new(&[1.0f64, -2.0], &Device::Cpu).expect("p");
        let mut adam =
            Adam::new(vec![("p".into(), p.clone())], AdamConfig::with_lr(0.1)).expect("adam");
        for want in [[0.9, -1.9], [0.800_412_2, -1.800_166_5]] {
            let grads = p
                .as_tensor()
                .sqr()
                .expect("sq")
                .sum_all()
                .expect("sum")
                .backward()
                .expect("bwd");
            adam.step(&grads).expect("step");
            let got: Vec<f64> = p.as_tensor().to_vec1().expect("v");
            for (g, w) in got.iter().zip(want) {
                assert!((g - w).abs() < 1e-6, "{got:?} vs {want:?}");
            }
        }
        assert_eq!(adam.steps(), 2);
    }

    /// Moments saved for one parameter shape restore into the same, and are refused, naming
    /// the file, for another.
    #[test]
    fn moments_of_another_shape_are_refused_on_load() {
        let adam_of = |n: usize| {
            let p = Var::zeros(n, DType::F32, &Device::Cpu).expect("p");
            Adam::new(vec![("p".into(), p)], AdamConfig::with_lr(0.1)).expect("adam")
        };
        let tmp = tempfile::tempdir().expect("tmp");
        let path = tmp.path().join("optimizer.safetensors");
        adam_of(3).save(&path).expect("save");
        adam_of(3).load(&path).expect("the same shape");
        let e = adam_of(4)
            .load(&path)
            .expect_err("another shape")
            .to_string();
        assert!(
            e.contains("optimizer.safetensors") && e.contains("m.p"),
            "{e}"
        );
    }
}
