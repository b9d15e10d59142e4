//! Procedural street scenes: a main street (and sometimes a cross street) with curbs, sidewalks,
//! verges and lawns, lined with buildings, hedges, fences, poles and trees, and populated with
//! parked and moving vehicles, pedestrians, bicycles and motorcycles.
//!
//! What differs between the domains is the [`Style`]: road widths, how much of the roadside is
//! lawn or sidewalk, how dense the buildings, the trees and the traffic are. The geometry types and
//! their ray intersections are in [`super::geom`]; this module only decides what stands where.

use std::f32::consts::{FRAC_PI_2, PI};

use super::geom::{Band, Ground, Prim, Shape, Street};
use super::kind::Kind;
use super::rng::Rng;

/// A scene: the ground and the primitives standing on it.
#[derive(Clone, Debug, PartialEq)]
pub struct Scene {
    /// Streets, curbs and bands.
    pub ground: Ground,
    /// Everything else.
    pub prims: Vec<Prim>,
}

/// The scene statistics of a domain. Ranges are `(lo, hi)` for uniform draws; counts are per scene.
#[derive(Clone, Debug)]
pub struct Style {
    /// Standard deviation of the main street's heading (radians).
    pub heading_sigma: f32,
    /// Road width (m).
    pub road_width: (f32, f32),
    /// Width of one lane (m); the number of lanes follows.
    pub lane_width: f32,
    /// Chance of a cross street.
    pub cross_prob: f32,
    /// Distance of the cross street along the main one (m).
    pub cross_at: (f32, f32),
    /// Cross street width (m).
    pub cross_width: (f32, f32),
    /// Curb height (m).
    pub curb: (f32, f32),
    /// Chance of a grass verge between curb and sidewalk, and its width.
    pub verge: (f32, (f32, f32)),
    /// Chance of a sidewalk, and its width.
    pub sidewalk: (f32, (f32, f32)),
    /// Distance from the roadside bands to the building fronts (m).
    pub setback: (f32, f32),
    /// Chance that a building slot holds a building.
    pub building_prob: f32,
    /// Building length along the street, depth and height (m).
    pub building: ((f32, f32), (f32, f32), (f32, f32)),
    /// Gap between buildings (m).
    pub building_gap: (f32, f32),
    /// Chance of a hedge, and of a fence, in front of a building slot.
    pub hedge_fence: (f32, f32),
    /// Spacing of street trees (m) and the chance a slot holds one.
    pub street_trees: ((f32, f32), f32),
    /// Trees scattered on lawns and behind buildings.
    pub lawn_trees: (u32, u32),
    /// Bushes scattered on lawns and in planters.
    pub bushes: (u32, u32),
    /// Crown radius, crown vertical radius, trunk height (m).
    pub tree: ((f32, f32), (f32, f32), (f32, f32)),
    /// Spacing of poles (m).
    pub pole_spacing: (f32, f32),
    /// Chance that a curbside parking slot is taken.
    pub parked: f32,
    /// Moving vehicles.
    pub moving: (u32, u32),
    /// Weights of car, truck, bus, trailer, construction vehicle.
    pub vehicle_mix: [f32; 5],
    /// Pedestrians (counting group members).
    pub pedestrians: (u32, u32),
    /// Chance that a pedestrian spawn is a group of 2–4.
    pub group_prob: f32,
    /// Where pedestrians walk: weights of sidewalk, lawn, road.
    pub walk_zones: [f32; 3],
    /// Rows of parked bicycles, and bicycles per row.
    pub bike_rows: ((u32, u32), (u32, u32)),
    /// Cyclists.
    pub cyclists: (u32, u32),
    /// Parked motorcycles and motorcyclists.
    pub motorcycles: ((u32, u32), (u32, u32)),
    /// Cones and barriers.
    pub cones: (u32, u32),
    /// Half length of the populated street (m).
    pub extent: f32,
    /// Whether the recording vehicle's roof is in view (nuScenes).
    pub ego_visible: bool,
}

/// A footprint on the ground: an oriented rectangle.
#[derive(Clone, Copy, Debug)]
struct Rect {
    c: [f32; 2],
    h: [f32; 2],
    cos: f32,
    sin: f32,
}

impl Rect {
    fn new(c: [f32; 2], len: f32, wid: f32, yaw: f32) -> Rect {
        Rect { c, h: [len / 2.0, wid / 2.0], cos: yaw.cos(), sin: yaw.sin() }
    }

