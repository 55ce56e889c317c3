//! Back-projection kernels over a sampling table: the full volume (parity/debug path), the fused
//! bird's-eye map (max over z; the volume is never stored) and height columns at given cells.
//!
//! Each kernel splits its output into disjoint chunks (an x row, a column) that rayon workers
//! own, so no synchronisation is needed. The heatmaps were checked when they were prepared
//! (finite, bounded), so every output is finite.

use rayon::prelude::*;

use crate::error::{CoreError, Result};
use crate::heatmaps::{clamp_to_unit, Heatmaps};
use crate::sampling::{max_into, TapReader};
use crate::simd::{call_best, isa_variants, with_channels, Channels};
use crate::table::SamplingTable;

fn check_matches(table: &SamplingTable, heatmaps: &Heatmaps) -> Result<()> {
    let [w, h] = table.heatmap_size;
    if heatmaps.views != table.num_views || heatmaps.width != w || heatmaps.height != h {
        return Err(CoreError::new(
            "heatmaps",
            format!(
                "expected (V={}, H={h}, W={w}, J) as the table was built for, got ({}, {}, {}, {})",
                table.num_views, heatmaps.views, heatmaps.height, heatmaps.width, heatmaps.joints
            ),
        ));
    }
    Ok(())
}

/// How many taps ahead (in the table's order) the gathers prefetch their heatmap windows: about
/// the taps of 3 voxels, enough to cover a miss to L3 or memory (measured: 8-32 differ by little).
const PREFETCH_DISTANCE: usize = 16;

/// Aggregated, clamped value of every joint at one voxel, written to `out` (`c.lanes()` long;
/// lanes past the joints are padding).
#[inline(always)]
fn voxel_values<C: Channels>(
    c: C,
    table: &SamplingTable,
    heatmaps: &Heatmaps,
    voxel: usize,
    out: &mut [f32],
) {
    let out = &mut out[..c.lanes()];
    out.fill(0.0);
    let reader = TapReader::new(heatmaps, c);
    let (taps, range) = (table.taps(), table.tap_range(voxel));
    for (index, tap) in taps[range.clone()].iter().enumerate() {
        if let Some(ahead) = taps.get(range.start + index + PREFETCH_DISTANCE) {
            reader.prefetch(ahead.pixel);
        }
        reader.accumulate(out, tap);
        // Keeps the accumulator in memory between taps. Left free, the compiler holds it in
        // registers split into a shuffled mix of vector widths, and the bird's-eye map ran 1.8x
        // slower (`kernel_once bev 100`: 1.50 s -> 0.82 s of CPU with this line).
        std::hint::black_box(&mut *out);
    }
    clamp_to_unit(out);
}

/// `(positions, lanes)` with `channels <= lanes` used -> `(channels, positions)`.
pub fn channels_first(data: &[f32], lanes: usize, channels: usize) -> Vec<f32> {
    let mut out = vec![0.0; data.len() / lanes * channels];
    channels_first_into(data, lanes, &mut out);
    out
}

/// As [`channels_first`], into `out` (`channels * positions` long). In blocks of positions, so
/// that each block's strided reads stay in L1 while every channel's writes are sequential (one
/// pass over the whole input per channel read it from L2 15 times for 15 joints).
pub fn channels_first_into(data: &[f32], lanes: usize, out: &mut [f32]) {
    const BLOCK: usize = 64;
    let positions = data.len() / lanes;
    let channels = out.len() / positions.max(1);
    for first in (0..positions).step_by(BLOCK) {
        let count = BLOCK.min(positions - first);
        let block = &data[first * lanes..(first + count) * lanes];
        for c in 0..channels {
            let row = &mut out[c * positions + first..][..count];
            for (value, pixel) in row.iter_mut().zip(block.chunks_exact(lanes)) {
                *value = pixel[c];
            }
        }
    }
}

/// Fills one z column of the lane-strided volume.
#[inline(always)]
fn volume_column<C: Channels>(
    c: C,
    table: &SamplingTable,
    heatmaps: &Heatmaps,
    column: usize,
    out: &mut [f32],
) {
    let nz = table.space.voxels[2];
    for (iz, values) in out.chunks_exact_mut(c.lanes()).enumerate() {
        voxel_values(c, table, heatmaps, column * nz + iz, values);
    }
}
isa_variants!(volume_column => volume_column_avx512, volume_column_avx2;
    (table: &SamplingTable, heatmaps: &Heatmaps, column: usize, out: &mut [f32]) -> ());

