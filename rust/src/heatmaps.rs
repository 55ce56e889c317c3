//! Heatmaps prepared for sampling, once per frame and shared by every kernel of that frame.
//!
//! The prepared stack is channel-last `(V, H, W, lanes)`: each pixel holds its joints followed by
//! zeros up to `lanes` (the joint count rounded up to a multiple of 8), and the buffer starts on a
//! 64-byte boundary, so with 15 joints every pixel is exactly one aligned cache line and one
//! AVX-512 register. Values below 2^-60 in magnitude are flushed to 0 here (see
//! [`flush_tiny`]), and every value is checked once (finite, magnitude <= [`MAX_ABS_VALUE`]), so
//! the gather loops of the kernels are a plain multiply-add per lane with no per-tap tests.

use rayon::prelude::*;

use crate::error::{CoreError, Result};
use crate::sampling::flush_tiny;
use crate::views::Rig;

/// Largest accepted magnitude of a heatmap value. A voxel sums at most 4 taps in each of at most
/// `MAX_VIEWS` views with weights <= 1, so with this bound no sum can overflow to infinity, and a
/// finite input always gives finite outputs (heatmaps are normally within [0, 1]).
pub const MAX_ABS_VALUE: f32 = 1e30;

/// How the caller's heatmap array is laid out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Layout {
    /// `(V, H, W, J)`.
    ChannelLast,
    /// `(V, J, H, W)`, as 2D networks produce them.
    ChannelFirst,
}

/// Lanes per pixel of the prepared stack for `joints` joints.
#[inline(always)]
pub const fn lanes_for(joints: usize) -> usize {
    joints.div_ceil(8) * 8
}

/// 16 floats on a 64-byte boundary: the storage unit, so that pixel `p` of a 16-lane stack is
/// cache line `p`.
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C, align(64))]
struct CacheLine([f32; 16]);

/// A validated, prepared stack of heatmaps (see the module documentation).
#[derive(Debug, Clone)]
pub struct Heatmaps {
    lines: Vec<CacheLine>,
    pub views: usize,
    pub height: usize,
    pub width: usize,
    pub joints: usize,
    pub lanes: usize,
}

impl Heatmaps {
    /// Prepares `data`, a C-contiguous `(V, H, W, J)` (channel-last) or `(V, J, H, W)`
    /// (channel-first) stack matching the rig; fails before allocating if the prepared copy would
    /// need more than `memory_limit_bytes`.
    pub fn prepare(
        data: &[f32],
        shape: [usize; 4],
        layout: Layout,
        rig: &Rig,
        memory_limit_bytes: usize,
    ) -> Result<Self> {
        let [views, height, width, joints] = match layout {
            Layout::ChannelLast => shape,
            Layout::ChannelFirst => [shape[0], shape[2], shape[3], shape[1]],
        };
        let expected = [rig.num_views(), rig.heatmap_size[1], rig.heatmap_size[0]];
        if [views, height, width] != expected || joints == 0 {
            let [v, h, w] = expected;
            let wanted = match layout {
                Layout::ChannelLast => format!("(V={v}, H={h}, W={w}, J>0) channel-last"),
                Layout::ChannelFirst => format!("(V={v}, J>0, H={h}, W={w}) channel-first"),
            };
            return Err(CoreError::new(
                "heatmaps",
                format!("expected shape {wanted}, got {shape:?}"),
            ));
        }
        if data.len() != shape.iter().product::<usize>() {
            return Err(CoreError::new(
                "heatmaps",
                format!("shape {shape:?} does not match {} values", data.len()),
            ));
        }
        let lanes = lanes_for(joints);
        let pixels = views * height * width;
        let needed = pixels * lanes * std::mem::size_of::<f32>();
        if needed > memory_limit_bytes {
            return Err(CoreError::new(
                "heatmaps",
                format!(
                    "the prepared copy of {shape:?} needs {:.1} MiB, over the memory limit of {:.1} MiB",
                    needed as f64 / (1 << 20) as f64,
                    memory_limit_bytes as f64 / (1 << 20) as f64
                ),
            ));
        }
        let mut prepared = Self {
            lines: bytemuck::zeroed_vec((pixels * lanes).div_ceil(16)),
            views,
            height,
            width,
            joints,
            lanes,
        };
        let row_len = width * lanes;
        let all_valid = bytemuck::cast_slice_mut::<CacheLine, f32>(&mut prepared.lines)
            [..pixels * lanes]
            .par_chunks_mut(row_len)
            .enumerate()
            .map(|(row, out)| {
                let (v, y) = (row / height, row % height);
                match layout {
                    Layout::ChannelLast => {
                        let input = &data[row * width * joints..][..width * joints];
                        prepare_channel_last_row(input, joints, lanes, out)
                    }
                    Layout::ChannelFirst => {
                        let plane = height * width;
                        let first = v * joints * plane + y * width;
                        let input = |j: usize| &data[first + j * plane..][..width];
                        prepare_channel_first_row(input, joints, lanes, out)
                    }
                }
            })
            .reduce(|| true, |a, b| a && b);
        if !all_valid {
            return Err(first_invalid_value(data, shape, layout));
        }
        Ok(prepared)
    }

