//! Scene geometry and analytic ray intersections: oriented boxes, vertical cylinders, ellipsoids,
//! a piecewise-flat ground of streets with curbs, and an azimuth-sector index that culls the
//! primitives a ray can hit.
//!
//! Every ray starts at the sensor (the origin) and is written `(dx, dy, tz)` with `(dx, dy)` a
//! horizontal unit vector and `tz` the tangent of its elevation, so the ray parameter `s` is the
//! horizontal distance travelled. The index stores each primitive's smallest horizontal distance,
//! so a ray stops testing once the next candidate is farther than its nearest hit.

use std::f32::consts::{PI, TAU};

use super::kind::Kind;

/// A ray from the origin: horizontal unit direction and elevation tangent.
#[derive(Clone, Copy, Debug)]
pub struct Ray {
    /// x of the horizontal unit direction.
    pub dx: f32,
    /// y of the horizontal unit direction.
    pub dy: f32,
    /// Tangent of the elevation angle (z per metre of horizontal travel).
    pub tz: f32,
}

impl Ray {
    /// The point at horizontal distance `s`.
    #[inline]
    pub fn at(&self, s: f32) -> [f32; 3] {
        [self.dx * s, self.dy * s, self.tz * s]
    }
}

/// A solid shape.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Shape {
    /// A box with centre `c`, half extents `h` (along its own x, y, z) and yaw (`cos`, `sin`).
    Box {
        /// Centre.
        c: [f32; 3],
        /// Half extents in the box frame.
        h: [f32; 3],
        /// Cosine of the yaw.
        cos: f32,
        /// Sine of the yaw.
        sin: f32,
    },
    /// A vertical cylinder of radius `r` about `(c[0], c[1])` between heights `z0` and `z1`.
    Cylinder {
        /// Axis position.
        c: [f32; 2],
        /// Radius.
        r: f32,
        /// Bottom height.
        z0: f32,
        /// Top height.
        z1: f32,
    },
    /// An axis-aligned ellipsoid of horizontal radius `r` and vertical radius `rz` about `c`.
    Ellipsoid {
        /// Centre.
        c: [f32; 3],
        /// Horizontal radius.
        r: f32,
        /// Vertical radius.
        rz: f32,
    },
}

impl Shape {
    /// A box of size `(len, wid, hgt)` standing on height `z0`, centred at `(x, y)`, yawed by `yaw`.
    pub fn standing_box(x: f32, y: f32, z0: f32, size: [f32; 3], yaw: f32) -> Shape {
        Shape::Box {
            c: [x, y, z0 + size[2] / 2.0],
            h: [size[0] / 2.0, size[1] / 2.0, size[2] / 2.0],
            cos: yaw.cos(),
            sin: yaw.sin(),
        }
    }

    /// Centre and radius of a circle that holds the shape's footprint.
    pub fn footprint_circle(&self) -> ([f32; 2], f32) {
        match *self {
            Shape::Box { c, h, .. } => ([c[0], c[1]], (h[0] * h[0] + h[1] * h[1]).sqrt()),
            Shape::Cylinder { c, r, .. } => (c, r),
            Shape::Ellipsoid { c, r, .. } => ([c[0], c[1]], r),
        }
    }

