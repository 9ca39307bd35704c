//! Descriptors and their int8 codes.
//!
//! A descriptor is the encoder's output for one image: for CEUSP, five 512-d bottleneck
//! vectors, each L2-normalised, concatenated ([`CEUSP_DIM`] = 2560). Matching is by cosine
//! similarity, so this module always works on the L2-normalised vector.
//!
//! **Int8 code** (symmetric, per-vector scale): `scale = max|xᵢ| / 127`,
//! `codeᵢ = round(xᵢ / scale)` in `[-127, 127]` (−128 is never produced, so negation is
//! exact). `xᵢ ≈ codeᵢ · scale`, hence
//! `cos(x, y) ≈ (Σ codeₓᵢ · codeᵧᵢ) · scaleₓ · scaleᵧ`: an integer dot product and one
//! float multiply per tile. Because every step is integer arithmetic or a single IEEE
//! `f32` multiply, a Cortex-M4F and an x86 host produce bit-identical scores.

use core::fmt;

/// The CEUSP test descriptor's dimension: 5 heads × 512.
pub const CEUSP_DIM: usize = 5 * 512;

/// Largest dimension a code may have: keeps `127² · dim` inside `i32` with margin.
pub const MAX_DIM: usize = 65_536;

/// Largest magnitude of a code component.
pub const INT8_LEVELS: f32 = 127.0;

/// Largest valid code scale. A code is the int8 form of a unit vector, whose components
/// have `|uᵢ| ≤ 1`, so `scale = max|uᵢ| / 127 ≤ 1/127`; the `2⁻¹⁶` margin covers `f32`
/// rounding. A larger scale can only come from a corrupt or crafted source, and would
/// let one tile outscore every other or make scores infinite, so queries and tables
/// refuse it ([`scale_is_valid`]).
pub const MAX_SCALE: f32 = (1.0 + 1.0 / 65_536.0) / INT8_LEVELS;

/// Whether `scale` is a code scale a writer can produce: finite, in `0 ..= MAX_SCALE`.
///
/// With both scales in range a score `dot · s_q · s_e` is at most
/// `127² · MAX_DIM · MAX_SCALE²` ≈ 65,540: always finite.
pub fn scale_is_valid(scale: f32) -> bool {
    (0.0..=MAX_SCALE).contains(&scale)
}

/// Why a vector could not be turned into a descriptor or code.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum DescriptorError {
    /// The vector has the wrong number of components.
    DimensionMismatch {
        /// Components expected.
        expected: usize,
        /// Components given.
        found: usize,
    },
    /// A component is NaN or infinite.
    NonFinite,
    /// A code scale outside `0 ..= MAX_SCALE` (negative, NaN, infinite or too large).
    BadScale,
    /// All components are zero: there is no direction to compare.
    ZeroNorm,
    /// Empty, or longer than [`MAX_DIM`].
    BadDimension(usize),
}

impl fmt::Display for DescriptorError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            DescriptorError::DimensionMismatch { expected, found } => {
                write!(f, "descriptor has {found} components, expected {expected}")
            }
            DescriptorError::NonFinite => f.write_str("descriptor has a NaN or infinite component"),
            DescriptorError::ZeroNorm => f.write_str("descriptor is all zeros"),
            DescriptorError::BadScale => write!(
                f,
                "code scale is outside 0..={MAX_SCALE:e} (the int8 code of a unit vector)"
            ),
            DescriptorError::BadDimension(d) => {
                write!(f, "descriptor dimension {d} is outside 1..={MAX_DIM}")
            }
        }
    }
}

impl core::error::Error for DescriptorError {}

impl crate::Error for DescriptorError {
    fn kind(&self) -> crate::ErrorKind {
        match self {
            DescriptorError::DimensionMismatch { .. } => crate::ErrorKind::DimensionMismatch,
            _ => crate::ErrorKind::InvalidInput,
        }
    }
}

