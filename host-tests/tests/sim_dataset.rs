//! The synthetic dataset end to end: determinism, DenseUAV layout, GPS round trip.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use ceusp_edge::geo::haversine_m;
use ceusp_sim::dataset::{DenseUav, DenseView, GpsTable, Height, SatVintage};
use ceusp_sim::layout::{plan_locations, Split};
use ceusp_sim::{generate_dataset, DatasetSpec, Preset};

/// A smaller-than-tiny world so the test stays within seconds in a dev build.
fn spec(seed: u64) -> DatasetSpec {
    DatasetSpec {
        area_m: 420.0,
        train: 3,
        test: 2,
        split_gap_m: 40.0,
        ..DatasetSpec::preset(Preset::Tiny, seed)
    }
}

fn generate(dir: &Path, seed: u64) {
    let _ = std::fs::remove_dir_all(dir);
    let report = generate_dataset(&spec(seed), dir, &|_, _| {}).expect("generation succeeds");
    assert_eq!((report.train, report.test), (3, 2));
    // 9 images per location + the training crops linked into the gallery.
    assert_eq!(report.images, 5 * 9 + 3 * 6);
}

fn dataset() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = std::env::temp_dir().join(format!("ceusp-sim-a-{}", std::process::id()));
        generate(&dir, 11);
        dir
    })
}

fn files(root: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    fn walk(root: &Path, dir: &Path, out: &mut BTreeMap<PathBuf, Vec<u8>>) {
        for e in std::fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                walk(root, &p, out);
            } else {
                out.insert(
                    p.strip_prefix(root).unwrap().to_path_buf(),
                    std::fs::read(&p).unwrap(),
                );
            }
        }
    }
    let mut out = BTreeMap::new();
    walk(root, root, &mut out);
    out
}

fn fnv(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ b as u64).wrapping_mul(0x100_0000_01b3)
    })
}

#[test]
fn same_seed_gives_identical_files() {
    let a = files(dataset());
    // The second run on a single thread: output must not depend on scheduling.
    let dir_b = std::env::temp_dir().join(format!("ceusp-sim-b-{}", std::process::id()));
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    pool.install(|| generate(&dir_b, 11));
    let b = files(&dir_b);
    assert_eq!(a.len(), b.len());
    for ((pa, da), (pb, db)) in a.iter().zip(&b) {
        assert_eq!(pa, pb);
        assert_eq!(fnv(da), fnv(db), "{} differs between runs", pa.display());
    }
    // A different seed gives a different world.
    let dir_c = std::env::temp_dir().join(format!("ceusp-sim-c-{}", std::process::id()));
    generate(&dir_c, 12);
    let c = files(&dir_c);
    let same = a
        .iter()
        .filter(|(p, d)| c.get(*p).is_some_and(|e| fnv(e) == fnv(d)))
        .count();
    assert!(
        same < a.len() / 4,
        "{same} of {} files identical across seeds",
        a.len()
    );
    let _ = std::fs::remove_dir_all(&dir_b);
    let _ = std::fs::remove_dir_all(&dir_c);
}

#[test]
fn layout_is_denseuav() {
    let ds = DenseUav::open(dataset()).expect("reader accepts the layout");
    let ids =
        |l: &[ceusp_sim::dataset::Location]| l.iter().map(|l| l.id.clone()).collect::<Vec<_>>();
    assert_eq!(ids(&ds.train_drone), ["000000", "000001", "000002"]);
    assert_eq!(ids(&ds.train_satellite), ids(&ds.train_drone));
    assert_eq!(ids(&ds.query_drone), ["000003", "000004"]);
    // The gallery holds every location, train and test.
    assert_eq!(
        ids(&ds.gallery_satellite),
        ["000000", "000001", "000002", "000003", "000004"]
    );
    for loc in ds.train_drone.iter().chain(&ds.query_drone) {
        assert_eq!(loc.images.len(), 3);
        for h in Height::ALL {
            let p = DenseUav::view(loc, DenseView::Drone(h)).expect("drone view present");
            let img = image::open(p).expect("JPEG decodes");
            assert_eq!((img.width(), img.height()), (128, 128));
        }
    }
    for loc in ds.train_satellite.iter().chain(&ds.gallery_satellite) {
        assert_eq!(loc.images.len(), 6);
        for v in DenseView::satellites() {
            let p = DenseUav::view(loc, v).expect("satellite view present");
            assert!(p.extension().is_some_and(|e| e == "tif"));
        }
        let p = DenseUav::view(loc, DenseView::Satellite(Height::H100, SatVintage::Old)).unwrap();
        let img = image::open(p).expect("TIFF decodes");
        assert_eq!((img.width(), img.height()), (128, 128));
    }
    // The two vintages differ (season, sun, cars).
    let loc = &ds.gallery_satellite[0];
    let cur = std::fs::read(
        DenseUav::view(loc, DenseView::Satellite(Height::H80, SatVintage::Current)).unwrap(),
    )
    .unwrap();
    let old = std::fs::read(
        DenseUav::view(loc, DenseView::Satellite(Height::H80, SatVintage::Old)).unwrap(),
    )
    .unwrap();
    assert_ne!(cur, old);
}

