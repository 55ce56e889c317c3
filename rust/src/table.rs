//! The sampling table: for every voxel of a space and every view, the bilinear taps to gather.
//! Built once per (rig, space, heatmap geometry, aggregation) and reused every frame.

use nalgebra::Vector3;
use rayon::prelude::*;

use crate::error::{CoreError, Result};
use crate::sampling::{bilinear_tap, flush_tiny, Aggregation, Tap};
use crate::space::Space;
use crate::views::Rig;

/// Most views one table can hold (the per-voxel tap count is a `u8`).
pub const MAX_VIEWS: usize = 255;

/// Writes the taps of one voxel into `out` (one slot per view) and returns how many were
/// written. `camera_point(v)` gives the voxel in view `v`'s camera coordinates. Weights include
/// the aggregation factor, so a voxel's value is the plain sum of its taps.
#[inline]
pub fn voxel_taps(
    rig: &Rig,
    aggregation: Aggregation,
    camera_point: impl Fn(usize) -> Vector3<f64>,
    out: &mut [Tap],
) -> usize {
    let [width, height] = rig.heatmap_size;
    let mut count = 0;
    let mut views_in_image = 0usize;
    for (v, view) in rig.views.iter().enumerate() {
        let Some(landing) = view.land_camera_point(&camera_point(v)) else {
            continue;
        };
        if aggregation == Aggregation::Visible {
            if !landing.in_image {
                continue;
            }
            views_in_image += 1;
        }
        if let Some(tap) = bilinear_tap(v, landing.hx, landing.hy, width, height, 1.0) {
            out[count] = tap;
            count += 1;
        }
    }
    let denominator = match aggregation {
        Aggregation::Mean => rig.num_views(),
        Aggregation::Visible => views_in_image,
    };
    if count > 0 {
        let scale = 1.0 / denominator as f32;
        for tap in &mut out[..count] {
            tap.w = tap.w.map(|w| flush_tiny(w * scale));
        }
    }
    count
}

#[derive(Debug, Clone)]
pub struct SamplingTable {
    pub space: Space,
    pub aggregation: Aggregation,
    pub num_views: usize,
    /// Heatmap width and height the table was built for.
    pub heatmap_size: [usize; 2],
    /// The taps of every voxel, voxels in (x, y, z) C order, only the (voxel, view) pairs that
    /// land in a heatmap (compact: a frame streams only what it gathers).
    taps: Vec<Tap>,
    /// Voxel `v`'s taps are `taps[starts[v]..starts[v + 1]]`.
    starts: Vec<u32>,
}

impl SamplingTable {
    /// Bytes the build needs at most (every (voxel, view) slot, before compaction).
    pub fn required_bytes(space: &Space, num_views: usize) -> usize {
        space.num_voxels() * (num_views * std::mem::size_of::<Tap>() + 1 + 4)
    }

    /// Builds the table in parallel; fails before allocating when it would exceed
    /// `memory_limit_bytes`.
    pub fn build(
        rig: &Rig,
        space: Space,
        aggregation: Aggregation,
        memory_limit_bytes: usize,
    ) -> Result<Self> {
        let num_views = rig.num_views();
        if num_views > MAX_VIEWS {
            return Err(CoreError::new(
                "rig",
                format!("expected at most {MAX_VIEWS} views, got {num_views}"),
            ));
        }
        let needed = Self::required_bytes(&space, num_views);
        if needed > memory_limit_bytes {
            return Err(CoreError::new(
                "space",
                format!(
                    "the sampling table for {:?} voxels x {num_views} views needs {:.1} MiB, over \
                     the memory limit of {:.1} MiB (raise memory_limit_bytes or use fewer voxels)",
                    space.voxels,
                    needed as f64 / (1 << 20) as f64,
                    memory_limit_bytes as f64 / (1 << 20) as f64
                ),
            ));
        }
        if space.num_voxels() * num_views > u32::MAX as usize {
            return Err(CoreError::new(
                "space",
                format!("expected at most 2^32 (voxel, view) pairs, got {:?} voxels x {num_views} views", space.voxels),
            ));
        }
        let [nx, ny, nz] = space.voxels;
        let mut taps = vec![Tap::default(); space.num_voxels() * num_views];
        let mut counts = vec![0u8; space.num_voxels()];
        taps.par_chunks_mut(nz * num_views)
            .zip(counts.par_chunks_mut(nz))
            .enumerate()
            .for_each(|(column, (column_taps, column_counts))| {
                let (ix, iy) = (column / ny, column % ny);
                debug_assert!(ix < nx);
                for iz in 0..nz {
                    let p = space.voxel_centre([ix, iy, iz]);
                    let world = Vector3::new(p[0], p[1], p[2]);
                    let out = &mut column_taps[iz * num_views..(iz + 1) * num_views];
                    let n = voxel_taps(
                        rig,
                        aggregation,
                        |v| rig.views[v].camera.to_camera(&world),
                        out,
                    );
                    column_counts[iz] = n as u8;
                }
            });
        // Compact the slots into one run per voxel.
        let mut starts = Vec::with_capacity(counts.len() + 1);
        starts.push(0u32);
        let mut compact = Vec::with_capacity(counts.iter().map(|&c| c as usize).sum());
        for (slots, &count) in taps.chunks_exact(num_views).zip(&counts) {
            compact.extend_from_slice(&slots[..count as usize]);
            starts.push(compact.len() as u32);
        }
        Ok(Self {
            space,
            aggregation,
            num_views,
            heatmap_size: rig.heatmap_size,
            taps: compact,
            starts,
        })
    }

    /// Every voxel's taps, voxel after voxel (see [`Self::tap_range`]).
    #[inline]
    pub fn taps(&self) -> &[Tap] {
        &self.taps
    }

    /// Where the taps of voxel `voxel` are in [`Self::taps`].
    #[inline]
    pub fn tap_range(&self, voxel: usize) -> std::ops::Range<usize> {
        self.starts[voxel] as usize..self.starts[voxel + 1] as usize
    }

    /// Bytes held by the table.
    pub fn nbytes(&self) -> usize {
        self.taps.len() * std::mem::size_of::<Tap>()
            + self.starts.len() * std::mem::size_of::<u32>()
    }

    /// Share of (voxel, view) pairs that have taps.
    pub fn occupancy(&self) -> f64 {
        self.taps.len() as f64 / (self.space.num_voxels() * self.num_views).max(1) as f64
    }
}
