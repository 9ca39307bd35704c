//! The ground view: the plan that warps a posed frame into a north-up nadir view of a
//! ground square, its pixel ↔ ground mappings and the fixed-point bilinear warp.

use super::camera::Lens;
use super::pose::{apply, below_horizon, mul, norm3, transpose};
use super::*;
use crate::geo::{GeoPoint, LocalFrame, LocalPoint};

/// The rectification plan for one frame: a north-up nadir view, `out_px`×`out_px`, of a
/// `footprint_m`×`footprint_m` ground square centred on the ground point seen at the
/// principal point.
///
/// Output pixel (i, j)'s centre is the ground point, relative to that centre point,
/// east = (i + 0.5 − out_px/2)·footprint_m/out_px, north = −(j + 0.5 − out_px/2)·footprint_m/out_px.
/// Ground coordinates in the methods are metres east/north of the drone's nadir point.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct GroundView {
    lens: Lens,
    pose: GimbalPose,
    /// Camera-to-world rotation.
    rot: Mat3,
    /// World-to-camera rotation (the transpose).
    rot_t: Mat3,
    /// Image-centre ground point, metres east/north of the nadir point.
    centre: (f64, f64),
    footprint_m: f64,
    out_px: u32,
    /// Output pixel (i, j, 1) → camera-frame vector towards its ground point.
    out_to_cam: Mat3,
}

impl GroundView {
    /// Plans the rectification of frames from `camera` at `pose` into an `out_px`×`out_px`
    /// view of a `footprint_m` ground square.
    ///
    /// Fails on an invalid pose, camera or size, when any point of the image border is
    /// less than [`MIN_DEPRESSION_DEG`] below the horizon ([`RectifyError::HorizonInView`]),
    /// or when the image-centre ray or a footprint corner does not meet the ground in
    /// front of the camera that far below the horizon ([`RectifyError::GroundNotHit`]).
    pub fn new(
        camera: &CameraModel,
        pose: &GimbalPose,
        footprint_m: f64,
        out_px: u32,
    ) -> Result<Self, RectifyError> {
        let rot = pose.camera_to_world()?;
        if !footprint_m.is_finite() {
            return Err(RectifyError::NonFinite);
        }
        if footprint_m <= 0.0 || out_px == 0 {
            return Err(RectifyError::BadFootprint);
        }
        let lens = Lens::new(camera)?;
        let mut view = GroundView {
            lens,
            pose: *pose,
            rot,
            rot_t: transpose(&rot),
            centre: (0.0, 0.0),
            footprint_m,
            out_px,
            out_to_cam: [[0.0; 3]; 3],
        };

        // No part of the image border may be near or above the horizon.
        let (w, h) = (camera.width as f64, camera.height as f64);
        let n = EDGE_SAMPLES as f64;
        for k in 0..EDGE_SAMPLES {
            let t = k as f64 / n;
            for (u, v) in [
                (w * t, 0.0),
                (w, h * t),
                (w * (1.0 - t), h),
                (0.0, h * (1.0 - t)),
            ] {
                let (xu, yu) = view.lens.unproject(u, v)?;
                if !below_horizon(apply(&rot, [xu, yu, 1.0])) {
                    return Err(RectifyError::HorizonInView);
                }
            }
        }

        // The principal point's ray (the optical axis) fixes the footprint's centre.
        view.centre = view.ground_of_ray([rot[0][2], rot[1][2], rot[2][2]])?;

        // The footprint's corners must be in front of the camera, well below the horizon.
        // The region of valid ground points is convex, so the whole square then is.
        let half = footprint_m / 2.0;
        for (de, dn) in [(-half, -half), (half, -half), (-half, half), (half, half)] {
            view.pixel_of_ground(view.centre.0 + de, view.centre.1 + dn)
                .map_err(|_| RectifyError::GroundNotHit)?;
        }

        // Output pixel (i, j) → world point: an affine map, then the rotation.
        let s = footprint_m / out_px as f64;
        let o = 0.5 - out_px as f64 / 2.0;
        let to_world = [
            [s, 0.0, view.centre.0 + o * s],
            [0.0, -s, view.centre.1 - o * s],
            [0.0, 0.0, -pose.agl_m],
        ];
        view.out_to_cam = mul(&view.rot_t, &to_world);

        let last = out_px - 1;
        for (i, j) in [(0, 0), (last, 0), (0, last), (last, last)] {
            view.source_of_output(i, j)?;
        }
        Ok(view)
    }

    /// The camera.
    pub fn camera(&self) -> &CameraModel {
        &self.lens.cam
    }

    /// The pose.
    pub fn pose(&self) -> &GimbalPose {
        &self.pose
    }

    /// Side of the output view, px.
    pub fn out_px(&self) -> u32 {
        self.out_px
    }

    /// Side of the ground footprint, metres.
    pub fn footprint_m(&self) -> f64 {
        self.footprint_m
    }

    /// Ground size of one output pixel, metres.
    pub fn metres_per_px(&self) -> f64 {
        self.footprint_m / self.out_px as f64
    }

