//! Test helpers: random sparse grids and plain nested-loop dense 3-D convolutions that the sparse
//! operations are checked against (f64 throughout).

use burn::tensor::{DType, Device, Tensor, TensorData};

use lidar::kernel_map::{Coord, cube_offsets};
use lidar::rng::SplitMix64;

/// A dense box `[batches] × [lo, hi)³` of `c`-channel cells, zero where inactive.
pub struct Grid {
    pub batches: i32,
    pub lo: i32,
    pub hi: i32,
    pub c: usize,
    pub cells: Vec<f64>,
}

impl Grid {
    pub fn new(batches: i32, lo: i32, hi: i32, c: usize) -> Self {
        let side = (hi - lo) as usize;
        Grid { batches, lo, hi, c, cells: vec![0.0; batches as usize * side * side * side * c] }
    }

    /// Cell index of `p`, `None` outside the box.
    pub fn index(&self, p: Coord) -> Option<usize> {
        let inside = (0..self.batches).contains(&p[0])
            && p[1..].iter().all(|v| (self.lo..self.hi).contains(v));
        inside.then(|| {
            let side = (self.hi - self.lo) as usize;
            let f = |v: i32| (v - self.lo) as usize;
            (((p[0] as usize * side + f(p[1])) * side + f(p[2])) * side + f(p[3])) * self.c
        })
    }

    pub fn cell(&self, p: Coord) -> Option<&[f64]> {
        self.index(p).map(|i| &self.cells[i..i + self.c])
    }

    pub fn cell_mut(&mut self, p: Coord) -> &mut [f64] {
        let i = self.index(p).expect("cell inside the box");
        let c = self.c;
        &mut self.cells[i..i + c]
    }

    /// Every site of the box in lexicographic order.
    pub fn sites(&self) -> Vec<Coord> {
        let mut out = Vec::new();
        for b in 0..self.batches {
            for x in self.lo..self.hi {
                for y in self.lo..self.hi {
                    for z in self.lo..self.hi {
                        out.push([b, x, y, z]);
                    }
                }
            }
        }
        out
    }

    /// Scatters row `i` of `feats` (`[coords.len(), c]`, row-major) to `coords[i]`.
    pub fn scatter(
        batches: i32,
        lo: i32,
        hi: i32,
        coords: &[Coord],
        feats: &[f64],
        c: usize,
    ) -> Self {
        let mut g = Grid::new(batches, lo, hi, c);
        for (i, &p) in coords.iter().enumerate() {
            g.cell_mut(p).copy_from_slice(&feats[i * c..(i + 1) * c]);
        }
        g
    }

    /// Rows of `coords` gathered from the grid.
    pub fn gather(&self, coords: &[Coord]) -> Vec<f64> {
        coords.iter().flat_map(|&p| self.cell(p).expect("inside").to_vec()).collect()
    }
}

/// `acc += v · W` for `v` `[cin]` and `W` `[cin, cout]` (row-major slice).
fn axpy(acc: &mut [f64], v: &[f64], w: &[f64]) {
    let cout = acc.len();
    for (ci, &x) in v.iter().enumerate() {
        for (co, a) in acc.iter_mut().enumerate() {
            *a += x * w[ci * cout + co];
        }
    }
}

/// Dense odd-kernel convolution, stride 1, zero padding, over the whole box:
/// `out[p] = Σ_d in[p + d] · W_{k(d)}` with `d` in [`cube_offsets`] order.
pub fn dense_conv(input: &Grid, weight: &[f64], kernel: u32, cout: usize) -> Grid {
    let offs = cube_offsets(kernel);
    let cin = input.c;
    let mut out = Grid::new(input.batches, input.lo, input.hi, cout);
    for p in input.sites() {
        let mut acc = vec![0.0; cout];
        for (k, d) in offs.iter().enumerate() {
            if let Some(v) = input.cell([p[0], p[1] + d[0], p[2] + d[1], p[3] + d[2]]) {
                axpy(&mut acc, v, &weight[k * cin * cout..(k + 1) * cin * cout]);
            }
        }
        out.cell_mut(p).copy_from_slice(&acc);
    }
    out
}

