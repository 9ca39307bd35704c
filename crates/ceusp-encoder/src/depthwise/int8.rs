//! The integer kernel of an int8 depthwise conv ([`super::Requantize`]) on CPUs with
//! AVX-512 VNNI: `vpdpbusd` multiplies 64 unsigned bytes by 64 signed ones and sums them in
//! fours, so one instruction takes four taps of a kernel row for 16 outputs (the float
//! kernels take one tap per instruction).
//!
//! Channel by channel, on the channel-first maps tract's int8 1×1 convs write, so no
//! transpose: the plane is copied into a bordered byte plane (`x + 128`; the border holds
//! the zero point, `x0 + 128`), and the four-byte window at every stride-th column becomes
//! a word (`quads`, rows a fixed pitch apart). Each output row then runs in blocks of 16
//! (the last one masked), `kh · ⌈kw / 4⌉` instructions a block, requantized in registers
//! and stored straight into the output. The sum `Σ (x + 128) · w − (x0 + 128) · Σ w` is
//! exact in i32 and equals the float kernels' exact one, so the output is the same bytes
//! (the tests check both against each other, and the rewrite's against tract).

use super::kernel::Geometry;
use super::requantize::Requantize;

/// An int8 depthwise conv's weights laid out for the kernel, and the plane geometry.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Int8Kernel {
    g: Geometry,
    /// The stride, both ways (1 or 2).
    stride: usize,
    /// Rows of the bordered plane.
    rows: usize,
    /// Words (`quads`) per plane row; the byte plane's rows are `stride` times longer.
    row_quads: usize,
    /// Outputs in the flattened plane: `(out_h − 1) · pitch + out_w`.
    flat: usize,
    /// Word offset of each (kernel row, four taps) group from an output's first word.
    offsets: Vec<usize>,
    /// Per channel, per group: four weights as little-endian bytes (0 past the row's end).
    weights: Vec<i32>,
    /// Per channel: `−(x0 + 128) · Σ w`.
    correction: Vec<i32>,
    /// The input zero point, as the border's byte.
    border: u8,
}

/// The byte and word copies one image's channels go through, kept between calls.
#[derive(Default)]
pub struct Int8Scratch {
    bytes: Vec<u8>,
    quads: Vec<u32>,
    sums: Vec<f32>,
    out: Vec<i8>,
}

/// Fewest outputs per row for the kernel to pay: below, each channel's few outputs leave
/// its setup (border copy, word layout) dominant. Measured on EfficientNet-Lite0's int8
/// maps against the float kernels: 0.35–0.8× their time at 56² to 14², 1.3–1.9× at 7².
pub const MIN_ROW: usize = 14;

/// Whether the kernel pays on `g` ([`MIN_ROW`]).
pub fn suits(g: &Geometry) -> bool {
    g.out_w >= MIN_ROW
}

/// Whether this CPU runs [`Int8Kernel::image`] (AVX-512 F, BW, VL and VNNI).
pub fn accelerated() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx512bw")
            && std::arch::is_x86_feature_detected!("avx512vl")
            && std::arch::is_x86_feature_detected!("avx512vnni")
    }
    #[cfg(not(target_arch = "x86_64"))]
    false
}

impl Int8Kernel {
    /// The kernel for `g` (square stride 1 or 2) with tap-major weights `taps` (`[kh·kw][C]`,
    /// less their zero point, each an i8) and input zero point `x0`; `None` otherwise.
    pub fn new(g: Geometry, taps: &[i32], x0: i32) -> Option<Int8Kernel> {
        let s = g.stride_h;
        if s != g.stride_w || !(s == 1 || s == 2) || Some(taps.len()) != g.weights_len() {
            return None;
        }
        let border = u8::try_from(x0 + 128).ok()?;
        if taps.iter().any(|w| i8::try_from(*w).is_err()) || g.out_h == 0 || g.out_w == 0 {
            return None;
        }
        let groups = g.kw.div_ceil(4);
        let rows = (g.out_h - 1) * s + g.kh;
        // Columns the real taps read; the zero weights past a row's end read on into the
        // next row, or the slack past the plane.
        let row_quads = ((g.out_w - 1) * s + g.kw).div_ceil(s);
        let pitch = s * row_quads;
        let mut offsets = Vec::with_capacity(g.kh * groups);
        for dy in 0..g.kh {
            for q in 0..groups {
                offsets.push(dy * row_quads + 4 / s * q);
            }
        }
        let mut weights = Vec::with_capacity(g.c * g.kh * groups);
        let mut correction = Vec::with_capacity(g.c);
        for c in 0..g.c {
            let w = |dy: usize, dx: usize| taps[(dy * g.kw + dx) * g.c + c];
            for dy in 0..g.kh {
                for q in 0..groups {
                    let bytes: [u8; 4] = core::array::from_fn(|t| {
                        let dx = 4 * q + t;
                        if dx < g.kw {
                            w(dy, dx) as i8 as u8
                        } else {
                            0
                        }
                    });
                    weights.push(i32::from_le_bytes(bytes));
                }
            }
            let sum: i32 = (0..g.kh)
                .flat_map(|dy| (0..g.kw).map(move |dx| (dy, dx)))
                .map(|(dy, dx)| w(dy, dx))
                .sum();
            correction.push(-(x0 + 128) * sum);
        }
        Some(Int8Kernel {
            g,
            stride: s,
            rows,
            row_quads,
            flat: (g.out_h - 1) * pitch + g.out_w,
            offsets,
            weights,
            correction,
            border,
        })
    }

