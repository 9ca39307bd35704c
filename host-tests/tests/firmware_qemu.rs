//! Firmware vs host, bit for bit: the Cortex-M4F firmware under QEMU answers the recorded
//! session (host_tests::firmware) over its UART, and every fix must equal the host's
//! own search + localization of the same query on the same table — position, tile,
//! score and confidence bits. Malformed frames must be counted and dropped, and the
//! firmware built with a corrupt table must refuse to localize.
//!
//! Needs the firmware ELFs (built by host-tests/run-all.sh): `CEUSP_FIRMWARE_ELF`
//! (good table), `CEUSP_FIRMWARE_ELF_CORRUPT`, and `CEUSP_TABLE` (the table file); for the
//! compact table, `CEUSP_FIRMWARE_ELF_PCAW` and `CEUSP_TABLE_PCAW`.
//! Without them the test says so and passes only outside CI.

use std::io::{Read, Write};
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use ceusp_edge::descriptor::{dequantize_into, Query};
use ceusp_edge::localize::Localizer;
use ceusp_edge::protocol::{self, FixReport, FixStatus, FrameDecoder, Message, WireFix};
use ceusp_edge::search::{top_k, QueryBuf, SearchError, TopK};
use ceusp_edge::table::TableView;
use host_tests::firmware::{read_queries, session, RecordedQuery, SessionFrame};