    /// The interval `(s_in, s_out)` of horizontal distance inside the shape, if the ray enters it
    /// in front of the origin. A ray that starts inside gets `None` (the sensor is never inside).
    #[inline]
    pub fn intersect(&self, ray: &Ray) -> Option<(f32, f32)> {
        let (lo, hi) = match *self {
            Shape::Box { c, h, cos, sin } => {
                // Into the box frame: rotate by -yaw.
                let (ox, oy) = (-c[0], -c[1]);
                let o = [cos * ox + sin * oy, -sin * ox + cos * oy, -c[2]];
                let d = [cos * ray.dx + sin * ray.dy, -sin * ray.dx + cos * ray.dy, ray.tz];
                let (mut lo, mut hi) = (f32::NEG_INFINITY, f32::INFINITY);
                for i in 0..3 {
                    if d[i].abs() < 1e-12 {
                        if o[i].abs() > h[i] {
                            return None;
                        }
                    } else {
                        let inv = 1.0 / d[i];
                        let (a, b) = ((-h[i] - o[i]) * inv, (h[i] - o[i]) * inv);
                        lo = lo.max(a.min(b));
                        hi = hi.min(a.max(b));
                    }
                }
                (lo, hi)
            }
            Shape::Cylinder { c, r, z0, z1 } => {
                let (ox, oy) = (-c[0], -c[1]);
                let b = ox * ray.dx + oy * ray.dy;
                let disc = b * b - (ox * ox + oy * oy - r * r);
                if disc <= 0.0 {
                    return None;
                }
                let q = disc.sqrt();
                let (mut lo, mut hi) = (-b - q, -b + q);
                if ray.tz.abs() < 1e-12 {
                    if z0 > 0.0 || z1 < 0.0 {
                        return None;
                    }
                } else {
                    let (a, bb) = (z0 / ray.tz, z1 / ray.tz);
                    lo = lo.max(a.min(bb));
                    hi = hi.min(a.max(bb));
                }
                (lo, hi)
            }
            Shape::Ellipsoid { c, r, rz } => {
                let k = r / rz;
                let o = [-c[0], -c[1], -c[2] * k];
                let dz = ray.tz * k;
                let a = 1.0 + dz * dz;
                let b = o[0] * ray.dx + o[1] * ray.dy + o[2] * dz;
                let cc = o[0] * o[0] + o[1] * o[1] + o[2] * o[2] - r * r;
                let disc = b * b - a * cc;
                if disc <= 0.0 {
                    return None;
                }
                let q = disc.sqrt();
                ((-b - q) / a, (-b + q) / a)
            }
        };
        (lo < hi && lo > 0.0).then_some((lo, hi))
    }

    /// The outward unit normal at a surface point `p`.
    pub fn normal(&self, p: [f32; 3]) -> [f32; 3] {
        match *self {
            Shape::Box { c, h, cos, sin } => {
                let (x, y) = (p[0] - c[0], p[1] - c[1]);
                let l = [cos * x + sin * y, -sin * x + cos * y, p[2] - c[2]];
                let mut axis = 0;
                let mut best = f32::NEG_INFINITY;
                for i in 0..3 {
                    let v = l[i].abs() / h[i].max(1e-6);
                    if v > best {
                        best = v;
                        axis = i;
                    }
                }
                let s = l[axis].signum();
                match axis {
                    0 => [cos * s, sin * s, 0.0],
                    1 => [-sin * s, cos * s, 0.0],
                    _ => [0.0, 0.0, s],
                }
            }
            Shape::Cylinder { c, r, z0, z1 } => {
                let (x, y) = (p[0] - c[0], p[1] - c[1]);
                let radial = (x * x + y * y).sqrt();
                if (r - radial) < (p[2] - z0).abs().min((z1 - p[2]).abs()) {
                    [x / radial.max(1e-6), y / radial.max(1e-6), 0.0]
                } else if (p[2] - z0).abs() < (z1 - p[2]).abs() {
                    [0.0, 0.0, -1.0]
                } else {
                    [0.0, 0.0, 1.0]
                }
            }
            Shape::Ellipsoid { c, r, rz } => {
                let k2 = (r / rz) * (r / rz);
                normalise([p[0] - c[0], p[1] - c[1], (p[2] - c[2]) * k2])
            }
        }
    }
}

/// Scales a vector to unit length (the zero vector stays zero).
pub fn normalise(v: [f32; 3]) -> [f32; 3] {
    let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    if n > 0.0 { [v[0] / n, v[1] / n, v[2] / n] } else { v }
}

/// One primitive of a scene: a shape with its semantic kind and surface properties.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Prim {
    /// The solid.
    pub shape: Shape,
    /// What it is (decides the raw label).
    pub kind: Kind,
    /// Surface reflectivity in `[0, 1]`.
    pub reflect: f32,
    /// Foliage-like see-through: the chance that a ray passes a crown untouched. Porous shapes
    /// also return from a random depth inside them rather than from their surface.
    pub porosity: f32,
}

