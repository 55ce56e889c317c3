//! The thin pyo3 layer: array checks, GIL release, error mapping. Every kernel runs with the GIL
//! released, and every output is an owned array handed to numpy without a copy.

use numpy::ndarray::{Array, IxDyn};
use numpy::prelude::*;
use numpy::{PyArrayDyn, PyReadonlyArray1, PyReadonlyArray2, PyReadonlyArray3, PyReadonlyArray4};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;

use crate::association::{self, Dims, FlipPair};
use crate::backproject;
use crate::camera::{Camera, PACKED_CAMERA_LEN};
use crate::error::CoreError;
use crate::heatmap_peaks::{pose_peaks, HeatmapStack};
use crate::heatmaps::{self, Layout};
use crate::person::{self, Bounds, Cube, Proposal};
use crate::pool;
use crate::sampling::Aggregation;
use crate::space::Space;
use crate::table;
use crate::triangulation;
use crate::views;

fn value_error(e: CoreError) -> PyErr {
    PyValueError::new_err(e.to_string())
}

fn pool_error(e: rayon::ThreadPoolBuildError) -> PyErr {
    PyRuntimeError::new_err(format!("could not start the volume core's threads: {e}"))
}

/// Runs `op` on the module's thread pool (see `pool.rs`) with the GIL released.
fn run_detached<R: Send>(py: Python<'_>, op: impl FnOnce() -> R + Send) -> PyResult<R> {
    py.detach(|| pool::install(op)).map_err(pool_error)
}

fn contiguous<'a, T: numpy::Element, D: numpy::ndarray::Dimension>(
    array: &'a numpy::PyReadonlyArray<'_, T, D>,
    name: &str,
) -> PyResult<&'a [T]> {
    array.as_slice().map_err(|_| {
        PyValueError::new_err(format!(
            "{name}: expected a C-contiguous array, got a strided one"
        ))
    })
}

fn to_numpy<'py, T: numpy::Element>(
    py: Python<'py>,
    data: Vec<T>,
    shape: &[usize],
) -> PyResult<Bound<'py, PyArrayDyn<T>>> {
    let array = Array::from_shape_vec(IxDyn(shape), data)
        .map_err(|e| PyValueError::new_err(e.to_string()))?;
    Ok(array.into_pyarray(py))
}

/// Cameras, original image sizes and image->heatmap affines of every view.
#[pyclass(module = "fastervoxelpose._core", frozen)]
pub struct Rig {
    inner: views::Rig,
}

#[pymethods]
impl Rig {
    #[new]
    fn new(
        cameras: PyReadonlyArray2<'_, f64>,
        image_sizes: PyReadonlyArray2<'_, i64>,
        affines: PyReadonlyArray3<'_, f64>,
        heatmap_size: (i64, i64),
    ) -> PyResult<Self> {
        if cameras.shape()[1] != PACKED_CAMERA_LEN {
            return Err(PyValueError::new_err(format!(
                "cameras: expected shape (V, {PACKED_CAMERA_LEN}), got {:?}",
                cameras.shape()
            )));
        }
        if affines.shape()[1..] != [2, 3] {
            return Err(PyValueError::new_err(format!(
                "affines: expected shape (V, 2, 3), got {:?}",
                affines.shape()
            )));
        }
        let inner = views::Rig::from_packed(
            contiguous(&cameras, "cameras")?,
            contiguous(&image_sizes, "image_sizes")?,
            contiguous(&affines, "affines")?,
            [heatmap_size.0, heatmap_size.1],
        )
        .map_err(value_error)?;
        Ok(Self { inner })
    }

    #[getter]
    fn num_views(&self) -> usize {
        self.inner.num_views()
    }

    #[getter]
    fn heatmap_size(&self) -> (usize, usize) {
        (self.inner.heatmap_size[0], self.inner.heatmap_size[1])
    }
}

/// One frame's heatmaps prepared for the kernels (padded, aligned, flushed and checked once):
/// build one per frame and pass it to every kernel of that frame.
#[pyclass(module = "fastervoxelpose._core", frozen)]
pub struct Heatmaps {
    inner: heatmaps::Heatmaps,
}

