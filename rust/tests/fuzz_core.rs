//! Property-based fuzzing of the core's plain-Rust public API (no Python): arbitrary cameras,
//! rigs, spaces, heatmaps, cells, proposals and memory limits. Every call either returns `Ok`
//! with a result of the documented shape and range, or an `Err` naming an argument; nothing
//! panics, reads out of bounds or allocates past the memory limit. Where a result comes back it
//! is checked against a brute-force sampler written here from the definitions (project, map to
//! the heatmap, bilinear with zero padding, mean over views, clamp to [0, 1]).
//!
//! Bounded for CI: `PROPTEST_CASES` overrides the per-property case counts below (seeds are
//! fixed through `ProptestConfig::rng_seed`, so failures reproduce).

use fastervoxelpose::backproject::{bev, columns, volume};
use fastervoxelpose::camera::{Camera, PACKED_CAMERA_LEN};
use fastervoxelpose::heatmaps::{Heatmaps, Layout};
use fastervoxelpose::person::{person_planes, Bounds, Cube, Proposal};
use fastervoxelpose::sampling::Aggregation;
use fastervoxelpose::space::Space;
use fastervoxelpose::table::SamplingTable;
use fastervoxelpose::views::Rig;
use nalgebra::Vector3;
use proptest::prelude::*;
use proptest::test_runner::RngSeed;

const LIMIT: usize = 256 << 20;

fn config(cases: u32) -> ProptestConfig {
    let cases = std::env::var("PROPTEST_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(cases);
    ProptestConfig {
        cases,
        rng_seed: RngSeed::Fixed(0x5eed_f00d),
        failure_persistence: None,
        max_shrink_iters: 2000,
        ..ProptestConfig::default()
    }
}

/// Any f64, weighted towards the values that break code: NaN, infinities, zero, huge, tiny.
fn nasty_f64() -> impl Strategy<Value = f64> {
    prop_oneof![
        4 => -1e4f64..1e4,
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(f64::NEG_INFINITY),
        1 => Just(0.0),
        1 => Just(-0.0),
        1 => Just(1e300),
        1 => Just(-1e300),
        1 => Just(1e-300),
        1 => any::<f64>(),
    ]
}

/// Packed camera (see `PACKED_CAMERA_LEN`) at `centre` looking at `target`, world z up.
fn look_at(centre: [f64; 3], target: [f64; 3], f: f64, dist: [f64; 5], size: [f64; 2]) -> Vec<f64> {
    let c = Vector3::from(centre);
    let forward = (Vector3::from(target) - c).normalize();
    let mut right = forward.cross(&Vector3::z());
    if right.norm() < 1e-6 {
        right = Vector3::x();
    }
    let right = right.normalize();
    let down = forward.cross(&right);
    let mut p = Vec::with_capacity(PACKED_CAMERA_LEN);
    for row in [right, down, forward] {
        p.extend_from_slice(row.as_slice());
    }
    p.extend_from_slice(&centre);
    p.extend_from_slice(&[f, f, size[0] / 2.0, size[1] / 2.0]);
    p.extend_from_slice(&dist);
    p
}

/// A valid small rig: 1-4 cameras on a circle around the space, some of them (when `away`)
/// looking away from it, with moderate distortion; and its heatmap size.
#[derive(Debug, Clone)]
struct RigSpec {
    cameras: Vec<f64>,
    image_sizes: Vec<i64>,
    affines: Vec<f64>,
    heatmap_size: [i64; 2],
}

fn rig_spec() -> impl Strategy<Value = RigSpec> {
    let camera = (
        0.0f64..std::f64::consts::TAU,
        2500.0f64..6000.0,
        200.0f64..2500.0,
        300.0f64..900.0,
        -0.3f64..0.1,
        -0.05f64..0.1,
        any::<bool>(),
    );
    (
        prop::collection::vec(camera, 1..=4),
        (2i64..24, 2i64..20),
        320i64..1280,
    )
        .prop_map(|(cams, (hw, hh), iw)| {
            let ih = iw * 3 / 4;
            let mut packed = Vec::new();
            let mut image_sizes = Vec::new();
            let mut affines = Vec::new();
            for (angle, radius, height, f, k1, k2, away) in cams {
                let centre = [radius * angle.cos(), radius * angle.sin(), height];
                let target = if away {
                    [2.0 * centre[0], 2.0 * centre[1], height]
                } else {
                    [0.0, 0.0, 900.0]
                };
                packed.extend(look_at(
                    centre,
                    target,
                    f,
                    [k1, k2, 1e-3, -1e-3, 0.0],
                    [iw as f64, ih as f64],
                ));
                image_sizes.extend([iw, ih]);
                let (sx, sy) = (hw as f64 / iw as f64, hh as f64 / ih as f64);
                affines.extend([sx, 0.0, 0.0, 0.0, sy, 0.0]);
            }
            RigSpec {
                cameras: packed,
                image_sizes,
                affines,
                heatmap_size: [hw, hh],
            }
        })
}

fn build_rig(spec: &RigSpec) -> Rig {
    Rig::from_packed(
        &spec.cameras,
        &spec.image_sizes,
        &spec.affines,
        spec.heatmap_size,
    )
    .expect("a look-at rig is valid")
}

fn small_space() -> impl Strategy<Value = Space> {
    (
        (500.0f64..6000.0, 500.0f64..6000.0, 300.0f64..2500.0),
        (-500.0f64..500.0, -500.0f64..500.0, 400.0f64..1200.0),
        (2usize..9, 2usize..9, 2usize..7),
    )
        .prop_map(|((sx, sy, sz), (cx, cy, cz), (nx, ny, nz))| {
            Space::new([sx, sy, sz], [cx, cy, cz], [nx, ny, nz]).unwrap()
        })
}

/// Channel-last heatmaps prepared for the kernels.
fn prepare(
    data: &[f32],
    shape: [usize; 4],
    rig: &Rig,
) -> Result<Heatmaps, fastervoxelpose::error::CoreError> {
    Heatmaps::prepare(data, shape, Layout::ChannelLast, rig, LIMIT)
}

/// `(V, H, W, J)` heatmap values in [0, 1.2], with an optional NaN or Inf at one index.
fn heatmap_data(len: usize, seed: u64, poison: Option<(usize, f32)>) -> Vec<f32> {
    let mut state = seed | 1;
    let mut data: Vec<f32> = (0..len)
        .map(|_| {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 40) as f32 / (1u64 << 24) as f32 * 1.2
        })
        .collect();
    if let Some((index, value)) = poison {
        data[index % len] = value;
    }
    data
}

