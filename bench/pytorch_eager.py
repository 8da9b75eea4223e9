"""PyTorch eager fp32 timings of the reference SAGE module (tests/model/reference), for
bench_inference: the same weights and inputs, the same two measurements.

usage: pytorch_eager.py CONFIG.json WEIGHTS.npz INPUTS.npz THREADS

INPUTS holds "stream" (T, N, S, 18) windows fed one per frame (decoder, then one refiner GRU
step carrying its state) and "batch" (T, N, S, 18) windows run `batch_size` at a time, then the
refiner over the sequence. Prints one JSON object: per-frame stream seconds, batched seconds.
"""
import json
import os
import sys
import time

import numpy as np
import torch

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests", "model", "reference"))
import sage_reference  # noqa: E402


def main():
    cfg_path, weights_path, inputs_path, threads = sys.argv[1:5]
    torch.set_num_threads(int(threads))
    doc = json.load(open(cfg_path))
    cfg = doc.get("model", doc)
    model = sage_reference.Sage(cfg).eval()
    weights = np.load(weights_path)
    model.load_state_dict({k: torch.from_numpy(weights[k]) for k in weights.files}, strict=True)
    inputs = np.load(inputs_path)
    stream = torch.from_numpy(inputs["stream"])
    batch = torch.from_numpy(inputs["batch"])
    batch_size = int(inputs["batch_size"])
    warmup = int(inputs["warmup"])
    half, dim = cfg["window"] // 2, cfg["vqvae"]["latent_dim"]
    sigma = cfg["diffusion"]["init_noise_sigma"]
    gru, linear = model.refiner.refine_net, model.refiner.linear

    with torch.no_grad():
        frame_seconds, hidden = [], None
        for i in range(stream.shape[0]):
            start = time.perf_counter()
            w = stream[i:i + 1]
            up0, low0 = torch.randn(1, half, dim) * sigma, torch.randn(1, half, dim) * sigma
            last = model.windows(w, up0, low0)[2][:, -1:]
            features, hidden = gru(last, hidden)
            _ = last + linear(features)
            if i >= warmup:
                frame_seconds.append(time.perf_counter() - start)

        start = time.perf_counter()
        frames = []
        for b in range(0, batch.shape[0], batch_size):
            w = batch[b:b + batch_size]
            up0, low0 = torch.randn(w.shape[0], half, dim) * sigma, torch.randn(w.shape[0], half, dim) * sigma
            frames.append(model.windows(w, up0, low0)[2][:, -1])
        _ = model.refiner(torch.cat(frames)[None])
        batch_seconds = time.perf_counter() - start
    print(json.dumps({"stream_seconds": frame_seconds, "batch_seconds": batch_seconds,
                      "batch_frames": int(batch.shape[0])}))


if __name__ == "__main__":
    main()
