"""The physical limit: the bundled model's work per operator class against one core's
peaks, and what tract achieves. Prints the "## The physical limit" section of
benches/ENCODER.md (benches/encoder.sh runs it).

  python benches/roofline.py PEAK.json PROFILE.jsonl F32.onnx INT8.onnx

Work is counted from the ONNX graph (shape inference, batch 1): MACs of each Conv /
QLinearConv / ConvInteger / Gemm / MatMul(Integer) / QLinearMatMul, and a first-order
byte count (every operator reads its inputs, weights included, and writes its outputs
once, at their stored types). Times are tract's node-by-node profile
(`ceusp bench-encoder --profile-nodes`): an operator type alone cannot tell the stem's
im2col matmul from a 1×1 conv's, or an int8 matmul from an f32 one, but each tract node
keeps its ONNX node's name.
"""
import json
import sys

import numpy as np
import onnx
from onnx import helper, numpy_helper, shape_inference

MAC_OPS = {"Conv": 1, "ConvInteger": 1, "QLinearConv": 3, "Gemm": 1, "MatMul": 1,
           "MatMulInteger": 1, "QLinearMatMul": 3}  # op -> index of its weight input
INT8_OPS = {"ConvInteger", "QLinearConv", "MatMulInteger", "QLinearMatMul"}
# tract operators that carry a MAC op's arithmetic (or feed its kernel: packing, im2col),
# ours included (NativePointwiseI8 does a quantized 1×1 conv's requantization too,
# NativePointwiseF32 a float one's bias and ReLU6).
TRACT_COMPUTE = ("OptMatMul", "LazyIm2col", "Im2col", "DepthWiseConv", "NativeDepthwise", "NativeDirectConv",
                 "NativePointwiseI8", "NativePointwiseF32", "ConvUnary", "MatMatMul")
CLASSES = [  # (class, precision, label)
    ("matmul", "int8", "1×1 conv / Gemm, int8 (QLinearConv)"),
    ("matmul", "f32", "1×1 conv / Gemm, f32"),
    ("depthwise", "int8", "depthwise conv, int8"),
    ("depthwise", "f32", "depthwise conv, f32"),
    ("conv", "int8", "full conv, int8"),
    ("conv", "f32", "full conv (stem, RCA spatial 7×7), f32"),
    ("glue", "int8", "int8 conv glue: tract's zero-point / requantise ops of the QLinearConvs it lowers itself"),
    ("other", "", "elementwise / other (activations, pooling, Q/DQ, norms, reshapes)"),
]


def graph_work(path):
    """{onnx node name: (class, precision, MACs, bytes)}, the nodes by name, their producers."""
    m = onnx.load(path)
    for i in m.graph.input:  # batch 1
        i.type.tensor_type.shape.dim[0].dim_value = 1
    del m.graph.value_info[:]  # stale symbolic annotations
    m = shape_inference.infer_shapes(m, strict_mode=True, data_prop=True)
    g = m.graph
    info = {}  # name -> (shape, itemsize)
    for v in list(g.input) + list(g.value_info) + list(g.output):
        t = v.type.tensor_type
        info[v.name] = ([d.dim_value for d in t.shape.dim],
                        np.dtype(helper.tensor_dtype_to_np_dtype(t.elem_type)).itemsize)
    for t in g.initializer:
        a = numpy_helper.to_array(t)
        info[t.name] = (list(a.shape), a.itemsize)
    producer = {o: n for n in g.node for o in n.output}
    nbytes = lambda name: int(np.prod(info[name][0])) * info[name][1] if name else 0
    work = {}
    for n in g.node:
        if n.op_type in ("Constant", "Shape"):
            continue
        moved = sum(nbytes(x) for x in n.input) + sum(nbytes(x) for x in n.output)
        if n.op_type not in MAC_OPS:
            work[n.name] = ("other", "", 0, moved)
            continue
        w = n.input[MAC_OPS[n.op_type]]
        out, wshape = info[n.output[0]][0], info[w][0]
        qdq = w in producer and producer[w].op_type == "DequantizeLinear"  # QDQ weights
        prec = "int8" if n.op_type in INT8_OPS or qdq else "f32"
        if "Conv" in n.op_type:
            group = next((a.i for a in n.attribute if a.name == "group"), 1)
            macs = int(np.prod(out)) * int(np.prod(wshape[1:]))
            cls = ("depthwise" if group > 1 and group == info[n.input[0]][0][1]
                   else "matmul" if np.prod(wshape[2:]) == 1 else "conv")
        else:  # Gemm / MatMul: outputs × the reduced dimension
            trans_a = any(a.name == "transA" and a.i for a in n.attribute)
            macs = int(np.prod(out)) * info[n.input[0]][0][0 if trans_a else -1]
            cls = "matmul"
        work[n.name] = (cls, prec, macs, moved)
    return work, {n.name: n for n in g.node}, producer


def mac_anchor(name, nodes, producer, work):
    """The nearest MAC op at or upstream of ONNX node `name`: tract names a matmul it
    fused with the activation or residual Add that follows after that Add or Clip."""
    todo, seen = [name], set()
    while todo:
        n = todo.pop(0)
        if n in seen or n not in nodes:
            continue
        seen.add(n)
        if work.get(n, ("other",))[0] != "other":
            return n
        todo += [producer[i].name for i in nodes[n].input if i in producer]
    return None


def onnx_origin(tract_name, nodes):
    """The longest ONNX node name that tract's node name starts with (tract appends
    suffixes after a '.' or '-', e.g. `…/Conv_quant.minus_a0_B`, `/Div_5-recip`)."""
    cuts = [k for k, c in enumerate(tract_name) if c in ".-"] + [len(tract_name)]
    return next((tract_name[:k] for k in reversed(cuts) if tract_name[:k] in nodes), None)


