"""The edge runtimes a user would pick instead of ours, on the bundled model's ONNX.

    python benches/peers.py --f32 F32.onnx --int8 INT8.onnx --split SPLIT --ceusp BIN --work DIR --out PEERS.md

Run by ``bash benches/peers.sh`` (which sets up the pinned peers venv and the split). One
table of latencies (interleaved rounds, 1 thread and all cores) and accuracy (centred
cosine of each runtime's descriptors against onnxruntime f32, and R@1 on a sim split) for:

- tract as ``ceusp`` runs it (``ceusp bench-encoder``; its R@1 from ``ceusp eval``);
- onnxruntime: f32, our int8 file, and its own static QDQ int8 (per-channel, calibrated);
- OpenVINO: f32 (``INFERENCE_PRECISION_HINT=f32``) and NNCF post-training int8;
- LiteRT (TFLite) with XNNPACK: f32 and full-integer int8, converted with onnx2tf and
  TFLiteConverter's representative dataset;
- ncnn through pnnx: f32 (its int8 needs ``ncnn2table``/``ncnn2int8``, which the pip wheel
  does not ship).

onnx2tf and pnnx get the model with its one 5-D stack rewritten as Adds (``unstacked_sum``,
checked against the original with onnxruntime): both mis-convert the stack.

Every int8 recipe is calibrated on the same images: the first ``--calib`` gallery tiles of
the split. A fast runtime that loses accuracy shows it in the same row.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from PIL import Image

import op_profile


def load_split(root: Path, size: int):
    """Queries and gallery of a DenseUAV-layout split, resized like the encoder (PIL bilinear)."""

    def walk(sub: str):
        items = []
        for loc in sorted((root / "test" / sub).iterdir()):
            for f in sorted(loc.iterdir()):
                items.append((loc.name, f))
        return items

    def tensor(path: Path) -> np.ndarray:
        with Image.open(path) as img:
            rgb = img.convert("RGB")
            if rgb.size != (size, size):
                rgb = rgb.resize((size, size), Image.Resampling.BILINEAR)
            return np.asarray(rgb).transpose(2, 0, 1)[None].astype(np.float32) / 255.0

    q = walk("query_drone")
    g = walk("gallery_satellite")
    return ([l for l, _ in q], [tensor(p) for _, p in q], [l for l, _ in g], [tensor(p) for _, p in g])


# ---- runners: each is (name, precision, build(threads) -> callable(x) -> descriptor) ----


def ort_runner(path: Path):
    import onnxruntime as ort

    def build(threads: int):
        o = ort.SessionOptions()
        o.intra_op_num_threads = threads
        o.inter_op_num_threads = 1
        o.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        s = ort.InferenceSession(str(path), o, providers=["CPUExecutionProvider"])
        name = s.get_inputs()[0].name
        return lambda x: s.run(None, {name: x})[0][0]

    return build


def ort_qdq(f32: Path, out: Path, calib: list[np.ndarray]) -> Path:
    """onnxruntime's own static int8: QDQ, per-channel weights, calibrated on ``calib``."""
    from onnxruntime.quantization import CalibrationDataReader, QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    class Reader(CalibrationDataReader):
        def __init__(self):
            self.it = iter(calib)

        def get_next(self):
            x = next(self.it, None)
            return None if x is None else {"input": x}

    pre = out.with_suffix(".pre.onnx")
    quant_pre_process(str(f32), str(pre))
    import onnx

    name = onnx.load(str(pre)).graph.input[0].name

    class Named(Reader):
        def get_next(self):
            x = next(self.it, None)
            return None if x is None else {name: x}

    quantize_static(
        str(pre), str(out), Named(), quant_format=QuantFormat.QDQ, per_channel=True,
        activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8,
    )
    return out


def openvino_model(f32: Path, calib: list[np.ndarray] | None):
    """The f32 model as OpenVINO reads it; NNCF post-training int8 when ``calib`` is given."""
    import openvino as ov

    model = ov.Core().read_model(str(f32))
    if calib is not None:
        import nncf

        model = nncf.quantize(model, nncf.Dataset(calib), subset_size=len(calib))
    return model


