//! Criterion benches of the volume core in the Panoptic-like setting of `setting.rs`.

mod setting;

use criterion::{criterion_group, criterion_main, Criterion};
use fastervoxelpose::backproject::{bev, columns};
use fastervoxelpose::heatmaps::{Heatmaps, Layout};
use fastervoxelpose::person::person_planes;
use fastervoxelpose::sampling::Aggregation;
use fastervoxelpose::table::SamplingTable;
use std::hint::black_box;

fn benches(c: &mut Criterion) {
    let s = setting::Setting::panoptic_like(4);
    let heatmaps = s.heatmaps();
    c.bench_function("prepare_heatmaps_5x128x240x15", |b| {
        b.iter(|| {
            Heatmaps::prepare(
                black_box(&s.data),
                s.heatmap_shape(),
                Layout::ChannelLast,
                &s.rig,
                setting::LIMIT,
            )
            .unwrap()
        })
    });
    c.bench_function("table_build_80x80x20_5views", |b| {
        b.iter(|| SamplingTable::build(&s.rig, s.space, Aggregation::Mean, setting::LIMIT).unwrap())
    });
    c.bench_function("bev_80x80x20_5views_15joints", |b| {
        b.iter(|| bev(&s.table, black_box(&heatmaps)).unwrap())
    });
    let cells: Vec<[i64; 2]> = (0..10).map(|k| [30 + k, 40 - k]).collect();
    c.bench_function("columns_10_cells", |b| {
        b.iter(|| columns(&s.table, black_box(&heatmaps), &cells).unwrap())
    });
    for people in [1usize, 4] {
        c.bench_function(
            &format!("person_planes_64cube_0.8m_box_{people}people"),
            |b| {
                b.iter(|| {
                    person_planes(
                        &s.rig,
                        Aggregation::Mean,
                        black_box(&heatmaps),
                        &s.proposals[..people],
                        s.cube,
                        None,
                        setting::LIMIT,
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