def tract_class(node, nodes, producer, work):
    _ms, op, name = node[:3]
    origin = onnx_origin(name, nodes)
    compute = op.startswith(TRACT_COMPUTE)
    if origin is None:
        return ("other", "")
    cls, prec = work[origin][:2] if origin in work else ("other", "")
    if cls != "other":
        return ("glue", "int8") if prec == "int8" and not compute else (cls, prec)
    if compute:
        anchor = mac_anchor(origin, nodes, producer, work)
        if anchor:
            return work[anchor][:2]
    return ("other", "")


def main(peak_path, profile_path, f32_path, int8_path):
    peak = json.load(open(peak_path))
    peaks = {"f32": peak["f32_gflops"], "int8": peak["int8_gops"], "": None}
    bw = peak["read_gbs"]
    prof = {p["precision"]: p for p in map(json.loads, open(profile_path))
            if p.get("variant") == "ours" and p.get("nodes")}
    print("## The physical limit\n")
    print("The bundled model, one image at a time on one core, against that core's ceilings. "
          f"Ceilings, measured by `benches/peak.c` (one core, `taskset -c 0` where there is taskset; best of {peak['reps']}): "
          f"f32 **{peak['f32_gflops']:.1f} GFLOP/s** ({peak['f32_isa']}), "
          f"int8 **{peak['int8_gops']:.1f} GOPS/s** ({peak['int8_isa']}), "
          f"streaming read **{bw:.1f} GB/s** ({peak['read_buffer_mib']} MiB buffer). "
          f"1 MAC = 2 ops. Ridge points: f32 {peaks['f32'] / bw:.1f} ops/byte, int8 {peaks['int8'] / bw:.1f} ops/byte.\n")
    print("Work per operator class from the ONNX graph (shape inference, batch 1): MACs of the "
          "Conv / QLinearConv / Gemm nodes; bytes a first-order count, each operator reading its "
          "inputs (weights included) and writing its outputs once at their stored types. "
          "Time: tract's node-by-node profile (`ceusp bench-encoder --profile-nodes`, a pass of its own beside the one above), "
          "each tract node classed by the ONNX node its name comes from (a matmul fused with the "
          "activation or residual Add after it by the MAC op upstream). *Roofline*: "
          "min(peak, ops/byte × read bandwidth) for the class's precision, and the time that allows. "
          "The DRAM bandwidth makes the memory ceiling conservative: most of these tensors fit "
          "the L2/L3.\n")
    for prec, path in (("f32", f32_path), ("int8", int8_path)):
        work, nodes, producer = graph_work(path)
        p = prof.get(prec)
        if p is None:
            print(f"**{prec}**: no node-by-node profile in `{profile_path}`.\n")
            continue
        ms = {}
        for n in p["nodes"]:
            c = tract_class(n, nodes, producer, work)
            ms[c] = ms.get(c, 0.0) + n[0]
        total_macs = sum(w[2] for w in work.values())
        print(f"**{prec} model** (`{path}`): {total_macs / 1e6:.1f} M MACs, "
              f"{sum(w[3] for w in work.values()) / 1e6:.1f} MB moved; tract "
              f"{sum(ms.values()):.1f} ms node by node ({p['median_ms']:.1f} ms median plain latency, "
              f"{p['runs']} runs)\n")
        print("| operator class | ONNX nodes | M MACs | MB moved | ops/byte | tract ms | GOPS/s "
              "| % of peak | GB/s | roofline GOPS/s | roofline ms | tract / roofline |")
        print("|---|---|---|---|---|---|---|---|---|---|---|---|")
        tot = [0, 0, 0.0, 0.0, 0.0]
        for cls, cprec, label in CLASSES:
            mine = [w for w in work.values() if (w[0], w[1]) == (cls, cprec)]
            t = ms.get((cls, cprec), 0.0)
            if not mine and not t:
                continue
            macs, moved = sum(w[2] for w in mine), sum(w[3] for w in mine)
            pk = peaks[cprec]
            ai = 2 * macs / moved if macs else None
            roof = min(pk, ai * bw) if macs else None
            roof_ms = max(2 * macs / pk if macs else 0.0, moved / bw) / 1e6 if mine else None
            gops = 2 * macs / t / 1e6 if t and macs else None
            f = lambda v, fmt: format(v, fmt) if v is not None else "—"
            onnx_cols = f"{len(mine)} | {macs / 1e6:.1f} | {moved / 1e6:.2f}" if mine else "— | — | —"
            print(f"| {label} | {onnx_cols} | {f(ai, '.1f')} | {t:.2f} | {f(gops, '.1f')} | "
                  f"{f(gops and 100 * gops / pk, '.0f')} | {f(moved / t / 1e6 if t and mine else None, '.1f')} | "
                  f"{f(roof, '.1f')} | {f(roof_ms, '.3f')} | {f(t / roof_ms if roof_ms else None, '.1f')} |")
            tot = [tot[0] + len(mine), tot[1] + macs, tot[2] + moved, tot[3] + t, tot[4] + (roof_ms or 0)]
        print(f"| **all** | {tot[0]} | {tot[1] / 1e6:.1f} | {tot[2] / 1e6:.2f} | "
              f"{2 * tot[1] / tot[2]:.1f} | {tot[3]:.2f} | {2 * tot[1] / tot[3] / 1e6:.1f} | | "
              f"{tot[2] / tot[3] / 1e6:.1f} | | {tot[4]:.3f} | {tot[3] / tot[4]:.1f} |\n")


if __name__ == "__main__":
    main(*sys.argv[1:5])
