//! Compile-time joint counts and run-time instruction-set dispatch for the hot loops.
//!
//! The gather loops are generic over [`Channels`]: with [`Fixed`] the joint count is a constant,
//! so the per-joint loop is fully unrolled and vectorised without a remainder loop; [`Dynamic`]
//! handles any other count. Each per-chunk worker is also compiled three times (baseline x86-64,
//! AVX2+FMA, AVX-512) by [`isa_variants!`] and [`call_best!`] picks the best the CPU supports, so a
//! portable wheel still runs 16-lane code where it can.

use std::sync::OnceLock;

/// How many joint channels a heatmap pixel holds, and how many lanes the kernels process.
///
/// The kernels work on `lanes()` = the count rounded up to a multiple of 8, the pixel stride of
/// prepared heatmaps (`heatmaps.rs`), so that every per-joint loop is whole vectors with no scalar
/// remainder (15 joints: 16 lanes, one AVX-512 register). The extra lanes are zero and are never
/// written to an output.
pub trait Channels: Copy + Send + Sync {
    fn count(self) -> usize;
    fn lanes(self) -> usize;
}

/// A joint count known at compile time.
#[derive(Debug, Clone, Copy)]
pub struct Fixed<const J: usize>;

impl<const J: usize> Channels for Fixed<J> {
    #[inline(always)]
    fn count(self) -> usize {
        J
    }
    #[inline(always)]
    fn lanes(self) -> usize {
        crate::heatmaps::lanes_for(J)
    }
}

/// A joint count known only at run time.
#[derive(Debug, Clone, Copy)]
pub struct Dynamic(pub usize);

impl Channels for Dynamic {
    #[inline(always)]
    fn count(self) -> usize {
        self.0
    }
    #[inline(always)]
    fn lanes(self) -> usize {
        crate::heatmaps::lanes_for(self.0)
    }
}

/// Calls `$f::<C>($args)` with `C` fixed for the common joint counts (15 Panoptic, 17 COCO,
/// 14 Shelf) and dynamic otherwise.
macro_rules! with_channels {
    ($joints:expr, $f:ident($($arg:expr),*)) => {
        match $joints {
            14 => $f($crate::simd::Fixed::<14>, $($arg),*),
            15 => $f($crate::simd::Fixed::<15>, $($arg),*),
            17 => $f($crate::simd::Fixed::<17>, $($arg),*),
            n => $f($crate::simd::Dynamic(n), $($arg),*),
        }
    };
}
pub(crate) use with_channels;

/// The instruction sets the workers are compiled for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Isa {
    Baseline,
    Avx2,
    Avx512,
}

impl Isa {
    /// How benchmarks and logs name the path.
    pub fn name(self) -> &'static str {
        match self {
            Isa::Baseline => "baseline",
            Isa::Avx2 => "avx2",
            Isa::Avx512 => "avx512",
        }
    }
}

/// The best instruction set of this CPU (detected once).
pub fn best_isa() -> Isa {
    isa_choice().0
}

/// The instruction set the kernels run with and why: which CPU features were found or missing
/// (detected once).
pub fn isa_choice() -> &'static (Isa, String) {
    static CHOICE: OnceLock<(Isa, String)> = OnceLock::new();
    CHOICE.get_or_init(detect)
}

#[cfg(target_arch = "x86_64")]
fn detect() -> (Isa, String) {
    let features = [
        ("avx512f", std::is_x86_feature_detected!("avx512f")),
        ("avx512vl", std::is_x86_feature_detected!("avx512vl")),
        ("avx512bw", std::is_x86_feature_detected!("avx512bw")),
        ("avx512dq", std::is_x86_feature_detected!("avx512dq")),
        ("avx2", std::is_x86_feature_detected!("avx2")),
        ("fma", std::is_x86_feature_detected!("fma")),
    ];
    let missing = |names: &[&str]| -> Vec<&str> {
        features
            .iter()
            .filter(|(name, found)| names.contains(name) && !found)
            .map(|(name, _)| *name)
            .collect()
    };
    let avx2 = missing(&["avx2", "fma"]);
    if !avx2.is_empty() {
        let reason = format!("x86-64 without {}", avx2.join(", "));
        return (Isa::Baseline, reason);
    }
    let avx512 = missing(&["avx512f", "avx512vl", "avx512bw", "avx512dq"]);
    if avx512.is_empty() {
        let reason = "the CPU has avx512f, avx512vl, avx512bw, avx512dq, avx2 and fma".to_string();
        (Isa::Avx512, reason)
    } else {
        let reason = format!("the CPU has avx2 and fma but not {}", avx512.join(", "));
        (Isa::Avx2, reason)
    }
}

#[cfg(not(target_arch = "x86_64"))]
fn detect() -> (Isa, String) {
    (
        Isa::Baseline,
        "not an x86-64 CPU (portable code, compiler-vectorised)".to_string(),
    )
}

/// Defines `$avx512` and `$avx2`: copies of the `#[inline(always)]` generic worker `$generic`
/// compiled with those target features.
macro_rules! isa_variants {
    ($generic:ident => $avx512:ident, $avx2:ident; ($($arg:ident: $ty:ty),*) -> $ret:ty) => {
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx512f,avx512vl,avx512bw,avx512dq,avx2,fma")]
        fn $avx512<C: $crate::simd::Channels>(c: C, $($arg: $ty),*) -> $ret {
            $generic(c, $($arg),*)
        }
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2,fma")]
        fn $avx2<C: $crate::simd::Channels>(c: C, $($arg: $ty),*) -> $ret {
            $generic(c, $($arg),*)
        }
    };
}
pub(crate) use isa_variants;

/// Calls the variant of a worker defined by [`isa_variants!`] that matches [`best_isa`].
macro_rules! call_best {
    ($generic:ident, $avx512:ident, $avx2:ident, $c:expr, ($($arg:expr),*)) => {{
        match $crate::simd::best_isa() {
            // SAFETY: `best_isa` returns `Avx512` only after `is_x86_feature_detected!` confirmed
            // every feature `$avx512` is compiled with, so executing it is defined behaviour.
            #[cfg(target_arch = "x86_64")]
            $crate::simd::Isa::Avx512 => unsafe { $avx512($c, $($arg),*) },
            // SAFETY: as above, for the AVX2 and FMA features of `$avx2`.
            #[cfg(target_arch = "x86_64")]
            $crate::simd::Isa::Avx2 => unsafe { $avx2($c, $($arg),*) },
            _ => $generic($c, $($arg),*),
        }
    }};
}
pub(crate) use call_best;
