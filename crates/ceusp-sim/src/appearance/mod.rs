//! Appearance epochs (when a view was taken) and the materials of the scene.
//!
//! DenseUAV pairs each drone image with two satellite vintages (current and `_old`), and
//! the drone flew at yet another time. An [`Epoch`] fixes everything that differs between
//! such times: sun direction and colour (so shadow direction and length), season
//! (vegetation colour), which parking places hold which cars, which buildings exist or
//! were re-roofed, and the imaging chain's colour grading.
//!
//! A [`Style`] sets the look of a whole dataset (a "region"): material palettes, roof and
//! wall colours, tree cover, and per vintage the sun, season and grading. Style 0 is the
//! temperate city the generator always drew; the others (see [`Style::preset`]) give
//! other regions, so that one can be held out of training as a style-shift split.

use super::geom::V3;
use super::noise::{cell, fbm, frac, value2, wrap};
use super::rng::{hash_keys, unit_f64};
use super::world::{Building, CarSlot, Ground, PatchKind, RoadKind, RoofStyle, Tree, World};

/// Which of the three times a view belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Vintage {
    /// The current satellite vintage (`H80.tif`).
    Current = 0,
    /// The older satellite vintage (`H80_old.tif`).
    Old = 1,
    /// The drone campaign.
    Drone = 2,
}

impl Vintage {
    /// All vintages, in tile-cache order.
    pub const ALL: [Vintage; 3] = [Vintage::Current, Vintage::Old, Vintage::Drone];
}

/// Vegetation colours of a season.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Season {
    /// Lawn albedo.
    pub grass: [f32; 3],
    /// Deciduous crown albedo.
    pub leaves: [f32; 3],
    /// Second deciduous colour (mixed per tree by its tint).
    pub leaves_alt: [f32; 3],
}

/// Everything that depends on when a view was taken.
#[derive(Clone, Debug, PartialEq)]
pub struct Epoch {
    /// Which time this is.
    pub vintage: Vintage,
    /// Key of this epoch's random choices (cars, building changes).
    pub key: u64,
    /// Unit vector towards the sun (east, north, up).
    pub sun: V3,
    /// Direct sunlight colour and strength.
    pub sun_rgb: [f32; 3],
    /// Sky (ambient) light colour and strength.
    pub sky_rgb: [f32; 3],
    /// Vegetation.
    pub season: Season,
    /// Fraction of buildings not yet built (their sites are bare soil).
    pub unbuilt: f64,
    /// Fraction of buildings with a different roof colour.
    pub reroofed: f64,
    /// Scale on every parking place's occupancy probability.
    pub car_density: f32,
    /// Additive haze (atmosphere, sensor flare).
    pub haze: f32,
    /// Saturation scale.
    pub saturation: f32,
    /// Per-channel colour balance.
    pub balance: [f32; 3],
    /// Ground and paving materials.
    pub materials: Materials,
    /// Roof and wall palettes (`None`: the colours drawn with the world).
    pub buildings: Option<Palettes>,
    /// Colours of re-roofed buildings.
    pub reroof: [[f32; 3]; 4],
    /// Fraction of the world's trees that exist (1: all).
    pub tree_cover: f64,
    /// Tone curve of the grading.
    pub tone: Tone,
    /// Colour of the additive haze (per channel, times `haze`).
    pub haze_rgb: [f32; 3],
    /// Display colour (0–1) of the sky and of far haze in oblique views.
    pub far_rgb: [f32; 3],
}

fn sun_vector(azimuth_deg: f64, elevation_deg: f64) -> V3 {
    let (az, el) = (azimuth_deg.to_radians(), elevation_deg.to_radians());
    [az.sin() * el.cos(), az.cos() * el.cos(), el.sin()]
}

impl Epoch {
    /// The epoch of a vintage for a world seed in style 0 (sun angles jittered by the seed).
    pub fn new(vintage: Vintage, seed: u64) -> Epoch {
        Epoch::styled(vintage, seed, &Style::temperate())
    }

    /// The epoch of a vintage for a world seed in a style.
    pub fn styled(vintage: Vintage, seed: u64, style: &Style) -> Epoch {
        let key = hash_keys(seed, &[0xe70c, vintage as u64]);
        let j = |k: u64, span: f64| (unit_f64(hash_keys(key, &[k])) - 0.5) * span;
        let look = &style.looks[vintage as usize];
        // What changes between the vintages of any style: construction, re-roofing, cars.
        let (unbuilt, reroofed, car_density) = match vintage {
            Vintage::Current => (0.0, 0.0, 1.0),
            Vintage::Old => (0.06, 0.08, 0.8),
            Vintage::Drone => (0.0, 0.0, 1.1),
        };
        Epoch {
            vintage,
            key,
            sun: sun_vector(look.sun_az_deg + j(1, 30.0), look.sun_el_deg + j(2, 8.0)),
            sun_rgb: look.sun_rgb,
            sky_rgb: look.sky_rgb,
            season: look.season,
            unbuilt,
            reroofed,
            car_density,
            haze: look.haze,
            saturation: look.saturation,
            balance: look.balance,
            materials: style.materials,
            buildings: style.buildings,
            reroof: style.reroof,
            tree_cover: style.tree_cover,
            tone: style.tone,
            haze_rgb: style.haze_rgb,
            far_rgb: style.far_rgb,
        }
    }