fn check_dim(found: usize, expected: usize) -> Result<(), DescriptorError> {
    if expected == 0 || expected > MAX_DIM {
        return Err(DescriptorError::BadDimension(expected));
    }
    if found != expected {
        return Err(DescriptorError::DimensionMismatch { expected, found });
    }
    Ok(())
}

/// Euclidean norm, accumulated in `f64` so long vectors lose nothing.
pub(crate) fn norm(v: &[f32]) -> f64 {
    libm::sqrt(v.iter().map(|&x| x as f64 * x as f64).sum::<f64>())
}

/// Scales `v` to unit length in place.
///
/// Errors on a NaN/∞ component or an all-zero vector (and leaves `v` unchanged).
pub fn l2_normalize(v: &mut [f32]) -> Result<(), DescriptorError> {
    if v.iter().any(|x| !x.is_finite()) {
        return Err(DescriptorError::NonFinite);
    }
    let n = norm(v);
    if n == 0.0 || !n.is_finite() {
        return Err(DescriptorError::ZeroNorm);
    }
    for x in v.iter_mut() {
        *x = (*x as f64 / n) as f32;
    }
    Ok(())
}

/// Cosine similarity of two equal-length vectors (`f64` accumulation).
///
/// Returns 0 when either vector is all zeros.
pub fn cosine(a: &[f32], b: &[f32]) -> Result<f32, DescriptorError> {
    check_dim(b.len(), a.len())?;
    let dot: f64 = a.iter().zip(b).map(|(&x, &y)| x as f64 * y as f64).sum();
    let n = norm(a) * norm(b);
    if !n.is_finite() || !dot.is_finite() {
        return Err(DescriptorError::NonFinite);
    }
    Ok(if n == 0.0 { 0.0 } else { (dot / n) as f32 })
}

/// Quantizes the L2-normalised direction of `src` into `dst`; returns the scale.
///
/// `src` need not be normalised: it is normalised on the fly, so the code's
/// dot products approximate cosine similarity.
pub fn quantize_into(src: &[f32], dst: &mut [i8]) -> Result<f32, DescriptorError> {
    check_dim(dst.len(), src.len())?;
    if src.iter().any(|x| !x.is_finite()) {
        return Err(DescriptorError::NonFinite);
    }
    let n = norm(src);
    if n == 0.0 || !n.is_finite() {
        return Err(DescriptorError::ZeroNorm);
    }
    let max_abs = src.iter().fold(0.0f64, |m, &x| m.max((x as f64).abs())) / n;
    let inv = INT8_LEVELS as f64 / max_abs;
    for (d, &x) in dst.iter_mut().zip(src) {
        // |x/n·inv| ≤ 127 by construction; the clamp guards rounding at the edge.
        *d = libm::round(x as f64 / n * inv).clamp(-127.0, 127.0) as i8;
    }
    Ok((max_abs / INT8_LEVELS as f64) as f32)
}

/// Reconstructs `codes · scale` into `dst`.
pub fn dequantize_into(codes: &[i8], scale: f32, dst: &mut [f32]) -> Result<(), DescriptorError> {
    check_dim(dst.len(), codes.len())?;
    if !scale_is_valid(scale) {
        return Err(DescriptorError::BadScale);
    }
    for (d, &c) in dst.iter_mut().zip(codes) {
        *d = c as f32 * scale;
    }
    Ok(())
}

/// `Σ aᵢ·bᵢ` over two int8 codes of equal length, exact in `i32`.
pub fn dot_i8(a: &[i8], b: &[i8]) -> Result<i32, DescriptorError> {
    check_dim(b.len(), a.len())?;
    Ok(dot_i8_same_len(a, b))
}

/// The hot loop. Callers guarantee equal lengths ≤ [`MAX_DIM`] (a shorter `b` would
/// silently truncate, never panic). Written so LLVM vectorises it (`pmaddwd` on x86).
#[inline(always)]
pub(crate) fn dot_i8_same_len(a: &[i8], b: &[i8]) -> i32 {
    a.iter().zip(b).map(|(&x, &y)| x as i32 * y as i32).sum()
}