/// Bilinear sample of channel `j` of view `v` at heatmap coordinate `(x, y)`, zero outside.
fn bilinear(data: &[f32], shape: [usize; 4], v: usize, j: usize, x: f64, y: f64) -> f64 {
    let [_, h, w, nj] = shape;
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = (x - x0, y - y0);
    let mut sum = 0.0;
    for (dx, dy, weight) in [
        (0.0, 0.0, (1.0 - fx) * (1.0 - fy)),
        (1.0, 0.0, fx * (1.0 - fy)),
        (0.0, 1.0, (1.0 - fx) * fy),
        (1.0, 1.0, fx * fy),
    ] {
        let (px, py) = (x0 + dx, y0 + dy);
        if px >= 0.0 && py >= 0.0 && px < w as f64 && py < h as f64 {
            let index = ((v * h + py as usize) * w + px as usize) * nj + j;
            sum += weight * data[index] as f64;
        }
    }
    sum
}

/// The aggregated, clamped value of every joint at a world point, from the definitions.
fn reference_sample(
    rig: &Rig,
    aggregation: Aggregation,
    data: &[f32],
    shape: [usize; 4],
    point: [f64; 3],
) -> Vec<f64> {
    let joints = shape[3];
    let mut sum = vec![0.0; joints];
    let mut visible = 0usize;
    for (v, view) in rig.views.iter().enumerate() {
        let Some(p) = view.camera.project(&Vector3::from(point)) else {
            continue;
        };
        let in_image = p.u >= 0.0
            && p.v >= 0.0
            && p.u < view.image_size[0] as f64
            && p.v < view.image_size[1] as f64;
        if aggregation == Aggregation::Visible && !in_image {
            continue;
        }
        visible += 1;
        let a = &view.image_to_heatmap;
        let (hx, hy) = (
            a[0] * p.u + a[1] * p.v + a[2],
            a[3] * p.u + a[4] * p.v + a[5],
        );
        for (j, s) in sum.iter_mut().enumerate() {
            *s += bilinear(data, shape, v, j, hx, hy);
        }
    }
    let denominator = match aggregation {
        Aggregation::Mean => rig.num_views(),
        Aggregation::Visible => visible,
    };
    sum.iter()
        .map(|s| {
            if denominator == 0 {
                0.0
            } else {
                (s / denominator as f64).clamp(0.0, 1.0)
            }
        })
        .collect()
}

