//! Small geometry kit for the vector scene: oriented rectangles, prisms, spheres, segments.
//!
//! World coordinates are metres, `x` east and `y` north of the world's south-west corner,
//! `z` up from the ground plane.

/// A 3-vector of `f64`.
pub type V3 = [f64; 3];

/// An oriented rectangle: centre, half extents along its local axes, rotation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Obb {
    /// Centre, metres east.
    pub cx: f64,
    /// Centre, metres north.
    pub cy: f64,
    /// Half extent along the local `u` axis.
    pub hu: f64,
    /// Half extent along the local `v` axis.
    pub hv: f64,
    /// Cosine of the rotation from world `x` to local `u`.
    pub cos: f64,
    /// Sine of that rotation.
    pub sin: f64,
}

impl Obb {
    /// A rectangle rotated by `angle` radians (counter-clockwise from east).
    pub fn new(cx: f64, cy: f64, hu: f64, hv: f64, angle: f64) -> Self {
        Obb {
            cx,
            cy,
            hu,
            hv,
            cos: angle.cos(),
            sin: angle.sin(),
        }
    }

    /// World → local `(u, v)`.
    #[inline]
    pub fn local(&self, x: f64, y: f64) -> (f64, f64) {
        let (dx, dy) = (x - self.cx, y - self.cy);
        (
            dx * self.cos + dy * self.sin,
            -dx * self.sin + dy * self.cos,
        )
    }

    /// Local `(u, v)` → world.
    #[inline]
    pub fn world(&self, u: f64, v: f64) -> (f64, f64) {
        (
            self.cx + u * self.cos - v * self.sin,
            self.cy + u * self.sin + v * self.cos,
        )
    }

    /// A rectangle given in this one's local frame (centre `(u, v)`, same rotation + `extra`).
    pub fn child(&self, u: f64, v: f64, hu: f64, hv: f64, extra: f64) -> Obb {
        let (cx, cy) = self.world(u, v);
        let a = self.sin.atan2(self.cos) + extra;
        Obb::new(cx, cy, hu, hv, a)
    }

    /// Whether the point lies inside.
    #[inline]
    pub fn contains(&self, x: f64, y: f64) -> bool {
        let (u, v) = self.local(x, y);
        u.abs() <= self.hu && v.abs() <= self.hv
    }

    /// The four corners (counter-clockwise).
    pub fn corners(&self) -> [(f64, f64); 4] {
        [
            self.world(-self.hu, -self.hv),
            self.world(self.hu, -self.hv),
            self.world(self.hu, self.hv),
            self.world(-self.hu, self.hv),
        ]
    }

    /// Axis-aligned bounds `(min_x, min_y, max_x, max_y)`.
    pub fn bounds(&self) -> (f64, f64, f64, f64) {
        let ex = self.hu * self.cos.abs() + self.hv * self.sin.abs();
        let ey = self.hu * self.sin.abs() + self.hv * self.cos.abs();
        (self.cx - ex, self.cy - ey, self.cx + ex, self.cy + ey)
    }

    /// Whether two rectangles overlap (separating-axis test), with a `margin` added to `self`.
    pub fn overlaps(&self, other: &Obb, margin: f64) -> bool {
        let a = Obb {
            hu: self.hu + margin,
            hv: self.hv + margin,
            ..*self
        };
        let axes = [
            (a.cos, a.sin),
            (-a.sin, a.cos),
            (other.cos, other.sin),
            (-other.sin, other.cos),
        ];
        let project = |r: &Obb, (ax, ay): (f64, f64)| {
            let c = r.cx * ax + r.cy * ay;
            let e =
                r.hu * (r.cos * ax + r.sin * ay).abs() + r.hv * (-r.sin * ax + r.cos * ay).abs();
            (c - e, c + e)
        };
        axes.iter().all(|&ax| {
            let (a0, a1) = project(&a, ax);
            let (b0, b1) = project(other, ax);
            a0 <= b1 && b0 <= a1
        })
    }
}

/// Which face of a prism a ray entered through.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Face {
    /// The flat roof.
    Top,
    /// A wall; the outward normal in world `(x, y)` and the position along the wall (metres).
    Side {
        /// Outward unit normal, east component.
        nx: f64,
        /// Outward unit normal, north component.
        ny: f64,
        /// Distance along the wall from its left end, metres.
        along: f64,
    },
}

