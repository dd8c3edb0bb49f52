# SPDX-License-Identifier: GPL-3.0-or-later
"""The extractor end to end on small synthetic clouds (a few seconds each), its input
checks, cancellation and progress, and the `python -m slice_rig skeleton` command."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import slice_rig.core
from slice_rig.core.errors import Cancelled, SliceRigError
from slice_rig.core.neighbours import run_positions
from slice_rig.core.pointio import write_ply
from slice_rig.core.samples import make_sample
from slice_rig.core.skeleton import extract_skeleton

N_POINTS = 10_000


def _parts(n_nodes: int, edges: np.ndarray) -> int:
    """Connected components (small graphs: a plain union-find is fine)."""
    parent = list(range(n_nodes))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for a, b in np.asarray(edges).reshape(-1, 2).tolist():
        parent[root(a)] = root(b)
    return len({root(i) for i in range(n_nodes)})


def _length(nodes: np.ndarray, edges: np.ndarray) -> float:
    return float(np.linalg.norm(nodes[edges[:, 0]] - nodes[edges[:, 1]], axis=1).sum())


# ------------------------------------------------------------------------------ shapes


@pytest.fixture(scope="module")
def tube():
    sample = make_sample("tube", "clean", N_POINTS, seed=1)
    calls: list[tuple[float, str]] = []
    skeleton = extract_skeleton(sample.points, sample.normals, progress=lambda f, m: calls.append((f, m)))
    return sample, skeleton, calls


@pytest.fixture(scope="module")
def y_branch():
    sample = make_sample("y_branch", "clean", N_POINTS, seed=1)
    return sample, extract_skeleton(sample.points, None)


# Two parallel legs under a torso, like the hind half of an animal: torso along x (radius
# 0.11, z = 0.55), legs along z (radius 0.04) with axes 0.13 apart, so 1.25 leg radii of
# air between them. A horizontal slab through one leg cuts the other one too.
_TORSO_R, _TORSO_Z, _TORSO_X = 0.11, 0.55, 0.3
_LEG_R, _LEG_X, _LEG_Y = 0.04, -0.15, 0.065


def _two_legs(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """n points uniform by area on the union's surface, and each point's leg (0, 1; -1
    for the torso and the junction: points within two leg radii of the torso's wall,
    where the slices of the torso take in the tops of the legs hanging from it)."""
    rng = np.random.default_rng(seed)
    parts = {  # name: area
        "torso": 2 * np.pi * _TORSO_R * 2 * _TORSO_X,
        "torso_caps": 2 * np.pi * _TORSO_R**2,
        "legs": 2 * 2 * np.pi * _LEG_R * _TORSO_Z,
        "feet": 2 * np.pi * _LEG_R**2,
    }
    total = sum(parts.values())
    pts, leg = [], []
    have = 0
    while have < n:
        m = 2 * (n - have) + 100
        counts = rng.multinomial(m, [a / total for a in parts.values()])
        # torso wall
        k = counts[0]
        phi = rng.random(k) * 2 * np.pi
        torso = np.stack([(rng.random(k) * 2 - 1) * _TORSO_X, _TORSO_R * np.cos(phi),
                          _TORSO_Z + _TORSO_R * np.sin(phi)], axis=1)
        # torso end discs
        k = counts[1]
        rho, phi = _TORSO_R * np.sqrt(rng.random(k)), rng.random(k) * 2 * np.pi
        caps = np.stack([np.where(rng.random(k) < 0.5, -_TORSO_X, _TORSO_X), rho * np.cos(phi),
                         _TORSO_Z + rho * np.sin(phi)], axis=1)
        # leg walls and feet
        k = counts[2]
        side = rng.integers(0, 2, k)
        phi = rng.random(k) * 2 * np.pi
        legs = np.stack([_LEG_X + _LEG_R * np.cos(phi), (2 * side - 1) * _LEG_Y + _LEG_R * np.sin(phi),
                         rng.random(k) * _TORSO_Z], axis=1)
        k = counts[3]
        fside = rng.integers(0, 2, k)
        rho, phi = _LEG_R * np.sqrt(rng.random(k)), rng.random(k) * 2 * np.pi
        feet = np.stack([_LEG_X + rho * np.cos(phi), (2 * fside - 1) * _LEG_Y + rho * np.sin(phi),
                         np.zeros(k)], axis=1)

        p = np.vstack([torso, caps, legs, feet])
        who = np.concatenate([np.full(len(torso) + len(caps), -1), side, fside])
        in_torso = ((p[:, 1] ** 2 + (p[:, 2] - _TORSO_Z) ** 2 < _TORSO_R**2 * (1 - 1e-9))
                    & (np.abs(p[:, 0]) < _TORSO_X))
        in_leg = np.zeros(len(p), bool)
        for s in (0, 1):
            d2 = (p[:, 0] - _LEG_X) ** 2 + (p[:, 1] - (2 * s - 1) * _LEG_Y) ** 2
            in_leg |= (d2 < _LEG_R**2 * (1 - 1e-9)) & (p[:, 2] > 0) & (p[:, 2] < _TORSO_Z) & (who != s)
        keep = ~np.where(who >= 0, in_torso, in_leg)
        pts.append(p[keep])
        below = np.hypot(p[keep][:, 1], p[keep][:, 2] - _TORSO_Z) > _TORSO_R + 2 * _LEG_R
        leg.append(np.where(below, who[keep], -1))
        have += int(keep.sum())
    pick = rng.permutation(have)[:n]
    return np.vstack(pts)[pick], np.concatenate(leg)[pick]


@pytest.fixture(scope="module")
def legs():
    points, leg = _two_legs(N_POINTS)
    return points, leg, extract_skeleton(points)


# ----------------------------------------------------------------------------- quality


def test_tube_is_one_chain_of_the_right_length_and_radius(tube):
    sample, sk, _ = tube
    assert (sk.junctions, sk.ends, _parts(len(sk.nodes), sk.edges)) == (0, 2, 1)
    true_length = _length(sample.truth.nodes, sample.truth.edges)
    assert abs(_length(sk.nodes, sk.edges) - true_length) <= 0.10 * true_length
    true_radius = float(sample.truth.radius.mean())
    assert abs(float(sk.radius.mean()) - true_radius) <= 0.15 * true_radius


def test_y_has_one_junction_and_three_ends(y_branch):
    _, sk = y_branch
    assert (sk.junctions, sk.ends, _parts(len(sk.nodes), sk.edges)) == (1, 3, 1)


def test_a_noisy_tube_is_averaged_into_one_centred_chain(tube):
    """1% of the diagonal of noise spreads the tube into a shell; averaged, it still gives
    one chain near the axis, and the result says the scan was noisy (a clean one not)."""
    noisy = make_sample("tube", "noise", N_POINTS, seed=1)
    sk = extract_skeleton(noisy.points)
    assert sk.noisy and not tube[1].noisy
    assert sk.slice_count.min() >= 1, "every input point is in a slice, averaged or not"
    assert (sk.junctions, sk.ends, _parts(len(sk.nodes), sk.edges)) == (0, 2, 1)
    true_radius = float(noisy.truth.radius.mean())
    off_axis = np.linalg.norm(sk.nodes[:, :2] - noisy.truth.nodes[0, :2], axis=1)
    assert float(np.median(off_axis)) < 0.1 * true_radius


def _to_segments(points: np.ndarray, nodes: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Each point's distance to the nearest of the segments (nodes[edges])."""
    a, b = nodes[edges[:, 0]], nodes[edges[:, 1]]
    ab = b - a
    t = np.clip(np.einsum("pec,ec->pe", points[:, None] - a[None], ab) / np.maximum((ab * ab).sum(1), 1e-18), 0, 1)
    return np.linalg.norm(points[:, None] - (a[None] + t[..., None] * ab[None]), axis=2).min(axis=1)