    /// The geometry.
    pub fn geometry(&self) -> &Geometry {
        &self.g
    }

    fn pitch(&self) -> usize {
        self.stride * self.row_quads
    }

    fn blocks(&self) -> usize {
        self.flat.div_ceil(16)
    }

    /// One channel-first image: `y` (`C×out_h×out_w` i8) from `x` (`C×h×w` i8) through
    /// `end`; `false` when a size does not match. On a CPU without the kernel it runs the
    /// scalar reference (the op takes the float kernels there instead).
    pub fn image(
        &self,
        x: &[i8],
        end: &Requantize,
        y: &mut [i8],
        scratch: &mut Int8Scratch,
    ) -> bool {
        self.run(x, end, y, scratch, accelerated())
    }

    /// [`Self::image`] by the vector kernel (`vector`) or the scalar reference.
    fn run(
        &self,
        x: &[i8],
        end: &Requantize,
        y: &mut [i8],
        scratch: &mut Int8Scratch,
        vector: bool,
    ) -> bool {
        let g = &self.g;
        let (hw_in, hw_out) = (g.h * g.w, g.out_h * g.out_w);
        if Some(x.len()) != g.input_len()
            || Some(y.len()) != g.output_len()
            || end.channels() != g.c
        {
            return false;
        }
        let s = self.stride;
        let plane_quads = self.rows * self.row_quads;
        let byte_pitch = s * self.row_quads;
        let max_offset = self.offsets.iter().copied().max().unwrap_or(0);
        let Int8Scratch {
            bytes,
            quads,
            sums,
            out,
        } = scratch;
        // Slack past the plane for the 16-byte loads of the word builder and the 16-word
        // loads of the last block. The bytes are refilled (the border is this op's zero
        // point); the words past the plane only ever meet zero weights or outputs that are
        // dropped, so whatever an earlier op left there does.
        bytes.clear();
        bytes.resize(self.rows * byte_pitch + 32, self.border);
        let words = self.blocks() * 16 + max_offset + 16;
        if quads.len() < words {
            quads.resize(words, 0);
        }
        if !vector {
            sums.resize(self.blocks() * 16, 0.0);
            out.resize(self.blocks() * 16, 0);
        }
        let groups = self.offsets.len();
        for c in 0..g.c {
            let plane = &x[c * hw_in..(c + 1) * hw_in];
            for iy in 0..g.h {
                let r = iy + g.pad_top;
                if r >= self.rows {
                    break;
                }
                let first = r * byte_pitch + g.pad_left;
                let n = g.w.min(byte_pitch.saturating_sub(g.pad_left));
                for (d, &v) in bytes[first..first + n].iter_mut().zip(&plane[iy * g.w..]) {
                    *d = v as u8 ^ 0x80;
                }
            }
            let w = &self.weights[c * groups..(c + 1) * groups];
            if vector {
                #[cfg(target_arch = "x86_64")]
                // SAFETY: `vector` only where `accelerated` found AVX-512 VNNI; the buffers
                // are sized above for every load.
                #[allow(unsafe_code)]
                unsafe {
                    let geometry = (self.pitch(), g.out_w);
                    let dst = &mut y[c * hw_out..(c + 1) * hw_out];
                    x86::channel(
                        s,
                        bytes,
                        &mut quads[..],
                        plane_quads,
                        &self.offsets,
                        w,
                        self.correction[c],
                        end,
                        c,
                        geometry,
                        dst,
                    );
                }
                continue;
            } else {
                for (i, q) in quads[..plane_quads].iter_mut().enumerate() {
                    *q = u32::from_le_bytes(core::array::from_fn(|t| bytes[s * i + t]));
                }
                for (o, sum) in sums.iter_mut().enumerate() {
                    let mut acc = self.correction[c];
                    for (&off, &wq) in self.offsets.iter().zip(w) {
                        let (xb, wb) = (quads[o + off].to_le_bytes(), wq.to_le_bytes());
                        acc += (0..4)
                            .map(|t| xb[t] as i32 * wb[t] as i8 as i32)
                            .sum::<i32>();
                    }
                    *sum = acc as f32;
                }
                end.plane(c, &sums[..self.flat], &mut out[..self.flat]);
            }
            let dst = &mut y[c * hw_out..(c + 1) * hw_out];
            for oy in 0..g.out_h {
                let from = oy * self.pitch();
                dst[oy * g.out_w..(oy + 1) * g.out_w].copy_from_slice(&out[from..from + g.out_w]);
            }
        }
        true
    }
}