def openvino_runner(model, f32: bool):
    import openvino as ov

    core = ov.Core()

    def build(threads: int):
        cfg = {"INFERENCE_NUM_THREADS": threads, "PERFORMANCE_HINT": "LATENCY", "NUM_STREAMS": 1}
        if f32:
            cfg["INFERENCE_PRECISION_HINT"] = "f32"
        c = core.compile_model(model, "CPU", cfg)
        req = c.create_infer_request()
        return lambda x: req.infer({0: x})[c.outputs[0]][0]

    return build


def unstacked_sum(src: Path, dst: Path, x: np.ndarray) -> Path:
    """``src`` with ReduceSum(Concat(Unsqueeze(a, 0), Unsqueeze(b, 0), ...), axis 0) as a + b + ...

    The RCA sums its four branch maps that way, through a [4, N, 320, 7, 7] stack. onnx2tf
    takes a 5-D tensor for NCDHW and transposes it to NDHWC (head 0's Gemm then sees
    [320, 7]: "Dimensions must be equal, but are 7 and 320"); pnnx maps it to a 5-D ncnn
    Reshape, beyond ncnn's 4-D Mat (head 0 garbage). Same sum, so the rewrite is checked
    against the original on ``x`` with onnxruntime.
    """
    import onnx
    from onnx import helper, numpy_helper

    if dst.exists():
        return dst
    m = onnx.load(str(src))
    g = m.graph
    prod = {o: n for n in g.node for o in n.output}
    consts = {i.name: numpy_helper.to_array(i) for i in g.initializer}
    consts.update({n.output[0]: numpy_helper.to_array(n.attribute[0].t) for n in g.node if n.op_type == "Constant"})
    uses: dict[str, int] = {}
    for n in g.node:
        for i in n.input:
            uses[i] = uses.get(i, 0) + 1

    def attr(n, name, default=None):
        return next((helper.get_attribute_value(a) for a in n.attribute if a.name == name), default)

    def axes(n):  # Unsqueeze's and ReduceSum's: an attribute before opset 13, an input from 13 on
        a = attr(n, "axes")
        if a is None and len(n.input) > 1 and n.input[1] in consts:
            a = consts[n.input[1]]
        return None if a is None else [int(v) for v in np.ravel(a)]

    swap: dict[int, list] = {}
    for n in g.node:
        cat = prod.get(n.input[0]) if n.input else None
        if n.op_type != "ReduceSum" or attr(n, "keepdims", 1) != 0 or axes(n) != [0] or cat is None \
                or cat.op_type != "Concat" or attr(cat, "axis") != 0 or uses[cat.output[0]] != 1:
            continue
        ups = [prod.get(i) for i in cat.input]
        if not all(u is not None and u.op_type == "Unsqueeze" and axes(u) == [0] and uses[u.output[0]] == 1
                   for u in ups):
            continue
        acc, adds = ups[0].input[0], []
        for k, u in enumerate(ups[1:], 1):
            out = n.output[0] if k == len(ups) - 1 else f"{n.output[0]}/add{k}"
            adds.append(helper.make_node("Add", [acc, u.input[0]], [out], name=f"{n.name}/add{k}"))
            acc = out
        swap[id(n)] = adds
        swap.update({id(d): [] for d in (cat, *ups)})
    if not swap:
        raise RuntimeError("no Unsqueeze/Concat/ReduceSum stack to rewrite")
    nodes = [r for n in g.node for r in swap.get(id(n), [n])]
    used = {i for n in nodes for i in n.input}
    nodes = [n for n in nodes if n.op_type != "Constant" or n.output[0] in used]
    del g.node[:]
    g.node.extend(nodes)
    onnx.checker.check_model(m)
    tmp = dst.with_suffix(".tmp")
    onnx.save(m, str(tmp))
    ya, yb = ort_runner(src)(1)(x), ort_runner(tmp)(1)(x)
    if not np.abs(ya - yb).max() <= 1e-5:
        raise RuntimeError(f"rewrite changed the descriptor by {np.abs(ya - yb).max():.2e}")
    tmp.rename(dst)
    return dst