/// The 2³ offsets in the data layer's order (`k = 4·dx + 2·dy + dz`).
fn offsets2() -> Vec<[i32; 3]> {
    cube_offsets(3).into_iter().filter(|d| d.iter().all(|&v| v >= 0)).collect()
}

/// Dense 2³ convolution of stride 2 over a fine box with even bounds: `out[q] = Σ_d in[2q + d] ·
/// W_{k(d)}`; also returns the coarse sites whose block holds an active input (`mask`).
pub fn dense_down(input: &Grid, active: &Grid, weight: &[f64], cout: usize) -> (Grid, Vec<Coord>) {
    let cin = input.c;
    let mut out = Grid::new(input.batches, input.lo / 2, input.hi / 2, cout);
    let mut occupied = Vec::new();
    for q in out.sites() {
        let mut acc = vec![0.0; cout];
        let mut any = false;
        for (k, d) in offsets2().iter().enumerate() {
            let p = [q[0], 2 * q[1] + d[0], 2 * q[2] + d[1], 2 * q[3] + d[2]];
            any |= active.cell(p).expect("inside")[0] != 0.0;
            axpy(
                &mut acc,
                input.cell(p).expect("inside"),
                &weight[k * cin * cout..(k + 1) * cin * cout],
            );
        }
        out.cell_mut(q).copy_from_slice(&acc);
        if any {
            occupied.push(q);
        }
    }
    (out, occupied)
}

/// Dense transposed 2³ convolution of stride 2: every coarse cell `q` adds `in[q] · W_{k(d)}` to
/// fine cell `2q + d`.
pub fn dense_up(input: &Grid, weight: &[f64], cout: usize) -> Grid {
    let cin = input.c;
    let mut out = Grid::new(input.batches, input.lo * 2, input.hi * 2, cout);
    for q in input.sites() {
        let v = input.cell(q).expect("inside").to_vec();
        for (k, d) in offsets2().iter().enumerate() {
            let p = [q[0], 2 * q[1] + d[0], 2 * q[2] + d[1], 2 * q[3] + d[2]];
            axpy(out.cell_mut(p), &v, &weight[k * cin * cout..(k + 1) * cin * cout]);
        }
    }
    out
}

/// Sorted unique coordinates: each site of `[batches] × [lo, hi)³` active with probability `p`.
pub fn random_coords(rng: &mut SplitMix64, batches: i32, lo: i32, hi: i32, p: f64) -> Vec<Coord> {
    let g = Grid::new(batches, lo, hi, 1);
    g.sites().into_iter().filter(|_| rng.chance(p)).collect()
}

/// `n` uniform values in `[-1, 1)`.
pub fn random_values(rng: &mut SplitMix64, n: usize) -> Vec<f64> {
    (0..n).map(|_| rng.range_f64(-1.0, 1.0)).collect()
}

/// An f64 tensor of `values` in `shape`.
pub fn tensor64<const D: usize>(values: Vec<f64>, shape: [usize; D], device: &Device) -> Tensor<D> {
    Tensor::from_data(TensorData::new(values, shape), (device, DType::F64))
}

/// The values of a tensor as f64.
pub fn values<const D: usize>(t: Tensor<D>) -> Vec<f64> {
    t.into_data().convert::<f64>().try_to_vec::<f64>().expect("f64 data")
}

/// Largest absolute difference, with a message naming the first entry beyond `tol` (scaled by
/// `1 + |want|`).
pub fn assert_close(got: &[f64], want: &[f64], tol: f64, what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: lengths differ");
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert!(
            (g - w).abs() <= tol * (1.0 + w.abs()),
            "{what}: entry {i}: got {g}, want {w} (tolerance {tol})"
        );
    }
}

/// Largest `|a − b| / max(1, |b|)`: relative for large entries, absolute near zero.
pub fn max_rel(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(a, b)| (a - b).abs() / b.abs().max(1.0)).fold(0.0, f32::max)
}
