//! Kernel maps for sparse convolution as gather–GEMM–scatter index lists: for each kernel
//! offset `k`, the input rows to gather and the output rows to scatter to, so that
//! `out[output[p]] += in[input[p]] · W_k` over the pairs `p` of offset `k`.
//!
//! Built here: submanifold maps (output set = input set) for odd cubic kernels (3³, 5³), stride-2
//! 2×2×2 down-sampling maps with their output coordinate set (`floor(c / 2)`), their transposes
//! for up-sampling, and the whole set a MinkUNet needs ([`unet_maps`]). Coordinates carry a batch
//! index, and voxels of different batch items never meet. This module only computes indices; the
//! model converts them to tensors.
//!
//! Neighbour search, the hot path: submanifold maps use a sort-merge join over (batch, x, y)
//! columns of the sorted coordinates, which beat per-voxel probing of a hash table here (the 5³
//! stem of a 120k-point scan: 20 ms with an open-addressing table, 6.5 ms merged; see
//! `benches/voxel.rs`); down-sampling looks parents up in an open-addressing table of packed
//! 64-bit keys.
//!
//! **Invariant:** coordinate lists are sorted and unique, and within one offset the pairs are
//! ascending in both the input and the output row (adding a constant offset preserves the
//! lexicographic order of coordinates).

use super::error::DataError;

/// A voxel coordinate: (batch index, x, y, z) in the voxel units of its level.
pub type Coord = [i32; 4];

/// Largest |x|, |y|, |z| accepted: leaves room in the 16-bit packed fields for offsets up to ±8.
pub const MAX_ABS_COORD: i32 = (1 << 15) - 9;

/// Largest batch index accepted (the all-ones field is the hash table's empty marker).
pub const MAX_BATCH: i32 = 0xFFFE;

const BIAS: i64 = 1 << 15;
const EMPTY: u64 = u64::MAX;

/// Packs a coordinate into 64 bits, 16 per field, with a bias so that the packed order equals the
/// lexicographic order of (batch, x, y, z). Adding an offset to the packed key adds it to the
/// coordinate as long as every field stays in range, which [`check_coords`] guarantees.
#[inline]
fn pack(c: Coord) -> u64 {
    ((c[0] as u64) << 48)
        | (((i64::from(c[1]) + BIAS) as u64) << 32)
        | (((i64::from(c[2]) + BIAS) as u64) << 16)
        | ((i64::from(c[3]) + BIAS) as u64)
}

/// Checks that coordinates are in range, sorted and unique; names the first offending row.
fn check_coords(coords: &[Coord]) -> Result<(), DataError> {
    for (i, c) in coords.iter().enumerate() {
        if !(0..=MAX_BATCH).contains(&c[0]) || c[1..].iter().any(|v| v.abs() > MAX_ABS_COORD) {
            return Err(DataError::invalid(
                "voxel coordinates",
                format!(
                    "row {i}: {c:?} outside batch 0..={MAX_BATCH}, |x|,|y|,|z| <= {MAX_ABS_COORD}"
                ),
            ));
        }
        if i > 0 && coords[i - 1] >= *c {
            return Err(DataError::invalid(
                "voxel coordinates",
                format!(
                    "rows {} and {i}: {:?} then {c:?} are not sorted and unique",
                    i - 1,
                    coords[i - 1]
                ),
            ));
        }
    }
    if coords.len() > u32::MAX as usize / 2 {
        return Err(DataError::invalid(
            "voxel coordinates",
            format!("{} voxels exceed 2^31", coords.len()),
        ));
    }
    Ok(())
}

/// An open-addressing (linear probing) hash table from packed keys to rows, at most half full,
/// with Fibonacci hashing (the top bits of a multiply depend on every bit of the key).
struct CoordTable {
    slots: Vec<(u64, u32)>,
    mask: usize,
    shift: u32,
}

impl CoordTable {
    /// A table of `keys[row] → row`, at most half full. Keys must be distinct.
    fn new(keys: impl ExactSizeIterator<Item = u64>) -> Self {
        let cap = (keys.len() * 2).next_power_of_two().max(16);
        let mut t = CoordTable {
            slots: vec![(EMPTY, 0); cap],
            mask: cap - 1,
            shift: 64 - cap.trailing_zeros(),
        };
        for (row, k) in keys.enumerate() {
            let mut s = t.slot(k);
            while t.slots[s].0 != EMPTY {
                s = (s + 1) & t.mask;
            }
            t.slots[s] = (k, row as u32);
        }
        t
    }