#[pymethods]
impl Heatmaps {
    #[new]
    fn new(
        py: Python<'_>,
        rig: &Rig,
        heatmaps: PyReadonlyArray4<'_, f32>,
        channel_last: bool,
        memory_limit_bytes: usize,
    ) -> PyResult<Self> {
        let s = heatmaps.shape();
        let shape = [s[0], s[1], s[2], s[3]];
        let data = contiguous(&heatmaps, "heatmaps")?;
        let layout = match channel_last {
            true => Layout::ChannelLast,
            false => Layout::ChannelFirst,
        };
        let inner = run_detached(py, || {
            heatmaps::Heatmaps::prepare(data, shape, layout, &rig.inner, memory_limit_bytes)
        })?
        .map_err(value_error)?;
        Ok(Self { inner })
    }

    #[getter]
    fn joints(&self) -> usize {
        self.inner.joints
    }

    /// Bytes held by the prepared copy.
    #[getter]
    fn nbytes(&self) -> usize {
        self.inner.nbytes()
    }
}

type ProjectionResult<'py> = (Bound<'py, PyArrayDyn<f64>>, Bound<'py, PyArrayDyn<bool>>);

/// Projects `(N, 3)` world points through one packed camera: pixels `(N, 2)` (NaN where
/// invalid) and validity `(N,)` (in front of the camera and inside the monotonic distortion).
#[pyfunction]
fn project_points<'py>(
    py: Python<'py>,
    camera: PyReadonlyArray1<'_, f64>,
    points: PyReadonlyArray2<'_, f64>,
) -> PyResult<ProjectionResult<'py>> {
    let camera = Camera::from_packed(contiguous(&camera, "camera")?).map_err(value_error)?;
    if points.shape()[1] != 3 {
        return Err(PyValueError::new_err(format!(
            "points: expected shape (N, 3), got {:?}",
            points.shape()
        )));
    }
    let points = contiguous(&points, "points")?;
    let (pixels, valid) = py.detach(|| {
        let mut pixels = Vec::with_capacity(points.len() / 3 * 2);
        let mut valid = Vec::with_capacity(points.len() / 3);
        for p in points.chunks_exact(3) {
            match camera.project(&nalgebra::Vector3::new(p[0], p[1], p[2])) {
                Some(q) => {
                    pixels.extend([q.u, q.v]);
                    valid.push(true);
                }
                None => {
                    pixels.extend([f64::NAN, f64::NAN]);
                    valid.push(false);
                }
            }
        }
        (pixels, valid)
    });
    let n = valid.len();
    Ok((to_numpy(py, pixels, &[n, 2])?, to_numpy(py, valid, &[n])?))
}

/// The per-(rig, space, aggregation) sampling table and the kernels that use it.
#[pyclass(module = "fastervoxelpose._core", frozen)]
pub struct SamplingTable {
    table: table::SamplingTable,
}

#[pymethods]
impl SamplingTable {
    #[new]
    fn new(
        py: Python<'_>,
        rig: &Rig,
        space_size: [f64; 3],
        space_center: [f64; 3],
        voxels: [usize; 3],
        aggregation: &str,
        memory_limit_bytes: usize,
    ) -> PyResult<Self> {
        let space = Space::new(space_size, space_center, voxels).map_err(value_error)?;
        let aggregation = Aggregation::parse(aggregation).map_err(value_error)?;
        let rig = &rig.inner;
        let table = run_detached(py, || {
            table::SamplingTable::build(rig, space, aggregation, memory_limit_bytes)
        })?
        .map_err(value_error)?;
        Ok(Self { table })
    }

    /// Bytes held by the table.
    #[getter]
    fn nbytes(&self) -> usize {
        self.table.nbytes()
    }

    /// Share of (voxel, view) pairs with at least one heatmap tap.
    #[getter]
    fn occupancy(&self) -> f64 {
        self.table.occupancy()
    }