fn volume_with<C: Channels>(c: C, table: &SamplingTable, heatmaps: &Heatmaps) -> Vec<f32> {
    let lanes = c.lanes();
    let mut lane_strided = vec![0.0f32; table.space.num_voxels() * lanes];
    lane_strided
        .par_chunks_mut(lanes * table.space.voxels[2])
        .enumerate()
        .for_each(|(column, out)| {
            call_best!(
                volume_column,
                volume_column_avx512,
                volume_column_avx2,
                c,
                (table, heatmaps, column, out)
            )
        });
    channels_first(&lane_strided, lanes, c.count())
}

/// The full volume `(J, X, Y, Z)`.
pub fn volume(table: &SamplingTable, heatmaps: &Heatmaps) -> Result<Vec<f32>> {
    check_matches(table, heatmaps)?;
    Ok(with_channels!(
        heatmaps.joints,
        volume_with(table, heatmaps)
    ))
}

/// One x row of the lane-strided bird's-eye map: `row` is `(Y, lanes)`.
#[inline(always)]
fn bev_row<C: Channels>(
    c: C,
    table: &SamplingTable,
    heatmaps: &Heatmaps,
    ix: usize,
    row: &mut [f32],
) {
    let [_, ny, nz] = table.space.voxels;
    let lanes = c.lanes();
    let mut values = vec![0.0f32; lanes];
    for (iy, column_max) in row.chunks_exact_mut(lanes).enumerate() {
        let first_voxel = (ix * ny + iy) * nz;
        for voxel in first_voxel..first_voxel + nz {
            voxel_values(c, table, heatmaps, voxel, &mut values);
            max_into(column_max, &values);
        }
    }
}
isa_variants!(bev_row => bev_row_avx512, bev_row_avx2;
    (table: &SamplingTable, heatmaps: &Heatmaps, ix: usize, row: &mut [f32]) -> ());

fn bev_with<C: Channels>(c: C, table: &SamplingTable, heatmaps: &Heatmaps) -> Vec<f32> {
    let lanes = c.lanes();
    let [nx, ny, _] = table.space.voxels;
    let mut lane_strided = vec![0.0f32; nx * ny * lanes];
    lane_strided
        .par_chunks_mut(ny * lanes)
        .enumerate()
        .for_each(|(ix, row)| {
            call_best!(
                bev_row,
                bev_row_avx512,
                bev_row_avx2,
                c,
                (table, heatmaps, ix, row)
            )
        });
    channels_first(&lane_strided, lanes, c.count())
}

/// The bird's-eye map `(J, X, Y)`: the max over z of the volume, without storing the volume.
pub fn bev(table: &SamplingTable, heatmaps: &Heatmaps) -> Result<Vec<f32>> {
    check_matches(table, heatmaps)?;
    Ok(with_channels!(heatmaps.joints, bev_with(table, heatmaps)))
}