    fn samples(&self) -> [[f32; 2]; 5] {
        let (ax, ay) = (
            [self.cos * self.h[0], self.sin * self.h[0]],
            [-self.sin * self.h[1], self.cos * self.h[1]],
        );
        let c = self.c;
        [
            c,
            [c[0] + ax[0] + ay[0], c[1] + ax[1] + ay[1]],
            [c[0] + ax[0] - ay[0], c[1] + ax[1] - ay[1]],
            [c[0] - ax[0] + ay[0], c[1] - ax[1] + ay[1]],
            [c[0] - ax[0] - ay[0], c[1] - ax[1] - ay[1]],
        ]
    }

    /// Separating-axis test of two oriented rectangles.
    fn overlaps(&self, o: &Rect) -> bool {
        let d = [o.c[0] - self.c[0], o.c[1] - self.c[1]];
        let axes = [[self.cos, self.sin], [-self.sin, self.cos], [o.cos, o.sin], [-o.sin, o.cos]];
        let radius = |r: &Rect, a: [f32; 2]| {
            r.h[0] * (r.cos * a[0] + r.sin * a[1]).abs()
                + r.h[1] * (-r.sin * a[0] + r.cos * a[1]).abs()
        };
        axes.iter().all(|&a| (d[0] * a[0] + d[1] * a[1]).abs() <= radius(self, a) + radius(o, a))
    }
}

/// Where on the roadside something goes.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Zone {
    Sidewalk,
    Lawn,
    Road,
}

struct Builder<'a> {
    ground: Ground,
    prims: Vec<Prim>,
    taken: Vec<Rect>,
    rng: &'a mut Rng,
    style: &'a Style,
}

const TRIES: usize = 12;

