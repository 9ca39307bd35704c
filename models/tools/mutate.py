"""Mutation check: does the test suite catch deliberate departures from the paper?

    cd models && nice -n 19 $VENV/bin/python tools/mutate.py        # every mutation
    python tools/mutate.py --list                                    # names and descriptions
    python tools/mutate.py -k kl -k fss                              # those whose name contains a word

Each mutation is one exact source edit (file, old text, new text). For each, models/ is
copied to a temporary directory (``bundled/`` and ``../host-tests`` are linked, not
copied), the edit is applied to the copy and the mutation's pytest subset runs there:
*killed* when pytest fails, *survived* when it passes. The working tree is never edited.
An old text that no longer occurs exactly once is reported as *stale* (the list needs
updating). The unmutated copy is run first over the union of the subsets: if that fails,
nothing is measured. Exit status 1 when any mutation survived or is stale.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

MODELS = Path(__file__).resolve().parents[1]
PAPER = ("tests/test_paper.py",)
ABLATION = ("tests/test_ablation.py",)


@dataclass(frozen=True)
class Mutation:
    name: str
    description: str
    file: str  # relative to models/
    old: str
    new: str
    tests: tuple[str, ...]


MUTATIONS = (
    # The nine the issue listed (#15), on today's code.
    Mutation("no-channel-attention", "CACI without channel attention (M_c = 1), both variants",
             "ceusp/model.py", "        channel = self.channel_attention(x)\n",
             "        channel = torch.ones_like(x[:, :, :1, :1])\n", PAPER),
    Mutation("no-1x1-path", "CACI's spatial attention pools the refined map without the 1x1 cross-channel path",
             "ceusp/model.py", "self.spatial(self.cross_channel(refined))", "self.spatial(refined)", PAPER),
    Mutation("head0-backbone-gap", "head 0 fed GAP of the backbone map instead of the fused RCA output",
             "ceusp/model.py", 'head0 = fused_pooled if self.head0 == "fused" else f.mean(dim=(2, 3))',
             "head0 = f.mean(dim=(2, 3))", PAPER),
    Mutation("loss-without-kl", "total loss drops the symmetric KL term",
             "ceusp/losses.py", '"loss": ce + tri + kl', '"loss": ce + tri', PAPER),
    Mutation("fss-least-similar", "FSS takes the least similar locations",
             "ceusp/sampling.py", "nearest(-(drone[s : s + chunk] @ satellite.T), k, s)",
             "nearest(drone[s : s + chunk] @ satellite.T, k, s)", PAPER + ("tests/test_sampling.py",)),
    Mutation("paper-lr-x10", "paper preset learning rates x10",
             "ceusp/train.py", '"lr_backbone": 0.003,\n        "lr_rest": 0.01,\n        "bf16": False,',
             '"lr_backbone": 0.03,\n        "lr_rest": 0.1,\n        "bf16": False,', PAPER),
    Mutation("margin-3-cli", "triplet margin default 3.0 on the train CLI",
             "ceusp/train.py", '"--margin", type=float, default=0.3', '"--margin", type=float, default=3.0', PAPER),
    Mutation("margin-3-loss", "triplet margin default 3.0 in hard_triplet_loss",
             "ceusp/losses.py", "def hard_triplet_loss(features: torch.Tensor, labels: torch.Tensor, margin: float = 0.3)",
             "def hard_triplet_loss(features: torch.Tensor, labels: torch.Tensor, margin: float = 3.0)", PAPER),
    Mutation("dss-swapped-cli", "DSS early/late ratios swapped on the train CLI",
             "ceusp/train.py",
             'default=(0.5, 0.25, 0.25), help="GDS,FSS,RS before start")\n'
             '    p.add_argument("--dss-late", type=parse_ratios, default=(0.25, 0.5, 0.25)',
             'default=(0.25, 0.5, 0.25), help="GDS,FSS,RS before start")\n'
             '    p.add_argument("--dss-late", type=parse_ratios, default=(0.5, 0.25, 0.25)', PAPER),
    Mutation("dss-swapped-config", "DSS early/late ratios swapped in DSSConfig",
             "ceusp/sampling.py",
             "early: tuple[float, float, float] = (0.5, 0.25, 0.25)\n    late: tuple[float, float, float] = (0.25, 0.5, 0.25)",
             "early: tuple[float, float, float] = (0.25, 0.5, 0.25)\n    late: tuple[float, float, float] = (0.5, 0.25, 0.25)",
             PAPER + ("tests/test_sampling.py",)),
    Mutation("sdm-s-500", "SDM's scale s = 500 instead of 5000",
             "ceusp/metrics.py", "SDM_SCALE = 5000.0", "SDM_SCALE = 500.0", ("tests/test_metrics.py",)),
    # The new CACI: its gate is x * M_c * M_s, in CBAM's order.
    Mutation("paper-caci-no-channel-gate", "paper CACI's gate without M_c (the legacy gate)",
             "ceusp/model.py", "        return channel * spatial\n", "        return spatial\n", PAPER),
    Mutation("paper-caci-no-spatial-gate", "paper CACI's gate without M_s",
             "ceusp/model.py", "        return channel * spatial\n", "        return channel\n", PAPER),
    Mutation("caci-gate-order", "CACI in the other order: spatial attention first, channel attention on its output",
             "ceusp/model.py",
             "        channel = self.channel_attention(x)\n        spatial = self.spatial_attention(x * channel)\n",
             "        spatial = self.spatial_attention(x)\n        channel = self.channel_attention(x * spatial)\n", PAPER),
    Mutation("caci-spatial-on-raw-map", "CACI's spatial attention on the raw map, not the channel-refined one",
             "ceusp/model.py", "spatial = self.spatial_attention(x * channel)", "spatial = self.spatial_attention(x)",
             PAPER),
    Mutation("legacy-means-paper", "a config without a 'caci' key (the bundled model) builds the paper variant",
             "ceusp/model.py", 'LEGACY_CACI = "spatial"', 'LEGACY_CACI = "paper"', ABLATION),
    # The switches.
    Mutation("share-ignores-1x1", "--share spatial+1x1 shares no 1x1 conv",
             "ceusp/model.py", 'if share in ("spatial+1x1", "all"):', 'if share == "all":', ABLATION),
    Mutation("share-default-none", "new models share nothing by default",
             "ceusp/model.py", 'share: str = "spatial",\n        permutations',
             'share: str = "none",\n        permutations', ABLATION),
    Mutation("no-rca-keeps-rotations", "--no-rca still rotates",
             "ceusp/model.py", 'orders = self.permutations if rca else ("CHW",)', "orders = self.permutations",
             ABLATION),
    # Data-parallel training must equal single-process training.
    Mutation("dist-triplet-per-rank", "the triplet loss mines each rank's slice only",
             "ceusp/losses.py", "features, both = gather(features), gather(both)", "pass",
             ("tests/test_distributed.py",)),
    Mutation("dist-batchnorm-per-rank", "BatchNorm statistics of each rank's slice, not of the global batch",
             "ceusp/train.py", "        distributed.convert_batchnorm(model)\n", "", ("tests/test_distributed.py",)),
)


def copy_tree(dest: Path) -> Path:
    """models/ into ``dest`` (sources and tests copied, bundled/ and host-tests linked); returns the copy."""
    root = dest / "models"
    shutil.copytree(MODELS, root, ignore=shutil.ignore_patterns("bundled", "runs", "__pycache__", "*.pyc"))
    (root / "bundled").symlink_to(MODELS / "bundled")
    host_tests = MODELS.parent / "host-tests"
    if host_tests.is_dir():
        (dest / "host-tests").symlink_to(host_tests)
    return root


def run_pytest(root: Path, tests: tuple[str, ...]) -> tuple[int, str]:
    env = {**os.environ, "PYTHONDONTWRITEBYTECODE": "1"}
    proc = subprocess.run([sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", *tests],
                          cwd=root, env=env, capture_output=True, text=True)
    return proc.returncode, proc.stdout + proc.stderr


def first_failure(output: str) -> str:
    found = re.search(r"^(FAILED|ERROR) (\S+)", output, re.MULTILINE)
    return found.group(2) if found else output.strip().splitlines()[-1] if output.strip() else "?"


def check(mutation: Mutation) -> tuple[str, str, float]:
    """(status, detail, seconds) of one mutation."""
    start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="ceusp-mutate-") as tmp:
        root = copy_tree(Path(tmp))
        path = root / mutation.file
        text = path.read_text()
        if text.count(mutation.old) != 1:
            return "stale", f"old text found {text.count(mutation.old)} times in {mutation.file}", 0.0
        path.write_text(text.replace(mutation.old, mutation.new))
        rc, output = run_pytest(root, mutation.tests)
    seconds = time.perf_counter() - start
    if rc == 0:
        return "survived", "", seconds
    if rc == 1:
        return "killed", first_failure(output), seconds
    return "killed", f"pytest exit {rc}: {first_failure(output)}", seconds  # e.g. an import error


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("-k", action="append", default=[], help="only mutations whose name contains this (repeatable)")
    parser.add_argument("--list", action="store_true")
    parser.add_argument("--no-baseline", action="store_true", help="skip the unmutated run")
    args = parser.parse_args(argv)
    chosen = [m for m in MUTATIONS if not args.k or any(k in m.name for k in args.k)]
    if args.list:
        for m in chosen:
            print(f"{m.name:28} {m.description}  [{m.file}; {' '.join(m.tests)}]")
        return 0
    if not args.no_baseline:
        tests = tuple(sorted({t for m in chosen for t in m.tests}))
        with tempfile.TemporaryDirectory(prefix="ceusp-mutate-") as tmp:
            start = time.perf_counter()
            rc, output = run_pytest(copy_tree(Path(tmp)), tests)
        print(f"baseline (unmutated): {'passes' if rc == 0 else 'FAILS'} {' '.join(tests)} "
              f"({time.perf_counter() - start:.0f} s)", flush=True)
        if rc != 0:
            print(output[-3000:])
            return 1
    counts: dict[str, int] = {}
    for m in chosen:
        status, detail, seconds = check(m)
        counts[status] = counts.get(status, 0) + 1
        print(f"{status.upper():9} {m.name:28} {seconds:5.0f} s  {m.description}" + (f"\n          by {detail}" if detail else ""),
              flush=True)
    summary = ", ".join(f"{n} {s}" for s, n in sorted(counts.items()))
    print(f"{len(chosen)} mutations: {summary}")
    return 0 if set(counts) <= {"killed"} else 1


if __name__ == "__main__":
    sys.exit(main())
