//! Voxel correspondences the losses need, as plain row indices: equal-coordinate pairs between
//! one item of a coordinate list and one item of another (a sorted merge), the parent row of each
//! fine voxel at a coarser level, and the exact k nearest neighbours of query voxels among a set
//! of voxels (a uniform grid searched ring by ring).
//!
//! Host-side index work only: no tensors. Coordinate lists are sorted and unique, as the data
//! layer builds them, and item indices are the batch index in `Coord[0]`.

use std::collections::HashMap;
use std::ops::Range;

use super::error::LossError;
use lidar::kernel_map::Coord;

/// The rows of item `item` in a sorted coordinate list (empty when absent).
pub fn item_rows(coords: &[Coord], item: i32) -> Range<usize> {
    let start = coords.partition_point(|c| c[0] < item);
    let end = start + coords[start..].partition_point(|c| c[0] == item);
    start..end
}

/// The (x, y, z) of a coordinate.
#[inline]
pub fn xyz(c: &Coord) -> [i32; 3] {
    [c[1], c[2], c[3]]
}

/// Row pairs `(row in a, row in b)` of the voxels of item `item_a` of `a` and item `item_b` of
/// `b` with equal (x, y, z), ascending in both rows. A merge of the two sorted runs: O(n + m).
pub fn match_rows(a: &[Coord], item_a: i32, b: &[Coord], item_b: i32) -> Vec<(u32, u32)> {
    let (ra, rb) = (item_rows(a, item_a), item_rows(b, item_b));
    let mut out = Vec::with_capacity(ra.len().min(rb.len()));
    let (mut i, mut j) = (ra.start, rb.start);
    while i < ra.end && j < rb.end {
        match xyz(&a[i]).cmp(&xyz(&b[j])) {
            std::cmp::Ordering::Less => i += 1,
            std::cmp::Ordering::Greater => j += 1,
            std::cmp::Ordering::Equal => {
                out.push((i as u32, j as u32));
                i += 1;
                j += 1;
            }
        }
    }
    out
}

/// [`match_rows`] for every item `t` in `items`, item `t` of `a` against item `t` of `b`
/// (the strong view of scan `t` against the scan itself), concatenated in item order.
pub fn match_same_items(a: &[Coord], b: &[Coord], items: Range<i32>) -> Vec<(u32, u32)> {
    items.flat_map(|t| match_rows(a, t, b, t)).collect()
}

/// The rows of `range` that are not the first element of any pair (pairs ascending in it).
pub fn unmatched_rows(range: Range<usize>, pairs: &[(u32, u32)]) -> Vec<u32> {
    let mut out = Vec::with_capacity(range.len().saturating_sub(pairs.len()));
    let mut p = pairs.iter().map(|p| p.0 as usize).peekable();
    for r in range {
        while p.next_if(|&m| m < r).is_some() {}
        if p.next_if_eq(&r).is_none() {
            out.push(r as u32);
        }
    }
    out
}

/// For each voxel of `fine` (level 0), the row in `coarse` (level `level`, stride `2^level`) of
/// its parent `floor(c / 2^level)`, item unchanged. Binary search: O(n log m).
pub fn parent_rows(fine: &[Coord], coarse: &[Coord], level: u32) -> Result<Vec<u32>, LossError> {
    if level > 16 {
        return Err(LossError::config("parent level", format!("{level}: need 0 to 16")));
    }
    fine.iter()
        .enumerate()
        .map(|(i, c)| {
            let p = [c[0], c[1] >> level, c[2] >> level, c[3] >> level];
            coarse.binary_search(&p).map(|r| r as u32).map_err(|_| {
                LossError::shape(
                    "parent voxels",
                    format!("fine row {i} {c:?} has no parent {p:?} at level {level}"),
                )
            })
        })
        .collect()
}

/// One neighbour: its row in the searched set and its squared distance (voxel units).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub struct Neighbour {
    /// Squared Euclidean distance to the query.
    pub dist2: i64,
    /// Row in the searched point list.
    pub row: u32,
}

