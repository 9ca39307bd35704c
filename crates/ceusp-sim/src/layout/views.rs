//! Rendering a location's images: the orthophoto tiles its views read, its satellite
//! crops (two vintages per height) and its drone frames, developed by the sensor model.
//! Nothing is written here (see the writer).

use std::collections::BTreeSet;

use super::{drone_cameras, DatasetSpec, Location};
use crate::appearance::Vintage;
use crate::camera::{Camera, Pinhole, Pose};
use crate::render::{
    self, drone_rect, satellite_rect, view_rect, FarField, Relief, TileCache, TileKey,
};
use crate::rng::Rng;
use crate::sensor::{self, SensorParams};

/// The rendered images of one location (RGB8, row-major).
#[derive(Clone, Debug)]
pub struct LocationImages {
    /// Satellite crops `[height][vintage]` (current, old).
    pub satellite: [[Vec<u8>; 2]; 3],
    /// Drone images per height, with their cameras and sensor settings.
    pub drone: [(Vec<u8>, Camera, SensorParams); 3],
}

/// The tile keys a location's views read.
pub fn tile_keys(
    spec: &DatasetSpec,
    cache: &TileCache<'_>,
    loc: &Location,
    keys: &mut BTreeSet<TileKey>,
) {
    let crop = spec.sat_crop_px.iter().copied().max().unwrap_or(0);
    let r = satellite_rect(&spec.ortho, loc.x, loc.y, crop);
    keys.extend(cache.keys_for(Vintage::Current, r));
    keys.extend(cache.keys_for(Vintage::Old, r));
    for cam in drone_cameras(spec, loc) {
        let rect = match cam.gimbal {
            None => drone_rect(&cam),
            Some(_) => view_rect(&cam, &FarField::for_altitude(cam.pose.alt), spec.area_m),
        };
        keys.extend(cache.keys_for(Vintage::Drone, rect));
    }
}

/// Renders a drone frame with a pose (tiles must be resident) and develops it.
pub fn render_drone(
    cache: &TileCache<'_>,
    pinhole: Pinhole,
    pose: Pose,
    sensor: &SensorParams,
    noise_key: &[u64],
) -> Vec<u8> {
    render_camera(
        cache,
        &Camera::new(pinhole, pose),
        sensor,
        noise_key,
        Relief::Scene,
    )
}

/// Renders a drone frame from a camera (tiles must be resident) and develops it. Gimbal
/// cameras get the oblique far-field rule ([`FarField::for_altitude`]).
pub fn render_camera(
    cache: &TileCache<'_>,
    cam: &Camera,
    sensor: &SensorParams,
    noise_key: &[u64],
    relief: Relief,
) -> Vec<u8> {
    let scene = cache.scene(Vintage::Drone);
    let far = cam.gimbal.map(|_| FarField::for_altitude(cam.pose.alt));
    let mosaic = cache.mosaic(Vintage::Drone);
    let raw = render::drone_view_with(&scene, &mosaic, cam, far.as_ref(), relief);
    let mut rng = Rng::keyed(cache.scene(Vintage::Drone).world.config.seed, noise_key);
    sensor::develop(
        raw,
        cam.intrinsics.width as usize,
        cam.intrinsics.height as usize,
        sensor,
        &mut rng,
    )
}

