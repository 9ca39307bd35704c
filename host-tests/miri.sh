#!/usr/bin/env bash
# The core's unit tests under Miri (undefined behaviour, out-of-bounds and misaligned
# pointer use, leaks), as heapless's `testmiri` job does; then the encoder's native
# kernels' tests, whose baseline builds run the same pointer code as their AVX2 / AVX-512
# builds (Miri detects no CPU features, so only the baselines run there).
#
#   bash host-tests/miri.sh                  # the core (run-all.sh runs this)
#   MIRI_KERNELS=1 bash host-tests/miri.sh   # then the kernels: tract is compiled for Miri
#                                            # once (~10 min cold), so not in CI's run
#
# - `std` on: the core's unit tests use std (no_std builds are checked by clippy/build
#   for thumbv7em).
# - `libm/force-soft-floats`: libm's x86 `sqrt` is inline assembly, which Miri cannot run;
#   the soft versions are the ones the Cortex-M build uses anyway.
# - Heavy tests are `#[cfg_attr(miri, ignore = ...)]` (safe code, each a minute or more
#   under Miri); property tests shrink their case counts under `cfg(miri)`; proptest's
#   failure files are off (Miri's isolation refuses `getcwd`).
set -euo pipefail
cd "$(dirname "$0")/.."
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/ceusp-edge/target}"
export CARGO_TERM_COLOR="${CARGO_TERM_COLOR:-never}"
MIRI_TARGET="$CARGO_TARGET_DIR/miri"
if ! cargo +nightly miri --version >/dev/null 2>&1; then
  rustup toolchain install nightly --profile minimal --component miri,rust-src
fi
rustup +nightly component list --installed | grep -q '^rust-src' || rustup +nightly component add rust-src
cargo +nightly miri setup >/dev/null
export PROPTEST_DISABLE_FAILURE_PERSISTENCE=true
export MIRIFLAGS="${MIRIFLAGS:-} -Zmiri-env-forward=PROPTEST_DISABLE_FAILURE_PERSISTENCE"

echo "==> miri: the core's unit tests (std, soft floats)"
cargo +nightly miri test -p ceusp-edge --lib --no-default-features --features std,libm/force-soft-floats \
  --target-dir "$MIRI_TARGET"

if [ "${MIRI_KERNELS:-0}" != 0 ]; then
  echo "==> miri: the encoder's native kernels (baseline builds; tract is built for Miri once, not run)"
  cargo +nightly miri test -p ceusp-encoder --lib --target-dir "$MIRI_TARGET" -- \
    depthwise::kernel:: depthwise::planar:: direct::kernel:: lut:: quantize::
fi
