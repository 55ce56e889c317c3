//! Multi-view triangulation of the refinement stage (`fastervoxelpose.refine.triangulation`):
//! undistortion, projection, confidence-weighted DLT, Gauss-Newton on the reprojection error and
//! the leave-one-view-out search for outlier views, for `N` points seen by the `V` cameras of a rig.
//!
//! The maths is the numpy reference's, step by step (the tests hold the two within 1e-6 mm); the
//! layout is point-major: `pixels` `(N, V, 2)`, `weights` and `gates` `(N, V)`. One thread: a
//! frame's few hundred points take well under a millisecond, less than a thread pool's wake-up.
//! An observation is a pixel in the original (distorted) image with a weight, its confidence
//! (0 or NaN, or a non-finite pixel: not observed).

use crate::camera::Camera;

/// Fixed-point iterations of the undistortion (OpenCV uses 5; 20 reach 1e-6 px on the Pose2Sim
/// and Panoptic lenses); a point stops once it moves less than 1e-12.
const UNDISTORT_ITERATIONS: usize = 20;
/// Camera depth (mm) below which Gauss-Newton ignores a view (behind or on the camera).
const GN_MIN_DEPTH_MM: f64 = 1e-6;

/// The triangulation of `N` points (see [`triangulate`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Triangulated {
    /// `(N, 3)` world mm, NaN where fewer than two views agree.
    pub points: Vec<f64>,
    /// `(N, V)` the views kept.
    pub used: Vec<bool>,
    /// `(N, V)` reprojection error of every observed view, pixels (NaN where not observed).
    pub residual_px: Vec<f64>,
    /// `(N,)` RMS over the used views (NaN where no point).
    pub rms_px: Vec<f64>,
}

/// OpenCV's k1 k2 p1 p2 k3 distortion of normalised coordinates (the numpy reference's order of
/// operations).
#[inline]
fn distort(cam: &Camera, x: f64, y: f64) -> (f64, f64) {
    let [k1, k2, p1, p2, k3] = cam.dist;
    let r2 = x * x + y * y;
    let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
    (
        x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
        y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y,
    )
}

/// `x_cam = R (X - C)`.
#[inline]
fn to_camera(cam: &Camera, p: &[f64; 3]) -> [f64; 3] {
    let d = [
        p[0] - cam.centre.x,
        p[1] - cam.centre.y,
        p[2] - cam.centre.z,
    ];
    let r = &cam.r;
    [
        d[0] * r[(0, 0)] + d[1] * r[(0, 1)] + d[2] * r[(0, 2)],
        d[0] * r[(1, 0)] + d[1] * r[(1, 1)] + d[2] * r[(1, 2)],
        d[0] * r[(2, 0)] + d[1] * r[(2, 1)] + d[2] * r[(2, 2)],
    ]
}

/// World point -> (pixel with distortion, camera depth). No validity test: a point on or behind
/// the camera gives a meaningless (possibly non-finite) pixel, which the depth tells.
#[inline]
pub fn project(cam: &Camera, p: &[f64; 3]) -> ([f64; 2], f64) {
    let c = to_camera(cam, p);
    let (xd, yd) = distort(cam, c[0] / c[2], c[1] / c[2]);
    ([xd * cam.fx + cam.cx, yd * cam.fy + cam.cy], c[2])
}

/// Pixels `(N, V, 2)` through every camera -> undistorted normalised coordinates `(N, V, 2)`
/// (`x_cam / z`) by OpenCV's fixed-point iteration. Without any distortion in the rig the
/// normalised pixel itself (NaN stays NaN per coordinate); otherwise a pixel with a non-finite
/// coordinate is NaN in both.
pub fn undistort_pixels(cams: &[Camera], pixels: &[f64]) -> Vec<f64> {
    let views = cams.len();
    let distorted = cams.iter().any(|c| c.dist.iter().any(|&k| k != 0.0));
    let mut out = vec![0.0; pixels.len()];
    for (i, (px, o)) in pixels
        .chunks_exact(2)
        .zip(out.chunks_exact_mut(2))
        .enumerate()
    {
        let cam = &cams[i % views];
        let (x, y) = undistort(cam, px[0], px[1], distorted);
        o[0] = x;
        o[1] = y;
    }
    out
}