    /// The prepared values, `(V, H, W, lanes)`.
    #[inline]
    pub fn values(&self) -> &[f32] {
        &bytemuck::cast_slice::<CacheLine, f32>(&self.lines)
            [..self.views * self.height * self.width * self.lanes]
    }

    /// Distance in floats between vertically neighbouring pixels.
    #[inline]
    pub fn row_stride(&self) -> usize {
        self.width * self.lanes
    }

    /// Bytes held by the prepared copy.
    pub fn nbytes(&self) -> usize {
        self.lines.len() * std::mem::size_of::<CacheLine>()
    }
}

/// Whether `v` may be sampled: finite and within [`MAX_ABS_VALUE`] (NaN fails the comparison).
#[inline(always)]
fn is_valid(v: f32) -> bool {
    v.abs() <= MAX_ABS_VALUE
}

/// One heatmap row, channel-last in and out; returns whether every value was valid. In flat
/// passes over the row (check, copy, flush), which vectorise whatever the joint count.
#[inline(always)]
fn prepare_channel_last_row(input: &[f32], joints: usize, lanes: usize, out: &mut [f32]) -> bool {
    for (pixel, values) in out.chunks_exact_mut(lanes).zip(input.chunks_exact(joints)) {
        pixel[..joints].copy_from_slice(values);
    }
    flush_tiny_in_place(out);
    all_valid(input)
}

/// One heatmap row from `joints` channel-first rows (`input(j)`), transposed.
#[inline(always)]
fn prepare_channel_first_row<'a>(
    input: impl Fn(usize) -> &'a [f32],
    joints: usize,
    lanes: usize,
    out: &mut [f32],
) -> bool {
    let mut valid = true;
    for j in 0..joints {
        let row = input(j);
        valid &= all_valid(row);
        for (pixel, &v) in out.chunks_exact_mut(lanes).zip(row) {
            pixel[j] = v;
        }
    }
    flush_tiny_in_place(out);
    valid
}

#[inline(always)]
fn all_valid(values: &[f32]) -> bool {
    values.iter().fold(true, |ok, &v| ok & is_valid(v))
}

#[inline(always)]
fn flush_tiny_in_place(values: &mut [f32]) {
    for v in values.iter_mut() {
        *v = flush_tiny(*v);
    }
}

/// The error for the first invalid value of `data` (the slow path, only taken on bad input).
fn first_invalid_value(data: &[f32], shape: [usize; 4], layout: Layout) -> CoreError {
    let index = data.iter().position(|&v| !is_valid(v)).unwrap_or(0);
    let [_, d1, d2, d3] = shape;
    let at = [
        index / (d1 * d2 * d3),
        index / (d2 * d3) % d1,
        index / d3 % d2,
        index % d3,
    ];
    let (view, joint, y, x) = match layout {
        Layout::ChannelLast => (at[0], at[3], at[1], at[2]),
        Layout::ChannelFirst => (at[0], at[1], at[2], at[3]),
    };
    CoreError::new(
        "heatmaps",
        format!(
            "expected finite values of magnitude <= {MAX_ABS_VALUE:e}, got {} at view {view}, \
             joint {joint}, pixel (x={x}, y={y})",
            data[index]
        ),
    )
}

