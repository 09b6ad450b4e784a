"""Capsule models (seed 2, Fig. 1): Panda fit to its collision meshes, distances.

Pure tests (no ROS), seeded. The Panda's collision geometry is read twice, from
MuJoCo's compiled model (re-centred meshes, mapped back to the link frame) and from
the raw STL files, and the two must agree; the stored capsules must enclose every
vertex; distances are checked against brute-force sampling.
Run: .venv/bin/python -m pytest -q test/unit/test_capsules.py
"""
from __future__ import annotations

import struct
from pathlib import Path

import mujoco
import numpy as np
import pytest

from robot_impedance.safety.capsules import (
    PANDA_CAPSULES,
    capsule_distance,
    capsules_from_dict,
    capsules_to_dict,
    closest_point,
    closest_points,
    default_capsules,
    fit_capsule,
    fit_panda_capsules,
    panda_mesh_points,
    world_segments,
)
from robot_impedance.model.dynamics import Dynamics
from robot_impedance.model.robots import Capsule, build_mjspec, collision_capsules, load_robot

SEED = 20240613


@pytest.fixture(scope='module')
def panda():
    return load_robot('panda')


@pytest.fixture(scope='module')
def mesh_points(panda):
    return panda_mesh_points(panda)


def read_stl(path: Path) -> np.ndarray:
    """Vertices (k, 3) of a binary STL (no dedup)."""
    data = path.read_bytes()
    (ntri,) = struct.unpack_from('<I', data, 80)
    assert len(data) == 84 + 50 * ntri, f'{path} is not a binary STL'
    tri = np.frombuffer(data, dtype=np.dtype(
        [('n', '<f4', 3), ('v', '<f4', (3, 3)), ('a', '<u2')]), count=ntri, offset=84)
    return tri['v'].reshape(-1, 3).astype(np.float64)


def test_mujoco_mesh_vertices_in_link_frame_match_stl(panda, mesh_points):
    """MuJoCo re-centres meshes; geom_pos + R(geom_quat) · mesh_vert undoes it exactly."""
    stl_names = {f'panda_link{i}': f'link{i}.stl' for i in range(1, 8)}
    stl_names['panda_hand'] = 'hand.stl'
    for link, fname in stl_names.items():
        raw = np.unique(np.round(read_stl(Path(panda.mesh_dir) / fname), 7), axis=0)
        pts = mesh_points[link]
        # Every STL vertex is a MuJoCo vertex (to float32 precision) and vice versa
        # (the hand's points also hold the finger-box corners).
        d_raw = np.min(np.linalg.norm(raw[:, None, :] - pts[None, :, :], axis=2), axis=1)
        assert d_raw.max() < 1e-6, f'{link}: STL vertex {d_raw.max():.2e} m from any MuJoCo vertex'
        if link != 'panda_hand':
            d_mj = np.min(np.linalg.norm(pts[:, None, :] - raw[None, :, :], axis=2), axis=1)
            assert d_mj.max() < 1e-6
            assert len(pts) == len(raw)


def test_mujoco_body_frames_are_the_pinocchio_link_frames(panda):
    """The capsules live in link frames: MuJoCo bodies and Pinocchio frames must coincide."""
    m = build_mjspec(panda).compile()
    d = mujoco.MjData(m)
    dyn = Dynamics(panda)
    rng = np.random.default_rng(SEED)
    for _ in range(10):
        q = rng.uniform(panda.q_lower, panda.q_upper)
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        dyn.update(q, np.zeros(7))
        for link in PANDA_CAPSULES:
            b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, link)
            p, R = dyn.frame_pose(link)
            np.testing.assert_allclose(d.xpos[b], p, atol=1e-9)
            np.testing.assert_allclose(d.xmat[b].reshape(3, 3), R, atol=1e-9)


def test_stored_panda_capsules_enclose_every_vertex(panda, mesh_points):
    caps = default_capsules(panda)
    assert [c.link for c in caps] == list(panda.link_names) + ['panda_hand']
    for c in caps:
        sd = capsule_distance(c, mesh_points[c.link])
        assert sd.max() <= 0.0, f'{c.link}: a vertex is {sd.max() * 1e3:.3f} mm outside'
        # And tight: some vertex touches the surface within the 0.1 mm rounding.
        assert sd.max() > -2e-4, f'{c.link}: capsule is loose by {-sd.max() * 1e3:.2f} mm'


def test_fit_reproduces_stored_numbers(panda, mesh_points):
    """The stored PANDA_CAPSULES are the fit's output (segment ends unordered)."""
    fitted = fit_panda_capsules(panda)
    stored = {c.link: c for c in default_capsules(panda)}
    for c in fitted:
        s = stored[c.link]
        ends = min(np.linalg.norm(c.p0 - s.p0) + np.linalg.norm(c.p1 - s.p1),
                   np.linalg.norm(c.p0 - s.p1) + np.linalg.norm(c.p1 - s.p0))
        assert ends < 4e-3, f'{c.link}: fitted segment differs by {ends * 1e3:.2f} mm'
        assert abs(c.radius - s.radius) < 1e-3
        assert capsule_distance(c, mesh_points[c.link]).max() <= 0.0
        vol = lambda k: np.pi * k.radius**2 * np.linalg.norm(k.p1 - k.p0) + 4 / 3 * np.pi * k.radius**3  # noqa: E731
        print(f'\n{c.link}: radius {c.radius * 1e3:.1f} mm, length {np.linalg.norm(c.p1 - c.p0) * 1e3:.1f} mm, '
              f'volume {vol(c) * 1e6:.0f} cm³ (stored {vol(s) * 1e6:.0f})', end='')


