//! Person planes: for each proposal, an N^3 cube centred on it, zero outside the proposal's box in
//! x and y (full height), max-projected to the xy, xz and yz planes. Only voxels inside the box are
//! sampled and the cube is never stored; the projection is computed on the fly, incrementally in
//! the voxel index (camera coordinates are affine in it).

use nalgebra::Vector3;
use rayon::prelude::*;

use crate::backproject::channels_first_into;
use crate::camera::MIN_DEPTH_MM;
use crate::error::{ensure_finite, CoreError, Result};
use crate::heatmaps::{clamp_to_unit, Heatmaps};
use crate::sampling::{fast_max, max_into, Aggregation, Tap, TapReader};
use crate::simd::{call_best, with_channels, Channels};
use crate::table::MAX_VIEWS;
use crate::views::Rig;

/// A person proposal: cube centre in world mm and the box width (x) and depth (y) in mm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Proposal {
    pub centre: [f64; 3],
    pub box_size: [f64; 2],
}

/// The person cube: edge length in mm and voxels per axis (centres include both edges).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cube {
    pub size_mm: f64,
    pub voxels: usize,
}

impl Cube {
    pub fn spacing(&self) -> f64 {
        self.size_mm / (self.voxels - 1) as f64
    }
}

/// Axis-aligned world bounds (mm); cube voxels outside them stay 0 (the reference clips the
/// person cube to the capture space).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bounds {
    pub min: [f64; 3],
    pub max: [f64; 3],
}

#[derive(Debug, Clone, PartialEq)]
pub struct PersonPlanes {
    /// `(K, 3, J, N, N)`: plane 0 = xy (max over z), 1 = xz (max over y), 2 = yz (max over x).
    pub planes: Vec<f32>,
    /// `(K, 3)`: world position of each cube's voxel (0, 0, 0).
    pub origins: Vec<f64>,
    /// Distance between voxel centres (mm).
    pub spacing: f64,
}

/// Inclusive voxel-index range of the voxels at `origin + i * spacing` lying in `[lo, hi]`,
/// intersected with `0..n`; `None` when empty.
fn index_range(origin: f64, spacing: f64, n: usize, lo: f64, hi: f64) -> Option<(usize, usize)> {
    // A voxel within 0.1% of a voxel of the boundary counts as inside (absorbs float32 rounding
    // of the caller's centres).
    let tolerance = 1e-3 * spacing;
    let first = ((lo - tolerance - origin) / spacing).ceil().max(0.0);
    let last = ((hi + tolerance - origin) / spacing)
        .floor()
        .min((n - 1) as f64);
    (first <= last).then_some((first as usize, last as usize))
}

fn validate(proposals: &[Proposal], cube: &Cube) -> Result<()> {
    if !(cube.size_mm.is_finite() && cube.size_mm > 0.0) {
        return Err(CoreError::new(
            "cube_size_mm",
            format!("expected a finite size > 0 mm, got {}", cube.size_mm),
        ));
    }
    if !(2..=1024).contains(&cube.voxels) {
        return Err(CoreError::new(
            "cube_voxels",
            format!("expected 2..=1024 voxels per axis, got {}", cube.voxels),
        ));
    }
    for (k, p) in proposals.iter().enumerate() {
        ensure_finite(&format!("centres[{k}]"), &p.centre)?;
        ensure_finite(&format!("box_sizes[{k}]"), &p.box_size)?;
        if p.box_size.iter().any(|&s| s < 0.0) {
            return Err(CoreError::new(
                format!("box_sizes[{k}]"),
                format!("expected box width and depth >= 0 mm, got {:?}", p.box_size),
            ));
        }
    }
    Ok(())
}

/// Lane-strided channel-last planes `(N, N, lanes)` of one proposal (see `Channels::lanes`).
struct ChannelLastPlanes {
    xy: Vec<f32>,
    xz: Vec<f32>,
    yz: Vec<f32>,
    lanes: usize,
}

impl ChannelLastPlanes {
    fn zeros(n: usize, lanes: usize) -> Self {
        let len = n * n * lanes;
        Self {
            xy: vec![0.0; len],
            xz: vec![0.0; len],
            yz: vec![0.0; len],
            lanes,
        }
    }
}

/// What one worker fills: the xy and xz rows of its x range (disjoint from other workers'),
/// and its own partial yz plane over the kept (y, z) block, max-reduced afterwards.
struct RowChunk<'a> {
    first_row: usize,
    xy_rows: &'a mut [f32],
    xz_rows: &'a mut [f32],
    yz_block: Vec<f32>,
}

