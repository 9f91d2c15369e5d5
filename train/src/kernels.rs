//! Which kernels run the policy's convolutional trunk: chosen explicitly in the
//! [`crate::PolicyConfig`], so that tests, benchmarks and a debugging user can run each set
//! and compare them, and production takes the fastest this CPU has.

use serde::{Deserialize, Serialize};

/// A kernel set for the convolutional trunk.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Kernels {
    /// The fastest this CPU has: [`Kernels::Avx512`] with AVX-512F (its forward and input
    /// gradient for calls of at least 256 output pixels; smaller ones are quicker on GEMM),
    /// else [`Kernels::Gemm`].
    #[default]
    Auto,
    /// Our direct AVX-512 convolution kernels wherever they cover the shape, GEMM elsewhere.
    Avx512,
    /// Our im2col + GEMM convolutions for every layer.
    Gemm,
    /// candle's own `conv2d` with the norms written from tensor ops: the reference the others
    /// are tested and benchmarked against.
    Candle,
}

/// Below this many output pixels in one call (a frame or two through the late layers) the
/// direct forward, which streams its whole kernel once per pixel tile and transposes it
/// first, is slower than GEMM (measured on the policy's layers, BENCHMARKS.md).
#[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
pub(crate) const DIRECT_MIN_PIXELS: usize = 256;

/// How a convolution call is computed, once the kernel set is resolved for this CPU.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum ConvPath {
    /// im2col + GEMM.
    Gemm,
    /// The direct AVX-512 kernels for calls of at least `min_pixels` output pixels.
    #[cfg(target_arch = "x86_64")]
    Direct {
        /// Smaller calls take GEMM.
        min_pixels: usize,
    },
}

impl Kernels {
    /// Every set, in the order a report lists them.
    pub const ALL: [Kernels; 4] = [
        Kernels::Auto,
        Kernels::Avx512,
        Kernels::Gemm,
        Kernels::Candle,
    ];

    /// Whether this CPU runs the set.
    pub fn available(self) -> bool {
        self != Kernels::Avx512 || has_avx512()
    }

    /// The set's name as the CLI spells it.
    pub fn name(self) -> &'static str {
        match self {
            Kernels::Auto => "auto",
            Kernels::Avx512 => "avx512",
            Kernels::Gemm => "gemm",
            Kernels::Candle => "candle",
        }
    }

    /// The convolution path of our own sets on this CPU; an error for [`Kernels::Avx512`] on
    /// a CPU without AVX-512F. (`Candle` takes no path of ours; it maps to GEMM here.)
    pub(crate) fn conv_path(self) -> candle_core::Result<ConvPath> {
        #[cfg(target_arch = "x86_64")]
        match self {
            Kernels::Auto if has_avx512() => {
                return Ok(ConvPath::Direct {
                    min_pixels: DIRECT_MIN_PIXELS,
                });
            }
            Kernels::Avx512 if has_avx512() => return Ok(ConvPath::Direct { min_pixels: 1 }),
            _ => {}
        }
        match self {
            Kernels::Avx512 => candle_core::bail!("kernels avx512: this CPU has no AVX-512F"),
            _ => Ok(ConvPath::Gemm),
        }
    }
}

impl std::str::FromStr for Kernels {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        Kernels::ALL
            .into_iter()
            .find(|k| k.name() == s)
            .ok_or_else(|| format!("unknown kernel set {s:?}: auto, avx512, gemm or candle"))
    }
}

impl std::fmt::Display for Kernels {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Whether the CPU has AVX-512F, which the direct kernels need (checked at run time: the
/// binary also runs on CPUs without it).
pub(crate) fn has_avx512() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512f")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// The kernel sets of `sets` that this CPU runs, for a test that loops over them. It says on
/// stderr which ran and which were skipped (written past the test harness's capture, so the
/// log of a passing run shows it too).
#[cfg(test)]
pub(crate) fn sets_for_test(test: &str, sets: &[Kernels]) -> Vec<Kernels> {
    use std::io::Write;
    let (ran, skipped): (Vec<Kernels>, Vec<Kernels>) = sets.iter().partition(|k| k.available());
    let names = |v: &[Kernels]| v.iter().map(|k| k.name()).collect::<Vec<_>>().join(", ");
    let mut line = match ran.is_empty() {
        true => format!("{test}: no kernel set ran"),
        false => format!("{test}: kernels {} ran", names(&ran)),
    };
    if !skipped.is_empty() {
        line.push_str(&format!(
            "; SKIPPED {} (this CPU lacks them)",
            names(&skipped)
        ));
    }
    let _ = writeln!(std::io::stderr(), "{line}");
    ran
}