/// A borrowed, validated query code: what [`crate::search`] consumes.
///
/// Dimension-erased so that one search routine serves every table dimension; the
/// search checks the length against the table's.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Query<'a> {
    codes: &'a [i8],
    scale: f32,
}

impl<'a> Query<'a> {
    /// From codes and their scale (in `0 ..= MAX_SCALE`), e.g. as received over a serial
    /// link.
    pub fn new(codes: &'a [i8], scale: f32) -> Result<Self, DescriptorError> {
        Self::check(codes, scale)?;
        Ok(Query { codes, scale })
    }

    /// For codes already checked by [`Query::new`] (e.g. an owned query buffer).
    #[cfg(feature = "std")]
    pub(crate) fn from_checked(codes: &'a [i8], scale: f32) -> Self {
        Query { codes, scale }
    }

    fn check(codes: &[i8], scale: f32) -> Result<(), DescriptorError> {
        if codes.is_empty() || codes.len() > MAX_DIM {
            return Err(DescriptorError::BadDimension(codes.len()));
        }
        if !scale_is_valid(scale) {
            return Err(DescriptorError::BadScale);
        }
        Ok(())
    }

    /// The int8 components.
    pub fn codes(&self) -> &'a [i8] {
        self.codes
    }

    /// The dequantization scale.
    pub fn scale(&self) -> f32 {
        self.scale
    }
}

/// An owned int8 code of a `D`-dimensional descriptor (stack-allocated: `D` bytes + 4).
#[derive(Clone, Debug, PartialEq)]
pub struct QueryCode<const D: usize> {
    codes: [i8; D],
    scale: f32,
}

impl<const D: usize> QueryCode<D> {
    /// Quantizes a raw (not necessarily normalised) descriptor.
    pub fn quantize(descriptor: &[f32]) -> Result<Self, DescriptorError> {
        check_dim(descriptor.len(), D)?;
        let mut codes = [0i8; D];
        let scale = quantize_into(descriptor, &mut codes)?;
        Ok(QueryCode { codes, scale })
    }

    /// From codes and scale already quantized elsewhere (e.g. on the companion computer).
    pub fn from_parts(codes: [i8; D], scale: f32) -> Result<Self, DescriptorError> {
        Query::new(&codes, scale)?;
        Ok(QueryCode { codes, scale })
    }

