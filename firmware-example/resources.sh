#!/usr/bin/env bash
# Writes the firmware's resource report (markdown) from its ELF and the QEMU test's
# measurements (CEUSP_FW_REPORT JSON). host-tests/run-all.sh runs it; the checked-in
# firmware-example/RESOURCES.md is its output, so a regression shows in review.
#   bash firmware-example/resources.sh ELF REPORT.json [PCAW_ELF PCAW_REPORT.json] > firmware-example/RESOURCES.md
set -euo pipefail
elf="$1"; json="$2"; pelf="${3:-}"; pjson="${4:-}"
size="$(rustc --print sysroot)/lib/rustlib/$(rustc -vV | sed -n 's/^host: //p')/bin/llvm-size"
sec() { "$size" -A "$elf" | awk -v s="$1" '$1 == s { print $2 }'; }
text=$(sec .text); rodata=$(sec .rodata); vt=$(sec .vector_table); data=$(sec .data); bss=$(sec .bss)
table=$(python3 -c "import json,sys; d=json.load(open('$json')); print(d['tiles'] * (16 + d['dim']) + 100)")
field() { python3 -c "import json; print(json.load(open('$json'))['$1'])"; }
cat <<MD
# firmware-example: resources

Measured by \`bash host-tests/run-all.sh\` (firmware built with \`--release\`, LTO, for
\`thumbv7em-none-eabihf\`; the QEMU test's session of $(field full_table_queries) full-table queries).
Instruction counts come from QEMU's \`-icount shift=0\` clock read through SysTick
(resolution 40 instructions); they count instructions, not cycles.

| what | bytes |
|---|---|
| flash: code (.text + vector table) | $((text + vt)) |
| flash: read-only data (.rodata), of which the table image | $rodata ($table) |
| flash: total | $((text + vt + rodata + data)) |
| RAM: .data + .bss | $((data + bss)) |
| RAM: stack high-water mark (stack painting) | $(field stack_high_water_bytes) |

| per query ($(field tiles) tiles × $(field dim)-d int8, top-10 + localization) | instructions |
|---|---|
| mean | $(field instructions_per_query_mean) |
| min / max | $(field instructions_per_query_min) / $(field instructions_per_query_max) |
| per tile (mean) | $(( $(field instructions_per_query_mean) / $(field tiles) )) |
| per code byte (mean) | $(python3 -c "import json; d=json.load(open('$json')); print(f\"{d['instructions_per_query_mean'] / (d['tiles'] * d['dim']):.2f}\")") |
| windowed query (a 120 m window about the frame; $(field windowed_queries) queries), mean | $(field instructions_per_windowed_query_mean) |
| boot: full table check (CRC-32 + every field) | $(field boot_check_instructions) |
MD
if [ -n "$pjson" ] && [ -f "$pjson" ]; then
  pfield() { python3 -c "import json; print(json.load(open('$pjson'))['$1'])"; }
  prodata=$("$size" -A "$pelf" | awk '$1 == ".rodata" { print $2 }')
  ptiles=$(pfield tiles)
  cat <<MD

## Compact codes: a pcaw64 table of $ptiles tiles (6.25 km² at 25 m)

The same firmware linked with the fixture's \`table-pcaw64.bin\` (the sim area's tiles plus
a 100 × 100 grid of synthetic tiles; \`host-tests/src/bin/firmware-fixture.rs\`), from the
QEMU test \`firmware_searches_a_compact_10k_tile_table_bit_for_bit\`.

| what | value |
|---|---|
| flash: table image | $(pfield image_bytes) B ($(( $(pfield image_bytes) / ptiles )) B a tile with the projection) |
| flash: read-only data (.rodata) | $prodata B |
| RAM: stack high-water mark | $(pfield stack_high_water_bytes) B |
| full-table query, 64-byte code projected on the companion: mean (min / max) | $(pfield pre_projected_mean) ($(pfield pre_projected_min) / $(pfield pre_projected_max)) instructions |
| per tile / per code byte | $(( $(pfield pre_projected_mean) / ptiles )) / $(python3 -c "print(f'{$(pfield pre_projected_mean) / ($ptiles * 64):.2f}')") |
| full-table query, 2560-d code projected on the board (64 × 2560 projection + scan) | $(pfield projected_on_board_mean) instructions |
| of which the projection (difference) | $(( $(pfield projected_on_board_mean) - $(pfield pre_projected_mean) )) instructions |
| windowed query (120 m window), 2560-d code projected on the board, mean | $(pfield windowed_projected_on_board_mean) instructions |
MD
fi
