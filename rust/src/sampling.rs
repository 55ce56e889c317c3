//! Bilinear taps with zero padding and align-corners semantics (as `grid_sample` with
//! `align_corners=True, padding_mode="zeros"`), and how views are combined.

use crate::error::{CoreError, Result};
use crate::heatmaps::Heatmaps;
use crate::simd::Channels;

/// How the per-view samples of one voxel are combined.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Aggregation {
    /// Mean over all views; views the voxel does not project into contribute 0
    /// (Faster VoxelPose).
    Mean,
    /// Mean over the views in which the voxel projects inside the original image (VoxelPose).
    Visible,
}

impl Aggregation {
    pub fn parse(name: &str) -> Result<Self> {
        match name {
            "mean" => Ok(Self::Mean),
            "visible" => Ok(Self::Visible),
            other => Err(CoreError::new(
                "aggregation",
                format!("expected \"mean\" or \"visible\", got {other:?}"),
            )),
        }
    }
}

/// Four bilinear taps of one voxel in one view: the pixel index (in the stacked `V*H*W` pixel
/// grid) of the top-left tap and the weights of top-left, top-right, bottom-left, bottom-right,
/// already multiplied by the view-aggregation factor. All four taps are always in bounds: taps
/// that fall outside the heatmap get weight 0 and the 2x2 window is shifted inside.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Tap {
    pub pixel: u32,
    pub w: [f32; 4],
}

/// 1D part of a tap: the first of two neighbouring in-bounds indices and their weights.
#[inline]
fn axis_taps(coord: f64, size: usize) -> Option<(usize, f64, f64)> {
    if !(coord > -1.0 && coord < size as f64) {
        return None; // no tap inside the heatmap (also catches NaN)
    }
    let floor = coord.floor();
    let frac = coord - floor;
    let first = floor as i64;
    Some(if first < 0 {
        (0, frac, 0.0) // tap -1 is padding; tap 0 gets `frac`
    } else if first as usize >= size - 1 {
        (size - 2, 0.0, 1.0 - frac) // tap `size` is padding
    } else {
        (first as usize, 1.0 - frac, frac)
    })
}

/// The taps of heatmap coordinate (hx, hy) in view `view` of `height x width` heatmaps, with
/// weights scaled by `scale`; `None` when every tap is padding.
#[inline]
pub fn bilinear_tap(
    view: usize,
    hx: f64,
    hy: f64,
    width: usize,
    height: usize,
    scale: f64,
) -> Option<Tap> {
    let (x0, wx0, wx1) = axis_taps(hx, width)?;
    let (y0, wy0, wy1) = axis_taps(hy, height)?;
    let pixel = (view * height + y0) * width + x0;
    Some(Tap {
        pixel: pixel as u32,
        w: [wy0 * wx0, wy0 * wx1, wy1 * wx0, wy1 * wx1].map(|w| flush_tiny((scale * w) as f32)),
    })
}

/// Heatmap values and tap weights below 2^-60 in magnitude are treated as 0. Gaussian heatmap
/// tails are full of subnormal floats, and arithmetic on subnormals is ~100x slower on x86
/// (it made the bird's-eye map 5x slower on real heatmaps). The test is on the exponent bits, so
/// it is itself fast, and with both factors >= 2^-60 every product stays a normal float. NaN and
/// Inf pass through (and are rejected when heatmaps are prepared). The change to any output is
/// < 1e-17.
const SMALLEST_KEPT_EXPONENT_BITS: u32 = (127 - 60) << 23;

#[inline(always)]
pub fn flush_tiny(x: f32) -> f32 {
    if (x.to_bits() & 0x7f80_0000) >= SMALLEST_KEPT_EXPONENT_BITS {
        x
    } else {
        0.0
    }
}

/// `max` for values known not to be NaN; unlike `f32::max` / `f64::max` it compiles to one vector
/// instruction.
#[inline(always)]
pub fn fast_max<T: PartialOrd>(a: T, b: T) -> T {
    if a > b {
        a
    } else {
        b
    }
}

/// `maxima[i] = max(maxima[i], values[i])` for values that are `>= 0` or `-0` (clamped kernel
/// outputs, maxima starting at 0). For such floats the numeric order is the order of their bits
/// read as `i32` (-0 reads as the smallest), and the integer max compiles to one instruction and a
/// plain store. `fast_max(*m, v)` here was compiled into a compare and a conditional store
/// (`vmaskmovps` on AVX2), slow on AMD's AVX2 cores (15% of the person planes' time on an EPYC).
#[inline(always)]
pub fn max_into(maxima: &mut [f32], values: &[f32]) {
    for (m, &v) in maxima.iter_mut().zip(values) {
        debug_assert!(
            *m >= 0.0 && v >= 0.0,
            "max_into takes values >= 0, got {m} and {v}"
        );
        *m = f32::from_bits((m.to_bits() as i32).max(v.to_bits() as i32) as u32);
    }
}