    /// The full volume `(J, X, Y, Z)`.
    fn volume<'py>(
        &self,
        py: Python<'py>,
        heatmaps: &Heatmaps,
    ) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        let hm = &heatmaps.inner;
        let out =
            run_detached(py, || backproject::volume(&self.table, hm))?.map_err(value_error)?;
        let [x, y, z] = self.table.space.voxels;
        to_numpy(py, out, &[hm.joints, x, y, z])
    }

    /// The bird's-eye map `(J, X, Y)` = max over z, fused.
    fn bev<'py>(
        &self,
        py: Python<'py>,
        heatmaps: &Heatmaps,
    ) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        let hm = &heatmaps.inner;
        let out = run_detached(py, || backproject::bev(&self.table, hm))?.map_err(value_error)?;
        let [x, y, _] = self.table.space.voxels;
        to_numpy(py, out, &[hm.joints, x, y])
    }

    /// Columns `(K, J, Z)` at `(K, 2)` integer cells `(ix, iy)`.
    fn columns<'py>(
        &self,
        py: Python<'py>,
        heatmaps: &Heatmaps,
        cells: PyReadonlyArray2<'py, i64>,
    ) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        let hm = &heatmaps.inner;
        if cells.shape()[1] != 2 {
            return Err(PyValueError::new_err(format!(
                "cells: expected shape (K, 2), got {:?}",
                cells.shape()
            )));
        }
        let cells: Vec<[i64; 2]> = contiguous(&cells, "cells")?
            .chunks_exact(2)
            .map(|c| [c[0], c[1]])
            .collect();
        let out = run_detached(py, || backproject::columns(&self.table, hm, &cells))?
            .map_err(value_error)?;
        to_numpy(
            py,
            out,
            &[cells.len(), hm.joints, self.table.space.voxels[2]],
        )
    }
}

type PlanesResult<'py> = (
    Bound<'py, PyArrayDyn<f32>>,
    Bound<'py, PyArrayDyn<f64>>,
    f64,
);

/// Person planes `(K, 3, J, N, N)`, cube origins `(K, 3)` and spacing (mm).
#[pyfunction]
#[allow(clippy::too_many_arguments)]
fn person_planes<'py>(
    py: Python<'py>,
    rig: &Rig,
    heatmaps: &Heatmaps,
    centres: PyReadonlyArray2<'py, f64>,
    box_sizes: PyReadonlyArray2<'py, f64>,
    cube_size_mm: f64,
    cube_voxels: usize,
    aggregation: &str,
    bounds: Option<PyReadonlyArray2<'py, f64>>,
    memory_limit_bytes: usize,
) -> PyResult<PlanesResult<'py>> {
    let hm = &heatmaps.inner;
    let aggregation = Aggregation::parse(aggregation).map_err(value_error)?;
    if centres.shape()[1] != 3 || box_sizes.shape() != [centres.shape()[0], 2] {
        return Err(PyValueError::new_err(format!(
            "centres, box_sizes: expected shapes (K, 3) and (K, 2), got {:?} and {:?}",
            centres.shape(),
            box_sizes.shape()
        )));
    }
    let proposals: Vec<Proposal> = contiguous(&centres, "centres")?
        .chunks_exact(3)
        .zip(contiguous(&box_sizes, "box_sizes")?.chunks_exact(2))
        .map(|(c, b)| Proposal {
            centre: [c[0], c[1], c[2]],
            box_size: [b[0], b[1]],
        })
        .collect();
    let bounds = match &bounds {
        None => None,
        Some(b) => {
            let v = contiguous(b, "bounds")?;
            if v.len() != 6 {
                return Err(PyValueError::new_err(format!(
                    "bounds: expected shape (2, 3) = (min, max), got {:?}",
                    b.shape()
                )));
            }
            Some(Bounds {
                min: [v[0], v[1], v[2]],
                max: [v[3], v[4], v[5]],
            })
        }
    };
    let cube = Cube {
        size_mm: cube_size_mm,
        voxels: cube_voxels,
    };
    let out = run_detached(py, || {
        person::person_planes(
            &rig.inner,
            aggregation,
            hm,
            &proposals,
            cube,
            bounds,
            memory_limit_bytes,
        )
    })?
    .map_err(value_error)?;
    let k = proposals.len();
    Ok((
        to_numpy(py, out.planes, &[k, 3, hm.joints, cube_voxels, cube_voxels])?,
        to_numpy(py, out.origins, &[k, 3])?,
        out.spacing,
    ))
}

/// A rig's cameras for the refinement kernels, checked once.
#[pyclass(module = "fastervoxelpose._core", frozen)]
pub struct Cameras {
    inner: Vec<Camera>,
}