def test_a_sparsely_sampled_thin_tail_is_followed_to_its_root():
    """The non-uniform quadruped at sample seed 3 is sampled so sparsely at its tail's root
    that rings there hold 3-8 points: the skeleton still follows the whole tail (every
    stretch of it within half a tail radius), not a straight bridge under its curve."""
    sample = make_sample("quadruped", "nonuniform", 20_000, seed=3)
    sk = extract_skeleton(sample.points)
    t = sample.truth
    tail = np.flatnonzero(np.isclose(t.radius[t.edges].mean(axis=1), 0.02))
    assert len(tail) > 10
    s = np.linspace(0.0, 1.0, 8)[:, None, None]
    along = (t.nodes[t.edges[tail, 0]] * (1 - s) + t.nodes[t.edges[tail, 1]] * s).reshape(-1, 3)
    covered = _to_segments(along, sk.nodes, sk.edges) <= 0.5 * 0.02
    assert covered.mean() >= 0.97, f"only {covered.mean():.0%} of the tail within half a radius"


@pytest.mark.parametrize("shape", ["tube", "y_branch"])
def test_result_is_a_tree_with_consistent_arrays(shape, tube, y_branch):
    sample, sk = (tube[0], tube[1]) if shape == "tube" else y_branch
    m, s, n = len(sk.nodes), len(sk.slice_centre), len(sample.points)
    assert sk.nodes.shape == (m, 3) and sk.radius.shape == (m,) and sk.axis.shape == (m, 3)
    assert sk.edges.shape == (m - _parts(m, sk.edges), 2)  # a forest: one tree per part
    assert sk.point_group.shape == (n,) and sk.group_ptr[-1] == len(sk.group_idx)
    assert sk.point_group.min() >= 0 and sk.point_group.max() < len(sk.group_ptr) - 1
    assert np.all(np.diff(sk.group_ptr) >= 0) and sk.group_idx.min() >= 0 and sk.group_idx.max() < s
    assert np.all(np.isfinite(sk.nodes)) and np.all(sk.radius > 0)
    # every slice holds some points, and each point lies on its slices' rings (their
    # centres about one slice radius away)
    assert len(np.unique(sk.group_idx)) == s
    i = np.arange(0, n, 97)
    near = [np.min(np.linalg.norm(sk.slice_centre[sk.slices_of(k)] - sample.points[k], axis=1)
                   / sk.slice_radius[sk.slices_of(k)]) for k in i]
    assert np.max(near) < 3.0


