#!/usr/bin/env python3
"""Write manifest.json for the models cache of deploy/setup-models.

usage: write_manifest.py OUT.json CONVERT_RESULT.json CHECK_RESULT.json KEY=VALUE...
Keys (all strings): recipe, onnx, onnx_sha256, ort_lib, ort_sha256 (onnx and ort_lib
are the staged files, measured here; final_onnx / final_ort_lib are the paths recorded),
and the rest as passed by deploy/setup-models. "timing.NAME=SECONDS" become timings_s.
The top-level "recipe", "onnx_sha256" and "onnxruntime_sha256" lines are read back
by the script's cached fast path with sed: keep them top-level, indent 2.
"""
import datetime
import json
import os
import sys


def main():
    out, convert_json, check_json = sys.argv[1:4]
    kv = dict(a.split("=", 1) for a in sys.argv[4:])
    conv = json.load(open(convert_json))
    check = json.load(open(check_json))
    timings = {k[len("timing."):]: float(v) for k, v in kv.items() if k.startswith("timing.")}
    inp = conv["inputs"][0]
    fixed = all(isinstance(d, int) for d in inp["shape"])
    manifest = {
        "recipe": int(kv["recipe"]),
        "onnx_sha256": kv["onnx_sha256"],
        "onnxruntime_sha256": kv["ort_sha256"],
        "created_utc": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "pose_model": {
            "name": "MoveNet MultiPose Lightning",
            "path": kv.get("final_onnx", kv["onnx"]),
            "bytes": os.path.getsize(kv["onnx"]),
            "sha256": kv["onnx_sha256"],
            "weights_license": "Apache-2.0 (Google MoveNet, tfhub.dev/google/tfjs-model/movenet/multipose/lightning/1)",
            "source": {
                "npm": kv["npm_package"],
                "package_license": kv["npm_license"],
                "files": {kv["model_json_name"]: kv["model_json_sha256"],
                          kv["model_bin_name"]: kv["model_bin_sha256"]},
            },
            "converted_with": {
                "pypi": [kv["tf_spec"], kv["tf2onnx_spec"]],
                "opset": int(kv["opset"]),
                "tf2onnx_patches": conv["patched"],
            },
            "opset_import": conv["opset"],
            "inputs": conv["inputs"],
            "outputs": conv["outputs"],
            "input_size": ("fixed %sx%s" % (inp["shape"][1], inp["shape"][2])) if fixed else
                          "dynamic: height and width free, use multiples of 32 (256x256 is the model's "
                          "native size; checked against TFJS at %s)"
                          % ", ".join("%dx%d" % (f["height"], f["width"]) for f in check["frames"]),
            "input_format": "int32 RGB 0..255, NHWC [1,H,W,3]",
            "output_format": "[1,6,56]: per person slot 17 x (y, x, score) normalised 0..1, then "
                             "(ymin, xmin, ymax, xmax, score); keep people with score > 0.2, no NMS",
        },
        "onnxruntime": {
            "pypi": kv["ort_spec"],
            "path": kv.get("final_ort_lib", kv["ort_lib"]),
            "bytes": os.path.getsize(kv["ort_lib"]),
            "sha256": kv["ort_sha256"],
            "use": "ORT_DYLIB_PATH for the ort crate (load-dynamic)",
        },
        "reference_check": {
            "reference_runtime": check["reference_runtime"],
            "onnxruntime": check["onnxruntime"],
            "input": kv["input_desc"],
            "input_kind": kv["input_kind"],
            "tolerance": float(kv["tolerance"]),
            "max_abs_diff": check["max_abs_diff"],
            "frames": check["frames"],
            "files": kv["reference_dir"],
        },
        "timings_s": timings,
    }
    tmp = out + ".tmp"
    with open(tmp, "w") as f:
        json.dump(manifest, f, indent=2)
        f.write("\n")
    os.replace(tmp, out)


if __name__ == "__main__":
    main()
