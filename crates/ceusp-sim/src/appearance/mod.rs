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
//!
//! Split by concept: the vintages (here), the epoch of a view ([`Epoch`]), what a style
//! sets ([`Style`]) and the preset styles, and the albedos of the scene's surfaces
//! ([`ground_albedo`] and the others).

mod albedo;
mod epoch;
mod presets;
mod style;

pub use albedo::{car_albedo, facade_albedo, ground_albedo, lerp3, roof, tree_albedo};
pub use epoch::Epoch;
pub use style::{Look, Materials, Palettes, Season, Style, Tone};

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