    #[inline]
    fn slot(&self, key: u64) -> usize {
        ((key ^ (key >> 31)).wrapping_mul(0x9e37_79b9_7f4a_7c15) >> self.shift) as usize & self.mask
    }

    #[inline]
    fn get(&self, key: u64) -> Option<u32> {
        let mut s = self.slot(key);
        loop {
            let (k, row) = self.slots[s];
            if k == key {
                return Some(row);
            }
            if k == EMPTY {
                return None;
            }
            s = (s + 1) & self.mask;
        }
    }
}

/// The index lists of one sparse convolution, in CSR form over kernel offsets.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct KernelMap {
    offsets: Vec<[i32; 3]>,
    starts: Vec<usize>,
    input: Vec<u32>,
    output: Vec<u32>,
    num_inputs: usize,
    num_outputs: usize,
}

impl KernelMap {
    /// Builds a map from per-offset pair lists.
    fn from_lists(
        offsets: Vec<[i32; 3]>,
        lists: Vec<(Vec<u32>, Vec<u32>)>,
        num_inputs: usize,
        num_outputs: usize,
    ) -> Self {
        let total = lists.iter().map(|(i, _)| i.len()).sum();
        let mut m = KernelMap {
            offsets,
            starts: Vec::with_capacity(lists.len() + 1),
            input: Vec::with_capacity(total),
            output: Vec::with_capacity(total),
            num_inputs,
            num_outputs,
        };
        m.starts.push(0);
        for (i, o) in lists {
            m.input.extend_from_slice(&i);
            m.output.extend_from_slice(&o);
            m.starts.push(m.input.len());
        }
        m
    }

    /// The kernel offsets `d_k` (input coordinate = output coordinate + `d_k` for submanifold
    /// maps; input = 2·output + `d_k` for down-sampling maps), in lexicographic order.
    pub fn offsets(&self) -> &[[i32; 3]] {
        &self.offsets
    }

    /// Number of kernel offsets (27 for 3³, 125 for 5³, 8 for 2³).
    pub fn kernel_volume(&self) -> usize {
        self.offsets.len()
    }

    /// The (input rows, output rows) of offset `k`, equal length.
    pub fn pairs(&self, k: usize) -> (&[u32], &[u32]) {
        let r = self.starts[k]..self.starts[k + 1];
        (&self.input[r.clone()], &self.output[r])
    }

    /// All input rows, offset after offset (see [`KernelMap::starts`]).
    pub fn input_rows(&self) -> &[u32] {
        &self.input
    }

    /// All output rows, offset after offset.
    pub fn output_rows(&self) -> &[u32] {
        &self.output
    }

    /// CSR starts: the pairs of offset `k` are `starts[k]..starts[k + 1]`.
    pub fn starts(&self) -> &[usize] {
        &self.starts
    }

    /// Total number of pairs.
    pub fn num_pairs(&self) -> usize {
        self.input.len()
    }

    /// Number of input rows (voxels of the input coordinate set).
    pub fn num_inputs(&self) -> usize {
        self.num_inputs
    }

    /// Number of output rows.
    pub fn num_outputs(&self) -> usize {
        self.num_outputs
    }

    /// The transposed map: the same offsets with inputs and outputs swapped. The transpose of a
    /// down-sampling map is the matching transposed-convolution (up-sampling) map.
    pub fn transpose(&self) -> KernelMap {
        KernelMap {
            offsets: self.offsets.clone(),
            starts: self.starts.clone(),
            input: self.output.clone(),
            output: self.input.clone(),
            num_inputs: self.num_outputs,
            num_outputs: self.num_inputs,
        }
    }

    /// The sub-map of the offsets with every |component| ≤ `radius`, e.g. the 3³ map out of a 5³
    /// map of the same coordinates (equal to building it directly, offsets in the same order).
    pub fn restrict(&self, radius: i32) -> KernelMap {
        let mut offsets = Vec::new();
        let mut lists = Vec::new();
        for (k, d) in self.offsets.iter().enumerate() {
            if d.iter().all(|v| v.abs() <= radius) {
                offsets.push(*d);
                let (i, o) = self.pairs(k);
                lists.push((i.to_vec(), o.to_vec()));
            }
        }
        KernelMap::from_lists(offsets, lists, self.num_inputs, self.num_outputs)
    }
}