#[test]
fn gps_files_round_trip_to_the_planned_positions() {
    let root = dataset();
    let spec = spec(11);
    let plan = plan_locations(&spec).unwrap();
    let geo = spec.georef();
    let all = GpsTable::read(&root.join("Dense_GPS_ALL.txt")).unwrap();
    let train = GpsTable::read(&root.join("Dense_GPS_train.txt")).unwrap();
    let test = GpsTable::read(&root.join("Dense_GPS_test.txt")).unwrap();
    assert_eq!(all.entries.len(), 5 * 3);
    assert_eq!((train.ids(), test.ids()), (3, 2));
    for loc in &plan {
        let p = all.position(&loc.id).expect("every location has GPS");
        let (x, y) = geo.to_world(p);
        // 1e-7° storage: within a few centimetres of the planned position.
        assert!(
            (x - loc.x).abs() < 0.05 && (y - loc.y).abs() < 0.05,
            "{} at ({x}, {y}) vs ({}, {})",
            loc.id,
            loc.x,
            loc.y
        );
        let split = if loc.split == Split::Train {
            &train
        } else {
            &test
        };
        assert_eq!(split.position(&loc.id), Some(p));
    }
    // Lines name real files; heights are the flight heights.
    for e in &all.entries {
        assert!(root.join(&e.path).is_file(), "{}", e.path);
        let nominal = if e.path.ends_with("H80.JPG") {
            80.0
        } else if e.path.ends_with("H90.JPG") {
            90.0
        } else {
            100.0
        };
        assert!((e.height_m - nominal).abs() <= 1.5, "{e:?}");
    }
    // The origin is near Hangzhou and the locations are tens of metres apart.
    let d = haversine_m(
        all.position("000000").unwrap(),
        all.position("000001").unwrap(),
    );
    assert!(d > 10.0 && d < 200.0, "{d}");
    let p = all.position("000000").unwrap();
    assert!((p.lat_deg() - 30.32).abs() < 0.01 && (p.lon_deg() - 120.35).abs() < 0.01);
}

#[test]
fn readers_report_typed_errors() {
    use ceusp_edge::{Error, ErrorKind};
    use ceusp_sim::dataset::DatasetError;
    let root = std::env::temp_dir().join(format!("ceusp-sim-bad-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    std::fs::create_dir_all(root.join("train/drone/000000")).unwrap();
    let e = DenseUav::open(&root).unwrap_err();
    assert!(
        matches!(&e, DatasetError::MissingDir(p) if p.ends_with("train/satellite")),
        "{e}"
    );
    for d in [
        "train/satellite",
        "test/query_drone",
        "test/gallery_satellite",
    ] {
        std::fs::create_dir_all(root.join(d)).unwrap();
    }
    assert!(matches!(
        DenseUav::open(&root),
        Err(DatasetError::MissingFile(_))
    ));
    std::fs::write(
        root.join("Dense_GPS_ALL.txt"),
        "train/drone/000000/H80.JPG E120.1 N30.2 80\ntrain/drone/000000/H90.JPG E120.1 30.2 90\n",
    )
    .unwrap();
    let e = DenseUav::open(&root).unwrap_err();
    assert_eq!(e.kind(), ErrorKind::Corrupt);
    assert!(e.to_string().contains("Dense_GPS_ALL.txt:2:"), "{e}");
    std::fs::remove_dir_all(&root).unwrap();
}
