//! The stored GPS matches what is rendered: a landmark placed at a location's position
//! shows up at the centre of its satellite crop and of a nadir drone frame, with the
//! size and shape the camera model predicts.

use std::collections::BTreeSet;

use ceusp_sim::appearance::Vintage;
use ceusp_sim::camera::{Camera, Pose};
use ceusp_sim::dataset::gps::parse_line;
use ceusp_sim::geom::Face;
use ceusp_sim::geom::Obb;
use ceusp_sim::layout::{gps_entries, plan_locations, render_drone, tile_keys};
use ceusp_sim::render::{drone_rect, satellite_view, Hit, TileCache};
use ceusp_sim::sensor::SensorParams;
use ceusp_sim::world::{Building, RoofStyle, World};
use ceusp_sim::{DatasetSpec, Preset};

fn magenta(p: &[u8]) -> bool {
    p[0] > 120 && p[2] > 120 && (p[1] as i32) < (p[0].min(p[2]) as i32) - 60
}

/// Centroid, count and bounding box of the magenta pixels of an RGB8 image.
fn blob(rgb: &[u8], w: usize) -> (f64, f64, usize, [usize; 4]) {
    let (mut sx, mut sy, mut n) = (0.0, 0.0, 0usize);
    let mut bb = [usize::MAX, usize::MAX, 0, 0];
    for (i, p) in rgb.chunks_exact(3).enumerate() {
        if magenta(p) {
            let (x, y) = (i % w, i / w);
            sx += x as f64 + 0.5;
            sy += y as f64 + 0.5;
            n += 1;
            bb = [bb[0].min(x), bb[1].min(y), bb[2].max(x), bb[3].max(y)];
        }
    }
    (sx / n.max(1) as f64, sy / n.max(1) as f64, n, bb)
}