/// Per view, camera coordinates of voxel (0, 0, 0) and the step per voxel index along x, y, z.
struct IncrementalProjection {
    base: Vec<Vector3<f64>>,
    steps: Vec<[Vector3<f64>; 3]>,
}

impl IncrementalProjection {
    fn new(rig: &Rig, origin: [f64; 3], spacing: f64) -> Self {
        let origin = Vector3::new(origin[0], origin[1], origin[2]);
        let base = rig
            .views
            .iter()
            .map(|v| v.camera.to_camera(&origin))
            .collect();
        let steps = rig
            .views
            .iter()
            .map(|v| [0, 1, 2].map(|a| v.camera.r.column(a) * spacing))
            .collect();
        Self { base, steps }
    }
}

/// The taps of the voxels of one z run in one view (one entry per voxel), and whether each
/// voxel counts towards the view aggregation.
/// Structure of arrays, so that the projection loop writes whole vectors.
struct RunTaps {
    /// Scratch of the projection loops: the voxels' normalised camera coordinates, then their
    /// heatmap coordinates (-2 where a voxel does not count).
    hx: Vec<f64>,
    hy: Vec<f64>,
    pixel: Vec<u32>,
    weights: [Vec<f32>; 4],
    counted: Vec<bool>,
}

impl RunTaps {
    fn new(len: usize) -> Self {
        Self {
            hx: vec![0.0; len],
            hy: vec![0.0; len],
            pixel: vec![0; len],
            weights: [0, 1, 2, 3].map(|_| vec![0.0; len]),
            counted: vec![false; len],
        }
    }
}

/// 1D bilinear taps, branch-free: the first of two neighbouring in-bounds indices and their
/// weights, as `axis_taps` in `sampling.rs` (zero padding, the window shifted inside at the
/// borders) but written as the tent function `weight(i) = max(0, 1 - |coord - i|)` on the clamped
/// window, so that it vectorises with few instructions and needs no inside test: a coordinate at or
/// beyond -1 or `size` gets two zero weights.
#[inline(always)]
fn tent_taps(coord: f64, size: usize) -> (f64, f64, f64) {
    let last_first = (size - 2) as f64;
    let first = fast_max(coord.floor(), 0.0);
    let first = if first > last_first {
        last_first
    } else {
        first
    };
    let offset = coord - first;
    let w0 = fast_max(1.0 - offset.abs(), 0.0);
    let w1 = fast_max(1.0 - (offset - 1.0).abs(), 0.0);
    (first, w0, w1)
}

/// A tap weight computed in f64, as f32; weights below 2^-60 become 0, so that with prepared
/// values (0 or >= 2^-60 in magnitude) every product of the gather is a normal float (see
/// `flush_tiny`).
#[inline(always)]
fn weight_f32(w: f64) -> f32 {
    const SMALLEST_KEPT: f64 = 1.0 / (1u64 << 60) as f64;
    (if w >= SMALLEST_KEPT { w } else { 0.0 }) as f32
}

/// `value as u32` for an integer-valued `0 <= value < 2^32` (a pixel index, below 2^32 by the
/// check in `views.rs`), without the saturating conversion that the compiler does not vectorise:
/// adding 2^52 puts the integer in the low mantissa bits.
#[inline(always)]
fn exact_u32(value: f64) -> u32 {
    const TWO_POW_52: f64 = (1u64 << 52) as f64;
    (value + TWO_POW_52).to_bits() as u32
}

