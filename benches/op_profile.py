"""Where each runtime spends one image, per operator class: tract (ours) beside the peers
that can profile node by node (onnxruntime's profiler, OpenVINO's performance counters).
``benches/peers.py`` runs it after its latency rounds and writes the table into PEERS.md.

Classes are the ones ``benches/roofline.py`` uses for tract: 1×1 convs and Gemms, depthwise
convs, full convs (the stem, the RCA's spatial 7×7), and everything else. Each peer's
nodes are classed from its own optimised graph (onnxruntime: the saved optimised model's
op, group and kernel; OpenVINO: the executed node's type and kernel name), tract's from
the ONNX node its node came from. Every figure is the median over the profiled runs of a
node's time, summed per class; profiling adds a little to every node, so each column also
gives its plain latency in the same pass.
"""

from __future__ import annotations

import json
import statistics
import subprocess
import tempfile
from collections import defaultdict
from pathlib import Path

import numpy as np

import roofline

CLASSES = (
    ("matmul", "1×1 conv / Gemm"),
    ("depthwise", "depthwise conv"),
    ("conv", "full conv (stem, RCA spatial 7×7)"),
    ("other", "everything else (elementwise, pooling, norms, layout, Q/DQ)"),
)
MATMUL_OPS = {"Gemm", "FusedGemm", "MatMul", "FusedMatMul", "QGemm", "QLinearMatMul", "MatMulInteger",
              "MatMulIntegerToFloat", "DynamicQuantizeMatMul"}


def conv_class(op: str, group: int, kernel: tuple[int, ...]) -> str:
    if op in MATMUL_OPS:
        return "matmul"
    if "Conv" not in op:
        return "other"
    if group > 1:
        return "depthwise"
    return "matmul" if all(k == 1 for k in kernel) else "conv"


def ort_profile(path: Path, x: np.ndarray, runs: int, skip: int = 3) -> tuple[dict[str, float], float]:
    """onnxruntime at 1 thread: ({class: ms}, median run ms) over ``runs`` runs after ``skip``."""
    import onnx
    import onnxruntime as ort
    from onnx import helper

    with tempfile.TemporaryDirectory() as tmp:
        o = ort.SessionOptions()
        o.intra_op_num_threads = 1
        o.inter_op_num_threads = 1
        o.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        o.enable_profiling = True
        o.profile_file_prefix = f"{tmp}/ort"
        o.optimized_model_filepath = f"{tmp}/optimized.onnx"
        o.log_severity_level = 3  # the saved graph's "hardware specific" warning
        s = ort.InferenceSession(str(path), o, providers=["CPUExecutionProvider"])
        name = s.get_inputs()[0].name
        for _ in range(skip + runs):
            s.run(None, {name: x})
        events = json.load(open(s.end_profiling()))
        graph = onnx.load(f"{tmp}/optimized.onnx").graph
    inits = {t.name: list(t.dims) for t in graph.initializer}
    kinds = {}
    for n in graph.node:
        a = {x.name: helper.get_attribute_value(x) for x in n.attribute}
        weight = n.input[3 if n.op_type == "QLinearConv" else 1] if len(n.input) > 1 else ""
        kernel = tuple(a.get("kernel_shape") or inits.get(weight, [0, 0, 0])[2:])
        kinds[n.name] = conv_class(n.op_type, a.get("group", 1), kernel)
    per = defaultdict(list)
    for e in events:
        if e.get("cat") == "Node" and e["name"].endswith("_kernel_time"):
            per[e["name"][: -len("_kernel_time")]].append(e["dur"] / 1e3)
    ms: dict[str, float] = defaultdict(float)
    for node, ts in per.items():
        ms[kinds.get(node, "other")] += statistics.median(ts[skip:])
    runs_ms = [e["dur"] / 1e3 for e in events if e.get("name") == "model_run"]
    return dict(ms), statistics.median(runs_ms[skip:])