#[inline]
fn undistort(cam: &Camera, u: f64, v: f64, distorted: bool) -> (f64, f64) {
    let x0 = (u - cam.cx) / cam.fx;
    let y0 = (v - cam.cy) / cam.fy;
    if !distorted {
        return (x0, y0);
    }
    if !(x0.is_finite() && y0.is_finite()) {
        return (f64::NAN, f64::NAN);
    }
    let [k1, k2, p1, p2, k3] = cam.dist;
    let (mut x, mut y) = (x0, y0);
    for _ in 0..UNDISTORT_ITERATIONS {
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        let nx = (x0 - 2.0 * p1 * x * y - p2 * (r2 + 2.0 * x * x)) / radial;
        let ny = (y0 - p1 * (r2 + 2.0 * y * y) - 2.0 * p2 * x * y) / radial;
        let moved = (nx - x).abs().max((ny - y).abs());
        x = nx;
        y = ny;
        if moved < 1e-12 {
            break;
        }
    }
    (x, y)
}

/// numpy's `nan_to_num`: NaN -> 0, +-inf -> +-f64::MAX.
#[inline]
fn nan_to_num(x: f64) -> f64 {
    if x.is_nan() {
        0.0
    } else {
        x.clamp(f64::MIN, f64::MAX)
    }
}

/// Symmetric 3x3 `m` (upper triangle: m00 m01 m02 m11 m12 m22) solved for `b` by the adjugate;
/// NaN where near singular (`det < 1e-12 (trace / 3)^3`: rays within a fraction of a degree of
/// parallel, or one view).
#[inline]
fn solve(m: &[f64; 6], b: &[f64; 3]) -> [f64; 3] {
    let [a, b_, c, d, e, f] = *m;
    let adj = [
        d * f - e * e,
        c * e - b_ * f,
        b_ * e - c * d,
        a * f - c * c,
        b_ * c - a * e,
        a * d - b_ * b_,
    ];
    let det = a * adj[0] + b_ * adj[1] + c * adj[2];
    let scale = ((a + d + f) / 3.0).powi(3);
    if !(det.is_finite() && det > 1e-12 * scale && scale > 0.0) {
        return [f64::NAN; 3];
    }
    let inv = adj.map(|x| x / det);
    [
        inv[0] * b[0] + inv[1] * b[1] + inv[2] * b[2],
        inv[1] * b[0] + inv[3] * b[1] + inv[4] * b[2],
        inv[2] * b[0] + inv[4] * b[1] + inv[5] * b[2],
    ]
}

/// Adds `w r r^T` to the normal matrix and `w r e` to the right-hand side.
#[inline]
fn accumulate(m: &mut [f64; 6], rhs: &mut [f64; 3], row: &[f64; 3], w: f64, e: f64) {
    let wr = [row[0] * w, row[1] * w, row[2] * w];
    m[0] += wr[0] * row[0];
    m[1] += wr[0] * row[1];
    m[2] += wr[0] * row[2];
    m[3] += wr[1] * row[1];
    m[4] += wr[1] * row[2];
    m[5] += wr[2] * row[2];
    rhs[0] += wr[0] * e;
    rhs[1] += wr[1] * e;
    rhs[2] += wr[2] * e;
}