    /// The borrowed view the search takes.
    pub fn as_query(&self) -> Query<'_> {
        Query {
            codes: &self.codes,
            scale: self.scale,
        }
    }

    /// The int8 components.
    pub fn codes(&self) -> &[i8; D] {
        &self.codes
    }

    /// The dequantization scale.
    pub fn scale(&self) -> f32 {
        self.scale
    }

    /// The approximate unit vector this code stands for.
    pub fn dequantize(&self) -> [f32; D] {
        let mut out = [0.0; D];
        for (o, &c) in out.iter_mut().zip(&self.codes) {
            *o = c as f32 * self.scale;
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantize_round_trip_error_is_half_a_step() {
        let v: [f32; 8] = [0.3, -0.2, 0.9, 0.0, -0.05, 0.11, 0.4, -0.6];
        let q = QueryCode::<8>::quantize(&v).unwrap();
        let mut unit = v;
        l2_normalize(&mut unit).unwrap();
        let back = q.dequantize();
        for (a, b) in unit.iter().zip(&back) {
            assert!((a - b).abs() <= q.scale() / 2.0 + 1e-7, "{a} vs {b}");
        }
        // The largest component maps to ±127.
        assert_eq!(q.codes().iter().map(|c| c.unsigned_abs()).max(), Some(127));
    }

    #[test]
    fn int8_similarity_approximates_cosine() {
        let a = [0.5f32, -0.1, 0.3, 0.8, -0.7, 0.2];
        let b = [0.4f32, 0.1, 0.3, 0.6, -0.9, 0.0];
        let (qa, qb) = (
            QueryCode::<6>::quantize(&a).unwrap(),
            QueryCode::<6>::quantize(&b).unwrap(),
        );
        let approx = dot_i8(qa.codes(), qb.codes()).unwrap() as f32 * qa.scale() * qb.scale();
        let exact = cosine(&a, &b).unwrap();
        assert!((approx - exact).abs() < 0.01, "{approx} vs {exact}");
    }

    #[test]
    fn quantized_scales_are_always_valid() {
        // One-hot (max|uᵢ| = 1, the bound itself), flat, tiny and huge magnitudes, and a
        // spread of signs and sizes: every scale the quantizer produces passes the check
        // that tables and queries apply.
        let mut cases: [[f32; 16]; 6] = [[0.0; 16]; 6];
        cases[0][3] = -1.0;
        cases[1] = [0.25; 16];
        cases[2][0] = 1e-30;
        cases[3] = [3e38; 16];
        for (i, x) in cases.iter_mut().skip(4).flatten().enumerate() {
            *x = libm::sinf(i as f32 * 1.7) * (1 + i % 5) as f32;
        }
        cases[5][7] = 1e6;
        for c in &cases {
            let mut code = [0i8; 16];
            let scale = quantize_into(c, &mut code).unwrap();
            assert!(scale_is_valid(scale), "{scale} for {c:?}");
        }
    }

    #[test]
    fn bad_inputs_are_typed_errors() {
        assert_eq!(
            QueryCode::<4>::quantize(&[1.0, 2.0, 3.0]),
            Err(DescriptorError::DimensionMismatch {
                expected: 4,
                found: 3
            })
        );
        assert_eq!(
            QueryCode::<3>::quantize(&[1.0, f32::NAN, 3.0]),
            Err(DescriptorError::NonFinite)
        );
        assert_eq!(
            QueryCode::<2>::quantize(&[0.0, 0.0]),
            Err(DescriptorError::ZeroNorm)
        );
        assert_eq!(
            QueryCode::<0>::quantize(&[]),
            Err(DescriptorError::BadDimension(0))
        );
        assert_eq!(
            dot_i8(&[1, 2], &[1]),
            Err(DescriptorError::DimensionMismatch {
                expected: 2,
                found: 1
            })
        );
        for bad in [
            -1.0,
            f32::INFINITY,
            f32::NAN,
            f32::MAX,
            3e38,
            MAX_SCALE * 1.001,
        ] {
            assert_eq!(
                Query::new(&[1, 2], bad),
                Err(DescriptorError::BadScale),
                "{bad}"
            );
        }
        for good in [0.0, f32::MIN_POSITIVE, 1.0 / 127.0, MAX_SCALE] {
            assert!(Query::new(&[1, 2], good).is_ok(), "{good}");
        }
        let mut z = [0.0f32; 3];
        assert_eq!(l2_normalize(&mut z), Err(DescriptorError::ZeroNorm));
        assert_eq!(
            dequantize_into(&[1], 0.1, &mut [0.0; 2]),
            Err(DescriptorError::DimensionMismatch {
                expected: 1,
                found: 2
            })
        );
    }

    #[test]
    fn extreme_magnitudes_do_not_overflow() {
        let v = [f32::MAX, -f32::MAX, 1.0];
        let q = QueryCode::<3>::quantize(&v).unwrap();
        assert_eq!(q.codes(), &[127, -127, 0]);
        let tiny = [f32::MIN_POSITIVE, 0.0, -f32::MIN_POSITIVE];
        let q = QueryCode::<3>::quantize(&tiny).unwrap();
        assert_eq!(q.codes(), &[127, 0, -127]);
        assert!(q.scale().is_finite());
        // Longest allowed code: the dot product stays in range.
        let a = [127i8; 1024];
        assert_eq!(dot_i8(&a, &a).unwrap(), 127 * 127 * 1024);
    }

    #[test]
    fn normalize_gives_unit_norm() {
        let mut v = [3.0f32, 4.0];
        l2_normalize(&mut v).unwrap();
        assert_eq!(v, [0.6, 0.8]);
    }
}