fn assert_unit(values: &[f32]) -> Result<(), TestCaseError> {
    for &v in values {
        prop_assert!(
            v.is_finite() && (0.0..=1.0).contains(&v),
            "value {v} outside [0, 1]"
        );
    }
    Ok(())
}

proptest! {
    #![proptest_config(config(20000))]

    /// Arbitrary packed values: a camera or an error naming the argument; a built camera
    /// projects any point without panicking, never projects a point behind it, and what it
    /// projects is finite.
    #[test]
    fn cameras_from_any_values(values in prop::collection::vec(nasty_f64(), 0..30),
                               point in prop::array::uniform3(nasty_f64())) {
        match Camera::from_packed(&values) {
            Err(e) => prop_assert!(e.argument.starts_with("camera"), "argument {:?}", e.argument),
            Ok(camera) => {
                prop_assert_eq!(values.len(), PACKED_CAMERA_LEN);
                let x = Vector3::from(point);
                let depth = camera.to_camera(&x).z;
                if let Some(p) = camera.project(&x) {
                    prop_assert!(depth > 0.0, "projected a point at depth {depth}");
                    prop_assert!(p.u.is_finite() && p.v.is_finite());
                }
            }
        }
    }

    /// Arbitrary rig arrays (lengths, NaN, sizes): a rig or an error, never a panic.
    #[test]
    fn rigs_from_any_arrays(spec in rig_spec(), cut in 0usize..30, which in 0usize..5,
                            bad in nasty_f64(), size in prop::array::uniform2(-5i64..70000)) {
        let RigSpec { mut cameras, mut image_sizes, mut affines, mut heatmap_size } = spec;
        match which {
            0 => { let n = cameras.len().saturating_sub(cut); cameras.truncate(n); }
            1 => { let i = cut % cameras.len(); cameras[i] = bad; }
            2 => { let i = cut % affines.len(); affines[i] = bad; }
            3 => { image_sizes[cut % 2] = size[0]; }
            _ => { heatmap_size = size; image_sizes.truncate(cut.min(image_sizes.len())); }
        }
        if let Ok(rig) = Rig::from_packed(&cameras, &image_sizes, &affines, heatmap_size) {
            prop_assert!(rig.num_views() >= 1);
            prop_assert!(rig.heatmap_size.iter().all(|&s| s >= 2));
        }
    }

    /// Arbitrary spaces: Ok only with finite positive sizes and >= 2 voxels per axis.
    #[test]
    fn spaces_from_any_values(size in prop::array::uniform3(nasty_f64()),
                              centre in prop::array::uniform3(nasty_f64()),
                              voxels in prop::array::uniform3(0usize..6)) {
        let ok = size.iter().all(|s| s.is_finite() && *s > 0.0)
            && centre.iter().all(|c| c.is_finite())
            && voxels.iter().all(|&n| n >= 2);
        prop_assert_eq!(Space::new(size, centre, voxels).is_ok(), ok);
    }
}

