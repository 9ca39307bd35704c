//! Issue #18, findings 1, 2, 4 and 5: `ceusp` run as a careless or hostile user would.
//! One test per finding, named after it; each failed before the fix.
//!
//! - 1: a `build-table` whose write fails midway (the file-size rlimit) keeps the old table.
//! - 2: an `--out` that is one of the run's inputs is refused before any work.
//! - 4: table reads are bounded: `/dev/zero` and a 10 GiB sparse file fail at once.
//! - 5: a FIFO, a device or a directory as `--table` / `--model` is refused, not read.

use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

const BIN: &str = env!("CARGO_BIN_EXE_ceusp");

fn model() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/bundled/ceusp_edge_int8.onnx")
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("ceusp-bad-{name}-{}", std::process::id()));
    let _ = fs::remove_dir_all(&dir);
    fs::create_dir_all(&dir).unwrap();
    dir
}

fn text(o: &Output) -> String {
    format!(
        "status {:?}\nstdout: {}\nstderr: {}",
        o.status,
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// Runs `cmd`, killing it after `limit` (a hang is a failure, not a stuck test run).
fn run_within(mut cmd: Command, limit: Duration) -> (Output, Duration) {
    let start = Instant::now();
    let mut child = cmd
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("ceusp runs");
    loop {
        if child.try_wait().unwrap().is_some() {
            break;
        }
        if start.elapsed() > limit {
            let _ = child.kill();
            let o = child.wait_with_output().unwrap();
            panic!("still running after {limit:?}, killed\n{}", text(&o));
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let took = start.elapsed();
    (child.wait_with_output().unwrap(), took)
}

fn ceusp(args: &[&Path]) -> Output {
    let (o, _) = run_within(
        {
            let mut c = Command::new(BIN);
            c.args(args);
            c
        },
        Duration::from_secs(300),
    );
    o
}

/// A tiny sim dataset and a good table built from it, shared by the tests.
fn fixture() -> &'static (PathBuf, PathBuf) {
    static F: OnceLock<(PathBuf, PathBuf)> = OnceLock::new();
    F.get_or_init(|| {
        let base = scratch("fixture");
        let ds = base.join("ds");
        let o = ceusp(&[
            "sim".as_ref(),
            "--preset".as_ref(),
            "tiny".as_ref(),
            "--out".as_ref(),
            &ds,
        ]);
        assert!(o.status.success(), "{}", text(&o));
        let table = base.join("good.bin");
        let o = build_table(&model(), &ds, &table);
        assert!(o.status.success(), "{}", text(&o));
        (ds, table)
    })
}

fn build_table(model: &Path, ds: &Path, out: &Path) -> Output {
    ceusp(&[
        "build-table".as_ref(),
        "--model".as_ref(),
        model,
        "--dataset".as_ref(),
        ds,
        "--out".as_ref(),
        out,
    ])
}

/// A valid one-tile table (descriptor dimension 8), no model needed.
fn small_table(path: &Path) {
    use ceusp_edge::geo::GeoPoint;
    use ceusp_edge::table::{TableBuilder, TableMeta};
    let here = GeoPoint::from_degrees(30.0, 120.0).unwrap();
    let mut b = TableBuilder::new(TableMeta::new(here), 8);
    b.push(1, here, &[0.5; 8]).unwrap();
    fs::write(path, b.build().unwrap()).unwrap();
}

fn locate(model: &Path, table: &Path) -> (Output, Duration) {
    let mut c = Command::new(BIN);
    c.arg("locate")
        .arg("--model")
        .arg(model)
        .arg("--table")
        .arg(table)
        .arg("never-opened.jpg");
    run_within(c, Duration::from_secs(20))
}

fn mkfifo(path: &Path) {
    let o = Command::new("mkfifo").arg(path).output().expect("mkfifo");
    assert!(o.status.success(), "{}", text(&o));
}

fn assert_refused(o: &Output, took: Duration, path: &Path, what: &str) {
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{}", text(o));
    assert!(
        err.contains(&path.display().to_string()) && err.contains(what),
        "want an error naming {} and saying {what:?}\n{}",
        path.display(),
        text(o)
    );
    assert!(took < Duration::from_secs(1), "took {took:?}\n{}", text(o));
}

#[test]
fn finding_1_failed_table_write_keeps_the_old_table() {
    let (ds, good) = fixture();
    let dir = scratch("f1");
    let out = dir.join("t.bin");
    fs::copy(good, &out).unwrap();
    let before = fs::read(&out).unwrap();
    assert!(before.len() > 200 * 1024, "the table must exceed the limit");
    // 100 KiB file-size limit, SIGXFSZ ignored: the write fails with EFBIG midway.
    let mut c = Command::new("bash");
    c.arg("-c")
        .arg(r#"trap '' XFSZ; ulimit -f 100; exec "$0" "$@""#)
        .arg(BIN)
        .arg("build-table")
        .arg("--model")
        .arg(model())
        .arg("--dataset")
        .arg(ds)
        .arg("--out")
        .arg(&out);
    let (o, _) = run_within(c, Duration::from_secs(300));
    assert!(!o.status.success(), "the write must fail\n{}", text(&o));
    assert!(
        fs::read(&out).unwrap() == before,
        "the previous table changed"
    );
    assert!(
        String::from_utf8_lossy(&o.stderr).contains(&out.display().to_string()),
        "the error names the output\n{}",
        text(&o)
    );
    let left: Vec<_> = fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(
        left,
        vec![std::ffi::OsString::from("t.bin")],
        "temp files left"
    );
    let _ = fs::remove_dir_all(&dir);
}

#[test]
fn finding_2_out_equal_to_an_input_is_refused() {
    let (ds, _) = fixture();
    let dir = scratch("f2");
    // A copy of the model: were the check missing, this is what would be overwritten.
    let m = dir.join("model.onnx");
    fs::copy(model(), &m).unwrap();
    let m_bytes = fs::read(&m).unwrap();
    let same_model = dir.join(".").join("model.onnx");
    let start = Instant::now();
    let o = build_table(&m, ds, &same_model);
    let took = start.elapsed();
    let err = String::from_utf8_lossy(&o.stderr).to_string();
    assert!(!o.status.success(), "{}", text(&o));
    assert!(
        err.contains("refusing") && err.contains("model.onnx"),
        "{}",
        text(&o)
    );
    assert!(
        fs::read(&m).unwrap() == m_bytes,
        "the model was overwritten"
    );
    // Refused before any encoding (the fixture's build takes seconds).
    assert!(took < Duration::from_secs(2), "took {took:?}");

    // A tile of the gallery (a copy of the dataset, so the fixture stays whole).
    let ds2 = dir.join("ds");
    let o = Command::new("cp")
        .arg("-r")
        .arg(ds)
        .arg(&ds2)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o));
    let gal = ds2.join("test/gallery_satellite");
    let loc = fs::read_dir(&gal).unwrap().next().unwrap().unwrap().path();
    let tile = fs::read_dir(&loc).unwrap().next().unwrap().unwrap().path();
    let tile_bytes = fs::read(&tile).unwrap();
    let o = build_table(&m, &ds2, &tile);
    assert!(!o.status.success(), "{}", text(&o));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("refusing"),
        "{}",
        text(&o)
    );
    assert!(
        fs::read(&tile).unwrap() == tile_bytes,
        "the tile was overwritten"
    );

    // The coords CSV of `--tiles/--coords`.
    let csv = dir.join("coords.csv");
    let rel = tile.strip_prefix(&gal).unwrap();
    let row = format!("file,lat,lon\n{},30.0,120.0\n", rel.display());
    fs::write(&csv, &row).unwrap();
    let o = ceusp(&[
        "build-table".as_ref(),
        "--model".as_ref(),
        &m,
        "--tiles".as_ref(),
        &gal,
        "--coords".as_ref(),
        &csv,
        "--out".as_ref(),
        &csv,
    ]);
    assert!(!o.status.success(), "{}", text(&o));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("refusing"),
        "{}",
        text(&o)
    );
    assert_eq!(
        fs::read_to_string(&csv).unwrap(),
        row,
        "the CSV was overwritten"
    );
    let _ = fs::remove_dir_all(&dir);
}