impl Builder<'_> {
    fn z_raised(&self) -> f32 {
        self.ground.z_road + self.ground.curb
    }

    /// The height an object at `(x, y)` stands on.
    fn base(&self, x: f32, y: f32) -> f32 {
        if matches!(self.ground.kind_at(x, y), Kind::Road) {
            self.ground.z_road
        } else {
            self.z_raised()
        }
    }

    /// True when every sample of `r` lies on one of `allowed` and `r` overlaps nothing placed.
    fn free(&self, r: &Rect, allowed: &[Kind]) -> bool {
        r.samples().iter().all(|p| allowed.contains(&self.ground.kind_at(p[0], p[1])))
            && !self.taken.iter().any(|t| t.overlaps(r))
    }

    fn push(&mut self, shape: Shape, kind: Kind, reflect: f32, porosity: f32) {
        self.prims.push(Prim { shape, kind, reflect, porosity });
    }

    /// Band edges on one side of a street: (sidewalk start, sidewalk end, far-band start). A side
    /// without sidewalk has an empty sidewalk range.
    fn bands(st: &Street, left: bool) -> (f32, f32, f32) {
        let bands = if left { &st.left } else { &st.right };
        let mut inner = 0.0;
        let mut sidewalk = None;
        for b in bands {
            if b.outer.is_finite() {
                if b.kind == Kind::Sidewalk {
                    sidewalk = Some((inner, b.outer));
                }
                inner = b.outer;
            }
        }
        let (a, b) = sidewalk.unwrap_or((0.0, 0.0));
        (a, b, inner)
    }

    /// A point `e` metres past the curb on one side of a street, at `u` along it.
    fn roadside(st: &Street, left: bool, u: f32, e: f32) -> [f32; 2] {
        let v = if left { st.half_width + e } else { -(st.half_width + e) };
        st.at(u, v)
    }

    fn car(&mut self, p: [f32; 2], yaw: f32) -> bool {
        let r = &mut *self.rng;
        let len = r.range(3.8, 4.9);
        let wid = r.range(1.7, 1.95);
        let tall = r.chance(0.25); // vans and SUVs
        let body = r.range(0.65, 0.85) + if tall { 0.2 } else { 0.0 };
        let cabin = r.range(0.45, 0.6);
        let cab_len = len * if tall { r.range(0.6, 0.75) } else { r.range(0.45, 0.55) };
        let paint = if r.chance(0.5) { r.range(0.06, 0.2) } else { r.range(0.45, 0.9) };
        let rect = Rect::new(p, len + 0.3, wid + 0.3, yaw);
        if !self.free(&rect, &[Kind::Road]) {
            return false;
        }
        let g = self.base(p[0], p[1]);
        self.push(
            Shape::standing_box(p[0], p[1], g + 0.18, [len, wid, body], yaw),
            Kind::Car,
            paint,
            0.0,
        );
        let back = -len * 0.06;
        let (cx, cy) = (p[0] + back * yaw.cos(), p[1] + back * yaw.sin());
        self.push(
            Shape::standing_box(cx, cy, g + 0.18 + body, [cab_len, wid * 0.9, cabin], yaw),
            Kind::Car,
            paint * 0.7,
            0.0,
        );
        self.taken.push(rect);
        true
    }

    fn big_vehicle(&mut self, p: [f32; 2], yaw: f32, kind: Kind) -> bool {
        let r = &mut *self.rng;
        let (len, wid, hgt) = match kind {
            Kind::Truck => (r.range(6.0, 10.0), r.range(2.3, 2.55), r.range(2.8, 3.8)),
            Kind::Bus => (r.range(10.0, 12.5), 2.55, r.range(3.0, 3.4)),
            Kind::Trailer => (r.range(6.0, 11.0), 2.5, r.range(2.5, 3.9)),
            _ => (r.range(4.5, 7.5), r.range(2.4, 2.8), r.range(2.4, 3.2)),
        };
        let reflect = r.range(0.2, 0.7);
        let rect = Rect::new(p, len + 0.4, wid + 0.4, yaw);
        if !self.free(&rect, &[Kind::Road]) {
            return false;
        }
        let g = self.base(p[0], p[1]);
        let (c, s) = (yaw.cos(), yaw.sin());
        match kind {
            Kind::Truck => {
                // Cab in front, cargo box behind.
                let cab = 2.1;
                let f = len / 2.0 - cab / 2.0;
                self.push(
                    Shape::standing_box(p[0] + f * c, p[1] + f * s, g + 0.35, [cab, wid, 2.6], yaw),
                    kind,
                    reflect,
                    0.0,
                );
                let b = -cab / 2.0;
                self.push(
                    Shape::standing_box(
                        p[0] + b * c,
                        p[1] + b * s,
                        g + 0.8,
                        [len - cab - 0.2, wid, hgt - 0.8],
                        yaw,
                    ),
                    kind,
                    reflect * 0.9,
                    0.0,
                );
            }
            Kind::Construction => {
                self.push(
                    Shape::standing_box(p[0], p[1], g + 0.3, [len, wid, hgt * 0.6], yaw),
                    kind,
                    reflect,
                    0.0,
                );
                let f = len * 0.3;
                self.push(
                    Shape::standing_box(
                        p[0] - f * c,
                        p[1] - f * s,
                        g + 0.3 + hgt * 0.6,
                        [len * 0.35, wid * 0.8, hgt * 0.4],
                        yaw,
                    ),
                    kind,
                    reflect,
                    0.0,
                );
            }
            Kind::Trailer => {
                self.push(
                    Shape::standing_box(p[0], p[1], g + 1.0, [len, wid, hgt - 1.0], yaw),
                    kind,
                    reflect,
                    0.0,
                );
            }
            _ => self.push(
                Shape::standing_box(p[0], p[1], g + 0.3, [len, wid, hgt], yaw),
                kind,
                reflect,
                0.0,
            ),
        }
        self.taken.push(rect);
        true
    }

    fn vehicle(&mut self, p: [f32; 2], yaw: f32) -> bool {
        const KINDS: [Kind; 5] =
            [Kind::Car, Kind::Truck, Kind::Bus, Kind::Trailer, Kind::Construction];
        let kind = KINDS[self.rng.pick(&self.style.vehicle_mix)];
        if kind == Kind::Car { self.car(p, yaw) } else { self.big_vehicle(p, yaw, kind) }
    }

    fn person(&mut self, p: [f32; 2], kind: Kind, allowed: &[Kind]) -> bool {
        let r = &mut *self.rng;
        let child = r.chance(0.08);
        let height = if child { r.range(1.0, 1.4) } else { r.range(1.55, 1.92) };
        let radius = r.range(0.17, 0.24) * if child { 0.8 } else { 1.0 };
        let reflect = r.range(0.15, 0.5);
        let rect = Rect::new(p, 0.6, 0.6, 0.0);
        if !self.free(&rect, allowed) {
            return false;
        }
        let g = self.base(p[0], p[1]);
        self.push(
            Shape::Cylinder { c: p, r: radius, z0: g, z1: g + height * 0.86 },
            kind,
            reflect,
            0.0,
        );
        self.push(
            Shape::Ellipsoid { c: [p[0], p[1], g + height - 0.12], r: 0.1, rz: 0.12 },
            kind,
            reflect,
            0.0,
        );
        self.taken.push(rect);
        true
    }

    /// A bicycle or motorcycle, with its rider when `rider` is given.
    fn two_wheeler(
        &mut self,
        p: [f32; 2],
        yaw: f32,
        motor: bool,
        rider: Option<Kind>,
        allowed: &[Kind],
    ) -> bool {
        let (len, wid, hgt) = if motor { (2.0, 0.5, 1.05) } else { (1.72, 0.12, 1.0) };
        let rect = Rect::new(p, len + 0.2, 0.7, yaw);
        if !self.free(&rect, allowed) {
            return false;
        }
        let kind = match (motor, rider.is_some()) {
            (false, false) => Kind::Bicycle,
            (false, true) => Kind::RiddenBicycle,
            (true, false) => Kind::Motorcycle,
            (true, true) => Kind::RiddenMotorcycle,
        };
        let g = self.base(p[0], p[1]);
        let reflect = self.rng.range(0.2, 0.6);
        // A bicycle frame is mostly air: porous, so many rays pass it.
        let porosity = if motor { 0.1 } else { 0.45 };
        self.push(
            Shape::standing_box(p[0], p[1], g + 0.02, [len, wid, hgt - 0.05], yaw),
            kind,
            reflect,
            porosity,
        );
        let f = len * 0.38;
        let (c, s) = (yaw.cos(), yaw.sin());
        self.push(
            Shape::standing_box(p[0] + f * c, p[1] + f * s, g + hgt - 0.05, [0.08, 0.6, 0.06], yaw),
            kind,
            reflect,
            0.0,
        );
        if let Some(person) = rider {
            let back = -0.15;
            let q = [p[0] + back * c, p[1] + back * s];
            let h0 = if motor { 0.7 } else { 0.8 };
            self.push(
                Shape::Cylinder { c: q, r: 0.2, z0: g + h0, z1: g + h0 + 0.78 },
                person,
                0.3,
                0.0,
            );
            self.push(
                Shape::Ellipsoid { c: [q[0], q[1], g + h0 + 0.9], r: 0.11, rz: 0.13 },
                person,
                0.3,
                0.0,
            );
        }
        self.taken.push(rect);
        true
    }

    fn tree(&mut self, p: [f32; 2], allowed: &[Kind], scale: f32) -> bool {
        let st = self.style;
        let r = &mut *self.rng;
        let crown = r.within(st.tree.0) * scale;
        let crown_z = r.within(st.tree.1) * scale;
        let trunk_h = r.within(st.tree.2);
        let trunk_r = r.range(0.1, 0.18) + crown * 0.02;
        let rect = Rect::new(p, trunk_r * 2.0 + 0.6, trunk_r * 2.0 + 0.6, 0.0);
        if !self.free(&rect, allowed) {
            return false;
        }
        let g = self.base(p[0], p[1]);
        let lean = [p[0] + self.rng.range(-0.3, 0.3), p[1] + self.rng.range(-0.3, 0.3)];
        self.push(
            Shape::Cylinder { c: p, r: trunk_r, z0: g, z1: g + trunk_h + crown_z * 0.6 },
            Kind::Trunk,
            0.35,
            0.0,
        );
        let porosity = self.rng.range(0.25, 0.45);
        self.push(
            Shape::Ellipsoid {
                c: [lean[0], lean[1], g + trunk_h + crown_z],
                r: crown,
                rz: crown_z,
            },
            Kind::Foliage,
            0.45,
            porosity,
        );
        self.taken.push(rect);
        true
    }

    fn pole(&mut self, p: [f32; 2], yaw: f32) -> bool {
        let rect = Rect::new(p, 0.5, 0.5, 0.0);
        if !self.free(&rect, &[Kind::Sidewalk, Kind::Terrain]) {
            return false;
        }
        let g = self.base(p[0], p[1]);
        let r = &mut *self.rng;
        let h = r.range(4.0, 9.0);
        let radius = r.range(0.07, 0.14);
        let sign = r.chance(0.35);
        self.push(Shape::Cylinder { c: p, r: radius, z0: g, z1: g + h }, Kind::Pole, 0.4, 0.0);
        if sign {
            let z = g + self.rng.range(2.0, 3.0);
            self.push(
                Shape::standing_box(p[0], p[1], z, [0.05, 0.7, 0.7], yaw),
                Kind::Sign,
                0.9,
                0.0,
            );
        }
        self.taken.push(rect);
        true
    }

    /// Buildings, hedges and fences along one side of a street.
    fn frontage(&mut self, st: &Street, left: bool) {
        let style = self.style;
        let (_, _, far) = Self::bands(st, left);
        let yaw = st.heading();
        let mut u = -style.extent - self.rng.range(0.0, 20.0);
        while u < style.extent {
            let (len, depth, height) = (
                self.rng.within(style.building.0),
                self.rng.within(style.building.1),
                self.rng.within(style.building.2),
            );
            let setback = self.rng.within(style.setback);
            let front = far + setback;
            if self.rng.chance(style.building_prob) {
                let c = Self::roadside(st, left, u + len / 2.0, front + depth / 2.0);
                let rect = Rect::new(c, len, depth, yaw);
                if self.free(&rect, &[Kind::Terrain]) {
                    let g = self.z_raised();
                    let reflect = self.rng.range(0.2, 0.5);
                    self.push(
                        Shape::standing_box(c[0], c[1], g, [len, depth, height], yaw),
                        Kind::Building,
                        reflect,
                        0.0,
                    );
                    if self.rng.chance(0.3) {
                        // A lower annex at the front, as porches and shop fronts.
                        let e = front + 1.0;
                        let a = Self::roadside(st, left, u + len / 2.0, e);
                        self.push(
                            Shape::standing_box(a[0], a[1], g, [len * 0.6, 2.0, 3.0], yaw),
                            Kind::Building,
                            reflect,
                            0.0,
                        );
                    }
                    self.taken.push(rect);
                }
            }
            // The property line in front: a hedge or a fence, if there is room before the building.
            if setback > 2.5 {
                let e = far + self.rng.range(0.6, (setback - 1.5).max(0.7));
                let c = Self::roadside(st, left, u + len / 2.0, e);
                if self.rng.chance(style.hedge_fence.0) {
                    let (w, h) = (self.rng.range(0.7, 1.4), self.rng.range(0.8, 1.8));
                    let rect = Rect::new(c, len * 0.9, w, yaw);
                    if self.free(&rect, &[Kind::Terrain]) {
                        let g = self.z_raised();
                        self.push(
                            Shape::standing_box(c[0], c[1], g, [len * 0.9, w, h], yaw),
                            Kind::Bush,
                            0.4,
                            0.2,
                        );
                        self.taken.push(rect);
                    }
                } else if self.rng.chance(style.hedge_fence.1) {
                    let h = self.rng.range(1.0, 2.0);
                    let porosity = if self.rng.chance(0.5) { 0.55 } else { 0.0 };
                    let rect = Rect::new(c, len, 0.1, yaw);
                    if self.free(&rect, &[Kind::Terrain]) {
                        let g = self.z_raised();
                        self.push(
                            Shape::standing_box(c[0], c[1], g, [len, 0.06, h], yaw),
                            Kind::Fence,
                            0.3,
                            porosity,
                        );
                        self.taken.push(rect);
                    }
                }
            }
            u += len + self.rng.within(style.building_gap);
        }
    }

    /// Street trees and poles along one side.
    fn furniture(&mut self, st: &Street, left: bool) {
        let style = self.style;
        let (sw0, sw1, far) = Self::bands(st, left);
        let yaw = st.heading();
        // Trees stand in the verge when there is one, else at the curb edge of the sidewalk, else
        // on the lawn just past the curb.
        let tree_e = if sw0 > 1.2 {
            sw0 / 2.0
        } else if sw1 > sw0 {
            sw0 + 0.8
        } else {
            far + 1.5
        };
        let mut u = -style.extent + self.rng.range(0.0, 5.0);
        while u < style.extent {
            if self.rng.chance(style.street_trees.1) {
                let p = Self::roadside(st, left, u, tree_e + self.rng.range(-0.2, 0.2));
                self.tree(p, &[Kind::Terrain, Kind::Sidewalk], 1.0);
            }
            u += self.rng.within(style.street_trees.0);
        }
        let mut u = -style.extent + self.rng.range(0.0, 10.0);
        while u < style.extent {
            let p = Self::roadside(st, left, u, 0.45);
            self.pole(p, yaw);
            u += self.rng.within(style.pole_spacing);
        }
    }

    /// Cars parked along one curb.
    fn parking(&mut self, st: &Street, left: bool) {
        let style = self.style;
        let mut u = -style.extent + self.rng.range(0.0, 4.0);
        let sign = if left { 1.0 } else { -1.0 };
        while u < style.extent {
            if self.rng.chance(style.parked) {
                let v = sign * (st.half_width - 1.2);
                let yaw = st.heading() + if left { PI } else { 0.0 } + self.rng.normal() * 0.03;
                self.vehicle(st.at(u, v), yaw);
            }
            u += self.rng.range(5.5, 7.5);
        }
    }

    /// A random point of a zone by a random street.
    fn zone_point(&mut self, zone: Zone) -> ([f32; 2], f32) {
        let k = self.rng.int((0, self.ground.streets.len() as u32 - 1)) as usize;
        let st = self.ground.streets[k].clone();
        let left = self.rng.chance(0.5);
        let (sw0, sw1, far) = Self::bands(&st, left);
        let u =
            self.rng.range(-self.style.extent, self.style.extent) * if k == 0 { 1.0 } else { 0.6 };
        let yaw = st.heading() + if self.rng.chance(0.5) { PI } else { 0.0 };
        let p = match zone {
            Zone::Sidewalk if sw1 > sw0 => {
                Self::roadside(&st, left, u, self.rng.range(sw0 + 0.3, sw1 - 0.3))
            }
            Zone::Sidewalk | Zone::Lawn => {
                Self::roadside(&st, left, u, far + self.rng.range(0.5, 12.0))
            }
            Zone::Road => st.at(u, self.rng.range(-st.half_width + 0.5, st.half_width - 0.5)),
        };
        (p, yaw)
    }

    fn people(&mut self) {
        let style = self.style;
        let total = self.rng.int(style.pedestrians);
        let mut placed = 0;
        let mut attempts = 0;
        while placed < total && attempts < total as usize * TRIES {
            attempts += 1;
            let zone = [Zone::Sidewalk, Zone::Lawn, Zone::Road][self.rng.pick(&style.walk_zones)];
            let (p, _) = self.zone_point(zone);
            let allowed: &[Kind] = &[Kind::Sidewalk, Kind::Terrain, Kind::Road];
            if self.rng.chance(style.group_prob) {
                let n = self.rng.int((2, 4));
                for _ in 0..n {
                    let q = [p[0] + self.rng.range(-1.2, 1.2), p[1] + self.rng.range(-1.2, 1.2)];
                    if self.person(q, Kind::PedestrianGroup, allowed) {
                        placed += 1;
                    }
                }
            } else if self.person(p, Kind::Pedestrian, allowed) {
                placed += 1;
            }
        }
    }

    fn two_wheelers(&mut self) {
        let style = self.style;
        let rows = self.rng.int(style.bike_rows.0);
        for _ in 0..rows {
            for _ in 0..TRIES {
                let zone = if self.rng.chance(0.6) { Zone::Sidewalk } else { Zone::Lawn };
                let (p, yaw) = self.zone_point(zone);
                let n = self.rng.int(style.bike_rows.1);
                let gap = self.rng.range(0.55, 0.75);
                // Bicycles stand side by side, across the row's direction.
                let (c, s) = (yaw.cos(), yaw.sin());
                let mut any = false;
                for i in 0..n {
                    let q = [p[0] + c * gap * i as f32, p[1] + s * gap * i as f32];
                    any |= self.two_wheeler(
                        q,
                        yaw + FRAC_PI_2,
                        false,
                        None,
                        &[Kind::Sidewalk, Kind::Terrain],
                    );
                }
                if any {
                    break;
                }
            }
        }
        let riders = [
            (self.rng.int(style.cyclists), false, Some(Kind::Cyclist)),
            (self.rng.int(style.motorcycles.0), true, None),
            (self.rng.int(style.motorcycles.1), true, Some(Kind::Motorcyclist)),
        ];
        for (count, motor, rider) in riders {
            for _ in 0..count {
                for _ in 0..TRIES {
                    let zone = if rider.is_some() || self.rng.chance(0.5) {
                        Zone::Road
                    } else {
                        Zone::Sidewalk
                    };
                    let (p, yaw) = self.zone_point(zone);
                    if self.two_wheeler(
                        p,
                        yaw,
                        motor,
                        rider,
                        &[Kind::Road, Kind::Sidewalk, Kind::Terrain],
                    ) {
                        break;
                    }
                }
            }
        }
    }

    fn traffic(&mut self) {
        let style = self.style;
        let count = self.rng.int(style.moving);
        for _ in 0..count {
            for _ in 0..TRIES {
                let k = if self.ground.streets.len() > 1 && self.rng.chance(0.3) { 1 } else { 0 };
                let st = self.ground.streets[k].clone();
                let lanes = ((2.0 * st.half_width / style.lane_width).round() as i32).max(1);
                let lane = self.rng.int((0, lanes as u32 - 1)) as f32;
                let lw = 2.0 * st.half_width / lanes as f32;
                let v = -st.half_width + lw * (lane + 0.5);
                let u = self.rng.range(-style.extent, style.extent) * 0.8;
                let yaw = st.heading() + if v > 0.0 { PI } else { 0.0 } + self.rng.normal() * 0.03;
                if self.vehicle(st.at(u, v), yaw) {
                    break;
                }
            }
        }
        let cones = self.rng.int(style.cones);
        for _ in 0..cones {
            let (p, yaw) = self.zone_point(Zone::Road);
            let rect = Rect::new(p, 1.3, 0.5, yaw);
            if self.free(&rect, &[Kind::Road]) {
                let g = self.base(p[0], p[1]);
                if self.rng.chance(0.5) {
                    self.push(
                        Shape::Cylinder { c: p, r: 0.16, z0: g, z1: g + 0.7 },
                        Kind::Cone,
                        0.8,
                        0.0,
                    );
                } else {
                    self.push(
                        Shape::standing_box(p[0], p[1], g, [1.2, 0.3, 0.9], yaw),
                        Kind::Barrier,
                        0.6,
                        0.0,
                    );
                }
                self.taken.push(rect);
            }
        }
    }

    fn bushes(&mut self) {
        let n = self.rng.int(self.style.bushes);
        for _ in 0..n {
            for _ in 0..TRIES {
                let k = self.rng.int((0, self.ground.streets.len() as u32 - 1)) as usize;
                let st = self.ground.streets[k].clone();
                let left = self.rng.chance(0.5);
                let (_, _, far) = Self::bands(&st, left);
                let u = self.rng.range(-self.style.extent, self.style.extent);
                let p = Self::roadside(&st, left, u, far + self.rng.range(0.3, 25.0));
                let (r, rz) = (self.rng.range(0.6, 2.2), self.rng.range(0.5, 1.4));
                let rect = Rect::new(p, 2.0 * r, 2.0 * r, 0.0);
                if self.free(&rect, &[Kind::Terrain]) {
                    let g = self.base(p[0], p[1]);
                    self.push(
                        Shape::Ellipsoid { c: [p[0], p[1], g + rz * 0.7], r, rz },
                        Kind::Bush,
                        0.4,
                        0.15,
                    );
                    self.taken.push(rect);
                    break;
                }
            }
        }
    }

    fn lawn_trees(&mut self) {
        let n = self.rng.int(self.style.lawn_trees);
        for _ in 0..n {
            for _ in 0..TRIES {
                let k = self.rng.int((0, self.ground.streets.len() as u32 - 1)) as usize;
                let st = self.ground.streets[k].clone();
                let left = self.rng.chance(0.5);
                let (_, _, far) = Self::bands(&st, left);
                let u = self.rng.range(-self.style.extent, self.style.extent);
                let p = Self::roadside(&st, left, u, far + self.rng.range(1.0, 45.0));
                let scale = self.rng.range(0.9, 1.3);
                if self.tree(p, &[Kind::Terrain], scale) {
                    break;
                }
            }
        }
    }
}