#[pymethods]
impl Cameras {
    #[new]
    fn new(cameras: PyReadonlyArray2<'_, f64>) -> PyResult<Self> {
        if cameras.shape()[1] != PACKED_CAMERA_LEN || cameras.shape()[0] == 0 {
            return Err(PyValueError::new_err(format!(
                "cameras: expected shape (V >= 1, {PACKED_CAMERA_LEN}), got {:?}",
                cameras.shape()
            )));
        }
        let inner = contiguous(&cameras, "cameras")?
            .chunks_exact(PACKED_CAMERA_LEN)
            .map(Camera::from_packed)
            .collect::<Result<Vec<_>, _>>()
            .map_err(value_error)?;
        Ok(Self { inner })
    }

    #[getter]
    fn num_views(&self) -> usize {
        self.inner.len()
    }
}

/// Fails unless `shape` is `expected` (`None`: any size there), naming `name`.
fn check_shape(
    name: &str,
    shape: &[usize],
    expected: &[Option<usize>],
    text: &str,
) -> PyResult<()> {
    let fits = shape.len() == expected.len()
        && shape
            .iter()
            .zip(expected)
            .all(|(s, e)| e.is_none_or(|e| e == *s));
    if fits {
        Ok(())
    } else {
        Err(PyValueError::new_err(format!(
            "{name}: expected shape {text}, got {shape:?}"
        )))
    }
}

type ProjectedPixels<'py> = (Bound<'py, PyArrayDyn<f64>>, Bound<'py, PyArrayDyn<f64>>);

/// World points `(N, 3)` -> pixels `(N, V, 2)` through every camera (with distortion) and depth
/// `(N, V)` (camera z; a pixel means something only where it is > 0).
#[pyfunction]
fn project_pixels<'py>(
    py: Python<'py>,
    cameras: &Cameras,
    points: PyReadonlyArray2<'py, f64>,
) -> PyResult<ProjectedPixels<'py>> {
    check_shape("points", points.shape(), &[None, Some(3)], "(N, 3)")?;
    let cams = &cameras.inner;
    let pts = contiguous(&points, "points")?;
    let (pixels, depth) = py.detach(|| {
        let mut pixels = Vec::with_capacity(pts.len() / 3 * cams.len() * 2);
        let mut depth = Vec::with_capacity(pts.len() / 3 * cams.len());
        for p in pts.chunks_exact(3) {
            for cam in cams {
                let (px, z) = triangulation::project(cam, &[p[0], p[1], p[2]]);
                pixels.extend(px);
                depth.push(z);
            }
        }
        (pixels, depth)
    });
    let n = pts.len() / 3;
    Ok((
        to_numpy(py, pixels, &[n, cams.len(), 2])?,
        to_numpy(py, depth, &[n, cams.len()])?,
    ))
}

/// Pixels `(N, V, 2)` (view `v` in camera `v`) -> undistorted normalised coordinates `(N, V, 2)`.
#[pyfunction]
fn undistort_pixels<'py>(
    py: Python<'py>,
    cameras: &Cameras,
    pixels: PyReadonlyArray3<'py, f64>,
) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
    let v = cameras.inner.len();
    check_shape(
        "pixels",
        pixels.shape(),
        &[None, Some(v), Some(2)],
        &format!("(N, {v}, 2)"),
    )?;
    let data = contiguous(&pixels, "pixels")?;
    let out = py.detach(|| triangulation::undistort_pixels(&cameras.inner, data));
    to_numpy(py, out, pixels.shape())
}

type TriangulationResult<'py> = (
    Bound<'py, PyArrayDyn<f64>>,
    Bound<'py, PyArrayDyn<bool>>,
    Bound<'py, PyArrayDyn<f64>>,
    Bound<'py, PyArrayDyn<f64>>,
);

/// Triangulates `N` points (see `triangulation::triangulate`): points `(N, 3)`, used views
/// `(N, V)`, residuals `(N, V)` and RMS `(N,)`.
#[pyfunction]
fn triangulate_points<'py>(
    py: Python<'py>,
    cameras: &Cameras,
    pixels: PyReadonlyArray3<'py, f64>,
    weights: PyReadonlyArray2<'py, f64>,
    gates: PyReadonlyArray2<'py, f64>,
    steps: usize,
) -> PyResult<TriangulationResult<'py>> {
    let v = cameras.inner.len();
    check_shape(
        "pixels",
        pixels.shape(),
        &[None, Some(v), Some(2)],
        &format!("(N, {v}, 2)"),
    )?;
    let n = pixels.shape()[0];
    let text = format!("({n}, {v})");
    check_shape("weights", weights.shape(), &[Some(n), Some(v)], &text)?;
    check_shape("gates", gates.shape(), &[Some(n), Some(v)], &text)?;
    let (px, w, g) = (
        contiguous(&pixels, "pixels")?,
        contiguous(&weights, "weights")?,
        contiguous(&gates, "gates")?,
    );
    let out = py.detach(|| triangulation::triangulate(&cameras.inner, px, w, g, steps));
    Ok((
        to_numpy(py, out.points, &[n, 3])?,
        to_numpy(py, out.used, &[n, v])?,
        to_numpy(py, out.residual_px, &[n, v])?,
        to_numpy(py, out.rms_px, &[n])?,
    ))
}

