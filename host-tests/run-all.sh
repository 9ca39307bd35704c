#!/usr/bin/env bash
# The project's test command: installs what the checks need on a fresh machine
# (rustup targets; later also apt packages and the Python venv), then runs every check
# CI runs. Idempotent; a second run only rebuilds what changed.
#
#   bash host-tests/run-all.sh            # everything
#   FUZZ_SECONDS=0 bash host-tests/run-all.sh   # skip the fuzz smoke run
set -euo pipefail
cd "$(dirname "$0")/.."

# A target directory outside the clone, so a fresh clone (CI) rebuilds incrementally.
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/ceusp-edge/target}"
export CARGO_TERM_COLOR="${CARGO_TERM_COLOR:-never}"
FUZZ_SECONDS="${FUZZ_SECONDS:-30}"
THUMB=thumbv7em-none-eabihf
step() { printf '\n==> %s\n' "$*"; }

step "setup: rustup target $THUMB"
rustup target list --installed | grep -qx "$THUMB" || rustup target add "$THUMB"
rustup component list --installed | grep -q '^rustfmt' || rustup component add rustfmt
rustup component list --installed | grep -q '^clippy' || rustup component add clippy

step "cargo fmt --check"
cargo fmt --all -- --check

step "clippy: host, all features"
cargo clippy --workspace --all-targets --all-features -- -D warnings
step "clippy: $THUMB, no default features (no allocator), with and without defmt"
cargo clippy -p ceusp-edge --lib --no-default-features --target "$THUMB" -- -D warnings
cargo clippy -p ceusp-edge --lib --no-default-features --features defmt --target "$THUMB" -- -D warnings

step "build: the no_std core for $THUMB"
cargo build -p ceusp-edge --lib --release --no-default-features --target "$THUMB"

step "tests: unit, doc and host-tests (release: the property tests quantize 2560-d galleries)"
cargo test --workspace --release --all-features

step "main job smoke run: the quickstart example"
cargo run --release --example quickstart

if [ "$FUZZ_SECONDS" -gt 0 ]; then
  step "fuzz smoke run: table_parse for ${FUZZ_SECONDS}s"
  command -v cargo-fuzz >/dev/null || cargo install cargo-fuzz --locked --version 0.13.2
  # cargo-fuzz needs nightly-only flags (sanitizers); the machine has one stable toolchain.
  (cd fuzz && RUSTC_BOOTSTRAP=1 CARGO_TARGET_DIR="$CARGO_TARGET_DIR/fuzz" \
    cargo fuzz run table_parse -- -max_total_time="$FUZZ_SECONDS" -max_len=4096 2>&1 | tail -n 3)
fi

step "all checks passed"