/// Taps of the run `start + t * step`, `t = 0 .. len`, of camera-coordinate points in view `v`,
/// with weights multiplied by `job.weight_scale`; with `VISIBLE` (the "visible" aggregation) also
/// which voxels project inside the image. A voxel that does not count in this view gets zero
/// weights on the view's first window, so the gather needs no branch. Branch-free so that it
/// vectorises over the run (SIMD over z).
#[inline(always)]
fn run_taps<const VISIBLE: bool>(
    job: &CubeJob,
    v: usize,
    start: Vector3<f64>,
    step: Vector3<f64>,
    out: &mut RunTaps,
) {
    let (view, [hw, hh]) = (&job.rig.views[v], job.rig.heatmap_size);
    let weight_scale = job.weight_scale;
    let cam = &view.camera;
    let [k1, k2, p1, p2, k3] = cam.dist;
    // Heatmap coordinates straight from the distorted normalised coordinates: the image ->
    // heatmap affine composed with the intrinsics.
    let a = view.image_to_heatmap;
    let (ax, bx, cx) = (
        a[0] * cam.fx,
        a[1] * cam.fy,
        a[0] * cam.cx + a[1] * cam.cy + a[2],
    );
    let (ay, by, cy) = (
        a[3] * cam.fx,
        a[4] * cam.fy,
        a[3] * cam.cx + a[4] * cam.cy + a[5],
    );
    let (width, height) = (view.image_size[0] as f64, view.image_size[1] as f64);
    let len = out.pixel.len();
    let pixels = &mut out.pixel[..len];
    let [w00, w01, w10, w11] = &mut out.weights;
    let (w00, w01, w10, w11) = (
        &mut w00[..len],
        &mut w01[..len],
        &mut w10[..len],
        &mut w11[..len],
    );
    let counted = &mut out.counted[..len];
    let (hxs, hys) = (&mut out.hx[..len], &mut out.hy[..len]);
    // Three loops (perspective division, distortion, taps), each with few enough constants to
    // stay in the 16 AVX2 registers: in one loop they were spilled (1.2-1.4x slower).
    for t in 0..len {
        let tf = t as f64;
        let z = start.z + tf * step.z;
        // NaN for a point too close or behind: it fails the `r2` test of the next loop.
        let inverse_depth = if z > MIN_DEPTH_MM { 1.0 / z } else { f64::NAN };
        hxs[t] = (start.x + tf * step.x) * inverse_depth;
        hys[t] = (start.y + tf * step.y) * inverse_depth;
    }
    for t in 0..len {
        let (x, y) = (hxs[t], hys[t]);
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        let xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
        let yd = y * radial + 2.0 * p2 * x * y + p1 * (r2 + 2.0 * y * y);
        let valid = r2 <= cam.max_r2;
        let used = if VISIBLE {
            let (u, v_pixel) = (cam.fx * xd + cam.cx, cam.fy * yd + cam.cy);
            valid & (u >= 0.0) & (v_pixel >= 0.0) & (u < width) & (v_pixel < height)
        } else {
            valid
        };
        // A voxel that does not count gets a coordinate whose weights are all 0.
        let hx = if used { ax * xd + bx * yd + cx } else { -2.0 };
        let hy = if used { ay * xd + by * yd + cy } else { -2.0 };
        (hxs[t], hys[t]) = (hx, hy);
        if VISIBLE {
            counted[t] = used;
        }
    }
    for t in 0..len {
        let (hx, hy) = (hxs[t], hys[t]);
        let (x0, wx0, wx1) = tent_taps(hx, hw);
        let (y0, wy0, wy1) = tent_taps(hy, hh);
        let pixel = ((v * hh) as f64 + y0) * hw as f64 + x0;
        pixels[t] = exact_u32(pixel);
        let (wy0, wy1) = (wy0 * weight_scale, wy1 * weight_scale);
        w00[t] = weight_f32(wy0 * wx0);
        w01[t] = weight_f32(wy0 * wx1);
        w10[t] = weight_f32(wy1 * wx0);
        w11[t] = weight_f32(wy1 * wx1);
    }
}

/// Everything the workers of one proposal share.
struct CubeJob<'a> {
    rig: &'a Rig,
    aggregation: Aggregation,
    heatmaps: &'a Heatmaps,
    projection: IncrementalProjection,
    /// Inclusive kept index ranges along x, y, z.
    ranges: [(usize, usize); 3],
    /// Factor of every tap weight: the mean over all views is folded into the weights; the mean
    /// over the views that see a voxel needs their count first (1 here, divided later).
    weight_scale: f64,
    voxels: usize,
}