type PeaksResult<'py> = (
    Bound<'py, PyArrayDyn<f64>>,
    Bound<'py, PyArrayDyn<f32>>,
    Bound<'py, PyArrayDyn<i64>>,
);

/// Per pose, view and joint the sub-pixel heatmap peak nearest to `centres` `(K, V, J, 2)`
/// (heatmap coordinates) within `radii` `(K, V, J)`, where `search` `(K, V, J)`: positions
/// `(K, V, J, 2)` (NaN: none), values `(K, V, J)` (0: none), keys `(K, V, J)` (flat index into
/// `heatmaps` `(V, H, W, J)`, -1: none).
#[pyfunction]
fn heatmap_peaks<'py>(
    py: Python<'py>,
    heatmaps: PyReadonlyArray4<'py, f32>,
    centres: numpy::PyReadonlyArray4<'py, f64>,
    radii: PyReadonlyArray3<'py, i64>,
    search: PyReadonlyArray3<'py, bool>,
    min_peak: f32,
) -> PyResult<PeaksResult<'py>> {
    let &[views, height, width, joints] = heatmaps.shape() else {
        unreachable!("a 4-D array")
    };
    let k = centres.shape()[0];
    let text = format!("({k}, {views}, {joints})");
    check_shape(
        "centres",
        centres.shape(),
        &[Some(k), Some(views), Some(joints), Some(2)],
        &format!("({k}, {views}, {joints}, 2)"),
    )?;
    check_shape(
        "radii",
        radii.shape(),
        &[Some(k), Some(views), Some(joints)],
        &text,
    )?;
    check_shape(
        "search",
        search.shape(),
        &[Some(k), Some(views), Some(joints)],
        &text,
    )?;
    let stack = HeatmapStack {
        data: contiguous(&heatmaps, "heatmaps")?,
        views,
        height,
        width,
        joints,
    };
    let (c, r, s) = (
        contiguous(&centres, "centres")?,
        contiguous(&radii, "radii")?,
        contiguous(&search, "search")?,
    );
    let out = py.detach(|| pose_peaks(&stack, c, r, s, min_peak));
    Ok((
        to_numpy(py, out.positions, &[k, views, joints, 2])?,
        to_numpy(py, out.values, &[k, views, joints])?,
        to_numpy(py, out.keys, &[k, views, joints])?,
    ))
}

