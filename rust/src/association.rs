//! Keypoint association cost of the refinement stage (`fastervoxelpose.refine.association`):
//! how well each view's 2D people match each 3D pose's reprojection.
//!
//! Per pose, view and 2D person: per joint the pixel distance of the 2D joint to the projected
//! joint, with the left/right pairs of each body group read the better way for the group as a
//! whole; the median over the joints both have, divided by the pose's size in the view (the
//! larger side of its projected bounding box). One thread (see `triangulation.rs`).

/// The shapes of one frame's association: `poses` K, `views` V, `people` P (2D people per view,
/// padded), `joints` J.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Dims {
    pub poses: usize,
    pub views: usize,
    pub people: usize,
    pub joints: usize,
}

/// A left/right joint pair and its body group (0 upper body, 1 lower body: each group's pairs
/// are read crossed or not together). The caller checks `group < 2` and the joints.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FlipPair {
    pub left: usize,
    pub right: usize,
    pub group: usize,
}

/// The larger side of the bounding box of the `front` joints of one projected pose (0 with fewer
/// than two).
fn pose_size(pixels: &[f64], front: &[bool]) -> f64 {
    let mut lo = [f64::INFINITY; 2];
    let mut hi = [f64::NEG_INFINITY; 2];
    let mut count = 0;
    for (p, _) in pixels.chunks_exact(2).zip(front).filter(|(_, &f)| f) {
        count += 1;
        for axis in 0..2 {
            lo[axis] = lo[axis].min(p[axis]);
            hi[axis] = hi[axis].max(p[axis]);
        }
    }
    if count < 2 {
        0.0
    } else {
        (hi[0] - lo[0]).max(hi[1] - lo[1])
    }
}

#[inline]
fn distance(a: [f64; 2], b: [f64; 2]) -> f64 {
    let (dx, dy) = (a[0] - b[0], a[1] - b[1]);
    (dx * dx + dy * dy).sqrt()
}

/// numpy's `nanmedian` of `values` (NaN where none is finite), reordering them.
fn nan_median(values: &mut Vec<f64>) -> f64 {
    values.retain(|v| !v.is_nan());
    let n = values.len();
    if n == 0 {
        return f64::NAN;
    }
    values.sort_unstable_by(|a, b| a.total_cmp(b));
    if n % 2 == 1 {
        values[n / 2]
    } else {
        (values[n / 2 - 1] + values[n / 2]) / 2.0
    }
}

