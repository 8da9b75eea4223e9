"""PyTorch eager fp32 training steps of the reference SAGE modules (tests/model/reference), for
bench_training: the same weights, the preset's batch sizes and shapes, one optimizer step as the
C++ stage takes it (the trained networks' forward and backward, AdamW; the frozen networks
sampled without gradients). The loss is a mean squared error on the same outputs (the C++
losses add FK and velocity terms, a small share of a step).

usage: pytorch_training.py RUN_CONFIG.json WEIGHTS.npz ROWS WARMUP STEPS THREADS

ROWS: comma-separated vqvae-upper, vqvae-lower, diffusion-upper, diffusion-lower, decoder,
decoder-joint, refiner. Prints one JSON object: row -> seconds of each timed step.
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
    cfg_path, weights_path, rows, warmup, steps, threads = sys.argv[1:7]
    warmup, steps = int(warmup), int(steps)
    torch.set_num_threads(int(threads))
    torch.manual_seed(0)
    doc = json.load(open(cfg_path))
    cfg, train = doc["model"], doc["train"]
    model = sage_reference.Sage(cfg)
    weights = np.load(weights_path)
    model.load_state_dict({k: torch.from_numpy(weights[k]) for k in weights.files}, strict=True)
    model.eval()
    n, s, half, dim = cfg["window"], len(cfg["sparse_joints"]), cfg["window"] // 2, cfg["vqvae"]["latent_dim"]
    sigma = cfg["diffusion"]["init_noise_sigma"]
    train_steps = cfg["diffusion"]["train_steps"]
    mse = torch.nn.functional.mse_loss

    def noised(diffusion, x0):
        t = torch.randint(0, train_steps, (x0.shape[0],))
        ab = diffusion.ab[t][:, None, None]
        return ab.sqrt() * x0 + (1 - ab).sqrt() * torch.randn_like(x0), t

    def vqvae_step(part):
        vq = getattr(model, "vqvae_" + part)
        joints = len(cfg[part + "_joints"])
        b = train["vqvae"]["batch_size"]
        x, sparse = torch.randn(b, n, joints, 6), torch.randn(b, n, s, 18)

        def loss():
            z = vq.encode(x, sparse)
            zq, _, commit = vq.quantizer(z)
            recon = vq.decode(z + (zq - z).detach())
            return mse(recon[:, -1], x[:, -1].reshape(b, -1)) + commit.mean()
        return [vq], loss

    def diffusion_step(lower):
        diffusion = model.diffusion_lower if lower else model.diffusion_upper
        vq = model.vqvae_lower if lower else model.vqvae_upper
        part = cfg["lower_joints" if lower else "upper_joints"]
        b = train["diffusion_lower" if lower else "diffusion_upper"]["batch_size"]
        x, sparse = torch.randn(b, n, len(part), 6), torch.randn(b, n, s, 18)

        def loss():
            with torch.no_grad():
                target = vq.quantizer(vq.encode(x, sparse))[0]
                upper = model.diffusion_upper.sample(sparse, torch.randn(b, half, dim) * sigma) if lower else None
            noisy, t = noised(diffusion, target)
            return mse(diffusion.denoiser_upper(noisy, t, diffusion.condition(sparse), upper), target)
        return [diffusion], loss

    def decoder_step(joint):
        b = train["decoder"]["batch_size"]
        sparse, target = torch.randn(b, n, s, 18), torch.randn(b, cfg["joints"] * 6)

        def loss():
            up0, low0 = torch.randn(b, half, dim) * sigma, torch.randn(b, half, dim) * sigma
            if joint:
                motion = model.windows(sparse, up0, low0)[2]
            else:
                with torch.no_grad():
                    up = model.diffusion_upper.sample(sparse, up0)
                    low = model.diffusion_lower.sample(sparse, low0, up)
                motion = model.decoder(up, low, sparse)
            return mse(motion[:, -1], target)
        trained = [model.diffusion_upper, model.diffusion_lower, model.decoder] if joint else [model.decoder]
        return trained, loss

    def refiner_step():
        r = train["refiner"]
        x = torch.randn(r["batch_size"], r["crop_frames"], cfg["joints"] * 6)
        return [model.refiner], lambda: mse(model.refiner(x), x)

    makers = {
        "vqvae-upper": lambda: vqvae_step("upper"),
        "vqvae-lower": lambda: vqvae_step("lower"),
        "diffusion-upper": lambda: diffusion_step(False),
        "diffusion-lower": lambda: diffusion_step(True),
        "decoder": lambda: decoder_step(False),
        "decoder-joint": lambda: decoder_step(True),
        "refiner": refiner_step,
    }
    out = {}
    for row in rows.split(","):
        trained, loss = makers[row]()
        model.eval()
        for m in trained:
            m.train()
        params = [p for m in trained for p in m.parameters()]
        optimizer = torch.optim.AdamW(params, lr=1e-4)
        seconds = []
        for i in range(warmup + steps):
            start = time.perf_counter()
            value = loss()
            optimizer.zero_grad()
            value.backward()
            optimizer.step()
            value.item()
            if i >= warmup:
                seconds.append(time.perf_counter() - start)
        out[row] = seconds
    print(json.dumps(out))


if __name__ == "__main__":
    main()