/// The ground band beside a street, out from its curb.
#[derive(Clone, Debug, PartialEq)]
pub struct Band {
    /// Distance from the curb to the band's outer edge (`f32::INFINITY` for the last band).
    pub outer: f32,
    /// What the ground is there.
    pub kind: Kind,
}

/// A straight street: road strip with a curb on both sides, then raised bands.
#[derive(Clone, Debug, PartialEq)]
pub struct Street {
    /// A point on the centre line.
    pub origin: [f32; 2],
    /// Unit direction along the street.
    pub dir: [f32; 2],
    /// Half the road width.
    pub half_width: f32,
    /// Bands on the left (positive lateral side), from the curb outwards.
    pub left: Vec<Band>,
    /// Bands on the right.
    pub right: Vec<Band>,
    /// Lateral offsets of painted lane lines (bright on the road).
    pub lines: Vec<f32>,
}

impl Street {
    /// The unit vector to the left of the street.
    pub fn lateral_dir(&self) -> [f32; 2] {
        [-self.dir[1], self.dir[0]]
    }

    /// Longitudinal and lateral coordinates of a point.
    #[inline]
    pub fn frame(&self, x: f32, y: f32) -> (f32, f32) {
        let (px, py) = (x - self.origin[0], y - self.origin[1]);
        (px * self.dir[0] + py * self.dir[1], -px * self.dir[1] + py * self.dir[0])
    }

    /// The world point at street coordinates `(u, v)`.
    pub fn at(&self, u: f32, v: f32) -> [f32; 2] {
        let l = self.lateral_dir();
        [self.origin[0] + u * self.dir[0] + v * l[0], self.origin[1] + u * self.dir[1] + v * l[1]]
    }

    /// The heading of the street (radians).
    pub fn heading(&self) -> f32 {
        self.dir[1].atan2(self.dir[0])
    }

    /// The band kind at lateral distance `e` past the curb on side `left`.
    fn band(&self, left: bool, e: f32) -> Kind {
        let bands = if left { &self.left } else { &self.right };
        bands.iter().find(|b| e < b.outer).or(bands.last()).map_or(Kind::Terrain, |b| b.kind)
    }
}

/// The ground: roads at one height, everything else one curb higher.
#[derive(Clone, Debug, PartialEq)]
pub struct Ground {
    /// Height of the road surface (the sensor is at 0, so this is minus the mounting height).
    pub z_road: f32,
    /// Curb height: raised ground is at `z_road + curb`.
    pub curb: f32,
    /// One or two streets.
    pub streets: Vec<Street>,
}

/// A ground hit.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GroundHit {
    /// Horizontal distance.
    pub s: f32,
    /// Surface kind.
    pub kind: Kind,
    /// Unit normal.
    pub normal: [f32; 3],
    /// Reflectivity (lane lines are bright).
    pub reflect: f32,
}

impl Ground {
    /// What the ground is at `(x, y)`; roads are the union of the street strips, elsewhere the
    /// band of the nearest street (by distance past its curb).
    pub fn kind_at(&self, x: f32, y: f32) -> Kind {
        let mut best: Option<(f32, bool, usize)> = None;
        for (i, st) in self.streets.iter().enumerate() {
            let (_, v) = st.frame(x, y);
            let e = v.abs() - st.half_width;
            if e < 0.0 {
                return Kind::Road;
            }
            if best.is_none_or(|(be, _, _)| e < be) {
                best = Some((e, v > 0.0, i));
            }
        }
        best.map_or(Kind::Terrain, |(e, left, i)| self.streets[i].band(left, e))
    }

