//! Issue #17, part 1: tables straight from imagery. The test writes a sim area as a UTM
//! GeoTIFF, a geographic (EPSG:4326) GeoTIFF and a folder of XYZ tiles, each with its own
//! georeferencing, and with Gaussian markers painted at known ground points:
//!
//! - every crop puts each marker within 0.5 px of where its ground offset from the crop
//!   centre says (the marked crop minus the plain one, centroid);
//! - a GeoTIFF and an XYZ table equal, byte for byte, the table that the tiles + CSV path
//!   builds from the crops `--save-crops` wrote;
//! - an interrupted run resumes from its checkpoint to the same bytes; a checkpoint of
//!   another run is refused and kept;
//! - bad imagery gets typed errors, and the CLI leaves the old table in place.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use ceusp_cli::eval::{self, Split, TableCodec};
use ceusp_cli::imagery::{
    cut_crop, imagery_table, plan_grid, Area, Crop, Crs, GeoTiff, Imagery, ImageryError,
    ImageryTableSpec, XyzTiles,
};
use ceusp_edge::geo::{GeoPoint, LocalFrame, LocalPoint};
use ceusp_encoder::{Encoder, InputContract};
use ceusp_sim::{DatasetSpec, Preset};
use tiff::encoder::{colortype, TiffEncoder};
use tiff::tags::Tag;

/// Raster pixel size, metres (GeoTIFFs) and the XYZ zoom of about the same.
const GSD_M: f64 = 0.5;
const ZOOM: u8 = 18;
/// Raster half side, metres.
const HALF_M: f64 = 220.0;
/// Marker σ, metres, and their ground offsets from the area's centre.
const SIGMA_M: f64 = 2.0;
const MARKERS: [(f64, f64); 5] = [
    (-70.0, 60.0),
    (40.0, 45.0),
    (10.0, -20.0),
    (-35.0, -75.0),
    (80.0, -60.0),
];
/// Crops: 100 m of ground, every 40 m over ±120 m.
const TILE_M: f64 = 100.0;
const SPACING_M: f64 = 40.0;
const AREA_HALF_M: f64 = 120.0;

fn spec() -> DatasetSpec {
    DatasetSpec::preset(Preset::Tiny, 7)
}

fn origin() -> GeoPoint {
    spec().origin
}

fn offset(e: f64, n: f64) -> GeoPoint {
    LocalFrame::new(origin()).to_geo(LocalPoint {
        east_m: e,
        north_m: n,
    })
}

fn markers() -> Vec<GeoPoint> {
    MARKERS.iter().map(|&(e, n)| offset(e, n)).collect()
}

/// The area the tables cover: a box of ±`AREA_HALF_M` about the centre.
fn area() -> Area {
    let (sw, ne) = (
        offset(-AREA_HALF_M, -AREA_HALF_M),
        offset(AREA_HALF_M, AREA_HALF_M),
    );
    Area::bbox(sw.lat_deg(), sw.lon_deg(), ne.lat_deg(), ne.lon_deg()).unwrap()
}

/// RGB of the sim's orthophoto at `points`, dimmed to leave headroom, plus (when
/// `marked`) a Gaussian bump of σ = `SIGMA_M` about each marker, in ground metres.
fn paint(points: &[GeoPoint]) -> (Vec<u8>, Vec<u8>) {
    let base = ceusp_sim::flight::ortho_samples(&spec(), points);
    let frames: Vec<LocalFrame> = markers().into_iter().map(LocalFrame::new).collect();
    let mut plain = Vec::with_capacity(3 * points.len());
    let mut marked = Vec::with_capacity(3 * points.len());
    for (p, c) in points.iter().zip(&base) {
        let bump: f64 = frames
            .iter()
            .map(|f| {
                let l = f.to_local(*p);
                (-(l.east_m.powi(2) + l.north_m.powi(2)) / (2.0 * SIGMA_M * SIGMA_M)).exp()
            })
            .sum();
        for &v in c {
            let dim = v as f64 * 0.6;
            plain.push(dim.round().clamp(0.0, 255.0) as u8);
            marked.push((dim + 90.0 * bump).round().clamp(0.0, 255.0) as u8);
        }
    }
    (plain, marked)
}

