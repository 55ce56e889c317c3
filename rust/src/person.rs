//! Person planes: for each proposal, an N^3 cube centred on it, zero outside the proposal's box in
//! x and y (full height), max-projected to the xy, xz and yz planes. Only voxels inside the box are
//! sampled and the cube is never stored; the projection is computed on the fly, incrementally in
//! the voxel index (camera coordinates are affine in it).

use nalgebra::Vector3;
use rayon::prelude::*;

use crate::backproject::channels_first;
use crate::error::{ensure_finite, CoreError, Result};
use crate::heatmaps::{clamp_unit, non_finite_error, Heatmaps};
use crate::sampling::{accumulate_tap, Aggregation, Tap};
use crate::table::{voxel_taps, MAX_VIEWS};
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
    let tolerance = 1e-6 * spacing;
    let first = ((lo - tolerance - origin) / spacing).ceil().max(0.0);
    let last = ((hi + tolerance - origin) / spacing).floor().min((n - 1) as f64);
    (first <= last).then(|| (first as usize, last as usize))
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

/// Channel-last planes of one proposal, accumulated over the x rows a worker handled.
struct PlaneParts {
    xy: Vec<f32>,
    xz: Vec<f32>,
    yz: Vec<f32>,
    finite: bool,
}

impl PlaneParts {
    fn zeros(n: usize, joints: usize) -> Self {
        let len = n * n * joints;
        Self {
            xy: vec![0.0; len],
            xz: vec![0.0; len],
            yz: vec![0.0; len],
            finite: true,
        }
    }

    fn merge(mut self, other: Self) -> Self {
        for (plane, other_plane) in [
            (&mut self.xy, &other.xy),
            (&mut self.xz, &other.xz),
            (&mut self.yz, &other.yz),
        ] {
            for (a, &b) in plane.iter_mut().zip(other_plane) {
                *a = a.max(b);
            }
        }
        self.finite &= other.finite;
        self
    }
}

/// Per view, camera coordinates of voxel (0, 0, 0) and the step per voxel index along x, y, z.
struct IncrementalProjection {
    base: Vec<Vector3<f64>>,
    steps: Vec<[Vector3<f64>; 3]>,
}

impl IncrementalProjection {
    fn new(rig: &Rig, origin: [f64; 3], spacing: f64) -> Self {
        let origin = Vector3::new(origin[0], origin[1], origin[2]);
        let base = rig.views.iter().map(|v| v.camera.to_camera(&origin)).collect();
        let steps = rig
            .views
            .iter()
            .map(|v| [0, 1, 2].map(|a| v.camera.r.column(a) * spacing))
            .collect();
        Self { base, steps }
    }

    #[inline]
    fn camera_point(&self, view: usize, i: usize, j: usize, k: usize) -> Vector3<f64> {
        let [sx, sy, sz] = &self.steps[view];
        self.base[view] + sx * i as f64 + sy * j as f64 + sz * k as f64
    }
}

fn planes_of_one_proposal(
    rig: &Rig,
    aggregation: Aggregation,
    heatmaps: &Heatmaps,
    proposal: &Proposal,
    cube: &Cube,
    bounds: Option<&Bounds>,
) -> PlaneParts {
    let (n, joints) = (cube.voxels, heatmaps.joints);
    let spacing = cube.spacing();
    let origin = proposal.centre.map(|c| c - cube.size_mm / 2.0);
    // Voxels kept: inside the box in x and y (all of z), and inside the bounds if given.
    let mut ranges = [(0usize, n - 1); 3];
    for axis in 0..3 {
        let (mut lo, mut hi) = (f64::NEG_INFINITY, f64::INFINITY);
        if axis < 2 {
            let half = proposal.box_size[axis] / 2.0;
            (lo, hi) = (proposal.centre[axis] - half, proposal.centre[axis] + half);
        }
        if let Some(b) = bounds {
            (lo, hi) = (lo.max(b.min[axis]), hi.min(b.max[axis]));
        }
        match index_range(origin[axis], spacing, n, lo, hi) {
            Some(r) => ranges[axis] = r,
            None => return PlaneParts::zeros(n, joints),
        }
    }
    let [(i0, i1), (j0, j1), (k0, k1)] = ranges;
    let projection = IncrementalProjection::new(rig, origin, spacing);
    let stride = heatmaps.row_stride();
    (i0..=i1)
        .into_par_iter()
        .fold(
            || PlaneParts::zeros(n, joints),
            |mut parts, i| {
                let mut taps = [Tap::default(); MAX_VIEWS];
                let mut values = vec![0.0f32; joints];
                for j in j0..=j1 {
                    for k in k0..=k1 {
                        let count = voxel_taps(rig, aggregation, |v| projection.camera_point(v, i, j, k), &mut taps);
                        values.fill(0.0);
                        for tap in &taps[..count] {
                            accumulate_tap(&mut values, heatmaps.data, tap, joints, stride);
                        }
                        let xy = &mut parts.xy[(i * n + j) * joints..][..joints];
                        let xz = &mut parts.xz[(i * n + k) * joints..][..joints];
                        let yz = &mut parts.yz[(j * n + k) * joints..][..joints];
                        for c in 0..joints {
                            let v = clamp_unit(values[c], &mut parts.finite);
                            xy[c] = xy[c].max(v);
                            xz[c] = xz[c].max(v);
                            yz[c] = yz[c].max(v);
                        }
                    }
                }
                parts
            },
        )
        .reduce(|| PlaneParts::zeros(n, joints), PlaneParts::merge)
}

/// Bytes of the `(K, 3, J, N, N)` output.
pub fn required_bytes(num_proposals: usize, joints: usize, cube: &Cube) -> usize {
    num_proposals * 3 * joints * cube.voxels * cube.voxels * std::mem::size_of::<f32>()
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
    if rig.num_views() > MAX_VIEWS {
        return Err(CoreError::new("rig", format!("expected at most {MAX_VIEWS} views")));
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
    let per_proposal: Vec<PlaneParts> = proposals
        .par_iter()
        .map(|p| planes_of_one_proposal(rig, aggregation, heatmaps, p, &cube, bounds.as_ref()))
        .collect();
    if per_proposal.iter().any(|p| !p.finite) {
        return Err(non_finite_error());
    }
    let mut planes = Vec::with_capacity(needed / std::mem::size_of::<f32>());
    for parts in &per_proposal {
        for plane in [&parts.xy, &parts.xz, &parts.yz] {
            planes.extend(channels_first(plane, heatmaps.joints));
        }
    }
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
        assert_eq!(index_range(-1000.0, d, 64, f64::NEG_INFINITY, f64::INFINITY), Some((0, 63)));
        assert_eq!(index_range(-1000.0, d, 64, -1000.0, 1000.0), Some((0, 63)));
        assert_eq!(index_range(-1000.0, d, 64, 5000.0, 6000.0), None);
        assert_eq!(index_range(-1000.0, d, 64, 1.0, 2.0), None);
    }
}