    fn building_hash(&self, b: &Building, salt: u64) -> f64 {
        // Keyed by vintage only (not by the epoch key) so `unbuilt` fractions nest over time.
        unit_f64(hash_keys(b.group as u64, &[salt, self.vintage as u64]))
    }

    /// Whether a building stands in this epoch.
    #[inline]
    pub fn has_building(&self, b: &Building) -> bool {
        self.unbuilt == 0.0 || self.building_hash(b, 0xb11d) >= self.unbuilt
    }

    /// The roof colour of a building in this epoch.
    pub fn roof_rgb(&self, b: &Building) -> [f32; 3] {
        if self.reroofed > 0.0 && self.building_hash(b, 0x400f) < self.reroofed {
            let h = hash_keys(b.group as u64, &[0xc01]);
            self.reroof[(h % self.reroof.len() as u64) as usize]
        } else if let Some(p) = &self.buildings {
            let pal = match b.roof {
                RoofStyle::Flat | RoofStyle::Solar => p.flat,
                RoofStyle::Gable => p.tile,
                RoofStyle::Metal => p.metal,
            };
            palette_pick(pal, b.group, 0x4f0f)
        } else {
            b.roof_rgb
        }
    }

    /// The wall colour of a building in this epoch.
    #[inline]
    pub fn wall_rgb(&self, b: &Building) -> [f32; 3] {
        match &self.buildings {
            Some(p) => palette_pick(p.walls, b.group, 0x3a11),
            None => b.wall_rgb,
        }
    }

    /// Whether tree `index` of the world exists in this epoch's style.
    #[inline]
    pub fn has_tree(&self, index: u32) -> bool {
        self.tree_cover >= 1.0 || unit_f64(hash_keys(index as u64, &[0x7ee5])) < self.tree_cover
    }

    /// The car standing in a parking place in this epoch, as its colour, or `None`.
    #[inline]
    pub fn car(&self, slot: &CarSlot) -> Option<[f32; 3]> {
        let h = hash_keys(self.key, &[0xca5, slot.id as u64]);
        if unit_f64(h) >= (slot.occupancy * self.car_density) as f64 {
            return None;
        }
        const CARS: [[f32; 3]; 8] = [
            [0.85, 0.85, 0.86],
            [0.88, 0.88, 0.88],
            [0.08, 0.08, 0.09],
            [0.12, 0.12, 0.13],
            [0.62, 0.63, 0.65],
            [0.40, 0.41, 0.43],
            [0.60, 0.12, 0.10],
            [0.15, 0.25, 0.50],
        ];
        Some(CARS[((h >> 20) % CARS.len() as u64) as usize])
    }

    /// Maps linear radiance to display values with this epoch's grading.
    #[inline]
    pub fn grade(&self, c: [f32; 3]) -> [f32; 3] {
        let l = 0.3 * c[0] + 0.59 * c[1] + 0.11 * c[2];
        let mut o = [0.0f32; 3];
        for k in 0..3 {
            let sat = l + (c[k] - l) * self.saturation;
            let v = (sat * self.balance[k]).max(0.0);
            // A soft filmic shoulder and display gamma.
            let t = v / (1.0 + self.tone.shoulder * v);
            o[k] = (t.powf(1.0 / self.tone.gamma) * self.tone.gain + self.haze * self.haze_rgb[k])
                .min(1.0);
        }
        o
    }
}

/// Picks a colour of a palette per building group, with a small per-group jitter.
fn palette_pick(pal: &[[f32; 3]], group: u32, salt: u64) -> [f32; 3] {
    if pal.is_empty() {
        return [0.5; 3];
    }
    let h = hash_keys(group as u64, &[salt]);
    let c = pal[(h % pal.len() as u64) as usize];
    let k = 0.95 + 0.1 * unit_f64(h >> 11) as f32;
    c.map(|v| (v * k).min(1.0))
}

/// Albedos of the ground and paving materials.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Materials {
    /// Road asphalt.
    pub asphalt: [f32; 3],
    /// Parking-lot asphalt.
    pub parking: [f32; 3],
    /// White road paint.
    pub paint_white: [f32; 3],
    /// Yellow centre lines.
    pub paint_yellow: [f32; 3],
    /// River and pond water.
    pub water: [f32; 3],
    /// River banks.
    pub bank: [f32; 3],
    /// Pond rims.
    pub pond_rim: [f32; 3],
    /// Bare soil (fields, worn lawn).
    pub soil: [f32; 3],
    /// Construction sites (footprints of buildings not yet built).
    pub site: [f32; 3],
    /// Footpaths.
    pub path: [f32; 3],
    /// Sidewalk slabs.
    pub sidewalk: [f32; 3],
    /// Plaza paving.
    pub plaza: [f32; 3],
    /// Yards (concrete).
    pub yard: [f32; 3],
    /// Sports turf.
    pub turf: [f32; 3],
    /// Running-track surface.
    pub track: [f32; 3],
    /// Evergreen crowns.
    pub evergreen: [f32; 3],
}