/// The association cost `(K, V, P)` of every pose, view and 2D person (see
/// `association::keypoint_costs`): `proj` `(K, V, J, 2)`, `front` `(K, V, J)`, the 2D people's
/// `pixels` `(V, P, J, 2)` and `scores` `(V, P, J)`, `pairs` `(L, 3)` (left, right, group 0/1).
#[pyfunction]
fn keypoint_costs<'py>(
    py: Python<'py>,
    proj: numpy::PyReadonlyArray4<'py, f64>,
    front: PyReadonlyArray3<'py, bool>,
    pixels: numpy::PyReadonlyArray4<'py, f64>,
    scores: PyReadonlyArray3<'py, f64>,
    pairs: PyReadonlyArray2<'py, i64>,
    min_joints: usize,
) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
    let &[k, v, j, _] = proj.shape() else {
        unreachable!("a 4-D array")
    };
    check_shape(
        "proj",
        proj.shape(),
        &[None, None, None, Some(2)],
        "(K, V, J, 2)",
    )?;
    check_shape(
        "front",
        front.shape(),
        &[Some(k), Some(v), Some(j)],
        &format!("({k}, {v}, {j})"),
    )?;
    let p = pixels.shape()[1];
    check_shape(
        "pixels",
        pixels.shape(),
        &[Some(v), None, Some(j), Some(2)],
        &format!("({v}, P, {j}, 2)"),
    )?;
    check_shape(
        "scores",
        scores.shape(),
        &[Some(v), Some(p), Some(j)],
        &format!("({v}, {p}, {j})"),
    )?;
    check_shape("pairs", pairs.shape(), &[None, Some(3)], "(L, 3)")?;
    let pairs = contiguous(&pairs, "pairs")?
        .chunks_exact(3)
        .map(|q| {
            let fits = q[0] >= 0 && q[1] >= 0 && (q[0] as usize) < j && (q[1] as usize) < j;
            if fits && (q[2] == 0 || q[2] == 1) {
                Ok(FlipPair {
                    left: q[0] as usize,
                    right: q[1] as usize,
                    group: q[2] as usize,
                })
            } else {
                Err(PyValueError::new_err(format!(
                    "pairs: expected joints in [0, {j}) and a group 0 or 1, got {q:?}"
                )))
            }
        })
        .collect::<PyResult<Vec<_>>>()?;
    let dims = Dims {
        poses: k,
        views: v,
        people: p,
        joints: j,
    };
    let (pr, fr, px, sc) = (
        contiguous(&proj, "proj")?,
        contiguous(&front, "front")?,
        contiguous(&pixels, "pixels")?,
        contiguous(&scores, "scores")?,
    );
    let costs = py.detach(|| association::keypoint_costs(dims, pr, fr, px, sc, &pairs, min_joints));
    to_numpy(py, costs, &[k, v, p])
}

/// The SIMD path the kernels run with on this CPU (`"avx512"`, `"avx2"` or `"baseline"`) and why.
#[pyfunction]
fn simd_path() -> (&'static str, String) {
    let (isa, reason) = crate::simd::isa_choice();
    (isa.name(), reason.clone())
}

/// Bytes a sampling table for `voxels` and `num_views` would need.
#[pyfunction]
fn required_table_bytes(voxels: [usize; 3], num_views: usize) -> PyResult<usize> {
    let space = Space::new([1.0; 3], [0.0; 3], voxels).map_err(value_error)?;
    Ok(table::SamplingTable::required_bytes(&space, num_views))
}

/// Sets the threads of the volume core's kernels; `None` = the default (`RAYON_NUM_THREADS`,
/// else one per core). Process-wide; inherited by forked children.
#[pyfunction]
#[pyo3(signature = (threads))]
fn set_num_threads(threads: Option<usize>) -> PyResult<()> {
    let threads = match threads {
        None => None,
        Some(n) => Some(std::num::NonZeroUsize::new(n).ok_or_else(|| {
            PyValueError::new_err("threads: expected a positive integer or None, got 0")
        })?),
    };
    pool::set_num_threads(threads);
    Ok(())
}

/// The threads asked for with `set_num_threads` (`None`: the default).
#[pyfunction]
fn requested_num_threads() -> Option<usize> {
    pool::requested_num_threads().map(std::num::NonZeroUsize::get)
}

/// The threads the volume core's kernels run on now.
#[pyfunction]
fn get_num_threads() -> PyResult<usize> {
    pool::num_threads().map_err(pool_error)
}

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Rig>()?;
    m.add_class::<SamplingTable>()?;
    m.add_class::<Heatmaps>()?;
    m.add_class::<Cameras>()?;
    m.add_function(wrap_pyfunction!(project_points, m)?)?;
    m.add_function(wrap_pyfunction!(person_planes, m)?)?;
    m.add_function(wrap_pyfunction!(project_pixels, m)?)?;
    m.add_function(wrap_pyfunction!(undistort_pixels, m)?)?;
    m.add_function(wrap_pyfunction!(triangulate_points, m)?)?;
    m.add_function(wrap_pyfunction!(heatmap_peaks, m)?)?;
    m.add_function(wrap_pyfunction!(keypoint_costs, m)?)?;
    m.add_function(wrap_pyfunction!(required_table_bytes, m)?)?;
    m.add_function(wrap_pyfunction!(set_num_threads, m)?)?;
    m.add_function(wrap_pyfunction!(requested_num_threads, m)?)?;
    m.add_function(wrap_pyfunction!(get_num_threads, m)?)?;
    m.add_function(wrap_pyfunction!(simd_path, m)?)?;
    m.add("PACKED_CAMERA_LEN", PACKED_CAMERA_LEN)?;
    Ok(())
}
