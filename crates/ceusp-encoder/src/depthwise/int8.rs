//! The integer kernel of an int8 depthwise conv ([`super::Requantize`]) on CPUs with
//! AVX-512 VNNI: `vpdpbusd` multiplies 64 unsigned bytes by 64 signed ones and sums them in
//! fours, so one instruction takes four taps of a kernel row for 16 outputs (the float
//! kernels take one tap per instruction).
//!
//! Channel by channel, on the channel-first maps tract's int8 1×1 convs write, so no
//! transpose. Each input row goes into registers once (`x + 128`, with the border holding
//! the zero point, `x0 + 128`), and a permute and a byte shuffle turn it into the four-byte
//! window at every stride-th column, a word (`quads`, rows a fixed pitch apart). The
//! outputs then run in blocks of 16, `kh · ⌈kw / 4⌉` instructions a block (unrolled for
//! 3×3 and 5×5), requantized in registers: row by row, stored straight into the output,
//! or on 7² maps over the flattened plane (a row would fill half a block). The sum
//! `Σ (x + 128) · w − (x0 + 128) · Σ w` is exact in i32 and equals the float kernels'
//! exact one, so the output is the same bytes (the tests check the vector kernel, the
//! scalar reference and the float kernels against each other, and the rewrite against
//! tract).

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
    /// The scalar reference's bordered byte plane.
    bytes: Vec<u8>,
    /// One channel's words.
    quads: Vec<u32>,
    /// The scalar reference's sums.
    sums: Vec<f32>,
    /// Outputs over the flattened plane, before their rows are copied out.
    out: Vec<i8>,
}

/// Fewest outputs per row for the kernel to pay: below, each channel's few outputs leave
/// its setup (words, weights, requantization constants) dominant. On EfficientNet-Lite0's
/// int8 maps it beat the float kernels (and their transposes) at every size, 7² included.
pub const MIN_ROW: usize = 7;

