//! The spinning LiDARs the domains imitate (`shared/spec/datasets.md`, "Sensor") and the ray caster
//! that turns a [`Scene`] into a scan.

use super::geom::{Ray, SectorIndex};
use super::kind::Kind;
use super::rng::{Rng, hash};
use super::scene::Scene;

/// A spinning multi-beam LiDAR.
#[derive(Clone, Debug, PartialEq)]
pub struct Sensor {
    /// Beam elevations in degrees, lowest first; a point's ring index is its beam's position here.
    pub beams: Vec<f32>,
    /// Firings per revolution (the azimuth step is 360° / columns).
    pub columns: u32,
    /// Mounting height above the road (m).
    pub height: f32,
    /// Standard deviation of the range noise (m).
    pub range_sigma: f32,
    /// Chance that a return is lost, at zero range.
    pub dropout: f32,
    /// Extra chance of loss at max range (growing with the square of the range).
    pub dropout_far: f32,
    /// Returns farther than this are lost (m).
    pub max_range: f32,
    /// Returns nearer than this are dropped, as the drivers do (m).
    pub min_range: f32,
    /// Intensity full scale: 1 for KITTI-style remission, 255 for nuScenes' integer intensity.
    pub intensity_scale: f32,
}

impl Sensor {
    /// Velodyne HDL-64E as on SemanticKITTI: an upper block of 32 beams from +2° down at 1/3°
    /// steps and a lower block of 32 from −8.83° down at 1/2° steps (to −24.33°), mounted 1.73 m
    /// up; 2000 firings per turn (0.18°), 128k rays.
    pub fn hdl64() -> Sensor {
        let mut beams: Vec<f32> = (0..32).map(|i| 2.0 - i as f32 / 3.0).collect();
        beams.extend((0..32).map(|i| -8.83 - i as f32 * 0.5));
        beams.sort_by(f32::total_cmp);
        Sensor {
            beams,
            columns: 2000,
            height: 1.73,
            range_sigma: 0.02,
            dropout: 0.04,
            dropout_far: 0.1,
            max_range: 120.0,
            min_range: 2.5,
            intensity_scale: 1.0,
        }
    }

    /// Velodyne HDL-32E as on nuScenes: 32 beams evenly from −30.67° to +10.67°, mounted 1.84 m
    /// up; 1200 firings per turn (0.3°), 38k rays (nuScenes averages about 34k points).
    pub fn hdl32() -> Sensor {
        Sensor {
            beams: (0..32).map(|i| -30.67 + i as f32 * (41.34 / 31.0)).collect(),
            columns: 1200,
            height: 1.84,
            range_sigma: 0.025,
            dropout: 0.05,
            dropout_far: 0.1,
            max_range: 70.0,
            min_range: 0.3,
            intensity_scale: 255.0,
        }
    }

    /// Hesai Pandora (Pandar40) as on SemanticPOSS: 40 beams from +7° to −16°, 1° apart at the
    /// edges and 1/3° apart between +2° and −6°, mounted about 1.7 m up; 1800 firings (0.2°).
    pub fn pandora() -> Sensor {
        let mut beams: Vec<f32> = (0..5).map(|i| 7.0 - i as f32).collect();
        beams.extend((0..25).map(|i| 2.0 - i as f32 / 3.0));
        beams.extend((0..10).map(|i| -7.0 - i as f32));
        beams.sort_by(f32::total_cmp);
        Sensor {
            beams,
            columns: 1800,
            height: 1.7,
            range_sigma: 0.03,
            dropout: 0.05,
            dropout_far: 0.1,
            max_range: 200.0,
            min_range: 1.0,
            intensity_scale: 1.0,
        }
    }

    /// Number of rays per scan.
    pub fn rays(&self) -> usize {
        self.beams.len() * self.columns as usize
    }
}

/// The returns of one scan, before mapping to any dataset's ids.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Returns {
    /// Points in the sensor frame (m).
    pub points: Vec<[f32; 3]>,
    /// Intensity, scaled per the sensor.
    pub intensity: Vec<f32>,
    /// What each point hit.
    pub kinds: Vec<Kind>,
    /// Beam index of each point (0 = lowest beam).
    pub ring: Vec<u8>,
}