proptest! {
    #![proptest_config(config(2000))]

    /// Table kernels on random small rigs, spaces, joint counts and heatmaps (some poisoned
    /// with NaN/Inf): Ok results have the documented length, lie in [0, 1], agree with the
    /// brute-force sampler, and bev / columns agree exactly with the volume; errors name
    /// `heatmaps` (non-finite sampled pixel) or `cells[k]` (out of range).
    #[test]
    fn table_kernels_match_the_definitions(spec in rig_spec(), space in small_space(),
                                           joints in 1usize..20, seed in any::<u64>(),
                                           visible in any::<bool>(),
                                           poison in prop::option::weighted(0.2, (any::<usize>(),
                                               prop_oneof![Just(f32::NAN), Just(f32::INFINITY),
                                                           Just(f32::NEG_INFINITY)])),
                                           cells in prop::collection::vec((-3i64..12, -3i64..12), 0..6)) {
        let rig = build_rig(&spec);
        let aggregation = if visible { Aggregation::Visible } else { Aggregation::Mean };
        let table = SamplingTable::build(&rig, space, aggregation, LIMIT).unwrap();
        prop_assert!(table.nbytes() <= SamplingTable::required_bytes(&space, rig.num_views()));
        let [w, h] = rig.heatmap_size;
        let shape = [rig.num_views(), h, w, joints];
        let data = heatmap_data(shape.iter().product(), seed, poison);
        // A NaN or Inf anywhere is rejected when the heatmaps are prepared, naming them.
        let hm = match prepare(&data, shape, &rig) {
            Ok(hm) => hm,
            Err(e) => {
                prop_assert!(poison.is_some(), "error without poison: {e}");
                prop_assert_eq!(e.argument.as_str(), "heatmaps");
                return Ok(());
            }
        };
        prop_assert!(poison.is_none(), "poisoned heatmaps were accepted");
        let [nx, ny, nz] = space.voxels;
        let full = volume(&table, &hm);
        let top = bev(&table, &hm);
        prop_assert_eq!(full.is_ok(), top.is_ok());
        let cells: Vec<[i64; 2]> = cells.into_iter().map(|(x, y)| [x, y]).collect();
        let cols = columns(&table, &hm, &cells);
        let cells_ok = cells.iter().all(|&[x, y]| (0..nx as i64).contains(&x) && (0..ny as i64).contains(&y));
        match (&full, &cols) {
            (Err(e), _) => prop_assert!(false, "the volume failed on prepared heatmaps: {e}"),
            (Ok(full), _) => {
                prop_assert_eq!(full.len(), joints * nx * ny * nz);
                assert_unit(full)?;
                let top = top.unwrap();
                prop_assert_eq!(top.len(), joints * nx * ny);
                for j in 0..joints {
                    for ix in 0..nx {
                        for iy in 0..ny {
                            let column = &full[((j * nx + ix) * ny + iy) * nz..][..nz];
                            let m = column.iter().cloned().fold(0.0f32, f32::max);
                            prop_assert_eq!(top[(j * nx + ix) * ny + iy], m);
                        }
                    }
                }
                for ix in 0..nx {
                    for iy in 0..ny {
                        for iz in 0..nz {
                            let expected = reference_sample(&rig, aggregation, &data, shape,
                                                            space.voxel_centre([ix, iy, iz]));
                            for (j, e) in expected.iter().enumerate() {
                                let got = full[((j * nx + ix) * ny + iy) * nz + iz] as f64;
                                prop_assert!((got - e).abs() < 1e-4,
                                             "voxel ({ix}, {iy}, {iz}) joint {j}: {got} vs {e}");
                            }
                        }
                    }
                }
            }
        }
        match cols {
            Ok(cols) => {
                prop_assert!(cells_ok);
                prop_assert_eq!(cols.len(), cells.len() * joints * nz);
                assert_unit(&cols)?;
                if let Ok(full) = &full {
                    for (k, &[ix, iy]) in cells.iter().enumerate() {
                        for j in 0..joints {
                            let want = &full[((j * nx + ix as usize) * ny + iy as usize) * nz..][..nz];
                            prop_assert_eq!(&cols[(k * joints + j) * nz..][..nz], want);
                        }
                    }
                }
            }
            Err(e) => prop_assert!(!cells_ok && e.argument.starts_with("cells["), "columns failed: {e}"),
        }
    }

    /// Heatmap stacks whose shape or length does not match the rig are rejected.
    #[test]
    fn heatmaps_of_the_wrong_shape(spec in rig_spec(), delta in prop::array::uniform4(-2i64..3),
                                   extra in 0usize..3) {
        let rig = build_rig(&spec);
        let [w, h] = rig.heatmap_size;
        let good = [rig.num_views() as i64, h as i64, w as i64, 3];
        let shape = [0, 1, 2, 3].map(|i| (good[i] + delta[i]).max(0) as usize);
        let data = vec![0.5f32; shape.iter().product::<usize>() + extra];
        let ok = shape[..3] == [rig.num_views(), h, w] && shape[3] > 0 && extra == 0;
        match prepare(&data, shape, &rig) {
            Ok(_) => prop_assert!(ok),
            Err(e) => { prop_assert!(!ok); prop_assert_eq!(e.argument.as_str(), "heatmaps"); }
        }
    }

    /// Person planes for arbitrary proposals (NaN, negative or huge boxes, centres far outside
    /// or behind every camera), cube sizes and bounds: Ok results have the documented shape, lie
    /// in [0, 1], the three planes of a cube share their per-joint maximum, and the xy plane
    /// matches the brute-force sampler at the voxels inside the box.
    #[test]
    fn person_planes_for_any_proposals(spec in rig_spec(), joints in 1usize..18, seed in any::<u64>(),
                                       proposals in prop::collection::vec(
                                           (prop::array::uniform3(prop_oneof![9 => -3000.0f64..3000.0,
                                                                              1 => nasty_f64()]),
                                            prop::array::uniform2(prop_oneof![9 => 0.0f64..2500.0,
                                                                              1 => nasty_f64()])), 0..4),
                                       size in prop_oneof![9 => 200.0f64..3000.0, 1 => nasty_f64()],
                                       voxels in 0usize..10, clip in any::<bool>()) {
        let rig = build_rig(&spec);
        let [w, h] = rig.heatmap_size;
        let shape = [rig.num_views(), h, w, joints];
        let data = heatmap_data(shape.iter().product(), seed, None);
        let hm = prepare(&data, shape, &rig).unwrap();
        let proposals: Vec<Proposal> = proposals.into_iter()
            .map(|(centre, box_size)| Proposal { centre, box_size }).collect();
        let cube = Cube { size_mm: size, voxels };
        let bounds = clip.then_some(Bounds { min: [-2000.0, -2000.0, 0.0], max: [2000.0, 2000.0, 2000.0] });
        let valid = size.is_finite() && size > 0.0 && (2..=1024).contains(&voxels)
            && proposals.iter().all(|p| p.centre.iter().all(|c| c.is_finite())
                && p.box_size.iter().all(|b| b.is_finite() && *b >= 0.0));
        match person_planes(&rig, Aggregation::Mean, &hm, &proposals, cube, bounds, LIMIT) {
            Err(e) => {
                prop_assert!(!valid, "valid input failed: {e}");
                prop_assert!(["cube_size_mm", "cube_voxels"].contains(&e.argument.as_str())
                             || e.argument.starts_with("centres[") || e.argument.starts_with("box_sizes["),
                             "argument {:?}", e.argument);
            }
            Ok(out) => {
                prop_assert!(valid);
                let n = voxels;
                prop_assert_eq!(out.planes.len(), proposals.len() * 3 * joints * n * n);
                prop_assert_eq!(out.origins.len(), proposals.len() * 3);
                assert_unit(&out.planes)?;
                let spacing = out.spacing;
                for (k, p) in proposals.iter().enumerate() {
                    for j in 0..joints {
                        let plane = |q: usize| &out.planes[((k * 3 + q) * joints + j) * n * n..][..n * n];
                        let max = |q: usize| plane(q).iter().cloned().fold(0.0f32, f32::max);
                        prop_assert_eq!(max(0), max(1));
                        prop_assert_eq!(max(0), max(2));
                    }
                    // The xy plane at the cube's centre column, where the box always reaches.
                    let c = n / 2;
                    let origin = &out.origins[3 * k..3 * k + 3];
                    let x = origin[0] + c as f64 * spacing;
                    let y = origin[1] + c as f64 * spacing;
                    let inside_box = (x - p.centre[0]).abs() <= p.box_size[0] / 2.0 - 1e-3 * spacing
                        && (y - p.centre[1]).abs() <= p.box_size[1] / 2.0 - 1e-3 * spacing;
                    // (compared within 10 km of the origin: far beyond, a centre of 1e300 mm loses the
                    // voxel offsets to rounding and either answer is as good)
                    let plausible = p.centre.iter().all(|c| c.abs() < 1e7) && spacing < 1e7;
                    if inside_box && bounds.is_none() && plausible {
                        let mut expected = vec![0.0f64; joints];
                        for iz in 0..n {
                            let point = [x, y, origin[2] + iz as f64 * spacing];
                            for (e, s) in expected.iter_mut()
                                .zip(reference_sample(&rig, Aggregation::Mean, &data, shape, point)) {
                                *e = e.max(s);
                            }
                        }
                        for (j, e) in expected.iter().enumerate() {
                            let got = out.planes[((k * 3) * joints + j) * n * n + c * n + c] as f64;
                            prop_assert!((got - e).abs() < 1e-4, "proposal {k} joint {j}: {got} vs {e}");
                        }
                    }
                }
            }
        }
    }

    /// Requests over the memory limit fail before allocating and say how much they need.
    #[test]
    fn memory_limit_is_enforced(spec in rig_spec(), voxels in prop::array::uniform3(2usize..400),
                                limit in 1usize..(64 << 20), proposals in 0usize..40,
                                cube_voxels in 2usize..1024) {
        let rig = build_rig(&spec);
        let space = Space::new([4000.0; 3], [0.0, 0.0, 900.0], voxels).unwrap();
        let needed = SamplingTable::required_bytes(&space, rig.num_views());
        if needed > limit {
            let e = SamplingTable::build(&rig, space, Aggregation::Mean, limit).unwrap_err();
            prop_assert_eq!(e.argument.as_str(), "space");
            prop_assert!(e.message.contains("MiB, over the memory limit"), "{}", e.message);
        }
        let [w, h] = rig.heatmap_size;
        let shape = [rig.num_views(), h, w, 2];
        let data = vec![0.5f32; shape.iter().product()];
        let hm = prepare(&data, shape, &rig).unwrap();
        let cube = Cube { size_mm: 2000.0, voxels: cube_voxels };
        let needed = proposals * 3 * 2 * cube_voxels * cube_voxels * 4;
        let ps = vec![Proposal { centre: [0.0, 0.0, 900.0], box_size: [800.0, 800.0] }; proposals];
        if needed > limit {
            let e = person_planes(&rig, Aggregation::Mean, &hm, &ps, cube, None, limit).unwrap_err();
            prop_assert_eq!(e.argument.as_str(), "centres");
            prop_assert!(e.message.contains("MiB, over the memory limit"), "{}", e.message);
        }
    }
}

