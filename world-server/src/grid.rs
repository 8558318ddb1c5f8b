//! Uniform spatial grids for neighbour queries within one world.
//!
//! [`Grid`] bins points into the cells of their bounding box with a counting
//! sort (no allocation once warm). Cells are at least the query range wide,
//! so a query visits the 3x3 cells around a point and its cost grows with
//! the number of nearby points, not with the number of points. The cell
//! count is capped at about 2 per point (cells widen when points are spread
//! far apart), so a build is O(points) whatever the world's extent.
//! [`Bins`] is the incremental variant used while placing entities.

/// Bounding-box grid over `P` points (scratch memory, reused across builds).
#[derive(Clone, Debug, Default)]
pub struct Grid {
    inv_cell: f32,
    x0: f32,
    y0: f32,
    nx: usize,
    ny: usize,
    /// CSR over cells: points of cell c are `items[start[c]..start[c + 1]]`.
    start: Vec<u32>,
    /// Point indices sorted by cell (increasing index within a cell).
    items: Vec<u32>,
    /// Cell of each point `[P]`.
    cell_of: Vec<u32>,
}

impl Grid {
    /// Bins points `(xs[p], ys[p])` (shape `[P]`) into cells at least
    /// `min_cell` wide. Non-finite coordinates land in a border cell.
    pub fn build(&mut self, xs: &[f32], ys: &[f32], min_cell: f32) {
        self.build_capped(xs, ys, min_cell, 2);
    }

    /// [`Grid::build`] with at most about `cells_per_point` cells per point
    /// (more cells: fewer candidates per query, a longer prefix sum).
    pub fn build_capped(&mut self, xs: &[f32], ys: &[f32], min_cell: f32, cells_per_point: usize) {
        let p = xs.len();
        debug_assert_eq!(ys.len(), p);
        let (mut xmin, mut xmax, mut ymin, mut ymax) = (f32::MAX, f32::MIN, f32::MAX, f32::MIN);
        for i in 0..p {
            xmin = xmin.min(xs[i]);
            xmax = xmax.max(xs[i]);
            ymin = ymin.min(ys[i]);
            ymax = ymax.max(ys[i]);
        }
        if p == 0 || !(xmax - xmin).is_finite() || !(ymax - ymin).is_finite() {
            (xmin, xmax, ymin, ymax) = (0.0, 0.0, 0.0, 0.0);
        }
        let max_cells = (cells_per_point.max(1) * p).max(16) as f32;
        let (w, h) = ((xmax - xmin).max(0.0), (ymax - ymin).max(0.0));
        let mut cell = min_cell.max(1e-6);
        let cells = |c: f32| ((w / c).floor() + 1.0) * ((h / c).floor() + 1.0);
        if cells(cell) > max_cells {
            // Smallest cell that fits the cap: w h / c^2 <~ max_cells, then fix up.
            cell = cell.max(((w * h) / max_cells).sqrt()).max((w.max(h)) / max_cells);
            while cells(cell) > max_cells {
                cell *= 1.25;
            }
        }
        self.inv_cell = 1.0 / cell;
        self.x0 = xmin;
        self.y0 = ymin;
        self.nx = (w * self.inv_cell) as usize + 1;
        self.ny = (h * self.inv_cell) as usize + 1;
        let nc = self.nx * self.ny;
        self.start.clear();
        self.start.resize(nc + 1, 0);
        self.cell_of.clear();
        self.cell_of.resize(p, 0);
        let start = &mut self.start[..nc + 1];
        let (inv, x0, y0, nx, ny) = (self.inv_cell, self.x0, self.y0, self.nx, self.ny);
        for ((c_out, &x), &y) in self.cell_of.iter_mut().zip(xs).zip(ys) {
            // `as usize` saturates (NaN -> 0), so every point maps to a valid cell.
            let cx = (((x - x0) * inv) as usize).min(nx - 1);
            let cy = (((y - y0) * inv) as usize).min(ny - 1);
            let c = cy * nx + cx;
            *c_out = c as u32;
            start[c] += 1;
        }
        // Inclusive prefix sums (start[c] = end of cell c), then place points
        // in reverse so that start[c] ends at the beginning of cell c.
        let mut acc = 0u32;
        for s in start[..nc].iter_mut() {
            acc += *s;
            *s = acc;
        }
        start[nc] = p as u32;
        self.items.clear();
        self.items.resize(p, 0);
        let items = &mut self.items[..p];
        for (i, &c) in self.cell_of.iter().enumerate().rev() {
            let slot = &mut start[c as usize];
            *slot -= 1;
            items[*slot as usize] = i as u32;
        }
    }

