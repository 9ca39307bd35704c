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
/// Recorded for the three-style bundled model on a Zen 5 EPYC (AVX-512 VNNI): the f32
/// model's, and the int8 model's as re-quantized with int8 depthwise convs (2026-12-25). An AVX2
/// host prints its values to record (the f32 model's went when its stride-2 depthwise
/// convs moved to our fused kernel, the int8 model's with each re-quantized file).
const RECORDED: &[(&str, &str, &str, &str)] = &[
    (
        "x86_64,avx,avx2,fma,f16c,avx512f,avx512vnni,avxvnni",
        "f32",
        "drone_H80",
        "cd432ff9f07b0e96ca9753fe6a3c124c81e1ecfb9caf89cf20bba8f718fc6e8b",
    ),
    (
        "x86_64,avx,avx2,fma,f16c,avx512f,avx512vnni,avxvnni",
        "f32",
        "sat_H80",
        "0eb4be9c0b3420596fa4da3d10e85015c15567b6edc9253c5955466f9aaa2afa",
    ),
    (
        "x86_64,avx,avx2,fma,f16c,avx512f,avx512vnni,avxvnni",
        "f32",
        "drone_H80_posed",
        "3ac1936ac9949ac060d4a0a24de935166e1a886e59a957bbc00048271dd589c4",
    ),
    (
        "x86_64,avx,avx2,fma,f16c,avx512f,avx512vnni,avxvnni",
        "int8",
        "drone_H80",
        "4e67dcd40bc8f0360a04569b96acea467215ddfbd7372d324529f80143ab5415",
    ),
    (
        "x86_64,avx,avx2,fma,f16c,avx512f,avx512vnni,avxvnni",
        "int8",
        "sat_H80",
        "a1eab935ceb9edbe8f2b62071a476aa72594fb7d2d44da7a54bdb0f8ac3a9a80",
    ),
    (
        "x86_64,avx,avx2,fma,f16c,avx512f,avx512vnni,avxvnni",
        "int8",
        "drone_H80_posed",
        "f0bef3d247407e83c6e4e7856ef2b00f7f12f330eb59fccc47803dc7effdedbb",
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
