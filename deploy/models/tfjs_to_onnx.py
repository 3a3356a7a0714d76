#!/usr/bin/env python3
"""Convert a TFJS graph model (MoveNet MultiPose) to ONNX with tf2onnx 1.17.

Run inside the throw-away conversion venv made by deploy/setup-models
(tensorflow-cpu==2.21.0, tf2onnx==1.17.0). tf2onnx 1.17 cannot read this model
with today's NumPy / TensorFlow as it is; three incompatibilities are patched
here at import time (site-packages is not edited):

1. NumPy 2 removed ``np.product``; tf2onnx's TFJS weight reader still calls it.
2. ``_FusedConv2D`` nodes in the TFJS graph have no ``TArgs`` attribute, which
   the TF 2.21 op def requires (list(type), no default). It is ``[T] * num_args``.
   (``_FusedMatMul`` is handled the same way should its op def ask for it.)
3. Attributes whose type has a default in the op def (``TopKV2.index_type``...)
   are left out of TFJS graphs; tf2onnx looks them up to type the outputs and
   fails. They are filled from the op def's default, which is what TF itself
   would use.

Usage: tfjs_to_onnx.py MODEL_JSON OUT_ONNX [--opset 17] [--result IO.json]
"""
import argparse
import json
import logging
import os
import sys

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
os.environ.setdefault("CUDA_VISIBLE_DEVICES", "")

import numpy as np  # noqa: E402

# --- patch 1: np.product (removed in NumPy 2.0) --------------------------------
if not hasattr(np, "product"):
    np.product = np.prod

from google.protobuf.json_format import MessageToDict  # noqa: E402
from tf2onnx import tfjs_utils  # noqa: E402

LOG = logging.getLogger("tfjs_to_onnx")
PATCH_STATS = {"TArgs": 0, "type_defaults": {}}

# TFJS op names that tf2onnx renames before looking up the TF op def.
_TFJS_OP_ALIASES = {"FusedDepthwiseConv2dNative": "_FusedDepthwiseConv2dNative"}


def _fix_tfjs_node(node):
    """Add the attributes TF 2.21 op defs require but TFJS graphs leave out."""
    op = node.get("op")
    if op in (None, "Const", "Placeholder"):
        return
    try:
        op_def = tfjs_utils.tf_api_def_map.get_op_def(_TFJS_OP_ALIASES.get(op, op))
    except ValueError:
        return  # unknown op: let tf2onnx report it as it normally would
    attrs = node.setdefault("attr", {})
    for a in op_def.attr:
        if a.name in attrs:
            continue
        # --- patch 2: TArgs of the fused ops = [T] * num_args -------------------
        if a.name == "TArgs" and a.type == "list(type)" and not a.HasField("default_value"):
            if "T" in attrs and "num_args" in attrs:
                n = int(attrs["num_args"]["i"])
                attrs["TArgs"] = {"list": {"type": [attrs["T"]["type"]] * n}}
                PATCH_STATS["TArgs"] += 1
            continue
        # --- patch 3: type attributes with a default in the op def ----------------
        if a.type in ("type", "list(type)") and a.HasField("default_value"):
            # AttrValue's JSON form is exactly the TFJS attribute format.
            attrs[a.name] = MessageToDict(a.default_value)
            key = "%s.%s" % (op, a.name)
            PATCH_STATS["type_defaults"][key] = PATCH_STATS["type_defaults"].get(key, 0) + 1


_orig_read_tfjs_graph = tfjs_utils.read_tfjs_graph


def _patched_read_tfjs_graph(nodes, *args, **kwargs):
    for node in nodes:
        _fix_tfjs_node(node)
    return _orig_read_tfjs_graph(nodes, *args, **kwargs)


tfjs_utils.read_tfjs_graph = _patched_read_tfjs_graph


def _dims(value_info):
    out = []
    for d in value_info.type.tensor_type.shape.dim:
        out.append(d.dim_value if d.HasField("dim_value") else (d.dim_param or None))
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("model_json")
    ap.add_argument("out_onnx")
    ap.add_argument("--opset", type=int, default=17)
    ap.add_argument("--result", help="write the model's I/O description here as JSON")
    args = ap.parse_args()

    import onnx
    from onnx import TensorProto
    from tf2onnx import convert

    sys.argv = ["tf2onnx.convert", "--tfjs", args.model_json, "--output", args.out_onnx,
                "--opset", str(args.opset)]
    convert.main()
    print("patched: TArgs on %d node(s), type defaults %s"
          % (PATCH_STATS["TArgs"], json.dumps(PATCH_STATS["type_defaults"], sort_keys=True)), flush=True)

    model = onnx.load(args.out_onnx)
    g = model.graph
    # tf2onnx names the free input dims "unk__NNN": call them what they are.
    if len(g.input) == 1:
        dims = g.input[0].type.tensor_type.shape.dim
        if len(dims) == 4:
            for d, name in ((dims[1], "height"), (dims[2], "width")):
                if not d.HasField("dim_value"):
                    d.dim_param = name
        onnx.save(model, args.out_onnx)
    onnx.checker.check_model(args.out_onnx)
    ins = [{"name": v.name, "dtype": TensorProto.DataType.Name(v.type.tensor_type.elem_type).lower(),
            "shape": _dims(v)} for v in g.input]
    outs = [{"name": v.name, "dtype": TensorProto.DataType.Name(v.type.tensor_type.elem_type).lower(),
             "shape": _dims(v)} for v in g.output]
    result = {"inputs": ins, "outputs": outs,
              "opset": [{"domain": o.domain or "ai.onnx", "version": o.version} for o in model.opset_import],
              "patched": PATCH_STATS}
    print("model: inputs %s outputs %s" % (json.dumps(ins), json.dumps(outs)), flush=True)
    if args.result:
        with open(args.result, "w") as f:
            json.dump(result, f, indent=1)


if __name__ == "__main__":
    main()