    #[inline]
    fn cell_xy(&self, x: f32, y: f32) -> (usize, usize) {
        // `as usize` saturates (NaN -> 0), so every point maps to a valid cell.
        let cx = (((x - self.x0) * self.inv_cell) as usize).min(self.nx - 1);
        let cy = (((y - self.y0) * self.inv_cell) as usize).min(self.ny - 1);
        (cx, cy)
    }

    /// The points in the 3x3 cells around `(x, y)` (a superset of the points
    /// within the build's `min_cell` of it), as up to 3 slices of point
    /// indices (one per cell row; unused rows are empty).
    #[inline]
    pub fn near(&self, x: f32, y: f32) -> [&[u32]; 3] {
        let (cx, cy) = self.cell_xy(x, y);
        let (x_lo, x_hi) = (cx.saturating_sub(1), (cx + 1).min(self.nx - 1));
        let (y_lo, y_hi) = (cy.saturating_sub(1), (cy + 1).min(self.ny - 1));
        let mut out: [&[u32]; 3] = [&[], &[], &[]];
        for (k, gy) in (y_lo..=y_hi).enumerate() {
            let row = gy * self.nx;
            let (a, b) = (self.start[row + x_lo] as usize, self.start[row + x_hi + 1] as usize);
            out[k] = &self.items[a..b];
        }
        out
    }
}

/// Incremental bins for rejection sampling: insert points one by one and ask
/// whether any inserted point lies closer than `dmin` (at most the cell
/// width) to a candidate. Covers `[-half, half]^2`; points outside are
/// binned at the border (still exact).
#[derive(Clone, Debug, Default)]
pub struct Bins {
    cell: f32,
    inv_cell: f32,
    half: f32,
    nx: usize,
    /// First point of each cell (`u32::MAX` = empty) `[nx * nx]`.
    head: Vec<u32>,
    /// Next point in the same cell `[points]`.
    next: Vec<u32>,
    xs: Vec<f32>,
    ys: Vec<f32>,
}

impl Bins {
    /// Empties the bins for points in `[-half, half]^2` with cells at least
    /// `min_cell` wide and at most about `max_cells` cells.
    pub fn reset(&mut self, half: f32, min_cell: f32, max_cells: usize) {
        let width = 2.0 * half.max(1e-6);
        let mut cell = min_cell.max(1e-6);
        let cap = max_cells.max(1) as f32;
        if (width / cell).ceil().powi(2) > cap {
            cell = width / cap.sqrt().floor().max(1.0);
        }
        self.cell = cell;
        self.inv_cell = 1.0 / cell;
        self.half = half;
        self.nx = ((width / cell).ceil() as usize).max(1);
        self.head.clear();
        self.head.resize(self.nx * self.nx, u32::MAX);
        self.next.clear();
        self.xs.clear();
        self.ys.clear();
    }

    #[inline]
    fn cell_xy(&self, x: f32, y: f32) -> (usize, usize) {
        let c = |v: f32| (((v + self.half) * self.inv_cell).max(0.0) as usize).min(self.nx - 1);
        (c(x), c(y))
    }

