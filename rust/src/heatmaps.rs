//! A borrowed, validated stack of channel-last heatmaps `(V, H, W, J)`.

use crate::error::{CoreError, Result};
use crate::views::Rig;

#[derive(Debug, Clone, Copy)]
pub struct Heatmaps<'a> {
    pub data: &'a [f32],
    pub views: usize,
    pub height: usize,
    pub width: usize,
    pub joints: usize,
}

impl<'a> Heatmaps<'a> {
    /// Checks that `data` is a C-contiguous `(V, H, W, J)` stack matching the rig.
    pub fn new(data: &'a [f32], shape: [usize; 4], rig: &Rig) -> Result<Self> {
        let [views, height, width, joints] = shape;
        let expected = [rig.num_views(), rig.heatmap_size[1], rig.heatmap_size[0]];
        if [views, height, width] != expected || joints == 0 {
            return Err(CoreError::new(
                "heatmaps",
                format!(
                    "expected shape (V={}, H={}, W={}, J>0) channel-last, got {shape:?}",
                    expected[0], expected[1], expected[2]
                ),
            ));
        }
        if data.len() != shape.iter().product::<usize>() {
            return Err(CoreError::new(
                "heatmaps",
                format!("shape {shape:?} does not match {} values", data.len()),
            ));
        }
        Ok(Self {
            data,
            views,
            height,
            width,
            joints,
        })
    }

    /// Distance in floats between vertically neighbouring pixels.
    #[inline]
    pub fn row_stride(&self) -> usize {
        self.width * self.joints
    }
}

/// Clamps aggregated values to [0, 1] in place; returns false if any of the first `joints` was
/// NaN or Inf (the lanes past them are padding). The finiteness test is a max-reduction of the
/// exponent bits (all ones only for NaN and Inf) so that it vectorises.
#[inline(always)]
pub fn clamp_unit(values: &mut [f32], joints: usize) -> bool {
    const EXPONENT: u32 = 0x7f80_0000;
    let mut largest_exponent = 0u32;
    for v in &values[..joints] {
        largest_exponent = largest_exponent.max(v.to_bits() & EXPONENT);
    }
    clamp_to_unit(values);
    largest_exponent != EXPONENT
}

/// Clamps to [0, 1] in place, with comparisons (not `f32::clamp`) so that it vectorises; callers
/// check finiteness first.
#[inline(always)]
pub fn clamp_to_unit(values: &mut [f32]) {
    for v in values.iter_mut() {
        let clamped = if *v < 0.0 { 0.0 } else { *v };
        *v = if clamped > 1.0 { 1.0 } else { clamped };
    }
}

pub fn non_finite_error() -> CoreError {
    CoreError::new(
        "heatmaps",
        "expected finite values, but a sampled pixel holds NaN or Inf",
    )
}
