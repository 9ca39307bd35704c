//! Host-side table builder (feature `std`).

use std::collections::HashSet;
use std::vec::Vec;

use super::{format, Codec, EntryRef, TableError, TableMeta};
use crate::descriptor::quantize_into;
use crate::geo::GeoPoint;

struct Row {
    tile_id: u32,
    position: GeoPoint,
    scale: f32,
    codes: Vec<i8>,
}

/// Collects tile descriptors of one dimension and writes a flash image.
///
/// ```
/// use ceusp_edge::{geo::GeoPoint, table::{TableBuilder, TableMeta, TableView, Gallery}};
/// let mut b = TableBuilder::new(TableMeta::new(GeoPoint::from_degrees(30.0, 120.0)?), 3);
/// b.push(7, GeoPoint::from_degrees(30.001, 120.002)?, &[0.2, 0.5, -0.1])?;
/// let image = b.build()?;
/// let view = TableView::parse(&image)?;
/// assert_eq!(view.entry(0).unwrap().tile_id, 7);
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub struct TableBuilder {
    meta: TableMeta,
    descriptor_dim: usize,
    rows: Vec<Row>,
    ids: HashSet<u32>,
}

impl TableBuilder {
    /// A builder for descriptors of `descriptor_dim` components.
    pub fn new(meta: TableMeta, descriptor_dim: usize) -> Self {
        TableBuilder {
            meta,
            descriptor_dim,
            rows: Vec::new(),
            ids: HashSet::new(),
        }
    }

    /// Quantizes and adds one tile. Tile ids must be unique.
    pub fn push(
        &mut self,
        tile_id: u32,
        position: GeoPoint,
        descriptor: &[f32],
    ) -> Result<&mut Self, TableError> {
        if descriptor.len() != self.descriptor_dim {
            return Err(TableError::DimensionMismatch {
                expected: self.descriptor_dim,
                found: descriptor.len(),
            });
        }
        if self.ids.contains(&tile_id) {
            return Err(TableError::DuplicateTile(tile_id));
        }
        let codes = match self.meta.codec {
            Codec::Int8 => {
                let mut codes = vec![0i8; self.descriptor_dim];
                let scale = quantize_into(descriptor, &mut codes)?;
                (codes, scale)
            }
        };
        self.ids.insert(tile_id);
        self.rows.push(Row {
            tile_id,
            position,
            scale: codes.1,
            codes: codes.0,
        });
        Ok(self)
    }

    /// Tiles added so far.
    pub fn len(&self) -> usize {
        self.rows.len()
    }

    /// Whether no tile was added.
    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }

    /// Writes the image.
    pub fn build(&self) -> Result<Vec<u8>, TableError> {
        if self.descriptor_dim == 0 || self.descriptor_dim > crate::descriptor::MAX_DIM {
            return Err(TableError::BadField(super::Field::DescriptorDim));
        }
        let stride = format::entry_stride(self.meta.codec.code_len(self.descriptor_dim));
        let len = format::image_len(0, stride, self.rows.len()).ok_or(TableError::SizeOverflow)?;
        let mut out = vec![0u8; len];
        let rows = self.rows.iter().map(|r| EntryRef {
            tile_id: r.tile_id,
            position: r.position,
            scale: r.scale,
            codes: &r.codes,
        });
        let n = format::write_image(&self.meta, self.descriptor_dim, rows, &mut out)?;
        out.truncate(n);
        Ok(out)
    }
}