/// Ground point of every pixel centre of a `w`×`h` raster with corner `(x0, y0)` and
/// pixel size `(sx, sy)` in `crs`.
fn pixel_points(crs: &Crs, x0: f64, y0: f64, sx: f64, sy: f64, w: u32, h: u32) -> Vec<GeoPoint> {
    (0..h)
        .flat_map(|j| (0..w).map(move |i| (i, j)))
        .map(|(i, j)| {
            crs.to_geo(x0 + (i as f64 + 0.5) * sx, y0 + (j as f64 + 0.5) * sy)
                .unwrap()
        })
        .collect()
}

fn geokeys(epsg: u16) -> Vec<u16> {
    let geographic = epsg == 4326;
    let (model, key) = if geographic { (2, 2048) } else { (1, 3072) };
    vec![
        1, 1, 0, 3, 1024, 0, 1, model, 1025, 0, 1, 1, key, 0, 1, epsg,
    ]
}

/// GeoTIFF tags with their `f64` values.
type GeoTags = Vec<(Tag, Vec<f64>)>;

/// Writes an RGB GeoTIFF in strips of 64 rows, with the given georeferencing tags.
fn write_geotiff(
    path: &Path,
    w: u32,
    h: u32,
    rgb: &[u8],
    tags: &[(Tag, Vec<f64>)],
    keys: Option<Vec<u16>>,
) {
    let file = std::fs::File::create(path).unwrap();
    let mut enc = TiffEncoder::new(std::io::BufWriter::new(file)).unwrap();
    let mut img = enc.new_image::<colortype::RGB8>(w, h).unwrap();
    img.rows_per_strip(64).unwrap();
    for (tag, v) in tags {
        img.encoder().write_tag(*tag, v.as_slice()).unwrap();
    }
    if let Some(k) = keys {
        img.encoder()
            .write_tag(Tag::GeoKeyDirectoryTag, k.as_slice())
            .unwrap();
    }
    img.write_data(rgb).unwrap();
}

/// A plain and a marked `side`² GeoTIFF (`DIR/NAME.tif`, `DIR/NAME-marked.tif`) of the
/// sim area in `crs`, north-up, corner `(x0, y0)` and pixel size `(sx, sy)` in map units.
fn geotiff_pair(
    dir: &Path,
    name: &str,
    crs: &Crs,
    epsg: u16,
    (x0, y0): (f64, f64),
    (sx, sy): (f64, f64),
    side: u32,
) -> (PathBuf, PathBuf) {
    let pts = pixel_points(crs, x0, y0, sx, -sy, side, side);
    let (plain, marked) = paint(&pts);
    let tags = vec![
        (Tag::ModelPixelScaleTag, vec![sx, sy, 0.0]),
        (Tag::ModelTiepointTag, vec![0.0, 0.0, 0.0, x0, y0, 0.0]),
    ];
    let paths = (
        dir.join(format!("{name}.tif")),
        dir.join(format!("{name}-marked.tif")),
    );
    write_geotiff(&paths.0, side, side, &plain, &tags, Some(geokeys(epsg)));
    write_geotiff(&paths.1, side, side, &marked, &tags, Some(geokeys(epsg)));
    paths
}

/// The fixtures, written once: `(dir, [(name, plain, marked)])`, each plain/marked a
/// GeoTIFF path or an XYZ folder.
struct Fixtures {
    dir: PathBuf,
    utm: (PathBuf, PathBuf),
    geographic: (PathBuf, PathBuf),
    xyz: (PathBuf, PathBuf),
}

