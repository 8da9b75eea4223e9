#pragma once
// numpy reference code shared by the data tests' python scripts: rotations, FK and the sparse
// features written independently of the C++ code (SAGE.md sections 1-2).
namespace sage::test {

inline const char* kNumpyReference = R"PY(
import json, os, sys
import numpy as np

PARENTS = [-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19]
OBSERVED = [15, 20, 21]

def rodrigues(aa):
    aa = np.asarray(aa, dtype=np.float64)
    theta = np.linalg.norm(aa, axis=-1, keepdims=True)
    k = aa / np.maximum(theta, 1e-12)
    K = np.zeros(aa.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2] = -k[..., 2], k[..., 1]
    K[..., 1, 0], K[..., 1, 2] = k[..., 2], -k[..., 0]
    K[..., 2, 0], K[..., 2, 1] = -k[..., 1], k[..., 0]
    s, c = np.sin(theta)[..., None], np.cos(theta)[..., None]
    return np.eye(3) + s * K + (1 - c) * (K @ K)

def rot_axis(axis, deg):
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    if axis == 'X': return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == 'Y': return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])

def to6d(R):
    return np.concatenate([R[..., :, 0], R[..., :, 1]], axis=-1)

def from6d(d):
    a1, a2 = d[..., 0:3], d[..., 3:6]
    b1 = a1 / np.linalg.norm(a1, axis=-1, keepdims=True)
    b2 = a2 - (b1 * a2).sum(-1, keepdims=True) * b1
    b2 = b2 / np.linalg.norm(b2, axis=-1, keepdims=True)
    return np.stack([b1, b2, np.cross(b1, b2)], axis=-1)

def fk(local, offsets, trans, parents=PARENTS):
    T, J = local.shape[0], len(parents)
    G = np.zeros((T, J, 3, 3)); P = np.zeros((T, J, 3))
    for j, p in enumerate(parents):
        if p < 0:
            G[:, j] = local[:, j]; P[:, j] = offsets[j] + trans
        else:
            G[:, j] = G[:, p] @ local[:, j]
            P[:, j] = P[:, p] + np.einsum('tab,b->ta', G[:, p], offsets[j])
    return G, P

def sparse(G, P):
    T = G.shape[0]
    R = G[:, OBSERVED]; p = P[:, OBSERVED]
    d = np.tile(np.eye(3), (T, 3, 1, 1))
    d[1:] = np.swapaxes(R[:-1], -1, -2) @ R[1:]
    dp = np.zeros_like(p); dp[1:] = p[1:] - p[:-1]
    return np.concatenate([to6d(R).reshape(T, 18), to6d(d).reshape(T, 18),
                           p.reshape(T, 9), dp.reshape(T, 9)], axis=1)

def close(name, got, want, atol=2e-5):
    got = np.asarray(got, dtype=np.float64); want = np.asarray(want, dtype=np.float64)
    if got.shape != want.shape:
        sys.exit('%s: shape %s, expected %s' % (name, got.shape, want.shape))
    err = np.abs(got - want).max() if got.size else 0.0
    if not err <= atol:
        sys.exit('%s: max abs error %.3g > %.3g' % (name, err, atol))

def check_sequence(out, local, trans, offsets, fps):
    """Checks every key of a prepared npz against the reference built from full-rate local
    rotations (T,22,3,3), root translations and offsets, with the first frame dropped."""
    G, P = fk(local, offsets, trans)
    S = sparse(G, P)
    z = np.load(out)
    n = local.shape[0] - 1
    close(out + ' rotation_local', z['rotation_local'], to6d(local[1:]).reshape(n, 132))
    close(out + ' sparse', z['sparse'], S[1:])
    close(out + ' joints_world', z['joints_world'], P[1:])
    H = np.zeros((n, 4, 4)); H[:, :3, :3] = G[1:, 15]; H[:, :3, 3] = P[1:, 15]; H[:, 3, 3] = 1
    close(out + ' head_transform', z['head_transform'], H)
    close(out + ' root_orient', rodrigues(z['root_orient']), local[1:, 0])
    close(out + ' pose_body', rodrigues(z['pose_body'].reshape(n, 21, 3)), local[1:, 1:])
    close(out + ' trans', z['trans'], trans[1:])
    close(out + ' fps', z['fps'], fps, 1e-9)
    close(out + ' skeleton_parents', z['skeleton_parents'], PARENTS, 0)
    close(out + ' skeleton_offsets', z['skeleton_offsets'], offsets)
    if not str(z['source']):
        sys.exit(out + ': empty source')
    # The stored skeleton is the body model: FK of the stored 6D reproduces joints_world.
    _, P2 = fk(from6d(z['rotation_local'].reshape(n, 22, 6)), z['skeleton_offsets'], z['trans'])
    close(out + ' FK(stored skeleton, rotation_local, trans)', P2, z['joints_world'], 2e-5)
    return z
)PY";

}  // namespace sage::test
