//! `ceusp rectify` end to end on a tiny oblique sim: every posed frame rectified (or
//! listed as left out), every other file carried over unchanged, and nothing on disk
//! touched when the run is refused.

use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn ceusp(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_ceusp"))
        .args(args)
        .output()
        .expect("ceusp runs")
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("ceusp-rectify-{name}-{}", std::process::id()));
    let _ = fs::remove_dir_all(&dir);
    dir
}

fn files(root: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push(p.strip_prefix(root).unwrap().to_path_buf());
            }
        }
    }
    out.sort();
    out
}

#[test]
fn rectify_copies_a_posed_dataset_and_refuses_to_overwrite() {
    let base = scratch("ok");
    let (obl, rect) = (base.join("obl"), base.join("rect"));
    let sim = ceusp(&[
        "sim",
        "--preset",
        "tiny",
        "--oblique",
        "40..40",
        "--any-heading",
        "--out",
        obl.to_str().unwrap(),
    ]);
    assert!(
        sim.status.success(),
        "{}",
        String::from_utf8_lossy(&sim.stderr)
    );
    let run = ceusp(&[
        "rectify",
        "--dataset",
        obl.to_str().unwrap(),
        "--out",
        rect.to_str().unwrap(),
    ]);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );

    let poses = fs::read_to_string(obl.join("pose.csv")).unwrap();
    let posed: Vec<&str> = poses
        .lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap())
        .collect();
    assert!(!posed.is_empty());
    let mut expected: Vec<PathBuf> = files(&obl)
        .into_iter()
        .filter(|p| p != Path::new("pose.csv"))
        .collect();
    expected.sort();
    assert_eq!(files(&rect), expected, "same tree, without pose.csv");
    for rel in &expected {
        let (a, b) = (
            fs::read(obl.join(rel)).unwrap(),
            fs::read(rect.join(rel)).unwrap(),
        );
        let is_posed = posed.iter().any(|p| Path::new(p) == rel.as_path());
        if is_posed {
            // A rectified frame: a decodable square image, not the oblique bytes.
            let img = image::load_from_memory(&b).unwrap();
            let src = image::load_from_memory(&a).unwrap();
            assert_eq!(img.width(), img.height());
            assert_eq!(img.width(), src.width().min(src.height()));
            assert_ne!(a, b, "{} was not rectified", rel.display());
        } else {
            assert_eq!(a, b, "{} changed", rel.display());
        }
    }
    let summary = String::from_utf8_lossy(&run.stdout);
    assert!(
        summary.starts_with(&format!("{} frames rectified, 0 left out", posed.len())),
        "{summary}"
    );

    // A second run into the same (now non-empty) folder is refused and leaves it as it was.
    let frame = rect.join(posed[0]);
    let before = fs::read(&frame).unwrap();
    let again = ceusp(&[
        "rectify",
        "--dataset",
        obl.to_str().unwrap(),
        "--out",
        rect.to_str().unwrap(),
    ]);
    assert!(!again.status.success());
    assert!(String::from_utf8_lossy(&again.stderr).contains("not empty"));
    assert_eq!(fs::read(&frame).unwrap(), before);

    // A frame whose horizon is in view: an error naming it, or left out and listed.
    let row = poses.lines().nth(1).unwrap();
    let cols: Vec<&str> = row.split(',').collect();
    let bad_row = format!(
        "{},-5.0,{},{},{},{}",
        cols[0], cols[2], cols[3], cols[4], cols[5]
    );
    fs::write(obl.join("pose.csv"), poses.replacen(row, &bad_row, 1)).unwrap();
    let strict_out = base.join("strict");
    let strict = ceusp(&[
        "rectify",
        "--dataset",
        obl.to_str().unwrap(),
        "--out",
        strict_out.to_str().unwrap(),
    ]);
    assert!(!strict.status.success());
    let err = String::from_utf8_lossy(&strict.stderr);
    assert!(
        err.contains("horizon") && err.contains(cols[0].rsplit('/').next().unwrap()),
        "{err}"
    );
    let lenient_out = base.join("lenient");
    let lenient = ceusp(&[
        "rectify",
        "--dataset",
        obl.to_str().unwrap(),
        "--out",
        lenient_out.to_str().unwrap(),
        "--skip-bad-poses",
    ]);
    assert!(
        lenient.status.success(),
        "{}",
        String::from_utf8_lossy(&lenient.stderr)
    );
    assert!(String::from_utf8_lossy(&lenient.stdout).contains(", 1 left out"));
    assert!(String::from_utf8_lossy(&lenient.stderr).contains(cols[0]));
    assert!(!lenient_out.join(cols[0]).exists());
    let _ = fs::remove_dir_all(&base);
}

#[test]
fn rectify_over_the_dsm_places_each_frame_at_its_location() {
    let base = scratch("dsm");
    let (obl, flat, over) = (base.join("obl"), base.join("flat"), base.join("over"));
    let sim = ceusp(&[
        "sim",
        "--preset",
        "tiny",
        "--oblique",
        "45..45",
        "--any-heading",
        "--dsm",
        "1",
        "--out",
        obl.to_str().unwrap(),
    ]);
    assert!(
        sim.status.success(),
        "{}",
        String::from_utf8_lossy(&sim.stderr)
    );
    let dsm = obl.join("dsm.tif");
    for (out, extra) in [(&flat, None), (&over, Some(dsm.to_str().unwrap()))] {
        let mut args = vec![
            "rectify",
            "--dataset",
            obl.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ];
        if let Some(d) = extra {
            args.extend(["--dsm", d]);
        }
        let run = ceusp(&args);
        assert!(
            run.status.success(),
            "{}",
            String::from_utf8_lossy(&run.stderr)
        );
    }
    // Same tree; the posed frames differ where the surface is not flat, the rest is shared.
    assert_eq!(files(&flat), files(&over));
    let poses = fs::read_to_string(obl.join("pose.csv")).unwrap();
    let posed: Vec<&str> = poses
        .lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap())
        .collect();
    let differ = posed
        .iter()
        .filter(|p| fs::read(flat.join(p)).unwrap() != fs::read(over.join(p)).unwrap())
        .count();
    assert!(
        differ * 2 > posed.len(),
        "{differ} of {} frames moved",
        posed.len()
    );
    for rel in files(&flat)
        .iter()
        .filter(|r| !posed.iter().any(|p| Path::new(p) == r.as_path()))
    {
        assert_eq!(
            fs::read(flat.join(rel)).unwrap(),
            fs::read(over.join(rel)).unwrap()
        );
    }
    // A DSM that is not one is refused before anything is written.
    let bad_out = base.join("bad");
    let bad = ceusp(&[
        "rectify",
        "--dataset",
        obl.to_str().unwrap(),
        "--out",
        bad_out.to_str().unwrap(),
        "--dsm",
        obl.join("pose.csv").to_str().unwrap(),
    ]);
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("pose.csv"));
    assert!(!bad_out.exists());
    let _ = fs::remove_dir_all(&base);
}