/// Ray against a vertical prism over `r` from `z = 0` to `z = h`: entry `t` and face.
pub fn ray_prism(o: V3, d: V3, r: &Obb, h: f64) -> Option<(f64, Face)> {
    let (ou, ov) = r.local(o[0], o[1]);
    let du = d[0] * r.cos + d[1] * r.sin;
    let dv = -d[0] * r.sin + d[1] * r.cos;
    let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
    let mut axis = 3usize;
    let mut sign = 0.0;
    for (k, (oo, dd, lo, hi)) in [
        (ou, du, -r.hu, r.hu),
        (ov, dv, -r.hv, r.hv),
        (o[2], d[2], 0.0, h),
    ]
    .into_iter()
    .enumerate()
    {
        if dd.abs() < 1e-12 {
            if oo < lo || oo > hi {
                return None;
            }
            continue;
        }
        let (mut a, mut b) = ((lo - oo) / dd, (hi - oo) / dd);
        let mut s = -1.0;
        if a > b {
            core::mem::swap(&mut a, &mut b);
            s = 1.0;
        }
        if a > t0 {
            t0 = a;
            axis = k;
            sign = s;
        }
        t1 = t1.min(b);
        if t0 > t1 {
            return None;
        }
    }
    let face = match axis {
        2 => Face::Top,
        0 => {
            let v = ov + dv * t0;
            Face::Side {
                nx: sign * r.cos,
                ny: sign * r.sin,
                along: v + r.hv,
            }
        }
        1 => {
            let u = ou + du * t0;
            Face::Side {
                nx: -sign * r.sin,
                ny: sign * r.cos,
                along: u + r.hu,
            }
        }
        // Origin inside the prism: report the roof (never happens for cameras above roofs).
        _ => Face::Top,
    };
    Some((t0, face))
}

/// Ray against an axis-aligned ellipsoid (centre `c`, horizontal radius `r`, vertical `rz`).
pub fn ray_ellipsoid(o: V3, d: V3, c: V3, r: f64, rz: f64) -> Option<f64> {
    let s = r / rz;
    let oc = [o[0] - c[0], o[1] - c[1], (o[2] - c[2]) * s];
    let dd = [d[0], d[1], d[2] * s];
    let a = dd[0] * dd[0] + dd[1] * dd[1] + dd[2] * dd[2];
    let b = oc[0] * dd[0] + oc[1] * dd[1] + oc[2] * dd[2];
    let cc = oc[0] * oc[0] + oc[1] * oc[1] + oc[2] * oc[2] - r * r;
    let disc = b * b - a * cc;
    if disc < 0.0 {
        return None;
    }
    let t = (-b - disc.sqrt()) / a;
    (t > 0.0).then_some(t)
}

/// Distance from `p` to the segment `a`–`b`, and the parameter along it (metres from `a`).
#[inline]
pub fn segment_distance(p: (f64, f64), a: (f64, f64), b: (f64, f64)) -> (f64, f64) {
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let len2 = dx * dx + dy * dy;
    let t = if len2 > 0.0 {
        (((p.0 - a.0) * dx + (p.1 - a.1) * dy) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let (qx, qy) = (a.0 + t * dx - p.0, a.1 + t * dy - p.1);
    ((qx * qx + qy * qy).sqrt(), t * len2.sqrt())
}

/// Signed side of `p` relative to the directed segment `a → b` (positive = left).
#[inline]
pub fn side(p: (f64, f64), a: (f64, f64), b: (f64, f64)) -> f64 {
    (b.0 - a.0) * (p.1 - a.1) - (b.1 - a.1) * (p.0 - a.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn obb_round_trip_and_contains() {
        let r = Obb::new(10.0, 5.0, 4.0, 2.0, 0.5);
        let (x, y) = r.world(1.0, -1.5);
        let (u, v) = r.local(x, y);
        assert!((u - 1.0).abs() < 1e-12 && (v + 1.5).abs() < 1e-12);
        assert!(r.contains(x, y));
        assert!(!r.contains(10.0 + 5.0, 5.0 + 3.0));
    }

    #[test]
    fn prism_hits_roof_from_above_and_wall_from_side() {
        let r = Obb::new(0.0, 0.0, 5.0, 5.0, 0.0);
        let (t, f) = ray_prism([0.0, 0.0, 50.0], [0.0, 0.0, -1.0], &r, 20.0).unwrap();
        assert!((t - 30.0).abs() < 1e-9 && f == Face::Top);
        let (t, f) = ray_prism([-20.0, 0.0, 10.0], [1.0, 0.0, 0.0], &r, 20.0).unwrap();
        assert!((t - 15.0).abs() < 1e-9);
        match f {
            Face::Side { nx, ny, .. } => assert!((nx + 1.0).abs() < 1e-9 && ny.abs() < 1e-9),
            Face::Top => panic!("expected a wall"),
        }
        assert!(ray_prism([-20.0, 0.0, 30.0], [1.0, 0.0, 0.0], &r, 20.0).is_none());
    }

    #[test]
    fn overlap_test() {
        let a = Obb::new(0.0, 0.0, 1.0, 1.0, 0.0);
        assert!(a.overlaps(&Obb::new(1.5, 0.0, 1.0, 1.0, 0.7), 0.0));
        assert!(!a.overlaps(&Obb::new(5.0, 0.0, 1.0, 1.0, 0.7), 0.0));
        assert!(a.overlaps(&Obb::new(2.5, 0.0, 1.0, 1.0, 0.0), 0.6));
    }
}