def litert_models(f32: Path, work: Path, calib: list[np.ndarray]) -> tuple[Path, Path]:
    """onnx2tf → SavedModel (+ its float32 .tflite); full-integer int8 by TFLiteConverter."""
    tfdir = work / "litert"
    if not (tfdir / "saved_model.pb").exists():
        r = subprocess.run([sys.executable, "-m", "onnx2tf", "-i", str(f32), "-o", str(tfdir), "-osd", "-n"],
                           capture_output=True, text=True)
        if r.returncode != 0:
            errors = [l.strip() for l in (r.stderr + r.stdout).splitlines() if "Error" in l]
            raise RuntimeError("onnx2tf: " + (errors[-1] if errors else f"exit {r.returncode}"))
    f32_tfl = next(tfdir.glob("*_float32.tflite"))
    int8_tfl = tfdir / "int8.tflite"
    if not int8_tfl.exists():
        import tensorflow as tf

        conv = tf.lite.TFLiteConverter.from_saved_model(str(tfdir))
        conv.optimizations = [tf.lite.Optimize.DEFAULT]
        conv.representative_dataset = lambda: ([x.transpose(0, 2, 3, 1)] for x in calib)
        conv.target_spec.supported_ops = [tf.lite.OpsSet.TFLITE_BUILTINS_INT8]
        conv.inference_input_type = tf.float32
        conv.inference_output_type = tf.float32
        int8_tfl.write_bytes(conv.convert())
    return f32_tfl, int8_tfl


def float_ops(path: Path) -> str:
    """The ops TFLiteConverter left in float (no int8 kernel), e.g. "SQRT×5": the int8 row's fine print."""
    from collections import Counter

    from ai_edge_litert.interpreter import Interpreter

    it = Interpreter(model_path=str(path))
    f32 = {t["index"] for t in it.get_tensor_details() if t["dtype"] == np.float32}
    ops = Counter(o["op_name"] for o in it._get_ops_details()
                  if o["op_name"] not in ("QUANTIZE", "SHAPE") and any(i in f32 for i in o["inputs"]))
    return ", ".join(f"{k}×{v}" for k, v in sorted(ops.items())) or "none"


def litert_runner(path: Path):
    from ai_edge_litert.interpreter import Interpreter

    def build(threads: int):
        it = Interpreter(model_path=str(path), num_threads=threads)
        it.allocate_tensors()
        i, o = it.get_input_details()[0], it.get_output_details()[0]
        nhwc = i["shape"][-1] == 3

        def run(x):
            it.set_tensor(i["index"], x.transpose(0, 2, 3, 1) if nhwc else x)
            it.invoke()
            return it.get_tensor(o["index"]).reshape(-1)

        return run

    return build


def ncnn_runner(f32: Path, work: Path):
    """pnnx with fp16=0 (its default stores the weights as fp16) and fp16 kernels off: an f32 row."""
    import importlib.util

    import ncnn

    # The pnnx wheel carries the converter binary; its Python side needs torch, so it is
    # found, not imported.
    spec = importlib.util.find_spec("pnnx")
    if spec is None or not spec.submodule_search_locations:
        raise RuntimeError("pnnx is not installed")
    pnnx_bin = Path(list(spec.submodule_search_locations)[0]) / "pnnx"
    dst = (work / "ncnn" / f32.name).resolve()
    dst.parent.mkdir(parents=True, exist_ok=True)
    if not dst.exists():
        dst.write_bytes(f32.read_bytes())
    param = dst.with_suffix(".ncnn.param")
    if not param.exists():
        subprocess.run([str(pnnx_bin), str(dst), "inputshape=[1,3,224,224]", "fp16=0"], check=True,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=dst.parent)

    def build(threads: int):
        net = ncnn.Net()
        net.opt.num_threads = threads
        for k in ("use_fp16_packed", "use_fp16_storage", "use_fp16_arithmetic", "use_bf16_storage"):
            setattr(net.opt, k, False)
        net.load_param(str(param))
        net.load_model(str(param.with_suffix(".bin")))
        iname, oname = net.input_names()[0], net.output_names()[0]

        def run(x):
            # ncnn.Mat ignores numpy strides (load_split's images are transposed views) and
            # does not own the buffer: a C-contiguous copy that outlives the extraction.
            xc = np.ascontiguousarray(x[0])
            ex = net.create_extractor()
            ex.input(iname, ncnn.Mat(xc))
            _, out = ex.extract(oname)
            return np.array(out).reshape(-1)

        return run

    return build