#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
mod x86 {
    use super::Requantize;
    use std::arch::x86_64::*;

    /// `quads[i]` = the four bytes from `bytes[stride · i]`, eight at a time: each half of a
    /// register takes 16 bytes and a shuffle picks the four overlapping windows.
    ///
    /// Safety: AVX2; `bytes` holds `stride · quads.len() + 32` bytes.
    #[target_feature(enable = "avx2")]
    pub unsafe fn words(stride: usize, bytes: &[u8], quads: &mut [u32]) {
        let n = quads.len();
        let pattern = |s: i8| {
            let p = |k: i8, t: i8| s * k + t;
            _mm_setr_epi8(
                p(0, 0),
                p(0, 1),
                p(0, 2),
                p(0, 3),
                p(1, 0),
                p(1, 1),
                p(1, 2),
                p(1, 3),
                p(2, 0),
                p(2, 1),
                p(2, 2),
                p(2, 3),
                p(3, 0),
                p(3, 1),
                p(3, 2),
                p(3, 3),
            )
        };
        let shuffle = _mm256_broadcastsi128_si256(pattern(stride as i8));
        let full = n / 8 * 8;
        let b = bytes.as_ptr();
        for i in (0..full).step_by(8) {
            // SAFETY: both 16-byte loads end before `stride · (i + 8) + 16 ≤ bytes.len()`.
            let v = unsafe {
                _mm256_set_m128i(
                    _mm_loadu_si128(b.add(stride * (i + 4)).cast()),
                    _mm_loadu_si128(b.add(stride * i).cast()),
                )
            };
            let q = _mm256_shuffle_epi8(v, shuffle);
            // SAFETY: `i + 8 ≤ full ≤ quads.len()`.
            unsafe { _mm256_storeu_si256(quads.as_mut_ptr().add(i).cast(), q) };
        }
        for (i, q) in quads.iter_mut().enumerate().skip(full) {
            *q = u32::from_le_bytes(core::array::from_fn(|t| bytes[stride * i + t]));
        }
    }

