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
/// Recorded for the three-style bundled model on the AVX2-only EPYC host; the previous
/// model's AVX-512 values went with it (an AVX-512 host prints its values to record).
const RECORDED: &[(&str, &str, &str, &str)] = &[
    (
        "x86_64,avx,avx2,fma,f16c",
        "f32",
        "drone_H80",
        "1cc40458c4a5deddaec3dc69f0fab4eb567040c0e055b54dcac5fb7a6607c8bc",
    ),
    (
        "x86_64,avx,avx2,fma,f16c",
        "f32",
        "sat_H80",
        "608b6c81c1cbd5788eef29432f8d5abf9a5fa0313a030e618c34802a67f8690f",
    ),
    (
        "x86_64,avx,avx2,fma,f16c",
        "f32",
        "drone_H80_posed",
        "4e18ab8efb8c4456edbfc9d0f5933db3657edcda88bfd109f67ce71900a5331f",
    ),
    (
        "x86_64,avx,avx2,fma,f16c",
        "int8",
        "drone_H80",
        "82b3574f478349e221214e3b4b05f6754409c68f5c408501ee833b23ae682364",
    ),
    (
        "x86_64,avx,avx2,fma,f16c",
        "int8",
        "sat_H80",
        "caa7ef808fa3e8194f7df45a8350e6787dfa6a7a4dc45f8752ffde9300c402e1",
    ),
    (
        "x86_64,avx,avx2,fma,f16c",
        "int8",
        "drone_H80_posed",
        "482696fb7c546e07a71f81fe643deda5d1cbfc59cd6867bf2784e4339e1191e3",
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