fn fixtures() -> &'static Fixtures {
    static F: OnceLock<Fixtures> = OnceLock::new();
    F.get_or_init(|| {
        let dir = std::env::temp_dir().join(format!("ceusp-imagery-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let o = origin();
        let side = (2.0 * HALF_M / GSD_M) as u32;

        // UTM zone 51 N (Hangzhou), whole-metre corner.
        let utm = Crs::from_epsg(32651).unwrap();
        let (e0, n0) = utm.from_geo(o.lat_deg(), o.lon_deg()).unwrap();
        let (x0, y0) = ((e0 - HALF_M).round(), (n0 + HALF_M).round());
        let utm_paths = geotiff_pair(&dir, "utm", &utm, 32651, (x0, y0), (GSD_M, GSD_M), side);

        // EPSG:4326 with non-square pixels in metres (5e-6° × 4.5e-6°).
        let geo = Crs::from_epsg(4326).unwrap();
        let (sx, sy) = (5e-6, 4.5e-6);
        let corner = (
            o.lon_deg() - side as f64 / 2.0 * sx,
            o.lat_deg() + side as f64 / 2.0 * sy,
        );
        let geo_paths = geotiff_pair(&dir, "geo", &geo, 4326, corner, (sx, sy), side);

        // XYZ tiles, 256 px, from the slippy-map formulas (independent of the CRS code).
        let n = (1u64 << ZOOM) as f64 * 256.0;
        let gpx = |g: GeoPoint| {
            let lat = g.lat_deg().to_radians();
            (
                (g.lon_deg() + 180.0) / 360.0 * n,
                (1.0 - (lat.tan() + 1.0 / lat.cos()).ln() / std::f64::consts::PI) / 2.0 * n,
            )
        };
        let (ax, ay) = gpx(offset(-HALF_M, HALF_M));
        let (bx, by) = gpx(offset(HALF_M, -HALF_M));
        let (tx0, ty0, tx1, ty1) = (
            (ax / 256.0) as u64,
            (ay / 256.0) as u64,
            (bx / 256.0) as u64,
            (by / 256.0) as u64,
        );
        let xyz_paths = (dir.join("xyz"), dir.join("xyz-marked"));
        for tx in tx0..=tx1 {
            for ty in ty0..=ty1 {
                let pts: Vec<GeoPoint> = (0..256u64 * 256)
                    .map(|k| {
                        let (gx, gy) = (
                            (tx * 256 + k % 256) as f64 + 0.5,
                            (ty * 256 + k / 256) as f64 + 0.5,
                        );
                        let lon = gx / n * 360.0 - 180.0;
                        let lat = (std::f64::consts::PI * (1.0 - 2.0 * gy / n))
                            .sinh()
                            .atan()
                            .to_degrees();
                        GeoPoint::from_degrees(lat, lon).unwrap()
                    })
                    .collect();
                let (plain, marked) = paint(&pts);
                for (root, rgb) in [(&xyz_paths.0, plain), (&xyz_paths.1, marked)] {
                    let d = root.join(ZOOM.to_string()).join(tx.to_string());
                    std::fs::create_dir_all(&d).unwrap();
                    image::RgbImage::from_raw(256, 256, rgb)
                        .unwrap()
                        .save(d.join(format!("{ty}.png")))
                        .unwrap();
                }
            }
        }
        Fixtures {
            dir,
            utm: utm_paths,
            geographic: geo_paths,
            xyz: xyz_paths,
        }
    })
}

fn open(path: &Path) -> Box<dyn Imagery> {
    if path.is_dir() {
        Box::new(XyzTiles::open(path, ZOOM).unwrap())
    } else {
        Box::new(GeoTiff::open(path).unwrap())
    }
}

/// Intensity-weighted centroid of `marked − plain` within `r` px of `(cx, cy)`, in pixel
/// index units (pixel `i`'s centre is `i`).
fn centroid(
    plain: &image::RgbImage,
    marked: &image::RgbImage,
    cx: f64,
    cy: f64,
    r: f64,
) -> (f64, f64) {
    let (mut sw, mut sx, mut sy) = (0.0, 0.0, 0.0);
    for (x, y, m) in marked.enumerate_pixels() {
        let (fx, fy) = (x as f64, y as f64);
        if (fx - cx).hypot(fy - cy) > r {
            continue;
        }
        let p = plain.get_pixel(x, y);
        let w: f64 = (0..3).map(|k| m.0[k] as f64 - p.0[k] as f64).sum();
        sw += w;
        sx += w * fx;
        sy += w * fy;
    }
    (sx / sw, sy / sw)
}

#[test]
fn crops_land_within_half_a_pixel_of_their_ground_points() {
    let f = fixtures();
    let out_px = 224u32;
    let g = TILE_M / out_px as f64;
    for (name, (plain, marked)) in [
        ("utm", &f.utm),
        ("epsg4326", &f.geographic),
        ("xyz", &f.xyz),
    ] {
        let (mut a, mut b) = (open(plain), open(marked));
        let plan = plan_grid(a.georef(), &area(), SPACING_M, TILE_M).unwrap();
        assert_eq!(
            plan.tiles.len(),
            49,
            "{name}: 7 × 7 points, every crop inside"
        );
        let (mut checked, mut worst) = (0, 0.0f64);
        for t in &plan.tiles {
            let (Crop::Image(p), Crop::Image(m)) = (
                cut_crop(a.as_mut(), t.centre, TILE_M, out_px).unwrap(),
                cut_crop(b.as_mut(), t.centre, TILE_M, out_px).unwrap(),
            ) else {
                panic!("{name}: crop {} has no imagery", t.tile_id);
            };
            for mk in markers() {
                let l = LocalFrame::new(t.centre).to_local(mk);
                let (ex, ey) = (
                    out_px as f64 / 2.0 + l.east_m / g - 0.5,
                    out_px as f64 / 2.0 - l.north_m / g - 0.5,
                );
                let margin = 4.0 * SIGMA_M / g;
                if ex < margin
                    || ey < margin
                    || ex > out_px as f64 - margin
                    || ey > out_px as f64 - margin
                {
                    continue;
                }
                let (mx, my) = centroid(&p, &m, ex, ey, margin);
                let err = (mx - ex).hypot(my - ey);
                worst = worst.max(err);
                checked += 1;
                assert!(err <= 0.5, "{name}: tile {} marker off by {err:.3} px ({mx:.2},{my:.2} vs {ex:.2},{ey:.2})", t.tile_id);
            }
        }
        println!("{name}: {checked} marker positions, worst {worst:.3} px");
        assert!(checked >= 20, "{name}: only {checked} markers inside crops");
    }
}

fn encoder() -> &'static Encoder {
    static E: OnceLock<Encoder> = OnceLock::new();
    E.get_or_init(|| {
        let m = model();
        Encoder::load(&m, InputContract::from_onnx(&m).unwrap()).unwrap()
    })
}