    /// Adds a point.
    pub fn insert(&mut self, x: f32, y: f32) {
        let (cx, cy) = self.cell_xy(x, y);
        let c = cy * self.nx + cx;
        self.next.push(self.head[c]);
        self.head[c] = self.xs.len() as u32;
        self.xs.push(x);
        self.ys.push(y);
    }

    /// Whether an inserted point is closer than `dmin` (<= the cell width) to `(x, y)`.
    pub fn any_within(&self, x: f32, y: f32, dmin: f32) -> bool {
        debug_assert!(dmin <= self.cell * 1.0001);
        let (cx, cy) = self.cell_xy(x, y);
        let d2 = dmin * dmin;
        for gy in cy.saturating_sub(1)..=(cy + 1).min(self.nx - 1) {
            for gx in cx.saturating_sub(1)..=(cx + 1).min(self.nx - 1) {
                let mut k = self.head[gy * self.nx + gx];
                while k != u32::MAX {
                    let (dx, dy) = (self.xs[k as usize] - x, self.ys[k as usize] - y);
                    if dx * dx + dy * dy < d2 {
                        return true;
                    }
                    k = self.next[k as usize];
                }
            }
        }
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// Every candidate [`Grid::near`] returns, in order.
    fn near(grid: &Grid, x: f32, y: f32) -> Vec<u32> {
        grid.near(x, y).concat()
    }

    #[test]
    fn finds_exactly_the_brute_force_neighbours() {
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(7);
        let mut grid = Grid::default();
        for &(p, spread, r) in &[(50usize, 1.0f32, 0.3f32), (300, 3.0, 0.14), (5, 0.0, 1.0), (200, 100.0, 0.01)] {
            let xs: Vec<f32> = (0..p).map(|_| rng.random_range(-spread..=spread)).collect();
            let ys: Vec<f32> = (0..p).map(|_| rng.random_range(-spread..=spread)).collect();
            grid.build(&xs, &ys, r);
            for q in 0..p {
                let mut got: Vec<usize> = near(&grid, xs[q], ys[q])
                    .into_iter()
                    .map(|j| j as usize)
                    .filter(|&j| (xs[j] - xs[q]).powi(2) + (ys[j] - ys[q]).powi(2) < r * r)
                    .collect();
                got.sort();
                let want: Vec<usize> =
                    (0..p).filter(|&j| (xs[j] - xs[q]).powi(2) + (ys[j] - ys[q]).powi(2) < r * r).collect();
                assert_eq!(got, want, "p={p} spread={spread} q={q}");
            }
        }
    }

    #[test]
    fn bins_answer_like_brute_force() {
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(3);
        let mut bins = Bins::default();
        for &(half, cap) in &[(1.0f32, 10_000usize), (6.0, 64), (1.0, 1)] {
            bins.reset(half, 0.1, cap);
            let mut pts: Vec<(f32, f32)> = Vec::new();
            for _ in 0..400 {
                // Some queries fall outside the covered square.
                let (x, y) = (rng.random_range(-1.2 * half..1.2 * half), rng.random_range(-1.2 * half..1.2 * half));
                let want = pts.iter().any(|&(a, b)| (a - x).powi(2) + (b - y).powi(2) < 0.01);
                assert_eq!(bins.any_within(x, y, 0.1), want);
                if rng.random::<bool>() {
                    bins.insert(x, y);
                    pts.push((x, y));
                }
            }
        }
    }

    #[test]
    fn wild_coordinates_stay_exact_and_cheap() {
        let mut grid = Grid::default();
        let xs = [-1e30f32, -1000.0, 0.0, 0.05, 1000.0, 1e30];
        let ys = [0.0f32; 6];
        grid.build(&xs, &ys, 0.1);
        assert!(grid.start.len() <= 17, "{}", grid.start.len());
        let got = near(&grid, 0.0, 0.0);
        assert!(got.contains(&2) && got.contains(&3));
        assert!(near(&grid, 1e30, 0.0).contains(&5));
    }
}