    /// How finely the frame samples the footprint cut into `cells`×`cells` cells (the
    /// model's input grid): frame pixels per cell along the coarsest direction, at the
    /// worst of a 9 × 9 lattice of footprint points (the far edge of an oblique view).
    /// Below 1 the warp has to invent detail there: the camera needs more pixels, a
    /// smaller off-nadir angle or a smaller footprint. Nadir frames of the footprint give
    /// `frame width / cells`.
    pub fn frame_px_per_cell(&self, cells: u32) -> Result<f64, RectifyError> {
        if cells == 0 {
            return Err(RectifyError::BadFootprint);
        }
        let cell = self.footprint_m / cells as f64;
        // Central differences a hundredth of a cell wide, scaled to one cell.
        let h = cell / 100.0;
        let half = self.footprint_m / 2.0;
        let mut worst = f64::INFINITY;
        for a in 0..SAMPLING_LATTICE {
            for b in 0..SAMPLING_LATTICE {
                let t = |k: usize| (k as f64 / (SAMPLING_LATTICE - 1) as f64 - 0.5) * 2.0 * half;
                let (e, n) = (self.centre.0 + t(a), self.centre.1 + t(b));
                let d = |de: f64, dn: f64| -> Result<(f64, f64), RectifyError> {
                    let p = self.pixel_of_ground(e + de, n + dn)?;
                    let q = self.pixel_of_ground(e - de, n - dn)?;
                    let k = cell / (2.0 * h);
                    Ok(((p.0 - q.0) * k, (p.1 - q.1) * k))
                };
                let (east, north) = (d(h, 0.0)?, d(0.0, h)?);
                // The smaller singular value of the 2 × 2 Jacobian [east north].
                let sum = east.0 * east.0 + east.1 * east.1 + north.0 * north.0 + north.1 * north.1;
                let det = libm::fabs(east.0 * north.1 - east.1 * north.0);
                let root = libm::sqrt((sum * sum - 4.0 * det * det).max(0.0));
                let largest = libm::sqrt((sum + root) / 2.0);
                let smallest = if largest > 0.0 { det / largest } else { 0.0 };
                worst = worst.min(smallest);
            }
        }
        if worst.is_finite() {
            Ok(worst)
        } else {
            Err(RectifyError::NonFinite)
        }
    }

    /// Where the image-centre ground point (the footprint's centre) lies relative to the
    /// drone's nadir point: (east, north), metres.
    pub fn centre_offset_m(&self) -> (f64, f64) {
        self.centre
    }

    /// The drone's own position from the geographic position of the footprint's centre
    /// (e.g. a localization fix on the rectified view): the matched point minus
    /// [`centre_offset_m`](Self::centre_offset_m), in the equirectangular
    /// [`LocalFrame`] about the matched point.
    pub fn drone_position(&self, matched: GeoPoint) -> GeoPoint {
        LocalFrame::new(matched).to_geo(LocalPoint {
            east_m: -self.centre.0,
            north_m: -self.centre.1,
        })
    }

    /// Ground point (metres east/north of the nadir point) → source pixel (continuous
    /// coordinates, distortion applied; may lie outside the image).
    pub fn pixel_of_ground(&self, east_m: f64, north_m: f64) -> Result<(f64, f64), RectifyError> {
        if !(east_m.is_finite() && north_m.is_finite()) {
            return Err(RectifyError::NonFinite);
        }
        let p = [east_m, north_m, -self.pose.agl_m];
        if !below_horizon(p) {
            return Err(RectifyError::GroundNotHit);
        }
        self.pixel_of_camera(apply(&self.rot_t, p))
    }

    /// Source pixel → the ground point its ray meets (metres east/north of the nadir point).
    pub fn ground_of_pixel(&self, u: f64, v: f64) -> Result<(f64, f64), RectifyError> {
        if !(u.is_finite() && v.is_finite()) {
            return Err(RectifyError::NonFinite);
        }
        let (xu, yu) = self.lens.unproject(u, v)?;
        self.ground_of_ray(apply(&self.rot, [xu, yu, 1.0]))
    }

    /// Output pixel (i, j)'s centre → its ground point (metres east/north of the nadir point).
    pub fn ground_of_output(&self, i: u32, j: u32) -> Result<(f64, f64), RectifyError> {
        if i >= self.out_px || j >= self.out_px {
            return Err(RectifyError::OutputPixel);
        }
        let s = self.metres_per_px();
        let o = 0.5 - self.out_px as f64 / 2.0;
        Ok((
            self.centre.0 + (i as f64 + o) * s,
            self.centre.1 - (j as f64 + o) * s,
        ))
    }

    /// Output pixel (i, j)'s centre → source pixel (continuous coordinates; may lie
    /// outside the image). Finite for every pixel of the view.
    pub fn source_of_output(&self, i: u32, j: u32) -> Result<(f64, f64), RectifyError> {
        if i >= self.out_px || j >= self.out_px {
            return Err(RectifyError::OutputPixel);
        }
        self.pixel_of_camera(apply(&self.out_to_cam, [i as f64, j as f64, 1.0]))
    }

    /// Output pixel (i, j)'s centre, raised `height_m` above the ground plane (a roof, a
    /// crown: a height model's value there) → source pixel. A point at or above the
    /// camera's height, or not well below the horizon, is [`RectifyError::GroundNotHit`].
    pub fn source_of_output_at(
        &self,
        i: u32,
        j: u32,
        height_m: f64,
    ) -> Result<(f64, f64), RectifyError> {
        if !height_m.is_finite() {
            return Err(RectifyError::NonFinite);
        }
        let (e, n) = self.ground_of_output(i, j)?;
        if !below_horizon([e, n, height_m - self.pose.agl_m]) {
            return Err(RectifyError::GroundNotHit);
        }
        // The ground point's camera vector plus the height along the world's up axis
        // (linear in the height, so height 0 is `source_of_output` exactly).
        let mut c = apply(&self.out_to_cam, [i as f64, j as f64, 1.0]);
        for (ck, rk) in c.iter_mut().zip(&self.rot_t) {
            *ck += height_m * rk[2];
        }
        self.pixel_of_camera(c)
    }