fn model() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/bundled/ceusp_edge_int8.onnx")
}

fn model_sha() -> [u8; 32] {
    use sha2::Digest;
    sha2::Sha256::digest(std::fs::read(model()).unwrap()).into()
}

fn table_spec(dir: &Path, name: &str, save: bool) -> ImageryTableSpec {
    ImageryTableSpec {
        spacing_m: SPACING_M * 2.0,
        tile_m: TILE_M,
        area: Some(area()),
        codec: TableCodec::Int8,
        checkpoint: dir.join(format!("{name}.ckpt")),
        save_crops: save.then(|| dir.join(format!("{name}-crops"))),
        strict: false,
    }
}

/// The CLI's tiles + CSV path on the crops `--save-crops` wrote.
fn table_from_saved_crops(crops: &Path) -> Vec<u8> {
    let items = Split::tiles(crops, &crops.join("tiles.csv")).unwrap();
    let d = eval::encode_items(encoder(), &items, None, &|_| {}).unwrap();
    eval::build_table(&items, &d, TableCodec::Int8, model_sha()).unwrap()
}

#[test]
fn geotiff_and_xyz_tables_equal_the_tiles_csv_path_and_resume() {
    // One creation time for every table of this test (reproducible bytes).
    std::env::set_var("SOURCE_DATE_EPOCH", "1700000000");
    let f = fixtures();
    for (name, src) in [("utm", &f.utm.1), ("xyz", &f.xyz.1)] {
        let spec = table_spec(&f.dir, name, true);
        let _ = std::fs::remove_file(&spec.checkpoint);
        let (image, plan, outcome) = imagery_table(
            open(src).as_mut(),
            encoder(),
            model_sha(),
            &spec,
            &|_, _| {},
        )
        .unwrap();
        assert_eq!(plan.tiles.len(), 9, "{name}: 3 × 3 points at 80 m");
        assert_eq!(outcome.tiles.len(), 9, "{name}: {:?}", outcome.skipped);
        let via_csv = table_from_saved_crops(spec.save_crops.as_ref().unwrap());
        assert!(
            image == via_csv,
            "{name}: the imagery table differs from the tiles + CSV table"
        );

        // Interrupted after 4 records and part of the 5th: the rerun encodes the rest.
        let ckpt = std::fs::read(&spec.checkpoint).unwrap();
        let record = 8 + 4 * encoder().contract().descriptor_dim;
        let prefix = ckpt.len() - 9 * record;
        std::fs::write(&spec.checkpoint, &ckpt[..prefix + 4 * record + 100]).unwrap();
        let (again, _, outcome) = imagery_table(
            open(src).as_mut(),
            encoder(),
            model_sha(),
            &spec,
            &|_, _| {},
        )
        .unwrap();
        assert_eq!(outcome.resumed, 4);
        assert!(again == image, "{name}: the resumed table differs");
        assert_eq!(
            std::fs::read(&spec.checkpoint).unwrap(),
            ckpt,
            "{name}: checkpoint rebuilt whole"
        );

        // Another run's checkpoint (other crop size) is refused and left as it was.
        let other = ImageryTableSpec {
            tile_m: TILE_M + 10.0,
            ..spec.clone()
        };
        let err = imagery_table(
            open(src).as_mut(),
            encoder(),
            model_sha(),
            &other,
            &|_, _| {},
        )
        .unwrap_err();
        assert!(
            matches!(err, ImageryError::CheckpointMismatch { ref field, .. } if field == "plan_sha256"),
            "{err}"
        );
        assert_eq!(std::fs::read(&spec.checkpoint).unwrap(), ckpt);
    }

    // A missing XYZ tile: its crops are skipped and counted, or refused with --strict.
    let holed = f.dir.join("xyz-holed");
    copy_dir(&f.xyz.1, &holed);
    let zdir = holed.join(ZOOM.to_string());
    let mut cols: Vec<PathBuf> = std::fs::read_dir(&zdir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    cols.sort();
    let mut rows: Vec<PathBuf> = std::fs::read_dir(&cols[cols.len() / 2])
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    rows.sort();
    std::fs::remove_file(&rows[rows.len() / 2]).unwrap();
    let spec = table_spec(&f.dir, "holed", false);
    let _ = std::fs::remove_file(&spec.checkpoint);
    let (_, _, outcome) = imagery_table(
        open(&holed).as_mut(),
        encoder(),
        model_sha(),
        &spec,
        &|_, _| {},
    )
    .unwrap();
    assert!(
        outcome.skipped.missing_tiles > 0 && !outcome.tiles.is_empty(),
        "{:?}",
        outcome.skipped
    );
    assert_eq!(outcome.tiles.len() + outcome.skipped.missing_tiles, 9);
    let strict = ImageryTableSpec {
        strict: true,
        checkpoint: f.dir.join("strict.ckpt"),
        ..spec
    };
    let err = imagery_table(
        open(&holed).as_mut(),
        encoder(),
        model_sha(),
        &strict,
        &|_, _| {},
    )
    .unwrap_err();
    assert!(matches!(err, ImageryError::MissingTile { .. }), "{err}");
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let p = e.unwrap().path();
        let dst = to.join(p.file_name().unwrap());
        if p.is_dir() {
            copy_dir(&p, &dst);
        } else {
            std::fs::copy(&p, &dst).unwrap();
        }
    }
}

