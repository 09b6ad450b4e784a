"""Redundancy-resolution indices of seed 1, §3.2, with analytic gradients (pure:
numpy and Pinocchio, no rclpy).

The main task is the tool position (m = 3, orientation free); J is its 3×n
Jacobian in world axes (the linear rows of the LOCAL_WORLD_ALIGNED frame
Jacobian), Λ = (J M⁻¹ Jᵀ)⁻¹ the tool's inertia (the "effective Cartesian inertia
at the end effector" of the seed).

* Kinematic manipulability (Yoshikawa), maximised:
      w(q) = √det(J Jᵀ),
      ∂w/∂q_k = w · tr((J Jᵀ)⁻¹ (∂J/∂q_k) Jᵀ).
* Dynamic conditioning index (Ma and Angeles, 1990), applied as the seed does to
  the tool's inertia Λ (3×3) instead of the joint-space inertia, minimised:
      ψ(q) = ½ Σ_{i ≤ j} (Λ_ij − σ δ_ij)²,    σ = tr(Λ)/3,
  the squared distance (upper triangle, unit weights) of Λ from the isotropic
  σ I nearest to it: ψ = 0 when the tool's inertia is the same in every
  direction and decoupled along the task axes. Ma and Angeles weight the entries
  by W and choose σ to minimise ψ; with W = I that σ is tr(Λ)/3. Units kg².
      ∂ψ/∂q_k = Σ_{i ≤ j} E_ij (∂Λ/∂q_k)_ij,   E = Λ − σ I
  (the ∂σ term drops out because tr E = 0), with
      ∂Λ/∂q_k = −Λ (∂A/∂q_k) Λ,   A = J M⁻¹ Jᵀ,
      ∂A/∂q_k = ∂J_k M⁻¹ Jᵀ + J M⁻¹ ∂J_kᵀ − Y (∂M/∂q_k) Yᵀ,   Y = J M⁻¹.
The Jacobian derivative is the closed form for revolute joints (joint axes z_i and
position columns J_i in world axes, chain order 1..n):
      ∂J_i/∂q_k = z_k × J_i  (k ≤ i),    ∂J_i/∂q_k = z_i × J_k  (k > i).
The inertia term needs only ⟨G, Y (∂M/∂q_k) Yᵀ⟩ for a 3×3 G: a contraction with
the rank-3 Yᵀ G Y that the composite-inertia recursion gives in closed form, in
one pass over the chain (kernels.redundancy.inertia_derivative_contraction, which
documents the derivation): with the joints' world twists S_i, the velocity fields
V_b = J_b Yᵀ of the bodies (J_b body b's world Jacobian) and the momenta
P_k = Σ_{b ≥ k} I_b V_b of the bodies joint k carries,
      ⟨G, Y ∂M_k Yᵀ⟩ = −2 Σ_{s,t} Gs_st (S_k × V_k e_s) · P_k e_t,   Gs = (G + Gᵀ)/2.
The kernel runs its own kinematics from the joint placements and body inertias of
the Pinocchio model (``chain_constants``); no Pinocchio call per tick. The numpy
path (inputs the kernel does not take) keeps the equivalent form through
Pinocchio: (Y ∂M_k Yᵀ)_{rs} = Y_r · ∂(M a_s)/∂q_k with a_s = (M⁻¹ Jᵀ)_{:,s},
∂(M a_s)/∂q the q-derivative of RNEA(q, 0, a_s) on a model without gravity
(computeRNEADerivatives), three calls. The gradients are checked against central
finite differences in test/unit/test_redundancy.py, the kernel against Pinocchio's
RNEA derivatives in test/unit/test_kernels_redundancy.py.
"""
from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from robot_impedance.model.dynamics import Dynamics, inv3
from robot_impedance.kernels import redundancy as _k

__all__ = ['manipulability', 'dci', 'jacobian_derivatives', 'contract_jacobian_derivatives', 'chain_constants',
           'RedundancyIndices']

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
# Joint types the gradients handle, with the rotation axis (in the joint's frame) of
# the axis-aligned ones; RevoluteUnaligned carries its own.
_REVOLUTE = {'JointModelRX': (1.0, 0.0, 0.0), 'JointModelRY': (0.0, 1.0, 0.0), 'JointModelRZ': (0.0, 0.0, 1.0),
             'JointModelRevoluteUnaligned': None}


def manipulability(J: np.ndarray) -> float:
    return float(np.sqrt(max(np.linalg.det(J @ J.T), 0.0)))


