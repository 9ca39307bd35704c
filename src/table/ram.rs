//! A fixed-capacity table in RAM, for building and updating tables on the device.

use super::{format, Codec, EntryRef, Gallery, TableError, TableMeta, TableView};
use crate::descriptor::{quantize_into, Query};
use crate::geo::GeoPoint;

#[derive(Clone, Debug, PartialEq)]
struct Slot<const D: usize> {
    tile_id: u32,
    position: GeoPoint,
    scale: f32,
    codes: [i8; D],
}

/// Up to `N` tiles of `D`-dimensional int8 codes, with no allocator.
///
/// Occupies about `N · (D + 16)` bytes wherever it is placed: put large tables in a
/// `static` (firmware) or a `Box` (host), not on the stack. Entries keep insertion
/// order, so search results (ties broken by entry order) are deterministic.
#[derive(Clone, Debug)]
pub struct RamTable<const N: usize, const D: usize> {
    meta: TableMeta,
    slots: heapless::Vec<Slot<D>, N>,
}

impl<const N: usize, const D: usize> RamTable<N, D> {
    /// An empty table. Only the [`Codec::Int8`] codec is held in RAM.
    pub const fn new(meta: TableMeta) -> Self {
        let meta = TableMeta {
            codec: Codec::Int8,
            ..meta
        };
        RamTable {
            meta,
            slots: heapless::Vec::new(),
        }
    }

    /// Copies a flash table into RAM (e.g. to patch a few tiles on the device).
    ///
    /// Only Int8 tables: a [`Codec::PcaInt8`] table gives
    /// `TableError::UnsupportedCodec(2)` (its codes need the projection, which a
    /// `RamTable` does not hold).
    pub fn from_view(view: &TableView<'_>) -> Result<Self, TableError> {
        if view.meta().codec != Codec::Int8 {
            return Err(TableError::UnsupportedCodec(view.meta().codec.id()));
        }
        if view.descriptor_dim() != D {
            return Err(TableError::DimensionMismatch {
                expected: D,
                found: view.descriptor_dim(),
            });
        }
        let mut t = Self::new(*view.meta());
        for e in view.iter() {
            let mut codes = [0i8; D];
            codes.copy_from_slice(e.codes);
            t.insert_code(e.tile_id, e.position, &Query::new(&codes, e.scale)?)?;
        }
        Ok(t)
    }

    /// Quantizes `descriptor` and appends it as tile `tile_id`.
    pub fn insert(
        &mut self,
        tile_id: u32,
        position: GeoPoint,
        descriptor: &[f32],
    ) -> Result<(), TableError> {
        let slot = Self::slot(tile_id, position, descriptor)?;
        self.push(slot)
    }

    /// Appends an already-quantized code (length `D`) as tile `tile_id`.
    pub fn insert_code(
        &mut self,
        tile_id: u32,
        position: GeoPoint,
        code: &Query<'_>,
    ) -> Result<(), TableError> {
        let mut codes = [0i8; D];
        if code.codes().len() != D {
            return Err(TableError::DimensionMismatch {
                expected: D,
                found: code.codes().len(),
            });
        }
        codes.copy_from_slice(code.codes());
        self.push(Slot {
            tile_id,
            position,
            scale: code.scale(),
            codes,
        })
    }

    /// Replaces the descriptor and position of an existing tile (its order is kept).
    pub fn update(
        &mut self,
        tile_id: u32,
        position: GeoPoint,
        descriptor: &[f32],
    ) -> Result<(), TableError> {
        let i = self
            .index_of(tile_id)
            .ok_or(TableError::UnknownTile(tile_id))?;
        self.slots[i] = Self::slot(tile_id, position, descriptor)?;
        Ok(())
    }

    /// Removes a tile, keeping the order of the others.
    pub fn remove(&mut self, tile_id: u32) -> Result<(), TableError> {
        let i = self
            .index_of(tile_id)
            .ok_or(TableError::UnknownTile(tile_id))?;
        self.slots.remove(i);
        Ok(())
    }

    /// Removes every tile.
    pub fn clear(&mut self) {
        self.slots.clear();
    }

    /// The entry index of a tile id.
    pub fn index_of(&self, tile_id: u32) -> Option<usize> {
        self.slots.iter().position(|s| s.tile_id == tile_id)
    }

    /// Changes the header metadata (the codec stays [`Codec::Int8`]).
    pub fn set_meta(&mut self, meta: TableMeta) {
        self.meta = TableMeta {
            codec: Codec::Int8,
            ..meta
        };
    }

    /// Bytes [`RamTable::write_to`] needs.
    pub fn image_len(&self) -> usize {
        format::image_len(0, format::entry_stride(D), self.slots.len()).unwrap_or(usize::MAX)
    }

    /// Serialises the table as a flash image into `out`; returns the bytes written.
    pub fn write_to(&self, out: &mut [u8]) -> Result<usize, TableError> {
        format::write_image(
            &self.meta,
            D,
            D,
            &[],
            self.slots.iter().map(Self::entry_ref),
            out,
        )
    }

    fn slot(tile_id: u32, position: GeoPoint, descriptor: &[f32]) -> Result<Slot<D>, TableError> {
        let mut codes = [0i8; D];
        let scale = quantize_into(descriptor, &mut codes)?;
        Ok(Slot {
            tile_id,
            position,
            scale,
            codes,
        })
    }

    fn push(&mut self, slot: Slot<D>) -> Result<(), TableError> {
        if D == 0 || D > crate::descriptor::MAX_DIM {
            return Err(TableError::DimensionMismatch {
                expected: D,
                found: D,
            });
        }
        if self.index_of(slot.tile_id).is_some() {
            return Err(TableError::DuplicateTile(slot.tile_id));
        }
        self.slots
            .push(slot)
            .map_err(|_| TableError::Capacity { capacity: N })
    }

    fn entry_ref(s: &Slot<D>) -> EntryRef<'_> {
        EntryRef {
            tile_id: s.tile_id,
            position: s.position,
            scale: s.scale,
            codes: &s.codes,
        }
    }
}

impl<const N: usize, const D: usize> Gallery for RamTable<N, D> {
    fn meta(&self) -> &TableMeta {
        &self.meta
    }
    fn descriptor_dim(&self) -> usize {
        D
    }
    fn code_len(&self) -> usize {
        D
    }
    fn len(&self) -> usize {
        self.slots.len()
    }
    fn entry(&self, index: usize) -> Option<EntryRef<'_>> {
        self.slots.get(index).map(Self::entry_ref)
    }
}