/// The offsets of a cubic kernel of odd size `kernel`, lexicographic in (dx, dy, dz): the centre
/// is index `kernel³ / 2`, and offset `k` and `kernel³ − 1 − k` are opposite.
pub fn cube_offsets(kernel: u32) -> Vec<[i32; 3]> {
    let r = (kernel / 2) as i32;
    let mut out = Vec::with_capacity((kernel * kernel * kernel) as usize);
    for dx in -r..=r {
        for dy in -r..=r {
            for dz in -r..=r {
                out.push([dx, dy, dz]);
            }
        }
    }
    out
}

/// The submanifold map of a cubic kernel of odd size `kernel` (3 or 5; at most 17) over sorted,
/// unique `coords`: for each offset `d_k`, the pairs (input row `j`, output row `i`) with
/// `coords[j] = coords[i] + d_k` in the same batch item.
///
/// The search is a sort-merge join by columns: sorted coordinates group into runs of equal
/// (batch, x, y), each sorted by z; for a planar offset the wanted neighbour columns ascend with
/// the column, so one cursor over the sorted column keys finds them all (no hashing), and a
/// two-pointer sweep over z pairs their voxels. Only half the offsets are searched: (j, i) at `d` is (i, j) at `−d`, and the
/// centre maps every row to itself.
pub fn submanifold(coords: &[Coord], kernel: u32) -> Result<KernelMap, DataError> {
    if kernel.is_multiple_of(2) || kernel > 17 {
        return Err(DataError::invalid(
            "submanifold kernel",
            format!("size {kernel}: need an odd size from 1 to 17"),
        ));
    }
    check_coords(coords)?;
    let n = coords.len();
    let r = (kernel / 2) as i32;
    let offsets = cube_offsets(kernel);
    let vol = offsets.len();
    let centre = vol / 2;

    let cols = Columns::new(coords);

    // Two passes over the same search: count the pairs of each offset, then write them straight
    // into the CSR arrays (no per-offset vectors to grow and copy). The searched offsets are
    // k < centre; the pair (j, i) found at k is also (i, j) at its mirror vol − 1 − k, and both
    // are appended in ascending order (module invariant).
    let mut count = vec![0usize; vol];
    cols.search_half(r, |k, _, _| count[k] += 1);
    count[centre] = n;
    for k in centre + 1..vol {
        count[k] = count[vol - 1 - k];
    }
    let mut starts = Vec::with_capacity(vol + 1);
    starts.push(0);
    for c in &count {
        starts.push(starts[starts.len() - 1] + c);
    }
    let total = starts[vol];
    let mut input = vec![0u32; total];
    let mut output = vec![0u32; total];
    let mut cursor: Vec<usize> = starts[..vol].to_vec();
    for (p, row) in (starts[centre]..starts[centre + 1]).zip(0u32..) {
        input[p] = row;
        output[p] = row;
    }
    cols.search_half(r, |k, j, i| {
        let (a, b) = (cursor[k], cursor[vol - 1 - k]);
        input[a] = j;
        output[a] = i;
        input[b] = i;
        output[b] = j;
        cursor[k] += 1;
        cursor[vol - 1 - k] += 1;
    });
    Ok(KernelMap { offsets, starts, input, output, num_inputs: n, num_outputs: n })
}

/// Sorted coordinates grouped into columns of equal (batch, x, y), each a run of rows sorted by z.
struct Columns {
    /// Packed (batch, x, y) of each column.
    keys: Vec<u64>,
    /// Rows of column `c` are `starts[c]..starts[c + 1]`.
    starts: Vec<u32>,
    /// z of each row.
    zs: Vec<i32>,
}

impl Columns {
    fn new(coords: &[Coord]) -> Self {
        let mut keys: Vec<u64> = Vec::new();
        let mut starts: Vec<u32> = Vec::new();
        for (i, &c) in coords.iter().enumerate() {
            let key = pack(c) >> 16;
            if keys.last() != Some(&key) {
                keys.push(key);
                starts.push(i as u32);
            }
        }
        starts.push(coords.len() as u32);
        Columns { keys, starts, zs: coords.iter().map(|c| c[3]).collect() }
    }

