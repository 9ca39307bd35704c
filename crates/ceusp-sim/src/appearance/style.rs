//! What a style sets: the types that make up the look of a whole dataset (materials,
//! roof and wall palettes, vegetation, tone curve, per-vintage sun and grading). The
//! styles themselves are in the presets.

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
/// cover, and per vintage ([`Vintage`](super::Vintage) order) the sun, season and
/// grading. Geometry stays the seed's; only the appearance changes.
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
