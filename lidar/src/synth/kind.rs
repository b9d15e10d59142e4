//! What a synthetic surface is ([`Kind`]), and its raw label id in each dataset's vocabulary.
//! Shared by the primitives (`geom`) and the scenes built from them (`scene`).

use crate::labels::Dataset;

/// What a surface is. Every kind has a raw label id in each dataset's own vocabulary
/// ([`Kind::raw_id`]); the common label then comes from the dataset's table, as for real data.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Kind {
    /// Road surface.
    Road,
    /// Sidewalk top.
    Sidewalk,
    /// The vertical face of a curb.
    Curb,
    /// Grass, soil.
    Terrain,
    /// Building walls and roofs.
    Building,
    /// Fences and walls.
    Fence,
    /// Poles and street lights.
    Pole,
    /// Traffic sign plates.
    Sign,
    /// Tree trunks.
    Trunk,
    /// Tree crowns.
    Foliage,
    /// Hedges and bushes.
    Bush,
    /// Cars.
    Car,
    /// Trucks.
    Truck,
    /// Buses.
    Bus,
    /// Trailers.
    Trailer,
    /// Construction vehicles.
    Construction,
    /// Parked bicycles.
    Bicycle,
    /// Parked motorcycles.
    Motorcycle,
    /// A pedestrian walking alone.
    Pedestrian,
    /// A pedestrian in a group (SemanticPOSS labels these "2+ persons").
    PedestrianGroup,
    /// The person on a bicycle.
    Cyclist,
    /// A bicycle being ridden.
    RiddenBicycle,
    /// The person on a motorcycle.
    Motorcyclist,
    /// A motorcycle being ridden.
    RiddenMotorcycle,
    /// Traffic cones.
    Cone,
    /// Road barriers.
    Barrier,
    /// The recording vehicle itself.
    Ego,
}

impl Kind {
    /// The raw label id of this kind in `dataset`'s vocabulary: SemanticKITTI ids, nuScenes-lidarseg
    /// ids (0..31) or SemanticPOSS ids. Where a dataset has no class of its own for a kind, the id
    /// is the one its annotators would use (e.g. POSS has no truck, so trucks are "car"; KITTI
    /// riders are "bicyclist" together with their bicycle).
    pub fn raw_id(self, dataset: Dataset) -> u32 {
        use Kind::*;
        match dataset {
            Dataset::SemanticKitti => match self {
                Road => 40,
                Sidewalk | Curb => 48,
                Terrain => 72,
                Building => 50,
                Fence | Barrier => 51,
                Pole => 80,
                Sign => 81,
                Trunk => 71,
                Foliage | Bush => 70,
                Car => 10,
                Truck => 18,
                Bus => 13,
                Trailer | Construction => 20,
                Bicycle => 11,
                Motorcycle => 15,
                Pedestrian | PedestrianGroup => 30,
                Cyclist | RiddenBicycle => 31,
                Motorcyclist | RiddenMotorcycle => 32,
                Cone => 99,
                Ego => 0,
            },
            Dataset::NuScenes => match self {
                Road => 24,
                Sidewalk | Curb => 26,
                Terrain => 27,
                Building | Fence | Pole | Sign => 28,
                Trunk | Foliage | Bush => 30,
                Car => 17,
                Truck => 23,
                Bus => 16,
                Trailer => 22,
                Construction => 18,
                Bicycle | Cyclist | RiddenBicycle => 14,
                Motorcycle | Motorcyclist | RiddenMotorcycle => 21,
                Pedestrian | PedestrianGroup => 2,
                Cone => 12,
                Barrier => 9,
                Ego => 31,
            },
            Dataset::SemanticPoss => match self {
                Road | Sidewalk | Curb => 22,
                Terrain | Foliage | Bush => 9,
                Trunk => 8,
                Building => 15,
                Fence | Barrier => 17,
                Pole => 13,
                Sign => 10,
                Car | Truck | Bus | Trailer | Construction => 7,
                Bicycle | RiddenBicycle | Motorcycle | RiddenMotorcycle => 21,
                Pedestrian => 4,
                PedestrianGroup => 5,
                Cyclist | Motorcyclist => 6,
                Cone => 16,
                Ego => 0,
            },
        }
    }
}