/// The recorded drone-frame queries written next to the table by `firmware-fixture`.
fn recorded(table_path: &Path) -> Vec<RecordedQuery> {
    let p = table_path.with_file_name("queries.bin");
    read_queries(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

fn env_path(name: &str) -> Option<PathBuf> {
    std::env::var_os(name)
        .map(PathBuf::from)
        .filter(|p| p.exists())
}

fn inputs() -> Option<(PathBuf, PathBuf, PathBuf)> {
    let got = (
        env_path("CEUSP_FIRMWARE_ELF"),
        env_path("CEUSP_FIRMWARE_ELF_CORRUPT"),
        env_path("CEUSP_TABLE"),
    );
    match got {
        (Some(a), Some(b), Some(c)) => Some((a, b, c)),
        _ => {
            assert!(
                std::env::var_os("CI").is_none(),
                "CI must provide the firmware ELFs (host-tests/run-all.sh builds them)"
            );
            eprintln!("firmware ELFs not built: run host-tests/run-all.sh; skipping");
            None
        }
    }
}

/// QEMU with UART0 on a Unix socket (it waits for us to connect before booting).
struct Qemu {
    child: Child,
    uart: UnixStream,
    rx: FrameDecoder<64>,
}

impl Qemu {
    fn boot(elf: &Path, log: &Path) -> Qemu {
        let sock = std::env::temp_dir().join(format!(
            "ceusp-uart-{}-{}.sock",
            std::process::id(),
            log.file_name().unwrap().to_string_lossy()
        ));
        let _ = std::fs::remove_file(&sock);
        let child = Command::new("timeout")
            .arg("120")
            .arg("qemu-system-arm")
            .args([
                "-machine",
                "mps2-an386",
                "-cpu",
                "cortex-m4",
                "-nographic",
                "-monitor",
                "none",
                "-icount",
                "shift=0",
            ])
            .arg("-chardev")
            .arg(format!(
                "socket,id=uart0,path={},server=on,wait=on",
                sock.display()
            ))
            .args([
                "-serial",
                "chardev:uart0",
                "-semihosting-config",
                "enable=on,target=native",
                "-kernel",
            ])
            .arg(elf)
            .stdout(Stdio::from(std::fs::File::create(log).unwrap()))
            .stderr(Stdio::inherit())
            .spawn()
            .expect("qemu-system-arm (apt-get install qemu-system-arm)");
        let start = Instant::now();
        let uart = loop {
            match UnixStream::connect(&sock) {
                Ok(s) => break s,
                Err(_) if start.elapsed() < Duration::from_secs(20) => {
                    std::thread::sleep(Duration::from_millis(50))
                }
                Err(e) => panic!("QEMU UART socket: {e}"),
            }
        };
        uart.set_read_timeout(Some(Duration::from_secs(60)))
            .unwrap();
        Qemu {
            child,
            uart,
            rx: FrameDecoder::new(),
        }
    }

    fn send(&mut self, frame: &[u8]) {
        self.uart.write_all(frame).unwrap();
    }

    /// Reads until one frame arrives; returns (seq, report) for a Fix, or stats.
    fn receive(&mut self) -> Message<'static> {
        let mut byte = [0u8; 1];
        loop {
            self.uart
                .read_exact(&mut byte)
                .expect("firmware answers within 60 s");
            if let Some(r) = self.rx.push(byte[0]) {
                return match r.expect("firmware frames are well-formed") {
                    Message::Fix { seq, report } => Message::Fix { seq, report },
                    Message::Stats { seq, stats } => Message::Stats { seq, stats },
                    m => panic!("unexpected message from firmware: {m:?}"),
                };
            }
        }
    }

    /// Sends Reset and waits for the semihosting exit.
    fn reset(mut self) -> i32 {
        let mut buf = [0u8; 16];
        let n = protocol::encode_reset(0xFFFF, &mut buf).unwrap();
        self.send(&buf[..n]);
        let status = self.child.wait().unwrap();
        status.code().unwrap_or(-1)
    }
}

/// The host's answer, computed independently of the firmware code path.
fn host_answer(
    table: &TableView<'_>,
    codes: &[i8],
    scale: f32,
    window: Option<&ceusp_edge::search::GeoWindow>,
) -> FixReport {
    let q = Query::new(codes, scale).unwrap();
    match top_k::<_, 10>(table, &q, window) {
        Err(SearchError::DimensionMismatch { .. }) => FixReport {
            status: FixStatus::DimensionMismatch,
            fix: None,
        },
        Err(e) => panic!("{e}"),
        Ok(top) if top.is_empty() => FixReport {
            status: FixStatus::NoMatches,
            fix: None,
        },
        Ok(top) => {
            let top: TopK<10> = top;
            let fix = Localizer::default().fix(&top).unwrap();
            FixReport {
                status: FixStatus::Ok,
                fix: Some(WireFix::from(&fix)),
            }
        }
    }
}

fn same_bits(a: &FixReport, b: &FixReport) -> bool {
    a.status == b.status
        && match (a.fix, b.fix) {
            (None, None) => true,
            (Some(x), Some(y)) => {
                x.position == y.position
                    && x.best_tile == y.best_tile
                    && x.score.to_bits() == y.score.to_bits()
                    && x.confidence.to_bits() == y.confidence.to_bits()
                    && x.support == y.support
            }
            _ => false,
        }
}

/// Decodes the defmt log with defmt-print when it is installed.
fn decode_log(elf: &Path, log: &Path) -> String {
    let raw = std::fs::read(log).unwrap_or_default();
    let Ok(mut child) = Command::new("defmt-print")
        .arg("-e")
        .arg(elf)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
    else {
        return format!(
            "({} bytes of defmt log; install defmt-print to read it)",
            raw.len()
        );
    };
    child.stdin.take().unwrap().write_all(&raw).unwrap();
    let out = child.wait_with_output().unwrap();
    String::from_utf8_lossy(&out.stdout).into_owned()
}

#[test]
fn firmware_fixes_equal_host_fixes_bit_for_bit() {
    let Some((elf, _, table_path)) = inputs() else {
        return;
    };
    let image = std::fs::read(&table_path).unwrap();
    let table = TableView::parse(&image).unwrap();
    let reference = ceusp_edge::table::Gallery::meta(&table).reference;
    let log = std::env::temp_dir().join("ceusp-fw-good.defmt");
    let mut qemu = Qemu::boot(&elf, &log);
    let (mut answered, mut malformed, mut statuses) = (0, 0u32, std::collections::BTreeMap::new());
    let (mut full_table_seqs, mut windowed_seqs) = (Vec::new(), Vec::new());
    for f in session(&recorded(&table_path), reference) {
        match f {
            SessionFrame::Malformed { frame, what } => {
                qemu.send(&frame);
                malformed += 1;
                eprintln!("sent a malformed frame: {what}");
            }
            SessionFrame::Query {
                seq,
                codes,
                scale,
                window,
                frame,
            } => {
                qemu.send(&frame);
                let Message::Fix {
                    seq: got_seq,
                    report,
                } = qemu.receive()
                else {
                    panic!("expected a fix")
                };
                assert_eq!(got_seq, seq);
                let want = host_answer(&table, &codes, scale, window.as_ref());
                assert!(
                    same_bits(&report, &want),
                    "query {seq}: firmware {report:?} != host {want:?}"
                );
                *statuses.entry(format!("{:?}", report.status)).or_insert(0) += 1;
                if report.status == FixStatus::Ok {
                    if window.is_none() {
                        full_table_seqs.push(seq);
                    } else {
                        windowed_seqs.push(seq);
                    }
                }
                answered += 1;
            }
        }
    }
    let mut buf = [0u8; 16];
    let n = protocol::encode_stats_request(7, &mut buf).unwrap();
    qemu.send(&buf[..n]);
    let Message::Stats { stats, .. } = qemu.receive() else {
        panic!("expected stats")
    };
    assert_eq!(stats.frames_ok, answered as u32 + 1, "{stats:?}");
    assert_eq!(stats.dropped(), malformed, "{stats:?}");
    assert!(
        stats.crc_errors >= 1 && stats.overflows >= 1 && stats.framing_errors >= 1,
        "{stats:?}"
    );
    assert_eq!(qemu.reset(), 0, "firmware exits cleanly on Reset");
    // Both outcome kinds of interest occurred, so the comparison covered them.
    assert!(
        statuses.get("Ok").copied().unwrap_or(0) >= 40,
        "{statuses:?}"
    );
    assert_eq!(statuses.get("NoMatches"), Some(&1), "{statuses:?}");
    assert_eq!(statuses.get("DimensionMismatch"), Some(&1), "{statuses:?}");

    let text = decode_log(&elf, &log);
    report_costs(
        &text,
        &full_table_seqs,
        &windowed_seqs,
        table_len(&table),
        answered,
        malformed,
    );
}

/// Prints (and with `CEUSP_FW_REPORT` set, writes as JSON) the firmware's measured costs,
/// read from its defmt log: instructions per full-table query, the boot-time table check,
/// and the stack high-water mark.
fn report_costs(
    log: &str,
    full_table_seqs: &[u16],
    windowed_seqs: &[u16],
    tiles: usize,
    answered: usize,
    malformed: u32,
) {
    let costs = query_costs(log, full_table_seqs);
    let boot = logged_number(log, "table ok", " instructions");
    let stack = logged_number(log, "stack high-water", " bytes");
    if costs.is_empty() {
        println!("(no decoded defmt log: install defmt-print for the cost figures)");
        return;
    }
    let mean = costs.iter().sum::<u64>() / costs.len() as u64;
    let windowed = query_costs(log, windowed_seqs);
    let windowed_mean = windowed.iter().sum::<u64>() / windowed.len().max(1) as u64;
    println!(
        "firmware: {answered} queries answered bit-identically to the host, {malformed} malformed frames dropped; \
         full-table query over {tiles} tiles × 2560-d: mean {mean} instructions over {} queries (QEMU icount, ±40); \
         boot table check {} instructions; stack high-water {} bytes",
        costs.len(),
        boot.unwrap_or(0),
        stack.unwrap_or(0)
    );
    if let Some(path) = std::env::var_os("CEUSP_FW_REPORT") {
        let json = format!(
            "{{\"tiles\": {tiles}, \"dim\": 2560, \"full_table_queries\": {}, \"instructions_per_query_mean\": {mean}, \
             \"instructions_per_query_min\": {}, \"instructions_per_query_max\": {}, \"boot_check_instructions\": {}, \
             \"stack_high_water_bytes\": {}, \"windowed_queries\": {}, \"instructions_per_windowed_query_mean\": {windowed_mean}}}\n",
            costs.len(),
            costs.iter().min().unwrap(),
            costs.iter().max().unwrap(),
            boot.unwrap_or(0),
            stack.unwrap_or(0),
            windowed.len()
        );
        std::fs::write(path, json).unwrap();
    }
}

fn table_len(t: &TableView<'_>) -> usize {
    use ceusp_edge::table::Gallery;
    t.len()
}

#[test]
fn firmware_with_corrupt_table_refuses_to_localize() {
    let Some((_, elf, table_path)) = inputs() else {
        return;
    };
    let image = std::fs::read(&table_path).unwrap();
    let reference = ceusp_edge::table::Gallery::meta(&TableView::parse(&image).unwrap()).reference;
    let log = std::env::temp_dir().join("ceusp-fw-corrupt.defmt");
    let mut qemu = Qemu::boot(&elf, &log);
    for f in session(&recorded(&table_path), reference)
        .into_iter()
        .take(6)
    {
        if let SessionFrame::Query { seq, frame, .. } = f {
            qemu.send(&frame);
            let Message::Fix { seq: got, report } = qemu.receive() else {
                panic!("expected a fix")
            };
            assert_eq!(
                (got, report.status, report.fix),
                (seq, FixStatus::NoTable, None)
            );
        }
    }
    assert_eq!(qemu.reset(), 0);
    let text = decode_log(&elf, &log);
    if !text.starts_with('(') {
        assert!(
            text.contains("table rejected") && text.contains("CrcMismatch"),
            "{text}"
        );
    }
}

fn pcaw_inputs() -> Option<(PathBuf, PathBuf)> {
    match (
        env_path("CEUSP_FIRMWARE_ELF_PCAW"),
        env_path("CEUSP_TABLE_PCAW"),
    ) {
        (Some(a), Some(b)) => Some((a, b)),
        _ => {
            assert!(
                std::env::var_os("CI").is_none(),
                "CI must provide the compact-table firmware (host-tests/run-all.sh builds it)"
            );
            eprintln!("compact-table firmware not built: run host-tests/run-all.sh; skipping");
            None
        }
    }
}

/// A full descriptor's int8 code projected onto a compact table on the host: decoded to
/// floats, then `prepare_query` (the companion's path, and what the board does itself).
fn host_project(table: &TableView<'_>, codes: &[i8], scale: f32) -> (Vec<i8>, f32) {
    let mut d = vec![0.0f32; codes.len()];
    dequantize_into(codes, scale, &mut d).unwrap();
    let q = QueryBuf::prepare(table, &d).unwrap();
    (q.codes().to_vec(), q.scale())
}

/// The number just before `unit` in a log line (`… 852398 instructions`).
fn number_before(line: &str, unit: &str) -> Option<u64> {
    let head = &line[..line.find(unit)?];
    head.rsplit(' ').find(|w| !w.is_empty())?.parse().ok()
}

/// The number before `unit` on the first log line that contains `marker`.
fn logged_number(log: &str, marker: &str, unit: &str) -> Option<u64> {
    log.lines()
        .find(|l| l.contains(marker))
        .and_then(|l| number_before(l, unit))
}

/// Instructions of the queries `seqs` (answered with a fix), from the log.
fn query_costs(log: &str, seqs: &[u16]) -> Vec<u64> {
    log.lines()
        .filter_map(|line| {
            let rest = line.split("query ").nth(1)?;
            let seq: u16 = rest.split(':').next()?.parse().ok()?;
            if !(seqs.contains(&seq) && line.contains("score")) {
                return None;
            }
            number_before(line, " instructions")
        })
        .collect()
}

/// Issue #17: the firmware searches a compact (pcaw64) table of 10,240 tiles, 6.25 km²,
/// with queries projected on the board (a full 2560-d code arrives) and on the companion
/// (64-byte codes arrive); every fix equals the host's bit for bit, and both paths give
/// the same fix for the same frame.
#[test]
fn firmware_searches_a_compact_10k_tile_table_bit_for_bit() {
    use ceusp_edge::table::{Codec, Gallery};
    let Some((elf, table_path)) = pcaw_inputs() else {
        return;
    };
    let image = std::fs::read(&table_path).unwrap();
    let table = TableView::parse(&image).unwrap();
    assert!(table.len() >= 10_000, "{} tiles", table.len());
    assert_eq!((table.meta().codec, table.code_len()), (Codec::PcaInt8, 64));
    let queries = recorded(&table_path);
    let reference = table.meta().reference;
    let log = std::env::temp_dir().join("ceusp-fw-pcaw.defmt");
    let mut qemu = Qemu::boot(&elf, &log);
    let mut on_board = std::collections::BTreeMap::new();
    let mut windowed_seqs = Vec::new();
    let mut statuses = std::collections::BTreeMap::new();
    for f in session(&queries, reference) {
        match f {
            SessionFrame::Malformed { frame, .. } => qemu.send(&frame),
            SessionFrame::Query {
                seq,
                codes,
                scale,
                window,
                frame,
            } => {
                qemu.send(&frame);
                let Message::Fix { seq: got, report } = qemu.receive() else {
                    panic!("expected a fix")
                };
                assert_eq!(got, seq);
                let want = if codes.len() == table.descriptor_dim() {
                    let (c, s) = host_project(&table, &codes, scale);
                    host_answer(&table, &c, s, window.as_ref())
                } else {
                    host_answer(&table, &codes, scale, window.as_ref())
                };
                assert!(
                    same_bits(&report, &want),
                    "query {seq}: firmware {report:?} != host {want:?}"
                );
                *statuses.entry(format!("{:?}", report.status)).or_insert(0) += 1;
                if window.is_none() && report.status == FixStatus::Ok {
                    on_board.insert(seq, report);
                } else if report.status == FixStatus::Ok {
                    windowed_seqs.push(seq);
                }
            }
        }
    }
    // The same frames projected on the companion: 64-byte queries.
    let mut scratch = vec![0u8; protocol::max_query_packet_len(64)];
    let mut buf = vec![0u8; protocol::max_frame_len(scratch.len())];
    let mut pre_seqs = Vec::new();
    for (&seq, board_report) in on_board.iter().take(16) {
        let q = &queries[seq as usize % queries.len()];
        let (c, s) = host_project(&table, q.code.codes(), q.code.scale());
        let pre = 1000 + seq;
        let n = protocol::encode_query(
            pre,
            &Query::new(&c, s).unwrap(),
            None,
            &mut scratch,
            &mut buf,
        )
        .unwrap();
        qemu.send(&buf[..n]);
        let Message::Fix { seq: got, report } = qemu.receive() else {
            panic!("expected a fix")
        };
        assert_eq!(got, pre);
        assert!(
            same_bits(&report, &host_answer(&table, &c, s, None)),
            "query {pre}"
        );
        assert!(
            same_bits(&report, board_report),
            "query {seq}: projected on the board and on the companion differ"
        );
        pre_seqs.push(pre);
    }
    assert_eq!(qemu.reset(), 0);
    assert!(
        statuses.get("Ok").copied().unwrap_or(0) >= 30,
        "{statuses:?}"
    );
    assert_eq!(statuses.get("DimensionMismatch"), Some(&1), "{statuses:?}");
    assert!(pre_seqs.len() >= 10);

    let text = decode_log(&elf, &log);
    let board_seqs: Vec<u16> = on_board.keys().copied().collect();
    let (board, pre) = (
        query_costs(&text, &board_seqs),
        query_costs(&text, &pre_seqs),
    );
    let windowed = query_costs(&text, &windowed_seqs);
    if board.is_empty() || pre.is_empty() {
        println!("(no decoded defmt log: install defmt-print for the cost figures)");
        return;
    }
    let mean = |v: &[u64]| v.iter().sum::<u64>() / v.len() as u64;
    let stack = logged_number(&text, "stack high-water", " bytes").unwrap_or(0);
    println!(
        "compact table: {} tiles × 64 B; full-table query projected on the board {} instructions (mean of {}), \
         projected on the companion {} (mean of {}); stack high-water {stack} bytes",
        table.len(),
        mean(&board),
        board.len(),
        mean(&pre),
        pre.len()
    );
    if let Some(path) = std::env::var_os("CEUSP_FW_REPORT_PCAW") {
        let json = format!(
            "{{\"tiles\": {}, \"code_bytes\": 64, \"image_bytes\": {}, \"projected_on_board_mean\": {}, \
             \"pre_projected_mean\": {}, \"pre_projected_min\": {}, \"pre_projected_max\": {}, \"stack_high_water_bytes\": {stack}, \"windowed_projected_on_board_mean\": {}}}\n",
            table.len(),
            image.len(),
            mean(&board),
            mean(&pre),
            pre.iter().min().unwrap(),
            pre.iter().max().unwrap(),
            windowed.iter().sum::<u64>() / windowed.len().max(1) as u64
        );
        std::fs::write(path, json).unwrap();
    }
}