    /// [`warp_rgb8`](Self::warp_rgb8) over a height model: output pixel (i, j) samples the
    /// frame where the camera sees the surface point `heights[j·out_px + i]` metres above
    /// the ground plane, so roofs and crowns land on their footprints, as in a true
    /// orthophoto. Occlusion is not modelled: ground hidden behind a taller surface takes
    /// that surface's colour. Heights of 0 give `warp_rgb8`'s bytes.
    pub fn warp_rgb8_over(
        &self,
        src: &[u8],
        src_w: u32,
        src_h: u32,
        heights: &[f32],
        dst: &mut [u8],
    ) -> Result<(), RectifyError> {
        if src_w != self.lens.cam.width || src_h != self.lens.cam.height {
            return Err(RectifyError::FrameSize);
        }
        let n = self.out_px as usize;
        let src_len = (src_w as usize)
            .checked_mul(src_h as usize)
            .and_then(|m| m.checked_mul(3));
        let dst_len = n.checked_mul(n).and_then(|m| m.checked_mul(3));
        if src_len != Some(src.len())
            || dst_len != Some(dst.len())
            || heights.len() * 3 != dst.len()
        {
            return Err(RectifyError::BufferSize);
        }
        for (k, (out, &h)) in dst.chunks_exact_mut(3).zip(heights).enumerate() {
            let (i, j) = ((k % n) as u32, (k / n) as u32);
            let rgb = match self.source_of_output_at(i, j, h as f64) {
                Ok((x, y)) => sample_rgb8(src, src_w, src_h, x, y),
                Err(_) => [0; 3],
            };
            out.copy_from_slice(&rgb);
        }
        Ok(())
    }

    /// Warps an interleaved RGB8 frame (`src_w`×`src_h`, the camera's size) into the
    /// `out_px`×`out_px` RGB8 view `dst`.
    ///
    /// Bilinear interpolation between pixel centres with [`WEIGHT_BITS`]-bit fixed-point
    /// weights, rounded half up. Border rule: a source position inside the image
    /// rectangle [0, width]×[0, height] is sampled with its neighbours clamped to the
    /// image (edge pixels replicate out to the image's edge); a position outside it is
    /// black (0, 0, 0).
    pub fn warp_rgb8(
        &self,
        src: &[u8],
        src_w: u32,
        src_h: u32,
        dst: &mut [u8],
    ) -> Result<(), RectifyError> {
        if src_w != self.lens.cam.width || src_h != self.lens.cam.height {
            return Err(RectifyError::FrameSize);
        }
        let src_len = (src_w as usize)
            .checked_mul(src_h as usize)
            .and_then(|n| n.checked_mul(3));
        let n = self.out_px as usize;
        let dst_len = n.checked_mul(n).and_then(|m| m.checked_mul(3));
        if src_len != Some(src.len()) || dst_len != Some(dst.len()) {
            return Err(RectifyError::BufferSize);
        }
        for (k, out) in dst.chunks_exact_mut(3).enumerate() {
            let (i, j) = ((k % n) as u32, (k / n) as u32);
            let rgb = match self.source_of_output(i, j) {
                Ok((x, y)) => sample_rgb8(src, src_w, src_h, x, y),
                Err(_) => [0; 3],
            };
            out.copy_from_slice(&rgb);
        }
        Ok(())
    }

    /// Camera-frame vector → pixel; the point must be in front of the camera.
    fn pixel_of_camera(&self, c: [f64; 3]) -> Result<(f64, f64), RectifyError> {
        if !(c[2] > 0.0 && c[2] >= 1e-12 * norm3(c)) {
            return Err(RectifyError::GroundNotHit);
        }
        let (u, v) = self.lens.project(c[0] / c[2], c[1] / c[2]);
        if !(u.is_finite() && v.is_finite()) {
            return Err(RectifyError::GroundNotHit);
        }
        Ok((u, v))
    }

    /// World direction from the camera → ground point (east, north).
    fn ground_of_ray(&self, d: [f64; 3]) -> Result<(f64, f64), RectifyError> {
        if !below_horizon(d) {
            return Err(RectifyError::GroundNotHit);
        }
        let t = self.pose.agl_m / -d[2];
        let (e, n) = (t * d[0], t * d[1]);
        if !(e.is_finite() && n.is_finite()) {
            return Err(RectifyError::GroundNotHit);
        }
        Ok((e, n))
    }
}