@pytest.mark.parametrize("shape", ["tube", "y_branch", "legs"])
def test_every_point_is_in_a_slice(shape, tube, y_branch, legs):
    sk = {"tube": tube[1], "y_branch": y_branch[1], "legs": legs[2]}[shape]
    per_point = sk.slice_count
    assert per_point.min() >= 1, f"{int((per_point == 0).sum())} points are in no slice"


def test_two_parallel_legs_never_share_a_slice(legs):
    _, leg, sk = legs
    s = len(sk.slice_centre)
    counts = sk.slice_count
    member_leg = np.repeat(leg, counts)
    member_slice = sk.group_idx[run_positions(sk.group_ptr[sk.point_group], counts)]
    has = [np.bincount(member_slice[member_leg == k], minlength=s) > 0 for k in (0, 1)]
    both = np.flatnonzero(has[0] & has[1])
    assert len(both) == 0, (f"{len(both)} of {s} slices hold points of both legs, e.g. slice {both[0]} "
                            f"centred at {np.round(sk.slice_centre[both[0]], 3).tolist()}")


# ---------------------------------------------------------------------------- bad input

_SPHERE = np.random.default_rng(3).normal(size=(1000, 3))
_SPHERE /= np.linalg.norm(_SPHERE, axis=1, keepdims=True)


def _nan_cloud():
    p = _SPHERE.copy()
    p[10, 1] = np.nan
    p[20, 2] = np.inf
    return p


@pytest.mark.parametrize("points,message", [
    (np.zeros((0, 3)), r"no points"),
    (_SPHERE[:100], r"100 points.*at least 200"),
    (_nan_cloud(), r"2 of 1000 points have NaN or infinite"),
    (np.outer(np.linspace(0, 1, 500), [1.0, 2.0, 3.0]), r"one line"),
    (np.c_[np.random.default_rng(0).random((500, 2)), np.zeros(500)] @ np.array([[1, 0, 1], [0, 1, 1], [0, 0, 1.0]]),
     r"one plane"),
    (np.zeros((10, 2)), r"\(N, 3\)"),
], ids=["empty", "too_few", "nan", "line", "plane", "shape"])
def test_bad_input_is_refused_with_a_message(points, message):
    with pytest.raises(SliceRigError, match=message):
        extract_skeleton(points)


def test_cancel_raises_cancelled():
    sample = make_sample("tube", "clean", 4000, seed=2)
    with pytest.raises(Cancelled):
        extract_skeleton(sample.points, cancel=lambda: True)
    polls = []

    def later() -> bool:  # let the work start, then cancel
        polls.append(1)
        return len(polls) > 3

    with pytest.raises(Cancelled):
        extract_skeleton(sample.points, cancel=later)
    assert len(polls) == 4


