//! The bundled models end to end on sim splits generated at test time: the int8 model
//! with the int8 table must cost at most 1.0 point of the float reference's R@1 and
//! SDM@1 on the training world's held-out area (and within `UNSEEN_INT8_POINTS` on a
//! held-out appearance style and on rectified oblique frames); rectified 45° frames must
//! beat the same frames as shot, and their gap to nadir frames of the same places is
//! printed; the compact codec's cost is measured and bounded; the
//! table round-trips through the flash format; bad inputs give typed errors. The tract
//! rewrite checks also run on the previous (ConvNeXt-atto) bundled model, whose shapes
//! the native kernels were written for.
//!
//! `cargo test --release -p host-tests --test pipeline_int8 -- --nocapture` prints the gaps.
//! The unseen-world accuracy run (three more splits, about 10 minutes on 2 cores) is
//! left out of the test command; run it with
//! `cargo test --release -p host-tests --test pipeline_int8 -- --ignored --nocapture`.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use ceusp_cli::eval::{self, Scores, Split, TableCodec};
use ceusp_edge::table::{Gallery, TableError, TableView};
use ceusp_edge::{Error, ErrorKind};
use ceusp_encoder::preprocess::RectifyOptions;
use ceusp_encoder::{Encoder, EncoderError, InputContract, Rewrites};
use ceusp_sim::dataset::PoseTable;
use ceusp_sim::{generate_dataset, DatasetSpec, Preset};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn model(precision: &str) -> PathBuf {
    bundled(&format!("models/bundled/ceusp_edge_{precision}.onnx"))
}

/// The previous bundled model (ConvNeXt-atto trained from scratch on the sim).
fn previous_model(precision: &str) -> PathBuf {
    bundled(&format!(
        "models/bundled/convnext_atto_sim/ceusp_edge_{precision}.onnx"
    ))
}

fn bundled(rel: &str) -> PathBuf {
    let p = repo().join(rel);
    assert!(
        p.is_file(),
        "{} missing: the bundled models are committed",
        p.display()
    );
    p
}

/// The bundled model's world (seed 1), 240 locations: 600 queries, 1 440 tiles.
fn split() -> &'static Split {
    static SPLIT: OnceLock<Split> = OnceLock::new();
    SPLIT.get_or_init(|| {
        let mut spec = DatasetSpec::preset(Preset::Default, 1);
        spec.train = 40;
        spec.test = 200;
        Split::denseuav(&render("pipeline-int8-sim", &spec)).expect("split opens")
    })
}

/// Renders `spec` once into the test's scratch folder.
fn render(name: &str, spec: &DatasetSpec) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(name);
    if !dir.join("Dense_GPS_ALL.txt").is_file() {
        let _ = std::fs::remove_dir_all(&dir);
        generate_dataset(spec, &dir, &|_, _| {}).expect("sim split");
    }
    dir
}

/// An unseen world (seed 22), 150 locations (360 queries, 900 tiles): nadir north-up
/// frames, the same places shot 45° off nadir at any heading, and the held-out arid style.
fn unseen(kind: &str) -> PathBuf {
    let mut spec = DatasetSpec::preset(Preset::Default, 22);
    spec.train = 30;
    spec.test = 120;
    match kind {
        "nadir" => spec.track_heading = false,
        "oblique" => {
            spec.oblique_deg = Some((45.0, 45.0));
            spec.any_heading = true;
        }
        _ => spec.style = 3,
    }
    render(&format!("pipeline-int8-{kind}"), &spec)
}

/// f32 and int8 scores (int8 model + int8 table) of `split`, queries rectified from `poses`.
fn f32_and_int8(split: &Split, poses: Option<&PoseTable>) -> (Scores, Scores) {
    let mut out = scores(split, poses, &["f32", "int8"]);
    let int8 = out.pop().unwrap();
    (out.pop().unwrap(), int8)
}