    /// Calls `pair(k, j, i)` for every pair of the offsets `k < centre` of a cube of radius `r`:
    /// planar offsets (dx, dy) < (0, 0) with any dz, and (0, 0) with dz < 0. For one offset the
    /// calls come in ascending `i`.
    #[inline]
    fn search_half(&self, r: i32, mut pair: impl FnMut(usize, u32, u32)) {
        let side = (2 * r + 1) as usize;
        let zs = &self.zs;
        // Planar offset outside, columns inside: each pass touches only `side` offsets.
        for dx in -r..=0 {
            for dy in -r..=r {
                if dx == 0 && dy > 0 {
                    break;
                }
                let base = ((dx + r) as usize * side + (dy + r) as usize) * side;
                let planar = ((i64::from(dx) << 16) + i64::from(dy)) as u64;
                let same = dx == 0 && dy == 0;
                // The wanted neighbour keys `key + planar` ascend with the column, so a cursor
                // walking the sorted column keys finds them all: a merge join, no hashing.
                let mut c2 = 0;
                for col in 0..self.keys.len() {
                    let (s, e) = (self.starts[col] as usize, self.starts[col + 1] as usize);
                    let (s2, e2) = if same {
                        (s, e)
                    } else {
                        let want = self.keys[col].wrapping_add(planar);
                        while c2 < self.keys.len() && self.keys[c2] < want {
                            c2 += 1;
                        }
                        if c2 == self.keys.len() || self.keys[c2] != want {
                            continue;
                        }
                        (self.starts[c2] as usize, self.starts[c2 + 1] as usize)
                    };
                    let mut lo = s2;
                    for i in s..e {
                        let z = zs[i];
                        while lo < e2 && zs[lo] < z - r {
                            lo += 1;
                        }
                        let mut j = lo;
                        // In its own column a voxel pairs only with lower z (dz < 0): the rest is
                        // the centre or a mirror.
                        let end = if same { i } else { e2 };
                        while j < end && zs[j] <= z + r {
                            pair(base + (zs[j] - z + r) as usize, j as u32, i as u32);
                            j += 1;
                        }
                    }
                }
            }
        }
    }
}

/// A stride-2 down-sampling: the coarse coordinate set and the 2×2×2 kernel map to it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Downsampled {
    /// Coarse coordinates `floor(c / 2)` of the input set, sorted, unique (batch unchanged).
    pub coords: Vec<Coord>,
    /// Pairs (fine input row, coarse output row) at offset `c − 2·floor(c / 2)` ∈ {0, 1}³.
    pub map: KernelMap,
}

/// Down-samples sorted, unique `coords` by 2 with a 2×2×2 kernel of stride 2. Every input row
/// appears in exactly one pair.
pub fn downsample(coords: &[Coord]) -> Result<Downsampled, DataError> {
    check_coords(coords)?;
    let parent = |c: Coord| [c[0], c[1] >> 1, c[2] >> 1, c[3] >> 1];
    let mut parent_keys: Vec<u64> = coords.iter().map(|&c| pack(parent(c))).collect();
    parent_keys.sort_unstable();
    parent_keys.dedup();
    let out_coords: Vec<Coord> = coords_of_sorted(&parent_keys);
    let table = CoordTable::new(parent_keys.iter().copied());
    let offsets =
        cube_offsets(3).into_iter().filter(|d| d.iter().all(|&v| v >= 0)).collect::<Vec<_>>();
    let mut lists: Vec<(Vec<u32>, Vec<u32>)> = vec![(Vec::new(), Vec::new()); 8];
    for (i, &c) in coords.iter().enumerate() {
        let k = (((c[1] & 1) << 2) | ((c[2] & 1) << 1) | (c[3] & 1)) as usize;
        let o = table.get(pack(parent(c))).expect("invariant: every parent was inserted");
        lists[k].0.push(i as u32);
        lists[k].1.push(o);
    }
    let map = KernelMap::from_lists(offsets, lists, coords.len(), out_coords.len());
    Ok(Downsampled { coords: out_coords, map })
}

