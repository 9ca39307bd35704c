//! When a view was taken: an [`Epoch`] is a style's look for one vintage, jittered by the
//! seed, plus what changes between vintages (buildings not yet built or re-roofed, cars
//! parked), and the colour grading of its imaging chain.

use super::{Materials, Palettes, Season, Style, Tone, Vintage};
use crate::geom::V3;
use crate::rng::{hash_keys, unit_f64};
use crate::world::{Building, CarSlot, RoofStyle};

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