impl Neighbour {
    /// Euclidean distance.
    pub fn distance(&self) -> f64 {
        (self.dist2 as f64).sqrt()
    }
}

/// The k nearest neighbours of every query: `per_query = min(k, points)` each, nearest first,
/// ties broken by the lower row (so the result equals a brute-force sort by (distance, row)).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Knn {
    /// Neighbours of each query (the same for all queries: `min(k, points)`).
    pub per_query: usize,
    /// Query `q`'s neighbours are `neighbours[q * per_query..(q + 1) * per_query]`.
    pub neighbours: Vec<Neighbour>,
}

impl Knn {
    /// The neighbours of query `q`, nearest first.
    pub fn of(&self, q: usize) -> &[Neighbour] {
        &self.neighbours[q * self.per_query..(q + 1) * self.per_query]
    }
}

/// Exact k nearest neighbours of `queries` among `points` (Euclidean, integer voxel
/// coordinates). Points are bucketed in a uniform grid of power-of-two cells sized so that a
/// non-empty cell holds about `k` points; each query visits rings of cells outwards and stops as
/// soon as no unvisited cell can hold a point nearer than its k-th. Cost grows with the queries
/// times the points near them, not with queries × points.
pub fn k_nearest(queries: &[[i32; 3]], points: &[[i32; 3]], k: usize) -> Knn {
    let per_query = k.min(points.len());
    if per_query == 0 {
        return Knn { per_query, neighbours: Vec::new() };
    }
    let grid = Grid::new(points, per_query);
    let mut neighbours = Vec::with_capacity(queries.len() * per_query);
    let mut best: Vec<Neighbour> = Vec::with_capacity(per_query + 1);
    for q in queries {
        grid.search(q, points, per_query, &mut best);
        neighbours.extend_from_slice(&best);
    }
    Knn { per_query, neighbours }
}

/// Points bucketed by cell `c >> shift`, each cell a run of `order`.
struct Grid {
    shift: u32,
    cells: HashMap<[i32; 3], (u32, u32)>,
    order: Vec<u32>,
    lo: [i32; 3],
    hi: [i32; 3],
}

/// Largest cell edge tried is `2^MAX_SHIFT` voxels.
const MAX_SHIFT: u32 = 12;

fn cell_of(p: &[i32; 3], shift: u32) -> [i32; 3] {
    [p[0] >> shift, p[1] >> shift, p[2] >> shift]
}

/// Number of distinct cells of `points` at `shift`.
fn distinct_cells(points: &[[i32; 3]], shift: u32, scratch: &mut Vec<[i32; 3]>) -> usize {
    scratch.clear();
    scratch.extend(points.iter().map(|p| cell_of(p, shift)));
    scratch.sort_unstable();
    scratch.dedup();
    scratch.len()
}

impl Grid {
    fn new(points: &[[i32; 3]], k: usize) -> Self {
        // Grow the cell until a non-empty cell holds about k points: LiDAR voxels lie on
        // surfaces, so the bounding-box density would make cells far too large.
        let mut scratch = Vec::with_capacity(points.len());
        let mut shift = 0;
        while shift < MAX_SHIFT && points.len() < k * distinct_cells(points, shift, &mut scratch) {
            shift += 1;
        }
        let mut order: Vec<u32> = (0..points.len() as u32).collect();
        order.sort_unstable_by_key(|&r| (cell_of(&points[r as usize], shift), r));
        let mut cells = HashMap::new();
        let (mut lo, mut hi) = ([i32::MAX; 3], [i32::MIN; 3]);
        let mut s = 0;
        while s < order.len() {
            let c = cell_of(&points[order[s] as usize], shift);
            let mut e = s + 1;
            while e < order.len() && cell_of(&points[order[e] as usize], shift) == c {
                e += 1;
            }
            cells.insert(c, (s as u32, e as u32));
            for a in 0..3 {
                lo[a] = lo[a].min(c[a]);
                hi[a] = hi[a].max(c[a]);
            }
            s = e;
        }
        Grid { shift, cells, order, lo, hi }
    }