/// Unpacks sorted packed keys.
fn coords_of_sorted(keys: &[u64]) -> Vec<Coord> {
    keys.iter()
        .map(|&k| {
            let f = |s: u32| (((k >> s) & 0xFFFF) as i64 - BIAS) as i32;
            [(k >> 48) as i32, f(32), f(16), f(0)]
        })
        .collect()
}

/// Every coordinate set and kernel map a MinkUNet forward pass needs, built once per batch.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct UNetMaps {
    /// Coordinates per level: level 0 is the input (stride 1), level `l` has stride `2^l`.
    pub coords: Vec<Vec<Coord>>,
    /// The stem's submanifold map at level 0 (5³ for MinkUNet).
    pub stem: KernelMap,
    /// The 3³ submanifold map of each level.
    pub subm: Vec<KernelMap>,
    /// `down[l]`: stride-2 2³ map from level `l` to `l + 1`.
    pub down: Vec<KernelMap>,
    /// `up[l]`: transposed map from level `l + 1` back to level `l` (transpose of `down[l]`).
    pub up: Vec<KernelMap>,
}

impl UNetMaps {
    /// Total number of index pairs over all maps (a memory figure: 8 bytes each).
    pub fn num_pairs(&self) -> usize {
        let maps = std::iter::once(&self.stem).chain(&self.subm).chain(&self.down).chain(&self.up);
        maps.map(KernelMap::num_pairs).sum()
    }
}

