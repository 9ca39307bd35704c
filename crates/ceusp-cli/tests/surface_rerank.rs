//! The surface-model re-rank end to end on a tiny oblique sim: `ceusp sim --dsm` writes a
//! height model that reads back, `ceusp eval --dsm` adds a re-ranked row per model, and
//! `ceusp locate --dsm` and `ceusp fly --dsm` fix frames; bad surface inputs are refused
//! with a message.

use std::fs;
use std::path::PathBuf;
use std::process::{Command, Output};

fn ceusp(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_ceusp"))
        .args(args)
        .output()
        .expect("ceusp runs")
}

fn ok(out: &Output) -> String {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn bundled(name: &str) -> String {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../models/bundled")
        .join(name);
    p.to_string_lossy().into_owned()
}

#[test]
fn eval_and_locate_re_rank_over_the_sims_surface_model() {
    let base = std::env::temp_dir().join(format!("ceusp-surface-{}", std::process::id()));
    let _ = fs::remove_dir_all(&base);
    let data = base.join("obl");
    let d = data.to_str().unwrap();
    ok(&ceusp(&[
        "sim",
        "--preset",
        "tiny",
        "--oblique",
        "45..45",
        "--any-heading",
        "--dsm",
        "1",
        "--out",
        d,
    ]));
    let dsm = data.join("dsm.tif");
    let pose = data.join("pose.csv");
    let (dsm, pose) = (dsm.to_str().unwrap(), pose.to_str().unwrap());
    let model = ceusp_cli::imagery::Dsm::open(std::path::Path::new(dsm)).unwrap();
    assert_eq!(model.georef().crs.epsg(), 4326);

    let json = ok(&ceusp(&[
        "eval",
        "--dataset",
        d,
        "--pose",
        pose,
        "--dsm",
        dsm,
        "--rerank",
        "3",
        "--codec",
        "int8",
        "--json",
    ]));
    let run: serde_json::Value = serde_json::from_str(&json).unwrap();
    let sampling = &run["rectified_sampling"];
    assert_eq!(sampling["frames"], run["queries"], "{sampling}");
    let (min, median) = (
        sampling["min"].as_f64().unwrap(),
        sampling["median"].as_f64().unwrap(),
    );
    assert!(0.0 < min && min <= median && median < 1.0, "{sampling}");
    assert_eq!(sampling["below_one"], run["queries"]);
    let configs = run["configs"].as_array().unwrap();
    let reranked: Vec<&serde_json::Value> = configs
        .iter()
        .filter(|c| {
            c["name"]
                .as_str()
                .unwrap()
                .contains("re-ranked over the DSM")
        })
        .collect();
    assert_eq!(reranked.len(), 2, "one row per model");
    let flat = &configs[0];
    for r in reranked {
        assert_eq!(r["queries"], flat["queries"]);
        // Only the top 3 move: R@5 and beyond keep the flat ranking's hits at least.
        let recall = |c: &serde_json::Value, k: u64| {
            c["recall"]
                .as_array()
                .unwrap()
                .iter()
                .find(|x| x[0] == k)
                .unwrap()[1]
                .as_f64()
                .unwrap()
        };
        assert_eq!(recall(r, 5), recall(flat, 5));
    }

    let table = base.join("t.bin");
    let f32_model = bundled("ceusp_edge_f32.onnx");
    ok(&ceusp(&[
        "build-table",
        "--model",
        &f32_model,
        "--dataset",
        d,
        "--out",
        table.to_str().unwrap(),
    ]));
    let frames: Vec<String> = fs::read_to_string(pose)
        .unwrap()
        .lines()
        .skip(1)
        .take(3)
        .map(|l| {
            data.join(l.split(',').next().unwrap())
                .to_string_lossy()
                .into_owned()
        })
        .collect();
    let mut args = vec![
        "locate",
        "--model",
        &f32_model,
        "--table",
        table.to_str().unwrap(),
        "--pose",
        pose,
        "--dsm",
        dsm,
        "--rerank",
        "4",
        "--dsm-search-m",
        "3",
        "--json",
    ];
    args.extend(frames.iter().map(String::as_str));
    let out = ok(&ceusp(&args));
    let fixes: Vec<serde_json::Value> = out
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(fixes.len(), 3);
    for f in &fixes {
        assert_eq!(f["rectified"], true, "{f}");
        assert!(f["score"].as_f64().unwrap().is_finite());
        // Small sim frames at 45°: far below one frame pixel per input pixel.
        let sampling = f["frame_px_per_input_px"].as_f64().unwrap();
        assert!(sampling > 0.0 && sampling < 1.0, "{f}");
    }

    // A surface model needs poses; an RGB image or a missing file is no surface model.
    let no_pose = ceusp(&["eval", "--dataset", d, "--dsm", dsm]);
    assert!(!no_pose.status.success());
    assert!(String::from_utf8_lossy(&no_pose.stderr).contains("--pose"));
    let some_frame = frames[0].as_str();
    for bad in [some_frame, "/nonexistent/dsm.tif"] {
        let out = ceusp(&[
            "locate",
            "--model",
            &f32_model,
            "--table",
            table.to_str().unwrap(),
            "--pose",
            pose,
            "--dsm",
            bad,
            some_frame,
        ]);
        assert!(!out.status.success(), "{bad} accepted");
        assert!(
            String::from_utf8_lossy(&out.stderr).contains(bad),
            "the message names the file: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }

    // A flight with a forward gimbal over the same kind of world, its own surface model.
    let flight = base.join("flight");
    let f = flight.to_str().unwrap();
    ok(&ceusp(&[
        "sim",
        "flight",
        "--preset",
        "tiny",
        "--gimbal-pitch",
        "-45",
        "--dsm",
        "1",
        "--out",
        f,
    ]));
    let flight_table = flight.join("table.bin");
    let int8_model = bundled("ceusp_edge_int8.onnx");
    ok(&ceusp(&[
        "build-table",
        "--model",
        &int8_model,
        "--tiles",
        f,
        "--coords",
        flight.join("tiles.csv").to_str().unwrap(),
        "--out",
        flight_table.to_str().unwrap(),
    ]));
    let flight_dsm = flight.join("dsm.tif");
    let fly = |extra: &[&str]| {
        let mut a = vec![
            "fly",
            "--model",
            &int8_model,
            "--table",
            flight_table.to_str().unwrap(),
            "--flight",
            f,
            "--dsm",
            flight_dsm.to_str().unwrap(),
            "--rerank",
            "3",
        ];
        a.extend_from_slice(extra);
        ceusp(&a)
    };
    ok(&fly(&[]));
    let summary: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(flight.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["dsm_rerank"], 3, "{summary}");
    assert_eq!(summary["rectified"], true);
    let sampling = summary["rectified_sampling"]["median"].as_f64().unwrap();
    assert!(sampling > 0.0 && sampling.is_finite(), "{summary}");
    // Frames matched as shot have no pose to place on the surface.
    let as_shot = fly(&["--ignore-attitude"]);
    assert!(!as_shot.status.success());
    assert!(String::from_utf8_lossy(&as_shot.stderr).contains("--dsm"));
    let _ = fs::remove_dir_all(&base);
}