/// Bilinear RGB8 sample at continuous position (x, y); see [`GroundView::warp_rgb8`].
/// `src` holds exactly `w`×`h`×3 bytes (checked by the caller; out-of-range reads give
/// black rather than a panic).
fn sample_rgb8(src: &[u8], w: u32, h: u32, x: f64, y: f64) -> [u8; 3] {
    if !(x >= 0.0 && x <= w as f64 && y >= 0.0 && y <= h as f64) {
        return [0; 3];
    }
    const ONE: i64 = 1 << WEIGHT_BITS;
    let scale = ONE as f64;
    // Quantise, round half up, then move to pixel-centre coordinates (−0.5 px).
    let qx = libm::floor(x * scale + 0.5) as i64 - ONE / 2;
    let qy = libm::floor(y * scale + 0.5) as i64 - ONE / 2;
    let (x0, y0) = (qx >> WEIGHT_BITS, qy >> WEIGHT_BITS);
    let (wx, wy) = ((qx & (ONE - 1)) as u32, (qy & (ONE - 1)) as u32);
    let (wmax, hmax) = (w as i64 - 1, h as i64 - 1);
    let xs = [x0.clamp(0, wmax) as usize, (x0 + 1).clamp(0, wmax) as usize];
    let ys = [y0.clamp(0, hmax) as usize, (y0 + 1).clamp(0, hmax) as usize];
    let one = ONE as u32;
    let weights = [
        (one - wx) * (one - wy),
        wx * (one - wy),
        (one - wx) * wy,
        wx * wy,
    ];
    let corners = [
        (xs[0], ys[0]),
        (xs[1], ys[0]),
        (xs[0], ys[1]),
        (xs[1], ys[1]),
    ];
    let mut acc = [0u32; 3];
    for ((cx, cy), wgt) in corners.into_iter().zip(weights) {
        let at = (cy * w as usize + cx) * 3;
        let Some(px) = src.get(at..at + 3) else {
            return [0; 3];
        };
        for (a, &p) in acc.iter_mut().zip(px) {
            *a += p as u32 * wgt;
        }
    }
    let half = 1u32 << (2 * WEIGHT_BITS - 1);
    acc.map(|a| ((a + half) >> (2 * WEIGHT_BITS)) as u8)
}

#[cfg(test)]
mod tests {
    use super::super::test_support::{cam, cam_distorted, pose};
    use super::*;
    use crate::geo::haversine_m;
    use rand_xoshiro::rand_core::{Rng as _, SeedableRng as _};
    use rand_xoshiro::SplitMix64;
    #[test]
    fn frame_pixels_per_cell_nadir_oblique_and_frame_size() {
        let agl = 90.0;
        let view = |px: u32, pitch: f64| {
            let c = CameraModel::from_hfov(px, px, 77.32).unwrap();
            let p = GimbalPose {
                pitch_deg: pitch,
                ..GimbalPose::nadir(agl)
            };
            GroundView::new(&c, &p, px as f64 * agl / c.fx, px).unwrap()
        };
        // Looking straight down at its own footprint: the frame's width per cell.
        let nadir = view(512, -90.0).frame_px_per_cell(224).unwrap();
        assert!((nadir - 512.0 / 224.0).abs() < 1e-6, "{nadir}");
        // At 45° the far edge is coarsest: at most the along-range density at its centre
        // (1.8 heights out, 15.95° below the axis), v = f·tan(θ − 45°).
        let oblique = view(512, -45.0).frame_px_per_cell(224).unwrap();
        let f = 256.0 / (77.32f64 / 2.0).to_radians().tan();
        let (x, cell) = (1.8 * agl, 1.6 * agl / 224.0);
        let phi = (x / agl).atan() - core::f64::consts::FRAC_PI_4;
        let along = f / (phi.cos() * phi.cos()) * agl / (agl * agl + x * x) * cell;
        assert!(
            oblique <= along + 1e-9 && oblique > 0.8 * along,
            "{oblique} vs {along}"
        );
        assert!(oblique < 1.0 && nadir > 2.0);
        // Twice the pixels on the same field of view: twice the density everywhere.
        let twice = view(1024, -45.0).frame_px_per_cell(224).unwrap();
        assert!(
            (twice - 2.0 * oblique).abs() < 1e-6 * twice,
            "{twice} vs {oblique}"
        );
        assert_eq!(
            view(512, -45.0).frame_px_per_cell(0),
            Err(RectifyError::BadFootprint)
        );
    }

    #[test]
    fn nadir_axes_on_a_non_square_frame() {
        let c = cam();
        let v = GroundView::new(&c, &GimbalPose::nadir(100.0), 50.0, 64).unwrap();
        assert_eq!(v.centre_offset_m(), (0.0, 0.0));
        let (e, n) = v.ground_of_pixel(c.cx + 100.0, c.cy).unwrap();
        assert!((e - 100.0 * 100.0 / c.fx).abs() < 1e-9 && n.abs() < 1e-9);
        let (e, n) = v.ground_of_pixel(c.cx, c.cy + 100.0).unwrap();
        assert!(e.abs() < 1e-9 && (n + 100.0 * 100.0 / c.fy).abs() < 1e-9);
    }

    #[test]
    #[cfg_attr(miri, ignore = "40 s under Miri; safe code, covered natively")]
    fn nadir_identity_mapping() {
        let c = CameraModel::from_hfov(64, 64, 70.0).unwrap();
        let agl = 120.0;
        let footprint = 64.0 * agl / c.fx;
        for out in [64u32, 32, 16, 7] {
            let v = GroundView::new(&c, &GimbalPose::nadir(agl), footprint, out).unwrap();
            let scale = 64.0 / out as f64;
            for j in 0..out {
                for i in 0..out {
                    let (x, y) = v.source_of_output(i, j).unwrap();
                    assert!((x - (i as f64 + 0.5) * scale).abs() < 1e-9, "{i} {j} {x}");
                    assert!((y - (j as f64 + 0.5) * scale).abs() < 1e-9, "{i} {j} {y}");
                }
            }
        }
    }

