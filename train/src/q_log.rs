//! The Tsallis q-logarithm loss of the paper and the per-sample weight ρ.
//!
//! `ln_q(x) = (x^(1-q) - 1) / (1-q)`, `L_q = -E[ln_q π(a|s)]`. Computed from `logp = ln π` in log
//! space, `x^(1-q) = exp((1-q)·logp)`, so tiny likelihoods never underflow to a division. At q = 1
//! the loss is the limit, ordinary behavioral cloning `-E[logp]`, not a division by zero.
//! Its gradient is `-ρ · ∇logp` per sample with `ρ = π^(1-q)`: samples the policy finds unlikely
//! (the noisy demonstrations) are down-weighted when q < 1.

use candle_core::{Result, Tensor};

/// Below this |1 - q| the q-logarithm is replaced by its limit `ln`.
const Q_ONE: f64 = 1e-9;

/// Checks that `q` is one the method is defined for: `0 < q ≤ 1`. At q ≤ 0 the weight
/// `ρ = π^(1-q)` grows faster than the likelihood itself (the loss rewards nothing), and above 1
/// it weights the least likely samples most, the opposite of ignoring noisy ones.
pub fn check_q(q: f64) -> std::result::Result<(), String> {
    if q.is_finite() && q > 0.0 && q <= 1.0 {
        Ok(())
    } else {
        Err(format!(
            "--q must be in (0, 1] (1 is ordinary behavioral cloning), got {q}"
        ))
    }
}

/// `ln_q(x)` for scalars, from `ln x`.
pub fn q_log_scalar(logp: f64, q: f64) -> f64 {
    let k = 1.0 - q;
    if k.abs() < Q_ONE {
        logp
    } else {
        (k * logp).exp_m1() / k
    }
}

/// `ρ = π^(1-q) = exp((1-q)·logp)` for scalars.
pub fn rho_scalar(logp: f64, q: f64) -> f64 {
    ((1.0 - q) * logp).exp()
}

/// `ρ = π^(1-q) = exp((1-q)·logp)` per sample.
pub fn rho(logp: &Tensor, q: f64) -> Result<Tensor> {
    (logp * (1.0 - q))?.exp()
}

/// `ln_q(π)` per sample, from `logp`.
pub fn q_log(logp: &Tensor, q: f64) -> Result<Tensor> {
    let k = 1.0 - q;
    if k.abs() < Q_ONE {
        return Ok(logp.clone());
    }
    // exp(k·logp) - 1 loses digits when k·logp is near 0, but the gradient, k·exp(k·logp)/k = ρ,
    // is exact, and that is what training uses.
    (rho(logp, q)? - 1.0)? / k
}

/// `L_q = -mean(ln_q π)`.
pub fn q_loss(logp: &Tensor, q: f64) -> Result<Tensor> {
    q_log(logp, q)?.mean_all()?.neg()
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    #[test]
    fn q_log_matches_its_definition() {
        for q in [0.1, 0.5, 0.8, 0.99, 1.5, 2.0] {
            for x in [1e-3, 0.2, 1.0, 3.0, 40.0] {
                let want = (f64::powf(x, 1.0 - q) - 1.0) / (1.0 - q);
                let got = q_log_scalar(f64::ln(x), q);
                assert!(
                    (got - want).abs() <= 1e-9 * want.abs().max(1.0),
                    "q={q} x={x}: {got} vs {want}"
                );
            }
        }
    }

    #[test]
    fn q_to_one_is_the_natural_log() {
        for x in [1e-3f64, 0.5, 7.0] {
            assert_eq!(q_log_scalar(x.ln(), 1.0), x.ln());
            assert!((q_log_scalar(x.ln(), 1.0 - 1e-7) - x.ln()).abs() < 1e-5);
        }
        let t = Tensor::new(&[-3.0f64, 0.0, 2.0], &Device::Cpu).expect("t");
        let v: Vec<f64> = q_log(&t, 1.0).expect("q_log").to_vec1().expect("vec");
        assert_eq!(v, vec![-3.0, 0.0, 2.0]);
    }

    #[test]
    fn gradient_of_q_loss_is_rho_times_gradient_of_nll() {
        // logp = -(a - θ)^2 per sample; compare autograd of L_q with ρ · autograd of L_1.
        let dev = Device::Cpu;
        let a = Tensor::new(&[0.1f64, 1.5, -2.0, 4.0], &dev).expect("a");
        let theta = Var::new(&[0.3f64, 0.3, 0.3, 0.3], &dev).expect("theta");
        let logp = |th: &Tensor| {
            (a.broadcast_sub(th).expect("sub").sqr().expect("sqr"))
                .neg()
                .expect("neg")
        };
        for q in [0.8, 0.5, 0.2] {
            let lp = logp(theta.as_tensor());
            let g_q = q_loss(&lp, q).expect("loss").backward().expect("bwd");
            let g_1 = q_loss(&lp, 1.0).expect("loss").backward().expect("bwd");
            let g_q: Vec<f64> = g_q.get(theta.as_tensor()).expect("g").to_vec1().expect("v");
            let g_1: Vec<f64> = g_1.get(theta.as_tensor()).expect("g").to_vec1().expect("v");
            let r: Vec<f64> = rho(&lp, q).expect("rho").to_vec1().expect("v");
            for i in 0..4 {
                assert!(
                    (g_q[i] - r[i] * g_1[i]).abs() < 1e-12,
                    "q={q} i={i}: {} vs {}",
                    g_q[i],
                    r[i] * g_1[i]
                );
            }
        }
    }
}