    /// Fills `best` with the `k` nearest points of `q`, nearest first.
    fn search(&self, q: &[i32; 3], points: &[[i32; 3]], k: usize, best: &mut Vec<Neighbour>) {
        best.clear();
        let cq = cell_of(q, self.shift);
        let cell = 1i64 << self.shift;
        let max_ring = (0..3).map(|a| (cq[a] - self.lo[a]).max(self.hi[a] - cq[a])).max();
        let max_ring = max_ring.unwrap_or(0).max(0);
        for r in 0..=max_ring {
            self.visit_ring(cq, r, |start, end| {
                for &row in &self.order[start as usize..end as usize] {
                    let p = &points[row as usize];
                    let d2 = (0..3).map(|a| (i64::from(p[a]) - i64::from(q[a])).pow(2)).sum();
                    insert(best, Neighbour { dist2: d2, row }, k);
                }
            });
            // A point in ring r + 1 or beyond differs by at least r·cell + 1 along some axis.
            let bound = i64::from(r) * cell + 1;
            if best.len() == k && best[k - 1].dist2 < bound * bound {
                break;
            }
        }
    }

    /// Calls `f(start, end)` for each non-empty cell at Chebyshev distance `r` from `c`.
    fn visit_ring(&self, c: [i32; 3], r: i32, mut f: impl FnMut(u32, u32)) {
        let clip = |a: usize, d: i32| {
            let v = c[a] + d;
            (self.lo[a]..=self.hi[a]).contains(&v)
        };
        for dx in -r..=r {
            if !clip(0, dx) {
                continue;
            }
            for dy in -r..=r {
                if !clip(1, dy) {
                    continue;
                }
                // Inside the ring's faces in x and y only the two z caps are on the ring.
                let on_shell = dx.abs() == r || dy.abs() == r;
                let step = if on_shell || r == 0 { 1 } else { 2 * r };
                let mut dz = -r;
                while dz <= r {
                    if clip(2, dz)
                        && let Some(&(s, e)) = self.cells.get(&[c[0] + dx, c[1] + dy, c[2] + dz])
                    {
                        f(s, e);
                    }
                    dz += step;
                }
            }
        }
    }
}

/// Inserts `n` into the sorted `best`, keeping at most `k`.
#[inline]
fn insert(best: &mut Vec<Neighbour>, n: Neighbour, k: usize) {
    if best.len() == k && n >= best[k - 1] {
        return;
    }
    let at = best.partition_point(|b| *b < n);
    best.insert(at, n);
    best.truncate(k);
}

#[cfg(test)]
mod tests {
    use super::*;
    use lidar::rng::SplitMix64;

    #[test]
    fn item_rows_finds_each_items_run() {
        let c = [[0, 1, 1, 1], [0, 2, 0, 0], [2, 0, 0, 0], [2, 5, 5, 5], [3, 0, 0, 1]];
        assert_eq!(item_rows(&c, 0), 0..2);
        assert_eq!(item_rows(&c, 1), 2..2);
        assert_eq!(item_rows(&c, 2), 2..4);
        assert_eq!(item_rows(&c, 3), 4..5);
        assert_eq!(item_rows(&c, 9), 5..5);
    }