    /// Straight down, a point `h` above the ground at ground offset (e, n) is seen where
    /// the ground point (e, n)·agl/(agl − h) would be: the relief displacement that the
    /// height model undoes.
    #[test]
    fn raised_points_project_with_their_relief_displacement() {
        let c = CameraModel::from_hfov(64, 64, 70.0).unwrap();
        let agl = 100.0;
        let v = GroundView::new(&c, &GimbalPose::nadir(agl), 64.0 * agl / c.fx, 64).unwrap();
        for (i, j, h) in [(5u32, 9u32, 20.0), (60, 3, 45.5), (31, 31, 10.0)] {
            let (e, n) = v.ground_of_output(i, j).unwrap();
            let k = agl / (agl - h);
            let want = v.pixel_of_ground(e * k, n * k).unwrap();
            let got = v.source_of_output_at(i, j, h).unwrap();
            assert!(
                (got.0 - want.0).abs() < 1e-9 && (got.1 - want.1).abs() < 1e-9,
                "{got:?} {want:?}"
            );
            assert_eq!(v.source_of_output_at(i, j, 0.0), v.source_of_output(i, j));
        }
        // At or above the camera, or not a number: typed errors.
        assert_eq!(
            v.source_of_output_at(3, 3, agl),
            Err(RectifyError::GroundNotHit)
        );
        assert_eq!(
            v.source_of_output_at(3, 3, f64::NAN),
            Err(RectifyError::NonFinite)
        );
        assert_eq!(
            v.source_of_output_at(64, 3, 1.0),
            Err(RectifyError::OutputPixel)
        );
    }

    #[test]
    #[cfg_attr(miri, ignore = "safe code, covered natively")]
    fn flat_heights_warp_as_the_ground_plane() {
        let c = CameraModel::from_hfov(48, 40, 70.0).unwrap();
        let v = GroundView::new(&c, &pose(-50.0, 2.0, 33.0, 90.0), 60.0, 24).unwrap();
        let mut rng = SplitMix64::seed_from_u64(7);
        let src: Vec<u8> = (0..48 * 40 * 3)
            .map(|_| (rng.next_u64() >> 56) as u8)
            .collect();
        let (mut flat, mut over) = (vec![0u8; 24 * 24 * 3], vec![1u8; 24 * 24 * 3]);
        v.warp_rgb8(&src, 48, 40, &mut flat).unwrap();
        v.warp_rgb8_over(&src, 48, 40, &[0.0; 24 * 24], &mut over)
            .unwrap();
        assert_eq!(flat, over);
        assert_eq!(
            v.warp_rgb8_over(&src, 48, 40, &[0.0; 24 * 23], &mut over),
            Err(RectifyError::BufferSize)
        );
    }

    #[test]
    #[cfg_attr(miri, ignore = "75 s under Miri; safe code, covered natively")]
    fn nadir_identity_warp_is_bit_exact() {
        let c = CameraModel::from_hfov(64, 64, 70.0).unwrap();
        let agl = 80.0;
        let v = GroundView::new(&c, &GimbalPose::nadir(agl), 64.0 * agl / c.fx, 64).unwrap();
        let mut rng = SplitMix64::seed_from_u64(0x1234_5678);
        let src: Vec<u8> = (0..64 * 64 * 3)
            .map(|_| (rng.next_u64() >> 56) as u8)
            .collect();
        let mut dst = vec![0u8; 64 * 64 * 3];
        v.warp_rgb8(&src, 64, 64, &mut dst).unwrap();
        assert_eq!(src, dst);
    }

    #[test]
    #[cfg_attr(miri, ignore = "70 s under Miri; safe code, covered natively")]
    fn yaw_90_top_centre_goes_right() {
        let c = CameraModel::from_hfov(64, 64, 70.0).unwrap();
        let agl = 100.0;
        let v = GroundView::new(&c, &pose(-90.0, 0.0, 90.0, agl), 64.0 * agl / c.fx, 64).unwrap();
        // A white pixel at the top centre of the frame (image up = east) ...
        let mut src = vec![0u8; 64 * 64 * 3];
        let at = (3 * 64 + 31) * 3;
        src[at..at + 3].copy_from_slice(&[255, 128, 7]);
        let mut dst = vec![0u8; 64 * 64 * 3];
        v.warp_rgb8(&src, 64, 64, &mut dst).unwrap();
        // ... lands at the right centre of the north-up view, and nowhere else.
        let mut expected = vec![0u8; 64 * 64 * 3];
        let at = (31 * 64 + 60) * 3;
        expected[at..at + 3].copy_from_slice(&[255, 128, 7]);
        assert_eq!(dst, expected);
    }

    #[test]
    fn oblique_45_centre_offset_along_heading() {
        for (yaw, e, n) in [
            (0.0, 0.0, 1.0),
            (90.0, 1.0, 0.0),
            (180.0, 0.0, -1.0),
            (-90.0, -1.0, 0.0),
        ] {
            let v = GroundView::new(&cam(), &pose(-45.0, 7.0, yaw, 100.0), 40.0, 32).unwrap();
            let (oe, on) = v.centre_offset_m();
            assert!(
                (oe - 100.0 * e).abs() < 1e-9 && (on - 100.0 * n).abs() < 1e-9,
                "{yaw}: {oe} {on}"
            );
        }
        let v = GroundView::new(&cam(), &pose(-60.0, 0.0, 0.0, 100.0), 40.0, 32).unwrap();
        let (_, on) = v.centre_offset_m();
        assert!((on - 100.0 / 60f64.to_radians().tan()).abs() < 1e-9);
        // The centre output pixels straddle the centre point.
        let (ge, gn) = v.ground_of_output(16, 16).unwrap();
        assert!((ge - 40.0 / 64.0).abs() < 1e-9 && (gn - on + 40.0 / 64.0).abs() < 1e-9);
    }

