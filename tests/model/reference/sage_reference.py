"""Reference PyTorch implementation of the SAGE networks, written from SAGE.md (sections 3-7)
with the released checkpoint names, used by the C++ parity tests (eval mode only).

usage: sage_reference.py CONFIG.json WEIGHTS.npz INPUTS.npz OUTPUTS.npz

CONFIG is a preset document (its "model" object), WEIGHTS holds "<module>.<key>" tensors of the
whole model, INPUTS the test inputs; every result this script knows how to compute from the
inputs present is written to OUTPUTS.
"""
import json
import math
import sys

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F


# ---------------------------------------------------------------- transformer stacks (sec. 3)
def sine_table(length, dim):
    pe = torch.zeros(length, dim)
    pos = torch.arange(length, dtype=torch.float64).unsqueeze(1)
    i2 = torch.arange(0, dim, 2, dtype=torch.float64)
    angle = pos * torch.pow(10000.0, -i2 / dim)
    pe[:, 0::2] = torch.sin(angle).float()
    pe[:, 1::2] = torch.cos(angle[:, : dim // 2]).float()
    return pe.unsqueeze(0)


class Attention(nn.Module):
    def __init__(self, width, heads):
        super().__init__()
        self.heads = heads
        self.key = nn.Linear(width, width)
        self.query = nn.Linear(width, width)
        self.value = nn.Linear(width, width)
        self.proj = nn.Linear(width, width)

    def forward(self, x):
        b, t, c = x.shape
        h = self.heads

        def heads(y):
            return y.reshape(b, t, h, c // h).permute(0, 2, 1, 3)

        q, k, v = heads(self.query(x)), heads(self.key(x)), heads(self.value(x))
        w = torch.softmax(torch.einsum("bhqd,bhkd->bhqk", q, k) / math.sqrt(c // h), dim=-1)
        y = torch.einsum("bhqk,bhkd->bhqd", w, v).permute(0, 2, 1, 3).reshape(b, t, c)
        return self.proj(y)


class Block(nn.Module):
    def __init__(self, width, heads, ratio):
        super().__init__()
        self.ln1 = nn.LayerNorm(width)
        self.ln2 = nn.LayerNorm(width)
        self.attn = Attention(width, heads)
        self.mlp = nn.Sequential(nn.Linear(width, ratio * width), nn.GELU(), nn.Linear(ratio * width, width))

    def forward(self, x):
        x = x + self.attn(self.ln1(x))
        return x + self.mlp(self.ln2(x))


class Pos(nn.Module):
    def __init__(self, length, width):
        super().__init__()
        self.register_buffer("pe", sine_table(length, width))


class Resample(nn.Module):
    def __init__(self, width, down):
        super().__init__()
        if down:
            self.conv = nn.Conv1d(width, width, 3, padding=1)
        else:
            self.conv = nn.ConvTranspose1d(width, width, 3, stride=2)


class Stack(nn.Module):
    def __init__(self, width, heads, layers, ratio, length, down):
        super().__init__()
        self.down = down
        self.blocks = nn.ModuleList([Block(width, heads, ratio) for _ in range(layers)])
        self.pos = nn.ModuleList([Pos(length, width)])
        self.ln_f = nn.LayerNorm(width)
        self.head = nn.Linear(width, width, bias=False)
        if down:
            self.down_conv = Resample(width, True)
        else:
            self.up_conv = Resample(width, False)

    def forward(self, x):
        if self.down:
            y = self.down_conv.conv(x.transpose(1, 2))
            x = F.max_pool1d(y, 2).transpose(1, 2)
        x = x + self.pos[0].pe[:, : x.shape[1]]
        for block in self.blocks:
            x = block(x)
        if not self.down:
            y = self.up_conv.conv(x.transpose(1, 2))  # length 2T + 1
            x = y[:, :, 1:].transpose(1, 2)
        return self.head(self.ln_f(x))


def mlp2(width, out):
    return nn.Sequential(nn.Linear(width, width), nn.ReLU(), nn.Linear(width, out))


# ---------------------------------------------------------------- VQ-VAE (sec. 3)
class Quantizer(nn.Module):
    def __init__(self, cfg):
        super().__init__()
        self.books = cfg["codebooks"]
        self.dim = cfg["latent_dim"] // self.books
        self.beta = cfg["beta"]
        self.register_buffer("embed_prob", torch.zeros(cfg["codebook_size"], self.books))
        self.embeddings = nn.ModuleList([nn.Embedding(cfg["codebook_size"], self.dim) for _ in range(self.books)])

    def forward(self, z):
        zq, idx = [], []
        for c in range(self.books):
            chunk = z[..., c * self.dim:(c + 1) * self.dim]
            w = self.embeddings[c].weight
            d2 = ((chunk.unsqueeze(-2) - w) ** 2).sum(-1)  # (B, T, entries)
            i = d2.argmin(-1)
            idx.append(i)
            zq.append(w[i])
        zq = torch.cat(zq, -1)
        commit = ((zq - z) ** 2).mean(-1) * (1 + self.beta)
        return zq, torch.stack(idx, -1), commit


class VQVAE(nn.Module):
    def __init__(self, cfg, part, observed):
        super().__init__()
        w = cfg["width"]
        self.part, self.observed = part, observed
        self.emb = nn.Linear(part * 24, w)
        self.up_sparse = nn.Conv1d(observed, part, 1)
        self.encoder_stacks = nn.ModuleList([Stack(w, cfg["heads"], cfg["encoder_layers"], cfg["mlp_ratio"], cfg["max_length"], True)])
        self.quant_emb = nn.Linear(w, cfg["latent_dim"])
        self.post_quant_emb = nn.Linear(cfg["latent_dim"], w)
        self.decoder_stacks = nn.ModuleList([Stack(w, cfg["heads"], cfg["decoder_layers"], cfg["mlp_ratio"], cfg["max_length"], False)])
        self.reg_body = mlp2(w, part * 6)
        self.quantizer = Quantizer(cfg)

    def encode(self, x, sparse):
        b, n = x.shape[:2]
        lifted = self.up_sparse(sparse.reshape(b * n, self.observed, 18))  # (BN, J, 18)
        rot = x.reshape(b * n, self.part, 6)
        feats = torch.cat([rot, lifted], -1).reshape(b, n, -1)
        return self.quant_emb(self.encoder_stacks[0](self.emb(feats)))

    def decode(self, zq):
        return self.reg_body(self.decoder_stacks[0](self.post_quant_emb(zq)))


# ---------------------------------------------------------------- diffusion (sec. 4)
class TimeEmbed(nn.Module):
    def __init__(self, width, freq):
        super().__init__()
        self.freq = freq
        self.mlp = nn.Sequential(nn.Linear(freq, width), nn.SiLU(), nn.Linear(width, width))

    def forward(self, t):
        half = self.freq // 2
        f = torch.exp(-math.log(10000.0) * torch.arange(half, dtype=torch.float32) / half)
        a = t.float()[:, None] * f[None]
        return self.mlp(torch.cat([torch.cos(a), torch.sin(a)], -1))


class DitAttn(nn.Module):
    def __init__(self, width, heads):
        super().__init__()
        self.heads = heads
        self.qkv = nn.Linear(width, 3 * width)
        self.proj = nn.Linear(width, width)

    def forward(self, x):
        b, t, c = x.shape
        q, k, v = self.qkv(x).reshape(b, t, 3, self.heads, c // self.heads).unbind(2)
        w = torch.softmax(torch.einsum("bqhd,bkhd->bhqk", q, k) / math.sqrt(c // self.heads), -1)
        return self.proj(torch.einsum("bhqk,bkhd->bqhd", w, v).reshape(b, t, c))


class DitMlp(nn.Module):
    def __init__(self, width, hidden):
        super().__init__()
        self.fc1 = nn.Linear(width, hidden)
        self.fc2 = nn.Linear(hidden, width)

    def forward(self, x):
        return self.fc2(F.gelu(self.fc1(x), approximate="tanh"))


class DitBlock(nn.Module):
    def __init__(self, width, heads, ratio):
        super().__init__()
        self.width = width
        self.attn = DitAttn(width, heads)
        self.mlp = DitMlp(width, ratio * width)
        self.adaLN_modulation = nn.Sequential(nn.SiLU(), nn.Linear(width, 6 * width))

    def forward(self, x, c):
        s1, sc1, g1, s2, sc2, g2 = [m[:, None] for m in self.adaLN_modulation(c).chunk(6, -1)]
        norm = lambda y: F.layer_norm(y, (self.width,), eps=1e-6)
        x = x + g1 * self.attn(norm(x) * (1 + sc1) + s1)
        return x + g2 * self.mlp(norm(x) * (1 + sc2) + s2)


class Denoiser(nn.Module):
    def __init__(self, cfg, layers, window, latent, lower):
        super().__init__()
        w, half = cfg["width"], window // 2
        self.lower = lower
        self.embed_timestep = TimeEmbed(w, cfg["timestep_frequencies"])
        self.sparse_up_conv = nn.Conv1d(window, half, 1)
        if lower:
            self.down_dim_init = nn.Linear(2 * latent, latent)
            self.upper_align_net = nn.Conv1d(half, half, 1)
        else:
            self.align_net = nn.Conv1d(half, half, 1)
        self.down_dim = nn.Linear(w + latent, w)
        self.blocks = nn.ModuleList([DitBlock(w, cfg["heads"], cfg["mlp_ratio"]) for _ in range(layers)])
        self.last = nn.Linear(w, latent)

    def forward(self, noisy, t, cond, upper=None):
        c = self.embed_timestep(t)
        cond = self.sparse_up_conv(cond)
        if self.lower:
            lat = self.upper_align_net(self.down_dim_init(torch.cat([upper, noisy], -1)))
        else:
            lat = self.align_net(noisy)
        x = self.down_dim(torch.cat([cond, lat], -1))
        for block in self.blocks:
            x = block(x, c)
        return self.last(x)


def alphas_cumprod(cfg):
    n = cfg["train_steps"]
    abar = lambda u: math.cos((u + 0.008) / 1.008 * math.pi / 2) ** 2
    betas = torch.tensor([min(1 - abar((i + 1) / n) / abar(i / n), 0.999) for i in range(n)], dtype=torch.float32)
    return torch.cumprod(1 - betas, 0)


class Diffusion(nn.Module):
    def __init__(self, model_cfg, lower):
        super().__init__()
        cfg = model_cfg["diffusion"]
        self.rows = cfg["condition_rows"]
        self.observed = len(model_cfg["sparse_joints"])
        self.cond_encoder = nn.Conv1d(self.observed, self.rows, 1)
        self.cond_encoder2 = nn.Linear(self.rows * 18, cfg["width"])
        layers = cfg["lower_layers"] if lower else cfg["upper_layers"]
        self.denoiser_upper = Denoiser(cfg, layers, model_cfg["window"], model_cfg["vqvae"]["latent_dim"], lower)
        self.ab = alphas_cumprod(cfg)
        ratio = cfg["train_steps"] // cfg["inference_steps"]
        self.steps = [ratio * i for i in reversed(range(cfg["inference_steps"]))]
        self.ratio = ratio

    def condition(self, sparse):
        b, n = sparse.shape[:2]
        c = self.cond_encoder(sparse.reshape(b * n, self.observed, 18))
        return self.cond_encoder2(c.reshape(b, n, -1))

    def sample(self, sparse, x, upper=None):
        cond = self.condition(sparse)
        for t in self.steps:
            tt = torch.full((x.shape[0],), t, dtype=torch.long)
            z0 = self.denoiser_upper(x, tt, cond, upper)
            a_t = float(self.ab[t])
            a_prev = float(self.ab[max(t - self.ratio, 0)])
            eps = (x - math.sqrt(a_t) * z0) / math.sqrt(1 - a_t)
            x = math.sqrt(a_prev) * z0 + math.sqrt(1 - a_prev) * eps
        return x


# ---------------------------------------------------------------- decoder, refiner (sec. 5, 6)
class Decoder(nn.Module):
    def __init__(self, model_cfg):
        super().__init__()
        cfg = model_cfg["decoder"]
        w, n = cfg["width"], model_cfg["window"]
        self.observed, self.rows = len(model_cfg["sparse_joints"]), cfg["condition_rows"]
        self.cond_encoder = nn.Conv1d(self.observed, self.rows, 1)
        self.cond_encoder2 = nn.Linear(self.rows * 18, cfg["condition_dim"])
        self.sparse_up_conv = nn.Conv1d(n, n // 2, 1)
        self.post_quant_emb = nn.Linear(cfg["condition_dim"] + 2 * model_cfg["vqvae"]["latent_dim"], w)
        self.decoder_stacks = nn.ModuleList([Stack(w, cfg["heads"], cfg["layers"], cfg["mlp_ratio"], cfg["max_length"], False)])
        self.reg_body = mlp2(w, model_cfg["joints"] * 6 - 6)
        self.reg_root = mlp2(w, 6)

    def forward(self, upper, lower, sparse):
        b, n = sparse.shape[:2]
        c = self.cond_encoder(sparse.reshape(b * n, self.observed, 18)).reshape(b, n, -1)
        c = self.sparse_up_conv(self.cond_encoder2(c))
        y = self.decoder_stacks[0](self.post_quant_emb(torch.cat([c, upper, lower], -1)))
        return torch.cat([self.reg_root(y), self.reg_body(y)], -1)


class Refiner(nn.Module):
    def __init__(self, model_cfg):
        super().__init__()
        cfg, dim = model_cfg["refiner"], model_cfg["joints"] * 6
        self.refine_net = nn.GRU(dim, cfg["hidden"], num_layers=cfg["layers"], batch_first=True)
        self.linear = nn.Linear(cfg["hidden"], dim)

    def forward(self, x):
        return x + self.linear(self.refine_net(x)[0])


class Sage(nn.Module):
    def __init__(self, cfg):
        super().__init__()
        self.cfg = cfg
        s = len(cfg["sparse_joints"])
        self.vqvae_upper = VQVAE(cfg["vqvae"], len(cfg["upper_joints"]), s)
        self.vqvae_lower = VQVAE(cfg["vqvae"], len(cfg["lower_joints"]), s)
        self.diffusion_upper = Diffusion(cfg, False)
        self.diffusion_lower = Diffusion(cfg, True)
        self.decoder = Decoder(cfg)
        self.refiner = Refiner(cfg)

    def windows(self, sparse, up0, low0):
        up = self.diffusion_upper.sample(sparse, up0)
        low = self.diffusion_lower.sample(sparse, low0, up)
        return up, low, self.decoder(up, low, sparse)

    def sequence(self, feature_major):
        """(T, S*18) file layout -> (T, 132): online protocol, init_noise_sigma 0."""
        t, width = feature_major.shape
        s = width // 18
        f = feature_major
        joint = torch.cat([f[:, :6 * s].reshape(t, s, 6), f[:, 6 * s:12 * s].reshape(t, s, 6),
                           f[:, 12 * s:15 * s].reshape(t, s, 3), f[:, 15 * s:].reshape(t, s, 3)], -1)
        n = self.cfg["window"]
        padded = torch.cat([joint[:1].expand(n - 1, s, 18), joint], 0)
        wins = torch.stack([padded[i:i + n] for i in range(t)])
        zeros = torch.zeros(t, n // 2, self.cfg["vqvae"]["latent_dim"])
        last = self.windows(wins, zeros, zeros)[2][:, -1]
        return self.refiner(last[None])[0]


def main():
    cfg_path, weights_path, inputs_path, out_path = sys.argv[1:5]
    doc = json.load(open(cfg_path))
    cfg = doc.get("model", doc)
    model = Sage(cfg).eval()
    out = {
        "ref.pe": model.vqvae_upper.encoder_stacks[0].pos[0].pe.numpy(),
        "ref.alphas_cumprod": model.diffusion_upper.ab.numpy(),
    }
    weights = np.load(weights_path)
    state = {k: torch.from_numpy(weights[k]) for k in weights.files}
    model.load_state_dict(state, strict=True)
    inp = {k: torch.from_numpy(v) for k, v in np.load(inputs_path).items()}

    with torch.no_grad():
        for part in ("upper", "lower"):
            vq = getattr(model, "vqvae_" + part)
            key = "vq_%s.x" % part
            if key in inp:
                z = vq.encode(inp[key], inp["vq.sparse"])
                zq, idx, commit = vq.quantizer(z)
                out["vq_%s.z" % part] = z.numpy()
                out["vq_%s.zq" % part] = zq.numpy()
                out["vq_%s.indices" % part] = idx.numpy()
                out["vq_%s.commitment" % part] = commit.numpy()
                out["vq_%s.recon" % part] = vq.decode(zq).numpy()
        if "den.t" in inp:
            cond_u = model.diffusion_upper.condition(inp["den.sparse"])
            cond_l = model.diffusion_lower.condition(inp["den.sparse"])
            for t in inp["den.t"].tolist():
                tt = torch.full((inp["den.noisy"].shape[0],), int(t), dtype=torch.long)
                out["den_upper.t%d" % t] = model.diffusion_upper.denoiser_upper(inp["den.noisy"], tt, cond_u).numpy()
                out["den_lower.t%d" % t] = model.diffusion_lower.denoiser_upper(
                    inp["den.noisy"], tt, cond_l, inp["den.upper"]).numpy()
        if "pw.sparse" in inp:
            for tag, up0, low0 in (("pw", inp["pw.start_upper"], inp["pw.start_lower"]),
                                   ("pw0", torch.zeros_like(inp["pw.start_upper"]), torch.zeros_like(inp["pw.start_lower"]))):
                up, low, motion = model.windows(inp["pw.sparse"], up0, low0)
                out[tag + ".upper"], out[tag + ".lower"], out[tag + ".motion"] = up.numpy(), low.numpy(), motion.numpy()
        if "dec.sparse" in inp:
            out["dec.out"] = model.decoder(inp["dec.upper"], inp["dec.lower"], inp["dec.sparse"]).numpy()
        if "ref.x" in inp:
            out["ref.out"] = model.refiner(inp["ref.x"]).numpy()
        if "seq.sparse" in inp:
            out["seq.out"] = model.sequence(inp["seq.sparse"]).numpy()
    np.savez(out_path, **out)


if __name__ == "__main__":
    main()
