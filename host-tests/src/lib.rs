//! Integration tests of `ceusp-edge` live in `tests/`; this library holds what they share:
//! deterministic synthetic descriptors ([`synth`]) and the firmware fixture ([`firmware`]).
//!
//! Run everything with `bash host-tests/run-all.sh` (the README's test command).

pub mod firmware;
pub mod synth;