/// Scores of `split` for each precision (`f32`: exact ranking; `int8`: int8 model + int8
/// table), queries rectified from `poses`.
fn scores(split: &Split, poses: Option<&PoseTable>, precisions: &[&str]) -> Vec<Scores> {
    let mut out = Vec::new();
    for &precision in precisions {
        let path = model(precision);
        let enc = Encoder::load(&path, InputContract::from_onnx(&path).unwrap()).unwrap();
        let queries = match poses {
            Some(p) => eval::encode_items_rectified(
                &enc,
                &split.queries,
                p,
                RectifyOptions::default(),
                &|_| {},
            )
            .unwrap(),
            None => eval::encode_items(&enc, &split.queries, None, &|_| {}).unwrap(),
        };
        let gallery = eval::encode_items(&enc, &split.gallery, None, &|_| {}).unwrap();
        out.push(if precision == "f32" {
            eval::score("f32", split, &eval::rank_exact(&queries, &gallery))
        } else {
            let table =
                eval::build_table(&split.gallery, &gallery, TableCodec::Int8, [0; 32]).unwrap();
            eval::score("int8", split, &eval::rank_table(&table, &queries).unwrap())
        });
    }
    out
}

/// int8 (model + table) within `points` of f32 on R@1 and SDM@1.
fn assert_int8_within(what: &str, f: &Scores, q: &Scores, points: f64) {
    let (dr1, dsdm) = (100.0 * (q.r1() - f.r1()), 100.0 * (q.sdm1() - f.sdm1()));
    println!(
        "{what}: {} queries × {} tiles: f32 R@1 {:.2} SDM@1 {:.2}; int8 + int8 table R@1 {:.2} SDM@1 {:.2} (ΔR@1 {dr1:+.2}, ΔSDM@1 {dsdm:+.2})",
        f.queries,
        f.gallery,
        100.0 * f.r1(),
        100.0 * f.sdm1(),
        100.0 * q.r1(),
        100.0 * q.sdm1()
    );
    // 1e-9: the gap of two share-of-queries ratios is not exact in binary floating point.
    assert!(
        dr1.abs() <= points + 1e-9,
        "{what}: int8 R@1 gap {dr1:.2} points"
    );
    assert!(
        dsdm.abs() <= points + 1e-9,
        "{what}: int8 SDM@1 gap {dsdm:.2} points"
    );
}

/// The real-imagery issue's target is 1 point on every split. On these small unseen
/// splits (360 queries: one query is 0.28 points) the percentile-calibrated int8 file is
/// within it on the Zen 5 EPYC (nadir −0.83, 45° rectified −0.56, held-out style 0.00);
/// the same file's gaps move by ~0.3 points between ISAs (tract's f32 kernels feed the
/// quantizers), so these are held to 2 points against regressions.
const UNSEEN_INT8_POINTS: f64 = 2.0;

struct Encoded {
    queries: Vec<Vec<f32>>,
    gallery: Vec<Vec<f32>>,
}