/// Points behind every camera: a rig whose cameras all look away from the space sees nothing
/// there; the kernels return zeros (the reference would mirror such points into the image).
#[test]
fn a_space_behind_every_camera_gets_no_evidence() {
    let mut cameras = Vec::new();
    for i in 0..4 {
        let angle = i as f64 * std::f64::consts::FRAC_PI_2;
        let centre = [3000.0 * angle.cos(), 3000.0 * angle.sin(), 1500.0];
        cameras.extend(look_at(
            centre,
            [2.0 * centre[0], 2.0 * centre[1], 1500.0],
            500.0,
            [-0.2, 0.05, 0.0, 0.0, 0.0],
            [640.0, 480.0],
        ));
    }
    let rig = Rig::from_packed(
        &cameras,
        &[640, 480].repeat(4),
        &[0.1, 0.0, 0.0, 0.0, 0.1, 0.0].repeat(4),
        [64, 48],
    )
    .unwrap();
    let space = Space::new([2000.0, 2000.0, 2000.0], [0.0, 0.0, 1000.0], [8, 8, 8]).unwrap();
    let data = vec![1.0f32; 4 * 48 * 64 * 3];
    let hm = prepare(&data, [4, 48, 64, 3], &rig).unwrap();
    for aggregation in [Aggregation::Mean, Aggregation::Visible] {
        let table = SamplingTable::build(&rig, space, aggregation, LIMIT).unwrap();
        assert_eq!(table.occupancy(), 0.0);
        assert!(volume(&table, &hm).unwrap().iter().all(|&v| v == 0.0));
        assert!(bev(&table, &hm).unwrap().iter().all(|&v| v == 0.0));
    }
    let proposal = Proposal {
        centre: [0.0, 0.0, 900.0],
        box_size: [2000.0, 2000.0],
    };
    let cube = Cube {
        size_mm: 2000.0,
        voxels: 8,
    };
    let planes =
        person_planes(&rig, Aggregation::Mean, &hm, &[proposal], cube, None, LIMIT).unwrap();
    assert!(planes.planes.iter().all(|&v| v == 0.0));
}

/// Voxel counts whose byte count would overflow `usize` are rejected when the space is made,
/// and the largest allowed grid fails the table's memory check instead of wrapping past it.
#[test]
fn overflowing_voxel_counts_fail_the_memory_check() {
    let rig = Rig::from_packed(
        &look_at(
            [4000.0, 0.0, 1500.0],
            [0.0, 0.0, 900.0],
            500.0,
            [0.0; 5],
            [640.0, 480.0],
        ),
        &[640, 480],
        &[0.1, 0.0, 0.0, 0.0, 0.1, 0.0],
        [64, 48],
    )
    .unwrap();
    let e = Space::new([1000.0; 3], [0.0; 3], [1 << 32, 1 << 32, 2]).unwrap_err();
    assert_eq!(e.argument, "space.voxels");
    assert!(Space::new([1000.0; 3], [0.0; 3], [usize::MAX, 2, 2]).is_err());
    let largest = Space::new([1000.0; 3], [0.0; 3], [1 << 15, 1 << 15, 4]).unwrap();
    let e = SamplingTable::build(&rig, largest, Aggregation::Mean, 1 << 30).unwrap_err();
    assert!(e.message.contains("over the memory limit"), "{e}");
}
