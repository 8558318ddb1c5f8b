//! A uniform spatial grid over one world's points, rebuilt per use with a
//! counting sort (no allocation once warm). Cells are at least the query
//! range wide, so a query visits the 3x3 cells around a point and its cost
//! grows with the number of nearby points, not with the number of points.

/// Bounding-box grid over `len` points (scratch memory, reused across builds).
#[derive(Clone, Debug, Default)]
pub struct Grid {
    cell: f32,
    inv_cell: f32,
    x0: f32,
    y0: f32,
    nx: usize,
    ny: usize,
    /// CSR over cells: points of cell c are `items[start[c]..start[c + 1]]`.
    start: Vec<u32>,
    /// Point indices sorted by cell (stable: increasing index within a cell).
    items: Vec<u32>,
    /// Cell of each point.
    cell_of: Vec<u32>,
}

impl Grid {
    /// Bins points `(xs[p], ys[p])` (shape `[P]`) into cells at least
    /// `min_cell` wide. The cell count is capped near `4 * P` (cells grow
    /// when the points are spread far apart).
    pub fn build(&mut self, xs: &[f32], ys: &[f32], min_cell: f32) {
        let p = xs.len();
        debug_assert_eq!(ys.len(), p);
        let (mut xmin, mut xmax, mut ymin, mut ymax) = (f32::MAX, f32::MIN, f32::MAX, f32::MIN);
        for i in 0..p {
            xmin = xmin.min(xs[i]);
            xmax = xmax.max(xs[i]);
            ymin = ymin.min(ys[i]);
            ymax = ymax.max(ys[i]);
        }
        if p == 0 {
            (xmin, xmax, ymin, ymax) = (0.0, 0.0, 0.0, 0.0);
        }
        let max_cells = (4 * p).max(16) as f32;
        let (w, h) = ((xmax - xmin).max(0.0), (ymax - ymin).max(0.0));
        let mut cell = min_cell.max(1e-6);
        // Grow the cell until the grid fits the cap.
        while ((w / cell).floor() + 1.0) * ((h / cell).floor() + 1.0) > max_cells {
            cell *= 1.5;
        }
        self.cell = cell;
        self.inv_cell = 1.0 / cell;
        self.x0 = xmin;
        self.y0 = ymin;
        self.nx = (w * self.inv_cell) as usize + 1;
        self.ny = (h * self.inv_cell) as usize + 1;
        let nc = self.nx * self.ny;
        self.start.clear();
        self.start.resize(nc + 1, 0);
        self.cell_of.clear();
        for i in 0..p {
            let c = self.cell_index(xs[i], ys[i]);
            self.cell_of.push(c as u32);
            self.start[c + 1] += 1;
        }
        for c in 0..nc {
            self.start[c + 1] += self.start[c];
        }
        self.items.clear();
        self.items.resize(p, 0);
        // Fill using start[c] as a cursor, then shift back.
        for i in 0..p {
            let c = self.cell_of[i] as usize;
            let slot = self.start[c] as usize;
            self.items[slot] = i as u32;
            self.start[c] += 1;
        }
        for c in (1..=nc).rev() {
            self.start[c] = self.start[c - 1];
        }
        self.start[0] = 0;
    }

    #[inline]
    fn cell_xy(&self, x: f32, y: f32) -> (usize, usize) {
        let cx = (((x - self.x0) * self.inv_cell).max(0.0) as usize).min(self.nx - 1);
        let cy = (((y - self.y0) * self.inv_cell).max(0.0) as usize).min(self.ny - 1);
        (cx, cy)
    }

    #[inline]
    fn cell_index(&self, x: f32, y: f32) -> usize {
        let (cx, cy) = self.cell_xy(x, y);
        cy * self.nx + cx
    }

    /// Calls `f(p)` for every point in the 3x3 cells around `(x, y)`: a
    /// superset of the points within the build's `min_cell` of it.
    #[inline]
    pub fn for_each_near(&self, x: f32, y: f32, mut f: impl FnMut(u32)) {
        let (cx, cy) = self.cell_xy(x, y);
        let (x_lo, x_hi) = (cx.saturating_sub(1), (cx + 1).min(self.nx - 1));
        let (y_lo, y_hi) = (cy.saturating_sub(1), (cy + 1).min(self.ny - 1));
        for gy in y_lo..=y_hi {
            let row = gy * self.nx;
            let (a, b) = (
                self.start[row + x_lo] as usize,
                self.start[row + x_hi + 1] as usize,
            );
            for &item in &self.items[a..b] {
                f(item);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn finds_exactly_the_brute_force_neighbours() {
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(7);
        let mut grid = Grid::default();
        for &(p, spread, r) in &[
            (50usize, 1.0f32, 0.3f32),
            (300, 3.0, 0.14),
            (5, 0.0, 1.0),
            (200, 100.0, 0.01),
        ] {
            let xs: Vec<f32> = (0..p).map(|_| rng.random_range(-spread..=spread)).collect();
            let ys: Vec<f32> = (0..p).map(|_| rng.random_range(-spread..=spread)).collect();
            grid.build(&xs, &ys, r);
            for q in 0..p {
                let mut got = Vec::new();
                grid.for_each_near(xs[q], ys[q], |j| {
                    let d2 = (xs[j as usize] - xs[q]).powi(2) + (ys[j as usize] - ys[q]).powi(2);
                    if d2 < r * r {
                        got.push(j as usize);
                    }
                });
                got.sort();
                let want: Vec<usize> = (0..p)
                    .filter(|&j| (xs[j] - xs[q]).powi(2) + (ys[j] - ys[q]).powi(2) < r * r)
                    .collect();
                assert_eq!(got, want, "p={p} spread={spread} q={q}");
            }
        }
    }

    #[test]
    fn cell_count_is_capped() {
        let mut grid = Grid::default();
        grid.build(&[-1000.0, 1000.0], &[-1000.0, 1000.0], 0.001);
        assert!(grid.nx * grid.ny <= 16, "{}x{}", grid.nx, grid.ny);
    }
}