/// Weighted linear triangulation: per observation the rows `(x r3 - r1) . (X - C) = 0` and
/// `(y r3 - r2) . (X - C) = 0`, the normal equations solved.
fn dlt(cams: &[Camera], xy: &[f64], w: &[f64]) -> [f64; 3] {
    let mut m = [0.0; 6];
    let mut rhs = [0.0; 3];
    for (v, cam) in cams.iter().enumerate() {
        if w[v].is_nan() || w[v] <= 0.0 {
            continue;
        }
        let r = &cam.r;
        let c = [cam.centre.x, cam.centre.y, cam.centre.z];
        for (axis, coord) in [xy[2 * v], xy[2 * v + 1]].into_iter().enumerate() {
            let row = [
                coord * r[(2, 0)] - r[(axis, 0)],
                coord * r[(2, 1)] - r[(axis, 1)],
                coord * r[(2, 2)] - r[(axis, 2)],
            ];
            let along = row[0] * c[0] + row[1] * c[1] + row[2] * c[2];
            accumulate(&mut m, &mut rhs, &row, w[v], along);
        }
    }
    solve(&m, &rhs)
}

/// `steps` Gauss-Newton steps on the weighted squared reprojection error in undistorted
/// normalised coordinates scaled by the focal lengths. A step component that is not finite is
/// not taken (a NaN point stays NaN).
fn gauss_newton(cams: &[Camera], mut x: [f64; 3], xy: &[f64], w: &[f64], steps: usize) -> [f64; 3] {
    for _ in 0..steps {
        let mut m = [0.0; 6];
        let mut rhs = [0.0; 3];
        for (v, cam) in cams.iter().enumerate() {
            let p = to_camera(cam, &x);
            let z = p[2];
            if !(w[v] > 0.0 && z > GN_MIN_DEPTH_MM) {
                continue;
            }
            let r = &cam.r;
            for (axis, focal) in [cam.fx, cam.fy].into_iter().enumerate() {
                // d(p_axis / p_z)/dX = (r_axis - u r3) / p_z
                let u = p[axis] / z;
                let e = (xy[2 * v + axis] - u) * focal;
                let s = focal / z;
                let row = [
                    (r[(axis, 0)] - u * r[(2, 0)]) * s,
                    (r[(axis, 1)] - u * r[(2, 1)]) * s,
                    (r[(axis, 2)] - u * r[(2, 2)]) * s,
                ];
                accumulate(&mut m, &mut rhs, &row, w[v], e);
            }
        }
        let step = solve(&m, &rhs);
        for (xi, si) in x.iter_mut().zip(step) {
            if si.is_finite() {
                *xi += si;
            }
        }
    }
    x
}

/// The true reprojection error (with distortion) of `x` in every view where `mask`, pixels; NaN
/// elsewhere, behind the camera, or for a NaN point.
fn residuals(
    cams: &[Camera],
    x: &[f64; 3],
    pixels: &[f64],
    mask: impl Fn(usize) -> bool,
    out: &mut [f64],
) {
    let finite = x[0].is_finite();
    let xn = x.map(nan_to_num);
    for (v, cam) in cams.iter().enumerate() {
        let (px, z) = project(cam, &xn);
        let (dx, dy) = (px[0] - pixels[2 * v], px[1] - pixels[2 * v + 1]);
        out[v] = if mask(v) && z > 0.0 && finite {
            (dx * dx + dy * dy).sqrt()
        } else {
            f64::NAN
        };
    }
}

/// Scratch buffers of one point, reused across points.
struct Scratch {
    w: Vec<f64>,
    res: Vec<f64>,
    w_try: Vec<f64>,
    res_try: Vec<f64>,
    w_best: Vec<f64>,
    res_best: Vec<f64>,
}

impl Scratch {
    fn new(views: usize) -> Self {
        let v = || vec![0.0; views];
        Self {
            w: v(),
            res: v(),
            w_try: v(),
            res_try: v(),
            w_best: v(),
            res_best: v(),
        }
    }
}

