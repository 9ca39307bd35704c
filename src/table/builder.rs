//! Host-side table builder (feature `std`).

use std::collections::HashSet;
use std::vec::Vec;

use super::{format, projection, Codec, EntryRef, Field, PcaParams, TableError, TableMeta};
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
///
/// For the compact [`Codec::PcaInt8`] codec, fit a projection first and use
/// [`TableBuilder::with_pca`]:
///
/// ```
/// use ceusp_edge::{geo::GeoPoint, table::{Codec, Gallery, PcaParams, TableBuilder, TableMeta, TableView}};
/// use ceusp_edge::search::{prepare_query, top_k, TopK};
/// let tiles: Vec<Vec<f32>> = (0..32)
///     .map(|i| (0..16).map(|d| ((i * 7 + d * 3) % 11) as f32 - 5.0).collect())
///     .collect();
/// let pca = PcaParams::fit(&tiles, 4)?; // 16-d descriptors → 4-byte codes
/// let origin = GeoPoint::from_degrees(30.0, 120.0)?;
/// let mut b = TableBuilder::with_pca(TableMeta::new(origin), pca);
/// for (i, t) in tiles.iter().enumerate() {
///     b.push(i as u32, origin, t)?;
/// }
/// let image = b.build()?;
/// let view = TableView::parse_expecting(&image, 16)?;
/// assert_eq!((view.meta().codec, view.code_len()), (Codec::PcaInt8, 4));
/// // A query goes through the table's projection.
/// let (mut work, mut codes) = ([0.0f32; 4], [0i8; 4]);
/// let q = prepare_query(&view, &tiles[5], &mut work, &mut codes)?;
/// let top: TopK<1> = top_k(&view, &q, None)?;
/// assert!(top[0].score > 0.99);
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub struct TableBuilder {
    meta: TableMeta,
    descriptor_dim: usize,
    code_len: usize,
    pca: Option<PcaParams>,
    rows: Vec<Row>,
    ids: HashSet<u32>,
}

impl TableBuilder {
    /// A builder for descriptors of `descriptor_dim` components, stored with the codec
    /// of `meta` — which must be [`Codec::Int8`] here: a [`Codec::PcaInt8`] table needs
    /// its projection ([`TableBuilder::with_pca`]), and `push`/`build` return
    /// `BadField(CodecParams)` without it.
    pub fn new(meta: TableMeta, descriptor_dim: usize) -> Self {
        TableBuilder {
            meta,
            descriptor_dim,
            code_len: descriptor_dim,
            pca: None,
            rows: Vec::new(),
            ids: HashSet::new(),
        }
    }

    /// A builder for a [`Codec::PcaInt8`] table with this projection: descriptors of
    /// `params.input_dim()` components, codes of `params.output_dim()` bytes. Sets
    /// `meta.codec`.
    pub fn with_pca(meta: TableMeta, params: PcaParams) -> Self {
        TableBuilder {
            meta: TableMeta {
                codec: Codec::PcaInt8,
                ..meta
            },
            descriptor_dim: params.input_dim(),
            code_len: params.output_dim(),
            pca: Some(params),
            rows: Vec::new(),
            ids: HashSet::new(),
        }
    }

    /// The projection of a PcaInt8 builder.
    pub fn pca(&self) -> Option<&PcaParams> {
        self.pca.as_ref()
    }