/// Roof colours per roof type and wall colours, picked per building group.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Palettes {
    /// Flat and solar roofs.
    pub flat: &'static [[f32; 3]],
    /// Pitched tile roofs.
    pub tile: &'static [[f32; 3]],
    /// Metal roofs.
    pub metal: &'static [[f32; 3]],
    /// Walls.
    pub walls: &'static [[f32; 3]],
}

/// The tone curve of the grading: `v / (1 + shoulder·v)`, then `^(1/gamma) · gain`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Tone {
    /// Filmic shoulder.
    pub shoulder: f32,
    /// Display gamma.
    pub gamma: f32,
    /// Gain after the gamma.
    pub gain: f32,
}

/// What a style sets per vintage: sun, season and grading.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Look {
    /// Sun azimuth, degrees clockwise from north (jittered ±15° by the seed).
    pub sun_az_deg: f64,
    /// Sun elevation, degrees (jittered ±4° by the seed).
    pub sun_el_deg: f64,
    /// Direct sunlight colour and strength.
    pub sun_rgb: [f32; 3],
    /// Sky (ambient) light colour and strength.
    pub sky_rgb: [f32; 3],
    /// Vegetation.
    pub season: Season,
    /// Additive haze.
    pub haze: f32,
    /// Saturation scale.
    pub saturation: f32,
    /// Per-channel colour balance.
    pub balance: [f32; 3],
}

/// The look of a whole dataset (a region and its imagery): materials, buildings, tree
/// cover, and per vintage ([`Vintage`] order) the sun, season and grading. Geometry
/// stays the seed's; only the appearance changes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Style {
    /// Its number (`DatasetSpec::style`, `ceusp sim --style`).
    pub id: u8,
    /// A short name.
    pub name: &'static str,
    /// Ground materials.
    pub materials: Materials,
    /// Roof and wall palettes (`None`: the colours drawn with the world).
    pub buildings: Option<Palettes>,
    /// Colours of buildings re-roofed between the vintages.
    pub reroof: [[f32; 3]; 4],
    /// Fraction of the world's trees that exist.
    pub tree_cover: f64,
    /// Current, old and drone vintages.
    pub looks: [Look; 3],
    /// Tone curve.
    pub tone: Tone,
    /// Colour of the additive haze.
    pub haze_rgb: [f32; 3],
    /// Display colour of the sky and far haze in oblique views.
    pub far_rgb: [f32; 3],
}

const fn season(grass: [f32; 3], leaves: [f32; 3], leaves_alt: [f32; 3]) -> Season {
    Season {
        grass,
        leaves,
        leaves_alt,
    }
}

#[allow(clippy::too_many_arguments)]
const fn look(
    sun_az_deg: f64,
    sun_el_deg: f64,
    sun_rgb: [f32; 3],
    sky_rgb: [f32; 3],
    season: Season,
    haze: f32,
    saturation: f32,
    balance: [f32; 3],
) -> Look {
    Look {
        sun_az_deg,
        sun_el_deg,
        sun_rgb,
        sky_rgb,
        season,
        haze,
        saturation,
        balance,
    }
}

const TEMPERATE_REROOF: [[f32; 3]; 4] = [
    [0.62, 0.30, 0.24],
    [0.32, 0.45, 0.62],
    [0.80, 0.80, 0.78],
    [0.36, 0.36, 0.38],
];

const MED_FLAT: [[f32; 3]; 5] = [
    [0.82, 0.80, 0.74],
    [0.88, 0.86, 0.80],
    [0.70, 0.66, 0.58],
    [0.76, 0.68, 0.58],
    [0.62, 0.60, 0.56],
];
const MED_TILE: [[f32; 3]; 4] = [
    [0.70, 0.36, 0.22],
    [0.64, 0.32, 0.20],
    [0.76, 0.44, 0.28],
    [0.58, 0.30, 0.20],
];
const MED_METAL: [[f32; 3]; 2] = [[0.80, 0.80, 0.78], [0.66, 0.64, 0.60]];
const MED_WALLS: [[f32; 3]; 4] = [
    [0.92, 0.88, 0.78],
    [0.88, 0.80, 0.64],
    [0.95, 0.93, 0.88],
    [0.84, 0.70, 0.54],
];

const NORTH_FLAT: [[f32; 3]; 4] = [
    [0.50, 0.50, 0.50],
    [0.40, 0.40, 0.42],
    [0.58, 0.58, 0.58],
    [0.34, 0.35, 0.37],
];
const NORTH_TILE: [[f32; 3]; 4] = [
    [0.28, 0.28, 0.32],
    [0.40, 0.22, 0.18],
    [0.22, 0.22, 0.24],
    [0.36, 0.30, 0.26],
];
const NORTH_METAL: [[f32; 3]; 3] = [[0.30, 0.38, 0.32], [0.60, 0.62, 0.64], [0.42, 0.18, 0.16]];
const NORTH_WALLS: [[f32; 3]; 4] = [
    [0.60, 0.56, 0.50],
    [0.50, 0.34, 0.28],
    [0.70, 0.70, 0.68],
    [0.46, 0.48, 0.50],
];

