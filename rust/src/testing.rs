//! Test helpers: a small rig, deterministic heatmaps and a brute-force sampler written from the
//! definitions (project, bilinear with zero padding, aggregate, clamp) without the table.

use nalgebra::{Matrix3, Vector3};

use crate::camera::Camera;
use crate::sampling::Aggregation;
use crate::views::{Rig, View};

/// `views` cameras on a 4 m circle around the origin, 1.5 m high, looking at (0, 0, 900).
pub fn ring_rig(views: usize, heatmap_size: [usize; 2]) -> Rig {
    let target = Vector3::new(0.0, 0.0, 900.0);
    let views = (0..views)
        .map(|i| {
            let angle = 0.3 + i as f64 * std::f64::consts::TAU / views as f64;
            let centre = Vector3::new(4000.0 * angle.cos(), 4000.0 * angle.sin(), 1500.0);
            let forward = (target - centre).normalize();
            let right = forward.cross(&Vector3::z()).normalize();
            let down = forward.cross(&right);
            let r = Matrix3::from_rows(&[right.transpose(), down.transpose(), forward.transpose()]);
            let dist = [-0.2 + 0.05 * i as f64, 0.05, 1e-3, -1e-3, 0.0];
            let camera = Camera::new(r, centre, [500.0, 505.0, 320.0, 240.0], dist).unwrap();
            let (sx, sy) = (
                heatmap_size[0] as f64 / 640.0,
                heatmap_size[1] as f64 / 480.0,
            );
            View {
                camera,
                image_size: [640, 480],
                image_to_heatmap: [sx, 0.0, 0.0, 0.0, sy, 0.0],
            }
        })
        .collect();
    Rig {
        views,
        heatmap_size,
    }
}

/// Smooth deterministic `(V, H, W, J)` values in [0, 1.2] (some above 1 to exercise the clamp).
pub fn heatmap_values(rig: &Rig, joints: usize) -> Vec<f32> {
    let [w, h] = rig.heatmap_size;
    let mut data = Vec::with_capacity(rig.num_views() * h * w * joints);
    for v in 0..rig.num_views() {
        for y in 0..h {
            for x in 0..w {
                for j in 0..joints {
                    let phase =
                        (x as f32 * 0.3 + j as f32).sin() * (y as f32 * 0.2 + v as f32).cos();
                    data.push(0.6 + 0.6 * phase);
                }
            }
        }
    }
    data
}

/// Aggregated, clamped evidence of every joint at one world point, from the definitions.
pub fn brute_force_sample(
    rig: &Rig,
    aggregation: Aggregation,
    data: &[f32],
    joints: usize,
    point: [f64; 3],
) -> Vec<f64> {
    let [w, h] = rig.heatmap_size;
    let mut sum = vec![0.0f64; joints];
    let mut used = 0usize;
    for (v, view) in rig.views.iter().enumerate() {
        let Some(p) = view
            .camera
            .project(&Vector3::new(point[0], point[1], point[2]))
        else {
            continue;
        };
        let inside_image = p.u >= 0.0
            && p.v >= 0.0
            && p.u < view.image_size[0] as f64
            && p.v < view.image_size[1] as f64;
        if aggregation == Aggregation::Visible && !inside_image {
            continue;
        }
        used += 1;
        let a = view.image_to_heatmap;
        let (hx, hy) = (
            a[0] * p.u + a[1] * p.v + a[2],
            a[3] * p.u + a[4] * p.v + a[5],
        );
        let (x0, y0) = (hx.floor() as i64, hy.floor() as i64);
        for (dy, wy) in [(0, 1.0 - (hy - y0 as f64)), (1, hy - y0 as f64)] {
            for (dx, wx) in [(0, 1.0 - (hx - x0 as f64)), (1, hx - x0 as f64)] {
                let (xi, yi) = (x0 + dx, y0 + dy);
                if xi < 0 || yi < 0 || xi as usize >= w || yi as usize >= h {
                    continue;
                }
                let base = ((v * h + yi as usize) * w + xi as usize) * joints;
                for j in 0..joints {
                    sum[j] += wx * wy * data[base + j] as f64;
                }
            }
        }
    }
    let denominator = match aggregation {
        Aggregation::Mean => rig.num_views(),
        Aggregation::Visible => used.max(1),
    };
    sum.iter()
        .map(|s| (s / denominator as f64).clamp(0.0, 1.0))
        .collect()
}