    /// Where a ray meets the ground, if it points down. Handles raised bands (their top at
    /// `z_road + curb`), the road, and the curb faces between them.
    pub fn intersect(&self, ray: &Ray) -> Option<GroundHit> {
        if ray.tz >= -1e-6 {
            return None;
        }
        let s_raised = (self.z_road + self.curb) / ray.tz;
        let s_road = self.z_road / ray.tz;
        let (x1, y1) = (ray.dx * s_raised, ray.dy * s_raised);
        let k1 = self.kind_at(x1, y1);
        if k1 != Kind::Road {
            return Some(GroundHit {
                s: s_raised,
                kind: k1,
                normal: [0.0, 0.0, 1.0],
                reflect: reflect_of(k1),
            });
        }
        // Between the two planes the ray is below the raised level: follow it through the union of
        // road strips; leaving the union before reaching the road plane means it hits a curb face.
        let mut reach = s_raised;
        let mut exit_street = 0;
        loop {
            let mut grown = false;
            for (i, st) in self.streets.iter().enumerate() {
                let (_, v0) = st.frame(0.0, 0.0);
                let dv = -ray.dx * st.dir[1] + ray.dy * st.dir[0];
                let (lo, hi) = if dv.abs() < 1e-9 {
                    if v0.abs() < st.half_width {
                        (f32::NEG_INFINITY, f32::INFINITY)
                    } else {
                        continue;
                    }
                } else {
                    let (a, b) = ((-st.half_width - v0) / dv, (st.half_width - v0) / dv);
                    (a.min(b), a.max(b))
                };
                if lo <= reach && hi > reach {
                    reach = hi;
                    exit_street = i;
                    grown = true;
                }
            }
            if !grown || reach >= s_road {
                break;
            }
        }
        if reach >= s_road {
            let (x, y) = (ray.dx * s_road, ray.dy * s_road);
            let bright = self.streets.iter().any(|st| {
                let (_, v) = st.frame(x, y);
                st.lines.iter().any(|l| (v - l).abs() < 0.07)
            });
            let reflect = if bright { 0.85 } else { reflect_of(Kind::Road) };
            return Some(GroundHit {
                s: s_road,
                kind: Kind::Road,
                normal: [0.0, 0.0, 1.0],
                reflect,
            });
        }
        let st = &self.streets[exit_street];
        let (x, y) = (ray.dx * reach, ray.dy * reach);
        let (_, v) = st.frame(x, y);
        let l = st.lateral_dir();
        let sgn = -v.signum();
        Some(GroundHit {
            s: reach,
            kind: Kind::Curb,
            normal: [l[0] * sgn, l[1] * sgn, 0.0],
            reflect: reflect_of(Kind::Curb),
        })
    }
}

/// Typical reflectivity of a ground kind.
fn reflect_of(kind: Kind) -> f32 {
    match kind {
        Kind::Road => 0.18,
        Kind::Sidewalk | Kind::Curb => 0.32,
        Kind::Terrain => 0.4,
        _ => 0.3,
    }
}

/// Primitives binned by the azimuth sectors their footprint covers, each bin sorted by the
/// primitive's smallest horizontal distance from the origin.
#[derive(Clone, Debug)]
pub struct SectorIndex {
    sectors: usize,
    starts: Vec<u32>,
    items: Vec<(f32, u32)>,
}

impl SectorIndex {
    /// Bins `prims` into `sectors` equal azimuth sectors.
    pub fn build(prims: &[Prim], sectors: usize) -> SectorIndex {
        let width = TAU / sectors as f32;
        let mut bins: Vec<Vec<(f32, u32)>> = vec![Vec::new(); sectors];
        for (i, p) in prims.iter().enumerate() {
            let (c, r) = p.shape.footprint_circle();
            let d = (c[0] * c[0] + c[1] * c[1]).sqrt();
            let id = i as u32;
            if d <= r + 1e-3 {
                for bin in &mut bins {
                    bin.push((0.0, id));
                }
                continue;
            }
            let half = (r / d).asin();
            let centre = c[1].atan2(c[0]);
            // One sector of margin on each side absorbs rounding at the edges.
            let first = ((centre - half + PI) / width).floor() as i64 - 1;
            let last = ((centre + half + PI) / width).floor() as i64 + 1;
            for k in first..=last.min(first + sectors as i64 - 1) {
                bins[k.rem_euclid(sectors as i64) as usize].push((d - r, id));
            }
        }
        let mut starts = Vec::with_capacity(sectors + 1);
        let mut items = Vec::new();
        for mut bin in bins {
            bin.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            starts.push(items.len() as u32);
            items.extend(bin);
        }
        starts.push(items.len() as u32);
        SectorIndex { sectors, starts, items }
    }

