//! Runs one volume kernel on the benchmark's Panoptic-like setting, for instruction counting and
//! profiling: `RAYON_NUM_THREADS=1 valgrind --tool=callgrind target/release/examples/kernel_once bev`
//! (instruction counts are repeatable on a shared machine, wall-clock times are not), or
//! `perf record target/release/examples/kernel_once planes 50` (a repeat count as the second
//! argument makes the set-up negligible in the profile).

#[path = "../benches/setting.rs"]
mod setting;

use fastervoxelpose::backproject::bev;
use fastervoxelpose::heatmaps::{Heatmaps, Layout};
use fastervoxelpose::person::person_planes;
use fastervoxelpose::sampling::Aggregation;
use fastervoxelpose::table::SamplingTable;

fn main() {
    let kernel = std::env::args().nth(1).unwrap_or_else(|| "bev".into());
    let repeats: usize = std::env::args()
        .nth(2)
        .map_or(1, |r| r.parse().expect("repeat count"));
    let s = setting::Setting::panoptic_like(4);
    let heatmaps = s.heatmaps();
    for _ in 0..repeats {
        run(&kernel, &s, &heatmaps);
    }
}

fn run(kernel: &str, s: &setting::Setting, heatmaps: &Heatmaps) {
    match kernel {
        "prepare" => {
            Heatmaps::prepare(
                &s.data,
                s.heatmap_shape(),
                Layout::ChannelLast,
                &s.rig,
                setting::LIMIT,
            )
            .unwrap();
        }
        "table" => {
            SamplingTable::build(&s.rig, s.space, Aggregation::Mean, setting::LIMIT).unwrap();
        }
        "bev" => {
            bev(&s.table, heatmaps).unwrap();
        }
        "planes" => {
            person_planes(
                &s.rig,
                Aggregation::Mean,
                heatmaps,
                &s.proposals,
                s.cube,
                None,
                setting::LIMIT,
            )
            .unwrap();
        }
        other => panic!("unknown kernel {other}: expected prepare, table, bev or planes"),
    }
}