#[test]
fn bad_imagery_gets_typed_errors_and_the_old_table_stays() {
    let f = fixtures();
    let dir = f.dir.join("bad");
    std::fs::create_dir_all(&dir).unwrap();
    let rgb = vec![128u8; 64 * 64 * 3];
    let scale = (Tag::ModelPixelScaleTag, vec![1.0, 1.0, 0.0]);
    let tie = (
        Tag::ModelTiepointTag,
        vec![0.0, 0.0, 0.0, 500000.0, 3350000.0, 0.0],
    );
    let mut rotated = vec![0.0; 16];
    (
        rotated[0],
        rotated[1],
        rotated[3],
        rotated[4],
        rotated[5],
        rotated[7],
        rotated[15],
    ) = (0.9, 0.1, 500000.0, 0.1, -0.9, 3350000.0, 1.0);
    let cases: Vec<(&str, GeoTags, Option<Vec<u16>>)> = vec![
        ("plain.tif", vec![], None),
        ("nokeys.tif", vec![scale.clone(), tie.clone()], None),
        (
            "rotated.tif",
            vec![(Tag::ModelTransformationTag, rotated)],
            Some(geokeys(32651)),
        ),
        (
            "userdefined.tif",
            vec![scale.clone(), tie.clone()],
            Some(geokeys(32767)),
        ),
        (
            "gcps.tif",
            vec![
                scale.clone(),
                (
                    Tag::ModelTiepointTag,
                    [tie.1.clone(), tie.1.clone()].concat(),
                ),
            ],
            Some(geokeys(32651)),
        ),
    ];
    for (file, tags, keys) in cases {
        let p = dir.join(file);
        write_geotiff(&p, 64, 64, &rgb, &tags, keys);
        let err = GeoTiff::open(&p)
            .err()
            .unwrap_or_else(|| panic!("{file} opened"));
        let ok = match file {
            "plain.tif" | "nokeys.tif" | "gcps.tif" => {
                matches!(err, ImageryError::NoGeoreference { .. })
            }
            "rotated.tif" => matches!(err, ImageryError::RotatedTransform { .. }),
            _ => matches!(err, ImageryError::UnsupportedCrs { epsg: 32767, .. }),
        };
        assert!(ok, "{file}: {err}");
        assert!(
            err.to_string().contains(file),
            "{file}: the message names the file: {err}"
        );
    }
    // 16-bit samples: unsupported, said so.
    let p = dir.join("deep.tif");
    {
        let file = std::fs::File::create(&p).unwrap();
        let mut enc = TiffEncoder::new(file).unwrap();
        let mut img = enc.new_image::<colortype::RGB16>(8, 8).unwrap();
        for (tag, v) in [scale.clone(), tie.clone()] {
            img.encoder().write_tag(tag, v.as_slice()).unwrap();
        }
        img.encoder()
            .write_tag(Tag::GeoKeyDirectoryTag, geokeys(32651).as_slice())
            .unwrap();
        img.write_data(&[1000u16; 8 * 8 * 3]).unwrap();
    }
    assert!(matches!(
        GeoTiff::open(&p),
        Err(ImageryError::UnsupportedImage { .. })
    ));
    // An area beside the imagery.
    let src = GeoTiff::open(&f.utm.0).unwrap();
    let (sw, ne) = (offset(2000.0, 2000.0), offset(2300.0, 2300.0));
    let beside = Area::bbox(sw.lat_deg(), sw.lon_deg(), ne.lat_deg(), ne.lon_deg()).unwrap();
    assert!(matches!(
        plan_grid(src.georef(), &beside, SPACING_M, TILE_M),
        Err(ImageryError::AreaOutsideImagery { .. })
    ));
    // An XYZ folder without the zoom level.
    assert!(matches!(
        XyzTiles::open(&f.xyz.0, ZOOM + 1),
        Err(ImageryError::Io { .. })
    ));

    // The CLI: each refusal exits non-zero, says why, and keeps the existing table.
    let out = dir.join("table.bin");
    std::fs::write(&out, b"the old table").unwrap();
    let area = format!(
        "{},{},{},{}",
        sw.lon_deg(),
        sw.lat_deg(),
        ne.lon_deg(),
        ne.lat_deg()
    );
    let runs: Vec<(Vec<String>, &str)> = vec![
        (
            vec![
                "--geotiff".into(),
                dir.join("plain.tif").display().to_string(),
            ],
            "no georeferencing",
        ),
        (
            vec![
                "--geotiff".into(),
                f.utm.0.display().to_string(),
                "--area".into(),
                area,
            ],
            "outside the imagery",
        ),
        (
            vec![
                "--xyz".into(),
                f.xyz.0.display().to_string(),
                "--zoom".into(),
                ZOOM.to_string(),
                "--spacing-m".into(),
                "0.2".into(),
            ],
            "--spacing-m",
        ),
    ];
    for (args, says) in runs {
        let o = std::process::Command::new(env!("CARGO_BIN_EXE_ceusp"))
            .arg("build-table")
            .arg("--model")
            .arg(model())
            .args(&args)
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert!(
            !o.status.success() && stderr.contains(says),
            "{args:?}: {stderr}"
        );
        assert_eq!(std::fs::read(&out).unwrap(), b"the old table", "{args:?}");
    }
}