/// One side's bands: optional verge, optional sidewalk, then lawn or plaza to infinity.
fn side_profile(style: &Style, rng: &mut Rng) -> Vec<Band> {
    let mut bands = Vec::new();
    let mut e = 0.0;
    if rng.chance(style.verge.0) {
        e += rng.within(style.verge.1);
        bands.push(Band { outer: e, kind: Kind::Terrain });
    }
    if rng.chance(style.sidewalk.0) {
        e += rng.within(style.sidewalk.1);
        bands.push(Band { outer: e, kind: Kind::Sidewalk });
    }
    bands.push(Band { outer: f32::INFINITY, kind: Kind::Terrain });
    bands
}

fn street(style: &Style, rng: &mut Rng, origin: [f32; 2], heading: f32, width: f32) -> Street {
    let lanes = ((width / style.lane_width).round() as i32).max(1);
    let mut lines = Vec::new();
    if lanes >= 2 {
        let lw = width / lanes as f32;
        lines.extend((1..lanes).map(|i| -width / 2.0 + lw * i as f32));
        if rng.chance(0.6) {
            lines.extend([-width / 2.0 + 0.3, width / 2.0 - 0.3]);
        }
    }
    Street {
        origin,
        dir: [heading.cos(), heading.sin()],
        half_width: width / 2.0,
        left: side_profile(style, rng),
        right: side_profile(style, rng),
        lines,
    }
}

