#!/usr/bin/env bash
# Create or update the toolchain's virtual environment; idempotent.
#
#   bash models/setup.sh            # venv at ${CEUSP_VENV:-$HOME/.cache/ceusp-edge/venv}
#   "$VENV/bin/python" -m pytest models/tests -q
#
# The install is skipped when requirements.txt is byte-identical to the one
# that was last installed successfully (its sha256 is stored in the venv), so
# CI pays for the ~3 GB torch download once per machine, not once per run.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
venv="${CEUSP_VENV:-$HOME/.cache/ceusp-edge/venv}"
export PIP_CACHE_DIR="${PIP_CACHE_DIR:-$HOME/.cache/ceusp-edge/pip}"
python="${PYTHON:-python3}"
req="$here/requirements.txt"
stamp="$venv/.ceusp-requirements.sha256"

want="$(sha256sum "$req" | cut -d' ' -f1)"
if [[ -x "$venv/bin/python" && -f "$stamp" && "$(cat "$stamp")" == "$want" ]]; then
    echo "setup.sh: $venv is up to date (requirements sha256 $want)"
    exit 0
fi

if [[ ! -x "$venv/bin/python" ]]; then
    mkdir -p "$(dirname "$venv")"
    "$python" -m venv "$venv"
fi
"$venv/bin/python" -m pip install --disable-pip-version-check -q --upgrade pip
"$venv/bin/python" -m pip install --disable-pip-version-check -r "$req"
# Written last: an interrupted install leaves no stamp and is retried next time.
echo "$want" > "$stamp"
echo "setup.sh: installed $req into $venv"
