"""Capsule models of the robot links and point-to-capsule distances (seed 2, Fig. 1, eq. 31).

A capsule is the set of points within `radius` of a segment p0-p1 fixed on a link
(`robots.Capsule`, end points in the LINK frame [m]). Seed 2 simplifies each link to
one capsule so that the distance from the obstacle (the operator's head, a point ρ_o)
to link i is ‖ρ_i - ρ_o‖ - radius_i, with ρ_i the closest point of the segment.

Models (`default_capsules(desc)`):
  * LWR4: the capsules written in its URDF (`robots.collision_capsules`).
  * Panda: one capsule per moving link panda_link1..7 plus one on ``panda_hand``
    covering the hand and both (closed, fixed) fingers. The numbers `PANDA_CAPSULES`
    are the output of `fit_panda_capsules()` (the fit to the collision meshes, see
    below), rounded outward to 0.1 mm; test_capsules re-runs the fit, checks the
    stored numbers against it and checks that every collision-mesh vertex is inside.
    panda_link0 (the fixed base) has none: null-space motion cannot move it.

Fit (`fit_capsule`), for the vertices of one link in its frame:
  1. axis direction u: start from each principal axis of the vertex covariance and
     refine with Nelder-Mead over two angles, minimising the capsule volume;
  2. for a given u, the axis line passes through the centre of the minimum enclosing
     circle of the vertices projected on the plane ⟂ u (Welzl), whose radius R_min is
     the smallest radius of any capsule with that axis;
  3. for a radius R ≥ R_min, with t_j and ρ_j the axial and radial coordinates of
     vertex j, the shortest enclosing segment is [t0, t1] with
     t0 = min_j (t_j + sqrt(R² - ρ_j²)), t1 = max_j (t_j - sqrt(R² - ρ_j²)) (a vertex
     beyond an end must lie within R of that end); R is scanned over
     [R_min, 1.5 R_min] for the smallest volume π R² (t1 - t0) + 4/3 π R³.
The vertices come from MuJoCo's compiled model of `build_mjspec(load_robot('panda'))`:
MuJoCo re-centres and re-orients each mesh (mesh_vert is in the mesh's inertial
frame), so a vertex in the body (= URDF link) frame is geom_pos + R(geom_quat)·v
(test_capsules checks this against the raw STL files, whose URDF <collision> origin
is the identity). Finger boxes contribute their 8 corners.

Config: `capsules_to_dict` / `capsules_from_dict` map capsules to a YAML-able dict
{link: {'p0': [x, y, z], 'p1': [x, y, z], 'radius': r}} (link frame, m).

Pure module: numpy (mujoco and scipy only inside the fit functions); no ROS.
"""
from __future__ import annotations

import math
from typing import Mapping

import numpy as np

from robot_impedance.model.robots import Capsule, RobotDescription, collision_capsules

__all__ = [
    'Capsule',
    'PANDA_CAPSULES',
    'capsules_to_dict',
    'capsules_from_dict',
    'default_capsules',
    'closest_point',
    'closest_points',
    'world_segments',
    'fit_capsule',
    'capsule_distance',
    'panda_mesh_points',
    'fit_panda_capsules',
]

# Output of fit_panda_capsules(), rounded outward to 0.1 mm (link frame, m).
PANDA_CAPSULES: dict[str, dict] = {
    'panda_link1': {'p0': [0.0, -0.0531, 0.0014], 'p1': [0.0001, -0.0004, -0.1395], 'radius': 0.0765},
    'panda_link2': {'p0': [0.0002, -0.1435, 0.0022], 'p1': [-0.0003, 0.0012, 0.0532], 'radius': 0.0765},
    'panda_link3': {'p0': [0.0843, 0.0433, 0.0018], 'p1': [0.0003, 0.0002, -0.0799], 'radius': 0.0692},
    'panda_link4': {'p0': [0.0019, -0.0018, 0.0434], 'p1': [-0.0809, 0.0844, 0.0004], 'radius': 0.0693},
    'panda_link5': {'p0': [0.0, 0.0639, 0.003], 'p1': [0.0002, 0.0104, -0.2438], 'radius': 0.0674},
    'panda_link6': {'p0': [0.0234, 0.0057, 0.0061], 'p1': [0.0886, 0.0093, -0.0002], 'radius': 0.075},
    'panda_link7': {'p0': [-0.0051, -0.0051, 0.0733], 'p1': [0.0329, 0.033, 0.0807], 'radius': 0.0493},
    'panda_hand': {'p0': [0.0001, -0.0694, 0.0408], 'p1': [-0.0001, 0.0502, 0.0499], 'radius': 0.0684},
}


