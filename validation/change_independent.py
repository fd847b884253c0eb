#!/usr/bin/env python
"""Independent check of `tlsnoise change` (M3C2 distance + LoD from the stochastic model).

Written from the SPEC only: it does not read or import tlsnoise's simulator, LoD or model code.
tlsnoise is used as a black box through its command line.

Simulation (SPEC):
  scanner at the origin, x = r sin(phi) cos(lam), y = r sin(phi) sin(lam), z = r cos(phi);
  grid: column j = one vertical line (constant lam, increasing with j), rows i by increasing phi;
  angular step (preset SH) 2*pi*14/273438 rad both ways, line period P = round(273438/14) = 19531;
  noise per channel c: s_c (sqrt(R) FN_c + sqrt(1-R) WN_c), fGn FN by Davies-Harte (own code),
    "lines_independent": an independent fGn series per line over its rows,
    "continuous": one fGn series per channel over the whole scan, cell (j, i) = sample j*P + i;
  target: plane x = 10 m, |y|, |z| <= 0.5 m, height h(y, z) towards the scanner (x = 10 - h):
    Gaussian-smoothed white noise, covariance exp(-d^2 / (2 l^2)) with l = 0.15 m (kernel sd
    l / sqrt(2)), scaled to sd 4 mm over the 1 m x 1 m target; the same surface in both epochs;
  bump pair: epoch 2 adds 1 mm * exp(-rho^2 / (2 * 0.08^2)) towards the scanner at (y, z) = (0, 0);
  true range = exact ray/surface intersection (fixed-point iteration to 1e-12 m);
  noise: range 0.3 mm, phi and lam 2.06", R = 0.6, H = 0.95.

Usage: change_independent.py [--seeds N] [--bump-seeds M] [--keep DIR]
"""

import argparse
import os
import shutil
import subprocess
import tempfile
import time

import numpy as np
import scipy.fft as sfft
from scipy.interpolate import RectBivariateSpline
from scipy.ndimage import gaussian_filter

# the CLI under test; TLSNOISE_CLI=/path/to/tlsnoise runs another one (e.g. a frozen snapshot of a commit)
TLSNOISE = os.environ.get("TLSNOISE_CLI", "/work/main/.venv/bin/tlsnoise")
F_LASER = 273438.0
MIRROR = 14.0
STEP = 2 * np.pi * MIRROR / F_LASER
P = round(F_LASER / MIRROR)  # 19531
ARCSEC = np.pi / (180 * 3600)
SIG = {"r": 0.3e-3, "phi": 2.06 * ARCSEC, "lam": 2.06 * ARCSEC}
R_FN = 0.6
HURST = 0.95
DIST = 10.0
HALF = 0.5
SURF_SD = 4e-3
SURF_L = 0.15
BUMP_H = 1e-3
BUMP_S = 0.08
HALF_ANGLE = 0.052  # grid half-width [rad], a little beyond the target (atan(0.5/10) = 0.04996)


# ---------------------------------------------------------------- fGn (Davies-Harte)
def fgn_acov(k, H):
    """0.5(|k+1|^2H - 2|k|^2H + |k-1|^2H); for k >= 50 by its binomial series (the direct form
    cancels catastrophically at k ~ 1e6)."""
    k = np.abs(np.asarray(k, dtype=float))
    out = np.empty_like(k)
    s = k < 50
    ks = k[s]
    out[s] = 0.5 * ((ks + 1) ** (2 * H) - 2 * ks ** (2 * H) + np.abs(ks - 1) ** (2 * H))
    kl = k[~s]
    a = 2 * H
    tot = np.zeros_like(kl)
    coef = 1.0
    for n in range(1, 13):  # binom(a, n)
        coef *= (a - n + 1) / n
        if n % 2 == 0:
            tot += coef * kl ** (-float(n))
    out[~s] = kl**a * tot
    return out


_EIG = {}


def dh_eigs(N, H):
    """Eigenvalues of the circulant embedding (size M = 2(N-1)) of the fGn covariance."""
    key = (N, H)
    if key not in _EIG:
        g = fgn_acov(np.arange(N), H)
        c = np.concatenate([g, g[-2:0:-1]])
        lam = sfft.rfft(c, workers=1).real  # c symmetric -> real spectrum
        if lam.min() < -1e-9 * lam.max():
            raise RuntimeError("Davies-Harte embedding not nonnegative")
        lam = np.clip(lam, 0, None)
        # full length-M spectrum from the rfft half
        M = c.size
        full = np.empty(M)
        full[: lam.size] = lam
        full[lam.size :] = lam[1 : M - lam.size + 1][::-1]
        _EIG[key] = full
    return _EIG[key]


