//! Runs one volume kernel once on the benchmark's Panoptic-like setting, for instruction counting:
//! `RAYON_NUM_THREADS=1 valgrind --tool=callgrind target/release/examples/kernel_once bev`
//! (instruction counts are repeatable on a shared machine, wall-clock times are not).

#[path = "../benches/setting.rs"]
mod setting;

use fastervoxelpose::backproject::bev;
use fastervoxelpose::person::person_planes;
use fastervoxelpose::sampling::Aggregation;
use fastervoxelpose::table::SamplingTable;

fn main() {
    let kernel = std::env::args().nth(1).unwrap_or_else(|| "bev".into());
    let s = setting::Setting::panoptic_like(4);
    let heatmaps = s.heatmaps();
    match kernel.as_str() {
        "table" => {
            SamplingTable::build(&s.rig, s.space, Aggregation::Mean, setting::LIMIT).unwrap();
        }
        "bev" => {
            bev(&s.table, &heatmaps).unwrap();
        }
        "planes" => {
            person_planes(
                &s.rig,
                Aggregation::Mean,
                &heatmaps,
                &s.proposals,
                s.cube,
                None,
                setting::LIMIT,
            )
            .unwrap();
        }
        other => panic!("unknown kernel {other}: expected table, bev or planes"),
    }
}