# --------------------------------------------------------------------- config


def capsules_to_dict(capsules) -> dict[str, dict]:
    """{link: {'p0': [3 floats], 'p1': [3 floats], 'radius': float}} (link frame, m)."""
    out: dict[str, dict] = {}
    for c in capsules:
        if c.link in out:
            raise ValueError(f'two capsules on link {c.link!r}: one per link')
        out[c.link] = {'p0': [float(v) for v in c.p0], 'p1': [float(v) for v in c.p1], 'radius': float(c.radius)}
    return out


def capsules_from_dict(d: Mapping[str, Mapping]) -> tuple[Capsule, ...]:
    """Capsules from `capsules_to_dict`'s format (e.g. a YAML config), in the dict's order.

    Raises ValueError naming the link for a missing key, a wrong length, a
    non-finite value or a radius ≤ 0.
    """
    out = []
    for link, spec in d.items():
        try:
            p0 = np.array(spec['p0'], dtype=np.float64)
            p1 = np.array(spec['p1'], dtype=np.float64)
            radius = float(spec['radius'])
        except (KeyError, TypeError, ValueError) as e:
            raise ValueError(f'capsule {link!r}: needs p0, p1 (3 numbers each) and radius: {e}') from None
        if p0.shape != (3,) or p1.shape != (3,):
            raise ValueError(f'capsule {link!r}: p0 and p1 need 3 numbers each')
        if not (np.all(np.isfinite(p0)) and np.all(np.isfinite(p1)) and math.isfinite(radius) and radius > 0):
            raise ValueError(f'capsule {link!r}: values must be finite and radius > 0')
        p0.setflags(write=False)
        p1.setflags(write=False)
        out.append(Capsule(str(link), p0, p1, radius))
    return tuple(out)


def default_capsules(desc: RobotDescription) -> tuple[Capsule, ...]:
    """The robot's capsules in chain order: LWR4 from its URDF, Panda the stored fit."""
    if desc.name == 'panda':
        return capsules_from_dict(PANDA_CAPSULES)
    caps = collision_capsules(desc)
    if not caps:
        raise ValueError(f'robot {desc.name!r} has no capsule model')
    return caps


# ------------------------------------------------------------------ distances


def closest_point(segment, point) -> tuple[np.ndarray, float]:
    """Closest point ρ (3,) of the segment (a, b) to `point` and the distance ‖ρ - point‖.

    All in one frame (typically world) [m]. A degenerate segment (a = b) is a point.
    """
    a, b = (np.asarray(x, dtype=np.float64) for x in segment)
    p = np.asarray(point, dtype=np.float64)
    u = b - a
    uu = float(u @ u)
    s = 0.0 if uu <= 0.0 else min(1.0, max(0.0, float((p - a) @ u) / uu))
    rho = a + s * u
    return rho, float(np.linalg.norm(rho - p))


def closest_points(A, B, point) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vectorised `closest_point` over L segments.

    Args: A, B (L, 3) segment end points, point (3,), one frame [m].
    Returns (rho (L, 3), dist (L,), s (L,)) with rho = A + s (B - A), s ∈ [0, 1].
    """
    A = np.asarray(A, dtype=np.float64)
    B = np.asarray(B, dtype=np.float64)
    p = np.asarray(point, dtype=np.float64)
    U = B - A
    uu = (U * U).sum(axis=1)
    num = ((p - A) * U).sum(axis=1)
    # s = clip(num / uu, 0, 1); a degenerate segment (uu = 0) gives num = 0 -> s = 0.
    s = np.minimum(np.maximum(num, 0.0) / np.maximum(uu, 1e-300), 1.0)
    rho = A + s[:, None] * U
    D = rho - p
    return rho, np.sqrt((D * D).sum(axis=1)), s


def world_segments(dyn, capsules) -> tuple[np.ndarray, np.ndarray]:
    """World end points (A, B), each (L, 3) [m], of the capsules at dyn's state."""
    A = np.empty((len(capsules), 3))
    B = np.empty((len(capsules), 3))
    for i, c in enumerate(capsules):
        P = dyn.point_positions(c.link, np.vstack((c.p0, c.p1)))
        A[i], B[i] = P
    return A, B


def capsule_distance(capsule: Capsule, points) -> np.ndarray:
    """Signed distance (k,) [m] of points (k, 3), in the capsule's link frame, to its surface (< 0 inside)."""
    P = np.atleast_2d(np.asarray(points, dtype=np.float64))
    u = capsule.p1 - capsule.p0
    uu = float(u @ u)
    s = np.clip((P - capsule.p0) @ u / uu, 0.0, 1.0) if uu > 0 else np.zeros(len(P))
    D = P - (capsule.p0 + s[:, None] * u)
    return np.sqrt(np.einsum('ij,ij->i', D, D)) - capsule.radius