def test_cancel_is_polled_from_the_start_and_between_levels():
    """Esc must act at once: cancel is asked before conditioning, after it and after each
    step of building the levels, before the first plane is cut (it was first asked after
    all of them, some 40% into a run)."""
    events = []
    sample = make_sample("tube", "clean", 4000, seed=2)
    extract_skeleton(sample.points, progress=lambda f, m: events.append(m),
                     cancel=lambda: events.append("poll") or False)
    before_planes = events[: next(i for i, e in enumerate(events) if e not in ("poll", "conditioning points",
                                                                                 "indexing points"))]
    assert before_planes[:2] == ["conditioning points", "poll"], events[:6]
    assert before_planes.count("poll") >= 5, before_planes


def test_progress_fractions_increase_to_one(tube):
    calls = tube[2]
    fractions = [f for f, _ in calls]
    assert len(calls) >= 3, calls
    assert all(isinstance(m, str) and m for _, m in calls)
    assert all(0.0 <= f <= 1.0 for f in fractions), fractions
    assert all(b >= a for a, b in zip(fractions, fractions[1:])), fractions
    assert fractions[0] <= 0.1 and fractions[-1] == 1.0, fractions


# ------------------------------------------------------------------------------ the CLI


def run_cli(*args, timeout: float = 300) -> subprocess.CompletedProcess:
    """`python -m slice_rig ARGS...` (paths welcome) with this process's slice_rig."""
    # The folder that holds the slice_rig package, as this process imported it.
    home = str(Path(slice_rig.core.__file__).parents[2])
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([home] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
    return subprocess.run([sys.executable, "-m", "slice_rig", *map(str, args)], env=env, capture_output=True,
                          text=True, timeout=timeout)


def test_cli_skeleton_end_to_end(tmp_path):
    sample = make_sample("tube", "clean", 8000, seed=3)
    cloud, out = tmp_path / "in.ply", tmp_path / "out.json"
    write_ply(cloud, sample.points, sample.normals)
    proc = run_cli("skeleton", str(cloud), str(out), "--angle-step", "6")
    assert proc.returncode == 0, proc.stderr
    assert "8000 points" in proc.stderr and "nodes" in proc.stderr and "junctions" in proc.stderr, proc.stderr
    data = json.loads(out.read_text())
    assert set(data) == {"nodes", "edges", "radius", "meta"}
    # the values the extractor used are in the file, lengths in the scan's units
    assert data["meta"]["thickness"] == 1.5 and data["meta"]["angle_step"] == 6.0
    assert 0.0 < data["meta"]["spacing"] < 0.1 and data["meta"]["coverage"] > 0.95
    nodes, edges = np.array(data["nodes"]), np.array(data["edges"], dtype=np.int64).reshape(-1, 2)
    assert nodes.ndim == 2 and nodes.shape[1] == 3 and len(nodes) >= 2
    assert len(data["radius"]) == len(nodes)
    assert edges.min() >= 0 and edges.max() < len(nodes)
    assert len(edges) == len(nodes) - 1 and _parts(len(nodes), edges) == 1  # one tree


def test_cli_reports_bad_files(tmp_path):
    corrupt = tmp_path / "corrupt.ply"
    corrupt.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 1000\n"
                        b"property float x\nproperty float y\nproperty float z\nend_header\n" + bytes(100))
    proc = run_cli("skeleton", str(corrupt), str(tmp_path / "out.json"))
    assert proc.returncode == 2
    assert proc.stderr.startswith("error:") and "corrupt.ply" in proc.stderr and "truncated" in proc.stderr, proc.stderr
    assert not (tmp_path / "out.json").exists()

    proc = run_cli("skeleton", str(tmp_path / "missing.xyz"), str(tmp_path / "out.json"))
    assert proc.returncode == 2 and proc.stderr.startswith("error:") and "missing.xyz" in proc.stderr


def test_importing_slice_rig_does_not_import_bpy():
    code = "import sys, slice_rig, slice_rig.core, slice_rig.__main__; print('bpy' in sys.modules)"
    home = str(Path(slice_rig.core.__file__).parents[2])
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([home, os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "False"