/// Builds the maps of a U-Net with `depth` stride-2 stages (4 for MinkUNet: strides 1..16) and a
/// stem of odd size `stem_kernel` over sorted, unique level-0 `coords`. When the stem is at least
/// 3, the level-0 3³ map is cut out of the stem map instead of being searched again.
pub fn unet_maps(coords: &[Coord], depth: usize, stem_kernel: u32) -> Result<UNetMaps, DataError> {
    let stem = submanifold(coords, stem_kernel)?;
    let mut levels = vec![coords.to_vec()];
    let mut subm = Vec::with_capacity(depth + 1);
    subm.push(if stem_kernel >= 3 { stem.restrict(1) } else { submanifold(coords, 3)? });
    let mut down = Vec::with_capacity(depth);
    let mut up = Vec::with_capacity(depth);
    for l in 0..depth {
        let d = downsample(&levels[l])?;
        subm.push(submanifold(&d.coords, 3)?);
        up.push(d.map.transpose());
        down.push(d.map);
        levels.push(d.coords);
    }
    Ok(UNetMaps { coords: levels, stem, subm, down, up })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SplitMix64;

    /// Random sorted unique coordinates: `n` draws in a cube of side `side` around `centre`, over
    /// `batches` items.
    fn cloud(rng: &mut SplitMix64, n: usize, side: i32, batches: i32, centre: i32) -> Vec<Coord> {
        let mut v: Vec<Coord> = (0..n)
            .map(|_| {
                let mut c = [rng.below(batches as u64) as i32, 0, 0, 0];
                for f in &mut c[1..] {
                    *f = centre - side / 2 + rng.below(side as u64) as i32;
                }
                c
            })
            .collect();
        v.sort_unstable();
        v.dedup();
        v
    }

    /// Per-offset pair lists, sorted, for comparison with a reference.
    fn lists(m: &KernelMap) -> Vec<Vec<(u32, u32)>> {
        (0..m.kernel_volume())
            .map(|k| {
                let (i, o) = m.pairs(k);
                let mut v: Vec<_> = i.iter().copied().zip(o.iter().copied()).collect();
                v.sort_unstable();
                v
            })
            .collect()
    }

    /// O(n²) reference of a submanifold map.
    fn brute_submanifold(coords: &[Coord], kernel: u32) -> Vec<Vec<(u32, u32)>> {
        let r = (kernel / 2) as i32;
        let offsets = cube_offsets(kernel);
        let mut out = vec![Vec::new(); offsets.len()];
        for (i, a) in coords.iter().enumerate() {
            for (j, b) in coords.iter().enumerate() {
                let d = [b[1] - a[1], b[2] - a[2], b[3] - a[3]];
                if a[0] == b[0] && d.iter().all(|v| v.abs() <= r) {
                    let k = offsets.iter().position(|o| *o == d).expect("offset in kernel");
                    out[k].push((j as u32, i as u32));
                }
            }
        }
        out.iter_mut().for_each(|v| v.sort_unstable());
        out
    }

    /// O(n·m) reference of a down-sampling: coarse set and pairs.
    fn brute_downsample(coords: &[Coord]) -> (Vec<Coord>, Vec<Vec<(u32, u32)>>) {
        let floor2 = |v: i32| v.div_euclid(2);
        let mut coarse: Vec<Coord> =
            coords.iter().map(|c| [c[0], floor2(c[1]), floor2(c[2]), floor2(c[3])]).collect();
        coarse.sort_unstable();
        coarse.dedup();
        let offsets: Vec<[i32; 3]> =
            cube_offsets(3).into_iter().filter(|d| d.iter().all(|&v| v >= 0)).collect();
        let mut pairs = vec![Vec::new(); 8];
        for (i, c) in coords.iter().enumerate() {
            for (o, p) in coarse.iter().enumerate() {
                let d = [c[1] - 2 * p[1], c[2] - 2 * p[2], c[3] - 2 * p[3]];
                if c[0] == p[0] && d.iter().all(|&v| v == 0 || v == 1) {
                    let k = offsets.iter().position(|x| *x == d).expect("offset in 2³");
                    pairs[k].push((i as u32, o as u32));
                }
            }
        }
        (coarse, pairs)
    }

    fn check_ascending(m: &KernelMap) {
        for k in 0..m.kernel_volume() {
            let (i, o) = m.pairs(k);
            assert_eq!(i.len(), o.len());
            assert!(i.windows(2).all(|w| w[0] < w[1]), "offset {k}: input rows not ascending");
            assert!(o.windows(2).all(|w| w[0] < w[1]), "offset {k}: output rows not ascending");
            assert!(i.iter().all(|&r| (r as usize) < m.num_inputs()));
            assert!(o.iter().all(|&r| (r as usize) < m.num_outputs()));
        }
    }

    /// Sizes × densities × batch counts, including negative coordinates (centre −3).
    fn cases() -> Vec<Vec<Coord>> {
        let mut rng = SplitMix64::new(2024);
        let mut out = vec![Vec::new(), vec![[0, 0, 0, 0]]];
        for &(n, side, batches, centre) in &[
            (50, 4, 1, 0),
            (300, 8, 2, -3),
            (800, 30, 1, 100),
            (1500, 12, 3, -3),
            (2000, 60, 4, 0),
        ] {
            out.push(cloud(&mut rng, n, side, batches, centre));
        }
        out
    }

    #[test]
    fn submanifold_matches_brute_force() {
        for coords in cases() {
            for kernel in [1, 3, 5] {
                let m = submanifold(&coords, kernel).expect("valid coords");
                assert_eq!(
                    lists(&m),
                    brute_submanifold(&coords, kernel),
                    "k={kernel}, n={}",
                    coords.len()
                );
                check_ascending(&m);
            }
        }
    }

    #[test]
    fn submanifold_invariants_centre_and_symmetry() {
        for coords in cases() {
            let m = submanifold(&coords, 5).expect("valid");
            let vol = m.kernel_volume();
            let (ci, co) = m.pairs(vol / 2);
            assert_eq!(m.offsets()[vol / 2], [0, 0, 0]);
            let all: Vec<u32> = (0..coords.len() as u32).collect();
            assert_eq!((ci, co), (&all[..], &all[..]));
            for k in 0..vol {
                let d = m.offsets()[k];
                let mirror = vol - 1 - k;
                assert_eq!(m.offsets()[mirror], [-d[0], -d[1], -d[2]]);
                let (i, o) = m.pairs(k);
                let (mi, mo) = m.pairs(mirror);
                assert_eq!((i, o), (mo, mi), "offset {d:?} is not the mirror of its opposite");
                for (&j, &r) in i.iter().zip(o) {
                    let (a, b) = (coords[r as usize], coords[j as usize]);
                    assert_eq!(a[0], b[0], "pair across batch items");
                    assert_eq!([b[1] - a[1], b[2] - a[2], b[3] - a[3]], d);
                }
            }
            assert_eq!(m.restrict(1), submanifold(&coords, 3).expect("valid"));
        }
    }

    #[test]
    fn downsample_and_its_transpose_match_brute_force() {
        for coords in cases() {
            let d = downsample(&coords).expect("valid");
            let (coarse, pairs) = brute_downsample(&coords);
            assert_eq!(d.coords, coarse);
            assert_eq!(lists(&d.map), pairs);
            check_ascending(&d.map);
            assert_eq!(d.map.num_pairs(), coords.len(), "every fine voxel in exactly one pair");
            let up = d.map.transpose();
            let swapped: Vec<Vec<(u32, u32)>> = pairs
                .iter()
                .map(|v| {
                    let mut s: Vec<_> = v.iter().map(|&(i, o)| (o, i)).collect();
                    s.sort_unstable();
                    s
                })
                .collect();
            assert_eq!(lists(&up), swapped);
            assert_eq!((up.num_inputs(), up.num_outputs()), (coarse.len(), coords.len()));
            check_ascending(&up);
        }
    }

    #[test]
    fn unet_maps_chain_the_levels() {
        let mut rng = SplitMix64::new(5);
        let coords = cloud(&mut rng, 3000, 80, 2, 0);
        let u = unet_maps(&coords, 4, 5).expect("valid");
        assert_eq!(u.coords.len(), 5);
        assert_eq!(u.subm.len(), 5);
        assert_eq!((u.down.len(), u.up.len()), (4, 4));
        assert_eq!(u.stem, submanifold(&coords, 5).expect("valid"));
        for l in 0..5 {
            assert_eq!(u.subm[l], submanifold(&u.coords[l], 3).expect("valid"), "level {l}");
        }
        for l in 0..4 {
            assert_eq!(u.down[l], downsample(&u.coords[l]).expect("valid").map);
            assert_eq!(u.up[l], u.down[l].transpose());
            assert!(u.coords[l + 1].len() <= u.coords[l].len());
        }
        assert!(u.num_pairs() > 0);
    }

    #[test]
    fn hand_computed_small_case() {
        // Two voxels side by side in z, one far away, one in another batch item at the same spot.
        let coords = vec![[0, 0, 0, 0], [0, 0, 0, 1], [0, 5, 5, 5], [1, 0, 0, 1]];
        let m = submanifold(&coords, 3).expect("valid");
        let up_z = cube_offsets(3).iter().position(|d| *d == [0, 0, 1]).expect("in kernel");
        let down_z = cube_offsets(3).iter().position(|d| *d == [0, 0, -1]).expect("in kernel");
        assert_eq!(m.pairs(up_z), (&[1u32][..], &[0u32][..]));
        assert_eq!(m.pairs(down_z), (&[0u32][..], &[1u32][..]));
        assert_eq!(m.num_pairs(), 4 + 2);
        let d = downsample(&[[0, -1, 0, 3], [0, 0, 0, 2], [0, 1, 1, 3]]).expect("valid");
        assert_eq!(d.coords, vec![[0, -1, 0, 1], [0, 0, 0, 1]]);
        // (−1,0,3): parent (−1,0,1), offset (1,0,1) = index 5; (0,0,2): (0,0,0) index 0;
        // (1,1,3): parent (0,0,1), offset (1,1,1) = index 7.
        assert_eq!(d.map.pairs(5), (&[0u32][..], &[0u32][..]));
        assert_eq!(d.map.pairs(0), (&[1u32][..], &[1u32][..]));
        assert_eq!(d.map.pairs(7), (&[2u32][..], &[1u32][..]));
    }

    #[test]
    fn bad_coordinates_are_errors() {
        let e = submanifold(&[[0, 1, 0, 0], [0, 0, 0, 0]], 3).expect_err("unsorted");
        assert!(e.to_string().contains("rows 0 and 1"), "{e}");
        let e = downsample(&[[0, 0, 0, 0], [0, 0, 0, 0]]).expect_err("duplicate");
        assert!(e.to_string().contains("not sorted and unique"), "{e}");
        let e = submanifold(&[[0, 40_000, 0, 0]], 3).expect_err("out of range");
        assert!(e.to_string().contains("40000"), "{e}");
        let e = submanifold(&[[-1, 0, 0, 0]], 3).expect_err("negative batch");
        assert!(e.to_string().contains("row 0"), "{e}");
        assert!(submanifold(&[], 4).is_err());
    }
}
