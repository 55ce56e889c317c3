//! The Panoptic-like benchmark setting shared by the criterion benches and `examples/kernel_once`:
//! 5 cameras on a ring around an 8 x 8 x 2 m space, 1920x1080 images letterboxed to 960x512,
//! 240x128 heatmaps with 15 joints, 80x80x20 voxels, 64^3 person cubes with 0.8 m boxes.
//! The rig is synthetic (benches read no files); `python -m fastervoxelpose.bench volume`
//! measures the same kernels on the real Panoptic HD cameras.

use fastervoxelpose::camera::Camera;
use fastervoxelpose::heatmaps::{Heatmaps, Layout};
use fastervoxelpose::person::{Cube, Proposal};
use fastervoxelpose::sampling::Aggregation;
use fastervoxelpose::space::Space;
use fastervoxelpose::table::SamplingTable;
use fastervoxelpose::views::{Rig, View};
use nalgebra::{Matrix3, Vector3};

pub const LIMIT: usize = 1 << 32;
const HEATMAP: [usize; 2] = [240, 128];
const JOINTS: usize = 15;

pub struct Setting {
    pub rig: Rig,
    pub space: Space,
    pub table: SamplingTable,
    pub data: Vec<f32>,
    pub proposals: Vec<Proposal>,
    pub cube: Cube,
}

impl Setting {
    pub fn panoptic_like(people: usize) -> Self {
        let rig = ring_rig(5);
        let space =
            Space::new([8000.0, 8000.0, 2000.0], [0.0, -500.0, 800.0], [80, 80, 20]).unwrap();
        let table = SamplingTable::build(&rig, space, Aggregation::Mean, LIMIT).unwrap();
        let data = heatmap_values(rig.num_views());
        let proposals = [
            [0.0, -500.0, 900.0],
            [1200.0, 300.0, 900.0],
            [-1500.0, -1200.0, 900.0],
            [800.0, -2000.0, 900.0],
        ]
        .iter()
        .cycle()
        .take(people)
        .map(|&centre| Proposal {
            centre,
            box_size: [800.0, 800.0],
        })
        .collect();
        let cube = Cube {
            size_mm: 2000.0,
            voxels: 64,
        };
        Self {
            rig,
            space,
            table,
            data,
            proposals,
            cube,
        }
    }

    /// The heatmaps prepared from the channel-last values (once per frame in real use).
    pub fn heatmaps(&self) -> Heatmaps {
        Heatmaps::prepare(
            &self.data,
            self.heatmap_shape(),
            Layout::ChannelLast,
            &self.rig,
            LIMIT,
        )
        .unwrap()
    }

    /// `(V, H, W, J)` of `data`.
    pub fn heatmap_shape(&self) -> [usize; 4] {
        [self.rig.num_views(), HEATMAP[1], HEATMAP[0], JOINTS]
    }
}

/// Cameras on a 5.5 m circle, 2.5 m high, looking at (0, -500, 800) mm.
fn ring_rig(views: usize) -> Rig {
    let target = Vector3::new(0.0, -500.0, 800.0);
    let views = (0..views)
        .map(|i| {
            let angle = i as f64 * std::f64::consts::TAU / views as f64;
            let centre = Vector3::new(5500.0 * angle.cos(), -500.0 + 5500.0 * angle.sin(), 2500.0);
            let forward = (target - centre).normalize();
            let right = forward.cross(&Vector3::z()).normalize();
            let down = forward.cross(&right);
            let r = Matrix3::from_rows(&[right.transpose(), down.transpose(), forward.transpose()]);
            let camera = Camera::new(
                r,
                centre,
                [1400.0, 1400.0, 960.0, 540.0],
                [-0.28, 0.17, 0.0, 0.0, -0.04],
            )
            .unwrap();
            let s = 512.0 / 1080.0 / 4.0;
            View {
                camera,
                image_size: [1920, 1080],
                image_to_heatmap: [
                    s,
                    0.0,
                    (960.0 - 1920.0 * 512.0 / 1080.0) / 2.0 / 4.0,
                    0.0,
                    s,
                    0.0,
                ],
            }
        })
        .collect();
    Rig {
        views,
        heatmap_size: HEATMAP,
    }
}

/// Gaussian-like blobs on a mostly-zero background, like real joint heatmaps (values in [0, 1],
/// with no subnormal tails).
fn heatmap_values(views: usize) -> Vec<f32> {
    let [w, h] = HEATMAP;
    let mut data = vec![0.0f32; views * h * w * JOINTS];
    for (i, v) in data.iter_mut().enumerate() {
        let j = i % JOINTS;
        let x = ((i / JOINTS) % w) as f32;
        let y = ((i / JOINTS / w) % h) as f32;
        let (cx, cy) = (40.0 + 11.0 * j as f32, 30.0 + 5.0 * j as f32);
        let d2 = (x - cx) * (x - cx) + (y - cy) * (y - cy);
        *v = if d2 < 100.0 { (-d2 / 18.0).exp() } else { 0.0 };
    }
    data
}