/// Builds the scene of one scan for a sensor mounted `height` metres above the road.
pub fn build(style: &Style, height: f32, rng: &mut Rng) -> Scene {
    let heading = rng.normal() * style.heading_sigma;
    let width = rng.within(style.road_width);
    let lanes = ((width / style.lane_width).round() as i32).max(1);
    // The recording vehicle drives in the rightmost lane (the middle of a one-lane road).
    let lw = width / lanes as f32;
    let v_ego = if lanes == 1 {
        rng.range(-0.3, 0.3)
    } else {
        -width / 2.0 + lw / 2.0 + rng.range(-0.3, 0.3)
    };
    let lat = [-heading.sin(), heading.cos()];
    let origin = [-v_ego * lat[0], -v_ego * lat[1]];
    let main = street(style, rng, origin, heading, width);
    let mut streets = vec![main];
    if rng.chance(style.cross_prob) {
        let at = rng.within(style.cross_at) * rng.sign();
        let o = streets[0].at(at, 0.0);
        let w = rng.within(style.cross_width);
        let h = heading + FRAC_PI_2 + rng.normal() * 0.08;
        streets.push(street(style, rng, o, h, w));
    }
    let ground = Ground { z_road: -height, curb: rng.within(style.curb), streets };
    let mut b = Builder { ground, prims: Vec::new(), taken: Vec::new(), rng, style };

    // The recording vehicle: nothing may stand on it, and on nuScenes its roof is in view.
    let ego = Rect::new([-0.2, 0.0], 6.0, 2.6, heading);
    b.taken.push(ego);
    if style.ego_visible {
        let g = b.ground.z_road;
        // Hood and boot up to 0.85 m, the cabin roof 0.55 m under the sensor.
        let top = -0.55;
        b.push(
            Shape::standing_box(0.0, 0.0, g + 0.25, [4.1, 1.8, 0.6], heading),
            Kind::Ego,
            0.3,
            0.0,
        );
        b.push(
            Shape::standing_box(-0.2, 0.0, g + 0.85, [1.6, 1.2, top - (g + 0.85)], heading),
            Kind::Ego,
            0.3,
            0.0,
        );
    }

    let streets = b.ground.streets.clone();
    for st in &streets {
        for left in [true, false] {
            b.frontage(st, left);
        }
    }
    for st in &streets {
        for left in [true, false] {
            b.furniture(st, left);
            b.parking(st, left);
        }
    }
    b.traffic();
    b.people();
    b.two_wheelers();
    b.lawn_trees();
    b.bushes();
    Scene { ground: b.ground, prims: b.prims }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::labels::Dataset;

    #[test]
    fn rectangles_overlap_by_separating_axes() {
        let a = Rect::new([0.0, 0.0], 4.0, 2.0, 0.0);
        assert!(a.overlaps(&Rect::new([3.9, 0.0], 4.0, 2.0, 0.0)));
        assert!(!a.overlaps(&Rect::new([4.1, 0.0], 4.0, 2.0, 0.0)));
        // Rotated by 45°, the corner reaches 1.414 from the centre.
        let r = Rect::new([2.0 + 1.3, 0.0], 2.0, 2.0, PI / 4.0);
        assert!(a.overlaps(&r));
        assert!(!a.overlaps(&Rect::new([2.0 + 1.5, 0.0], 2.0, 2.0, PI / 4.0)));
    }

    #[test]
    fn every_kind_maps_to_a_valid_raw_id() {
        use Kind::*;
        let all = [
            Road,
            Sidewalk,
            Curb,
            Terrain,
            Building,
            Fence,
            Pole,
            Sign,
            Trunk,
            Foliage,
            Bush,
            Car,
            Truck,
            Bus,
            Trailer,
            Construction,
            Bicycle,
            Motorcycle,
            Pedestrian,
            PedestrianGroup,
            Cyclist,
            RiddenBicycle,
            Motorcyclist,
            RiddenMotorcycle,
            Cone,
            Barrier,
            Ego,
        ];
        for k in all {
            assert!(k.raw_id(Dataset::NuScenes) <= 31);
        }
        // The common label of each kind, per dataset, through the real tables.
        let common = |d: Dataset, k: Kind| d.to_common(k.raw_id(d));
        for d in [Dataset::SemanticKitti, Dataset::NuScenes, Dataset::SemanticPoss] {
            assert_eq!(common(d, Car), 1, "{d:?}");
            assert_eq!(common(d, Pedestrian), 6, "{d:?}");
            assert_eq!(common(d, Road), 7, "{d:?}");
            assert_eq!(common(d, Terrain), 9, "{d:?}");
            assert_eq!(common(d, Bicycle), 2, "{d:?}");
            assert_eq!(common(d, Building), 0, "{d:?}");
        }
        assert_eq!(common(Dataset::SemanticKitti, Foliage), 10);
        assert_eq!(common(Dataset::SemanticPoss, Foliage), 9);
        assert_eq!(common(Dataset::SemanticKitti, Cyclist), 0);
        assert_eq!(common(Dataset::NuScenes, RiddenBicycle), 2);
        assert_eq!(common(Dataset::NuScenes, Ego), 0);
        assert_eq!(common(Dataset::SemanticPoss, PedestrianGroup), 6);
        assert_eq!(common(Dataset::NuScenes, Bus), 5);
        assert_eq!(common(Dataset::SemanticKitti, Truck), 4);
        assert_eq!(common(Dataset::NuScenes, Sidewalk), 8);
    }
}