    #[test]
    fn drone_position_undoes_the_offset() {
        let matched = GeoPoint::from_degrees(30.32, 120.36).unwrap();
        let v = GroundView::new(&cam(), &GimbalPose::nadir(100.0), 50.0, 32).unwrap();
        assert_eq!(v.drone_position(matched), matched);
        let v = GroundView::new(&cam(), &pose(-45.0, 0.0, 0.0, 100.0), 50.0, 32).unwrap();
        let drone = v.drone_position(matched);
        assert!((haversine_m(drone, matched) - 100.0).abs() < 0.05);
        assert!(drone.lat_e7() < matched.lat_e7());
        assert!((drone.lon_e7() - matched.lon_e7()).abs() <= 1);
    }

    #[test]
    fn errors() {
        let c = cam();
        let new = |p: GimbalPose, fp: f64, out: u32| GroundView::new(&c, &p, fp, out);
        assert_eq!(
            new(pose(0.0, 0.0, 0.0, 100.0), 50.0, 32),
            Err(RectifyError::PitchAboveHorizon)
        );
        assert_eq!(
            new(pose(10.0, 0.0, 0.0, 100.0), 50.0, 32),
            Err(RectifyError::PitchAboveHorizon)
        );
        assert_eq!(
            new(pose(-91.0, 0.0, 0.0, 100.0), 50.0, 32),
            Err(RectifyError::BadPose)
        );
        assert_eq!(
            new(pose(-90.0, 0.0, 0.0, 0.0), 50.0, 32),
            Err(RectifyError::BadPose)
        );
        assert_eq!(
            new(pose(-90.0, 0.0, 0.0, -5.0), 50.0, 32),
            Err(RectifyError::BadPose)
        );
        assert_eq!(
            new(pose(-5.0, 0.0, 0.0, 100.0), 200.0, 64),
            Err(RectifyError::HorizonInView)
        );
        // 60° vertical FOV 4:3 (±23.4° vertically, ±30° horizontally): at pitch −30 the top
        // edge is 6.6° below the horizon; at −24 only 0.6°; rolled 90°, the side edge is at it.
        assert!(new(pose(-30.0, 0.0, 0.0, 100.0), 50.0, 32).is_ok());
        assert_eq!(
            new(pose(-24.0, 0.0, 0.0, 100.0), 50.0, 32),
            Err(RectifyError::HorizonInView)
        );
        assert_eq!(
            new(pose(-30.0, 90.0, 0.0, 100.0), 50.0, 32),
            Err(RectifyError::HorizonInView)
        );
        // Footprint corners 14 km away at 100 m: within 1° of the horizon.
        assert_eq!(
            new(pose(-45.0, 0.0, 0.0, 100.0), 20_000.0, 64),
            Err(RectifyError::GroundNotHit)
        );
        // Sizes.
        assert_eq!(
            new(GimbalPose::nadir(100.0), 0.0, 32),
            Err(RectifyError::BadFootprint)
        );
        assert_eq!(
            new(GimbalPose::nadir(100.0), -1.0, 32),
            Err(RectifyError::BadFootprint)
        );
        assert_eq!(
            new(GimbalPose::nadir(100.0), 50.0, 0),
            Err(RectifyError::BadFootprint)
        );
        for (w, h) in [(0, 480), (640, 0)] {
            let bad = CameraModel {
                width: w,
                height: h,
                ..c
            };
            assert_eq!(
                GroundView::new(&bad, &GimbalPose::nadir(100.0), 50.0, 32),
                Err(RectifyError::BadCamera)
            );
        }
        for bad in [
            CameraModel { fx: 0.0, ..c },
            CameraModel { fy: -1.0, ..c },
            CameraModel { cx: -0.5, ..c },
            CameraModel { cy: 481.0, ..c },
        ] {
            assert_eq!(bad.validate(), Err(RectifyError::BadCamera));
        }
        // Distortion: folds back inside the image, or absurd coefficients.
        assert_eq!(c.with_distortion(-0.6, 0.0), Err(RectifyError::Distortion));
        assert_eq!(c.with_distortion(200.0, 0.0), Err(RectifyError::Distortion));
        assert_eq!(c.with_distortion(0.0, -1.0), Err(RectifyError::Distortion));
        assert!(c.with_distortion(0.5, 0.5).is_ok());
        // Points.
        let v = new(pose(-45.0, 0.0, 0.0, 100.0), 50.0, 32).unwrap();
        assert_eq!(
            v.ground_of_pixel(320.0, -1e4),
            Err(RectifyError::GroundNotHit)
        );
        assert_eq!(
            v.pixel_of_ground(0.0, -200.0),
            Err(RectifyError::GroundNotHit)
        );
        assert_eq!(
            v.pixel_of_ground(f64::NAN, 0.0),
            Err(RectifyError::NonFinite)
        );
        assert_eq!(
            v.ground_of_pixel(0.0, f64::INFINITY),
            Err(RectifyError::NonFinite)
        );
        assert_eq!(v.source_of_output(32, 0), Err(RectifyError::OutputPixel));
        assert_eq!(v.ground_of_output(0, 32), Err(RectifyError::OutputPixel));
    }