/// Samples the kept voxels of the cube rows of `chunk` (all kept y and z) and max-reduces them.
#[inline(always)]
fn planes_rows<C: Channels, const FUSED: bool>(c: C, job: &CubeJob, chunk: &mut RowChunk) {
    let lanes = c.lanes();
    let [_, (j0, j1), (k0, k1)] = job.ranges;
    let (n, run) = (job.voxels, k1 - k0 + 1);
    let reader = TapReader::new(job.heatmaps, c);
    let num_views = job.rig.num_views();
    let mut taps = RunTaps::new(run);
    // One accumulator per voxel of the z run: views are gathered one after the other along the
    // run, so consecutive gathers read neighbouring heatmap pixels of the same view.
    let mut values = vec![0.0f32; run * lanes];
    let mut views_counted = vec![0u32; run];
    let mut column_max = vec![0.0f32; lanes];
    let count_views = job.aggregation == Aggregation::Visible;
    let rows = chunk.xy_rows.len() / (n * lanes);
    for row in 0..rows {
        let i = chunk.first_row + row;
        for j in j0..=j1 {
            values.fill(0.0);
            views_counted.fill(0);
            for v in 0..num_views {
                let [sx, sy, sz] = &job.projection.steps[v];
                let start = job.projection.base[v] + sx * i as f64 + sy * j as f64 + sz * k0 as f64;
                let r = &mut taps;
                if count_views {
                    run_taps::<true>(job, v, start, *sz, r);
                    for (count, &counted) in views_counted.iter_mut().zip(&r.counted) {
                        *count += counted as u32;
                    }
                } else {
                    run_taps::<false>(job, v, start, *sz, r);
                }
                // Iterators rather than indices: no bounds checks in the hottest loop.
                let [w0, w1, w2, w3] = &r.weights;
                let weights = w0.iter().zip(w1).zip(w2).zip(w3);
                let voxels = values.chunks_exact_mut(lanes).zip(&r.pixel);
                for ((acc, &pixel), (((&w0, &w1), &w2), &w3)) in voxels.zip(weights) {
                    let tap = Tap {
                        pixel,
                        w: [w0, w1, w2, w3],
                    };
                    reader.accumulate_with::<FUSED>(acc, &tap);
                }
            }
            // Aggregate and clamp the whole run at once, then max-reduce it into the
            // planes with long loops (short per-voxel loops were left scalar by the compiler).
            let run_values = &mut values[..run * lanes];
            if count_views {
                for (voxel, &count) in run_values.chunks_exact_mut(lanes).zip(&views_counted) {
                    let scale = 1.0 / count.max(1) as f32;
                    voxel.iter_mut().for_each(|v| *v *= scale);
                }
            }
            clamp_to_unit(run_values);
            let k_first = (row * n + k0) * lanes;
            max_into(
                &mut chunk.xz_rows[k_first..k_first + run * lanes],
                run_values,
            );
            let block_first = (j - j0) * run * lanes;
            max_into(
                &mut chunk.yz_block[block_first..block_first + run * lanes],
                run_values,
            );
            column_max.fill(0.0);
            for voxel in run_values.chunks_exact(lanes) {
                max_into(&mut column_max, voxel);
            }
            max_into(
                &mut chunk.xy_rows[(row * n + j) * lanes..][..lanes],
                &column_max,
            );
        }
    }
}