def dci(Lam: np.ndarray, offdiag: bool = False) -> float:
    """The DCI of the tool inertia Λ: ½ Σ_{i≤j} (Λ − tr Λ/m I)_ij² (isotropy: the
    distance to an isotropic inertia) or, ``offdiag``, ½ Σ_{i<j} Λ_ij² (decoupling:
    the off-diagonal terms only)."""
    if offdiag:
        return float(0.5 * np.sum(np.triu(Lam, 1) ** 2))
    E = Lam - np.trace(Lam) / Lam.shape[0] * np.eye(Lam.shape[0])
    return float(0.5 * np.sum(np.triu(E) ** 2))


def jacobian_derivatives(J6: np.ndarray) -> np.ndarray:
    """dJ[k] = ∂J/∂q_k (3×n each) of the position rows of a 6×n world-axes frame
    Jacobian of a serial chain of revolute joints (rows 3: are the axes z_i)."""
    Jp, Z = J6[:3], J6[3:]
    n = Jp.shape[1]
    (zx, zy, zz), (jx, jy, jz) = Z, Jp
    # C[:, k, i] = z_k × J_i (outer products: np.cross costs ~60 µs on 7×7 pairs)
    C = np.stack((np.outer(zy, jz) - np.outer(zz, jy), np.outer(zz, jx) - np.outer(zx, jz),
                  np.outer(zx, jy) - np.outer(zy, jx)))
    # column i of ∂J/∂q_k: z_k × J_i for i ≥ k, z_i × J_k = C[:, i, k] for i < k
    D = np.where(_upper(n), C, C.transpose(0, 2, 1))
    return D.transpose(1, 0, 2)


_UPPER = {}


def _upper(n: int) -> np.ndarray:
    if n not in _UPPER:
        _UPPER[n] = np.arange(n)[None, :] >= np.arange(n)[:, None]
    return _UPPER[n]


def contract_jacobian_derivatives(J6: np.ndarray, H: np.ndarray) -> np.ndarray:
    """g_k = ⟨∂J/∂q_k, H⟩ = Σ_{r,i} (∂J/∂q_k)_{ri} H_{ri} for a 3×n H, without forming
    ∂J (``jacobian_derivatives``): with the closed form above,
        g_k = z_k · Σ_{i ≥ k} (J_i × H_i) + J_k · Σ_{i < k} (H_i × z_i)
    (triple products), i.e. a suffix and a prefix sum of n cross products."""
    (jx, jy, jz), (zx, zy, zz) = J6[:3], J6[3:]
    hx, hy, hz = H
    P = np.array((jy * hz - jz * hy, jz * hx - jx * hz, jx * hy - jy * hx))      # J_i × H_i
    Q = np.array((hy * zz - hz * zy, hz * zx - hx * zz, hx * zy - hy * zx))      # H_i × z_i
    S = np.cumsum(P[:, ::-1], axis=1)[:, ::-1]            # Σ_{i ≥ k}
    T = np.cumsum(Q, axis=1) - Q                          # Σ_{i < k}
    return (J6[3:] * S + J6[:3] * T).sum(axis=0)


def chain_constants(model: pin.Model) -> tuple[np.ndarray, np.ndarray]:
    """(parent, chain) of a model of revolute joints, for
    kernels.redundancy.inertia_derivative_contraction: parent[i] the index of joint i's
    parent joint (−1: the base), chain[i] joint i's placement in its parent, its axis
    and the inertia of the body it carries (columns ``kernels.redundancy.CHAIN_*``).
    Joint i is Pinocchio's joint i + 1, its coordinate q_i (one per revolute joint)."""
    n = model.njoints - 1
    parent = np.array([model.parents[j] - 1 for j in range(1, n + 1)], dtype=np.int64)
    chain = np.zeros((n, _k.CHAIN_WIDTH))
    for i in range(n):
        joint, X, inertia = model.joints[i + 1], model.jointPlacements[i + 1], model.inertias[i + 1]
        axis = _REVOLUTE[joint.shortname()]
        if axis is None:
            axis = joint.extract().axis
        chain[i, _k.CHAIN_R0:_k.CHAIN_R0 + 9] = X.rotation.ravel()
        chain[i, _k.CHAIN_P0:_k.CHAIN_P0 + 3] = X.translation
        chain[i, _k.CHAIN_AXIS:_k.CHAIN_AXIS + 3] = axis
        chain[i, _k.CHAIN_MASS] = inertia.mass
        chain[i, _k.CHAIN_COM:_k.CHAIN_COM + 3] = inertia.lever
        chain[i, _k.CHAIN_IC:_k.CHAIN_IC + 9] = inertia.inertia.ravel()
    return parent, chain


