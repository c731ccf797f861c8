"""Why 3D CG with line-block symmetric Gauss-Seidel needs ~20 iterations for 1 %.

Reads the system written by `cargo run --release -p iterfx-bench --example
dump_projection3 -- OUT.bin` (the 3D bench plume after 8 frames) and reports, in
the velocity (BtB) norm against the exact solution:

1. the spectrum of the active block A and of M^-1 A, M the line-block symmetric
   sweep of `gauss_seidel.solver: "cg"`, `blocks: "line"` (same groups and lines
   as `reduced_3d::line_blocks`), and where the slow modes live (layer 0 or 1);
2. PCG iterations to 1 % error for the sweep alone, with layer 0 solved as one
   block, and with a two-level (balancing, BNN) correction over the coarse space
   Z = [I; -w diag(A11)^-1 A10] (layer-0 bases minus their Jacobi-smoothed
   shadow in layer 1), with Z truncated per column;
3. the oracle: the same correction with the 300 lowest eigenvectors of M^-1 A;
4. deflated PCG (Saad, Yeung, Erhel, Guyomarc'h 2000: search directions kept
   A-orthogonal to W) with W the k lowest eigenvectors of M^-1 A, and with W the k
   lowest Ritz vectors of a 30-iteration solve of the same matrix for another
   right-hand side (what recycling from the previous substep could harvest).

Dense eigensolves: about 2 minutes and 3 GB for 7000 active bases.
Usage: python3 projection3_spectrum.py OUT.bin   (numpy, scipy)
"""

import struct
import sys

import numpy as np
import scipy.linalg as sl
import scipy.sparse as sp
import scipy.sparse.linalg as sla

REACH = 4  # colour period of the lines at phi = 1/4 (Tiling::Quarter)
PLANE = {0: (1, 2), 1: (2, 0), 2: (0, 1)}  # Axis::plane()


def load(path):
    buf = open(path, "rb").read()
    n = struct.unpack_from("<Q", buf, 0)[0]
    rec = np.dtype([("layer", "<u4"), ("idx", "<i8", 3), ("axis", "<u4"), ("act", "u1"),
                    ("diag", "<f8"), ("rhs", "<f8"), ("c0", "<f8")])
    meta = np.frombuffer(buf, rec, n, 8)
    off = 8 + n * rec.itemsize
    act = meta["act"].astype(bool)
    amap = -np.ones(n, np.int64)
    amap[act] = np.arange(act.sum())
    ent = np.dtype([("j", "<u4"), ("g", "<f8")])
    rows, cols, vals = [], [], []
    for r in range(int(act.sum())):
        c = struct.unpack_from("<I", buf, off)[0]
        e = np.frombuffer(buf, ent, c, off + 4)
        off += 4 + 12 * c
        rows.append(np.full(c, r))
        cols.append(amap[e["j"]])
        vals.append(e["g"])
    m = int(act.sum())
    a = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(m, m))
    return a, meta[act]


def sweep_order(meta):
    """Positions in sweep order, line ids, group ids (layer, axis, colour)."""
    layer, idx, axis = meta["layer"], meta["idx"], meta["axis"]
    k = np.arange(len(layer))
    p0 = np.array([PLANE[int(x)][0] for x in axis])
    p1 = np.array([PLANE[int(x)][1] for x in axis])
    i0, i1, t = idx[k, p0], idx[k, p1], idx[k, axis]
    group = (layer * 3 + axis) * REACH * REACH + i0 % REACH + REACH * (i1 % REACH)
    perm = np.lexsort((t, i0, i1, group))
    key = np.stack([layer, axis, i0, i1], 1)[perm]
    _, line = np.unique(key, axis=0, return_inverse=True)
    return perm, line.ravel(), group[perm], layer[perm]


def sweep(a, block, group):
    """M^-1 r = (D+U)^-1 D (D+L)^-1 r for blocks `block` in group order."""
    c = a.tocoo()
    r, q, v = c.row, c.col, c.data
    same = block[r] == block[q]
    low = (group[q] < group[r]) & ~same
    up = (group[q] > group[r]) & ~same
    assert np.all(v[~(same | low | up)] == 0), "two blocks of a group interact"
    m = a.shape[0]
    d = sp.csc_matrix((v[same], (r[same], q[same])), shape=(m, m))
    lo = sp.csc_matrix((v[low], (r[low], q[low])), shape=(m, m))
    opts = dict(permc_spec="NATURAL", diag_pivot_thresh=0.0, options=dict(SymmetricMode=True))
    fl = sla.splu((d + lo).tocsc(), **opts)
    fu = sla.splu((d + lo.T).tocsc(), **opts)
    dr = d.tocsr()
    return lambda x: fu.solve(dr @ fl.solve(x))


def bnn(ad, msolve, z):
    """Balancing preconditioner P_D^T M^-1 P_D + Z E^-1 Z^T (symmetric)."""
    az = ad @ z
    cf = sl.cho_factor(z.T @ az)

    def apply(r):
        u = msolve(r - az @ sl.cho_solve(cf, z.T @ r))
        return u - z @ sl.cho_solve(cf, az.T @ u) + z @ sl.cho_solve(cf, z.T @ r)

    return apply


