//! Where the views are taken: the locations on serpentine north–south flight lines,
//! training lines in the west and test lines in the east with a gap between them (see the
//! [module](super) documentation). Deterministic: no randomness.

use super::DatasetSpec;
use crate::SimError;

/// Which split a location belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Split {
    /// `train/…`.
    Train,
    /// `test/…`.
    Test,
}

/// One sampled location.
#[derive(Clone, Debug, PartialEq)]
pub struct Location {
    /// Running index (also the id's number).
    pub index: usize,
    /// Zero-padded id (`000000`).
    pub id: String,
    /// Split.
    pub split: Split,
    /// Flight line it belongs to.
    pub line: usize,
    /// Metres east.
    pub x: f64,
    /// Metres north.
    pub y: f64,
    /// Direction of travel on its line, degrees clockwise from north (0 or 180).
    pub heading_deg: f64,
}

/// Places the locations on flight lines (deterministic, no randomness).
pub fn plan_locations(spec: &DatasetSpec) -> Result<Vec<Location>, SimError> {
    spec.validate()?;
    let (x0, y0) = (spec.margin_m, spec.margin_m);
    let side = spec.area_m - 2.0 * spec.margin_m;
    let mut spacing = side;
    let (per_line, train_lines) = loop {
        let per_line = (side / spacing).floor() as usize + 1;
        let tl = spec.train.div_ceil(per_line);
        let el = spec.test.div_ceil(per_line);
        let width = if tl > 0 {
            (tl + el).saturating_sub(2) as f64 * spacing + spec.split_gap_m
        } else {
            el.saturating_sub(1) as f64 * spacing
        };
        if width <= side {
            break (per_line, tl);
        }
        spacing *= 0.99;
        if spacing < 2.0 {
            return Err(SimError::InvalidSpec(format!(
                "{} + {} locations do not fit a {:.0} m survey area",
                spec.train, spec.test, side
            )));
        }
    };
    let mut out = Vec::with_capacity(spec.train + spec.test);
    let mut push = |split: Split, count: usize, first_line: usize, x_start: f64| {
        for k in 0..count {
            let (line_in, i) = (k / per_line, k % per_line);
            let line = first_line + line_in;
            let along = if line.is_multiple_of(2) {
                i
            } else {
                per_line - 1 - i
            };
            let index = out.len();
            out.push(Location {
                index,
                id: format!("{index:06}"),
                split,
                line,
                x: x_start + line_in as f64 * spacing,
                y: y0 + along as f64 * spacing,
                heading_deg: if line.is_multiple_of(2) { 0.0 } else { 180.0 },
            });
        }
    };
    push(Split::Train, spec.train, 0, x0);
    let test_x = x0
        + if train_lines > 0 {
            (train_lines - 1) as f64 * spacing + spec.split_gap_m
        } else {
            0.0
        };
    push(Split::Test, spec.test, train_lines, test_x);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::layout::Preset;

    #[test]
    fn default_plan_fits_and_separates_splits() {
        let spec = DatasetSpec::preset(Preset::Default, 1);
        let locs = plan_locations(&spec).unwrap();
        assert_eq!(locs.len(), 2800);
        let max_train_x = locs
            .iter()
            .filter(|l| l.split == Split::Train)
            .map(|l| l.x)
            .fold(f64::MIN, f64::max);
        let min_test_x = locs
            .iter()
            .filter(|l| l.split == Split::Test)
            .map(|l| l.x)
            .fold(f64::MAX, f64::min);
        assert!(
            min_test_x - max_train_x >= spec.split_gap_m,
            "{max_train_x} {min_test_x}"
        );
        for l in &locs {
            assert!(
                l.x >= spec.margin_m - 1e-9 && l.x <= spec.area_m - spec.margin_m + 1e-9,
                "{l:?}"
            );
            assert!(
                l.y >= spec.margin_m - 1e-9 && l.y <= spec.area_m - spec.margin_m + 1e-9,
                "{l:?}"
            );
        }
        // Dense sampling: neighbours much closer than a footprint (128 m at 80 m).
        let d = (locs[1].y - locs[0].y).abs();
        assert!(d > 5.0 && d < 40.0, "{d}");
    }
}