class RedundancyIndices:
    """Both indices and their gradients at the configuration ``dyn`` was last
    updated with (``dyn.update(q, dq)``; only q matters). The compiled DCI gradient
    reads the model's constants (``chain_constants``); the numpy path uses its own
    gravity-free Pinocchio data for the inertia derivatives."""

    def __init__(self, dyn: Dynamics, frame: str):
        self.dyn, self.frame = dyn, frame
        self._model = pin.Model(dyn.model)
        self._model.gravity.linear[:] = 0.0
        self._data = self._model.createData()
        self._zero = np.zeros(self._model.nv)
        for j in self._model.joints[1:]:
            if j.shortname() not in _REVOLUTE:
                raise ValueError(f'{dyn.desc.name}: redundancy gradients assume revolute joints, got {j.shortname()}')
        self.parent, self.chain = chain_constants(self._model)   # for the compiled DCI gradient

    def terms(self):
        """(J6, Y = J M⁻¹, Λ) of the current configuration: what both indices need;
        a law that has them already passes its own to ``manipulability``/``dci``."""
        J6 = self.dyn.frame_jacobian(self.frame, 'pose')
        Y = J6[:3] @ self.dyn.mass_inverse()
        return J6, Y, inv3(Y @ J6[:3].T)

    def manipulability(self, J6=None):
        """(w, ∂w/∂q)."""
        if J6 is None:
            J6 = self.dyn.frame_jacobian(self.frame, 'pose')
        # Compiled (kernels.redundancy.manipulability_gradient); the numpy form below
        # when J Jᵀ is singular or not finite (inv3 raises as before) or J6 is not 6×n.
        if J6.shape == (6, self.dyn.nq):
            try:
                w, g, det = _k.manipulability_gradient(J6)
            except TypeError:       # not float64: numpy takes it
                det = math.nan
            if det != 0.0 and math.isfinite(det):
                return w, g
        return self._manipulability_numpy(J6)

    def _manipulability_numpy(self, J6):
        J = J6[:3]
        A = J @ J.T
        w = float(np.sqrt(max(np.linalg.det(A), 0.0)))
        # ∂w/∂q_k = w tr(A⁻¹ ∂J_k Jᵀ) = w ⟨∂J_k, A⁻¹ J⟩
        return w, w * contract_jacobian_derivatives(J6, inv3(A) @ J)

    def dci(self, terms=None, offdiag: bool = False):
        """(ψ, ∂ψ/∂q, Λ); ``terms``: (J6, Y, Λ) as ``terms()`` gives them; ``offdiag``:
        the decoupling DCI (module function `dci`)."""
        J6, Y, Lam = self.terms() if terms is None else terms
        n = self.dyn.nq
        if J6.shape == (6, n) and Y.shape == (3, n) and Lam.shape == (3, 3):
            # The algebra below (ψ, G, the ∂J contraction, the ∂M contraction, here
            # from the model's constants at q) in one compiled call
            # (kernels.redundancy.dci_gradient); numpy takes what is not float64.
            try:
                psi, grad = _k.dci_gradient(J6, Y, Lam, self.dyn.q, self.parent, self.chain, bool(offdiag))
                return psi, grad, Lam
            except TypeError:
                pass
        return self._dci_numpy(J6, Y, Lam, offdiag)

    def _dci_numpy(self, J6, Y, Lam, offdiag: bool = False):
        E = Lam - np.trace(Lam) / 3.0 * np.eye(3)
        Eu = np.triu(Lam, 1) if offdiag else np.triu(E)
        psi = float(0.5 * np.sum(Eu * Eu))
        # ∂ψ/∂q_k = ⟨Eu, −Λ ∂A_k Λ⟩ = −⟨G, ∂A_k⟩ with G = Λ Eu Λ, and
        # ∂A_k = ∂J_k Yᵀ + Y ∂J_kᵀ − Y ∂M_k Yᵀ:
        #   ⟨G, ∂J_k Yᵀ + Y ∂J_kᵀ⟩ = ⟨∂J_k, (G + Gᵀ) Y⟩,
        #   ⟨G, Y ∂M_k Yᵀ⟩ = Σ_s (Yᵀ G_{:,s}) · ∂(M a_s)/∂q_k,  a_s = (M⁻¹ Jᵀ)_{:,s} = Y_s
        G = Lam @ Eu @ Lam
        grad = -contract_jacobian_derivatives(J6, (G + G.T) @ Y)
        q = self.dyn.q
        C = Y.T @ G                          # columns c_s = Yᵀ G_{:,s}
        for s in range(3):
            dtau_dq = pin.computeRNEADerivatives(self._model, self._data, q, self._zero, Y[s])[0]
            grad += C[:, s] @ dtau_dq
        return psi, grad, Lam
