"""ceusp.transfer: one table over splits, rows reused from an earlier table only where asked."""

from __future__ import annotations

import json
import stat
from pathlib import Path

from ceusp.transfer import main


def fake_ceusp(tmp: Path, r1: float) -> Path:
    """A stand-in for `ceusp eval --json` that reports R@1 ``r1`` for every config."""
    config = lambda name: {"name": name, "recall": [[1, r1], [5, 1.0]], "sdm": [[1, r1]], "ap": 0.5,  # noqa: E731
                           "queries": 3, "gallery": 9}
    out = {"models": [], "configs": [config("f32 model · f32 descriptors"), config("int8 model · int8 table")]}
    script = tmp / f"ceusp_{r1}"
    script.write_text(f"#!/bin/sh\ncat <<'JSON'\n{json.dumps(out)}\nJSON\n")
    script.chmod(script.stat().st_mode | stat.S_IEXEC)
    return script


def test_previous_rows_are_copied_marked_and_only_for_kept_encoders(tmp_path: Path) -> None:
    model = tmp_path / "m.onnx"
    model.write_bytes(b"model")
    split = ["--split", f"s={tmp_path}"]
    first = main(["--ceusp", str(fake_ceusp(tmp_path, 0.25)), "--out", str(tmp_path / "old" / "t"), *split,
                  "--encoder", f"old={model}", "--encoder", f"new={model}"])
    assert [r["f32"]["r1"] for r in first["rows"]] == [0.25, 0.25]
    again = main(["--ceusp", str(fake_ceusp(tmp_path, 0.75)), "--out", str(tmp_path / "t"), *split,
                  "--encoder", f"new={model}", "--previous", str(tmp_path / "old" / "t.json"), "--keep", "old=older"])
    rows = {r["encoder"]: r for r in again["rows"]}
    assert "old" not in rows and rows["older"]["f32"]["r1"] == 0.25 and rows["older"]["from"] == "t.json"  # copied
    assert rows["new"]["f32"]["r1"] == 0.75 and "from" not in rows["new"]  # rerun with the new binary
    text = (tmp_path / "t.md").read_text()
    assert "| s | older † | 25.00 |" in text and "| s | new | 75.00 |" in text and "† copied from an earlier run" in text
