//! Entry records validated once, read raw: what the search's fast path scans.

use super::format::{self, entry_offset};
use super::EntryRef;

/// A table's entry records as raw bytes at a fixed stride, every one of them already
/// validated (position in range, scale in `0 ..= MAX_SCALE`, code present).
///
/// Only this crate's tables make one ([`TableView`](super::TableView) after `parse`), so
/// that [`crate::search`] can read codes and scales without decoding or re-checking each
/// entry. A [`Gallery`](super::Gallery) implemented elsewhere returns `None` from
/// [`Gallery::records`](super::Gallery::records) and is scanned entry by entry.
#[derive(Clone, Copy, Debug)]
pub struct Records<'a> {
    /// Exactly `count · stride` bytes.
    bytes: &'a [u8],
    stride: usize,
    code_len: usize,
    count: usize,
}

impl<'a> Records<'a> {
    /// The records of `bytes` (the entry section of an image), or `None` if the layout is
    /// not the version-1 one (`stride ≥ 16 + code_len`, a whole number of records).
    ///
    /// The caller has validated every record's fields.
    pub(crate) fn from_validated(bytes: &'a [u8], stride: usize, code_len: usize) -> Option<Self> {
        if code_len == 0 || stride < entry_offset::CODE.checked_add(code_len)? {
            return None;
        }
        if !bytes.len().is_multiple_of(stride) {
            return None;
        }
        Some(Records {
            bytes,
            stride,
            code_len,
            count: bytes.len() / stride,
        })
    }

    /// Number of records.
    pub(crate) fn len(&self) -> usize {
        self.count
    }

    /// Bytes of code per record.
    // Read by the SIMD kernels (x86-64 with std, aarch64) only.
    #[cfg_attr(
        not(any(all(feature = "std", target_arch = "x86_64"), target_arch = "aarch64")),
        allow(dead_code)
    )]
    pub(crate) fn code_len(&self) -> usize {
        self.code_len
    }

    /// Bytes from one record to the next.
    pub(crate) fn stride(&self) -> usize {
        self.stride
    }

    /// The whole record section: `len() · stride()` bytes, record `i` at `i · stride()`,
    /// its code at `i · stride() + 16`, `code_len()` bytes (the invariants the SIMD
    /// kernels rely on).
    pub(crate) fn bytes(&self) -> &'a [u8] {
        self.bytes
    }

    /// Record `i`'s code and scale, or `None` past the end.
    #[inline(always)]
    pub(crate) fn code_scale(&self, i: usize) -> Option<(&'a [i8], f32)> {
        let at = i.checked_mul(self.stride)?;
        let rec = self.bytes.get(at..at.checked_add(self.stride)?)?;
        Some((self.code_of(rec)?, Self::scale_of(rec)))
    }

    /// The code of a record slice.
    #[inline(always)]
    fn code_of(&self, rec: &'a [u8]) -> Option<&'a [i8]> {
        let c = rec.get(entry_offset::CODE..entry_offset::CODE + self.code_len)?;
        Some(bytemuck::cast_slice(c))
    }

    /// The scale of a record slice (validated when the records were made).
    #[inline(always)]
    fn scale_of(rec: &[u8]) -> f32 {
        f32::from_bits(format::read_u32(rec, entry_offset::SCALE))
    }

    /// Record `i`'s scale, or 0 past the end.
    #[inline(always)]
    pub(crate) fn scale(&self, i: usize) -> f32 {
        i.checked_mul(self.stride)
            .and_then(|at| self.bytes.get(at..at.checked_add(self.stride)?))
            .map_or(0.0, Self::scale_of)
    }

    /// Record `i`'s latitude and longitude (degrees × 10⁷), or `None` past the end.
    #[inline(always)]
    pub(crate) fn position_e7(&self, i: usize) -> Option<(i32, i32)> {
        let at = i.checked_mul(self.stride)?;
        let rec = self.bytes.get(at..at.checked_add(self.stride)?)?;
        Some((
            format::read_u32(rec, entry_offset::LAT_E7) as i32,
            format::read_u32(rec, entry_offset::LON_E7) as i32,
        ))
    }

    /// Record `i` decoded (for the few entries that enter a top-K).
    pub(crate) fn entry(&self, i: usize) -> Option<EntryRef<'a>> {
        let at = i.checked_mul(self.stride)?;
        let rec = self.bytes.get(at..at.checked_add(self.stride)?)?;
        format::decode_entry(rec, self.code_len)
    }
}