    #[test]
    fn matches_equal_xyz_across_item_indices() {
        // Scan (item 0) and its copy (item 2) of a two-scan batch.
        let c = [
            [0, 0, 0, 0],
            [0, 0, 0, 1],
            [0, 1, -1, 0],
            [0, 3, 3, 3],
            [1, 0, 0, 0],
            [2, 0, 0, 1],
            [2, 3, 3, 3],
            [2, 4, 0, 0],
        ];
        assert_eq!(match_rows(&c, 0, &c, 2), vec![(1, 5), (3, 6)]);
        assert_eq!(match_rows(&c, 1, &c, 2), vec![]);
        assert_eq!(unmatched_rows(item_rows(&c, 0), &[(1, 5), (3, 6)]), vec![0, 2]);
        assert_eq!(unmatched_rows(0..3, &[]), vec![0, 1, 2]);
        // Across two lists: strong item t against weak item t.
        let strong = [[0, 0, 0, 1], [0, 9, 9, 9], [1, 0, 0, 0]];
        assert_eq!(match_same_items(&strong, &c, 0..2), vec![(0, 1), (2, 4)]);
    }

    #[test]
    fn parents_are_found_at_the_coarse_level() {
        let fine = [[0, -1, 0, 17], [0, 0, 0, 15], [1, 31, 32, 0]];
        let coarse = [[0, -1, 0, 1], [0, 0, 0, 0], [1, 1, 2, 0]];
        assert_eq!(parent_rows(&fine, &coarse, 4).unwrap(), vec![0, 1, 2]);
        let err = parent_rows(&fine, &coarse[..2], 4).unwrap_err();
        assert!(err.to_string().contains("fine row 2"), "{err}");
    }

    fn brute(queries: &[[i32; 3]], points: &[[i32; 3]], k: usize) -> Knn {
        let per_query = k.min(points.len());
        let mut neighbours = Vec::new();
        for q in queries {
            let mut all: Vec<Neighbour> = points
                .iter()
                .enumerate()
                .map(|(row, p)| Neighbour {
                    dist2: (0..3).map(|a| i64::from(p[a] - q[a]).pow(2)).sum(),
                    row: row as u32,
                })
                .collect();
            all.sort();
            neighbours.extend_from_slice(&all[..per_query]);
        }
        Knn { per_query, neighbours }
    }

    #[test]
    fn knn_of_a_hand_drawn_set() {
        let points = [[0, 0, 0], [2, 0, 0], [0, 3, 0], [10, 10, 10], [-1, 0, 0]];
        let got = k_nearest(&[[1, 0, 0], [9, 9, 9]], &points, 3);
        assert_eq!(got.per_query, 3);
        // From (1,0,0): rows 0 and 1 at 1 (row order breaks the tie), row 4 at 2.
        let d: Vec<(u32, i64)> = got.of(0).iter().map(|n| (n.row, n.dist2)).collect();
        assert_eq!(d, vec![(0, 1), (1, 1), (4, 4)]);
        assert_eq!(got.of(1)[0], Neighbour { dist2: 3, row: 3 });
        assert!((got.of(0)[2].distance() - 2.0).abs() < 1e-12);
        // Fewer points than k: every point, for every query; none at all: empty.
        assert_eq!(k_nearest(&[[0, 0, 0]], &points[..2], 3).per_query, 2);
        assert_eq!(k_nearest(&[[0, 0, 0]], &[], 3).neighbours, vec![]);
    }

    #[test]
    fn knn_equals_brute_force_on_surface_like_clouds() {
        let mut rng = SplitMix64::new(7);
        let mut draw = |lo: i32, span: u64| lo + (rng.next_u64() % span) as i32;
        for trial in 0..6 {
            // A ground plane with a few walls, and queries in and around it, some far outside.
            let mut points: Vec<[i32; 3]> = (0..600)
                .map(|i| {
                    if i % 5 == 0 {
                        [draw(-40, 80), 7, draw(0, 12)]
                    } else {
                        [draw(-40, 80), draw(-40, 80), draw(-1, 2)]
                    }
                })
                .collect();
            points.sort();
            points.dedup();
            let queries: Vec<[i32; 3]> = (0..200)
                .map(|_| [draw(-60, 120), draw(-60, 120), draw(-5, 20)])
                .chain([[1000, -1000, 50]])
                .collect();
            for k in [1, 3, 8] {
                assert_eq!(k_nearest(&queries, &points, k), brute(&queries, &points, k), "{trial}");
            }
        }
    }
}
