//! Heatmap association of the refinement stage (`fastervoxelpose.refine.association`): per pose,
//! view and joint, the sub-pixel peak of the joint's heatmap nearest to the projected joint.
//!
//! Heatmaps are one frame's `(V, H, W, J)` float32 (channel-last, as the model takes them); only
//! the windows around the projected joints are read. One thread (see `triangulation.rs`).

/// One search: where the projected joint lands in the heatmap and how far to look.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Window {
    /// The projected joint, heatmap coordinates (x, y).
    pub centre: [f64; 2],
    /// Half-width of the square window, heatmap pixels (>= 0).
    pub radius: i64,
}

/// The peak a [`Window`] found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Peak {
    /// Integer peak position (x, y).
    pub pixel: [i64; 2],
    /// Sub-pixel position: `pixel` plus the parabola vertex offsets (each within +-0.5).
    pub position: [f64; 2],
    /// The heatmap value at `pixel`.
    pub value: f32,
}

/// A `(V, H, W, J)` heatmap stack viewed in place.
#[derive(Debug, Clone, Copy)]
pub struct HeatmapStack<'a> {
    pub data: &'a [f32],
    pub views: usize,
    pub height: usize,
    pub width: usize,
    pub joints: usize,
}

impl HeatmapStack<'_> {
    #[inline]
    fn at(&self, view: usize, joint: usize, x: i64, y: i64) -> f32 {
        self.data
            [((view * self.height + y as usize) * self.width + x as usize) * self.joints + joint]
    }

    /// The value at (x, y), -1 off the heatmap (the reference's padding: never a peak, and
    /// below every peak's neighbours).
    #[inline]
    fn padded(&self, view: usize, joint: usize, x: i64, y: i64) -> f32 {
        if x < 0 || y < 0 || x >= self.width as i64 || y >= self.height as i64 {
            -1.0
        } else {
            self.at(view, joint, x, y)
        }
    }

    /// The local maximum (>= its 8 neighbours, at least `min_peak`) in the window nearest to its
    /// centre (the heatmaps hold every person: the highest peak may be another person's joint),
    /// the first in row-major window order on ties; `None` when the window has none.
    ///
    /// The window is searched in square rings around the rounded centre, nearest first, and the
    /// search stops at the first ring that cannot hold a nearer cell (a cell of ring `r` is at
    /// least `r - 0.5` from the centre): a joint's peak is usually within a ring or two, so few
    /// of the window's cells are read (the heatmaps are channel-last: each cell is a cache line).
    pub fn peak(&self, view: usize, joint: usize, window: &Window, min_peak: f32) -> Option<Peak> {
        let [hx, hy] = window.centre;
        let (cx, cy) = (hx.round_ties_even() as i64, hy.round_ties_even() as i64);
        // (d2, y, x, value): ordered by distance, then row-major
        let mut best: Option<(f64, i64, i64, f32)> = None;
        for ring in 0..=window.radius.max(0) {
            let reach = ring as f64 - 0.5;
            if best.is_some_and(|(d2, ..)| d2 + 1e-9 < reach * reach) {
                break;
            }
            for dy in -ring..=ring {
                let step = if dy.abs() == ring {
                    1
                } else {
                    (2 * ring).max(1) as usize
                };
                for dx in (-ring..=ring).step_by(step) {
                    let (x, y) = (cx + dx, cy + dy);
                    if x < 0 || y < 0 || x >= self.width as i64 || y >= self.height as i64 {
                        continue;
                    }
                    let value = self.at(view, joint, x, y);
                    if !(value >= min_peak
                        && value > -1.0
                        && self.local_max(view, joint, x, y, value))
                    {
                        continue;
                    }
                    let d2 = (x as f64 - hx).powi(2) + (y as f64 - hy).powi(2);
                    let nearer =
                        best.is_none_or(|(b, by, bx, _)| d2 < b || (d2 == b && (y, x) < (by, bx)));
                    if nearer {
                        best = Some((d2, y, x, value));
                    }
                }
            }
        }
        best.map(|(_, y, x, value)| Peak {
            pixel: [x, y],
            position: [
                x as f64 + self.vertex(view, joint, x, y, true),
                y as f64 + self.vertex(view, joint, x, y, false),
            ],
            value,
        })
    }

    /// Whether `value` at (x, y) is >= its 8 neighbours (off the heatmap: -1).
    #[inline]
    fn local_max(&self, view: usize, joint: usize, x: i64, y: i64, value: f32) -> bool {
        (-1..=1).all(|dy| {
            (-1..=1)
                .all(|dx| (dx == 0 && dy == 0) || value >= self.padded(view, joint, x + dx, y + dy))
        })
    }

    /// Per axis the vertex of the parabola through the logarithms of the peak and its two
    /// neighbours (exact for a Gaussian), clipped to half a pixel; 0 at the border or where a
    /// value is below 1e-6.
    fn vertex(&self, view: usize, joint: usize, x: i64, y: i64, along_x: bool) -> f64 {
        let (pos, n) = if along_x {
            (x, self.width)
        } else {
            (y, self.height)
        };
        if pos <= 0 || pos >= n as i64 - 1 {
            return 0.0;
        }
        let (dx, dy) = if along_x { (1, 0) } else { (0, 1) };
        let c = f64::from(self.at(view, joint, x, y));
        let a = f64::from(self.at(view, joint, x - dx, y - dy));
        let b = f64::from(self.at(view, joint, x + dx, y + dy));
        if !(a > 1e-6 && b > 1e-6 && c > 1e-6) {
            return 0.0;
        }
        let (la, lb, lc) = (a.ln(), b.ln(), c.ln());
        let denom = la - 2.0 * lc + lb;
        if denom < -1e-12 {
            (0.5 * (la - lb) / denom).clamp(-0.5, 0.5)
        } else {
            0.0 // flat or not a maximum
        }
    }
}