/// Height columns `(K, J, Z)` at the given `(ix, iy)` cells, without the volume.
pub fn columns(table: &SamplingTable, heatmaps: &Heatmaps, cells: &[[i64; 2]]) -> Result<Vec<f32>> {
    check_matches(table, heatmaps)?;
    let [nx, ny, nz] = table.space.voxels;
    for (k, &[ix, iy]) in cells.iter().enumerate() {
        if !(0..nx as i64).contains(&ix) || !(0..ny as i64).contains(&iy) {
            return Err(CoreError::new(
                format!("cells[{k}]"),
                format!("expected 0 <= ix < {nx} and 0 <= iy < {ny}, got ({ix}, {iy})"),
            ));
        }
    }
    // A column is small (Z voxels): no need for compile-time joint counts or SIMD variants.
    let joints = heatmaps.joints;
    let c = crate::simd::Dynamic(joints);
    let mut out = vec![0.0f32; cells.len() * joints * nz];
    out.par_chunks_mut(joints * nz)
        .zip(cells.par_iter())
        .for_each(|(column, &[ix, iy])| {
            let mut values = vec![0.0f32; c.lanes()];
            let first_voxel = (ix as usize * ny + iy as usize) * nz;
            for iz in 0..nz {
                voxel_values(c, table, heatmaps, first_voxel + iz, &mut values);
                for (j, &v) in values[..joints].iter().enumerate() {
                    column[j * nz + iz] = v;
                }
            }
        });
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::heatmaps::Layout::ChannelLast;
    use crate::sampling::Aggregation;
    use crate::space::Space;
    use crate::testing::{brute_force_sample, heatmap_values, ring_rig};

    const LIMIT: usize = 1 << 30;

    fn check_kernels(views: usize, joints: usize, aggregation: Aggregation) {
        let rig = ring_rig(views, [37, 29]);
        let space =
            Space::new([3000.0, 2600.0, 1800.0], [100.0, -50.0, 900.0], [11, 9, 6]).unwrap();
        let table = SamplingTable::build(&rig, space, aggregation, LIMIT).unwrap();
        let data = heatmap_values(&rig, joints);
        let heatmaps =
            Heatmaps::prepare(&data, [views, 29, 37, joints], ChannelLast, &rig, LIMIT).unwrap();
        let volume = volume(&table, &heatmaps).unwrap();
        let bev = bev(&table, &heatmaps).unwrap();
        let cells = [[0, 0], [10, 8], [5, 3]];
        let columns = columns(&table, &heatmaps, &cells).unwrap();
        let [nx, ny, nz] = space.voxels;
        let mut checked_nonzero = 0;
        for ix in 0..nx {
            for iy in 0..ny {
                let mut column_max = vec![0.0f64; joints];
                for iz in 0..nz {
                    let expected = brute_force_sample(
                        &rig,
                        aggregation,
                        &data,
                        joints,
                        space.voxel_centre([ix, iy, iz]),
                    );
                    for j in 0..joints {
                        let got = volume[((j * nx + ix) * ny + iy) * nz + iz] as f64;
                        assert!(
                            (got - expected[j]).abs() < 1e-5,
                            "volume ({ix},{iy},{iz}) j{j}: {got} vs {}",
                            expected[j]
                        );
                        column_max[j] = column_max[j].max(expected[j]);
                        checked_nonzero += (expected[j] > 0.0) as usize;
                        if let Some(k) = cells.iter().position(|&c| c == [ix as i64, iy as i64]) {
                            let got = columns[(k * joints + j) * nz + iz] as f64;
                            assert!((got - expected[j]).abs() < 1e-5);
                        }
                    }
                }
                for j in 0..joints {
                    assert!((bev[(j * nx + ix) * ny + iy] as f64 - column_max[j]).abs() < 1e-5);
                }
            }
        }
        assert!(checked_nonzero > nx * ny * nz * joints / 2);
    }

    #[test]
    fn kernels_match_brute_force_for_fixed_and_dynamic_joint_counts() {
        for joints in [1, 15, 17, 20] {
            for aggregation in [Aggregation::Mean, Aggregation::Visible] {
                check_kernels(4, joints, aggregation);
            }
        }
    }

    #[test]
    fn mismatched_heatmaps_and_cells_are_errors() {
        let rig = ring_rig(3, [37, 29]);
        let space = Space::new([3000.0; 3], [0.0; 3], [4, 4, 4]).unwrap();
        let table = SamplingTable::build(&rig, space, Aggregation::Mean, LIMIT).unwrap();
        let other = ring_rig(3, [36, 29]);
        let data = heatmap_values(&other, 2);
        let heatmaps =
            Heatmaps::prepare(&data, [3, 29, 36, 2], ChannelLast, &other, LIMIT).unwrap();
        assert_eq!(bev(&table, &heatmaps).unwrap_err().argument, "heatmaps");
        let data = heatmap_values(&rig, 2);
        let heatmaps = Heatmaps::prepare(&data, [3, 29, 37, 2], ChannelLast, &rig, LIMIT).unwrap();
        assert_eq!(
            columns(&table, &heatmaps, &[[4, 0]]).unwrap_err().argument,
            "cells[0]"
        );
    }

    #[test]
    fn table_over_the_memory_limit_fails_before_allocating() {
        let rig = ring_rig(3, [37, 29]);
        let space = Space::new([3000.0; 3], [0.0; 3], [100, 100, 100]).unwrap();
        let err = SamplingTable::build(&rig, space, Aggregation::Mean, 1 << 20).unwrap_err();
        assert!(err.message.contains("MiB"), "{err}");
    }
}
