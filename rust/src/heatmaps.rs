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
/// NaN or Inf (the lanes past them are padding). Written with comparisons and a count so that it
/// vectorises.
#[inline(always)]
pub fn clamp_unit(values: &mut [f32], joints: usize) -> bool {
    let mut non_finite = 0u32;
    for (k, v) in values.iter_mut().enumerate() {
        non_finite += (!v.is_finite() & (k < joints)) as u32;
        let clamped = if *v < 0.0 { 0.0 } else { *v };
        *v = if clamped > 1.0 { 1.0 } else { clamped };
    }
    non_finite == 0
}

pub fn non_finite_error() -> CoreError {
    CoreError::new(
        "heatmaps",
        "expected finite values, but a sampled pixel holds NaN or Inf",
    )
}
