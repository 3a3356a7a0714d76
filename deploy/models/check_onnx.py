#!/usr/bin/env python3
"""Check the converted ONNX model against the TFJS reference outputs.

usage: check_onnx.py MODEL.onnx REFERENCE.json FRAME_DIR [--tol 1e-4] [--need-person]
                     [--ort-lib PATH] [--result OUT.json]

For every frame in REFERENCE.json (written by tfjs_reference.mjs) the same raw RGB
bytes are run through onnxruntime and compared element-wise with the TFJS output.
Fails (exit 1) if the max abs diff reaches --tol, or, with --need-person, if the
first frame shows no person with score > 0.2. Prints the detections.
"""
import argparse
import hashlib
import json
import os
import sys
import time

import numpy as np
import onnxruntime as ort

KEYPOINTS = ["nose", "l_eye", "r_eye", "l_ear", "r_ear", "l_shoulder", "r_shoulder",
             "l_elbow", "r_elbow", "l_wrist", "r_wrist", "l_hip", "r_hip", "l_knee",
             "r_knee", "l_ankle", "r_ankle"]
PERSON_MIN_SCORE = 0.2


def sha256(path):
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def people(out, h, w):
    """Decode MoveNet MultiPose [1,6,56] into people above PERSON_MIN_SCORE."""
    found = []
    for i, row in enumerate(out[0]):
        score = float(row[55])
        if score <= PERSON_MIN_SCORE:
            continue
        kps = row[:51].reshape(17, 3)
        ymin, xmin, ymax, xmax = (float(v) for v in row[51:55])
        found.append({
            "slot": i, "score": round(score, 3),
            "box_px": [round(xmin * w), round(ymin * h), round(xmax * w), round(ymax * h)],
            "keypoints_over_0.3": int((kps[:, 2] > 0.3).sum()),
            "nose_px": [round(float(kps[0, 1]) * w), round(float(kps[0, 0]) * h), round(float(kps[0, 2]), 2)],
        })
    return found


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("model")
    ap.add_argument("reference")
    ap.add_argument("frame_dir")
    ap.add_argument("--tol", type=float, default=1e-4)
    ap.add_argument("--need-person", action="store_true")
    ap.add_argument("--ort-lib", help="the libonnxruntime exposed to Rust: must be the one tested here")
    ap.add_argument("--result", help="write a JSON summary here")
    args = ap.parse_args()

    capi_lib = os.path.join(os.path.dirname(ort.__file__), "capi", "libonnxruntime.so." + ort.__version__)
    if args.ort_lib:
        if sha256(args.ort_lib) != sha256(capi_lib):
            sys.exit("FAIL: %s is not the library onnxruntime %s runs here (%s)"
                     % (args.ort_lib, ort.__version__, capi_lib))

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 2
    sess = ort.InferenceSession(args.model, opts, providers=["CPUExecutionProvider"])
    inp = sess.get_inputs()[0]
    outp = sess.get_outputs()[0]
    print("onnxruntime %s: input %s %s %s, output %s %s %s"
          % (ort.__version__, inp.name, inp.type, inp.shape, outp.name, outp.type, outp.shape))

    ref = json.load(open(args.reference))
    summary = {"onnxruntime": ort.__version__, "reference_runtime": ref["runtime"], "frames": []}
    worst = 0.0
    for r in ref["results"]:
        h, w = r["height"], r["width"]
        raw = np.fromfile(os.path.join(args.frame_dir, r["frame"]), dtype=np.uint8)
        x = raw.reshape(1, h, w, 3).astype(np.int32)
        sess.run(None, {inp.name: x})  # warm-up
        t0 = time.perf_counter()
        (y,) = sess.run(None, {inp.name: x})
        ms = (time.perf_counter() - t0) * 1000
        want = np.asarray(r["data"], dtype=np.float32).reshape(r["shape"])
        if y.shape != want.shape:
            sys.exit("FAIL: %s: onnx output %s, tfjs %s" % (r["frame"], y.shape, want.shape))
        diff = float(np.max(np.abs(y.astype(np.float64) - want.astype(np.float64))))
        worst = max(worst, diff)
        found = people(y, h, w)
        found_ref = people(want, h, w)
        print("frame %s %dx%d: max abs diff onnx vs tfjs = %.3g (tfjs %d ms, onnxruntime %.1f ms); "
              "%d person(s) with score > %.1f (tfjs: %d)"
              % (r["frame"], h, w, diff, r["ms"], ms, len(found), PERSON_MIN_SCORE, len(found_ref)))
        for p in found:
            print("    person slot %d score %.3f box(x0,y0,x1,y1)=%s keypoints>0.3: %d/17 nose=%s"
                  % (p["slot"], p["score"], p["box_px"], p["keypoints_over_0.3"], p["nose_px"]))
        summary["frames"].append({"frame": r["frame"], "height": h, "width": w,
                                  "max_abs_diff": diff, "onnxruntime_ms": round(ms, 1),
                                  "people": found})
    summary["max_abs_diff"] = worst
    if args.result:
        with open(args.result, "w") as f:
            json.dump(summary, f, indent=1)
    if not worst < args.tol:
        sys.exit("FAIL: max abs diff %.3g is not below %g" % (worst, args.tol))
    if args.need_person and not summary["frames"][0]["people"]:
        sys.exit("FAIL: no person with score > %.1f on %s" % (PERSON_MIN_SCORE, summary["frames"][0]["frame"]))
    print("reference check passed: max abs diff %.3g < %g" % (worst, args.tol))


if __name__ == "__main__":
    main()