/// The peaks of pose windows in `(K, V, J)` order (view `v`, joint `j` of each pose): `centres`
/// `(K, V, J, 2)`, `radii` and `search` `(K, V, J)` (false: no search, no peak).
#[derive(Debug, Clone, PartialEq)]
pub struct PosePeaks {
    /// `(K, V, J, 2)` sub-pixel peak positions, heatmap coordinates (NaN: no peak).
    pub positions: Vec<f64>,
    /// `(K, V, J)` peak values (0: no peak).
    pub values: Vec<f32>,
    /// `(K, V, J)` the peak's flat index in the `(V, H, W, J)` stack (-1: no peak): two
    /// observations with one key are one peak.
    pub keys: Vec<i64>,
}

/// [`HeatmapStack::peak`] for every pose, view and joint (see [`PosePeaks`]).
pub fn pose_peaks(
    stack: &HeatmapStack<'_>,
    centres: &[f64],
    radii: &[i64],
    search: &[bool],
    min_peak: f32,
) -> PosePeaks {
    let n = radii.len();
    let mut out = PosePeaks {
        positions: vec![f64::NAN; 2 * n],
        values: vec![0.0; n],
        keys: vec![-1; n],
    };
    for i in 0..n {
        if !search[i] {
            continue;
        }
        let (joint, view) = (i % stack.joints, (i / stack.joints) % stack.views);
        let window = Window {
            centre: [centres[2 * i], centres[2 * i + 1]],
            radius: radii[i],
        };
        if let Some(peak) = stack.peak(view, joint, &window, min_peak) {
            let [x, y] = peak.pixel;
            out.positions[2 * i..2 * i + 2].copy_from_slice(&peak.position);
            out.values[i] = peak.value;
            out.keys[i] = ((view as i64 * stack.height as i64 + y) * stack.width as i64 + x)
                * stack.joints as i64
                + joint as i64;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One view, one joint: Gaussians (sigma 2) at the given sub-pixel centres.
    fn gaussians(width: usize, height: usize, centres: &[[f64; 2]]) -> Vec<f32> {
        let mut data = vec![0.0f32; width * height];
        for y in 0..height {
            for x in 0..width {
                data[y * width + x] = centres
                    .iter()
                    .map(|c| (-((x as f64 - c[0]).powi(2) + (y as f64 - c[1]).powi(2)) / 8.0).exp())
                    .fold(0.0, f64::max) as f32;
            }
        }
        data
    }

    fn stack(data: &[f32], width: usize, height: usize) -> HeatmapStack<'_> {
        HeatmapStack {
            data,
            views: 1,
            height,
            width,
            joints: 1,
        }
    }

    #[test]
    fn finds_a_gaussian_to_sub_pixel_precision() {
        let data = gaussians(40, 30, &[[17.3, 11.8]]);
        let window = Window {
            centre: [15.0, 13.0],
            radius: 4,
        };
        let peak = stack(&data, 40, 30).peak(0, 0, &window, 0.15).unwrap();
        assert_eq!(peak.pixel, [17, 12]);
        assert!((peak.position[0] - 17.3).abs() < 1e-4 && (peak.position[1] - 11.8).abs() < 1e-4);
        assert!((peak.value - (-(0.09f64 + 0.04) / 8.0).exp() as f32).abs() < 1e-6);
    }

    #[test]
    fn takes_the_peak_nearest_to_the_centre_not_the_highest() {
        let mut data = gaussians(40, 30, &[[10.0, 10.0], [20.0, 10.0]]);
        data[10 * 40 + 20] = 2.0; // the far one is higher
        let window = Window {
            centre: [12.0, 10.0],
            radius: 9,
        };
        let peak = stack(&data, 40, 30).peak(0, 0, &window, 0.15).unwrap();
        assert_eq!(peak.pixel, [10, 10]);
        let narrow = Window {
            centre: [15.0, 10.0],
            radius: 2,
        };
        assert!(stack(&data, 40, 30).peak(0, 0, &narrow, 0.15).is_none());
        assert!(stack(&data, 40, 30).peak(0, 0, &window, 2.5).is_none());
    }

    #[test]
    fn equally_near_peaks_go_to_the_first_in_row_major_order() {
        let data = gaussians(
            40,
            30,
            &[[20.0, 7.0], [14.0, 13.0], [26.0, 13.0], [20.0, 19.0]],
        );
        let window = Window {
            centre: [20.0, 13.0],
            radius: 8,
        };
        let peak = stack(&data, 40, 30).peak(0, 0, &window, 0.15).unwrap();
        assert_eq!(peak.pixel, [20, 7]);
    }

    #[test]
    fn a_peak_on_the_border_has_no_sub_pixel_offset() {
        let data = gaussians(40, 30, &[[0.0, 12.4]]);
        let window = Window {
            centre: [1.0, 12.0],
            radius: 3,
        };
        let peak = stack(&data, 40, 30).peak(0, 0, &window, 0.15).unwrap();
        assert_eq!(peak.pixel, [0, 12]);
        assert_eq!(peak.position[0], 0.0);
        assert!((peak.position[1] - 12.4).abs() < 1e-4);
    }
}