    /// Encodes (Int8: quantizes; PcaInt8: projects and quantizes) and adds one tile.
    /// Tile ids must be unique.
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
        let codes = match (self.meta.codec, &self.pca) {
            (Codec::Int8, _) => {
                let mut codes = vec![0i8; self.descriptor_dim];
                let scale = quantize_into(descriptor, &mut codes)?;
                (codes, scale)
            }
            (Codec::PcaInt8, Some(pca)) => {
                let mut work = vec![0.0f32; self.code_len];
                let mut codes = vec![0i8; self.code_len];
                let scale =
                    projection::encode(&pca.projection(), descriptor, &mut work, &mut codes)?;
                (codes, scale)
            }
            (Codec::PcaInt8, None) => return Err(TableError::BadField(Field::CodecParams)),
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

    /// Adds one tile already encoded by a table of the same codec (and projection): its
    /// codes and scale are copied as they are, so merging shard tables re-encodes nothing.
    pub fn push_encoded(&mut self, entry: EntryRef<'_>) -> Result<&mut Self, TableError> {
        if entry.codes.len() != self.code_len {
            return Err(TableError::DimensionMismatch {
                expected: self.code_len,
                found: entry.codes.len(),
            });
        }
        if !crate::descriptor::scale_is_valid(entry.scale) {
            return Err(TableError::Descriptor(
                crate::descriptor::DescriptorError::BadScale,
            ));
        }
        if !self.ids.insert(entry.tile_id) {
            return Err(TableError::DuplicateTile(entry.tile_id));
        }
        self.rows.push(Row {
            tile_id: entry.tile_id,
            position: entry.position,
            scale: entry.scale,
            codes: entry.codes.to_vec(),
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
            return Err(TableError::BadField(Field::DescriptorDim));
        }
        let params: &[u8] = match (self.meta.codec, &self.pca) {
            (Codec::Int8, _) => &[],
            (Codec::PcaInt8, Some(pca)) => pca.as_bytes(),
            (Codec::PcaInt8, None) => return Err(TableError::BadField(Field::CodecParams)),
        };
        let stride = format::entry_stride(self.code_len);
        let len = format::image_len(params.len(), stride, self.rows.len())
            .ok_or(TableError::SizeOverflow)?;
        let mut out = vec![0u8; len];
        let rows = self.rows.iter().map(|r| EntryRef {
            tile_id: r.tile_id,
            position: r.position,
            scale: r.scale,
            codes: &r.codes,
        });
        let n = format::write_image(
            &self.meta,
            self.descriptor_dim,
            self.code_len,
            params,
            rows,
            &mut out,
        )?;
        out.truncate(n);
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::table::{Gallery, TableView};

    fn descriptors() -> Vec<Vec<f32>> {
        (0..24)
            .map(|i| {
                (0..16)
                    .map(|d| ((i * 5 + d * 3) % 13) as f32 - 6.0)
                    .collect()
            })
            .collect()
    }

    /// A table rebuilt from another's entries, in the same order, is the same bytes.
    #[test]
    fn encoded_entries_rebuild_the_same_table() {
        let origin = GeoPoint::from_degrees(30.0, 120.0).unwrap();
        let d = descriptors();
        for pca in [None, Some(PcaParams::fit(&d, 4).unwrap())] {
            let mut a = match &pca {
                None => TableBuilder::new(TableMeta::new(origin), 16),
                Some(p) => TableBuilder::with_pca(TableMeta::new(origin), p.clone()),
            };
            for (i, v) in d.iter().enumerate() {
                a.push(i as u32 * 3, origin, v).unwrap();
            }
            let image = a.build().unwrap();
            let view = TableView::parse(&image).unwrap();
            let mut b = match &pca {
                None => TableBuilder::new(TableMeta::new(origin), 16),
                Some(p) => TableBuilder::with_pca(TableMeta::new(origin), p.clone()),
            };
            for e in view.iter() {
                b.push_encoded(e).unwrap();
            }
            assert_eq!(b.build().unwrap(), image);
            let e = view.entry(0).unwrap();
            assert_eq!(b.push_encoded(e).err(), Some(TableError::DuplicateTile(0)));
            let bad = EntryRef {
                tile_id: 1,
                scale: f32::NAN,
                ..e
            };
            assert!(matches!(
                b.push_encoded(bad),
                Err(TableError::Descriptor(_))
            ));
            let short = EntryRef {
                tile_id: 1,
                codes: &e.codes[1..],
                ..e
            };
            assert!(matches!(
                b.push_encoded(short),
                Err(TableError::DimensionMismatch { .. })
            ));
        }
    }
}