/// Renders a location's nine images (its tiles must be resident).
pub fn render_location(
    spec: &DatasetSpec,
    cache: &TileCache<'_>,
    loc: &Location,
) -> LocationImages {
    let sat = |h: usize, v: Vintage| {
        render::satellite_view(
            &cache.mosaic(v),
            loc.x,
            loc.y,
            spec.sat_crop_px[h],
            spec.sat_px,
        )
    };
    let satellite = [0, 1, 2].map(|h| [sat(h, Vintage::Current), sat(h, Vintage::Old)]);
    let cams = drone_cameras(spec, loc);
    let drone = [0usize, 1, 2].map(|h| {
        let mut r = Rng::keyed(spec.seed, &[0x5e75, loc.index as u64, h as u64]);
        let params = SensorParams::draw(&mut r);
        let img = render_camera(
            cache,
            &cams[h],
            &params,
            &[0x4015e, loc.index as u64, h as u64],
            spec.relief,
        );
        (img, cams[h], params)
    });
    LocationImages { satellite, drone }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::appearance::Style;
    use crate::layout::spec::small_spec;
    use crate::layout::{gps_entries, plan_locations, Preset};
    use crate::world::World;

    /// Mean RGB of one location's nine images (two satellite vintages and the drone).
    fn mean_colour(spec: &DatasetSpec, world: &World, loc: &Location) -> [f64; 3] {
        let mut cache = TileCache::with_style(world, spec.ortho, &spec.appearance());
        let mut keys = BTreeSet::new();
        tile_keys(spec, &cache, loc, &mut keys);
        cache.retain_exactly(&keys);
        let imgs = render_location(spec, &cache, loc);
        let mut acc = [0.0f64; 3];
        let mut n = 0usize;
        let all = imgs
            .satellite
            .iter()
            .flatten()
            .chain(imgs.drone.iter().map(|d| &d.0));
        for img in all {
            for p in img.chunks_exact(3) {
                for k in 0..3 {
                    acc[k] += p[k] as f64;
                }
                n += 1;
            }
        }
        acc.map(|v| v / n as f64)
    }

    #[test]
    fn styles_change_the_look_not_the_layout() {
        let base = small_spec(5);
        let world = World::generate(base.world_config());
        let locs = plan_locations(&base).unwrap();
        let loc = &locs[3];
        let means: Vec<[f64; 3]> = (0..Style::COUNT)
            .map(|style| {
                mean_colour(
                    &DatasetSpec {
                        style,
                        ..base.clone()
                    },
                    &world,
                    loc,
                )
            })
            .collect();
        for (i, a) in means.iter().enumerate() {
            for b in &means[i + 1..] {
                let d: f64 = (0..3).map(|k| (a[k] - b[k]).abs()).sum();
                assert!(d > 12.0, "styles too alike: {means:?}");
            }
        }
        // The held-out arid style is sandy and warm: red above blue by a margin.
        let arid = means[3];
        assert!(arid[0] - arid[2] > 20.0, "{arid:?}");
        // Same locations and GPS whatever the style.
        let s3 = DatasetSpec {
            style: 3,
            ..base.clone()
        };
        assert_eq!(plan_locations(&s3).unwrap(), locs);
        assert_eq!(gps_entries(&s3, loc), gps_entries(&base, loc));
    }

    #[test]
    fn oblique_view_rect_covers_every_hit() {
        let spec = DatasetSpec {
            oblique_deg: Some((55.0, 60.0)),
            any_heading: true,
            ..DatasetSpec::preset(Preset::Tiny, 2)
        };
        let world = World::generate(spec.world_config());
        let cache = TileCache::new(&world, spec.ortho);
        let scene = cache.scene(Vintage::Drone);
        for loc in plan_locations(&spec).unwrap().iter().step_by(4) {
            for cam in drone_cameras(&spec, loc) {
                let far = FarField::for_altitude(cam.pose.alt);
                let r = view_rect(&cam, &far, spec.area_m);
                let mut sky = 0;
                for j in (0..spec.drone_px).step_by(7) {
                    for i in (0..spec.drone_px).step_by(7) {
                        let d = cam.ray(i as f64 + 0.5, j as f64 + 0.5);
                        let hn = (d[0] * d[0] + d[1] * d[1]).sqrt();
                        match scene.cast_within(cam.centre(), d, far.max_dist_m / hn) {
                            Some(render::Hit::Top(p)) | Some(render::Hit::Facade { p, .. }) => {
                                let inside_world = (0.0..=spec.area_m).contains(&p[0])
                                    && (0.0..=spec.area_m).contains(&p[1]);
                                let inside_rect =
                                    p[0] >= r.0 && p[0] <= r.2 && p[1] >= r.1 && p[1] <= r.3;
                                assert!(!inside_world || inside_rect, "{p:?} {r:?}");
                            }
                            None => sky += 1,
                        }
                    }
                }
                // At 55–60° off nadir the top of the frame is above the horizon.
                assert!(sky > 0);
            }
        }
    }
}