#[test]
fn finding_4_table_reads_are_bounded() {
    let dir = scratch("f4");
    // 10 GiB of holes: refused by its size, nothing read.
    let sparse = dir.join("sparse.bin");
    fs::File::create(&sparse)
        .unwrap()
        .set_len(10 << 30)
        .unwrap();
    let (o, took) = locate(&model(), &sparse);
    assert_refused(&o, took, &sparse, "larger than any table");
    // 1 GiB of holes (at the cap): the header is read, the rest is not.
    let gib = dir.join("gib.bin");
    fs::File::create(&gib).unwrap().set_len(1 << 30).unwrap();
    let (o, took) = locate(&model(), &gib);
    assert_refused(&o, took, &gib, "bad magic");
    // A valid header whose file is longer than it declares: refused before reading it all.
    let long = dir.join("long.bin");
    small_table(&long);
    let f = fs::OpenOptions::new().append(true).open(&long).unwrap();
    f.set_len(512 << 20).unwrap();
    let (o, took) = locate(&model(), &long);
    assert_refused(&o, took, &long, "header accounts for");
    // An endless device.
    let (o, took) = locate(&model(), Path::new("/dev/zero"));
    assert_refused(&o, took, Path::new("/dev/zero"), "regular file");
    let _ = fs::remove_dir_all(&dir);
}

#[test]
fn finding_5_fifos_devices_and_directories_are_refused() {
    let dir = scratch("f5");
    let fifo = dir.join("fifo");
    mkfifo(&fifo);
    let (o, took) = locate(&model(), &fifo);
    assert_refused(&o, took, &fifo, "a FIFO");
    let (o, took) = locate(&model(), &dir);
    assert_refused(&o, took, &dir, "a directory");
    // The model: a FIFO, a device, a directory (with a valid table, so the model is reached).
    let table = dir.join("t.bin");
    small_table(&table);
    for m in [fifo.as_path(), Path::new("/dev/zero"), dir.as_path()] {
        let (o, took) = locate(m, &table);
        assert_refused(&o, took, m, "the model must be a regular file");
    }
    let _ = fs::remove_dir_all(&dir);
}