# ------------------------------------------------------------------------ fit


def _min_enclosing_circle(P: np.ndarray) -> tuple[np.ndarray, float]:
    """Minimum enclosing circle (centre (2,), radius) of points P (k, 2): Welzl, iterative."""
    P = P[np.random.default_rng(0).permutation(len(P))]

    def circ2(a, b):
        c = 0.5 * (a + b)
        return c, float(np.linalg.norm(a - c))

    def circ3(a, b, c):
        ax, ay = a
        bx, by = b
        cx, cy = c
        d = 2.0 * (ax * (by - cy) + bx * (cy - ay) + cx * (ay - by))
        if abs(d) < 1e-18:  # collinear: the widest pair
            pairs = [circ2(a, b), circ2(a, c), circ2(b, c)]
            return max(pairs, key=lambda t: t[1])
        ux = ((ax * ax + ay * ay) * (by - cy) + (bx * bx + by * by) * (cy - ay) + (cx * cx + cy * cy) * (ay - by)) / d
        uy = ((ax * ax + ay * ay) * (cx - bx) + (bx * bx + by * by) * (ax - cx) + (cx * cx + cy * cy) * (bx - ax)) / d
        o = np.array((ux, uy))
        return o, float(np.linalg.norm(a - o))

    def inside(c, r, p):
        return np.linalg.norm(p - c) <= r * (1 + 1e-12) + 1e-15

    c, r = P[0].copy(), 0.0
    for i in range(1, len(P)):
        if inside(c, r, P[i]):
            continue
        c, r = P[i].copy(), 0.0
        for j in range(i):
            if inside(c, r, P[j]):
                continue
            c, r = circ2(P[i], P[j])
            for k in range(j):
                if not inside(c, r, P[k]):
                    c, r = circ3(P[i], P[j], P[k])
    return c, r