/// Reads the 2x2 pixel windows of bilinear taps from prepared heatmaps, for the gather loops:
/// `acc[j] += sum of the four weighted taps of lane j`, four multiply-adds per lane vector and no
/// per-tap bounds checks (they were a quarter of the instructions of the gather).
///
/// The taps are in bounds by construction (see [`Tap`]) and the values are already flushed and
/// checked when they were prepared. As a guard that costs one scalar `min` per tap, the window is
/// clamped to the last one that fits, so even a wrong pixel index could never read outside the
/// heatmaps.
#[derive(Clone, Copy)]
pub struct TapReader<'a, C: Channels> {
    values: &'a [f32],
    row_stride: usize,
    /// The largest top-left pixel whose 2x2 window lies inside `values`.
    last_top_left: usize,
    channels: C,
}

impl<'a, C: Channels> TapReader<'a, C> {
    #[inline(always)]
    pub fn new(heatmaps: &'a Heatmaps, channels: C) -> Self {
        let lanes = channels.lanes();
        assert_eq!(
            heatmaps.lanes, lanes,
            "prepared lanes must match the kernel's"
        );
        let (values, row_stride) = (heatmaps.values(), heatmaps.row_stride());
        // A window spans two pixels on two rows: it fits when its top-left pixel p satisfies
        // (p + 2) * lanes + row_stride <= len (len and row_stride are multiples of lanes).
        // Heatmaps are at least 2 x 2 (checked by `Rig`); checked arithmetic all the same, so that
        // a stack without a window panics here instead of wrapping into an unchecked read.
        let last_top_left = values
            .len()
            .checked_sub(row_stride + 2 * lanes)
            .map(|free| free / lanes)
            .expect("prepared heatmaps hold at least one 2x2 window");
        Self {
            values,
            row_stride,
            last_top_left,
            channels,
        }
    }

