//! The styles [`Style::preset`] knows: temperate (style 0, the original look),
//! Mediterranean, northern winter and arid (the held-out one), as constant tables.

use super::{Look, Materials, Palettes, Season, Style, Tone};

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