/// Solves the point again without each observed view in turn and keeps the solution whose worst
/// remaining view fits best (updating `x`, `s.w`, `s.res`); a point that no subset solves is
/// given up (NaN, weights 0).
fn leave_one_out(
    cams: &[Camera],
    x: &mut [f64; 3],
    xy: &[f64],
    pixels: &[f64],
    steps: usize,
    s: &mut Scratch,
) {
    let mut best_score = f64::INFINITY;
    let mut best_x = [f64::NAN; 3];
    for left_out in 0..cams.len() {
        if s.w[left_out] <= 0.0 {
            continue; // not observed (weights here are never NaN)
        }
        s.w_try.copy_from_slice(&s.w);
        s.w_try[left_out] = 0.0;
        let x_try = gauss_newton(cams, dlt(cams, xy, &s.w_try), xy, &s.w_try, steps);
        if !x_try.iter().all(|c| c.is_finite()) {
            continue;
        }
        let w_try = &s.w_try;
        residuals(cams, &x_try, pixels, |v| w_try[v] > 0.0, &mut s.res_try);
        let worst = s
            .res_try
            .iter()
            .filter(|r| r.is_finite())
            .fold(f64::NEG_INFINITY, |a, &r| a.max(r));
        if worst < best_score {
            best_score = worst;
            best_x = x_try;
            s.w_best.copy_from_slice(&s.w_try);
            s.res_best.copy_from_slice(&s.res_try);
        }
    }
    if best_score.is_finite() {
        *x = best_x;
        s.w.copy_from_slice(&s.w_best);
        s.res.copy_from_slice(&s.res_best);
    } else {
        *x = [f64::NAN; 3];
        s.w.fill(0.0);
        s.res.fill(f64::NAN);
    }
}

