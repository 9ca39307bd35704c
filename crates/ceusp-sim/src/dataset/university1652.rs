//! The University-1652 layout: one folder per building id under each view folder.
//!
//! ```text
//! train/{drone,satellite,street,google}/<id>/*.jpg|jpeg
//! test/{query,gallery}_{drone,satellite,street}/<id>/*
//! ```
//! University-1652 has no GPS; matching is by id.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use super::{list_locations, DatasetError, Location};

/// The view folders University-1652 defines (relative to the root).
pub const FOLDERS: [&str; 10] = [
    "train/drone",
    "train/satellite",
    "train/street",
    "train/google",
    "test/query_drone",
    "test/gallery_drone",
    "test/query_satellite",
    "test/gallery_satellite",
    "test/query_street",
    "test/gallery_street",
];

/// A University-1652-layout dataset on disk.
#[derive(Clone, Debug)]
pub struct University1652 {
    /// The dataset root.
    pub root: PathBuf,
    folders: BTreeMap<&'static str, Vec<Location>>,
}

impl University1652 {
    /// Opens a dataset, listing every view folder present. At least one must exist.
    pub fn open(root: impl AsRef<Path>) -> Result<Self, DatasetError> {
        let root = root.as_ref().to_path_buf();
        if !root.is_dir() {
            return Err(DatasetError::MissingDir(root));
        }
        let mut folders = BTreeMap::new();
        for f in FOLDERS {
            let dir = root.join(f);
            if dir.is_dir() {
                folders.insert(f, list_locations(&dir)?);
            }
        }
        if folders.is_empty() {
            return Err(DatasetError::MissingDir(root.join("train/drone")));
        }
        Ok(University1652 { root, folders })
    }

    /// The locations of a view folder (e.g. `"test/query_drone"`), if present.
    pub fn folder(&self, name: &str) -> Option<&[Location]> {
        self.folders.get(name).map(Vec::as_slice)
    }

    /// The view folders present.
    pub fn folders(&self) -> impl Iterator<Item = &'static str> + '_ {
        self.folders.keys().copied()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_a_small_tree() {
        let root = std::env::temp_dir().join(format!("u1652-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        for (dir, file) in [
            ("train/drone/0001", "image-01.jpeg"),
            ("train/drone/0001", "image-02.jpeg"),
            ("train/satellite/0001", "0001.jpg"),
            ("test/query_drone/0002", "image-01.jpeg"),
        ] {
            std::fs::create_dir_all(root.join(dir)).unwrap();
            std::fs::write(root.join(dir).join(file), b"x").unwrap();
        }
        std::fs::write(root.join("train/drone/0001/notes.txt"), b"x").unwrap();
        let u = University1652::open(&root).unwrap();
        assert_eq!(u.folders().count(), 3);
        let d = u.folder("train/drone").unwrap();
        assert_eq!(d.len(), 1);
        assert_eq!(d[0].id, "0001");
        assert_eq!(d[0].images.len(), 2);
        assert!(u.folder("test/gallery_satellite").is_none());
        std::fs::remove_dir_all(&root).unwrap();
        assert!(matches!(
            University1652::open(&root),
            Err(DatasetError::MissingDir(_))
        ));
    }
}