def pcg_errors(ad, b, x, prec, xs, its=30, w=None):
    """PCG errors per iteration in the A-norm. With `w`, deflated PCG (Saad, Yeung, Erhel,
    Guyomarc'h 2000): a Galerkin start on span W and directions kept A-orthogonal to W."""
    def anorm(v):
        return np.sqrt(v @ (ad @ v))

    def deflate(v):
        return v if w is None else v - w @ sl.cho_solve(cf, aw.T @ v)

    if w is not None:
        aw = ad @ w
        cf = sl.cho_factor(w.T @ aw)
        x = x + w @ sl.cho_solve(cf, w.T @ (b - ad @ x))
    e0 = anorm(xs)
    r = b - ad @ x
    z = prec(r)
    p = deflate(z)
    rz = r @ z
    out = [anorm(x - xs) / e0]
    for _ in range(its):
        q = ad @ p
        al = rz / (p @ q)
        x = x + al * p
        r = r - al * q
        z = prec(r)
        rz2 = r @ z
        p = deflate(z) + (rz2 / rz) * p
        rz = rz2
        out.append(anorm(x - xs) / e0)
    return out


def ritz_from_solve(ad, mm, b, prec, its=30):
    """Ritz vectors of the pencil (A, M) on the directions of an `its`-step PCG solve."""
    x, r = np.zeros_like(b), b.copy()
    z = prec(r)
    p, rz, ps = z.copy(), r @ z, []
    for _ in range(its):
        q = ad @ p
        ps.append(p.copy())
        al = rz / (p @ q)
        x, r = x + al * p, r - al * q
        z = prec(r)
        rz2 = r @ z
        p, rz = z + (rz2 / rz) * p, rz2
    pm = np.array(ps).T
    _, y = sl.eigh(pm.T @ ad @ pm, pm.T @ mm @ pm)
    return pm @ y


def row(name, errs):
    k1 = next((k for k, e in enumerate(errs) if e <= 0.01), None)
    cells = " ".join(f"{k}:{100 * errs[k]:.2f}%" for k in (0, 8, 12, 16, 20))
    print(f"{name:44} {cells}  to 1 %: {k1}", flush=True)


def main():
    a, meta = load(sys.argv[1])
    perm, line, group, layer = sweep_order(meta)
    ap = a[perm][:, perm]
    ad = ap.toarray()
    m = ad.shape[0]
    b, x0 = meta["rhs"][perm], meta["c0"][perm]
    print(f"{m} active bases ({np.sum(layer == 0)} on layer 0), {a.nnz} entries "
          f"({a.nnz / m:.0f} per row)")
    w, v = np.linalg.eigh(ad)
    xs = v @ ((v.T @ b) / np.where(w > 1e-14 * w[-1], w, np.inf))
    print(f"kappa(A) = {w[-1] / w[0]:.3g}")
    msolve = sweep(ap, line, group)
    # M = (D + L) D⁻¹ (D + Lᵀ), dense, for the generalised eigenproblem A v = λ M v.
    same = line[:, None] == line[None, :]
    d = np.where(same, ad, 0.0)
    dl = d + np.where(~same & (group[None, :] < group[:, None]), ad, 0.0)
    mm = dl @ np.linalg.solve(d, dl.T)
    lam, vm = sl.eigh(ad, mm)
    print(f"kappa(M^-1 A) = {lam[-1] / lam[0]:.3g}; eigenvalues below 0.01, 0.02, 0.05: "
          + ", ".join(str(int(np.sum(lam < t))) for t in (0.01, 0.02, 0.05)))
    e = vm[:, :300] ** 2
    frac = (e[layer == 0].sum(0) / e.sum(0)).mean()
    print(f"lowest 300 modes of M^-1 A: {100 * frac:.0f} % of their weight on layer 0 "
          f"({100 * np.mean(layer == 0):.0f} % of the bases)")
    for start, x in (("cold", 0 * x0), ("warm", x0)):
        row(f"{start} line sweep (the cg solver)", pcg_errors(ad, b, x, msolve, xs))
        blk = np.where(layer == 0, -1, line)
        grp = np.where(layer == 0, -1, group)
        row(f"{start} + layer 0 as one block", pcg_errors(ad, b, x, sweep(ap, blk, grp), xs))
    c0, c1 = np.where(layer == 0)[0], np.where(layer == 1)[0]
    a11d = np.diag(ad)[c1]
    a10 = ad[np.ix_(c1, c0)]
    for keep in (1.0, 0.05):
        p = 0.5 * a10 / a11d[:, None]
        if keep < 1:
            for j in range(p.shape[1]):
                col = np.abs(p[:, j])
                p[col < np.quantile(col[col > 0], 1 - keep), j] = 0
        z = np.zeros((m, len(c0)))
        z[c0, np.arange(len(c0))] = 1.0
        z[c1] = -p
        nz = int(np.sum(np.abs(ad @ z) > 0))
        row(f"warm BNN, Z keep {keep:.0%} (AZ: {nz / a.nnz:.0%} of A)",
            pcg_errors(ad, b, x0, bnn(ad, msolve, z), xs))
    row("warm BNN, 300 lowest eigenvectors (oracle)", pcg_errors(ad, b, x0, bnn(ad, msolve, vm[:, :300]), xs))
    for k in (5, 10, 20, 40, 80, 160):
        row(f"warm deflated, {k} lowest eigenvectors", pcg_errors(ad, b, x0, msolve, xs, w=vm[:, :k]))
    rng = np.random.default_rng(1)
    b2 = b + 0.4 * np.linalg.norm(b) / np.sqrt(len(b)) * rng.standard_normal(len(b))
    ritz = ritz_from_solve(ad, mm, b2, msolve)
    for k in (5, 10, 20):
        row(f"warm deflated, {k} Ritz vectors of a 30-its solve", pcg_errors(ad, b, x0, msolve, xs, w=ritz[:, :k]))


if __name__ == "__main__":
    main()