def fgn_two(N, H, rng, batch=None):
    """Two independent exact unit-variance fGn series of length N (real and imaginary part).
    With batch=B returns arrays (2, B, N)."""
    lam = dh_eigs(N, H)
    M = lam.size
    shape = (M,) if batch is None else (batch, M)
    Z = rng.standard_normal(shape) + 1j * rng.standard_normal(shape)
    Z *= np.sqrt(lam / M)
    X = sfft.fft(Z, axis=-1, workers=1, overwrite_x=True)
    X = X[..., :N]
    return np.stack([X.real.copy(), X.imag.copy()])


def fgn_selftest(rng):
    """Check the generator against the theoretical autocovariance (short and long form)."""
    out = []
    # short: many series of length 400
    s = fgn_two(400, HURST, rng, batch=4000).reshape(-1, 400)
    for lag in (0, 1, 10, 100):
        emp = np.mean(s[:, : 400 - lag] * s[:, lag:])
        out.append(("short", lag, emp, float(fgn_acov(np.array([lag]), HURST)[0])))
    # long (the continuous model's length): semivariogram 0.5 E(x_t+k - x_t)^2 = 1 - gamma(k),
    # which one realization estimates well even though its mean wanders (H = 0.95)
    N = 325 * P
    M = sfft.next_fast_len(2 * (N - 1))
    two = fgn_two(M // 2 + 1, HURST, rng)
    for s in two:
        for lag in (1, 10, P, 10 * P):
            emp = 1 - 0.5 * np.mean((s[lag:] - s[:-lag]) ** 2)
            out.append(("long, 1 - semivariogram", lag, emp, float(fgn_acov(np.array([lag]), HURST)[0])))
    return out


# ---------------------------------------------------------------- scene
def make_surface(rng):
    d = 0.004
    ax = np.arange(-0.9, 0.9 + d / 2, d)
    w = rng.standard_normal((ax.size, ax.size))
    sm = gaussian_filter(w, sigma=(SURF_L / np.sqrt(2)) / d, mode="reflect", truncate=4.0)
    inside = np.abs(ax) <= HALF
    sd = sm[np.ix_(inside, inside)].std()
    sm = sm / sd * SURF_SD
    return RectBivariateSpline(ax, ax, sm, kx=3, ky=3)  # h(y, z)


def grid_angles():
    n = 2 * int(np.ceil(HALF_ANGLE / STEP)) + 1
    k = np.arange(n) - (n - 1) / 2
    lam = 0.0 + k * STEP  # columns (lines), time order
    phi = np.pi / 2 + k * STEP  # rows, increasing phi (downwards)
    return lam, phi


def height(spl, y, z, bump):
    h = spl.ev(y, z)
    if bump:
        h = h + BUMP_H * np.exp(-(y**2 + z**2) / (2 * BUMP_S**2))
    return h


def true_ranges(spl, lam, phi, bump):
    L, PH = np.meshgrid(lam, phi, indexing="ij")  # (lines, rows)
    dx = np.sin(PH) * np.cos(L)
    dy = np.sin(PH) * np.sin(L)
    dz = np.cos(PH)
    r = DIST / dx
    for _ in range(50):
        rn = (DIST - height(spl, r * dy, r * dz, bump)) / dx
        done = np.max(np.abs(rn - r)) < 1e-12
        r = rn
        if done:
            break
    else:
        raise RuntimeError("ray intersection did not converge")
    y, z = r * dy, r * dz
    valid = (np.abs(y) <= HALF) & (np.abs(z) <= HALF)
    return r, valid


def channel_noise(truth, n_lines, n_rows, rng, n_epochs=2):
    """Noise grids (lines, rows) for r, phi, lam, one dict per epoch (all series independent)."""
    nser = 3 * n_epochs
    if truth == "continuous":
        N = (n_lines - 1) * P + n_rows
        M = sfft.next_fast_len(2 * (N - 1), real=False)
        while M % 2:
            M = sfft.next_fast_len(M + 1)
        Nfull = M // 2 + 1
        idx = np.arange(n_lines)[:, None] * P + np.arange(n_rows)[None, :]
        fn = []
        while len(fn) < nser:  # each FFT gives two independent series
            two = fgn_two(Nfull, HURST, rng)
            fn.append(two[0][idx])
            fn.append(two[1][idx])
            del two
    else:
        nb = (n_lines + 1) // 2
        fn = []
        for _ in range(nser):
            two = fgn_two(n_rows, HURST, rng, batch=nb)
            fn.append(np.concatenate([two[0], two[1]])[:n_lines])
    out = []
    for e in range(n_epochs):
        d = {}
        for k, c in enumerate(("r", "phi", "lam")):
            wn = rng.standard_normal((n_lines, n_rows))
            d[c] = SIG[c] * (np.sqrt(R_FN) * fn[3 * e + k] + np.sqrt(1 - R_FN) * wn)
        out.append(d)
    return out


def write_ptx(path, lam, phi, r, valid, noise):
    L, PH = np.meshgrid(lam, phi, indexing="ij")
    ro = r + noise["r"]
    po = PH + noise["phi"]
    lo = L + noise["lam"]
    x = ro * np.sin(po) * np.cos(lo)
    y = ro * np.sin(po) * np.sin(lo)
    z = ro * np.cos(po)
    n_lines, n_rows = r.shape
    xs, ys, zs, vs = x.ravel(), y.ravel(), z.ravel(), valid.ravel()  # line after line, rows by phi
    lines = [
        f"{n_lines}",
        f"{n_rows}",
        "0 0 0",
        "1 0 0",
        "0 1 0",
        "0 0 1",
        "1 0 0 0",
        "0 1 0 0",
        "0 0 1 0",
        "0 0 0 1",
    ]
    body = [
        f"{a:.6f} {b:.6f} {c:.6f} 0.5" if v else "0 0 0 0"
        for a, b, c, v in zip(xs.tolist(), ys.tolist(), zs.tolist(), vs.tolist(), strict=False)
    ]
    with open(path, "w") as fh:
        fh.write("\n".join(lines + body))
        fh.write("\n")
    return int(vs.sum())


def simulate_pair(seed, truth, bump, folder):
    ss = np.random.SeedSequence([20261225, seed, 1 if bump else 0, 0 if truth == "continuous" else 1])
    s_surf, s_noise = ss.spawn(2)
    spl = make_surface(np.random.default_rng(s_surf))
    lam, phi = grid_angles()
    r1, v1 = true_ranges(spl, lam, phi, False)
    r2, v2 = true_ranges(spl, lam, phi, bump)
    n_lines, n_rows = r1.shape
    p1 = os.path.join(folder, "e1.ptx")
    p2 = os.path.join(folder, "e2.ptx")
    n1, n2 = channel_noise(truth, n_lines, n_rows, np.random.default_rng(s_noise))
    write_ptx(p1, lam, phi, r1, v1, n1)
    write_ptx(p2, lam, phi, r2, v2, n2)
    return p1, p2, dict(lam=lam, phi=phi, r=r1, valid=v1, n_lines=n_lines, n_rows=n_rows)


# ---------------------------------------------------------------- own prediction of sd(distance)
def predict_sd(d, geom, time_model, rows, radius=0.025, max_distance=0.05):
    """sd of the M3C2 distance at the core points `rows` of change.csv from the SPEC's model,
    computed here: distance = mean_2 - mean_1 of n . X over the cylinder's cells (the same cells
    in both epochs), dX = e_r u_r + r e_phi u_phi + r sin(phi) e_lam u_lam, the cells' flicker
    correlated by gamma(t_k - t_l) with t = j P + i (continuous) or gamma(i_k - i_l) within a line
    only (lines independent). Also returns the cylinder's cell count."""
    from scipy.spatial import cKDTree

    lam, phi, r, valid = geom["lam"], geom["phi"], geom["r"], geom["valid"]
    L, PH = np.meshgrid(lam, phi, indexing="ij")
    J, I = np.meshgrid(np.arange(lam.size), np.arange(phi.size), indexing="ij")
    v = valid.ravel()
    L, PH, R, J, I = L.ravel()[v], PH.ravel()[v], r.ravel()[v], J.ravel()[v], I.ravel()[v]
    ur = np.c_[np.sin(PH) * np.cos(L), np.sin(PH) * np.sin(L), np.cos(PH)]
    X = R[:, None] * ur
    uphi = R[:, None] * np.c_[np.cos(PH) * np.cos(L), np.cos(PH) * np.sin(L), -np.sin(PH)]
    ulam = (R * np.sin(PH))[:, None] * np.c_[-np.sin(L), np.cos(L), np.zeros_like(L)]
    tree = cKDTree(X[:, 1:])
    out_sd, out_n = [], []
    for k in rows:
        c = np.array([d["x"][k], d["y"][k], d["z"][k]])
        n = np.array([d["nx"][k], d["ny"][k], d["nz"][k]])
        cand = np.array(tree.query_ball_point(c[1:], radius * 1.2 + 0.01))
        w = X[cand] - c
        along = w @ n
        perp = np.linalg.norm(w - along[:, None] * n, axis=1)
        sel = cand[(perp <= radius) & (np.abs(along) <= max_distance)]
        m = sel.size
        if time_model == "continuous":
            t = J[sel] * P + I[sel]
            G = fgn_acov(np.abs(t[:, None] - t[None, :]).ravel(), HURST).reshape(m, m)
        else:
            G = fgn_acov(np.abs(I[sel][:, None] - I[sel][None, :]).ravel(), HURST).reshape(m, m)
            G *= J[sel][:, None] == J[sel][None, :]
        var = 0.0
        for ch, U in (("r", ur), ("phi", uphi), ("lam", ulam)):
            a = U[sel] @ n
            var += SIG[ch] ** 2 * ((1 - R_FN) * a @ a + R_FN * a @ G @ a) / m**2
        out_sd.append(np.sqrt(2 * var))
        out_n.append(m)
    return np.array(out_sd), np.array(out_n)


# ---------------------------------------------------------------- run tlsnoise change
def run_change(p1, p2, model, out):
    cmd = [
        TLSNOISE,
        "change",
        p1,
        p2,
        "--sigma-range",
        "0.3",
        "--sigma-angle",
        "2.06",
        "--fn-share",
        "0.6",
        "--hurst",
        "0.95",
        "--time-model",
        model,
        "--preset",
        "SH",
        "--fdr",
        "none",  # each core point at alpha: the per-point rate (the default is BH)
        "--out",
        out,
        "--force",
    ]
    t0 = time.time()
    pr = subprocess.run(cmd, capture_output=True, text=True)
    dt = time.time() - t0
    if pr.returncode not in (0, 1):
        raise RuntimeError(f"tlsnoise change failed rc={pr.returncode}\n{pr.stdout}\n{pr.stderr}")
    csv = os.path.join(out, "change.csv")
    if not os.path.exists(csv):
        raise RuntimeError(
            f"tlsnoise change exited {pr.returncode} but wrote no {csv}\n{pr.stdout}\n{pr.stderr}"
        )
    data = np.genfromtxt(csv, delimiter=",", names=True)
    return pr.returncode, dt, data, pr.stdout, pr.stderr


def tested_mask(d):
    return np.isfinite(d["distance_m"]) & np.isfinite(d["sd_m"]) & np.isfinite(d["p"])


def far_apart(d, m, cell=0.1):
    """One core point per 0.1 m x 0.1 m cell of (y, z) (cylinders of radius 2.5 cm disjoint)."""
    idx = np.flatnonzero(m)
    y, z = d["y"][idx], d["z"][idx]
    cy = np.floor((y + HALF) / cell).astype(int)
    cz = np.floor((z + HALF) / cell).astype(int)
    chosen = {}
    for k, a, b in zip(idx, cy, cz, strict=False):
        cyc = -HALF + (a + 0.5) * cell
        czc = -HALF + (b + 0.5) * cell
        dd = (d["y"][k] - cyc) ** 2 + (d["z"][k] - czc) ** 2
        if (a, b) not in chosen or dd < chosen[(a, b)][1]:
            chosen[(a, b)] = (k, dd)
    return np.array(sorted(v[0] for v in chosen.values()))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=4, help="unmoved pairs per truth (default 4)")
    ap.add_argument("--bump-seeds", type=int, default=2, help="bump pairs per truth (default 2)")
    ap.add_argument("--keep", default=None, help="keep the PTX files and outputs in this folder")
    a = ap.parse_args()
    t_start = time.time()
    work = a.keep or tempfile.mkdtemp(prefix="chg_indep_")
    os.makedirs(work, exist_ok=True)
    print(f"# independent check of tlsnoise change; work folder {work}")
    ver = subprocess.run([TLSNOISE, "--version"], capture_output=True, text=True).stdout.strip()
    print(f"# CLI under test: {TLSNOISE} ({ver})")
    print(f'# step {STEP:.6e} rad, P {P}, sigma r 0.3 mm, phi/lam 2.06", R {R_FN}, H {HURST}')
    rng = np.random.default_rng(1)
    for kind, lag, emp, th in fgn_selftest(rng):
        print(f"# fGn self-test ({kind}) lag {lag}: empirical {emp:.4f} theory {th:.4f}")

    truths = ("lines_independent", "continuous")
    other = {"lines_independent": "continuous", "continuous": "lines_independent"}
    unmoved = {}  # (truth, model) -> list of per-seed dicts
    bumps = {}
    notes = []
    for truth in truths:
        for seed in range(a.seeds):
            f = os.path.join(work, f"u_{truth}_{seed}")
            os.makedirs(f, exist_ok=True)
            t0 = time.time()
            p1, p2, info = simulate_pair(seed, truth, False, f)
            tsim = time.time() - t0
            for model in (truth, other[truth]):
                rc, dt, d, _so, _se = run_change(p1, p2, model, os.path.join(f, f"out_{model}"))
                m = tested_mask(d)
                sig = d["significant"][m] == 1
                dist = d["distance_m"][m]
                far = far_apart(d, m)
                rec = dict(
                    seed=seed,
                    rc=rc,
                    dt=dt,
                    tsim=tsim,
                    n=int(m.sum()),
                    ntot=len(d),
                    flag=sig.mean(),
                    rc_consistent=(rc == 1) == bool(sig.any()),
                    b_m3c2=np.mean(np.abs(dist) > d["lod_m3c2_m"][m]),
                    b_ind=np.mean(np.abs(dist) > d["lod_independent_m"][m]),
                    b_lod=np.mean(np.abs(dist) > d["lod_m"][m]),
                    dist=dist,
                    sd=d["sd_m"][m],
                    lod=d["lod_m"][m],
                    lod_m3c2=d["lod_m3c2_m"][m],
                    lod_ind=d["lod_independent_m"][m],
                    far_d=d["distance_m"][far],
                    far_sd=d["sd_m"][far],
                    yz=np.c_[d["y"][m], d["z"][m]],
                    info=info,
                    p=d["p"][m],
                )
                if seed < 2:
                    pick = np.flatnonzero(m)[:: max(1, int(m.sum()) // 150)]
                    sdp, npred = predict_sd(d, info, model, pick)
                    rec["pred"] = (d["sd_m"][pick], sdp, npred, d["n1"][pick], d["n2"][pick])
                unmoved.setdefault((truth, model), []).append(rec)
                print(
                    f"  unmoved truth={truth:17s} model={model:17s} seed {seed}: rc {rc} "
                    f"tested {rec['n']}/{rec['ntot']} flagged {100 * rec['flag']:.1f}% "
                    f"mean d {1e3 * dist.mean():+.4f} mm, median sd {1e3 * np.median(rec['sd']):.4f} mm "
                    f"(sim {tsim:.1f}s, change {dt:.1f}s)",
                    flush=True,
                )
                if not rec["rc_consistent"]:
                    notes.append(f"exit code {rc} inconsistent with flags in {f}/out_{model}")
            if not a.keep:
                for fn in ("e1.ptx", "e2.ptx"):
                    os.remove(os.path.join(f, fn))
        for seed in range(a.bump_seeds):
            f = os.path.join(work, f"b_{truth}_{seed}")
            os.makedirs(f, exist_ok=True)
            t0 = time.time()
            p1, p2, info = simulate_pair(100 + seed, truth, True, f)
            tsim = time.time() - t0
            rc, dt, d, _so, _se = run_change(p1, p2, truth, os.path.join(f, f"out_{truth}"))
            m = tested_mask(d)
            rho = np.hypot(d["y"], d["z"])
            near = m & (rho <= 0.05)
            farb = m & (rho > 0.30)
            kc = np.flatnonzero(m)[np.argmin(rho[m])]
            lamg, phig = np.meshgrid(info["lam"], info["phi"], indexing="ij")
            yt = info["r"] * np.sin(phig) * np.sin(lamg)
            zt = info["r"] * np.cos(phig)
            incyl = info["valid"] & (np.hypot(yt - d["y"][kc], zt - d["z"][kc]) <= 0.025)
            d_expect = np.mean(BUMP_H * np.exp(-(yt[incyl] ** 2 + zt[incyl] ** 2) / (2 * BUMP_S**2)))
            rec = dict(
                seed=seed,
                rc=rc,
                dt=dt,
                n_near=int(near.sum()),
                n_far=int(farb.sum()),
                flag_near=np.mean(d["significant"][near] == 1),
                flag_far=np.mean(d["significant"][farb] == 1),
                d_centre=d["distance_m"][kc],
                rho_centre=rho[kc],
                sd_centre=d["sd_m"][kc],
                lod_centre=d["lod_m"][kc],
                nx_centre=d["nx"][kc],
                d_near_mean=np.mean(d["distance_m"][near]),
                d_expect=d_expect,
            )
            bumps.setdefault(truth, []).append(rec)
            print(
                f"  bump    truth={truth:17s} seed {seed}: rc {rc} flagged <=5cm "
                f"{100 * rec['flag_near']:.1f}% of {rec['n_near']}, >30cm {100 * rec['flag_far']:.1f}% "
                f"of {rec['n_far']}, d(centre) {1e3 * rec['d_centre']:+.4f} mm (nx {rec['nx_centre']:+.3f}) "
                f"change {dt:.1f}s",
                flush=True,
            )
            if not a.keep:
                for fn in ("e1.ptx", "e2.ptx"):
                    os.remove(os.path.join(f, fn))

    # ---------------------------------------------------------------- table
    print()
    print(
        "UNMOVED PAIRS (truth: no change; model given = truth or mismatched). Shares over all tested core points of all seeds."
    )
    hdr = (
        f"{'truth':17s} {'model':17s} {'seeds':>5s} {'tested':>7s} {'flag%':>6s} {'flag% per seed':>24s} "
        f"{'>lod%':>6s} {'>m3c2%':>7s} {'>indep%':>8s} {'RMS d':>8s} {'RMS far':>8s} {'SDwithin':>8s} "
        f"{'med sd':>8s} {'RMS z':>6s} {'med lod':>8s} {'m3c2':>8s} {'indep':>8s}"
    )
    print(hdr)
    for (truth, model), recs in unmoved.items():
        n = sum(r["n"] for r in recs)
        dist = np.concatenate([r["dist"] for r in recs])
        sd = np.concatenate([r["sd"] for r in recs])
        fl = np.sum([r["flag"] * r["n"] for r in recs]) / n
        bm = np.sum([r["b_m3c2"] * r["n"] for r in recs]) / n
        bi = np.sum([r["b_ind"] * r["n"] for r in recs]) / n
        bl = np.sum([r["b_lod"] * r["n"] for r in recs]) / n
        far_d = np.concatenate([r["far_d"] for r in recs])
        within = np.sqrt(np.mean(np.concatenate([r["far_d"] - r["far_d"].mean() for r in recs]) ** 2))
        per = ",".join(f"{100 * r['flag']:.0f}" for r in recs)
        print(
            f"{truth:17s} {model:17s} {len(recs):5d} {n:7d} {100 * fl:6.2f} {per:>24s} {100 * bl:6.2f} "
            f"{100 * bm:7.2f} {100 * bi:8.2f} {1e3 * np.sqrt(np.mean(dist**2)):8.4f} "
            f"{1e3 * np.sqrt(np.mean(far_d**2)):8.4f} {1e3 * within:8.4f} {1e3 * np.median(sd):8.4f} "
            f"{np.sqrt(np.mean((dist / sd) ** 2)):6.3f} "
            f"{1e3 * np.median(np.concatenate([r['lod'] for r in recs])):8.4f} "
            f"{1e3 * np.median(np.concatenate([r['lod_m3c2'] for r in recs])):8.4f} "
            f"{1e3 * np.median(np.concatenate([r['lod_ind'] for r in recs])):8.4f}"
        )
    print(
        "  (lengths in mm; RMS d: about the true 0 over all tested core points and seeds; RMS far: same over"
        " one core point per 0.1 m cell; SDwithin: SD about each pair's own mean of those far-apart points;"
        " med sd: median model sd_m; RMS z = RMS(distance/sd_m), 1 if the model sd is right; >lod% etc.:"
        " share with |d| above lod_m, lod_m3c2_m, lod_independent_m)"
    )
    # across-seed SD per core point (same core-point grid in all seeds)
    print()
    print(
        "Across-seed RMS of the distance per core point (core points within 3 mm of one of seed 0 in all seeds), vs median sd_m:"
    )
    for (truth, model), recs in unmoved.items():
        if len(recs) < 2:
            continue
        from scipy.spatial import cKDTree

        ref = recs[0]["yz"]
        cols = []
        for r in recs:
            dd, ii = cKDTree(r["yz"]).query(ref)
            cols.append((dd <= 0.003, ii))
        ok = np.all([c[0] for c in cols], axis=0)
        common = np.flatnonzero(ok)
        maps = [(r["dist"][c[1]], r["sd"][c[1]]) for r, c in zip(recs, cols, strict=False)]
        D = np.array([mp[0][common] for mp in maps])
        S = np.array([mp[1][common] for mp in maps])
        print(
            f"  {truth:17s} model {model:17s}: {len(common)} common core points, "
            f"sqrt(mean over points of mean over seeds d^2) = {1e3 * np.sqrt(np.mean(D**2)):.4f} mm, "
            f"median sd_m {1e3 * np.median(S):.4f} mm, mean of pair means {1e3 * D.mean():+.4f} mm, "
            f"SD of pair means {1e3 * D.mean(axis=1).std(ddof=1):.4f} mm"
        )
    print()
    print(
        "Own prediction of sd(distance) from the SPEC model (this script's covariance, same cylinder cells),"
        " vs tlsnoise's sd_m, ~150 core points of each of seeds 0 and 1:"
    )
    for (truth, model), recs in unmoved.items():
        pr = [r["pred"] for r in recs if "pred" in r]
        if not pr:
            continue
        sdm = np.concatenate([p[0] for p in pr])
        sdp = np.concatenate([p[1] for p in pr])
        npred = np.concatenate([p[2] for p in pr])
        n1 = np.concatenate([p[3] for p in pr])
        q = sdm / sdp
        print(
            f"  truth {truth:17s} model {model:17s}: median own sd {1e3 * np.median(sdp):.4f} mm, median sd_m "
            f"{1e3 * np.median(sdm):.4f} mm, sd_m/own: median {np.median(q):.4f}, 5-95% {np.percentile(q, 5):.4f}"
            f"-{np.percentile(q, 95):.4f}; own cylinder count - n1: median {np.median(npred - n1):+.0f},"
            f" max |.| {np.max(np.abs(npred - n1)):.0f}"
        )
    print()
    print("BUMP PAIRS (1 mm towards the scanner, sd radius 80 mm, at the centre; model = truth)")
    print(
        f"{'truth':17s} {'seed':>4s} {'rc':>3s} {'n<=5cm':>6s} {'flag%<=5cm':>10s} {'n>30cm':>6s} "
        f"{'flag%>30cm':>10s} {'d(centre)':>10s} {'expected':>9s} {'rho':>6s} {'sd':>7s} {'lod':>7s} {'mean d<=5cm':>11s}"
    )
    for truth, recs in bumps.items():
        for r in recs:
            print(
                f"{truth:17s} {r['seed']:4d} {r['rc']:3d} {r['n_near']:6d} {100 * r['flag_near']:10.1f} "
                f"{r['n_far']:6d} {100 * r['flag_far']:10.2f} {1e3 * r['d_centre']:+10.4f} {1e3 * r['d_expect']:+9.4f} "
                f"{1e3 * r['rho_centre']:6.1f} {1e3 * r['sd_centre']:7.4f} {1e3 * r['lod_centre']:7.4f} "
                f"{1e3 * r['d_near_mean']:+11.4f}"
            )
    print(
        "  (d, sd, lod in mm; expected: the mean bump height over that core point's 2.5 cm cylinder, noise-free;"
        " rho = distance of the nearest core point from the centre in mm)"
    )
    times = [r["dt"] for v in unmoved.values() for r in v] + [r["dt"] for v in bumps.values() for r in v]
    print()
    print(
        f"tlsnoise change runs: {len(times)}, {sum(times):.0f} s wall in total; whole check {time.time() - t_start:.0f} s wall"
    )
    for n in notes:
        print("NOTE:", n)
    if not a.keep:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