/// Azimuth sectors of the culling index: 0.5° each.
const SECTORS: usize = 720;

/// Foliage returns come from up to this deep inside a crown (m of horizontal travel).
const FOLIAGE_DEPTH: f32 = 0.6;

/// Casts every ray of `sensor` into `scene`. A pure function of its inputs: per-ray randomness
/// (dropout, range noise, foliage) comes from a hash of `seed` and the ray's index, so the result
/// does not depend on the order rays are cast in.
pub fn cast(scene: &Scene, sensor: &Sensor, seed: u64) -> Returns {
    let index = SectorIndex::build(&scene.prims, SECTORS);
    let tan: Vec<f32> = sensor.beams.iter().map(|e| e.to_radians().tan()).collect();
    let mut out = Returns::default();
    let cap = sensor.rays();
    out.points.reserve(cap);
    out.intensity.reserve(cap);
    out.kinds.reserve(cap);
    out.ring.reserve(cap);
    let step = std::f32::consts::TAU / sensor.columns as f32;
    // The firing phase differs from scan to scan, as the real sensors' do.
    let phase = Rng::new(hash(&[seed, 0x9a5e])).unit();
    for col in 0..sensor.columns {
        let az = -std::f32::consts::PI + (col as f32 + phase) * step;
        let (dy, dx) = az.sin_cos();
        let cands = index.candidates(index.sector_of(az));
        for (beam, &tz) in tan.iter().enumerate() {
            let ray = Ray { dx, dy, tz };
            let ray_id = u64::from(col) * tan.len() as u64 + beam as u64;
            let mut rng = Rng::new(hash(&[seed, ray_id]));
            let (mut best, mut kind, mut reflect, mut normal) = match scene.ground.intersect(&ray) {
                Some(h) => (h.s, h.kind, h.reflect, h.normal),
                None => (f32::INFINITY, Kind::Road, 0.0, [0.0, 0.0, 1.0]),
            };
            let mut best_prim = None;
            for &(dmin, i) in cands {
                if dmin >= best {
                    break;
                }
                let prim = &scene.prims[i as usize];
                let Some((lo, hi)) = prim.shape.intersect(&ray) else { continue };
                if lo >= best {
                    continue;
                }
                let s = if prim.porosity > 0.0 {
                    if rng.chance(prim.porosity) {
                        continue;
                    }
                    lo + rng.unit() * (hi - lo).min(FOLIAGE_DEPTH)
                } else {
                    lo
                };
                if s < best {
                    best = s;
                    best_prim = Some(i as usize);
                }
            }
            if !best.is_finite() {
                continue;
            }
            if let Some(i) = best_prim {
                let prim = &scene.prims[i];
                kind = prim.kind;
                reflect = prim.reflect;
                normal = prim.shape.normal(ray.at(best));
            }
            let secant = (1.0 + tz * tz).sqrt();
            let range = best * secant;
            if range > sensor.max_range || range < sensor.min_range {
                continue;
            }
            let frac = range / sensor.max_range;
            if rng.chance(sensor.dropout + sensor.dropout_far * frac * frac) {
                continue;
            }
            let noisy = range + sensor.range_sigma * rng.normal();
            let s = noisy / secant;
            let unit = [dx / secant, dy / secant, tz / secant];
            let cos_inc = (unit[0] * normal[0] + unit[1] * normal[1] + unit[2] * normal[2]).abs();
            let value = (reflect * (0.35 + 0.65 * cos_inc) * (1.0 - 0.3 * frac)
                + 0.02 * rng.normal())
            .clamp(0.0, 1.0);
            let intensity = if sensor.intensity_scale > 1.0 {
                (value * sensor.intensity_scale).round()
            } else {
                // KITTI stores remission with two decimals' worth of steps.
                (value * 100.0).round() / 100.0
            };
            out.points.push([dx * s, dy * s, tz * s]);
            out.intensity.push(intensity);
            out.kinds.push(kind);
            out.ring.push(beam as u8);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::geom::{Band, Ground, Prim, Shape, Street};

    fn flat(height: f32) -> Scene {
        Scene {
            ground: Ground {
                z_road: -height,
                curb: 0.15,
                streets: vec![Street {
                    origin: [0.0, 0.0],
                    dir: [1.0, 0.0],
                    half_width: 1000.0,
                    left: vec![Band { outer: f32::INFINITY, kind: Kind::Terrain }],
                    right: vec![Band { outer: f32::INFINITY, kind: Kind::Terrain }],
                    lines: vec![],
                }],
            },
            prims: vec![],
        }
    }

    #[test]
    fn sensors_have_the_spec_beams() {
        let k = Sensor::hdl64();
        assert_eq!(k.beams.len(), 64);
        assert!((k.beams[63] - 2.0).abs() < 1e-5 && (k.beams[0] + 24.33).abs() < 1e-4);
        let n = Sensor::hdl32();
        assert_eq!(n.beams.len(), 32);
        assert!((n.beams[0] + 30.67).abs() < 1e-4 && (n.beams[31] - 10.67).abs() < 1e-3);
        let p = Sensor::pandora();
        assert_eq!(p.beams.len(), 40);
        assert!((p.beams[39] - 7.0).abs() < 1e-5 && (p.beams[0] + 16.0).abs() < 1e-5);
        assert!(k.rays() > 100_000 && n.rays() < 40_000);
    }

    #[test]
    fn a_flat_road_gives_rings_at_the_right_radii() {
        let mut sensor = Sensor::hdl32();
        sensor.range_sigma = 0.0;
        sensor.dropout = 0.0;
        sensor.dropout_far = 0.0;
        let out = cast(&flat(1.84), &sensor, 1);
        // Only the beams below the horizon hit; every one of their rays returns.
        let down = sensor.beams.iter().filter(|e| **e < 0.0).count();
        let reach = sensor
            .beams
            .iter()
            .filter(|e| **e < 0.0 && 1.84 / (-e.to_radians()).tan() < 70.0)
            .count();
        assert!(reach <= down);
        assert_eq!(out.points.len(), reach * sensor.columns as usize);
        for (p, ring) in out.points.iter().zip(&out.ring) {
            let el = sensor.beams[*ring as usize].to_radians();
            let want = 1.84 / (-el).tan();
            assert!((p[0].hypot(p[1]) - want).abs() < 1e-2 * want.max(1.0), "{p:?}");
            assert!((p[2] + 1.84).abs() < 1e-3);
        }
        assert!(out.kinds.iter().all(|k| *k == Kind::Road));
    }

    #[test]
    fn a_wall_ahead_is_hit_at_its_distance_and_casting_is_deterministic() {
        let mut scene = flat(1.73);
        scene.prims.push(Prim {
            shape: Shape::standing_box(12.0, 0.0, -1.73, [1.0, 30.0, 10.0], 0.0),
            kind: Kind::Building,
            reflect: 0.4,
            porosity: 0.0,
        });
        let mut sensor = Sensor::hdl64();
        sensor.range_sigma = 0.0;
        let a = cast(&scene, &sensor, 5);
        let wall: Vec<&[f32; 3]> = a
            .points
            .iter()
            .zip(&a.kinds)
            .filter(|(_, k)| **k == Kind::Building)
            .map(|(p, _)| p)
            .collect();
        assert!(wall.len() > 1000);
        assert!(wall.iter().all(|p| (p[0] - 11.5).abs() < 1e-3), "the near face is at x = 11.5");
        // Nothing is seen behind the wall within its angular extent.
        assert!(!a.points.iter().any(|p| p[0] > 11.6 && p[1].abs() < 10.0 && p[2] < 6.0));
        assert_eq!(a, cast(&scene, &sensor, 5));
        assert_ne!(a.points, cast(&scene, &sensor, 6).points);
    }
}
