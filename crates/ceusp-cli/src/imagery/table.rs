//! Imagery → table image: plan, the streaming pass, then the table (and, on request, the
//! crops + CSV that `build-table --tiles` reads back into the same table).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use ceusp_edge::table::PcaParams;
use ceusp_encoder::Encoder;

use super::build::{build_descriptors, crop_file, Checkpoint, ImageryOutcome};
use super::grid::{plan_grid, Area, GridPlan};
use super::source::Imagery;
use super::ImageryError;
use crate::eval::{self, Item, TableCodec};

/// How to tile the imagery.
#[derive(Clone, Debug)]
pub struct ImageryTableSpec {
    /// Grid step, metres.
    pub spacing_m: f64,
    /// Ground side of a crop, metres.
    pub tile_m: f64,
    /// The area; `None`: the whole imagery.
    pub area: Option<Area>,
    /// The table's codec.
    pub codec: TableCodec,
    /// The checkpoint file.
    pub checkpoint: PathBuf,
    /// Also write the crops and their `tiles.csv` here.
    pub save_crops: Option<PathBuf>,
    /// A missing XYZ tile is an error instead of a skipped crop.
    pub strict: bool,
}

/// Plans, encodes (resuming from the checkpoint) and builds the table image. `progress`
/// gets `(done, planned)`, first once the plan is known.
pub fn imagery_table(
    src: &mut dyn Imagery,
    encoder: &Encoder,
    model_sha256: [u8; 32],
    spec: &ImageryTableSpec,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<(Vec<u8>, GridPlan, ImageryOutcome), ImageryError> {
    let area = match &spec.area {
        Some(a) => a.clone(),
        None => Area::of_imagery(src.georef())?,
    };
    let plan = plan_grid(src.georef(), &area, spec.spacing_m, spec.tile_m)?;
    let (image, outcome) = plan_table(src, encoder, model_sha256, &plan, spec, None, progress)?;
    Ok((image, plan, outcome))
}

/// The table of the crops of `plan` (a whole area, or one region shard): encoded with
/// resume, then built with `projection` when given (a region's), else fitted here.
/// `spec`'s codec, checkpoint, crops and strictness apply; its grid fields do not.
pub fn plan_table(
    src: &mut dyn Imagery,
    encoder: &Encoder,
    model_sha256: [u8; 32],
    plan: &GridPlan,
    spec: &ImageryTableSpec,
    projection: Option<&PcaParams>,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<(Vec<u8>, ImageryOutcome), ImageryError> {
    let contract = encoder.contract();
    let ckpt = Checkpoint::new(
        &spec.checkpoint,
        model_sha256,
        &src.describe(),
        plan,
        contract.size,
        contract.descriptor_dim,
    );
    let n = plan.tiles.len();
    let outcome = build_descriptors(
        src,
        plan,
        encoder,
        &ckpt,
        spec.save_crops.as_deref(),
        spec.strict,
        &|k| progress(k, n),
    )?;
    if outcome.tiles.is_empty() {
        return Err(ImageryError::BadParameter(format!(
            "none of the {n} crops could be encoded ({:?})",
            outcome.skipped
        )));
    }
    let items = items(&outcome, spec.save_crops.as_deref());
    let image = match projection {
        Some(p) => eval::build_table_with(
            &items,
            &outcome.descriptors,
            spec.codec,
            model_sha256,
            Some(p),
        ),
        None => eval::build_table(&items, &outcome.descriptors, spec.codec, model_sha256),
    }
    .map_err(ImageryError::Table)?;
    if let Some(dir) = &spec.save_crops {
        let mut csv = String::from("file,lat,lon,tile_id\n");
        for it in &items {
            let _ = writeln!(
                csv,
                "{},{:.7},{:.7},{}",
                crop_file(it.tile_id),
                it.position.lat_deg(),
                it.position.lon_deg(),
                it.tile_id
            );
        }
        let path = dir.join("tiles.csv");
        crate::fsio::write_atomic(&path, csv.as_bytes())
            .map_err(|e| ImageryError::io(&path, std::io::Error::other(e.to_string())))?;
    }
    Ok((image, outcome))
}

/// The table's items: one per encoded crop, at its centre.
fn items(outcome: &ImageryOutcome, dir: Option<&Path>) -> Vec<Item> {
    outcome
        .tiles
        .iter()
        .map(|t| Item {
            location: t.tile_id.to_string(),
            tile_id: t.tile_id,
            position: t.centre,
            path: dir
                .map(|d| d.join(crop_file(t.tile_id)))
                .unwrap_or_default(),
            height_m: None,
        })
        .collect()
}