fn encoded(precision: &'static str) -> &'static Encoded {
    static F32: OnceLock<Encoded> = OnceLock::new();
    static INT8: OnceLock<Encoded> = OnceLock::new();
    let cell = if precision == "f32" { &F32 } else { &INT8 };
    cell.get_or_init(|| {
        let path = model(precision);
        let enc = Encoder::load(&path, InputContract::from_onnx(&path).unwrap()).unwrap();
        let s = split();
        Encoded {
            queries: eval::encode_items(&enc, &s.queries, None, &|_| {}).unwrap(),
            gallery: eval::encode_items(&enc, &s.gallery, None, &|_| {}).unwrap(),
        }
    })
}

/// Rectification is what lets an oblique gimbal use nadir tiles: 45° frames at any
/// heading, rectified from their poses, score far above the same frames as shot; their
/// distance to nadir north-up frames of the same places is measured and printed (the
/// real-imagery issue asks for 5 points; this model is not there, see models/README.md).
/// int8 stays close to f32 on those and on the held-out style (`UNSEEN_INT8_POINTS`).
#[test]
#[ignore = "accuracy run, ~10 min: cargo test --release -p host-tests --test pipeline_int8 -- --ignored"]
fn rectified_oblique_beats_as_shot_and_int8_holds_on_unseen_splits() {
    let nadir = Split::denseuav(&unseen("nadir")).unwrap();
    let oblique_dir = unseen("oblique");
    let oblique = Split::denseuav(&oblique_dir).unwrap();
    let poses = PoseTable::read(&oblique_dir.join("pose.csv")).unwrap();
    let (nf, nq) = f32_and_int8(&nadir, None);
    let (of, oq) = f32_and_int8(&oblique, Some(&poses));
    let shot = scores(&oblique, None, &["f32"]).remove(0);
    println!(
        "unseen world: nadir R@1 {:.2}; 45° oblique as shot {:.2}, rectified {:.2} ({:+.2} points from nadir)",
        100.0 * nf.r1(),
        100.0 * shot.r1(),
        100.0 * of.r1(),
        100.0 * (of.r1() - nf.r1())
    );
    assert!(
        of.r1() >= shot.r1() + 0.2,
        "rectification should lift R@1 by 20 points: {:.3} vs {:.3} as shot",
        of.r1(),
        shot.r1()
    );
    assert_int8_within("nadir, unseen world", &nf, &nq, UNSEEN_INT8_POINTS);
    assert_int8_within("oblique 45° rectified", &of, &oq, UNSEEN_INT8_POINTS);
    let style = Split::denseuav(&unseen("style3")).unwrap();
    let (sf, sq) = f32_and_int8(&style, None);
    assert_int8_within("held-out style 3", &sf, &sq, UNSEEN_INT8_POINTS);
}

/// Our tract graph rewrites (`ceusp_encoder::rewrite`) change how the work is laid
/// out, not what is computed. In the int8 models every rewrite gives the very same
/// descriptors as stock tract, bit for bit (the native depthwise kernel rounds as tract
/// there, the native quantized 1×1 conv computes tract's integers). In the f32 models the
/// native depthwise kernel fuses multiply-adds, so with it the descriptors move at the
/// level of float rounding (measured max |Δ| 3e-7). Each rewrite fires where it should.
#[test]
fn graph_rewrites_keep_the_descriptors() {
    let items = sample(12);
    for precision in ["f32", "int8"] {
        let (stock, layout, ours) = rewrite_encoders(&previous_model(precision));
        assert_eq!(stock.rewrites_applied(), Default::default());
        let (l, a) = (layout.rewrites_applied(), ours.rewrites_applied());
        println!("{precision}: exact rewrites {l:?}; all {a:?}");
        if precision == "int8" {
            // The 24 MLP convs of the 12 ConvNeXt blocks (the RCA's 1×1 convs run on pooled
            // maps, nothing to merge); the depthwise convs of the three narrow stages.
            assert!(l.merged_quantized_einsums >= 24, "{l:?}");
            assert!(l.channels_last_depthwise >= 8, "{l:?}");
        } else {
            assert_eq!(l.merged_quantized_einsums, 0, "{l:?}");
        }
        // The RCA's spatial max pools over a short inner axis (two of the four branches).
        assert!(l.split_reductions >= 2, "{l:?}");
        if precision == "int8" {
            // The activation quantizers tract's fusions leave (after each LayerNorm and
            // in the RCA).
            assert!(l.native_quantize >= 20, "{l:?}");
            // The 12 GELUs, as int8 lookup tables.
            assert_eq!(l.native_lut, 12, "{l:?}");
        } else {
            assert_eq!((l.native_quantize, l.native_lut), (0, 0), "{l:?}");
        }
        // All 12 depthwise 7×7 convs run on our kernel, leaving none to move.
        assert_eq!(a.native_depthwise, 12, "{a:?}");
        assert_eq!(a.channels_last_depthwise, 0, "{a:?}");
        assert_eq!(
            (
                a.merged_quantized_einsums,
                a.split_reductions,
                a.native_quantize
            ),
            (
                l.merged_quantized_einsums,
                l.split_reductions,
                l.native_quantize
            )
        );

        let (tolerance, min_cosine) = if precision == "f32" {
            (1e-5, 0.99999)
        } else {
            (0.0, 1.0 - 1e-9)
        };
        assert_same_descriptors(
            precision, &items, &stock, &layout, &ours, tolerance, min_cosine,
        );
    }
}

/// The new bundled model (EfficientNet-Lite0: depthwise 3×3/5×5, ReLU6, no GELU) under
/// the same rewrites: whatever fires, the descriptors stay those of stock tract.
#[test]
fn graph_rewrites_keep_the_descriptors_of_the_new_model() {
    let items = sample(24);
    for precision in ["f32", "int8"] {
        let (stock, exact, ours) = rewrite_encoders(&model(precision));
        let (e, a) = (exact.rewrites_applied(), ours.rewrites_applied());
        println!("new model, {precision}: exact rewrites {e:?}; all {a:?}");
        if precision == "int8" {
            // All 16 depthwise convs run natively (the four stride-2 ones too); where the
            // CPU has our kernels, all 40 quantized 1×1 convs (the RCA's channel MLPs on
            // pooled maps included) and the three the recipe keeps float.
            assert_eq!(a.native_depthwise, 16, "{a:?}");
            // Plane by plane: the two float depthwise convs in front of the first int8
            // one (stride-1 112², stride-2 112² → 56²). The 14 int8 ones run on the
            // integer kernel where the CPU has AVX-512 VNNI (rows of 7 or more: all); without
            // it the stride-1 56² and 28² ones run plane by plane on the float kernels.
            let vnni = ceusp_encoder::depthwise::int8::accelerated();
            assert_eq!(a.planar_depthwise, if vnni { 2 } else { 4 }, "{a:?}");
            let int8 = ceusp_encoder::pointwise::kernel::accelerated();
            assert_eq!(e.native_pointwise, if int8 { 40 } else { 0 }, "{e:?}");
            let float = ceusp_encoder::pointwise::kernel_f32::accelerated();
            assert_eq!(e.native_pointwise_f32, if float { 3 } else { 0 }, "{e:?}");
        } else {
            // The stride-1 112², 56² and 28² convs and the stride-2 112² → 56² one (each
            // with its ReLU6 behind).
            assert_eq!(a.planar_depthwise, 4, "{a:?}");
            if ceusp_encoder::pointwise::kernel_f32::accelerated() {
                // The backbone's and the RCA's 1×1 convs over maps of 16 pixels or more.
                assert_eq!(e.native_pointwise_f32, 35, "{e:?}");
            }
        }
        // The stem (3 → 32) and the one RCA spatial conv with rows of 16 or more (7 × 320),
        // in tract's arithmetic, so bit for bit in both models.
        let direct = ceusp_encoder::direct::kernel::accelerated();
        assert_eq!(a.native_direct_conv, if direct { 2 } else { 0 }, "{a:?}");
        assert_eq!(e.native_direct_conv, a.native_direct_conv, "{e:?}");
        // Bit for bit in int8: a float depthwise conv there feeds requantizations, where a
        // last-bit change flips the odd int8 step (which moved a descriptor component by up
        // to 1.8e-2 when the kernel fused multiply-adds there).
        let (tolerance, min_cosine) = if precision == "f32" {
            (1e-5, 0.99999)
        } else {
            (0.0, 1.0 - 1e-9)
        };
        assert_same_descriptors(
            precision, &items, &stock, &exact, &ours, tolerance, min_cosine,
        );
    }
}

/// Every `step`-th image of the seed-1 split, queries then gallery.
fn sample(step: usize) -> Vec<eval::Item> {
    let s = split();
    s.queries
        .iter()
        .chain(&s.gallery)
        .step_by(step)
        .cloned()
        .collect()
}

/// The model under stock tract, our exact rewrites (all but the native depthwise
/// kernel), and all our rewrites.
fn rewrite_encoders(path: &Path) -> (Encoder, Encoder, Encoder) {
    let contract = InputContract::from_onnx(path).unwrap();
    let exact = Rewrites {
        native_depthwise: false,
        ..Rewrites::ALL
    };
    (
        Encoder::load_with(path, contract, Rewrites::NONE).unwrap(),
        Encoder::load_with(path, contract, exact).unwrap(),
        Encoder::load(path, contract).unwrap(),
    )
}

/// Exact rewrites: bit-identical to stock tract; all rewrites: within `tolerance` per
/// component and `min_cosine` centred cosine.
fn assert_same_descriptors(
    precision: &str,
    items: &[eval::Item],
    stock: &Encoder,
    layout: &Encoder,
    ours: &Encoder,
    tolerance: f32,
    min_cosine: f64,
) {
    let reference = eval::encode_items(stock, items, None, &|_| {}).unwrap();
    for (name, enc, tolerance, min_cosine) in [
        ("exact rewrites", layout, 0.0, 1.0 - 1e-9),
        ("all rewrites", ours, tolerance, min_cosine),
    ] {
        let got = eval::encode_items(enc, items, None, &|_| {}).unwrap();
        let worst = reference
            .iter()
            .zip(&got)
            .flat_map(|(x, y)| x.iter().zip(y).map(|(p, q)| (p - q).abs()))
            .fold(0.0f32, f32::max);
        let cos = eval::centred_cosines(&reference, &got);
        let min_cos = cos.iter().copied().fold(1.0, f64::min);
        println!(
            "{precision}: {} images, stock tract vs {name}: max |Δ| {worst:.2e}, min centred cosine {min_cos:.8}",
            items.len()
        );
        assert!(worst <= tolerance, "{precision}, {name}: max |Δ| {worst}");
        assert!(
            min_cos >= min_cosine,
            "{precision}, {name}: min centred cosine {min_cos}"
        );
    }
}

#[test]
fn int8_model_and_table_stay_within_one_point_of_float() {
    let s = split();
    let f = encoded("f32");
    let q = encoded("int8");
    let reference = eval::score("f32", s, &eval::rank_exact(&f.queries, &f.gallery));
    let table = eval::build_table(&s.gallery, &q.gallery, TableCodec::Int8, [0; 32]).unwrap();
    let int8 = eval::score(
        "int8+int8",
        s,
        &eval::rank_table(&table, &q.queries).unwrap(),
    );
    let model_only = eval::score("int8 model", s, &eval::rank_exact(&q.queries, &q.gallery));
    let dr1 = 100.0 * (int8.r1() - reference.r1());
    let dsdm = 100.0 * (int8.sdm1() - reference.sdm1());
    println!(
        "{} queries × {} tiles: f32 R@1 {:.2} SDM@1 {:.2}; int8 model R@1 {:.2}; int8 model + int8 table R@1 {:.2} \
         SDM@1 {:.2} (ΔR@1 {dr1:+.2}, ΔSDM@1 {dsdm:+.2} points); top-1 agreement {:.2} %",
        reference.queries,
        reference.gallery,
        100.0 * reference.r1(),
        100.0 * reference.sdm1(),
        100.0 * model_only.r1(),
        100.0 * int8.r1(),
        100.0 * int8.sdm1(),
        100.0 * int8.top1_agreement(&reference)
    );
    // A trained model: far above chance (1/240 locations) and the thumbnail baseline.
    assert!(reference.r1() > 0.3, "f32 R@1 {:.3}", reference.r1());
    // The int8 path may cost at most 1 point (the bound); a gain is not a cost, but
    // more than 2 points either way would mean the two paths no longer compute the same
    // thing. Measured on the Zen 5 EPYC: +1.00 / +0.99 (the percentile-calibrated file).
    // 1e-9: the gap of two share-of-queries ratios is not exact in binary floating point.
    assert!(dr1 >= -1.0 - 1e-9, "int8 R@1 cost {dr1:.2} points");
    assert!(dsdm >= -1.0 - 1e-9, "int8 SDM@1 cost {dsdm:.2} points");
    assert!(
        dr1.abs() <= 2.0 && dsdm.abs() <= 2.0,
        "int8 R@1 {dr1:.2} / SDM@1 {dsdm:.2} points off"
    );
    let cc = eval::centred_cosines(&f.queries, &q.queries);
    let mean = cc.iter().sum::<f64>() / cc.len() as f64;
    println!("centred cosine f32 vs int8 model, queries: mean {mean:.5}");
    assert!(mean > 0.99, "{mean}");
}

#[test]
fn compact_codec_cost_is_measured_and_bounded() {
    let s = split();
    let f = encoded("f32");
    let reference = eval::score("f32", s, &eval::rank_exact(&f.queries, &f.gallery));
    for (dims, whiten) in [
        (32, false),
        (64, false),
        (128, false),
        (32, true),
        (64, true),
    ] {
        let codec = TableCodec::Pca { dims, whiten };
        let table = eval::build_table(&s.gallery, &f.gallery, codec, [0; 32]).unwrap();
        let view = TableView::parse(&table).unwrap();
        assert_eq!(view.code_len(), dims);
        let sc = eval::score("pca", s, &eval::rank_table(&table, &f.queries).unwrap());
        let (record, per_tile) = eval::bytes_per_tile(&table).unwrap();
        println!(
            "{}: {record} B/record ({per_tile:.0} B/tile with params), R@1 {:.2} ({:+.2}), SDM@1 {:.2} ({:+.2})",
            codec.name(),
            100.0 * sc.r1(),
            100.0 * (sc.r1() - reference.r1()),
            100.0 * sc.sdm1(),
            100.0 * (sc.sdm1() - reference.sdm1())
        );
        // The gallery here is small (1 440 tiles), so the projection is learned on few
        // samples; the full-split numbers are in the committed report. Whitening costs
        // more on the three-style model (measured here: pca32/64/128 −1.2/−1.8/−1.0,
        // pcaw32/64 −4.7/−6.7; the one-style model lost 4.5 with pcaw64): it lifts the
        // low-variance components to unit variance, and on this model they carry little
        // but noise. So the whitened codecs get a wider regression bound.
        let bound = if whiten { 0.08 } else { 0.05 };
        assert!(
            sc.r1() >= reference.r1() - bound,
            "{} loses more than {:.0} points",
            codec.name(),
            100.0 * bound
        );
    }
}

#[test]
fn table_round_trips_and_bad_inputs_are_typed() {
    let s = split();
    let q = encoded("int8");
    let image = eval::build_table(&s.gallery, &q.gallery, TableCodec::Int8, [7; 32]).unwrap();
    let view = TableView::parse_expecting(&image, 2560).unwrap();
    assert_eq!(view.len(), s.gallery.len());
    assert_eq!(view.meta().model_sha256, [7; 32]);
    for (e, it) in view.iter().zip(&s.gallery) {
        assert_eq!((e.tile_id, e.position), (it.tile_id, it.position));
    }
    // Corrupt table: one flipped bit anywhere is a CRC error, a cut is truncation.
    let mut bad = image.clone();
    bad[image.len() / 2] ^= 0x10;
    assert!(matches!(
        TableView::parse(&bad),
        Err(TableError::CrcMismatch { .. })
    ));
    assert!(matches!(
        TableView::parse(&image[..image.len() - 1]),
        Err(TableError::Truncated { .. })
    ));
    assert!(matches!(
        eval::rank_table(&bad, &q.queries[..1]),
        Err(eval::EvalError::Table(_))
    ));
    // Corrupt image.
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR"));
    let jpeg = std::fs::read(&s.queries[0].path).unwrap();
    let cut = dir.join("pipeline-truncated.jpg");
    std::fs::write(&cut, &jpeg[..jpeg.len() / 3]).unwrap();
    let path = model("int8");
    let enc = Encoder::load(&path, InputContract::from_onnx(&path).unwrap()).unwrap();
    let e = enc.encode_path(&cut).unwrap_err();
    assert!(matches!(e, EncoderError::BadImage { .. }), "{e:?}");
    assert_eq!(e.kind(), ErrorKind::Corrupt);
    // Wrong model for the contract: a 2560-d model declared as 128-d.
    let wrong = InputContract {
        descriptor_dim: 128,
        ..InputContract::from_onnx(&path).unwrap()
    };
    assert!(matches!(
        Encoder::load(&path, wrong),
        Err(EncoderError::OutputShape { .. })
    ));
    // A file that is not a model.
    let e = Encoder::load(&cut, InputContract::new(160))
        .err()
        .expect("not a model");
    assert!(matches!(e, EncoderError::Model { .. }), "{e:?}");
}
