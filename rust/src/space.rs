//! A regular voxel grid over an axis-aligned box of world space.

use crate::error::{ensure_finite, CoreError, Result};

/// Most voxels a space may have (2^32).
pub const MAX_VOXELS: usize = 1 << 32;

/// Voxel centres include both edges of the box, as the reference implementation places them:
/// along each axis, `centre - size/2 + i * size/(n - 1)` for `i` in `0..n`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Space {
    pub size: [f64; 3],
    pub centre: [f64; 3],
    pub voxels: [usize; 3],
}

impl Space {
    pub fn new(size: [f64; 3], centre: [f64; 3], voxels: [usize; 3]) -> Result<Self> {
        ensure_finite("space.size_mm", &size)?;
        ensure_finite("space.center_mm", &centre)?;
        if size.iter().any(|&s| s <= 0.0) {
            return Err(CoreError::new(
                "space.size_mm",
                format!("expected three sizes > 0 mm, got {size:?}"),
            ));
        }
        if voxels.iter().any(|&n| n < 2) {
            return Err(CoreError::new(
                "space.voxels",
                format!("expected at least 2 voxels per axis (centres include both edges), got {voxels:?}"),
            ));
        }
        // Bounded so that voxel counts and every table size derived from them fit a usize (and
        // (voxel, view) indices a u32): a larger grid could never be tabulated anyway.
        let total = voxels.iter().try_fold(1usize, |a, &n| a.checked_mul(n));
        if total.is_none_or(|t| t > MAX_VOXELS) {
            return Err(CoreError::new(
                "space.voxels",
                format!("expected at most 2^32 voxels in all, got {voxels:?}"),
            ));
        }
        Ok(Self {
            size,
            centre,
            voxels,
        })
    }

    /// Distance between neighbouring voxel centres along each axis: size / (n - 1).
    pub fn spacing(&self) -> [f64; 3] {
        [0, 1, 2].map(|a| self.size[a] / (self.voxels[a] - 1) as f64)
    }

    /// World position of voxel (0, 0, 0).
    pub fn origin(&self) -> [f64; 3] {
        [0, 1, 2].map(|a| self.centre[a] - self.size[a] / 2.0)
    }

    pub fn num_voxels(&self) -> usize {
        self.voxels.iter().product()
    }

    /// World position of the voxel centre with index (ix, iy, iz).
    #[inline]
    pub fn voxel_centre(&self, index: [usize; 3]) -> [f64; 3] {
        let (o, d) = (self.origin(), self.spacing());
        [0, 1, 2].map(|a| o[a] + index[a] as f64 * d[a])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn voxel_centres_include_both_edges() {
        let s = Space::new([8000.0, 8000.0, 2000.0], [0.0, -500.0, 800.0], [80, 80, 20]).unwrap();
        assert_eq!(s.voxel_centre([0, 0, 0]), [-4000.0, -4500.0, -200.0]);
        let last = s.voxel_centre([79, 79, 19]);
        assert!((last[0] - 4000.0).abs() < 1e-9 && (last[1] - 3500.0).abs() < 1e-9);
        assert!((last[2] - 1800.0).abs() < 1e-9);
        assert!((s.spacing()[0] - 8000.0 / 79.0).abs() < 1e-12);
        assert_eq!(s.num_voxels(), 128_000);
    }

    #[test]
    fn rejects_degenerate_spaces() {
        assert!(Space::new([0.0, 1.0, 1.0], [0.0; 3], [2, 2, 2]).is_err());
        assert!(Space::new([1.0, 1.0, 1.0], [0.0; 3], [1, 2, 2]).is_err());
        assert!(Space::new([1.0, 1.0, 1.0], [f64::NAN, 0.0, 0.0], [2, 2, 2]).is_err());
    }
}