    #[test]
    fn non_finite_fields() {
        let c = cam_distorted();
        let p = pose(-60.0, 3.0, 20.0, 100.0);
        assert!(GroundView::new(&c, &p, 50.0, 32).is_ok());
        for x in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            let cams = [
                CameraModel { fx: x, ..c },
                CameraModel { fy: x, ..c },
                CameraModel { cx: x, ..c },
                CameraModel { cy: x, ..c },
                CameraModel { k1: x, ..c },
                CameraModel { k2: x, ..c },
            ];
            for bad in cams {
                assert_eq!(
                    GroundView::new(&bad, &p, 50.0, 32),
                    Err(RectifyError::NonFinite)
                );
            }
            let poses = [
                GimbalPose { pitch_deg: x, ..p },
                GimbalPose { roll_deg: x, ..p },
                GimbalPose { yaw_deg: x, ..p },
                GimbalPose { agl_m: x, ..p },
            ];
            for bad in poses {
                assert_eq!(
                    GroundView::new(&c, &bad, 50.0, 32),
                    Err(RectifyError::NonFinite)
                );
            }
            assert_eq!(GroundView::new(&c, &p, x, 32), Err(RectifyError::NonFinite));
            assert_eq!(
                CameraModel::from_hfov(640, 480, x),
                Err(RectifyError::NonFinite)
            );
        }
    }

    #[test]
    fn buffer_checks() {
        let c = CameraModel::from_hfov(8, 6, 60.0).unwrap();
        let v = GroundView::new(&c, &GimbalPose::nadir(50.0), 20.0, 4).unwrap();
        let src = vec![0u8; 8 * 6 * 3];
        let mut dst = vec![0u8; 4 * 4 * 3];
        assert_eq!(v.warp_rgb8(&src, 8, 6, &mut dst), Ok(()));
        assert_eq!(
            v.warp_rgb8(&src[1..], 8, 6, &mut dst),
            Err(RectifyError::BufferSize)
        );
        assert_eq!(
            v.warp_rgb8(&src, 8, 6, &mut dst[3..]),
            Err(RectifyError::BufferSize)
        );
        let mut big = vec![0u8; 4 * 4 * 3 + 3];
        assert_eq!(
            v.warp_rgb8(&src, 8, 6, &mut big),
            Err(RectifyError::BufferSize)
        );
        assert_eq!(
            v.warp_rgb8(&src, 6, 8, &mut dst),
            Err(RectifyError::FrameSize)
        );
        assert_eq!(
            v.warp_rgb8(&src, 8, 5, &mut dst),
            Err(RectifyError::FrameSize)
        );
        use crate::Error;
        assert_eq!(
            RectifyError::BufferSize.kind(),
            crate::ErrorKind::DimensionMismatch
        );
        assert_eq!(
            RectifyError::FrameSize.kind(),
            crate::ErrorKind::DimensionMismatch
        );
        assert_eq!(
            RectifyError::HorizonInView.kind(),
            crate::ErrorKind::InvalidInput
        );
    }

    #[test]
    fn border_rule() {
        // Footprint 1.5 times the frame's own on 8 px: output i samples source
        // x = 2 + 0.75·(i − 3.5), so i = 0 and 7 fall outside the image.
        let c = CameraModel::from_hfov(4, 4, 70.0).unwrap();
        let v = GroundView::new(&c, &GimbalPose::nadir(10.0), 1.5 * 4.0 * 10.0 / c.fx, 8).unwrap();
        let src: Vec<u8> = (0..4 * 4 * 3).map(|k| 10 + 5 * k as u8).collect();
        let mut dst = vec![1u8; 8 * 8 * 3];
        v.warp_rgb8(&src, 4, 4, &mut dst).unwrap();
        let px = |i: usize, j: usize| &dst[(j * 8 + i) * 3..(j * 8 + i) * 3 + 3];
        let sp = |i: usize, j: usize| &src[(j * 4 + i) * 3..(j * 4 + i) * 3 + 3];
        assert_eq!(px(0, 0), [0, 0, 0]);
        assert_eq!(px(7, 3), [0, 0, 0]);
        assert_eq!(px(3, 0), [0, 0, 0]);
        // (0.125, 0.125) and (3.875, 3.875): inside the image, outside the centres'
        // square: the edge pixel replicates.
        assert_eq!(px(1, 1), sp(0, 0));
        assert_eq!(px(6, 6), sp(3, 3));
        assert_eq!(px(6, 1), sp(3, 0));
        // (0.875, 0.875): 3/8 of the way from pixel centre 0 to 1 in both directions.
        let expect: Vec<u8> = (0..3)
            .map(|ch| {
                let p = |x: usize, y: usize| src[(y * 4 + x) * 3 + ch] as f64;
                let val = 0.390625 * p(0, 0) + 0.234375 * (p(1, 0) + p(0, 1)) + 0.140625 * p(1, 1);
                libm::floor(val + 0.5) as u8
            })
            .collect();
        assert_eq!(px(2, 2), &expect[..]);
    }

    mod props {
        use super::*;
        use proptest::prelude::*;

        fn camera(distorted: bool) -> CameraModel {
            if distorted {
                cam_distorted()
            } else {
                cam()
            }
        }

        fn wild() -> impl Strategy<Value = f64> {
            prop_oneof![
                any::<f64>(),
                -1e3..1e3f64,
                Just(f64::NAN),
                Just(f64::INFINITY),
                Just(f64::NEG_INFINITY),
                Just(0.0),
                Just(1e308),
                Just(-1e-308),
            ]
        }

        /// Mostly a plausible value in `range`, sometimes anything.
        fn mostly(range: core::ops::Range<f64>) -> impl Strategy<Value = f64> {
            prop_oneof![9 => range, 1 => wild()]
        }

        proptest! {
            #![proptest_config(ProptestConfig::with_cases(if cfg!(miri) { 4 } else { 1024 }))]

            #[test]
            fn pixel_ground_pixel(
                pitch in -90.0..-40.0f64, yaw in -360.0..360.0f64, roll in -10.0..10.0f64,
                agl in 50.0..300.0f64, u in 0.0..640.0f64, v in 0.0..480.0f64, distorted: bool,
            ) {
                let view = GroundView::new(&camera(distorted), &pose(pitch, roll, yaw, agl), 30.0, 16).unwrap();
                let (e, n) = view.ground_of_pixel(u, v).unwrap();
                let (u2, v2) = view.pixel_of_ground(e, n).unwrap();
                prop_assert!((u2 - u).abs() < 1e-6 && (v2 - v).abs() < 1e-6, "{u} {v} -> {u2} {v2}");
            }

            #[test]
            fn ground_pixel_ground(
                pitch in -90.0..-40.0f64, yaw in -360.0..360.0f64, roll in -10.0..10.0f64,
                agl in 50.0..300.0f64, de in -0.6..0.6f64, dn in -0.6..0.6f64, distorted: bool,
            ) {
                let view = GroundView::new(&camera(distorted), &pose(pitch, roll, yaw, agl), 30.0, 16).unwrap();
                let (ce, cn) = view.centre_offset_m();
                let (e, n) = (ce + de * agl, cn + dn * agl);
                let (u, v) = view.pixel_of_ground(e, n).unwrap();
                let (e2, n2) = view.ground_of_pixel(u, v).unwrap();
                prop_assert!((e2 - e).abs() < 1e-6 && (n2 - n).abs() < 1e-6, "{e} {n} -> {e2} {n2}");
            }

            #[test]
            fn never_panics(
                pitch in mostly(-90.0..-50.0), roll in mostly(-20.0..20.0), yaw in wild(),
                agl in mostly(1.0..500.0), fx in mostly(5.0..60.0), fy in mostly(5.0..60.0),
                cx in mostly(0.0..4.0), cy in mostly(0.0..4.0), k1 in mostly(-0.5..0.5),
                k2 in mostly(-0.5..0.5), footprint in mostly(0.1..500.0),
                w in 0u32..10, h in 0u32..10, out in 0u32..10,
                probe in (wild(), wild()),
            ) {
                let c = CameraModel { width: w, height: h, fx, fy, cx, cy, k1, k2 };
                let p = pose(pitch, roll, yaw, agl);
                let _ = CameraModel::parse_spec("pinhole:1:1:1:1", w, h);
                if let Ok(view) = GroundView::new(&c, &p, footprint, out) {
                    let last = out - 1;
                    for (i, j) in [(0, 0), (last, 0), (0, last), (last, last)] {
                        let (x, y) = view.source_of_output(i, j).unwrap();
                        prop_assert!(x.is_finite() && y.is_finite());
                    }
                    let src = vec![200u8; (w * h * 3) as usize];
                    let mut dst = vec![0u8; (out * out * 3) as usize];
                    prop_assert!(view.warp_rgb8(&src, w, h, &mut dst).is_ok());
                    let probes = [view.ground_of_pixel(probe.0, probe.1), view.pixel_of_ground(probe.0, probe.1)];
                    for (a, b) in probes.into_iter().flatten() {
                        prop_assert!(a.is_finite() && b.is_finite());
                    }
                    let (oe, on) = view.centre_offset_m();
                    prop_assert!(oe.is_finite() && on.is_finite());
                    if let Ok(d) = view.frame_px_per_cell(out) {
                        prop_assert!(d.is_finite() && d >= 0.0);
                    }
                }
            }

            #[test]
            fn plausible_poses_never_panic(
                pitch in -100.0..5.0f64, roll in -200.0..200.0f64, yaw in wild(),
                agl in -10.0..1e6f64, hfov in -10.0..200.0f64, k1 in -2.0..2.0f64,
                k2 in -2.0..2.0f64, footprint in -10.0..1e5f64, out in 0u32..12,
                w in 1u32..12, h in 1u32..12,
            ) {
                let Ok(c) = CameraModel::from_hfov(w, h, hfov) else { return Ok(()) };
                let c = CameraModel { k1, k2, ..c };
                if let Ok(view) = GroundView::new(&c, &pose(pitch, roll, yaw, agl), footprint, out) {
                    let src = vec![9u8; (w * h * 3) as usize];
                    let mut dst = vec![0u8; (out * out * 3) as usize];
                    prop_assert!(view.warp_rgb8(&src, w, h, &mut dst).is_ok());
                    for j in 0..out {
                        for i in 0..out {
                            let (x, y) = view.source_of_output(i, j).unwrap();
                            prop_assert!(x.is_finite() && y.is_finite());
                        }
                    }
                }
            }
        }
    }
}
