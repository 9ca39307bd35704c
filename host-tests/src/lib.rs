//! Integration tests of `ceusp-edge` live in `tests/`; this library holds their shared fixtures.
//!
//! Run them with `cargo test -p host-tests` (the README's test command runs everything).
