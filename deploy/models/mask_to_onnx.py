#!/usr/bin/env python3
"""Convert the face-mask classifier (Keras MobileNetV2, HDF5) to ONNX and check it.

usage: mask_to_onnx.py MODEL.h5 OUT.onnx --result OUT.json [--opset 17] [--tol 1e-4]
                       [--faces DIR] [--frame RAW:H:W ...]

Runs under TF_USE_LEGACY_KERAS=1 with tf-keras (the HDF5 file is a Keras 2 model). The
reference is the Keras model itself on a fixed input: a deterministic batch of eight
224x224 RGB images (gradients plus LCG noise, the same bytes on every machine) and, with
--faces, every raw 224x224 RGB crop (*.rgb) in DIR, and with --frame the centre 224x224 of
a raw RGB frame (setup-models passes its real vtest.avi reference frame). The ONNX model is run on the same
tensors by onnxruntime; the check fails (exit 1) if the max abs difference reaches --tol
or the outputs are not probabilities. Input [N,224,224,3] float32 = RGB/127.5 - 1 (the
package's preprocess_input); output [N,2] = (mask, no_mask).
"""
import argparse
import glob
import json
import os
import sys
import time

os.environ.setdefault("TF_USE_LEGACY_KERAS", "1")
os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")

import numpy as np  # noqa: E402


def fixed_batch(n=8, size=224):
    """Deterministic images: per-image gradients with LCG noise, uint8 RGB."""
    out = np.zeros((n, size, size, 3), dtype=np.uint8)
    x = 12345
    noise = np.zeros(size * size * 3, dtype=np.int64)
    for i in range(noise.size):  # one noise field, reused with shifts: fast and fixed
        x = (1103515245 * x + 12345) & 0x7FFFFFFF
        noise[i] = (x >> 16) % 64
    noise = noise.reshape(size, size, 3)
    yy, xx = np.mgrid[0:size, 0:size]
    for k in range(n):
        base = np.stack([(xx * (k + 1)) % 256, (yy * (8 - k)) % 256, ((xx + yy) * 3 + 40 * k) % 256], axis=-1)
        out[k] = ((base + np.roll(noise, 17 * k, axis=0)) % 256).astype(np.uint8)
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("model")
    ap.add_argument("out")
    ap.add_argument("--result", required=True)
    ap.add_argument("--opset", type=int, default=17)
    ap.add_argument("--tol", type=float, default=1e-4)
    ap.add_argument("--faces")
    ap.add_argument("--frame", action="append", default=[],
                    help="RAW:H:W raw RGB frame; its centre 224x224 joins the reference input")
    a = ap.parse_args()

    import tensorflow as tf
    import tf_keras
    import tf2onnx
    import onnxruntime as ort

    t0 = time.time()
    model = tf_keras.models.load_model(a.model, compile=False)
    print(f"keras: loaded {a.model}: input {model.input_shape}, output {model.output_shape}")
    images = fixed_batch()
    names = [f"fixed-{k}" for k in range(len(images))]
    if a.faces:
        for p in sorted(glob.glob(os.path.join(a.faces, "*.rgb"))):
            raw = np.fromfile(p, dtype=np.uint8)
            if raw.size != 224 * 224 * 3:
                sys.exit(f"{p}: {raw.size} bytes is not a 224x224 RGB crop")
            images = np.concatenate([images, raw.reshape(1, 224, 224, 3)])
            names.append(os.path.basename(p))
    for spec in a.frame:
        path, h, w = spec.rsplit(":", 2)
        h, w = int(h), int(w)
        raw = np.fromfile(path, dtype=np.uint8).reshape(h, w, 3)
        y0, x0 = (h - 224) // 2, (w - 224) // 2
        images = np.concatenate([images, raw[None, y0:y0 + 224, x0:x0 + 224]])
        names.append(os.path.basename(path) + ":centre")
    x = images.astype(np.float32) / 127.5 - 1.0
    ref = model.predict(x, batch_size=16, verbose=0)

    spec = (tf.TensorSpec((None, 224, 224, 3), tf.float32, name="input"),)
    model.output_names = ["output"]
    onnx_model, _ = tf2onnx.convert.from_keras(model, input_signature=spec, opset=a.opset, output_path=a.out)
    t_convert = time.time() - t0

    sess = ort.InferenceSession(a.out, providers=["CPUExecutionProvider"])
    inp, outp = sess.get_inputs()[0], sess.get_outputs()[0]
    got = sess.run([outp.name], {inp.name: x})[0]
    diff = float(np.max(np.abs(got - ref)))
    sums = np.abs(got.sum(axis=1) - 1.0).max()
    t1 = time.time()
    sess.run([outp.name], {inp.name: x[:1]})
    one_ms = (time.time() - t1) * 1e3
    result = {
        "input_name": inp.name,
        "input_shape": [d if isinstance(d, int) else None for d in inp.shape],
        "output_name": outp.name,
        "output_shape": [d if isinstance(d, int) else None for d in outp.shape],
        "opset": a.opset,
        "max_abs_diff": diff,
        "tolerance": a.tol,
        "images": len(names),
        "reference": {n: [float(v) for v in r] for n, r in zip(names, ref)},
        "onnx": {n: [float(v) for v in r] for n, r in zip(names, got)},
        "convert_s": t_convert,
        "one_crop_ms": one_ms,
        "tensorflow": tf.__version__,
        "tf_keras": tf_keras.__version__,
        "tf2onnx": tf2onnx.__version__,
    }
    with open(a.result, "w") as f:
        json.dump(result, f, indent=2)
    print(f"check: {len(names)} images, max abs diff ONNX vs Keras {diff:.3g} (tol {a.tol}); "
          f"I/O {inp.name}{inp.shape} -> {outp.name}{outp.shape}; one crop {one_ms:.1f} ms")
    for n, r in list(zip(names, got))[8:]:
        print(f"  {n}: mask {r[0]:.3f} no_mask {r[1]:.3f}")
    if not diff < a.tol:
        sys.exit(f"ONNX differs from Keras by {diff} >= {a.tol}")
    if sums > 1e-3 or not np.all(np.isfinite(got)):
        sys.exit("ONNX outputs are not probabilities")


if __name__ == "__main__":
    main()