def openvino_profile(model, f32: bool, x: np.ndarray, runs: int, skip: int = 3) -> tuple[dict[str, float], float]:
    """OpenVINO at 1 thread with PERF_COUNT: ({class: ms}, median run ms)."""
    import time

    import openvino as ov

    cfg = {"INFERENCE_NUM_THREADS": 1, "PERFORMANCE_HINT": "LATENCY", "NUM_STREAMS": 1, "PERF_COUNT": True}
    if f32:
        cfg["INFERENCE_PRECISION_HINT"] = "f32"
    req = ov.Core().compile_model(model, "CPU", cfg).create_infer_request()
    per, kind, wall = defaultdict(list), {}, []
    for i in range(skip + runs):
        t = time.perf_counter()
        req.infer({0: x})
        if i < skip:
            continue
        wall.append((time.perf_counter() - t) * 1e3)
        for p in req.get_profiling_info():
            if p.status == p.Status.EXECUTED:
                per[p.node_name].append(p.real_time.total_seconds() * 1e3)
                group = 2 if p.node_type == "GroupConvolution" else 1
                kind[p.node_name] = conv_class(p.node_type, group, (1, 1) if "1x1" in p.exec_type else (0,))
    ms: dict[str, float] = defaultdict(float)
    for node, ts in per.items():
        ms[kind[node]] += statistics.median(ts)
    return dict(ms), statistics.median(wall)


def tract_profile(ceusp: str, onnx_path: Path, image: Path, runs: int) -> tuple[dict[str, float], float]:
    """tract as ``ceusp bench-encoder --profile-nodes`` runs it, classed like roofline.py."""
    out = subprocess.run([ceusp, "bench-encoder", "--model", str(onnx_path), "--image", str(image), "--runs",
                          str(runs), "--profile", "--profile-nodes", "100000"],
                         check=True, capture_output=True, text=True)
    r = json.loads(out.stdout.strip().splitlines()[-1])
    work, nodes, producer = roofline.graph_work(str(onnx_path))
    ms: dict[str, float] = defaultdict(float)
    for n in r["nodes"]:
        cls, _prec = roofline.tract_class(n, nodes, producer, work)
        ms["matmul" if cls == "glue" else cls] += n[0]
    return dict(ms), float(r["median_ms"])


def table(columns: list[tuple[str, dict[str, float], float]], ours: str, f32_peers: list[str],
          int8_peers: list[str]) -> list[str]:
    """Markdown lines: one row per class, one column per runtime; then, for ``ours``, the
    classes it loses against the fastest f32 and int8 peer of this pass (by plain latency)."""
    head = "| operator class | " + " | ".join(name for name, _, _ in columns) + " |"
    lines = [head, "|---" * (len(columns) + 1) + "|"]
    for cls, label in CLASSES:
        lines.append(f"| {label} | " + " | ".join(f"{ms.get(cls, 0.0):.2f}" for _, ms, _ in columns) + " |")
    lines.append("| **sum of nodes** | " + " | ".join(f"**{sum(ms.values()):.2f}**" for _, ms, _ in columns) + " |")
    lines.append("| plain latency in the same pass | " + " | ".join(f"{lat:.2f}" for _, _, lat in columns) + " |")
    by = {name: (ms, lat) for name, ms, lat in columns}
    if ours not in by:
        return lines
    lines.append("")
    mine = by[ours][0]
    for kind, peers in (("f32", f32_peers), ("int8", int8_peers)):
        peers = [p for p in peers if p in by]
        if not peers:
            continue
        best = min(peers, key=lambda p: by[p][1])
        theirs = by[best][0]
        diffs = sorted(((mine.get(c, 0.0) - theirs.get(c, 0.0), label) for c, label in CLASSES), reverse=True)
        gap = sum(mine.values()) - sum(theirs.values())
        parts = ", ".join(f"{label} {d:+.2f} ms" for d, label in diffs)
        lines.append(f"- {ours} against the fastest {kind} peer of this pass, {best}: {gap:+.2f} ms node by node "
                     f"({parts}).")
    return lines