/// Issue #17 part 2: `plan` → `build-table --shard I/N` × N → `merge-tables` equals a
/// single build over the manifest, byte for byte; each shard fits the budget.
#[test]
fn region_shards_merge_into_the_single_build() {
    use ceusp_cli::imagery::{merge_tables, plan_region, plan_table, Region, RegionSpec};
    use ceusp_edge::table::{format, Gallery, PcaParams, TableBuilder, TableMeta, TableView};

    std::env::set_var("SOURCE_DATE_EPOCH", "1700000000");
    let f = fixtures();
    let dir = f.dir.join("region");
    let _ = std::fs::remove_dir_all(&dir);
    let codec = TableCodec::parse("pcaw16").unwrap();
    let dim = encoder().contract().descriptor_dim;
    let params = format::params_len(ceusp_edge::table::Codec::PcaInt8, dim, 16).unwrap();
    // Room for exactly 2 × 2 grid steps a shard.
    let budget = format::image_len(params, format::entry_stride(16), 4).unwrap();
    let spec = RegionSpec {
        area: area(),
        spacing_m: 60.0,
        tile_m: TILE_M,
        codec,
        flash_budget_bytes: budget,
    };
    let mut src = open(&f.utm.1);
    let m = plan_region(
        src.as_mut(),
        encoder(),
        model_sha(),
        &spec,
        &dir,
        &|_, _| {},
    )
    .unwrap();
    // 5 × 5 points (−120…120 m) in cells of 2 steps: 3 × 3 shards of 4, 2 or 1 crops.
    assert_eq!((m.cell_steps, m.shards.len()), (2, 9));
    assert_eq!(m.shards.iter().map(|s| s.tiles).sum::<usize>(), 25);
    assert_eq!(m.projection.as_ref().unwrap().sample_tiles, 25);
    let region = Region::load(&dir.join("manifest.json")).unwrap();
    let table_spec = |name: &str| ImageryTableSpec {
        checkpoint: dir.join(format!("{name}.ckpt")),
        codec,
        ..table_spec(&dir, name, false)
    };
    let n = m.shards.len();
    let mut shards = Vec::new();
    for i in 0..n {
        let plan = region
            .plan(src.as_ref(), model_sha(), Some((i, n)))
            .unwrap();
        let (image, _) = plan_table(
            src.as_mut(),
            encoder(),
            model_sha(),
            &plan,
            &table_spec(&format!("s{i}")),
            region.projection.as_ref(),
            &|_, _| {},
        )
        .unwrap();
        assert!(
            image.len() <= budget && image.len() == m.shards[i].max_image_bytes,
            "shard {i}: {} B",
            image.len()
        );
        shards.push((PathBuf::from(format!("shard{i}.bin")), image));
    }
    let plan = region.plan(src.as_ref(), model_sha(), None).unwrap();
    let (single, _) = plan_table(
        src.as_mut(),
        encoder(),
        model_sha(),
        &plan,
        &table_spec("all"),
        region.projection.as_ref(),
        &|_, _| {},
    )
    .unwrap();
    let merged = merge_tables(&shards).unwrap();
    assert!(
        merged == single,
        "merged shards differ from the single build"
    );
    shards.reverse();
    assert!(
        merge_tables(&shards).unwrap() == single,
        "merge depends on the order"
    );

    // Refusals: a table of another model, a shard given twice, a wrong shard count,
    // another model's region, a manifest edited after planning, a budget below one tile.
    let view = TableView::parse(&shards[0].1).unwrap();
    let mut meta = TableMeta::new(view.meta().reference);
    meta.model_sha256 = [7; 32];
    let p = PcaParams::from_bytes(view.codec_params(), dim, 16).unwrap();
    let mut other = TableBuilder::with_pca(meta, p);
    for e in view.iter() {
        other.push_encoded(e).unwrap();
    }
    let foreign = (PathBuf::from("other-model.bin"), other.build().unwrap());
    let err = merge_tables(&[shards[1].clone(), foreign]).unwrap_err();
    assert!(matches!(err, ImageryError::ModelMismatch { .. }), "{err}");
    let err = merge_tables(&[shards[0].clone(), shards[0].clone()]).unwrap_err();
    assert!(matches!(err, ImageryError::MergeMismatch { .. }), "{err}");
    let err = region
        .plan(src.as_ref(), model_sha(), Some((0, n + 1)))
        .unwrap_err();
    assert!(matches!(err, ImageryError::BadManifest { .. }), "{err}");
    let err = region
        .plan(src.as_ref(), [1; 32], Some((0, n)))
        .unwrap_err();
    assert!(matches!(err, ImageryError::ModelMismatch { .. }), "{err}");
    let mut edited = region.clone();
    edited.manifest.spacing_m = 59.0;
    let err = edited
        .plan(src.as_ref(), model_sha(), Some((0, n)))
        .unwrap_err();
    assert!(matches!(err, ImageryError::BadManifest { .. }), "{err}");
    let tight = RegionSpec {
        flash_budget_bytes: params,
        ..spec
    };
    let err = plan_region(
        src.as_mut(),
        encoder(),
        model_sha(),
        &tight,
        &dir.join("tight"),
        &|_, _| {},
    )
    .unwrap_err();
    assert!(matches!(err, ImageryError::ShardOverBudget { .. }), "{err}");
}
