//! DenseUAV's GPS files: one line per image, `<path> E<lon> N<lat> <height>`.
//!
//! DenseUAV's evaluation reads column 1 as longitude and column 2 as latitude and keys
//! them by the image's folder id (`path.split("/")[-2]`), the last line of an id winning;
//! [`GpsTable`] does the same. `W`/`S` prefixes are accepted as negative values; the
//! writer always writes `E`/`N` with signed numbers, which DenseUAV's Python also parses.

use std::collections::HashMap;
use std::io::Write;
use std::path::{Path, PathBuf};

use super::DatasetError;
use ceusp_edge::geo::GeoPoint;

/// One line of a GPS file.
#[derive(Clone, Debug, PartialEq)]
pub struct GpsEntry {
    /// The image path as written (relative to the dataset root, `/`-separated).
    pub path: String,
    /// The position.
    pub position: GeoPoint,
    /// Flight height, metres.
    pub height_m: f64,
}

impl GpsEntry {
    /// The location id: the name of the folder holding the image.
    pub fn id(&self) -> &str {
        let mut parts = self.path.rsplit(['/', '\\']);
        parts.next();
        parts.next().unwrap_or("")
    }

    /// The line in DenseUAV's format (no newline).
    pub fn to_line(&self) -> String {
        format!(
            "{} E{:.7} N{:.7} {:.2}",
            self.path,
            self.position.lon_deg(),
            self.position.lat_deg(),
            self.height_m
        )
    }
}

fn coord(field: &str, pos: char, neg: char) -> Option<f64> {
    let mut chars = field.chars();
    let sign = match chars.next()? {
        c if c.eq_ignore_ascii_case(&pos) => 1.0,
        c if c.eq_ignore_ascii_case(&neg) => -1.0,
        _ => return None,
    };
    let v: f64 = chars.as_str().parse().ok()?;
    v.is_finite().then_some(sign * v)
}

/// Parses one line; `Err` holds the reason.
pub fn parse_line(line: &str) -> Result<GpsEntry, String> {
    let fields: Vec<&str> = line.split_whitespace().collect();
    if fields.len() != 4 {
        return Err(format!(
            "expected 4 fields `<path> E<lon> N<lat> <height>`, found {}",
            fields.len()
        ));
    }
    let lon =
        coord(fields[1], 'E', 'W').ok_or_else(|| format!("bad longitude field `{}`", fields[1]))?;
    let lat =
        coord(fields[2], 'N', 'S').ok_or_else(|| format!("bad latitude field `{}`", fields[2]))?;
    let height_m: f64 = fields[3]
        .parse()
        .ok()
        .filter(|h: &f64| h.is_finite())
        .ok_or_else(|| format!("bad height `{}`", fields[3]))?;
    let position = GeoPoint::from_degrees(lat, lon).map_err(|e| e.to_string())?;
    let entry = GpsEntry {
        path: fields[0].to_owned(),
        position,
        height_m,
    };
    if entry.id().is_empty() {
        return Err(format!("path `{}` has no location folder", fields[0]));
    }
    Ok(entry)
}

/// The parsed contents of one GPS file.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct GpsTable {
    /// Entries in file order.
    pub entries: Vec<GpsEntry>,
    by_id: HashMap<String, usize>,
}

impl GpsTable {
    /// A table from entries (the last entry of an id wins, as in DenseUAV's evaluation).
    pub fn from_entries(entries: Vec<GpsEntry>) -> Self {
        let by_id = entries
            .iter()
            .enumerate()
            .map(|(i, e)| (e.id().to_owned(), i))
            .collect();
        GpsTable { entries, by_id }
    }

    /// Parses a file's text; `path` is only used in error messages.
    pub fn parse(text: &str, path: &Path) -> Result<Self, DatasetError> {
        let mut entries = Vec::new();
        for (i, line) in text.lines().enumerate() {
            if line.trim().is_empty() {
                continue;
            }
            entries.push(
                parse_line(line).map_err(|reason| DatasetError::MalformedGps {
                    path: path.to_path_buf(),
                    line: i + 1,
                    reason,
                })?,
            );
        }
        Ok(Self::from_entries(entries))
    }

    /// Reads and parses a file.
    pub fn read(path: &Path) -> Result<Self, DatasetError> {
        if !path.is_file() {
            return Err(DatasetError::MissingFile(path.to_path_buf()));
        }
        let text = std::fs::read_to_string(path).map_err(|source| DatasetError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::parse(&text, path)
    }

    /// The position of a location id.
    pub fn position(&self, id: &str) -> Option<GeoPoint> {
        self.by_id.get(id).map(|&i| self.entries[i].position)
    }

    /// Number of distinct location ids.
    pub fn ids(&self) -> usize {
        self.by_id.len()
    }

    /// Writes the table in DenseUAV's format.
    pub fn write(&self, path: &Path) -> Result<(), DatasetError> {
        write_entries(path, &self.entries)
    }
}

/// Writes entries to a GPS file (creating or truncating it).
pub fn write_entries(path: &Path, entries: &[GpsEntry]) -> Result<(), DatasetError> {
    let io = |source| DatasetError::Io {
        path: PathBuf::from(path),
        source,
    };
    let mut w = std::io::BufWriter::new(std::fs::File::create(path).map_err(io)?);
    for e in entries {
        writeln!(w, "{}", e.to_line()).map_err(io)?;
    }
    w.flush().map_err(io)
}

#[cfg(test)]
mod tests {
    use super::*;
    use ceusp_edge::ErrorKind;

    #[test]
    fn parses_denseuav_lines_and_keys_by_folder() {
        let text = "train/drone/000001/H80.JPG E120.3873000 N30.3251000 80.00\n\
                    train/drone/000001/H90.JPG E120.3873000 N30.3251000 90.00\n\
                    test/query_drone/002256/H100.JPG W73.5 S12.25 100\n";
        let t = GpsTable::parse(text, Path::new("x.txt")).unwrap();
        assert_eq!(t.entries.len(), 3);
        assert_eq!(t.ids(), 2);
        let p = t.position("000001").unwrap();
        assert_eq!((p.lat_e7(), p.lon_e7()), (303_251_000, 1_203_873_000));
        let q = t.position("002256").unwrap();
        assert_eq!((q.lat_deg(), q.lon_deg()), (-12.25, -73.5));
        // Round trip through the writer's format.
        let back = parse_line(&t.entries[0].to_line()).unwrap();
        assert_eq!(back, t.entries[0]);
    }

    #[test]
    fn malformed_lines_report_their_number() {
        for bad in [
            "a/b/c.jpg E120 N30",
            "a/b/c.jpg X120 N30 80",
            "a/b/c.jpg E120 Nfoo 80",
            "a/b/c.jpg E120 N95 80",
            "c.jpg E120 N30 80",
            "a/b/c.jpg E120 N30 NaN",
        ] {
            let e = GpsTable::parse(
                &format!("a/000/x.jpg E1 N2 3\n\n{bad}\n"),
                Path::new("g.txt"),
            )
            .unwrap_err();
            assert_eq!(ceusp_edge::Error::kind(&e), ErrorKind::Corrupt);
            assert!(e.to_string().starts_with("g.txt:3:"), "{e}");
        }
    }
}
