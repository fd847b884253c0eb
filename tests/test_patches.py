"""Planar patches on the scan grid (tlsnoise.extraction.patches): a synthetic room with a pillar."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tlsnoise.errors import TlsnoiseError
from tlsnoise.extraction.patches import PatchOptions, find_patches
from tlsnoise.geometry.polar import polar_to_cartesian
from tlsnoise.scan import Scan, ScanMeta


def room(step_deg: float = 0.2, seed: int = 0, sigma_r: float = 0.3e-3) -> Scan:
    """A scanner 1.5 m above a floor, a front wall at x = 4 m, a side wall at y = 3 m and a pillar
    (a vertical cylinder of radius 0.3 m at (2.5, -0.8)) in front of the front wall."""
    lam = np.radians(np.arange(-40.0, 60.0, step_deg))
    phi = np.radians(np.arange(60.0, 130.0, step_deg))
    L, P = np.meshgrid(lam, phi, indexing="ij")
    u = polar_to_cartesian(1.0, P, L)
    t = np.full(L.shape, np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        for tt in (-1.5 / u[..., 2], 4.0 / u[..., 0], 3.0 / u[..., 1]):
            t = np.where((tt > 0) & (tt < t), tt, t)
        # the pillar: |(t u_xy) - c| = R
        cx, cy, R = 2.5, -0.8, 0.3
        a = u[..., 0] ** 2 + u[..., 1] ** 2
        b = -2 * (u[..., 0] * cx + u[..., 1] * cy)
        c = cx * cx + cy * cy - R * R
        disc = b * b - 4 * a * c
        tc = (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a)
        t = np.where((disc > 0) & (tc > 0) & (tc < t), tc, t)
    valid = np.isfinite(t) & (t < 50)
    rng = np.random.default_rng(seed)
    r = np.where(valid, t, 1.0) + sigma_r * rng.standard_normal(t.shape)
    xyz = polar_to_cartesian(r, P, L)
    xyz[~valid] = 0.0
    return Scan(xyz, valid, np.full(valid.shape, 0.5), None, ScanMeta(source="room", format="simulated"))


@pytest.fixture(scope="module")
def found():
    return find_patches(room())


def _match(patches, normal, d):
    return [p for p in patches if float(p.normal @ normal) > 0.999 and abs(p.d - d) < 0.01]


def test_the_room_planes_are_found_and_the_pillar_is_not(found):
    pats = found.patches
    floor = _match(pats, np.array([0.0, 0.0, -1.0]), 1.5)
    front = _match(pats, np.array([1.0, 0.0, 0.0]), 4.0)
    side = _match(pats, np.array([0.0, 1.0, 0.0]), 3.0)
    assert len(floor) == 1 and len(front) == 1 and len(side) == 1, [p.to_dict() for p in pats]
    # the front wall is seen in two parts beside the pillar: merged into one patch
    assert front[0].merged_from >= 2
    # nothing else: no patch on the pillar (a curved surface, smooth locally)
    assert len(pats) == 3
    assert any("curved" in r["reason"] or "strip" in r["reason"] for r in found.rejected)
    for p in pats:
        assert p.rms_m < 1e-3 and p.n_lines >= 10
        # the rms about its plane is the noise across the surface (0.3 mm in range, times cos)
        assert p.rms_m < 3 * p.local_rms_m


def test_patch_statistics(found):
    floor = _match(found.patches, np.array([0.0, 0.0, -1.0]), 1.5)[0]
    d = floor.to_dict()
    assert d["incidence_deg"][0] > 30 and d["incidence_deg"][1] < 90
    assert d["range_m"][0] >= 1.5 and d["n_points"] == floor.cols.size


def test_a_large_grid_searched_on_every_other_cell_finds_the_same_planes(found):
    """Above ``max_cells`` the grid is searched on every k-th cell and the patches are given their
    full-grid cells back: the same planes as the full search, nearly the same cells."""
    scan = room()
    coarse = find_patches(scan, PatchOptions(max_cells=scan.valid.size // 3))  # k = 2
    assert all(r.get("searched_every") == 2 for r in coarse.rejected)
    assert len(coarse.patches) == len(found.patches) == 3
    for p in found.patches:
        (q,) = _match(coarse.patches, p.normal, p.d)
        assert float(p.normal @ q.normal) > np.cos(np.radians(0.05))
        assert abs(p.d - q.d) < 2e-4
        # every cell a full-grid cell, valid and near the plane (within 4 rms of the plane found on
        # the coarse cells, refitted to the full ones: 5 rms of the refit); the rims may differ
        assert scan.valid[q.cols, q.rows].all()
        assert np.abs(scan.xyz[q.cols, q.rows] @ q.normal - q.d).max() <= 5 * q.rms_m
        shared = np.intersect1d(p.cols * 10_000 + p.rows, q.cols * 10_000 + q.rows).size
        assert shared >= 0.97 * p.n_points and q.n_points <= 1.03 * p.n_points
        assert abs(q.rms_m - p.rms_m) < 0.1 * p.rms_m
    # the full-grid cells given on local processes: the same patches
    from tlsnoise.pipeline.targets import _map_jobs

    par = find_patches(scan, PatchOptions(max_cells=scan.valid.size // 3), _map_jobs)
    assert [p.to_dict() for p in par.patches] == [p.to_dict() for p in coarse.patches]


def test_cells_grown_in_across_an_edge_are_trimmed():
    """A plane with a few cells of another surface attached (as where two surfaces meet) keeps its
    plane: the far cells are not the patch's, and the rms about the plane is the plane's."""
    from tlsnoise.extraction.patches import _candidate

    rng = np.random.default_rng(3)
    cc, rr = (a.ravel() for a in np.meshgrid(np.arange(200), np.arange(100), indexing="ij"))
    xyz = np.zeros((200, 100, 3))
    xyz[..., 0] = 5.0 + 0.2e-3 * rng.standard_normal((200, 100))
    xyz[..., 1] = np.linspace(-1, 1, 200)[:, None]
    xyz[..., 2] = np.linspace(-0.5, 0.5, 100)[None, :]
    xyz[:3, :10, 0] += 0.01  # 30 cells 10 mm off the plane
    scan = Scan(xyz, np.ones((200, 100), bool), np.full((200, 100), 0.5), None, ScanMeta(source="t"))
    rms = np.full((200, 100), 0.2e-3)
    rejected: list = []
    p = _candidate(scan, cc, rr, rms, PatchOptions(), rejected)
    assert p is not None and not rejected
    assert p.n_points == 20_000 - 30
    assert abs(p.rms_m - 0.2e-3) < 0.02e-3


def test_bad_options_name_the_field():
    with pytest.raises(TlsnoiseError) as e:
        PatchOptions(window=4)
    assert e.value.field == "window"
    with pytest.raises(TlsnoiseError) as e:
        PatchOptions(max_angle_deg=-1.0)
    assert e.value.field == "max_angle_deg"


def test_analyze_scene_uses_the_patches_and_writes_targets_toml(tmp_path):
    """``analyze --scene`` on the room: its three planes become the targets of one source model, the
    pillar is not among them, and targets.toml re-runs as --targets with the same targets."""
    from tlsnoise.cli.main import main
    from tlsnoise.io.ptx import write_ptx
    from tlsnoise.pipeline.targets import read_targets

    scan = room(step_deg=0.25)
    write_ptx(tmp_path / "room.ptx", scan)
    out = tmp_path / "out"
    args = ["analyze", str(tmp_path / "room.ptx"), "--scene", "--f-laser", "273438", "--min-length", "64"]
    assert main([*args, "--out", str(out), "--quiet"]) == 0
    d = json.loads((out / "result.json").read_text())
    chosen = [p for p in d["scene"]["patches"] if p["chosen"]]
    assert len(chosen) == 3 and len(d["sources"]["sources"]) == 3
    assert sorted(p["order"] for p in chosen) == [1, 2, 3] and all(p["information_gain"] > 0 for p in chosen)
    assert d["scene"]["crb_relative_se"]["r"] < 0.3  # the room's walls identify the range noise
    # the report shows the scan with its patches numbered
    assert (out / "figures" / "scene.png").stat().st_size > 10_000
    assert "id='fig-scene'" in (out / "report.html").read_text()
    assert any("curved" in p.get("reason", "") for p in d["scene"]["patches"] if not p["chosen"])
    specs = read_targets(out / "targets.toml")
    assert len(specs) == 3 and all(s.region.plane is not None for s in specs)
    assert {t["name"] for t in d["targets"]} == {s.name for s in specs}
    # re-run as --targets (the PTX file streamed, not the scan --scene held): the same numbers
    again = tmp_path / "again"
    rerun = ["analyze", "--targets", str(out / "targets.toml"), "--f-laser", "273438", "--min-length", "64"]
    assert main([*rerun, "--out", str(again), "--no-report", "--quiet"]) == 0
    d2 = json.loads((again / "result.json").read_text())
    for c in ("r", "phi", "lam"):
        a, b = d["sources"]["sources"][c], d2["sources"]["sources"][c]
        assert a["sigma"] == pytest.approx(b["sigma"], rel=1e-9), c
    assert [t["plane"]["n_points"] for t in d["targets"]] == [t["plane"]["n_points"] for t in d2["targets"]]
    # --scene finds its targets itself
    assert main([*args, "--cols", "0:10", "--out", str(tmp_path / "x")]) == 2


def test_a_bad_plane_in_a_targets_file_names_its_field(tmp_path):
    from tlsnoise.pipeline.targets import read_targets

    (tmp_path / "s.ptx").write_text("")
    f = tmp_path / "t.toml"
    for bad in ('"0,0,2,1.5,0.004"', '"0,0,1,1.5"', '"0,0,1,1.5,-1"', '"a,b,c,d,e"'):
        f.write_text(f'[[target]]\nscan = "s.ptx"\nplane = {bad}\n')
        with pytest.raises(TlsnoiseError) as e:
            read_targets(f)
        assert e.value.field == "target[1].plane" and "NX,NY,NZ,D,TOL" in str(e.value)
    f.write_text('[[target]]\nscan = "s.ptx"\nexclude = "0,0,1,1.5,0.004"\n')
    with pytest.raises(TlsnoiseError) as e:
        read_targets(f)
    assert e.value.field == "target[1].exclude"


def test_simulate_scene_writes_a_room_whose_planes_the_finder_sees(tmp_path):
    """``simulate --scene room``: a scan with the room's planes at their places, distinct noise per
    source; the patch finder sees the front wall and the floor and rejects the pillar."""
    from tlsnoise.cli.main import main
    from tlsnoise.io import read_scan

    out = tmp_path / "room"
    args = ["simulate", "--scene", "room", "--window=-22:8,85:112", "--preset", "H", "--out", str(out)]
    assert main([*args, "--sigma-range", "0.4", "--seed", "2"]) == 0
    truth = json.loads((tmp_path / "room.truth.json").read_text())
    assert truth["scenario"]["scene"] == "room" and truth["scenario"]["noise"]["r"]["sigma"] == pytest.approx(
        4e-4
    )
    found = find_patches(read_scan(str(out) + ".ptx"))
    assert _match(found.patches, np.array([1.0, 0.0, 0.0]), 4.0)
    assert _match(found.patches, np.array([0.0, 0.0, -1.0]), 1.5)
    assert any("curved" in r["reason"] for r in found.rejected)
    assert main([*args[:3], "--window", "10:-10,85:112", "--out", str(tmp_path / "x")]) == 2


def test_preview_scene_draws_the_patches(tmp_path, capsys):
    from tlsnoise.cli.main import main
    from tlsnoise.io.ptx import write_ptx

    write_ptx(tmp_path / "room.ptx", room(step_deg=0.25))
    out = tmp_path / "p.png"
    assert main(["preview", str(tmp_path / "room.ptx"), "--scene", "--out", str(out), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert out.stat().st_size > 10_000 and out.read_bytes()[:4] == b"\x89PNG"
    assert len(doc["candidates"]) == 3 and any("curved" in r["reason"] for r in doc["rejected"])
    assert all(c["flags"].startswith("analyze --scene") for c in doc["candidates"])
    # what each would identify and which analyze --scene would use (the same choice)
    assert all(set(c["identifies_alone"]) == {"r", "phi", "lam"} for c in doc["candidates"])
    assert [c["order"] for c in doc["candidates"] if c["chosen"]] and set(doc["crb_relative_se"]) == {
        "r",
        "phi",
        "lam",
    }
    assert (
        main(
            [
                "preview",
                str(tmp_path / "room.ptx"),
                "--scene",
                "--out",
                str(out),
                "--force",
                "--max-patches",
                "1",
                "--json",
            ]
        )
        == 0
    )
    one = json.loads(capsys.readouterr().out)
    assert sum(c["chosen"] for c in one["candidates"]) == 1
    assert any("max-patches 1" in (c["reason"] or "") for c in one["candidates"] if not c["chosen"])


ASSUMED = {"r": 0.3e-3, "phi": 1e-5, "lam": 1e-5}


def test_the_choice_by_information_agrees_with_the_cramer_rao_bound_of_plan(found):
    """The patches' informations add (lines independent) and a patch's, computed on every g-th line,
    scales with the share kept: the chosen set's relative SEs equal the bound source_information
    (plan's machinery) gives for all the chosen patches' points at once, to 2 %."""
    from tlsnoise.noise.sources import combine
    from tlsnoise.noise.sources.choice import choose_patches, patch_data
    from tlsnoise.noise.sources.exact import source_information

    scan = room()
    pats = found.patches
    ch = choose_patches([(scan, p) for p in pats], ASSUMED, 3)
    assert sorted(ch.chosen) == [0, 1, 2] and all(ch.gain[i] > 0 for i in ch.chosen)
    data = combine([patch_data(scan, pats[i], max_points=10**9)[0] for i in ch.chosen])
    vals = {s: {"sigma": v, "R": 0.5, "H": 0.9} for s, v in ASSUMED.items()}
    ref = source_information(data, vals)["sources"]
    for s, v in ASSUMED.items():
        assert ch.se[s] == pytest.approx(ref[s]["se"]["sigma"] / v, rel=0.02), s  # measured 0.2 %


def test_the_first_patch_chosen_is_the_one_that_alone_lowers_the_sigmas_se_most(found):
    """Greedy: the first choice is the single patch of smallest J (sum of log relative SEs), the
    order stops at max_patches, and a patch left out says why."""
    import math

    from tlsnoise.noise.sources.choice import _relative_se, choose_patches, patch_data, patch_information
    from tlsnoise.noise.sources.spectral import plausible_widths

    scan = room()
    pats = found.patches
    J = []
    for p in pats:
        data, share = patch_data(scan, p)
        F = patch_information(data, ASSUMED, share)
        se = _relative_se(F, ASSUMED, plausible_widths(data, ASSUMED["r"] ** 2))
        J.append(sum(math.log(v) for v in se.values()))
    ch = choose_patches([(scan, p) for p in pats], ASSUMED, 2)
    assert ch.chosen[0] == int(np.argmin(J)) and len(ch.chosen) == 2
    left = next(i for i in range(len(pats)) if i not in ch.chosen)
    assert "max-patches 2" in ch.reasons[left]
    with pytest.raises(TlsnoiseError) as e:
        choose_patches([(scan, p) for p in pats], ASSUMED, 0)
    assert e.value.field == "max_patches"


def _curvature_radius(P: np.ndarray) -> float:
    """The smallest radius of curvature of a quadratic surface fitted to the points ``P`` in their
    own plane's coordinates (a cylinder of radius R: about R across its axis)."""
    Q = P - P.mean(axis=0)
    u = np.linalg.svd(Q, full_matrices=False)[2]
    a, b, h = Q @ u[0], Q @ u[1], Q @ u[2]
    A = np.stack([np.ones_like(a), a, b, a * a, a * b, b * b], axis=1)
    c = np.linalg.lstsq(A, h, rcond=None)[0]
    K = np.array([[2 * c[3], c[4]], [c[4], 2 * c[5]]])
    return float(1.0 / np.max(np.abs(np.linalg.eigvalsh(K))))


def test_the_real_pump_scan_with_scene_uses_no_cylinder_stripe(tmp_path):
    """The pump scan (tests/data/e57, written by other software): analyze --scene runs, writes a
    targets.toml that reads back, and every patch it uses is flat by an independent measure - a
    quadratic surface fitted to its cells bends with a radius above 2 m (measured 5-126 m; the pump's
    pipes and casings: 0.07-0.5 m, a pipe's cells give 0.07 m)."""
    from tlsnoise.cli.main import main
    from tlsnoise.io import read_scan
    from tlsnoise.pipeline.targets import read_targets

    e57 = str(Path(__file__).parent / "data" / "e57" / "pumpAVisualReferenceImage.e57")
    scan = read_scan(e57, 0)
    pats = find_patches(scan).patches
    pipe = scan.valid[200:240, 700:900]
    cc, rr = np.nonzero(pipe)
    assert _curvature_radius(scan.xyz[cc + 200, rr + 700]) < 0.5  # the measure sees a pipe
    out = tmp_path / "out"
    assert main(["analyze", e57, "--scene", "--out", str(out), "--no-report", "--quiet"]) == 0
    d = json.loads((out / "result.json").read_text())
    used = [p["patch"] for p in d["scene"]["patches"] if p.get("chosen")]
    assert used and len(read_targets(out / "targets.toml")) == len(used)
    for k in used:
        p = pats[k - 1]
        assert _curvature_radius(scan.xyz[p.cols, p.rows]) > 2.0, k
    # and the curved candidates are named with their reason
    assert any("curved" in p.get("reason", "") for p in d["scene"]["patches"] if not p["chosen"])


def test_the_closed_form_eigenpair_equals_eigh():
    """local_planes' smallest eigenvalue and its eigenvector in closed form against numpy's eigh, on
    random, nearly planar (eigenvalues 1e-7 against 1e-4) and degenerate (isotropic, line-like)
    covariances: eigenvalues to 1e-12 of the largest, vectors to 1e-9 (up to sign)."""
    from tlsnoise.extraction.patches import smallest_eigenpair

    rng = np.random.default_rng(3)
    A = rng.standard_normal((5000, 3, 3))
    U = np.linalg.qr(rng.standard_normal((5000, 3, 3)))[0]
    D = np.zeros((5000, 3, 3))
    D[:, 0, 0] = 1e-7
    D[:, 1, 1], D[:, 2, 2] = rng.uniform(1e-4, 1e-3, (2, 5000))
    line = np.zeros((3, 3, 3))
    line[:, 0, 0] = 1.0  # one direction only: the two smallest eigenvalues equal (0)
    mats = np.concatenate(
        [A @ A.transpose(0, 2, 1), U @ D @ U.transpose(0, 2, 1), np.eye(3)[None] * [[[1.0]]], line]
    )
    lam, tr, vec = smallest_eigenpair(mats)
    ev, v = np.linalg.eigh(mats)
    np.testing.assert_allclose(lam, np.clip(ev[:, 0], 0, None), atol=1e-12 * float(ev[:, -1].max()), rtol=0)
    np.testing.assert_allclose(tr, ev.sum(axis=1), rtol=1e-12)
    simple = (ev[:, 1] - ev[:, 0]) > 1e-6 * (ev[:, -1] - ev[:, 0] + 1e-300)
    assert simple.sum() >= 10_000 - 10
    np.testing.assert_allclose(np.abs(np.sum(vec * v[:, :, 0], axis=1))[simple], 1.0, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(vec, axis=1), 1.0, atol=1e-12)