/// The SIMD variants of [`planes_rows`] (as `isa_variants!`, with fused multiply-adds in the
/// gather where the CPU has FMA).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512vl,avx512bw,avx512dq,avx2,fma")]
fn planes_rows_avx512<C: Channels>(c: C, job: &CubeJob, chunk: &mut RowChunk) {
    planes_rows::<C, true>(c, job, chunk)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn planes_rows_avx2<C: Channels>(c: C, job: &CubeJob, chunk: &mut RowChunk) {
    planes_rows::<C, true>(c, job, chunk)
}

fn planes_rows_baseline<C: Channels>(c: C, job: &CubeJob, chunk: &mut RowChunk) {
    planes_rows::<C, false>(c, job, chunk)
}

fn planes_with<C: Channels>(c: C, job: &CubeJob) -> ChannelLastPlanes {
    let [(i0, i1), (j0, j1), (k0, k1)] = job.ranges;
    let (n, lanes) = (job.voxels, c.lanes());
    let row_len = n * lanes;
    let rows = i1 - i0 + 1;
    let rows_per_chunk = rows.div_ceil(rayon::current_num_threads().max(1));
    let block_len = (j1 - j0 + 1) * (k1 - k0 + 1) * lanes;
    let mut planes = ChannelLastPlanes::zeros(n, lanes);
    let chunks: Vec<RowChunk> = planes.xy[i0 * row_len..(i1 + 1) * row_len]
        .par_chunks_mut(rows_per_chunk * row_len)
        .zip(planes.xz[i0 * row_len..(i1 + 1) * row_len].par_chunks_mut(rows_per_chunk * row_len))
        .enumerate()
        .map(|(index, (xy_rows, xz_rows))| {
            let mut chunk = RowChunk {
                first_row: i0 + index * rows_per_chunk,
                xy_rows,
                xz_rows,
                yz_block: vec![0.0; block_len],
            };
            call_best!(
                planes_rows_baseline,
                planes_rows_avx512,
                planes_rows_avx2,
                c,
                (job, &mut chunk)
            );
            chunk
        })
        .collect();
    let run = k1 - k0 + 1;
    for chunk in &chunks {
        for j in j0..=j1 {
            let block_row = &chunk.yz_block[(j - j0) * run * lanes..][..run * lanes];
            let plane_row = &mut planes.yz[(j * n + k0) * lanes..][..run * lanes];
            max_into(plane_row, block_row);
        }
    }
    planes
}

fn planes_of_one_proposal(
    rig: &Rig,
    aggregation: Aggregation,
    heatmaps: &Heatmaps,
    proposal: &Proposal,
    cube: &Cube,
    bounds: Option<&Bounds>,
) -> ChannelLastPlanes {
    let (n, joints) = (cube.voxels, heatmaps.joints);
    let spacing = cube.spacing();
    let origin = proposal.centre.map(|c| c - cube.size_mm / 2.0);
    // Voxels kept: inside the box in x and y (all of z), and inside the bounds if given.
    let mut ranges = [(0usize, n - 1); 3];
    for (axis, range) in ranges.iter_mut().enumerate() {
        let (mut lo, mut hi) = (f64::NEG_INFINITY, f64::INFINITY);
        if axis < 2 {
            let half = proposal.box_size[axis] / 2.0;
            (lo, hi) = (proposal.centre[axis] - half, proposal.centre[axis] + half);
        }
        if let Some(b) = bounds {
            (lo, hi) = (lo.max(b.min[axis]), hi.min(b.max[axis]));
        }
        match index_range(origin[axis], spacing, n, lo, hi) {
            Some(r) => *range = r,
            None => return ChannelLastPlanes::zeros(n, joints),
        }
    }
    let job = CubeJob {
        rig,
        aggregation,
        heatmaps,
        projection: IncrementalProjection::new(rig, origin, spacing),
        ranges,
        weight_scale: match aggregation {
            Aggregation::Mean => 1.0 / rig.num_views() as f64,
            Aggregation::Visible => 1.0,
        },
        voxels: n,
    };
    with_channels!(joints, planes_with(&job))
}

/// Bytes of the `(K, 3, J, N, N)` output.
/// Saturating, so that absurd requests fail the memory check instead of wrapping.
pub fn required_bytes(num_proposals: usize, joints: usize, cube: &Cube) -> usize {
    [
        3,
        joints,
        cube.voxels,
        cube.voxels,
        std::mem::size_of::<f32>(),
    ]
    .iter()
    .fold(num_proposals, |a, &b| a.saturating_mul(b))
}

/// The xy, xz and yz planes of every proposal's box-masked cube.
pub fn person_planes(
    rig: &Rig,
    aggregation: Aggregation,
    heatmaps: &Heatmaps,
    proposals: &[Proposal],
    cube: Cube,
    bounds: Option<Bounds>,
    memory_limit_bytes: usize,
) -> Result<PersonPlanes> {
    validate(proposals, &cube)?;
    let expected = [rig.num_views(), rig.heatmap_size[1], rig.heatmap_size[0]];
    if [heatmaps.views, heatmaps.height, heatmaps.width] != expected {
        return Err(CoreError::new(
            "heatmaps",
            format!(
                "expected heatmaps of (V={}, H={}, W={}) for this rig, got ({}, {}, {})",
                expected[0],
                expected[1],
                expected[2],
                heatmaps.views,
                heatmaps.height,
                heatmaps.width
            ),
        ));
    }
    if rig.num_views() > MAX_VIEWS {
        return Err(CoreError::new(
            "rig",
            format!("expected at most {MAX_VIEWS} views"),
        ));
    }
    let needed = required_bytes(proposals.len(), heatmaps.joints, &cube);
    if needed > memory_limit_bytes {
        return Err(CoreError::new(
            "centres",
            format!(
                "planes for {} proposals of {}^3 voxels need {:.1} MiB, over the memory limit of {:.1} MiB",
                proposals.len(),
                cube.voxels,
                needed as f64 / (1 << 20) as f64,
                memory_limit_bytes as f64 / (1 << 20) as f64
            ),
        ));
    }
    let per_proposal: Vec<ChannelLastPlanes> = proposals
        .par_iter()
        .map(|p| planes_of_one_proposal(rig, aggregation, heatmaps, p, &cube, bounds.as_ref()))
        .collect();
    let plane_len = cube.voxels * cube.voxels * heatmaps.joints;
    let mut planes = vec![0.0f32; needed / std::mem::size_of::<f32>()];
    planes
        .par_chunks_mut(plane_len)
        .enumerate()
        .for_each(|(index, out)| {
            let parts = &per_proposal[index / 3];
            let plane = [&parts.xy, &parts.xz, &parts.yz][index % 3];
            channels_first_into(plane, parts.lanes, out);
        });
    let origins = proposals
        .iter()
        .flat_map(|p| p.centre.map(|c| c - cube.size_mm / 2.0))
        .collect();
    Ok(PersonPlanes {
        planes,
        origins,
        spacing: cube.spacing(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn index_range_keeps_voxels_inside_the_interval() {
        // voxels at -1000 + i * 2000/63
        let d = 2000.0 / 63.0;
        assert_eq!(index_range(-1000.0, d, 64, -400.0, 400.0), Some((19, 44)));
        assert_eq!(
            index_range(-1000.0, d, 64, f64::NEG_INFINITY, f64::INFINITY),
            Some((0, 63))
        );
        assert_eq!(index_range(-1000.0, d, 64, -1000.0, 1000.0), Some((0, 63)));
        assert_eq!(index_range(-1000.0, d, 64, 5000.0, 6000.0), None);
        assert_eq!(index_range(-1000.0, d, 64, 1.0, 2.0), None);
    }
}

#[cfg(test)]
mod kernel_tests {
    use super::*;
    use crate::heatmaps::Layout::ChannelLast;
    use crate::testing::{brute_force_sample, heatmap_values, ring_rig};

    #[test]
    fn planes_match_max_projections_of_a_brute_force_masked_cube() {
        let rig = ring_rig(5, [41, 31]);
        let joints = 15;
        let data = heatmap_values(&rig, joints);
        let heatmaps =
            Heatmaps::prepare(&data, [5, 31, 41, 15], ChannelLast, &rig, 1 << 30).unwrap();
        let cube = Cube {
            size_mm: 1800.0,
            voxels: 12,
        };
        let proposals = [
            Proposal {
                centre: [0.0, 100.0, 900.0],
                box_size: [700.0, 1100.0],
            },
            Proposal {
                centre: [-300.0, 0.0, 600.0],
                box_size: [5000.0, 5000.0],
            },
            Proposal {
                centre: [0.0, 0.0, 900.0],
                box_size: [0.0, 0.0],
            },
        ];
        let bounds = Bounds {
            min: [-2000.0, -2000.0, 0.0],
            max: [2000.0, 2000.0, 2000.0],
        };
        for aggregation in [Aggregation::Mean, Aggregation::Visible] {
            for clip in [None, Some(bounds)] {
                let out = person_planes(
                    &rig,
                    aggregation,
                    &heatmaps,
                    &proposals,
                    cube,
                    clip,
                    1 << 30,
                )
                .unwrap();
                let n = cube.voxels;
                for (p, proposal) in proposals.iter().enumerate() {
                    let origin = proposal.centre.map(|c| c - cube.size_mm / 2.0);
                    let mut expected = vec![0.0f64; 3 * joints * n * n];
                    for i in 0..n {
                        for j in 0..n {
                            for k in 0..n {
                                let point = [i, j, k].map(|v| v as f64 * cube.spacing());
                                let point = [0, 1, 2].map(|a| origin[a] + point[a]);
                                let in_box = (0..2).all(|a| {
                                    (point[a] - proposal.centre[a]).abs()
                                        <= proposal.box_size[a] / 2.0 + 1e-6
                                });
                                let in_bounds = clip.is_none_or(|b| {
                                    (0..3).all(|a| point[a] >= b.min[a] && point[a] <= b.max[a])
                                });
                                if !(in_box && in_bounds) {
                                    continue;
                                }
                                let values =
                                    brute_force_sample(&rig, aggregation, &data, joints, point);
                                for (c, &value) in values.iter().enumerate() {
                                    for (plane, (a, b)) in
                                        [(i, j), (i, k), (j, k)].into_iter().enumerate()
                                    {
                                        let e =
                                            &mut expected[((plane * joints + c) * n + a) * n + b];
                                        *e = e.max(value);
                                    }
                                }
                            }
                        }
                    }
                    let got = &out.planes[p * expected.len()..(p + 1) * expected.len()];
                    for (g, e) in got.iter().zip(&expected) {
                        assert!((*g as f64 - e).abs() < 1e-5, "{g} vs {e}");
                    }
                    if proposal.box_size == [0.0, 0.0] {
                        assert!(got.iter().all(|&v| v == 0.0));
                    }
                }
            }
        }
    }
}