def _frame(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors completing u (unit) to an orthonormal frame."""
    def cross(a, b):  # np.cross is slow for single vectors in numpy 2
        return np.array((a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]))

    a = np.array((1.0, 0.0, 0.0)) if abs(u[0]) < 0.9 else np.array((0.0, 1.0, 0.0))
    e1 = cross(u, a)
    e1 /= np.linalg.norm(e1)
    return e1, cross(u, e1)


def _capsule_along(P: np.ndarray, u: np.ndarray, radius_scan: int = 61):
    """Smallest-volume enclosing capsule of P (k, 3) with axis direction u (unit)."""
    e1, e2 = _frame(u)
    P2 = np.column_stack((P @ e1, P @ e2))
    try:  # the minimum enclosing circle is that of the 2-D hull's vertices
        from scipy.spatial import ConvexHull

        H2 = P2[ConvexHull(P2).vertices]
    except Exception:
        H2 = P2
    c2, r_min = _min_enclosing_circle(H2)
    origin = c2[0] * e1 + c2[1] * e2
    t = (P - origin) @ u
    rad2 = np.maximum(np.einsum('ij,ij->i', P - origin - t[:, None] * u, P - origin - t[:, None] * u), 0.0)
    r_min = max(r_min, math.sqrt(rad2.max()))
    R = np.linspace(r_min, 1.5 * r_min, radius_scan)[:, None]
    h = np.sqrt(np.maximum(R * R - rad2[None, :], 0.0))
    t1 = np.max(t[None, :] - h, axis=1)
    t0 = np.min(t[None, :] + h, axis=1)
    # Where t0 > t1 a sphere of radius R already encloses: collapse to the middle.
    mid = 0.5 * (t0 + t1)
    t0, t1 = np.where(t0 > t1, mid, t0), np.where(t0 > t1, mid, t1)
    R = R[:, 0]
    vol = math.pi * R * R * (t1 - t0) + 4.0 / 3.0 * math.pi * R**3
    k = int(np.argmin(vol))
    return float(vol[k]), origin + t0[k] * u, origin + t1[k] * u, float(R[k])


def fit_capsule(points) -> tuple[np.ndarray, np.ndarray, float]:
    """Enclosing capsule (p0 (3,), p1 (3,), radius) of points (k, 3), minimising volume.

    See the module docstring for the method. Every point is within `radius` of the
    segment (to round-off, ~1e-12 m); callers rounding the result must round outward.
    """
    from scipy.optimize import minimize

    P = np.asarray(points, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3 or len(P) < 2:
        raise ValueError(f'points must be (k >= 2, 3), got {P.shape}')
    # A capsule is convex: enclosing the convex hull's vertices encloses every point.
    try:
        from scipy.spatial import ConvexHull

        P = P[ConvexHull(P).vertices]
    except Exception:  # degenerate (flat) point sets: keep them all
        pass
    centred = P - P.mean(axis=0)
    _, _, Vt = np.linalg.svd(centred, full_matrices=False)

    def unit(angles, base):
        e1, e2 = _frame(base)
        v = base + angles[0] * e1 + angles[1] * e2
        return v / np.linalg.norm(v)

    best = None
    for base in Vt:
        res = minimize(lambda a: _capsule_along(P, unit(a, base), 21)[0], np.zeros(2), method='Nelder-Mead',
                       options={'xatol': 1e-3, 'fatol': 1e-9, 'maxiter': 120})
        cand = _capsule_along(P, unit(res.x, base))
        if best is None or cand[0] < best[0]:
            best = cand
    _, p0, p1, R = best
    return p0, p1, R


def panda_mesh_points(desc: RobotDescription | None = None) -> dict[str, np.ndarray]:
    """Collision-geometry vertices per Panda link, in that link's frame [m].

    Keys: panda_link1..7 and panda_hand (hand mesh + the 8 corners of every finger box,
    fingers closed as in the processed URDF). From MuJoCo's compiled model of
    `build_mjspec(desc)`: body-frame vertex = geom_pos + R(geom_quat) · mesh_vert.
    """
    import mujoco

    from robot_impedance.model.robots import build_mjspec, load_robot

    desc = load_robot('panda') if desc is None else desc
    m = build_mjspec(desc).compile()
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)  # at q = 0: only used to place finger bodies in the hand frame

    def body_pose(name):
        b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)
        return b, d.xpos[b].copy(), d.xmat[b].reshape(3, 3).copy()

    def geom_points(g):
        R = np.zeros(9)
        mujoco.mju_quat2Mat(R, m.geom_quat[g])
        R = R.reshape(3, 3)
        if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH:
            mid = m.geom_dataid[g]
            adr, num = m.mesh_vertadr[mid], m.mesh_vertnum[mid]
            local = m.mesh_vert[adr:adr + num].astype(np.float64)
        elif m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX:
            hx, hy, hz = m.geom_size[g]
            local = np.array([[sx * hx, sy * hy, sz * hz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
        else:
            raise ValueError(f'unsupported collision geom type {m.geom_type[g]} (geom {g})')
        return local @ R.T + m.geom_pos[g]

    links = list(desc.link_names) + ['panda_hand']
    out: dict[str, np.ndarray] = {}
    for link in links:
        b, pb, Rb = body_pose(link)
        # The link's own geoms, plus those of bodies welded to it without a joint
        # (the fingers on the hand), mapped into the link frame.
        pts = []
        for g in range(m.ngeom):
            gb = m.geom_bodyid[g]
            if gb == b:
                pts.append(geom_points(g))
            elif link == 'panda_hand' and m.body(gb).name in ('panda_leftfinger', 'panda_rightfinger'):
                _, pf, Rf = body_pose(m.body(gb).name)
                world = geom_points(g) @ Rf.T + pf
                pts.append((world - pb) @ Rb)
        if not pts:
            raise ValueError(f'link {link!r} has no collision geometry')
        out[link] = np.vstack(pts)
    return out


def fit_panda_capsules(desc: RobotDescription | None = None, *, round_to: float = 1e-4) -> tuple[Capsule, ...]:
    """Fit one capsule per Panda link to its collision geometry (`panda_mesh_points`).

    End points are rounded to `round_to` [m]; the radius is then recomputed as the
    largest vertex distance to the rounded segment and rounded UP, so the stored
    capsule still encloses every vertex.
    """
    out = []
    for link, P in panda_mesh_points(desc).items():
        p0, p1, _ = fit_capsule(P)
        digits = max(0, -int(math.floor(math.log10(round_to))))
        p0 = np.round(np.round(p0 / round_to) * round_to, digits) + 0.0  # + 0.0: no -0.0
        p1 = np.round(np.round(p1 / round_to) * round_to, digits) + 0.0
        dist = capsule_distance(Capsule(link, p0, p1, 1.0), P) + 1.0
        radius = round(math.ceil(dist.max() / round_to - 1e-9) * round_to, digits)
        if radius < dist.max():
            radius += round_to
        p0.setflags(write=False)
        p1.setflags(write=False)
        out.append(Capsule(link, p0, p1, float(radius)))
    return tuple(out)
