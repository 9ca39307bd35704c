//! The bundled models' descriptors of fixed frames are bit-identical to recorded values
//! (a SHA-256 of the f32 bits), so a refactor of the encoder, its preprocessing or its
//! rewrites that changes any output bit fails here, not only in tolerance tests.
//!
//! tract and the native kernels choose their code by CPU, so the recorded values are
//! per instruction set ([`kernel_isa`]); on another ISA the test prints the hashes to
//! record and checks only that two runs agree.

use std::path::{Path, PathBuf};

use ceusp_edge::rectify::GimbalPose;
use ceusp_encoder::preprocess::RectifyOptions;
use ceusp_encoder::{kernel_isa, Encoder, InputContract};
use sha2::{Digest, Sha256};

/// (kernel ISA, model, case, SHA-256 of the descriptor's little-endian f32 bits).
/// Recorded on an AVX-512 host before the workspace split (commit 5400f78).
const RECORDED: &[(&str, &str, &str, &str)] = &[
    (
        "x86_64,avx,avx2,fma,f16c,avx512f,avx512vnni,avx512fp16,avxvnni,amx-bf16",
        "f32",
        "drone_H80",
        "98bb7e1fdcf7b8b6fc7ca62bd6db6e040b27147b16da7ea4160c8c15de20a587",
    ),
    (
        "x86_64,avx,avx2,fma,f16c,avx512f,avx512vnni,avx512fp16,avxvnni,amx-bf16",
        "f32",
        "sat_H80",
        "5131b0120f7da01b3557d743f65eed45f08474c0e1076d07a0c274c284c5b00e",
    ),
    (
        "x86_64,avx,avx2,fma,f16c,avx512f,avx512vnni,avx512fp16,avxvnni,amx-bf16",
        "f32",
        "drone_H80_posed",
        "ed85656a97485d83073755e7ae5ff3a605a65c8733a855d9b8bd6580b5eb5922",
    ),
    (
        "x86_64,avx,avx2,fma,f16c,avx512f,avx512vnni,avx512fp16,avxvnni,amx-bf16",
        "int8",
        "drone_H80",
        "89340d2acfb9f80376da21eebf7db69ee1404d70457ac1fa4bb48b4953759d22",
    ),
    (
        "x86_64,avx,avx2,fma,f16c,avx512f,avx512vnni,avx512fp16,avxvnni,amx-bf16",
        "int8",
        "sat_H80",
        "cc43269d0b956ed0931e9c71dea405a9ee41de4cc5408ffb66d6a0b666dc0c51",
    ),
    (
        "x86_64,avx,avx2,fma,f16c,avx512f,avx512vnni,avx512fp16,avxvnni,amx-bf16",
        "int8",
        "drone_H80_posed",
        "5e1eaaf6b004879435426e646c2142ee708a27e797c66e46e730a5fb9779cb57",
    ),
];

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn hash(d: &[f32]) -> String {
    let mut h = Sha256::new();
    for x in d {
        h.update(x.to_le_bytes());
    }
    h.finalize().iter().map(|b| format!("{b:02x}")).collect()
}

/// The cases: two nadir frames as files, and one of them as a posed oblique frame.
fn descriptors(enc: &Encoder) -> Vec<(&'static str, Vec<f32>)> {
    let drone = repo().join("docs/images/drone_H80.jpg");
    let sat = repo().join("docs/images/sat_H80.jpg");
    let pose = GimbalPose {
        pitch_deg: -60.0,
        roll_deg: 1.5,
        yaw_deg: 37.0,
        agl_m: 80.0,
    };
    let (posed, _) = enc
        .encode_posed(&drone, &pose, "hfov:77.32", RectifyOptions::default())
        .unwrap();
    vec![
        ("drone_H80", enc.encode_path(&drone).unwrap()),
        ("sat_H80", enc.encode_path(&sat).unwrap()),
        ("drone_H80_posed", posed),
    ]
}

#[test]
fn bundled_descriptors_are_bit_identical_to_the_recorded_ones() {
    let isa = kernel_isa();
    let mut missing = Vec::new();
    for model in ["f32", "int8"] {
        let path = repo().join(format!("models/bundled/ceusp_edge_{model}.onnx"));
        let contract = InputContract::from_onnx(&path).expect("bundled model declares its input");
        let enc = Encoder::load(&path, contract).expect("bundled model loads");
        let first = descriptors(&enc);
        let again = descriptors(&enc);
        for ((case, d), (_, d2)) in first.iter().zip(&again) {
            let h = hash(d);
            assert_eq!(h, hash(d2), "{model} {case}: two runs differ");
            match RECORDED
                .iter()
                .find(|r| r.0 == isa && r.1 == model && r.2 == *case)
            {
                Some(r) => assert_eq!(h, r.3, "{model} {case} on {isa}: descriptor bits changed"),
                None => missing.push(format!(
                    "    (\"{isa}\", \"{model}\", \"{case}\", \"{h}\"),"
                )),
            }
        }
    }
    if !missing.is_empty() {
        println!(
            "no recorded hashes for this ISA; to record:\n{}",
            missing.join("\n")
        );
    }
}