def tract_latency(ceusp: str, model: Path, image: Path, threads: int, runs: int) -> float:
    out = subprocess.run([ceusp, "bench-encoder", "--model", str(model), "--image", str(image),
                          "--threads", str(threads), "--runs", str(runs)], check=True, capture_output=True, text=True)
    r = json.loads(out.stdout.strip().splitlines()[-1])
    # With N threads bench-encoder runs N images in flight: 1000 / throughput per image.
    return float(r["median_ms"]) if threads == 1 else 1000.0 / float(r["images_per_s"])


def tract_r1(ceusp: str, split: Path, f32: Path, int8: Path) -> dict:
    out = subprocess.run([ceusp, "eval", "--dataset", str(split), "--model", str(f32), "--model-int8", str(int8),
                          "--codec", "int8", "--json"], check=True, capture_output=True, text=True)
    return json.loads(out.stdout)


# ---- measurement ----


def centred(a: np.ndarray, mean: np.ndarray) -> np.ndarray:
    c = a - mean
    return c / np.linalg.norm(c, axis=1, keepdims=True)


def r1(qd: np.ndarray, ql: list[str], gd: np.ndarray, gl: list[str]) -> float:
    best = np.argmax(qd @ gd.T, axis=1)
    return float(np.mean([gl[b] == q for b, q in zip(best, ql)]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--f32", type=Path, required=True)
    ap.add_argument("--int8", type=Path, required=True)
    ap.add_argument("--split", type=Path, required=True)
    ap.add_argument("--ceusp", required=True)
    ap.add_argument("--work", type=Path, required=True)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--calib", type=int, default=64)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--only", default="", help="comma-separated runner names, `tract` for its rows (default: all; "
                    "ort_f32, the reference, always runs)")
    a = ap.parse_args()
    a.work.mkdir(parents=True, exist_ok=True)
    load_start = os.getloadavg()[0]
    size = 224
    ql, qx, gl, gx = load_split(a.split, size)
    calib = gx[: a.calib]
    bench_png = a.work / "bench.png"
    Image.fromarray((gx[0][0].transpose(1, 2, 0) * 255).round().astype(np.uint8)).save(bench_png)
    x0 = gx[0]

    runners: dict[str, tuple[str, str, object]] = {}
    notes: list[str] = []

    def wanted(key):
        return not a.only or key == "ort_f32" or key in a.only.split(",")

    def add(key, runtime, precision, make):
        if not wanted(key):
            return
        try:
            runners[key] = (runtime, precision, make())
        except Exception as e:  # a peer that cannot convert or load this model is reported, not fatal
            notes.append(f"{runtime} {precision}: not measured ({type(e).__name__}: {str(e).splitlines()[0][:240]})")

    import onnxruntime as ort

    add("ort_f32", f"onnxruntime {ort.__version__}", "f32", lambda: ort_runner(a.f32))
    add("ort_ours", f"onnxruntime {ort.__version__}", "int8 (our file)", lambda: ort_runner(a.int8))
    add("ort_qdq", f"onnxruntime {ort.__version__}", "int8 (its static QDQ)",
        lambda: ort_runner(a.work / "ort_qdq.onnx" if (a.work / "ort_qdq.onnx").exists()
                           else ort_qdq(a.f32, a.work / "ort_qdq.onnx", calib)))
    try:
        import openvino

        ovv = openvino.__version__.split("-")[0]
    except ImportError:
        ovv = "?"
    ov_models = {}

    def ov_model(key, c):
        if key not in ov_models:
            ov_models[key] = openvino_model(a.f32, c)
        return ov_models[key]

    add("ov_f32", f"OpenVINO {ovv}", "f32", lambda: openvino_runner(ov_model("ov_f32", None), True))
    add("ov_int8", f"OpenVINO {ovv}", "int8 (NNCF)", lambda: openvino_runner(ov_model("ov_int8", calib), False))
    tfl, peer = {}, {}

    def peer_onnx():  # the f32 model as onnx2tf and pnnx can take it
        if not peer:
            peer["m"] = unstacked_sum(a.f32, a.work / f"{a.f32.stem}.peer.onnx", x0)
        return peer["m"]

    def tfl_model(i):
        if not tfl:
            tfl["m"] = litert_models(peer_onnx(), a.work, calib)
        return tfl["m"][i]

    try:
        import ai_edge_litert

        ltv = getattr(ai_edge_litert, "__version__", "")
    except ImportError:
        ltv = "?"
    add("litert_f32", f"LiteRT {ltv} (XNNPACK)", "f32", lambda: litert_runner(tfl_model(0)))
    add("litert_int8", f"LiteRT {ltv} (XNNPACK)", "int8 (full-integer)", lambda: litert_runner(tfl_model(1)))
    if "litert_int8" in runners:
        notes.append(f"LiteRT {ltv} int8: ops the converter left in float: {float_ops(tfl_model(1))}")
    try:
        import ncnn

        ncv = ncnn.__version__
    except (ImportError, AttributeError):
        ncv = "?"
    add("ncnn_f32", f"ncnn {ncv} (pnnx)", "f32", lambda: ncnn_runner(peer_onnx(), a.work))
    notes.append(f"ncnn {ncv} int8: not measured (needs ncnn2table/ncnn2int8 from ncnn's tools/quantize: the pip "
                 "wheel ships only the Python module, whose API has no calibration or model rewriting; pnnx has no "
                 "int8 option; the PyPI sdist holds src/ and python/, no tools/)")

    # Accuracy: every runner's descriptors on the whole split, all cores.
    cores = os.cpu_count() or 1
    desc = {}
    for key, (rt, prec, build) in list(runners.items()):
        run = build(cores)
        t = time.perf_counter()
        desc[key] = (np.stack([run(x) for x in qx]), np.stack([run(x) for x in gx]))
        print(f"{rt} {prec}: split encoded in {time.perf_counter() - t:.1f} s", file=sys.stderr)
    ref_q, ref_g = desc["ort_f32"]
    mean = np.concatenate([ref_q, ref_g]).mean(axis=0)
    acc = {}
    for key, (q, g) in desc.items():
        cos = np.sum(centred(np.concatenate([q, g]), mean) * centred(np.concatenate([ref_q, ref_g]), mean), axis=1)
        acc[key] = (float(cos.mean()), float(cos.min()), r1(q, ql, g, gl))
    tract = tract_r1(a.ceusp, a.split, a.f32, a.int8) if wanted("tract") else {}

    # Latency: interleaved rounds, each runner in turn, 1 thread and all cores.
    lat: dict[tuple[str, int], list[float]] = {}
    for threads in sorted({1, cores}):
        built = {k: b(threads) for k, (_, _, b) in runners.items()}
        for k, run in built.items():
            for _ in range(3):
                run(x0)
        for rnd in range(a.rounds):
            for k, run in built.items():
                ts = []
                for _ in range(a.runs):
                    t = time.perf_counter()
                    run(x0)
                    ts.append((time.perf_counter() - t) * 1e3)
                lat.setdefault((k, threads), []).append(statistics.median(ts))
            for prec, m in (("f32", a.f32), ("int8", a.int8)) if wanted("tract") else ():
                lat.setdefault((f"tract_{prec}", threads), []).append(
                    tract_latency(a.ceusp, m, bench_png, threads, a.runs))
            print(f"round {rnd + 1}/{a.rounds}, {threads} thread(s)", file=sys.stderr)

    # Per operator class, 1 thread: the runtimes that can profile node by node.
    columns = []
    profilers = [
        ("tract_f32", "tract f32", lambda: op_profile.tract_profile(a.ceusp, a.f32, bench_png, a.runs)),
        ("tract_int8", "tract int8", lambda: op_profile.tract_profile(a.ceusp, a.int8, bench_png, a.runs)),
        ("ort_f32", "onnxruntime f32", lambda: op_profile.ort_profile(a.f32, x0, a.runs)),
        ("ort_qdq", "onnxruntime int8 (QDQ)", lambda: op_profile.ort_profile(a.work / "ort_qdq.onnx", x0, a.runs)),
        ("ov_f32", "OpenVINO f32", lambda: op_profile.openvino_profile(ov_models["ov_f32"], True, x0, a.runs)),
        ("ov_int8", "OpenVINO int8 (NNCF)",
         lambda: op_profile.openvino_profile(ov_models["ov_int8"], False, x0, a.runs)),
    ]
    for key, name, profile in profilers:
        if key in runners or (key.startswith("tract") and wanted("tract")):
            ms, plain = profile()
            columns.append((name, ms, plain))
            print(f"{name}: profiled", file=sys.stderr)
    op_lines = op_profile.table(columns, "tract int8", ["onnxruntime f32", "OpenVINO f32"],
                                ["onnxruntime int8 (QDQ)", "OpenVINO int8 (NNCF)"])

    cpu = platform.processor() or platform.machine()
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    flags = ""
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("flags"):
                fl = line.split(":", 1)[1].split()
                flags = ",".join(f for f in ("avx2", "fma", "avx512f", "avx512_vnni", "avx_vnni", "amx_int8") if f in fl)
                break
    except OSError:
        pass
    load_end = os.getloadavg()[0]
    rows = [("tract_f32", "tract (ceusp)", "f32"), ("tract_int8", "tract (ceusp)", "int8 (our file)")]
    rows = rows if wanted("tract") else []
    rows += [(k, rt, p) for k, (rt, p, _) in runners.items()]
    names = {"tract_f32": "f32 model · f32 descriptors", "tract_int8": "int8 model · f32 descriptors"}
    t_r1 = {k: next((c["recall"][0][1] for c in tract.get("configs", []) if c["name"] == n), None)
            for k, n in names.items()}

    def med(k, t):
        v = lat.get((k, t))
        return f"{statistics.median(v):.1f} ({min(v):.1f}–{max(v):.1f})" if v else "–"

    lines = [
        "# The bundled model on the edge runtimes users would pick instead",
        "",
        f"Written by `bash benches/peers.sh` on {cpu} ({cores} cores; {flags}). The bundled model "
        f"({a.f32.name}: ImageNet EfficientNet-Lite0 + RCA + 5 heads, {size}², 2560-d), the same input for every "
        f"runtime. Latency: ms per image, median over {a.rounds} interleaved rounds of each round's median of "
        f"{a.runs} runs (min–max of the round medians); *{cores} cores*: one image split over {cores} threads "
        "(tract: one image per thread, 1000 / throughput). Accuracy on the sim split "
        f"`{a.split.name}` ({len(ql)} queries × {len(gl)} tiles): centred cosine of the 2560-d descriptor "
        "against onnxruntime f32 (mean / min over all images), and R@1 (exact cosine ranking). "
        f"int8 recipes are calibrated on the split's first {len(calib)} tiles. "
        f"Load average (1 min) at the start and end: {load_start:.2f}, {load_end:.2f}.",
        "",
        f"| runtime | precision | 1 thread | {cores} cores | centred cosine vs f32 (mean / min) | R@1 |",
        "|---|---|---|---|---|---|",
    ]
    for k, rt, p in rows:
        if k.startswith("tract"):
            c = "(by `ceusp eval`)"
            r = t_r1.get(k)
            rr = f"{100 * r:.2f}" if r is not None else "–"
        else:
            m, mn, r = acc[k]
            c = f"{m:.4f} / {mn:.4f}"
            rr = f"{100 * r:.2f}"
        lines.append(f"| {rt} | {p} | {med(k, 1)} | {med(k, cores)} | {c} | {rr} |")
    lines += ["", *[f"- {n}" for n in notes], ""]
    if columns:
        lines += [
            "## Where the time goes, per operator class (1 thread)",
            "",
            "The runtimes that profile node by node (LiteRT's Python interpreter and ncnn's wheel do not), "
            f"{a.runs} runs each after the rounds above, ms per image: each node's median over the runs, summed "
            "per class (`benches/op_profile.py`). Classes as in ENCODER.md's physical limit; a peer's nodes "
            "are classed from its own optimised graph (onnxruntime) or executed kernels (OpenVINO), whose "
            "fusions differ from tract's (a peer's 1×1 conv may carry the Add or Clip after it). Profiling "
            "slows every runtime a little, so each column gives its plain latency in the same pass too.",
            "",
            *op_lines,
            "",
        ]
    lines += ["Raw: `results.json` in the work folder.", ""]
    a.out.write_text("\n".join(lines))
    (a.work / "results.json").write_text(json.dumps(
        {"latency_ms": {f"{k}@{t}": v for (k, t), v in lat.items()}, "accuracy": acc, "tract_eval": tract, "notes": notes,
         "op_classes_ms": {name: {"classes": ms, "plain": plain} for name, ms, plain in columns}},
        indent=1))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