    /// The sector of azimuth `az` (radians, any range).
    #[inline]
    pub fn sector_of(&self, az: f32) -> usize {
        let k = ((az + PI) / (TAU / self.sectors as f32)).floor() as i64;
        k.rem_euclid(self.sectors as i64) as usize
    }

    /// The candidates of a sector: (smallest horizontal distance, primitive index), nearest first.
    #[inline]
    pub fn candidates(&self, sector: usize) -> &[(f32, u32)] {
        &self.items[self.starts[sector] as usize..self.starts[sector + 1] as usize]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ray(az_deg: f32, el_deg: f32) -> Ray {
        let (a, e) = (az_deg.to_radians(), el_deg.to_radians());
        Ray { dx: a.cos(), dy: a.sin(), tz: e.tan() }
    }

    /// Brute-force reference: is `p` inside the shape?
    fn inside(shape: &Shape, p: [f32; 3]) -> bool {
        match *shape {
            Shape::Box { c, h, cos, sin } => {
                let (x, y) = (p[0] - c[0], p[1] - c[1]);
                let l = [cos * x + sin * y, -sin * x + cos * y, p[2] - c[2]];
                (0..3).all(|i| l[i].abs() <= h[i])
            }
            Shape::Cylinder { c, r, z0, z1 } => {
                let (x, y) = (p[0] - c[0], p[1] - c[1]);
                x * x + y * y <= r * r && p[2] >= z0 && p[2] <= z1
            }
            Shape::Ellipsoid { c, r, rz } => {
                let (x, y, z) = (p[0] - c[0], p[1] - c[1], p[2] - c[2]);
                (x * x + y * y) / (r * r) + z * z / (rz * rz) <= 1.0
            }
        }
    }

    const STEP: f32 = 0.001;

    /// March along the ray in steps of 1 mm up to 40 m; the first sample inside the shape.
    fn march(shape: &Shape, r: &Ray) -> Option<f32> {
        (1..40_000).map(|i| i as f32 * STEP).find(|&s| inside(shape, r.at(s)))
    }

    #[test]
    fn analytic_hits_agree_with_marching() {
        let shapes = [
            Shape::standing_box(20.0, 3.0, -1.7, [4.5, 1.8, 1.5], 0.4),
            Shape::Cylinder { c: [8.0, -2.0], r: 0.3, z0: -1.7, z1: 0.2 },
            Shape::Ellipsoid { c: [15.0, 1.0, 2.0], r: 3.0, rz: 2.0 },
        ];
        let mut hits = 0;
        for shape in &shapes {
            for az in (-30..30).map(|a| a as f32 * 0.7) {
                for el in (-20..10).map(|e| e as f32 * 0.9) {
                    let r = ray(az, el);
                    let analytic = shape.intersect(&r).map(|(lo, _)| lo);
                    let marched = march(shape, &r);
                    match (analytic, marched) {
                        (Some(a), Some(m)) => {
                            assert!(
                                a <= m + 1e-4 && m - a < 2.0 * STEP,
                                "{shape:?} az {az} el {el}: {a} vs {m}"
                            );
                            hits += 1;
                        }
                        (None, None) => {}
                        // Only a grazing ray, whose chord is shorter than a few steps, may be
                        // seen by one method and missed by the other.
                        (Some(a), None) => {
                            let (_, hi) = shape.intersect(&r).unwrap();
                            assert!(
                                hi - a < 2.0 * STEP,
                                "{shape:?} az {az} el {el}: missed by marching"
                            );
                        }
                        (None, Some(m)) => {
                            assert!(
                                !inside(shape, r.at(m + 3.0 * STEP)),
                                "{shape:?} az {az} el {el}: missed at {m}"
                            );
                        }
                    }
                }
            }
        }
        assert!(hits > 150, "too few hits to mean anything: {hits}");
    }

    #[test]
    fn box_normals_point_at_the_sensor_on_the_near_face() {
        let b = Shape::standing_box(10.0, 0.0, -1.0, [2.0, 2.0, 2.0], 0.0);
        let r = ray(0.0, 0.0);
        let (s, _) = b.intersect(&r).unwrap();
        assert!((s - 9.0).abs() < 1e-4);
        let n = b.normal(r.at(s));
        assert!((n[0] + 1.0).abs() < 1e-5 && n[1].abs() < 1e-5);
    }

    fn street() -> Street {
        Street {
            origin: [0.0, 2.0],
            dir: [1.0, 0.0],
            half_width: 4.0,
            left: vec![
                Band { outer: 2.0, kind: Kind::Sidewalk },
                Band { outer: f32::INFINITY, kind: Kind::Terrain },
            ],
            right: vec![Band { outer: f32::INFINITY, kind: Kind::Terrain }],
            lines: vec![0.0],
        }
    }

    #[test]
    fn ground_classifies_bands_and_hits_curbs() {
        let g = Ground { z_road: -1.7, curb: 0.15, streets: vec![street()] };
        assert_eq!(g.kind_at(0.0, 0.0), Kind::Road);
        assert_eq!(g.kind_at(0.0, 7.0), Kind::Sidewalk);
        assert_eq!(g.kind_at(0.0, 9.0), Kind::Terrain);
        assert_eq!(g.kind_at(0.0, -3.0), Kind::Terrain);
        // Straight down the road ahead: hits the road plane at 1.7 / tan(el).
        let r = ray(0.0, -10.0);
        let h = g.intersect(&r).unwrap();
        assert_eq!(h.kind, Kind::Road);
        assert!((h.s - 1.7 / 10f32.to_radians().tan()).abs() < 1e-3);
        // Looking left (+y) at a shallow angle: the curb face at y = 6 stops the ray. At y = 6 the
        // ray is at height -6·tan(el), which lies between the road and the raised level for el
        // around -15.4°.
        let r = ray(90.0, -15.4);
        let h = g.intersect(&r).unwrap();
        assert_eq!(h.kind, Kind::Curb);
        assert!((h.s - 6.0).abs() < 1e-3, "{h:?}");
        assert!((h.normal[1] + 1.0).abs() < 1e-5);
        // Steeper, it lands on the road before the curb; shallower, on the sidewalk top.
        assert_eq!(g.intersect(&ray(90.0, -20.0)).unwrap().kind, Kind::Road);
        assert_eq!(g.intersect(&ray(90.0, -12.0)).unwrap().kind, Kind::Sidewalk);
        assert!(g.intersect(&ray(90.0, 1.0)).is_none());
        // The centre line (y = 2) is bright.
        let along = Ray {
            dx: (2.0f32 / 20.0).atan().cos(),
            dy: (2.0f32 / 20.0).atan().sin(),
            tz: -1.7 / (20.0f32.hypot(2.0)),
        };
        assert!(g.intersect(&along).unwrap().reflect > 0.8);
    }

    #[test]
    fn sector_index_never_loses_a_hit() {
        let prims: Vec<Prim> = (0..60)
            .map(|i| {
                let a = i as f32 * 0.37;
                let d = 3.0 + (i % 7) as f32 * 6.0;
                Prim {
                    shape: Shape::standing_box(
                        d * a.cos(),
                        d * a.sin(),
                        -1.7,
                        [2.0 + (i % 3) as f32, 1.0, 2.0],
                        a,
                    ),
                    kind: Kind::Car,
                    reflect: 0.5,
                    porosity: 0.0,
                }
            })
            .collect();
        let idx = SectorIndex::build(&prims, 360);
        for k in 0..3600 {
            let az = -PI + (k as f32 + 0.5) * TAU / 3600.0;
            let r = Ray { dx: az.cos(), dy: az.sin(), tz: -0.02 };
            let brute = prims
                .iter()
                .filter_map(|p| p.shape.intersect(&r))
                .map(|h| h.0)
                .fold(f32::INFINITY, f32::min);
            let mut best = f32::INFINITY;
            for &(dmin, i) in idx.candidates(idx.sector_of(az)) {
                if dmin >= best {
                    break;
                }
                if let Some((s, _)) = prims[i as usize].shape.intersect(&r) {
                    best = best.min(s);
                }
            }
            assert_eq!(best, brute, "azimuth {az}");
        }
    }
}