/// The `(K, V, P)` association costs: `proj` `(K, V, J, 2)` and `front` `(K, V, J)` the poses'
/// pixels and in-front mask; `pixels` `(V, P, J, 2)` and `scores` `(V, P, J)` the 2D people (a
/// joint with score <= 0 is missing); infinite where a pose and a 2D person share fewer than
/// `min_joints` joints or the pose has no size in the view.
pub fn keypoint_costs(
    dims: Dims,
    proj: &[f64],
    front: &[bool],
    pixels: &[f64],
    scores: &[f64],
    pairs: &[FlipPair],
    min_joints: usize,
) -> Vec<f64> {
    let Dims {
        poses,
        views,
        people,
        joints,
    } = dims;
    let mut costs = vec![f64::INFINITY; poses * views * people];
    let mut projected = vec![[f64::NAN; 2]; joints];
    let mut detected = vec![[f64::NAN; 2]; joints];
    let mut d = vec![0.0; joints];
    let mut out = vec![0.0; joints];
    let mut both = vec![false; pairs.len()];
    let mut sorted = Vec::with_capacity(joints);
    for k in 0..poses {
        for v in 0..views {
            let pose = (k * views + v) * joints;
            let size = pose_size(
                &proj[2 * pose..2 * (pose + joints)],
                &front[pose..pose + joints],
            );
            for (j, p) in projected.iter_mut().enumerate() {
                *p = if front[pose + j] {
                    [proj[2 * (pose + j)], proj[2 * (pose + j) + 1]]
                } else {
                    [f64::NAN; 2]
                };
            }
            for person in 0..people {
                let det = (v * people + person) * joints;
                for (j, q) in detected.iter_mut().enumerate() {
                    *q = if scores[det + j] > 0.0 {
                        [pixels[2 * (det + j)], pixels[2 * (det + j) + 1]]
                    } else {
                        [f64::NAN; 2]
                    };
                }
                for j in 0..joints {
                    d[j] = distance(detected[j], projected[j]);
                }
                // each group's pairs read crossed where that sums to less (the far-apart wrists
                // and ankles decide, not the eyes, which a pose's error can cross)
                let mut straight = [0.0; 2];
                let mut crossed = [0.0; 2];
                for (i, pair) in pairs.iter().enumerate() {
                    let (a, b) = (pair.left, pair.right);
                    let (ab, ba) = (
                        distance(detected[b], projected[a]),
                        distance(detected[a], projected[b]),
                    );
                    let has =
                        d[a].is_finite() && d[b].is_finite() && ab.is_finite() && ba.is_finite();
                    both[i] = has;
                    if has {
                        straight[pair.group] += d[a] + d[b];
                        crossed[pair.group] += ab + ba;
                    }
                }
                out.copy_from_slice(&d);
                for (i, pair) in pairs.iter().enumerate() {
                    if both[i] && crossed[pair.group] < straight[pair.group] {
                        let (a, b) = (pair.left, pair.right);
                        out[a] = distance(detected[b], projected[a]);
                        out[b] = distance(detected[a], projected[b]);
                    }
                }
                let shared = out.iter().filter(|x| x.is_finite()).count();
                if shared >= min_joints && size > 0.0 {
                    sorted.clear();
                    sorted.extend_from_slice(&out);
                    let median = if shared == 0 {
                        0.0
                    } else {
                        nan_median(&mut sorted)
                    };
                    costs[(k * views + v) * people + person] = median / size;
                }
            }
        }
    }
    costs
}

#[cfg(test)]
mod tests {
    use super::*;

    const DIMS: Dims = Dims {
        poses: 1,
        views: 1,
        people: 2,
        joints: 4,
    };

    /// A square pose 100 px wide; joints 0/1 and 2/3 are left/right pairs of groups 0 and 1.
    fn pose() -> Vec<f64> {
        vec![0.0, 0.0, 100.0, 0.0, 0.0, 100.0, 100.0, 100.0]
    }

    #[test]
    fn the_cost_is_the_median_distance_over_the_pose_size() {
        let proj = pose();
        let mut people = pose();
        people.extend(pose().iter().map(|x| x + 3.0));
        people[8] += 10.0; // person 1's joint 0 is 13 px away in x and 3 in y, the rest 3 * sqrt 2
        let costs = keypoint_costs(DIMS, &proj, &[true; 4], &people, &[1.0; 8], &[], 3);
        assert_eq!(costs[0], 0.0);
        assert!((costs[1] - 18f64.sqrt() / 100.0).abs() < 1e-12);
        let few = keypoint_costs(
            DIMS,
            &proj,
            &[true; 4],
            &people,
            &[1.0, 1.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0],
            &[],
            3,
        );
        assert_eq!(few[0], f64::INFINITY);
        assert!(
            (few[1] - 18f64.sqrt() / 100.0).abs() < 1e-12,
            "median of 13.3, 4.2, 4.2"
        );
    }

    #[test]
    fn a_swapped_pair_is_read_crossed_per_group() {
        let proj = pose();
        let mut people = pose();
        people.swap(0, 2); // person 0's joints 0 and 1 swapped (group 0)
        people.extend(pose());
        let pairs = [
            FlipPair {
                left: 0,
                right: 1,
                group: 0,
            },
            FlipPair {
                left: 2,
                right: 3,
                group: 1,
            },
        ];
        let costs = keypoint_costs(DIMS, &proj, &[true; 4], &people, &[1.0; 8], &pairs, 3);
        assert_eq!(costs, vec![0.0, 0.0]);
        let straight = keypoint_costs(DIMS, &proj, &[true; 4], &people, &[1.0; 8], &[], 3);
        assert_eq!(straight[0], 50.0 / 100.0, "median of 100, 100, 0, 0");
    }
}
