//! The geometry of one camera view: its camera, its original image size, and the affine map from
//! original-image pixels to heatmap pixels (the letterbox resize and the network stride together).

use crate::camera::{Camera, PACKED_CAMERA_LEN};
use crate::error::{ensure_finite, CoreError, Result};

#[derive(Debug, Clone, PartialEq)]
pub struct View {
    pub camera: Camera,
    /// Original image width and height in pixels.
    pub image_size: [u32; 2],
    /// Row-major 2x3 affine: heatmap pixel = A [u, v, 1].
    pub image_to_heatmap: [f64; 6],
}

/// Where a world point lands in one view.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Landing {
    /// Heatmap pixel coordinates (align-corners: pixel k is at coordinate k).
    pub hx: f64,
    pub hy: f64,
    /// Whether the point projects inside the original image, [0, W) x [0, H).
    pub in_image: bool,
}

impl View {
    /// World point -> heatmap coordinates, or `None` behind the camera / past the distortion fold.
    #[inline]
    pub fn land_camera_point(&self, xc: &nalgebra::Vector3<f64>) -> Option<Landing> {
        let p = self.camera.project_camera_point(xc)?;
        let a = &self.image_to_heatmap;
        Some(Landing {
            hx: a[0] * p.u + a[1] * p.v + a[2],
            hy: a[3] * p.u + a[4] * p.v + a[5],
            in_image: p.u >= 0.0
                && p.v >= 0.0
                && p.u < self.image_size[0] as f64
                && p.v < self.image_size[1] as f64,
        })
    }
}

/// All views of a rig, with the one heatmap size they share.
#[derive(Debug, Clone, PartialEq)]
pub struct Rig {
    pub views: Vec<View>,
    /// Heatmap width and height in pixels (the same for every view).
    pub heatmap_size: [usize; 2],
}

impl Rig {
    /// Builds a rig from packed cameras (`V x 21`, see [`PACKED_CAMERA_LEN`]), image sizes
    /// (`V x 2`, width then height), image->heatmap affines (`V x 6`) and the heatmap size.
    pub fn from_packed(
        cameras: &[f64],
        image_sizes: &[i64],
        affines: &[f64],
        heatmap_size: [i64; 2],
    ) -> Result<Self> {
        if cameras.is_empty() || cameras.len() % PACKED_CAMERA_LEN != 0 {
            return Err(CoreError::new(
                "cameras",
                format!(
                    "expected a non-empty (V, {PACKED_CAMERA_LEN}) array, got {} values",
                    cameras.len()
                ),
            ));
        }
        let n = cameras.len() / PACKED_CAMERA_LEN;
        if image_sizes.len() != 2 * n {
            return Err(CoreError::new(
                "image_sizes",
                format!(
                    "expected ({n}, 2) values for {n} cameras, got {}",
                    image_sizes.len()
                ),
            ));
        }
        if affines.len() != 6 * n {
            return Err(CoreError::new(
                "affines",
                format!(
                    "expected ({n}, 2, 3) values for {n} cameras, got {}",
                    affines.len()
                ),
            ));
        }
        ensure_finite("affines", affines)?;
        if heatmap_size.iter().any(|&s| !(2..=1 << 15).contains(&s)) {
            return Err(CoreError::new(
                "heatmap_size",
                format!("expected width and height in 2..=32768 pixels, got {heatmap_size:?}"),
            ));
        }
        if n * (heatmap_size[0] * heatmap_size[1]) as usize > u32::MAX as usize {
            return Err(CoreError::new(
                "heatmap_size",
                format!("expected at most 2^32 heatmap pixels over all {n} views, got {heatmap_size:?} each"),
            ));
        }
        let mut views = Vec::with_capacity(n);
        for i in 0..n {
            let camera = Camera::from_packed(
                &cameras[i * PACKED_CAMERA_LEN..(i + 1) * PACKED_CAMERA_LEN],
            )
            .map_err(|e| CoreError::new(format!("cameras[{i}] ({})", e.argument), e.message))?;
            let (w, h) = (image_sizes[2 * i], image_sizes[2 * i + 1]);
            if !(1..=1 << 20).contains(&w) || !(1..=1 << 20).contains(&h) {
                return Err(CoreError::new(
                    format!("image_sizes[{i}]"),
                    format!("expected a positive width and height, got ({w}, {h})"),
                ));
            }
            let mut a = [0.0; 6];
            a.copy_from_slice(&affines[6 * i..6 * i + 6]);
            views.push(View {
                camera,
                image_size: [w as u32, h as u32],
                image_to_heatmap: a,
            });
        }
        Ok(Self {
            views,
            heatmap_size: [heatmap_size[0] as usize, heatmap_size[1] as usize],
        })
    }

    pub fn num_views(&self) -> usize {
        self.views.len()
    }
}