def test_fit_recovers_a_known_capsule():
    rng = np.random.default_rng(SEED + 1)
    a, b, R = np.array((0.01, -0.02, 0.03)), np.array((0.1, 0.15, -0.05)), 0.04
    # Points on the surface: cylinder part and both hemispherical caps.
    u = (b - a) / np.linalg.norm(b - a)
    e1 = np.cross(u, (1.0, 0.0, 0.0))
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(u, e1)
    t = rng.uniform(0, 1, 400)
    th = rng.uniform(0, 2 * np.pi, 400)
    cyl = a + t[:, None] * (b - a) + R * (np.cos(th)[:, None] * e1 + np.sin(th)[:, None] * e2)
    sph = rng.normal(size=(400, 3))
    sph /= np.linalg.norm(sph, axis=1)[:, None]
    cap_a = a + R * sph[:200]
    cap_b = b + R * sph[200:]
    cap_a = cap_a[(cap_a - a) @ u <= 0]
    cap_b = cap_b[(cap_b - b) @ u >= 0]
    P = np.vstack((cyl, cap_a, cap_b))
    p0, p1, radius = fit_capsule(P)
    assert radius == pytest.approx(R, abs=5e-4)
    ends = min(np.linalg.norm(p0 - a) + np.linalg.norm(p1 - b), np.linalg.norm(p0 - b) + np.linalg.norm(p1 - a))
    assert ends < 5e-3
    assert capsule_distance(Capsule('x', p0, p1, radius), P).max() <= 1e-12


def test_closest_point_against_brute_force():
    rng = np.random.default_rng(SEED + 2)
    s = np.linspace(0.0, 1.0, 100001)
    for _ in range(200):
        a, b = rng.normal(size=3), rng.normal(size=3)
        if rng.random() < 0.1:
            b = a.copy()  # degenerate segment (a point)
        p = rng.normal(scale=2.0, size=3)
        samples = a + s[:, None] * (b - a)
        d = np.linalg.norm(samples - p, axis=1)
        k = int(np.argmin(d))
        rho, dist = closest_point((a, b), p)
        assert dist <= d[k] + 1e-12  # exact is never worse than a sample
        # and within the sampling step (and a few roundings: the brute force's norm is BLAS's)
        assert dist >= d[k] - np.linalg.norm(b - a) / 1e5 - 8 * np.spacing(d[k])
        # d² is strictly convex in s, so the best sample is within one step of ρ.
        assert np.linalg.norm(rho - samples[k]) <= np.linalg.norm(b - a) * 1e-5 + 1e-12


def test_vectorised_closest_points_equal_single():
    rng = np.random.default_rng(SEED + 3)
    A, B = rng.normal(size=(9, 3)), rng.normal(size=(9, 3))
    B[3] = A[3]
    p = rng.normal(size=3)
    rho, dist, s = closest_points(A, B, p)
    for i in range(9):
        r1, d1 = closest_point((A[i], B[i]), p)
        np.testing.assert_allclose(rho[i], r1, atol=1e-14)
        assert dist[i] == pytest.approx(d1, abs=1e-14)
        assert 0.0 <= s[i] <= 1.0
    np.testing.assert_allclose(rho, A + s[:, None] * (B - A), atol=1e-14)


def test_world_segments_follow_the_links(panda):
    dyn = Dynamics(panda)
    caps = default_capsules(panda)
    rng = np.random.default_rng(SEED + 4)
    q = rng.uniform(panda.q_lower, panda.q_upper)
    dyn.update(q, np.zeros(7))
    A, B = world_segments(dyn, caps)
    for i, c in enumerate(caps):
        p, R = dyn.frame_pose(c.link)
        np.testing.assert_allclose(A[i], p + R @ c.p0, atol=1e-12)
        np.testing.assert_allclose(B[i], p + R @ c.p1, atol=1e-12)


def test_lwr4_defaults_are_its_urdf_capsules():
    desc = load_robot('lwr4')
    a, b = default_capsules(desc), collision_capsules(desc)
    assert [c.link for c in a] == [c.link for c in b]
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x.p0, y.p0)
        assert x.radius == y.radius


def test_config_dict_roundtrip_and_validation(panda):
    caps = default_capsules(panda)
    d = capsules_to_dict(caps)
    assert d == {k: {'p0': list(v['p0']), 'p1': list(v['p1']), 'radius': v['radius']}
                 for k, v in PANDA_CAPSULES.items()}
    back = capsules_from_dict(d)
    for x, y in zip(caps, back):
        assert x.link == y.link and x.radius == y.radius
        np.testing.assert_array_equal(x.p0, y.p0)
    for bad in ({'l': {'p0': [0, 0], 'p1': [0, 0, 1], 'radius': 0.1}},
                {'l': {'p0': [0, 0, 0], 'p1': [0, 0, 1], 'radius': 0.0}},
                {'l': {'p0': [0, 0, float('nan')], 'p1': [0, 0, 1], 'radius': 0.1}},
                {'l': {'p0': [0, 0, 0], 'radius': 0.1}}):
        with pytest.raises(ValueError, match="'l'"):
            capsules_from_dict(bad)
    with pytest.raises(ValueError, match='two capsules'):
        capsules_to_dict(caps + caps[:1])