/// Widest input row, in 64-byte pieces (a register each while its words are built).
pub const MAX_PIECES: usize = 2;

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
        if taps.iter().any(|w| i8::try_from(*w).is_err())
            || g.out_h == 0
            || g.out_w == 0
            || g.w > 64 * MAX_PIECES
            || g.pad_left > 16
        {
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
        // Slack past the plane for the 16-word loads of the last block. The words past the
        // plane only ever meet zero weights or outputs that are dropped, so whatever an
        // earlier op left there does.
        let words = (self.blocks() * 16 + max_offset).max(plane_quads) + 16;
        if quads.len() < words {
            quads.resize(words, 0);
        }
        if out.len() < self.blocks() * 16 {
            out.resize(self.blocks() * 16, 0);
        }
        if !vector {
            // The reference's bordered byte plane (refilled: the border is this op's zero
            // point) and its sums.
            bytes.clear();
            bytes.resize(self.rows * byte_pitch + 4, self.border);
            sums.resize(self.blocks() * 16, 0.0);
        }
        let groups = self.offsets.len();
        for c in 0..g.c {
            let plane = &x[c * hw_in..(c + 1) * hw_in];
            if vector {
                #[cfg(target_arch = "x86_64")]
                // SAFETY: `vector` only where `accelerated` found AVX-512 VNNI; the buffers
                // are sized above for every load and store.
                #[allow(unsafe_code)]
                unsafe {
                    let dst = &mut y[c * hw_out..(c + 1) * hw_out];
                    let w = &self.weights[c * groups..(c + 1) * groups];
                    let layout = (s, self.rows, self.row_quads);
                    x86::plane_words(g, layout, self.border, plane, quads);
                    x86::channel(
                        &quads[..],
                        &self.offsets,
                        w,
                        self.correction[c],
                        end,
                        c,
                        (self.pitch(), g.out_w, self.blocks()),
                        out,
                        dst,
                    );
                }
                continue;
            }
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
    use crate::lanes::x86::quantize_i8x16;
    use std::arch::x86_64::*;

    /// One channel's words straight from its `plane` (`g.h × g.w` i8): word `j` of row `r`
    /// (`quads[r · row_quads + j]`) holds the four bytes from column `stride · j` of row `r`
    /// of the bordered plane (`x + 128`, the border `border`). 16 words a block: two
    /// 64-byte pieces of the input row (or the border) go through a dword permute, which
    /// puts each 128-bit lane at the right four bytes, and a byte shuffle, which picks the
    /// overlapping windows. Windows that run past the row's real columns hold whatever is
    /// there (only zero weights meet them).
    ///
    /// Safety: AVX-512F and BW; `plane` holds `g.h · g.w` bytes, `g.w ≤ 64 · MAX_PIECES`,
    /// `g.pad_left ≤ 16`, `quads` `rows · row_quads + 16` words, and `stride` is 1 or 2.
    #[target_feature(enable = "avx512f,avx512bw")]
    pub unsafe fn plane_words(
        g: &super::Geometry,
        (stride, rows, row_quads): (usize, usize, usize),
        border: u8,
        plane: &[i8],
        quads: &mut [u32],
    ) {
        let s = stride;
        let fill = _mm512_set1_epi8(border as i8);
        let flip = _mm512_set1_epi8(i8::MIN);
        // Block `m`'s first window starts at input column `16 · m · s − pad_left`: dword
        // `4 · m · s − e` of the row, `o` bytes in.
        let e = g.pad_left.div_ceil(4);
        let o = 4 * e - g.pad_left;
        // Lane `l` takes dwords `l · s ..= l · s + 3` from there; its window `t'` starts
        // `o + s · t'` bytes into the lane.
        let lanes: [i32; 16] = core::array::from_fn(|i| (i / 4 * s + i % 4) as i32);
        // SAFETY: a plain load of 16 i32.
        let lanes = unsafe { _mm512_loadu_si512(lanes.as_ptr().cast()) };
        let windows: [i8; 16] = core::array::from_fn(|i| (o + s * (i / 4) + i % 4) as i8);
        // SAFETY: a plain load of 16 bytes.
        let windows = _mm512_broadcast_i32x4(unsafe { _mm_loadu_si128(windows.as_ptr().cast()) });
        let blocks = row_quads.div_ceil(16);
        let out = quads.as_mut_ptr();
        let piece = |iy: usize, k: usize| {
            if iy >= g.h || 64 * k >= g.w {
                return fill;
            }
            let mask = u64::MAX >> (64 - (g.w - 64 * k).min(64));
            // SAFETY: the mask keeps the load inside row `iy < g.h` of `plane`.
            let v = unsafe {
                _mm512_maskz_loadu_epi8(mask, plane.as_ptr().add(iy * g.w + 64 * k).cast())
            };
            _mm512_mask_mov_epi8(fill, mask, _mm512_xor_si512(v, flip))
        };
        for r in 0..rows {
            let iy = r.wrapping_sub(g.pad_top);
            // The row's two pieces, in registers.
            let (p0, p1) = (piece(iy, 0), piece(iy, 1));
            for m in 0..blocks {
                let first = (4 * m * s) as isize - e as isize;
                let k = first.div_euclid(16);
                let at = _mm512_add_epi32(lanes, _mm512_set1_epi32((first - 16 * k) as i32));
                let (a, b) = match k {
                    -1 => (fill, p0),
                    0 => (p0, p1),
                    1 => (p1, fill),
                    _ => (fill, fill),
                };
                let words = _mm512_shuffle_epi8(_mm512_permutex2var_epi32(a, at, b), windows);
                // SAFETY: `quads` has 16 words of slack; the next row overwrites what spills.
                unsafe { _mm512_storeu_si512(out.add(r * row_quads + 16 * m).cast(), words) };
            }
        }
    }

    /// One channel, 16 outputs a block, from its words ([`plane_words`]): `out[oy][ox] =
    /// end(correction + Σ_k dot4(quads[oy · pitch + ox + offsets[k]], weights[k]))`,
    /// requantized in registers as [`crate::pointwise::kernel::requantize`] computes it.
    /// Wide rows run row by row, each block stored straight into the row (the last one
    /// masked); narrow ones (7² maps, where a row would fill half a block) run over the
    /// flattened plane, `blocks` blocks into `flat`, whose rows are then copied out.
    ///
    /// Safety: AVX-512F, BW, VL and VNNI; `quads` holds at least `16 · (blocks + 1) +
    /// max(offsets)` words, `flat` `16 · blocks` bytes with `(out_h − 1) · pitch + out_w ≤
    /// 16 · blocks`, `out` `out_h · out_w` bytes, `weights` as many as `offsets`, and `c`
    /// is a channel of `end`.
    #[allow(clippy::too_many_arguments)]
    #[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vnni")]
    pub unsafe fn channel(
        quads: &[u32],
        offsets: &[usize],
        weights: &[i32],
        correction: i32,
        end: &Requantize,
        c: usize,
        geometry: (usize, usize, usize),
        flat: &mut [i8],
        out: &mut [i8],
    ) {
        let sums = (quads, offsets, weights, correction, end, c);
        // SAFETY: as the contract says. A fixed tap count unrolls the sums (3×3 and 5×5).
        unsafe {
            match offsets.len() {
                3 => blocks::<3>(sums, geometry, flat, out),
                10 => blocks::<10>(sums, geometry, flat, out),
                _ => blocks::<0>(sums, geometry, flat, out),
            }
        }
    }

    type Sums<'a> = (
        &'a [u32],
        &'a [usize],
        &'a [i32],
        i32,
        &'a Requantize,
        usize,
    );

    /// [`channel`] with `K` groups of four taps (`0`: `offsets.len()`).
    ///
    /// Safety: as [`channel`]'s, and `K` is 0 or `offsets.len()`.
    #[inline]
    #[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vnni")]
    unsafe fn blocks<const K: usize>(
        (quads, offsets, weights, correction, end, c): Sums,
        (pitch, out_w, blocks): (usize, usize, usize),
        flat: &mut [i8],
        out: &mut [i8],
    ) {
        let n = if K == 0 { offsets.len() } else { K };
        let (offsets, weights) = (&offsets[..n], &weights[..n]);
        let q = quads.as_ptr();
        let bias = _mm512_set1_epi32(end.bias[c].wrapping_add(correction));
        let scale = _mm512_set1_ps(end.scale[c]);
        let zp = _mm512_set1_epi32(end.zero_point);
        let block = |o: usize| {
            // Two chains, so that the sums' latencies overlap.
            let (mut even, mut odd) = (bias, _mm512_setzero_si512());
            for (k, (&off, &w)) in offsets.iter().zip(weights).enumerate() {
                // SAFETY: `o + off + 16 ≤ quads.len()` by the contract.
                let x = unsafe { _mm512_loadu_si512(q.add(o + off).cast()) };
                if k % 2 == 0 {
                    even = _mm512_dpbusd_epi32(even, x, _mm512_set1_epi32(w));
                } else {
                    odd = _mm512_dpbusd_epi32(odd, x, _mm512_set1_epi32(w));
                }
            }
            let f = _mm512_mul_ps(_mm512_cvtepi32_ps(_mm512_add_epi32(even, odd)), scale);
            quantize_i8x16(f, zp)
        };
        let rows = out.len() / out_w.max(1);
        if blocks < rows * out_w.div_ceil(16) {
            for b in 0..blocks {
                let bytes = block(16 * b);
                // SAFETY: `16 · blocks ≤ flat.len()` by the contract.
                unsafe { _mm_storeu_si128(flat.as_mut_ptr().add(16 * b).cast(), bytes) };
            }
            let mask = (u32::MAX >> (32 - out_w.min(16))) as u16;
            for (oy, row) in out.chunks_exact_mut(out_w).enumerate() {
                if out_w > 16 {
                    row.copy_from_slice(&flat[oy * pitch..oy * pitch + out_w]);
                    continue;
                }
                // SAFETY: the mask keeps both inside the row: `oy · pitch + out_w ≤ 16 ·
                // blocks` by the contract.
                unsafe {
                    let v = _mm_maskz_loadu_epi8(mask, flat.as_ptr().add(oy * pitch).cast());
                    _mm_mask_storeu_epi8(row.as_mut_ptr().cast(), mask, v);
                }
            }
            return;
        }
        for (oy, row) in out.chunks_exact_mut(out_w).enumerate() {
            for bx in (0..out_w).step_by(16) {
                let bytes = block(oy * pitch + bx);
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
            // Flattened blocks with 3 and 10 groups, and the generic count (7×7, 9×9).
            (6, (7, 7), 3, 1, 1, 9),
            (4, (7, 7), 7, 1, 3, -100),
            (3, (12, 12), 9, 1, 4, 1),
            // Rows of two pieces, both strides.
            (3, (9, 70), 3, 1, 1, 5),
            (2, (10, 128), 5, 2, 2, -9),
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
        let padded = kernel::Geometry::new(1, 9, 9, (3, 3), (1, 1), (17, 1)).unwrap();
        assert!(Int8Kernel::new(padded, &[0; 9], 0).is_none());
        assert!(Int8Kernel::new(g, &[0; 35], 0).is_none());
        assert!(Int8Kernel::new(g, &[0; 36], 128).is_none());
        let wide = kernel::Geometry::new(1, 2, 64 * MAX_PIECES + 1, (3, 3), (1, 1), (1, 1));
        assert!(Int8Kernel::new(wide.unwrap(), &[0; 9], 0).is_none());
        let kernel = Int8Kernel::new(g, &[1; 36], 0).unwrap();
        let end = Requantize::new(vec![0; 4], vec![1.0; 4], 0).unwrap();
        let mut y = vec![0i8; 4 * 81];
        assert!(!kernel.image(&[0i8; 10], &end, &mut y, &mut Int8Scratch::default()));
    }
}