/// Clamps aggregated values to [0, 1] in place, with comparisons (not `f32::clamp`) so that it
/// vectorises.
#[inline(always)]
pub fn clamp_to_unit(values: &mut [f32]) {
    for v in values.iter_mut() {
        let clamped = if *v < 0.0 { 0.0 } else { *v };
        *v = if clamped > 1.0 { 1.0 } else { clamped };
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::ring_rig;

    #[test]
    fn both_layouts_give_the_same_padded_flushed_stack() {
        let rig = ring_rig(2, [5, 3]);
        let (views, height, width, joints) = (2, 3, 5, 3);
        let value = |v: usize, y: usize, x: usize, j: usize| {
            if (v + y + x + j) % 7 == 0 {
                1e-30 // flushed to 0
            } else {
                (v * 1000 + y * 100 + x * 10 + j) as f32
            }
        };
        let mut last = Vec::new();
        let mut first = vec![0.0; views * joints * height * width];
        for v in 0..views {
            for y in 0..height {
                for x in 0..width {
                    for j in 0..joints {
                        last.push(value(v, y, x, j));
                        first[((v * joints + j) * height + y) * width + x] = value(v, y, x, j);
                    }
                }
            }
        }
        let a = Heatmaps::prepare(&last, [2, 3, 5, 3], Layout::ChannelLast, &rig, 1 << 20).unwrap();
        let b =
            Heatmaps::prepare(&first, [2, 3, 3, 5], Layout::ChannelFirst, &rig, 1 << 20).unwrap();
        assert_eq!(a.values(), b.values());
        assert_eq!(a.lanes, 8);
        assert_eq!(a.values().as_ptr() as usize % 64, 0);
        for v in 0..views {
            for y in 0..height {
                for x in 0..width {
                    let pixel = &a.values()[((v * height + y) * width + x) * 8..][..8];
                    for (j, &got) in pixel.iter().enumerate() {
                        let expected = match j < joints {
                            true if (v + y + x + j) % 7 != 0 => value(v, y, x, j),
                            _ => 0.0,
                        };
                        assert_eq!(got, expected);
                    }
                }
            }
        }
    }

    #[test]
    fn invalid_values_are_reported_where_they_are() {
        let rig = ring_rig(2, [5, 3]);
        let mut data = vec![0.5f32; 2 * 3 * 5 * 4];
        // channel-first (V=2, J=4, H=3, W=5): view 1, joint 2, y 1, x 3
        data[((4 + 2) * 3 + 1) * 5 + 3] = f32::NAN;
        let e = Heatmaps::prepare(&data, [2, 4, 3, 5], Layout::ChannelFirst, &rig, 1 << 20)
            .unwrap_err();
        assert_eq!(e.argument, "heatmaps");
        assert!(
            e.message
                .contains("NaN at view 1, joint 2, pixel (x=3, y=1)"),
            "{}",
            e.message
        );
        data[((4 + 2) * 3 + 1) * 5 + 3] = 2e30;
        let e = Heatmaps::prepare(&data, [2, 4, 3, 5], Layout::ChannelFirst, &rig, 1 << 20)
            .unwrap_err();
        assert!(e.message.contains("magnitude <= 1e30"), "{}", e.message);
        let e =
            Heatmaps::prepare(&data, [2, 4, 3, 5], Layout::ChannelFirst, &rig, 100).unwrap_err();
        assert!(e.message.contains("over the memory limit"), "{}", e.message);
        let e =
            Heatmaps::prepare(&data, [2, 4, 3, 5], Layout::ChannelLast, &rig, 1 << 20).unwrap_err();
        assert!(e.message.contains("channel-last"), "{}", e.message);
    }
}
