//! Armv7E-M (Cortex-M4/M7) DSP extension: SXTB16 + SMLAD, two 16-bit MACs a cycle.
//!
//! The query is widened once per search into 16-bit pairs laid out as SXTB16 splits a
//! word (bytes 0 and 2, then bytes 1 and 3), so each 4 code bytes cost one load share,
//! two SXTB16 (one with ROR #8) and two SMLAD. Through `asm!`: `core::arch::arm`'s
//! `__sxtb16` / `__smlad` are unstable (`stdarch_arm_dsp`). The loop reads codes with
//! LDRD, which needs word alignment: a code that is not word-aligned (a table image not
//! placed at a 4-byte boundary) takes the portable loop instead, as does a code longer
//! than [`CAP`] and the last `len % 32` bytes of any code.
#![allow(unsafe_code)]

use super::{Dots, Portable};

/// The longest code the widened query holds (CEUSP's 2560-d Int8 codes); 2 bytes of stack
/// per code byte.
pub(in crate::search) const CAP: usize = 2560;

/// Bytes per iteration of the assembly loop.
const STEP: usize = 32;

/// 8 code bytes: two code words (LDRD), their four widened query words (LDM into r0-r3,
/// ascending as LDM requires), 4 SXTB16, 4 SMLAD.
macro_rules! dsp_step {
    () => {
        concat!(
            "ldrd {t0}, {t1}, [{code}], #8\n",
            "ldm {wide}!, {{r0, r1, r2, r3}}\n",
            "sxtb16 {y}, {t0}\n",
            "smlad {acc}, {y}, r0, {acc}\n",
            "sxtb16 {y}, {t0}, ror #8\n",
            "smlad {acc}, {y}, r1, {acc}\n",
            "sxtb16 {y}, {t1}\n",
            "smlad {acc}, {y}, r2, {acc}\n",
            "sxtb16 {y}, {t1}, ror #8\n",
            "smlad {acc}, {y}, r3, {acc}\n",
        )
    };
}

/// The DSP kernel for one query.
pub(in crate::search) struct Dsp<'q> {
    query: &'q [i8],
    /// Per query word `w`: `(q[4w], q[4w+2])`, then `(q[4w+1], q[4w+3])`, as i16 pairs
    /// (low half first); `2 · (query.len() / 4)` words.
    wide: &'q [u32],
}

/// The widened query's buffer, on the caller's stack (not moved: 5 KiB).
pub(in crate::search) type Wide = [u32; CAP / 2];

impl<'q> Dsp<'q> {
    /// The kernel for `query`, widened into `wide`; `None` for a query longer than
    /// [`CAP`].
    pub(in crate::search) fn new(query: &'q [i8], wide: &'q mut Wide) -> Option<Self> {
        if query.len() > CAP {
            return None;
        }
        let pair = |lo: i8, hi: i8| (lo as i16 as u16 as u32) | ((hi as i16 as u16 as u32) << 16);
        for (w, q) in wide.chunks_exact_mut(2).zip(query.chunks_exact(4)) {
            w[0] = pair(q[0], q[2]);
            w[1] = pair(q[1], q[3]);
        }
        let words = query.len() / 4 * 2;
        Some(Dsp {
            query,
            wide: wide.get(..words).unwrap_or_default(),
        })
    }
}

impl Dots for Dsp<'_> {
    #[inline]
    fn one(&self, code: &[i8]) -> i32 {
        let n = self.query.len();
        let steps = n / STEP;
        if code.len() != n || !code.as_ptr().cast::<u32>().is_aligned() || steps == 0 {
            return Portable::new(self.query).one(code);
        }
        let done = steps * STEP;
        let mut acc: i32 = 0;
        if self.wide.len() < steps * STEP / 2 {
            return Portable::new(self.query).one(code);
        }
        // SAFETY: the loop runs `steps ≥ 1` times; each reads 32 code bytes from `code`
        // (word-aligned, checked above; `steps · 32 ≤ n = code.len()`) and 16 words of
        // `wide` (`steps · 16` words, checked just above; `[u32]` is word-aligned),
        // and writes only the named registers. SXTB16 and SMLAD exist on Armv7E-M
        // (`ceusp_arm_dsp` is set for such targets only). The sum is exact: at most
        // 2560 · 128² < 2³¹.
        unsafe {
            core::arch::asm!(
                "2:",
                dsp_step!(),
                dsp_step!(),
                dsp_step!(),
                dsp_step!(),
                "subs {n}, {n}, #1",
                "bne 2b",
                code = inout(reg) code.as_ptr() => _,
                wide = inout(reg) self.wide.as_ptr() => _,
                n = inout(reg) steps => _,
                acc = inout(reg) acc,
                t0 = out(reg) _,
                t1 = out(reg) _,
                y = out(reg) _,
                out("r0") _,
                out("r1") _,
                out("r2") _,
                out("r3") _,
                options(nostack, readonly),
            );
        }
        if done < n {
            let rest = Portable::new(self.query.get(done..).unwrap_or_default());
            acc += rest.one(code.get(done..).unwrap_or_default());
        }
        acc
    }
}