/// Triangulates `N` points from their observations.
///
/// Confidence-weighted DLT on the undistorted rays, then `steps` Gauss-Newton steps. A point seen
/// by three or more views of which one disagrees (residual over its gate) is solved again without
/// each view in turn (see [`leave_one_out`]), while they disagree and three or more views remain.
/// A point whose used views still disagree, that has fewer than two, or that lies behind a used
/// camera is NaN. `pixels` `(N, V, 2)`, `weights` and `gates` `(N, V)`, with `V = cams.len()`
/// (the caller checks the shapes).
pub fn triangulate(
    cams: &[Camera],
    pixels: &[f64],
    weights: &[f64],
    gates: &[f64],
    steps: usize,
) -> Triangulated {
    let views = cams.len();
    let n = weights.len() / views.max(1);
    let xy_all = undistort_pixels(cams, pixels);
    let mut out = Triangulated {
        points: vec![f64::NAN; 3 * n],
        used: vec![false; n * views],
        residual_px: vec![f64::NAN; n * views],
        rms_px: vec![f64::NAN; n],
    };
    let mut s = Scratch::new(views);
    let mut xy = vec![0.0; 2 * views];
    for i in 0..n {
        let px = &pixels[2 * views * i..2 * views * (i + 1)];
        let gate = &gates[views * i..views * (i + 1)];
        let observed: Vec<bool> = (0..views)
            .map(|v| {
                weights[views * i + v] > 0.0 && px[2 * v].is_finite() && px[2 * v + 1].is_finite()
            })
            .collect();
        for v in 0..views {
            s.w[v] = if observed[v] {
                weights[views * i + v]
            } else {
                0.0
            };
        }
        for (dst, &src) in xy
            .iter_mut()
            .zip(&xy_all[2 * views * i..2 * views * (i + 1)])
        {
            *dst = nan_to_num(src);
        }
        let mut x = gauss_newton(cams, dlt(cams, &xy, &s.w), &xy, &s.w, steps);
        residuals(cams, &x, px, |v| observed[v], &mut s.res);
        loop {
            let count = s.w.iter().filter(|&&w| w > 0.0).count();
            let disagree = (0..views).any(|v| s.w[v] > 0.0 && s.res[v] > gate[v]);
            if count < 3 || !disagree {
                break;
            }
            leave_one_out(cams, &mut x, &xy, px, steps, &mut s);
        }
        let used = &mut out.used[views * i..views * (i + 1)];
        for ((u, w), r) in used.iter_mut().zip(&s.w).zip(&s.res) {
            *u = *w > 0.0 && r.is_finite();
        }
        let res = &mut out.residual_px[views * i..views * (i + 1)];
        residuals(cams, &x, px, |v| observed[v], res);
        let xn = x.map(nan_to_num);
        let mut count = 0usize;
        let mut bad = !x.iter().all(|c| c.is_finite());
        let mut sum_sq = 0.0;
        for v in 0..views {
            if used[v] {
                count += 1;
                sum_sq += res[v] * res[v];
                bad |= res[v] > gate[v] || project(&cams[v], &xn).1 <= 0.0;
            }
        }
        bad |= count < 2;
        if bad {
            used.fill(false);
        } else {
            out.points[3 * i..3 * i + 3].copy_from_slice(&x);
            out.rms_px[i] = (sum_sq / count as f64).sqrt();
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::ring_rig;

    fn cameras(views: usize) -> Vec<Camera> {
        ring_rig(views, [160, 120])
            .views
            .into_iter()
            .map(|v| v.camera)
            .collect()
    }

    fn observe(cams: &[Camera], points: &[[f64; 3]]) -> Vec<f64> {
        points
            .iter()
            .flat_map(|p| cams.iter().flat_map(|c| project(c, p).0))
            .collect()
    }

    #[test]
    fn undistortion_inverts_the_distortion() {
        let cams = cameras(4);
        let pixels = observe(&cams, &[[300.0, -200.0, 1200.0]]);
        let xy = undistort_pixels(&cams, &pixels);
        for (v, cam) in cams.iter().enumerate() {
            let (xd, yd) = distort(cam, xy[2 * v], xy[2 * v + 1]);
            assert!((xd * cam.fx + cam.cx - pixels[2 * v]).abs() < 1e-8);
            assert!((yd * cam.fy + cam.cy - pixels[2 * v + 1]).abs() < 1e-8);
        }
    }

    #[test]
    fn perfect_observations_give_the_point_back() {
        let cams = cameras(4);
        let truth = [[300.0, -200.0, 1200.0], [-500.0, 400.0, 100.0]];
        let pixels = observe(&cams, &truth);
        let t = triangulate(&cams, &pixels, &[1.0; 8], &[2.0; 8], 3);
        for (i, p) in truth.iter().enumerate() {
            for (a, b) in t.points[3 * i..3 * i + 3].iter().zip(p) {
                assert!((a - b).abs() < 1e-6, "{a} vs {b}");
            }
            assert!(t.rms_px[i] < 1e-6);
        }
        assert!(t.used.iter().all(|&u| u));
    }

    #[test]
    fn one_outlier_view_is_left_out() {
        let cams = cameras(4);
        let truth = [300.0, -200.0, 1200.0];
        let mut pixels = observe(&cams, &[truth]);
        pixels[2] += 60.0; // view 1 is off by 60 px
        let t = triangulate(&cams, &pixels, &[1.0; 4], &[2.0; 4], 3);
        assert_eq!(t.used, vec![true, false, true, true]);
        assert!((t.residual_px[1] - 60.0).abs() < 1.0);
        for (a, b) in t.points.iter().zip(truth) {
            assert!((a - b).abs() < 1e-6);
        }
    }

    #[test]
    fn fewer_than_two_views_or_disagreeing_views_give_nan() {
        let cams = cameras(3);
        let truth = [300.0, -200.0, 1200.0];
        let pixels = observe(&cams, &[truth]);
        let t = triangulate(&cams, &pixels, &[1.0, 0.0, f64::NAN], &[2.0; 3], 3);
        assert!(t.points.iter().all(|c| c.is_nan()) && t.rms_px[0].is_nan());
        assert!(
            t.residual_px.iter().all(|r| r.is_nan()),
            "no point, no residual"
        );
        let mut off = pixels.clone();
        off[2] += 60.0;
        let t = triangulate(&cams[..2], &off[..4], &[1.0; 2], &[2.0; 2], 3);
        assert!(t.points[0].is_nan() && !t.used.iter().any(|&u| u));
    }
}