const ARID_FLAT: [[f32; 3]; 5] = [
    [0.86, 0.78, 0.64],
    [0.80, 0.72, 0.58],
    [0.90, 0.86, 0.78],
    [0.74, 0.64, 0.50],
    [0.68, 0.60, 0.50],
];
const ARID_TILE: [[f32; 3]; 2] = [[0.74, 0.56, 0.40], [0.80, 0.66, 0.48]];
const ARID_METAL: [[f32; 3]; 2] = [[0.72, 0.70, 0.66], [0.62, 0.58, 0.52]];
const ARID_WALLS: [[f32; 3]; 4] = [
    [0.86, 0.76, 0.60],
    [0.80, 0.68, 0.52],
    [0.90, 0.84, 0.72],
    [0.74, 0.62, 0.48],
];

const STYLES: [Style; 4] = [
    // 0: the temperate city (summer / autumn / spring), as the generator always drew it.
    Style {
        id: 0,
        name: "temperate",
        materials: Materials {
            asphalt: [0.27, 0.27, 0.28],
            parking: [0.31, 0.31, 0.32],
            paint_white: [0.85, 0.85, 0.82],
            paint_yellow: [0.85, 0.70, 0.25],
            water: [0.14, 0.24, 0.26],
            bank: [0.42, 0.40, 0.33],
            pond_rim: [0.50, 0.47, 0.40],
            soil: [0.55, 0.46, 0.36],
            site: [0.56, 0.47, 0.37],
            path: [0.68, 0.64, 0.56],
            sidewalk: [0.63, 0.61, 0.57],
            plaza: [0.70, 0.66, 0.60],
            yard: [0.58, 0.58, 0.56],
            turf: [0.27, 0.50, 0.22],
            track: [0.62, 0.27, 0.21],
            evergreen: [0.13, 0.25, 0.12],
        },
        buildings: None,
        reroof: TEMPERATE_REROOF,
        tree_cover: 1.0,
        looks: [
            look(
                155.0,
                60.0,
                [0.92, 0.90, 0.84],
                [0.34, 0.37, 0.43],
                season([0.30, 0.42, 0.19], [0.17, 0.29, 0.11], [0.23, 0.34, 0.14]),
                0.02,
                1.0,
                [1.0, 1.0, 1.0],
            ),
            look(
                215.0,
                36.0,
                [0.95, 0.86, 0.72],
                [0.32, 0.33, 0.38],
                season([0.45, 0.43, 0.27], [0.42, 0.33, 0.15], [0.30, 0.30, 0.15]),
                0.07,
                0.8,
                [1.04, 1.0, 0.93],
            ),
            look(
                115.0,
                47.0,
                [1.0, 0.97, 0.90],
                [0.36, 0.40, 0.48],
                season([0.36, 0.50, 0.21], [0.24, 0.38, 0.14], [0.33, 0.44, 0.16]),
                0.0,
                1.08,
                [0.98, 1.0, 1.03],
            ),
        ],
        tone: Tone {
            shoulder: 0.35,
            gamma: 1.8,
            gain: 1.12,
        },
        haze_rgb: [1.0, 1.0, 1.0],
        far_rgb: [0.74, 0.80, 0.88],
    },
    // 1: a Mediterranean town in a dry summer: high sun, terracotta roofs, pale paving,
    // yellowed lawns and olive-green crowns, crisp warm imagery.
    Style {
        id: 1,
        name: "mediterranean",
        materials: Materials {
            asphalt: [0.36, 0.35, 0.34],
            parking: [0.40, 0.39, 0.37],
            paint_white: [0.88, 0.87, 0.84],
            paint_yellow: [0.88, 0.78, 0.35],
            water: [0.10, 0.26, 0.34],
            bank: [0.66, 0.60, 0.48],
            pond_rim: [0.70, 0.64, 0.52],
            soil: [0.68, 0.55, 0.40],
            site: [0.70, 0.58, 0.44],
            path: [0.80, 0.72, 0.58],
            sidewalk: [0.74, 0.70, 0.62],
            plaza: [0.82, 0.76, 0.66],
            yard: [0.70, 0.67, 0.60],
            turf: [0.30, 0.48, 0.20],
            track: [0.66, 0.32, 0.22],
            evergreen: [0.20, 0.28, 0.14],
        },
        buildings: Some(Palettes {
            flat: &MED_FLAT,
            tile: &MED_TILE,
            metal: &MED_METAL,
            walls: &MED_WALLS,
        }),
        reroof: [
            [0.72, 0.38, 0.24],
            [0.90, 0.88, 0.84],
            [0.60, 0.58, 0.54],
            [0.66, 0.34, 0.22],
        ],
        tree_cover: 0.8,
        looks: [
            look(
                165.0,
                70.0,
                [1.0, 0.95, 0.84],
                [0.30, 0.34, 0.42],
                season([0.52, 0.48, 0.28], [0.24, 0.30, 0.14], [0.30, 0.34, 0.16]),
                0.02,
                1.05,
                [1.02, 1.0, 0.96],
            ),
            look(
                230.0,
                50.0,
                [1.0, 0.88, 0.72],
                [0.30, 0.31, 0.34],
                season([0.58, 0.50, 0.30], [0.30, 0.32, 0.16], [0.36, 0.34, 0.18]),
                0.06,
                0.85,
                [1.05, 1.0, 0.92],
            ),
            look(
                120.0,
                55.0,
                [1.0, 0.97, 0.88],
                [0.33, 0.37, 0.46],
                season([0.48, 0.47, 0.26], [0.26, 0.33, 0.15], [0.32, 0.38, 0.17]),
                0.0,
                1.1,
                [1.0, 1.0, 1.0],
            ),
        ],
        tone: Tone {
            shoulder: 0.30,
            gamma: 1.9,
            gain: 1.10,
        },
        haze_rgb: [1.0, 0.97, 0.90],
        far_rgb: [0.80, 0.84, 0.90],
    },
    // 2: a northern town in a snow-free winter: low sun and long shadows, dormant brown
    // lawns, bare deciduous crowns, dark wet asphalt, slate roofs, cool flat imagery.
    Style {
        id: 2,
        name: "northern-winter",
        materials: Materials {
            asphalt: [0.20, 0.20, 0.22],
            parking: [0.23, 0.23, 0.25],
            paint_white: [0.78, 0.78, 0.78],
            paint_yellow: [0.78, 0.66, 0.28],
            water: [0.10, 0.14, 0.17],
            bank: [0.36, 0.33, 0.28],
            pond_rim: [0.42, 0.40, 0.36],
            soil: [0.40, 0.33, 0.26],
            site: [0.44, 0.37, 0.30],
            path: [0.52, 0.49, 0.43],
            sidewalk: [0.52, 0.52, 0.52],
            plaza: [0.56, 0.55, 0.53],
            yard: [0.48, 0.48, 0.48],
            turf: [0.22, 0.36, 0.18],
            track: [0.50, 0.24, 0.20],
            evergreen: [0.08, 0.16, 0.10],
        },
        buildings: Some(Palettes {
            flat: &NORTH_FLAT,
            tile: &NORTH_TILE,
            metal: &NORTH_METAL,
            walls: &NORTH_WALLS,
        }),
        reroof: [
            [0.24, 0.24, 0.27],
            [0.46, 0.26, 0.20],
            [0.62, 0.62, 0.62],
            [0.32, 0.40, 0.34],
        ],
        tree_cover: 1.0,
        looks: [
            look(
                175.0,
                20.0,
                [0.90, 0.86, 0.80],
                [0.34, 0.38, 0.46],
                season([0.38, 0.35, 0.22], [0.30, 0.26, 0.22], [0.34, 0.30, 0.25]),
                0.04,
                0.85,
                [0.97, 1.0, 1.05],
            ),
            look(
                200.0,
                14.0,
                [0.92, 0.80, 0.66],
                [0.30, 0.32, 0.38],
                season([0.44, 0.38, 0.24], [0.40, 0.28, 0.16], [0.34, 0.26, 0.18]),
                0.08,
                0.75,
                [1.0, 1.0, 1.02],
            ),
            look(
                150.0,
                18.0,
                [0.88, 0.88, 0.86],
                [0.36, 0.40, 0.50],
                season([0.36, 0.36, 0.22], [0.28, 0.25, 0.22], [0.32, 0.29, 0.25]),
                0.03,
                0.9,
                [0.96, 1.0, 1.06],
            ),
        ],
        tone: Tone {
            shoulder: 0.35,
            gamma: 1.8,
            gain: 1.25,
        },
        haze_rgb: [0.92, 0.96, 1.05],
        far_rgb: [0.70, 0.74, 0.80],
    },
    // 3 (the held-out style): an arid, sandy town: sand-toned soil, dusty roads, flat
    // beige roofs, sparse dry vegetation, a low orange sun, and a strong dusty haze
    // with a warm colour cast.
    Style {
        id: 3,
        name: "arid",
        materials: Materials {
            asphalt: [0.44, 0.40, 0.35],
            parking: [0.48, 0.44, 0.38],
            paint_white: [0.80, 0.76, 0.68],
            paint_yellow: [0.84, 0.70, 0.40],
            water: [0.16, 0.30, 0.28],
            bank: [0.72, 0.62, 0.46],
            pond_rim: [0.76, 0.66, 0.50],
            soil: [0.80, 0.66, 0.46],
            site: [0.82, 0.70, 0.52],
            path: [0.84, 0.74, 0.56],
            sidewalk: [0.76, 0.68, 0.56],
            plaza: [0.84, 0.76, 0.62],
            yard: [0.78, 0.70, 0.58],
            turf: [0.46, 0.48, 0.28],
            track: [0.70, 0.44, 0.30],
            evergreen: [0.26, 0.30, 0.18],
        },
        buildings: Some(Palettes {
            flat: &ARID_FLAT,
            tile: &ARID_TILE,
            metal: &ARID_METAL,
            walls: &ARID_WALLS,
        }),
        reroof: [
            [0.92, 0.88, 0.80],
            [0.70, 0.60, 0.48],
            [0.60, 0.62, 0.64],
            [0.78, 0.62, 0.44],
        ],
        tree_cover: 0.35,
        looks: [
            look(
                250.0,
                24.0,
                [1.0, 0.80, 0.58],
                [0.36, 0.32, 0.28],
                season([0.58, 0.52, 0.32], [0.30, 0.32, 0.18], [0.36, 0.36, 0.20]),
                0.10,
                0.8,
                [1.08, 1.0, 0.86],
            ),
            look(
                105.0,
                20.0,
                [1.0, 0.84, 0.64],
                [0.34, 0.31, 0.28],
                season([0.62, 0.54, 0.34], [0.34, 0.33, 0.19], [0.38, 0.35, 0.20]),
                0.16,
                0.65,
                [1.10, 1.0, 0.84],
            ),
            look(
                280.0,
                18.0,
                [1.0, 0.76, 0.52],
                [0.38, 0.33, 0.28],
                season([0.56, 0.50, 0.30], [0.30, 0.33, 0.18], [0.35, 0.37, 0.20]),
                0.12,
                0.85,
                [1.06, 1.0, 0.88],
            ),
        ],
        tone: Tone {
            shoulder: 0.45,
            gamma: 1.7,
            gain: 1.05,
        },
        haze_rgb: [1.0, 0.82, 0.58],
        far_rgb: [0.86, 0.74, 0.56],
    },
];

