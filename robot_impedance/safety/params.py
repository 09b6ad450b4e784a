"""Parameters of the SCBF supervisor (seed 2): the barrier's (eq. 31), the energy tank's
(eqs. 38-43) and the supervisor's (eqs. 15, 26-28, 44, 45, and the choices beyond the seed).

The one source of the defaults: the scbf_supervisor node's parameter specs
(robot_impedance.safety.supervisor_core.PARAMS) take theirs from these dataclasses.
Pure module: no numpy, no ROS.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Mapping, Sequence

__all__ = ['BarrierParams', 'TankParams', 'SupervisorParams', 'QP_SOLVERS', 'TANK_PRICING']

QP_SOLVERS = ('exact', 'proxsuite')  # SCBFQP(solver=...), SupervisorParams.qp_solver
TANK_PRICING = ('nullspace', 'joint')  # TankParams.pricing


def _check_positive(obj, names: Sequence[str], *, allow_zero: Sequence[str] = ()) -> None:
    for name in names:
        v = getattr(obj, name)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ValueError(f'{type(obj).__name__}.{name} must be a finite number, got {v!r}')
        if v < 0 or (v == 0 and name not in allow_zero):
            bound = '>= 0' if name in allow_zero else '> 0'
            raise ValueError(f'{type(obj).__name__}.{name} must be {bound}, got {v!r}')


def _from_mapping(cls, d: Mapping):
    names = {f.name for f in fields(cls)}
    unknown = set(d) - names
    if unknown:
        raise ValueError(f'{cls.__name__}: unknown keys {sorted(unknown)}; known: {sorted(names)}')
    return cls(**dict(d))


@dataclass(frozen=True)
class BarrierParams:
    """Parameters of the barrier h_i (eq. 31) and of its condition ḣ + γ κ(h) ≥ 0.

    Attributes:
        a_br: robot braking acceleration a_br [m/s²] (> 0).
        r_o: protective radius of the obstacle (head) r_o [m].
        link_margin: r_r,i = capsule radius_i + link_margin [m] (≥ 0), so
            D_s,i = radius_i + link_margin + r_o.
        gamma: γ of κ(h) = γ sign(h)|h|^ω [(m/s)^(1-ω)/s] (> 0).
        omega: ω (> 0); 1 gives the linear class-K function γ h.
        h_eps: regularisation ε [m/s] of the square root (docs/SEED2.md §h):
            φ(x) = sign(x) (sqrt(2 a_br |x| + ε²) - ε), x = ‖Δρ‖ - D_s. ε = 0 is the seed's
            exact term (a floor avoids 0/0 in its derivative).
        sliding_term: include the derivative of the closest point's motion along the
            segment in ḣ (exact derivative; the seed's eq. 33 omits it). The extra
            term only tightens the constraint.
    """

    a_br: float = 1.0
    r_o: float = 0.12
    link_margin: float = 0.02
    gamma: float = 5.0
    omega: float = 1.0
    h_eps: float = 1e-3
    sliding_term: bool = True

    def __post_init__(self) -> None:
        _check_positive(self, ('a_br', 'r_o', 'link_margin', 'gamma', 'omega', 'h_eps'),
                        allow_zero=('r_o', 'link_margin', 'h_eps'))
        if not isinstance(self.sliding_term, bool):
            raise ValueError('BarrierParams.sliding_term must be a bool')

    @classmethod
    def from_dict(cls, d: Mapping) -> 'BarrierParams':
        return _from_mapping(cls, d)


@dataclass(frozen=True)
class TankParams:
    """Energy tank of eqs. (38)-(43).

    Attributes:
        T0: initial energy T(0) [J] (≥ delta).
        delta: minimum energy δ [J] (> 0).
        alpha: α of the Lyapunov cross term (eq. 18), used in P_D (eq. 39) [1/s]
            (> 0; choose it below `nullspace.alpha_bound`, eq. 19).
        T_max: optional upper bound of the tank [J] (the seed has none: inf). Bounding
            the stored energy bounds how much stiffness increase it can ever fund.
        margin: the QP keeps T ≥ delta + margin [J], so that solver tolerance can
            never let T fall below δ.
        pricing: what a stiffness change costs (eq. 40's ‖·‖², docs/SEED2.md §tank):
            'nullspace' (default) ½ k̇_n ‖Z Δq‖², the power of the null-space spring
            the QP actually varies; 'joint' ½ k̇_n ‖Δq‖², eq. (40) literally (it also
            prices the task-space part of Δq, which the null-space spring never sees).
    """

    T0: float = 1.0
    delta: float = 0.05
    alpha: float = 0.1  # below eq. (19)'s bound for the Panda at k_n = 10, d_n = 2 (docs/SEED2.md)
    T_max: float = math.inf
    margin: float = 1e-9
    pricing: str = 'nullspace'

    def __post_init__(self) -> None:
        _check_positive(self, ('T0', 'delta', 'alpha', 'margin'), allow_zero=('margin',))
        if self.pricing not in TANK_PRICING:
            raise ValueError(f'TankParams.pricing must be one of {TANK_PRICING}, got {self.pricing!r}')
        if not (isinstance(self.T_max, (int, float)) and self.T_max >= self.T0 > self.delta + self.margin):
            raise ValueError(f'TankParams needs T_max >= T0 > delta + margin, got {self.T_max}, {self.T0}, '
                             f'{self.delta}, {self.margin}')

    @classmethod
    def from_dict(cls, d: Mapping) -> 'TankParams':
        return _from_mapping(cls, d)


@dataclass(frozen=True)
class SupervisorParams:
    """Everything `SafetySupervisor` needs besides the robot model and capsules.

    Attributes:
        barrier, tank: see BarrierParams, TankParams.
        k_n: nominal null-space stiffness [Nm/rad] (eq. 15).
        d_n: nominal null-space damping [Nm s/rad] (eq. 15).
        dt: control period t_f - t_s [s] (eqs. 42, 43).
        beta: β of W_z = diag(1, β) (eq. 28): β > 1 favours varying the stiffness.
        eps_k, eps_d: positivity margins: k_n + Δk_n ≥ eps_k [Nm/rad],
            d_n + Δd_n ≥ eps_d [Nm s/rad] (the strict inequalities of eq. 44).
        k_max, d_max: upper bounds on the applied k_n + Δk_n [Nm/rad] and
            d_n + Δd_n [Nm s/rad] (not in the seed: inf = the seed's QP). Implemented
            as ProxSuite box constraints. A finite d_max keeps the discrete-time loop
            stable (d dt / M_N < 2 for an explicit 1 kHz loop) and bounds the torque.
        k_C: Coriolis bound of eq. (20) [kg m²/rad], only for the reported α bound
            (`nullspace.estimate_kC`); 0 ignores the Coriolis term.
        qp_eps_abs: ProxSuite absolute tolerance (qp_solver 'proxsuite').
        qp_max_iter: ProxSuite iteration cap (qp_solver 'proxsuite').
        qp_solver: 'exact' (default: the exact 2-D solve, `SCBFQP`) or 'proxsuite'.
        activation_distance: a link's barrier row is in the QP only while
            ‖Δρ_i‖ − D_s,i ≤ activation_distance [m] (inf: always, as the seed). A far
            link's row is always satisfiable by itself but can conflict with a near
            one's; its h is still reported. (docs/SEED2.md §rows)
        authority_min: a row with ‖A'_BF,i‖ ≤ authority_min ‖A_BF,i‖ ‖B‖ (Δk_n, Δd_n
            move its link by less than that fraction of what a torque could) is not
            put in the QP and is reported (row_state 'no_authority'); 0: only the QP's
            exact-zero test (the seed).
        relaxed: when the QP is infeasible, apply the least-violating z of the
            slack-relaxed QP (barrier rows soft with penalty relax_penalty, tank and
            positivity hard; kernels.qp2.qp2_relaxed), status RELAXED, unless a
            violated row is violated at least as much as at z = 0 (Δk_n, Δd_n cannot
            improve it): then the shutdown of §VI. False: every infeasible QP shuts
            down (the seed).
        relax_penalty: ρ of the relaxed QP [1] (rows normalised: z units).
        latch: a shutdown stays until `reset()` (the seed's reading). False: it clears
            by itself once every h_i ≥ recover_margin for recover_hold seconds of ticks
            (hysteresis) with the head known and the inputs accepted.
        recover_margin: [m/s], recover_hold: [s] of the recovery (latch False).
        alpha_adapt: use α_t = min(tank.alpha, alpha_margin · bound of eq. (19) at the
            gains applied at the previous tick) in w = v_N − α Z Δq (eq. 39), so that
            (19) holds while the QP varies k_n, d_n; False: tank.alpha always.
        alpha_margin: the fraction of eq. (19)'s bound (< 1: (19) is strict).
    """

    barrier: BarrierParams = field(default_factory=BarrierParams)
    tank: TankParams = field(default_factory=TankParams)
    k_n: float = 10.0
    d_n: float = 2.0
    dt: float = 1e-3
    beta: float = 1.0
    eps_k: float = 1e-2
    eps_d: float = 1e-2
    k_max: float = math.inf
    d_max: float = math.inf
    k_C: float = 0.0
    qp_eps_abs: float = 1e-9
    qp_max_iter: int = 100
    qp_solver: str = 'exact'
    activation_distance: float = 0.3
    authority_min: float = 1e-3
    relaxed: bool = True
    relax_penalty: float = 1e6
    latch: bool = False
    recover_margin: float = 0.05
    recover_hold: float = 0.5
    alpha_adapt: bool = True
    alpha_margin: float = 0.9

    @classmethod
    def seed_literal(cls, **kw) -> 'SupervisorParams':
        """The seed's supervisor read literally: every row always in the QP, any
        infeasibility a latched shutdown, constant α, eq. (40) priced with ‖Δq‖²."""
        tank = kw.pop('tank', TankParams())
        tank = TankParams(**{**{f.name: getattr(tank, f.name) for f in fields(tank)}, 'pricing': 'joint'})
        return cls(**{**dict(activation_distance=math.inf, authority_min=0.0, relaxed=False, latch=True,
                             alpha_adapt=False), **kw, 'tank': tank})

    def __post_init__(self) -> None:
        _check_positive(self, ('k_n', 'd_n', 'dt', 'beta', 'eps_k', 'eps_d', 'k_C', 'qp_eps_abs'), allow_zero=('k_C',))
        if self.eps_k >= self.k_n or self.eps_d >= self.d_n:
            raise ValueError('SupervisorParams needs eps_k < k_n and eps_d < d_n (the nominal must be admissible)')
        for name, lo in (('k_max', self.k_n), ('d_max', self.d_n)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or math.isnan(v) or v <= lo:
                raise ValueError(f'SupervisorParams.{name} must exceed the nominal ({lo}), got {v!r}')
        if not isinstance(self.qp_max_iter, int) or self.qp_max_iter < 1:
            raise ValueError('SupervisorParams.qp_max_iter must be a positive int')
        if self.qp_solver not in QP_SOLVERS:
            raise ValueError(f'SupervisorParams.qp_solver must be one of {QP_SOLVERS}, got {self.qp_solver!r}')
        for name in ('relaxed', 'latch', 'alpha_adapt'):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f'SupervisorParams.{name} must be a bool')
        _check_positive(self, ('relax_penalty', 'recover_margin', 'recover_hold', 'alpha_margin'),
                        allow_zero=('recover_margin', 'recover_hold'))
        a = self.activation_distance
        if isinstance(a, bool) or not isinstance(a, (int, float)) or math.isnan(a) or a < 0:
            raise ValueError(f'SupervisorParams.activation_distance must be >= 0 (inf: always), got {a!r}')
        if not (isinstance(self.authority_min, (int, float)) and 0.0 <= self.authority_min < 1.0):
            raise ValueError(f'SupervisorParams.authority_min must be in [0, 1), got {self.authority_min!r}')
        if self.alpha_margin >= 1.0:
            raise ValueError('SupervisorParams.alpha_margin must be < 1 (eq. 19 is strict)')
        if not isinstance(self.barrier, BarrierParams) or not isinstance(self.tank, TankParams):
            raise ValueError('SupervisorParams.barrier / .tank must be BarrierParams / TankParams')

    @classmethod
    def from_dict(cls, d: Mapping) -> 'SupervisorParams':
        """From a nested mapping (e.g. YAML): {'barrier': {...}, 'tank': {...}, 'k_n': ...}."""
        d = dict(d)
        b = BarrierParams.from_dict(d.pop('barrier', {}))
        t = TankParams.from_dict(d.pop('tank', {}))
        return _from_mapping(cls, dict(d, barrier=b, tank=t))
