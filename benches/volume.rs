//! Criterion benches of the volume core in the Panoptic setting: 5 cameras on a ring around an
//! 8 x 8 x 2 m space, 240x128 heatmaps with 15 joints, 80x80x20 voxels, 64^3 person cubes with
//! 0.8 m boxes. The rig is synthetic (no file reading in benches); `python -m
//! fastervoxelpose.bench volume` measures the same kernels on the real Panoptic HD cameras.

use criterion::{criterion_group, criterion_main, Criterion};
use fastervoxelpose::backproject::{bev, columns};
use fastervoxelpose::camera::Camera;
use fastervoxelpose::heatmaps::Heatmaps;
use fastervoxelpose::person::{person_planes, Cube, Proposal};
use fastervoxelpose::sampling::Aggregation;
use fastervoxelpose::space::Space;
use fastervoxelpose::table::SamplingTable;
use fastervoxelpose::views::{Rig, View};
use nalgebra::{Matrix3, Vector3};
use std::hint::black_box;

const LIMIT: usize = 1 << 32;

/// Cameras on a 5.5 m circle, 2.5 m high, looking at (0, -500, 800) mm; 1920x1080 images
/// letterboxed to 960x512 and heatmaps at stride 4.
fn panoptic_like_rig(views: usize) -> Rig {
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
        heatmap_size: [240, 128],
    }
}

/// Deterministic smooth heatmaps in [0, 1] (no subnormal tails).
fn heatmap_values(views: usize, joints: usize) -> Vec<f32> {
    let (h, w) = (128, 240);
    let mut data = vec![0.0f32; views * h * w * joints];
    for (i, v) in data.iter_mut().enumerate() {
        let j = i % joints;
        let x = (i / joints) % w;
        let y = (i / joints / w) % h;
        *v = 0.5
            + 0.5 * ((x as f32 * 0.07 + j as f32).sin() * (y as f32 * 0.05 + j as f32 * 0.3).cos());
    }
    data
}

fn benches(c: &mut Criterion) {
    let rig = panoptic_like_rig(5);
    let space = Space::new([8000.0, 8000.0, 2000.0], [0.0, -500.0, 800.0], [80, 80, 20]).unwrap();
    let data = heatmap_values(5, 15);
    let heatmaps = Heatmaps::new(&data, [5, 128, 240, 15], &rig).unwrap();
    let table = SamplingTable::build(&rig, space, Aggregation::Mean, LIMIT).unwrap();

    c.bench_function("table_build_80x80x20_5views", |b| {
        b.iter(|| SamplingTable::build(&rig, space, Aggregation::Mean, LIMIT).unwrap())
    });
    c.bench_function("bev_80x80x20_5views_15joints", |b| {
        b.iter(|| bev(&table, black_box(&heatmaps)).unwrap())
    });
    let cells: Vec<[i64; 2]> = (0..10).map(|k| [30 + k, 40 - k]).collect();
    c.bench_function("columns_10_cells", |b| {
        b.iter(|| columns(&table, black_box(&heatmaps), &cells).unwrap())
    });
    let cube = Cube {
        size_mm: 2000.0,
        voxels: 64,
    };
    let proposals: Vec<Proposal> = [
        [0.0, -500.0, 900.0],
        [1200.0, 300.0, 900.0],
        [-1500.0, -1200.0, 900.0],
        [800.0, -2000.0, 900.0],
    ]
    .iter()
    .map(|&centre| Proposal {
        centre,
        box_size: [800.0, 800.0],
    })
    .collect();
    for people in [1usize, 4] {
        c.bench_function(
            &format!("person_planes_64cube_0.8m_box_{people}people"),
            |b| {
                b.iter(|| {
                    person_planes(
                        &rig,
                        Aggregation::Mean,
                        black_box(&heatmaps),
                        &proposals[..people],
                        cube,
                        None,
                        LIMIT,
                    )
                    .unwrap()
                })
            },
        );
    }
}

criterion_group! {
    name = volume;
    config = Criterion::default().sample_size(30).warm_up_time(std::time::Duration::from_millis(500)).measurement_time(std::time::Duration::from_secs(2));
    targets = benches
}
criterion_main!(volume);