impl Style {
    /// How many styles [`Style::preset`] knows (`0..COUNT`).
    pub const COUNT: u8 = STYLES.len() as u8;

    /// The style with number `n`, or `None` if there is none:
    /// 0 temperate (the original look), 1 Mediterranean dry summer, 2 northern
    /// snow-free winter, 3 arid sandy town with a low sun and dusty haze (the one meant
    /// to be held out of training).
    pub fn preset(n: u8) -> Option<Style> {
        STYLES.get(n as usize).copied()
    }

    /// Style 0.
    pub fn temperate() -> Style {
        STYLES[0]
    }
}

/// Mixes two colours.
#[inline]
pub fn lerp3(a: [f32; 3], b: [f32; 3], t: f32) -> [f32; 3] {
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

#[inline]
fn scale3(a: [f32; 3], k: f32) -> [f32; 3] {
    [a[0] * k, a[1] * k, a[2] * k]
}

fn asphalt(seed: u64, x: f64, y: f64, base: [f32; 3]) -> [f32; 3] {
    let n = fbm(seed ^ 0xa5, x, y, 6.0, 3) - 0.5;
    let g = cell(seed ^ 0xa6, x * 4.0, y * 4.0) - 0.5;
    let repair = (value2(seed ^ 0xa7, x / 14.0, y / 14.0) > 0.78) as u8 as f32;
    scale3(base, 1.0 + 0.16 * n + 0.06 * g - 0.12 * repair)
}

fn grass(seed: u64, epoch: &Epoch, x: f64, y: f64) -> [f32; 3] {
    let season = &epoch.season;
    let n = fbm(seed ^ 0x61, x, y, 9.0, 3);
    let fine = cell(seed ^ 0x62, x * 3.0, y * 3.0) - 0.5;
    let worn = ((value2(seed ^ 0x63, x / 25.0, y / 25.0) - 0.7).max(0.0) * 2.5).min(1.0);
    let g = scale3(season.grass, 0.82 + 0.36 * n + 0.06 * fine);
    lerp3(g, epoch.materials.soil, worn * 0.6)
}

/// Ground albedo at a point.
pub fn ground_albedo(world: &World, epoch: &Epoch, g: Ground, x: f64, y: f64) -> [f32; 3] {
    let seed = world.config.seed;
    let m = &epoch.materials;
    match g {
        Ground::River(bank) => {
            if bank < 1.5 {
                return lerp3(m.bank, m.water, (bank / 1.5) as f32);
            }
            let n = fbm(seed ^ 0x3a, x, y, 20.0, 2);
            scale3(m.water, 0.85 + 0.3 * n)
        }
        Ground::Road {
            road,
            across,
            along,
            junction,
        } => {
            let r = &world.roads[road as usize];
            if r.kind == RoadKind::Path {
                return scale3(m.path, 0.92 + 0.16 * fbm(seed ^ 0x9a, x, y, 3.0, 2));
            }
            let base = asphalt(seed, x, y, m.asphalt);
            if junction {
                return base;
            }
            let a = across.abs();
            let edge = r.half_w - 0.6;
            let paint = match r.kind {
                RoadKind::Major => {
                    if (0.15..0.45).contains(&a) {
                        Some(m.paint_yellow)
                    } else if ((a - r.half_w / 2.0).abs() < 0.12 && wrap(along, 9.0) < 3.0)
                        || (a - edge).abs() < 0.12
                    {
                        // Dashed lane lines and solid edge lines.
                        Some(m.paint_white)
                    } else {
                        None
                    }
                }
                RoadKind::Minor | RoadKind::Curve => {
                    if (a < 0.12 && wrap(along, 6.0) < 3.0) || (a - edge).abs() < 0.1 {
                        Some(m.paint_white)
                    } else {
                        None
                    }
                }
                _ => None,
            };
            match paint {
                // Paint wears: blend with the asphalt by a noise.
                Some(p) => lerp3(base, p, 0.55 + 0.4 * value2(seed ^ 0x77, x / 3.0, y / 3.0)),
                None => base,
            }
        }
        Ground::Sidewalk => {
            let joint = (wrap(x, 1.0) < 0.06) || (wrap(y, 1.0) < 0.06);
            let n = fbm(seed ^ 0x5d, x, y, 8.0, 2);
            scale3(
                m.sidewalk,
                (0.9 + 0.15 * n) * if joint { 0.92 } else { 1.0 },
            )
        }
        Ground::Verge => grass(seed, epoch, x, y),
        Ground::Patch { patch, u, v } => {
            let p = &world.patches[patch as usize];
            let r = *p.shape.rect();
            let pseed = seed ^ (p.id as u64).wrapping_mul(0x9e37_79b9);
            match p.kind {
                PatchKind::Lawn => grass(seed, epoch, x, y),
                PatchKind::Plaza => {
                    let big = ((wrap(u, 6.0) < 3.0) ^ (wrap(v, 6.0) < 3.0)) as u8 as f32;
                    let joint = wrap(u, 1.5) < 0.06 || wrap(v, 1.5) < 0.06;
                    let n = fbm(pseed, x, y, 10.0, 2);
                    scale3(
                        m.plaza,
                        (0.9 + 0.04 * big + 0.14 * n) * if joint { 0.95 } else { 1.0 },
                    )
                }
                PatchKind::Parking => {
                    let base = asphalt(seed, x, y, m.parking);
                    if r.hv > 6.0 {
                        let vv = v + r.hv - 1.0;
                        let in_rows = vv >= 0.0 && wrap(vv, 16.5) < 10.0;
                        let line = wrap(u + r.hu - 1.0, 2.5) < 0.12;
                        if in_rows && line && vv < 2.0 * r.hv - 2.0 {
                            return lerp3(base, m.paint_white, 0.7);
                        }
                    }
                    base
                }
                PatchKind::Pitch => {
                    let stripe = super::noise::ifloor(u / 5.0).rem_euclid(2) as f32;
                    let turf = scale3(m.turf, 0.94 + 0.08 * stripe);
                    let (au, av) = (u.abs(), v.abs());
                    let (bu, bv) = (r.hu - 1.5, r.hv - 1.5);
                    let on = |d: f64| d.abs() < 0.12;
                    let circle = on((u * u + v * v).sqrt() - 9.15);
                    let boxes = (on(au - (bu - 16.5)) && av < 20.0)
                        || (on(av - 20.0) && au > bu - 16.5 && au < bu);
                    let line =
                        (on(au - bu) && av <= bv) || (on(av - bv) && au <= bu) || on(u) && av <= bv;
                    if line || circle || boxes {
                        m.paint_white
                    } else {
                        turf
                    }
                }
                PatchKind::Track => {
                    let cu = (r.hu - r.hv).max(0.0);
                    let du = (u.abs() - cu).max(0.0);
                    let d = r.hv - (du * du + v * v).sqrt();
                    if d < 9.8 {
                        let lane = frac(d / 1.22);
                        let red = scale3(m.track, 0.95 + 0.1 * fbm(pseed, x, y, 4.0, 2));
                        if lane < 0.08 && d > 0.4 {
                            lerp3(red, m.paint_white, 0.8)
                        } else {
                            red
                        }
                    } else {
                        grass(seed, epoch, x, y)
                    }
                }
                PatchKind::Court => {
                    let colours = [[0.25, 0.45, 0.33], [0.22, 0.36, 0.55], [0.58, 0.33, 0.25]];
                    let c = colours[(p.id % 3) as usize];
                    let (au, av) = (u.abs(), v.abs());
                    let on = |d: f64| d.abs() < 0.1;
                    let line = (on(au - (r.hu - 3.0)) && av <= r.hv - 2.0)
                        || (on(av - (r.hv - 2.0)) && au <= r.hu - 3.0)
                        || (on(u) && av <= r.hv - 2.0)
                        || (on(av - (r.hv - 3.5)) && au <= r.hu - 3.0);
                    if line {
                        m.paint_white
                    } else {
                        c
                    }
                }
                PatchKind::Pond => {
                    let rr = ((u / r.hu).powi(2) + (v / r.hv).powi(2)).sqrt();
                    if rr > 0.96 {
                        m.pond_rim
                    } else {
                        let n = fbm(pseed, x, y, 15.0, 2);
                        scale3(m.water, 0.8 + 0.25 * n + 0.15 * rr as f32)
                    }
                }
                PatchKind::Soil => scale3(m.soil, 0.85 + 0.3 * fbm(pseed, x, y, 5.0, 3)),
                PatchKind::Yard => {
                    let joint = wrap(u, 5.0) < 0.08 || wrap(v, 5.0) < 0.08;
                    let n = fbm(pseed, x, y, 7.0, 3);
                    scale3(m.yard, (0.86 + 0.2 * n) * if joint { 0.9 } else { 1.0 })
                }
            }
        }
    }
}

/// Roof albedo and surface normal at a point of a building's roof.
pub fn roof(world: &World, epoch: &Epoch, b: &Building, x: f64, y: f64) -> ([f32; 3], V3) {
    let seed = world.config.seed ^ (b.group as u64).wrapping_mul(0x2545_f491);
    let base = epoch.roof_rgb(b);
    let r = &b.footprint;
    let (u, v) = r.local(x, y);
    let up = [0.0, 0.0, 1.0];
    let edge = (r.hu - u.abs()).min(r.hv - v.abs());
    match b.roof {
        RoofStyle::Flat | RoofStyle::Solar => {
            if edge < 0.5 {
                return (scale3(base, 1.15), up);
            }
            if b.roof == RoofStyle::Solar && edge > 1.5 {
                let row = wrap(v + r.hv, 3.2);
                let col = wrap(u + r.hu, 1.05);
                if row < 2.0 && col > 0.06 {
                    let n = value2(seed, u / 4.0, v / 4.0);
                    return ([0.10 + 0.05 * n, 0.13 + 0.05 * n, 0.24 + 0.06 * n], up);
                }
            }
            // Rooftop equipment on a 5 m lattice.
            let (cu, cv) = (
                super::noise::ifloor(u / 5.0) as f64,
                super::noise::ifloor(v / 5.0) as f64,
            );
            let h = hash_keys(seed, &[cu as i64 as u64, cv as i64 as u64]);
            if edge > 2.0 && unit_f64(h) < 0.1 {
                let (lu, lv) = (u - cu * 5.0, v - cv * 5.0);
                if (1.2..3.6).contains(&lu) && (1.2..3.4).contains(&lv) {
                    let k = if lu < 1.6 || lv < 1.6 { 0.55 } else { 1.25 };
                    return (scale3([0.70, 0.70, 0.70], k), up);
                }
            }
            let n = fbm(seed, x, y, 4.0, 3);
            (scale3(base, 0.88 + 0.2 * n), up)
        }
        RoofStyle::Gable => {
            // Ridge along the long axis; each half tilted 30° away from it.
            let (long_u, across) = if r.hu >= r.hv { (true, v) } else { (false, u) };
            let s = if across >= 0.0 { 1.0 } else { -1.0 };
            let (t, c) = (0.5f64, 0.866f64);
            let nl = if long_u { [0.0, s * t] } else { [s * t, 0.0] };
            let n = [
                nl[0] * r.cos - nl[1] * r.sin,
                nl[0] * r.sin + nl[1] * r.cos,
                c,
            ];
            let ridge = across.abs() < 0.25;
            let rows = frac(across.abs() / 0.4) < 0.15;
            let k = 0.9 + 0.15 * fbm(seed, x, y, 3.0, 2) - if rows { 0.06 } else { 0.0 };
            let col = if ridge {
                scale3(base, 0.7)
            } else {
                scale3(base, k)
            };
            (col, n)
        }
        RoofStyle::Metal => {
            let (along, across) = if r.hu >= r.hv { (u, v) } else { (v, u) };
            let rib = frac(across / 0.9).abs();
            let k = if rib < 0.2 { 1.1 } else { 0.95 };
            let skylight = wrap(along, 12.0) < 1.2 && edge > 1.0;
            let col = if skylight {
                [0.75, 0.78, 0.80]
            } else {
                scale3(base, k)
            };
            (col, up)
        }
    }
}

/// Crown albedo of a tree at a point.
pub fn tree_albedo(world: &World, epoch: &Epoch, t: &Tree, x: f64, y: f64) -> [f32; 3] {
    let base = if t.evergreen {
        epoch.materials.evergreen
    } else {
        lerp3(epoch.season.leaves, epoch.season.leaves_alt, t.tint)
    };
    let n = fbm(world.config.seed ^ 0x7ee, x, y, 1.2, 2);
    scale3(base, 0.7 + 0.6 * n)
}

/// Albedo of a car body at local `(u, v)` (long axis `u`).
pub fn car_albedo(colour: [f32; 3], u: f64, hu: f64) -> [f32; 3] {
    let t = u / hu;
    if (0.15..0.4).contains(&t) || (-0.75..-0.55).contains(&t) {
        [0.07, 0.08, 0.10] // windscreens
    } else {
        colour
    }
}

/// Facade albedo at a position along a wall (metres) and height.
pub fn facade_albedo(epoch: &Epoch, b: &Building, along: f64, z: f64) -> [f32; 3] {
    let fz = frac(z / b.floor_h);
    let fa = frac(along / 3.2);
    let window =
        z > 1.0 && (0.3..0.8).contains(&fz) && (0.2..0.8).contains(&fa) && z < b.height - 0.8;
    if window {
        [0.16, 0.20, 0.26]
    } else {
        epoch.wall_rgb(b)
    }
}