    /// Asks the CPU to start loading the 2x2 window at top-left pixel `pixel` into L1 (a hint:
    /// no effect on results; the index is clamped as in `accumulate`). The bird's-eye map's
    /// gathers jump between five views' heatmaps (10 MB) in an order the hardware prefetchers
    /// cannot follow, so it prefetches the windows of the taps a few voxels ahead (2.5x faster
    /// on an AVX2 EPYC). The person planes do not: their gathers stay in L1/L2, and prefetching
    /// made them 20% slower.
    #[inline(always)]
    pub fn prefetch(&self, pixel: u32) {
        #[cfg(target_arch = "x86_64")]
        {
            use std::arch::x86_64::{_mm_prefetch, _MM_HINT_T0};
            let lanes = self.channels.lanes();
            let top = (pixel as usize).min(self.last_top_left) * lanes;
            let base = self.values.as_ptr();
            // One prefetch per 64-byte line of the window's two rows (2 * lanes floats each).
            for row in [top, top + self.row_stride] {
                for line in (0..2 * lanes).step_by(16) {
                    // SAFETY: a prefetch never faults and does not change memory; the address is
                    // inside `values` by the same bound as in `accumulate`.
                    unsafe { _mm_prefetch::<_MM_HINT_T0>(base.add(row + line) as *const i8) };
                }
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        let _ = pixel;
    }

    /// `acc[..lanes] += ` the weighted sum of the 2x2 window of `tap`.
    #[inline(always)]
    pub fn accumulate(&self, acc: &mut [f32], tap: &Tap) {
        self.accumulate_with::<false>(acc, tap)
    }

    /// [`Self::accumulate`] with fused multiply-adds when `FUSED` (only where the `fma` target
    /// feature is enabled; the sums round differently, by a few ulp).
    #[inline(always)]
    pub fn accumulate_with<const FUSED: bool>(&self, acc: &mut [f32], tap: &Tap) {
        let lanes = self.channels.lanes();
        let top = (tap.pixel as usize).min(self.last_top_left) * lanes;
        let bottom = top + self.row_stride;
        // SAFETY: top <= last_top_left * lanes, and `new` chose last_top_left so that
        // (last_top_left + 2) * lanes + row_stride <= values.len(); hence both
        // top..top + 2 * lanes and bottom..bottom + 2 * lanes are inside `values`.
        let (upper, lower) = unsafe {
            (
                self.values.get_unchecked(top..top + 2 * lanes),
                self.values.get_unchecked(bottom..bottom + 2 * lanes),
            )
        };
        if FUSED {
            accumulate_lanes_fused(&mut acc[..lanes], upper, lower, tap.w);
        } else {
            accumulate_lanes(&mut acc[..lanes], upper, lower, tap.w);
        }
    }
}

/// `acc[j] += w[0] * upper[j] + w[1] * upper[n + j] + w[2] * lower[j] + w[3] * lower[n + j]`,
/// `n = acc.len()`. A function of its own, with the slices as arguments, so that the compiler
/// knows they do not alias and vectorises it.
#[inline(always)]
fn accumulate_lanes(acc: &mut [f32], upper: &[f32], lower: &[f32], w: [f32; 4]) {
    let n = acc.len();
    let (tl, tr) = upper.split_at(n);
    let (bl, br) = lower.split_at(n);
    let [w0, w1, w2, w3] = w;
    for j in 0..n {
        acc[j] += w0 * tl[j] + w1 * tr[j] + w2 * bl[j] + w3 * br[j];
    }
}

/// [`accumulate_lanes`] as four chained fused multiply-adds (one rounding each instead of two):
/// only for code compiled with the `fma` target feature, where `mul_add` is one instruction (a
/// library call elsewhere).
#[inline(always)]
fn accumulate_lanes_fused(acc: &mut [f32], upper: &[f32], lower: &[f32], w: [f32; 4]) {
    let n = acc.len();
    let (tl, tr) = upper.split_at(n);
    let (bl, br) = lower.split_at(n);
    let [w0, w1, w2, w3] = w;
    for j in 0..n {
        acc[j] = w3.mul_add(
            br[j],
            w2.mul_add(bl[j], w1.mul_add(tr[j], w0.mul_add(tl[j], acc[j]))),
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::heatmaps::Layout;
    use crate::simd::Dynamic;

    /// Brute-force bilinear sample with zero padding.
    fn sample(img: &[f32], w: usize, h: usize, x: f64, y: f64) -> f64 {
        let (x0, y0) = (x.floor() as i64, y.floor() as i64);
        let mut s = 0.0;
        for (dy, wy) in [(0, 1.0 - (y - y0 as f64)), (1, y - y0 as f64)] {
            for (dx, wx) in [(0, 1.0 - (x - x0 as f64)), (1, x - x0 as f64)] {
                let (xi, yi) = (x0 + dx, y0 + dy);
                if xi >= 0 && yi >= 0 && (xi as usize) < w && (yi as usize) < h {
                    s += wx * wy * img[yi as usize * w + xi as usize] as f64;
                }
            }
        }
        s
    }

    #[test]
    fn taps_match_brute_force_bilinear_including_borders() {
        let (w, h) = (5, 4);
        let img: Vec<f32> = (0..w * h).map(|i| 1.0 + i as f32 * 0.37).collect();
        let rig = crate::testing::ring_rig(1, [w, h]);
        let shape = [1, h, w, 1];
        let heatmaps = Heatmaps::prepare(&img, shape, Layout::ChannelLast, &rig, 1 << 20).unwrap();
        let coords = [
            -1.5, -1.0, -0.999, -0.25, 0.0, 0.5, 2.3, 3.0, 3.999, 4.0, 4.2, 4.99, 5.0, 6.0,
        ];
        for &x in &coords {
            for &y in &coords {
                let expected = sample(&img, w, h, x, y);
                let got = match bilinear_tap(0, x, y, w, h, 1.0) {
                    None => 0.0,
                    Some(t) => {
                        let mut acc = [0.0f32; 8];
                        TapReader::new(&heatmaps, Dynamic(1)).accumulate(&mut acc, &t);
                        acc[0] as f64
                    }
                };
                assert!(
                    (got - expected).abs() < 1e-5,
                    "({x}, {y}): {got} vs {expected}"
                );
            }
        }
    }

    #[test]
    fn max_into_is_the_float_max_of_non_negative_values() {
        let above = |x: f32| f32::from_bits(x.to_bits() + 1); // the next float up
        let values = [0.0f32, -0.0, 1e-30, 2.5e-7, 0.3, above(0.3), 0.9999999, 1.0];
        for &a in &values {
            let mut maxima = [a; 9];
            let others: Vec<f32> = values.iter().copied().chain([a]).collect();
            max_into(&mut maxima, &others);
            for (&got, &b) in maxima.iter().zip(&others) {
                assert_eq!(got, a.max(b), "max({a}, {b})");
            }
        }
    }

    #[test]
    fn aggregation_names() {
        assert_eq!(Aggregation::parse("mean").unwrap(), Aggregation::Mean);
        assert_eq!(Aggregation::parse("visible").unwrap(), Aggregation::Visible);
        assert_eq!(
            Aggregation::parse("max").unwrap_err().argument,
            "aggregation"
        );
    }
}