    /// One channel, row by row, 16 outputs a block (the last one of a row masked): its
    /// words from `bytes`, then `out[oy][ox] = end(correction + Σ_k dot4(quads[oy · pitch
    /// + ox + offsets[k]], weights[k]))`, requantized in registers as
    /// [`crate::pointwise::kernel::requantize`] computes it, stored straight into the row.
    ///
    /// Safety: AVX-512F, BW, VL and VNNI; `bytes` holds `stride · plane + 32` bytes, `quads`
    /// at least `(rows − 1) · pitch + ⌈out_w / 16⌉ · 16 + max(offsets)` words, `out`
    /// `rows · out_w` bytes, `weights` as long as `offsets`, and `c` a channel of `end`.
    #[allow(clippy::too_many_arguments)]
    #[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vnni,avx2")]
    pub unsafe fn channel(
        stride: usize,
        bytes: &[u8],
        quads: &mut [u32],
        plane: usize,
        offsets: &[usize],
        weights: &[i32],
        correction: i32,
        end: &Requantize,
        c: usize,
        (pitch, out_w): (usize, usize),
        out: &mut [i8],
    ) {
        // SAFETY: as the contract says.
        unsafe { words(stride, bytes, &mut quads[..plane]) };
        let q = quads.as_ptr();
        let bias = _mm512_set1_epi32(end.bias[c].wrapping_add(correction));
        let scale = _mm512_set1_ps(end.scale[c]);
        let zp = _mm512_set1_epi32(end.zero_point);
        let (lo, hi) = (_mm512_set1_ps(-1e9), _mm512_set1_ps(1e9));
        for (oy, row) in out.chunks_exact_mut(out_w).enumerate() {
            for bx in (0..out_w).step_by(16) {
                let o = oy * pitch + bx;
                let mut acc = bias;
                for (&off, &w) in offsets.iter().zip(weights) {
                    // SAFETY: `o + off + 16 ≤ quads.len()` by the contract.
                    let x = unsafe { _mm512_loadu_si512(q.add(o + off).cast()) };
                    acc = _mm512_dpbusd_epi32(acc, x, _mm512_set1_epi32(w));
                }
                let f = _mm512_mul_ps(_mm512_cvtepi32_ps(acc), scale);
                // Rounds to nearest, ties to even (the default MXCSR mode Rust assumes).
                let r = _mm512_cvtps_epi32(_mm512_max_ps(_mm512_min_ps(f, hi), lo));
                let bytes = _mm512_cvtsepi32_epi8(_mm512_add_epi32(r, zp));
                let mask = (u32::MAX >> (32 - (out_w - bx).min(16))) as u16;
                // SAFETY: the mask keeps the store inside the row.
                unsafe { _mm_mask_storeu_epi8(row.as_mut_ptr().add(bx).cast(), mask, bytes) };
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::{kernel, Int8Input, NativeDepthwise};
    use super::*;

    /// Weights over the whole i8 range, inputs over all of it, zero points off centre.
    fn case(g: &Geometry, seed: usize) -> (Vec<i32>, Vec<i8>, Requantize) {
        let taps = (0..g.weights_len().unwrap())
            .map(|i| ((i * 97 + seed * 13) % 256) as i32 - 128)
            .collect();
        let x = (0..g.input_len().unwrap())
            .map(|i| ((i * 53 + seed * 7) % 256) as u8 as i8)
            .collect();
        let bias = (0..g.c)
            .map(|c| (c as i32 * 7919) % 20_000 - 10_000)
            .collect();
        let scale = (0..g.c).map(|c| 2e-5 * (1.0 + c as f32)).collect();
        (taps, x, Requantize::new(bias, scale, 3).unwrap())
    }

    /// The float kernels' exact sums, requantized: the op's output without this kernel.
    fn by_float_kernel(g: &Geometry, taps: &[i32], x: &[i8], x0: i32, end: &Requantize) -> Vec<i8> {
        let op = NativeDepthwise::new(
            *g,
            false,
            taps.iter().map(|&w| w as f32).collect(),
            vec![0.0; g.c],
        )
        .unwrap()
        .unbatched()
        .with_input_i8(Int8Input {
            scale: 1.0,
            zero_point: x0,
            lo: f32::NEG_INFINITY,
            hi: f32::INFINITY,
        })
        .with_requantize(end.clone());
        let t = tract_onnx::prelude::Tensor::from_shape(&[g.c, g.h, g.w], x).unwrap();
        use tract_onnx::tract_core::internal::*;
        let y = op
            .eval(&EvalContext::out_of_plan(), tvec!(t.into()))
            .unwrap();
        y[0].to_plain_array_view::<i8>()
            .unwrap()
            .iter()
            .copied()
            .collect()
    }

    #[test]
    fn every_variant_gives_the_float_kernels_bytes() {
        for (c, (h, w), k, s, pad, x0) in [
            (16, (14, 14), 5, 1, 2, -3),
            (5, (7, 7), 5, 1, 2, 127),
            (17, (9, 12), 3, 1, 1, -128),
            (8, (28, 28), 5, 2, 2, 0),
            (3, (13, 11), 3, 2, 1, 40),
            (2, (6, 30), 3, 1, 0, -7),
        ] {
            let g =
                kernel::Geometry::strided(c, h, w, (k, k), (pad, pad), (pad, pad), (s, s)).unwrap();
            let (taps, x, end) = case(&g, c + h);
            let want = by_float_kernel(&g, &taps, &x, x0, &end);
            let kernel = Int8Kernel::new(g, &taps, x0).unwrap();
            let mut scratch = Int8Scratch::default();
            let mut variants = vec![("scalar", false)];
            if accelerated() {
                variants.push(("avx512vnni", true));
            }
            for (name, vector) in variants {
                let mut got = vec![0i8; g.output_len().unwrap()];
                assert!(kernel.run(&x, &end, &mut got, &mut scratch, vector));
                assert_eq!(got, want, "{name} {g:?}");
            }
        }
    }

    #[test]
    fn refuses_what_it_cannot_run() {
        let g = kernel::Geometry::strided(4, 9, 9, (3, 3), (1, 1), (1, 1), (3, 3)).unwrap();
        assert!(Int8Kernel::new(g, &[0; 36], 0).is_none());
        let g = kernel::Geometry::new(4, 9, 9, (3, 3), (1, 1), (1, 1)).unwrap();
        assert!(Int8Kernel::new(g, &[200; 36], 0).is_none());
        assert!(Int8Kernel::new(g, &[0; 35], 0).is_none());
        assert!(Int8Kernel::new(g, &[0; 36], 128).is_none());
        let kernel = Int8Kernel::new(g, &[1; 36], 0).unwrap();
        let end = Requantize::new(vec![0; 4], vec![1.0; 4], 0).unwrap();
        let mut y = vec![0i8; 4 * 81];
        assert!(!kernel.image(&[0i8; 10], &end, &mut y, &mut Int8Scratch::default()));
    }
}