#[test]
fn landmark_at_the_stored_gps_lands_where_the_camera_model_says() {
    let spec = DatasetSpec::preset(Preset::Tiny, 5);
    let mut world = World::generate(spec.world_config());
    let plan = plan_locations(&spec).unwrap();
    // A location with no tall building nearby, so nothing occludes the landmark.
    let loc = plan
        .iter()
        .find(|l| {
            !world.buildings.iter().any(|b| {
                let d = ((b.footprint.cx - l.x).powi(2) + (b.footprint.cy - l.y).powi(2)).sqrt();
                d < 90.0 && b.height > 18.0
            })
        })
        .expect("an open location");
    // Its position as stored in the GPS file, read back.
    let entry = &gps_entries(&spec, loc)[0];
    let stored = parse_line(&entry.to_line()).unwrap().position;
    let (x, y) = spec.georef().to_world(stored);
    assert!((x - loc.x).abs() < 0.05 && (y - loc.y).abs() < 0.05);

    let (half, h) = (8.0, 25.0);
    world.insert_building(Building {
        footprint: Obb::new(x, y, half, half, 0.0),
        height: h,
        group: u32::MAX,
        roof: RoofStyle::Flat,
        roof_rgb: [0.9, 0.0, 0.9],
        wall_rgb: [0.9, 0.0, 0.9],
        floor_h: 100.0,
    });
    let mut cache = TileCache::new(&world, spec.ortho);
    let mut keys = BTreeSet::new();
    tile_keys(&spec, &cache, loc, &mut keys);
    let pose = Pose {
        x,
        y,
        alt: 80.0,
        yaw_deg: 30.0,
        pitch_deg: 0.0,
        roll_deg: 0.0,
    };
    let cam = Camera::new(spec.pinhole(), pose);
    keys.extend(cache.keys_for(Vintage::Drone, drone_rect(&cam)));
    cache.retain_exactly(&keys);

    // Satellite (both vintages): a north-up square of side 2·half m at the centre.
    let n = spec.sat_px as usize;
    for v in [Vintage::Current, Vintage::Old] {
        let crop = spec.sat_crop_px[0];
        let img = satellite_view(&cache.mosaic(v), loc.x, loc.y, crop, spec.sat_px);
        let (cx, cy, count, bb) = blob(&img, n);
        let m_per_px = crop as f64 * spec.ortho.gsd_m / n as f64;
        let side = 2.0 * half / m_per_px;
        assert!(
            (cx - n as f64 / 2.0).abs() < 1.0 && (cy - n as f64 / 2.0).abs() < 1.0,
            "{v:?}: centre ({cx}, {cy})"
        );
        assert!(
            ((bb[2] - bb[0] + 1) as f64 - side).abs() <= 2.0,
            "{v:?}: width {bb:?} vs {side}"
        );
        assert!(
            (count as f64 - side * side).abs() < 0.2 * side * side,
            "{v:?}: {count} px vs {}",
            side * side
        );
    }

    // Drone: the roof's corners, projected by the camera, bound the magenta blob.
    let img = render_drone(&cache, spec.pinhole(), pose, &SensorParams::clean(), &[1]);
    let w = spec.drone_px as usize;
    let (cx, cy, count, _) = blob(&img, w);
    let corners: Vec<(f64, f64)> = Obb::new(x, y, half, half, 0.0)
        .corners()
        .iter()
        .map(|&(px, py)| cam.project([px, py, h]).unwrap())
        .collect();
    let (ex, ey) = (
        corners.iter().map(|c| c.0).sum::<f64>() / 4.0,
        corners.iter().map(|c| c.1).sum::<f64>() / 4.0,
    );
    assert!(
        (ex - w as f64 / 2.0).abs() < 1e-6 && (ey - w as f64 / 2.0).abs() < 1e-6,
        "nadir: roof centre projects to the image centre"
    );
    assert!(
        (cx - ex).abs() < 1.0 && (cy - ey).abs() < 1.0,
        "blob centre ({cx}, {cy}) vs ({ex}, {ey})"
    );
    // Roof area from the projected corners (shoelace); the walls, seen at nadir, add nothing.
    let area = 0.5
        * (0..4)
            .map(|i| {
                let (a, b) = (corners[i], corners[(i + 1) % 4]);
                a.0 * b.1 - b.0 * a.1
            })
            .sum::<f64>()
            .abs();
    assert!(
        (count as f64 - area).abs() < 0.15 * area,
        "{count} px vs {area}"
    );
    // Yaw 30°: the roof is a rotated square, so its corners leave the axis-aligned box.
    let (c0, c1) = (corners[0], corners[1]);
    let angle = (c1.1 - c0.1).atan2(c1.0 - c0.0).to_degrees();
    assert!((angle.abs() - 30.0).abs() < 1e-6, "{angle}");

    // Oblique view from 50 m south: the ray to the middle of the south wall hits that wall
    // (facades appear), and the roof is displaced up the image (parallax).
    let index = world_index(&cache);
    let scene = cache.scene(Vintage::Drone);
    let eye = [x, y - 50.0, 80.0];
    let target = [x, y - half, h / 2.0];
    let d = [target[0] - eye[0], target[1] - eye[1], target[2] - eye[2]];
    match scene.cast(eye, d) {
        Hit::Facade {
            index: i,
            face: Face::Side { nx, ny, .. },
            ..
        } => {
            assert_eq!(i, index);
            assert!(
                nx.abs() < 1e-9 && (ny + 1.0).abs() < 1e-9,
                "south wall normal ({nx}, {ny})"
            );
        }
        other => panic!("expected the south facade, got {other:?}"),
    }
    let oblique = Camera::new(
        spec.pinhole(),
        Pose {
            x,
            y: y - 50.0,
            alt: 80.0,
            ..Pose::default()
        },
    );
    let base = oblique.project([x, y - half, 0.0]).unwrap();
    let top = oblique.project([x, y - half, h]).unwrap();
    assert!(
        top.1 < base.1 - 5.0,
        "roof edge above its base: {top:?} vs {base:?}"
    );
    let img = render_drone(
        &cache,
        spec.pinhole(),
        oblique.pose,
        &SensorParams::clean(),
        &[2],
    );
    let mid = ((top.1 + base.1) / 2.0) as usize * w + x_px(top.0);
    assert!(
        magenta(&img[mid * 3..mid * 3 + 3]),
        "the wall between roof edge and base is visible"
    );
}

fn world_index(cache: &TileCache<'_>) -> u32 {
    let w = cache.scene(Vintage::Drone).world;
    (w.buildings.len() - 1) as u32
}

fn x_px(x: f64) -> usize {
    x as usize
}
