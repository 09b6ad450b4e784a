"""The MuJoCo simulator core (pure: numpy and MuJoCo, no rclpy).

One :class:`Simulator` holds the robot (built from the same processed URDF that
Pinocchio reads, see robot_impedance.model.robots) and the scene objects, and advances
one control period at a time under a zero-order-held torque command.

Sign convention (the project's one, see robot_impedance.model.dynamics):
    M(q) q̈ + C(q, q̇) q̇ + g(q) = τ + τ_ext − τ_f
τ is the motor torque applied, τ_ext the joint torque exerted ON the robot BY the
environment (τ_ext = Σ J_cᵀ F_c, F_c the force the environment applies at contact
point c, world axes) and τ_f the simulated arm's own joint friction (viscous and
Coulomb), which no controller model contains. The ground truth published as
``sim/external_torque`` is τ_ext over the last physics substep: the ball's spring
force, the scene's tool force, and MuJoCo's contact forces on the robot (head).

Per physics substep: mj_step1 (kinematics and collision at the current state), the
scene forces computed at that state and written to qfrc_applied, the command to
ctrl, mj_step2 (constraint solve and semi-implicit Euler integration).
"""
from __future__ import annotations

import math
from collections import deque

import mujoco
import numpy as np

from robot_impedance.kernels.sim import ball_near
from robot_impedance.model.robots import build_mjspec, load_robot

# The command guard (sim.command) and the published state (sim.sim_state), named here too (__all__)
from robot_impedance.sim.command import CommandError, sanitize_command
from robot_impedance.sim.operator import Operator
from robot_impedance.sim.scene import SceneConfig
from robot_impedance.sim.sim_state import SimState

__all__ = ['SimState', 'Simulator', 'CommandError', 'sanitize_command']

_CONTACT_TYPES = (
    int(mujoco.mjtConstraint.mjCNSTR_CONTACT_FRICTIONLESS),
    int(mujoco.mjtConstraint.mjCNSTR_CONTACT_PYRAMIDAL),
    int(mujoco.mjtConstraint.mjCNSTR_CONTACT_ELLIPTIC),
)


def _finite3(v: np.ndarray) -> bool:
    """All 3 entries of v finite, in Python floats (np.all(np.isfinite(v)) costs ~3 µs)."""
    x, y, z = v.tolist()
    return math.isfinite(x) and math.isfinite(y) and math.isfinite(z)


def _cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a × b of two 3-vectors (np.cross costs tens of µs per call in numpy 2)."""
    a0, a1, a2 = a.tolist()
    b0, b1, b2 = b.tolist()
    return np.array((a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0))


class Simulator:
    """One scene in MuJoCo: the robot, its motors and friction, the scene's objects and
    forces (ball, tool force, operator, head), advanced one control period per `step`.

    (One class of ~500 lines on purpose: every method reads or writes the one MuJoCo
    model and data and the per-substep scratch arrays that `advance` reuses; the scene
    forces, contacts and state read-back are steps of the same substep, not separable
    objects.)
    """

    def __init__(self, scene: SceneConfig):
        self.scene = scene
        self.desc = load_robot(scene.robot)
        n = len(self.desc.joint_names)
        self.joint_names = self.desc.joint_names
        self.n = n
        self.tau_max = np.array(self.desc.tau_max, dtype=float)   # own, writable (the kernels take it)
        visc, coul, arm = scene.friction_arrays(n)
        spec = build_mjspec(self.desc, damping=visc, frictionloss=coul, armature=arm)
        for joint in spec.joints:
            # MuJoCo's dry friction is a soft constraint; with the default impedance a
            # light distal joint creeps at several rad/s under a torque below the
            # friction level. A near-hard setting makes it stick as Coulomb friction
            # does (time constant clamped by MuJoCo to 2 physics steps).
            joint.solimp_friction = [0.9999, 0.9999, 0.001, 0.5, 2.0]
            joint.solref_friction = [2.0 * scene.physics_dt, 1.0]
        spec.option.timestep = scene.physics_dt
        spec.option.jacobian = mujoco.mjtJacobian.mjJAC_DENSE
        self._add_objects(spec)
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        self._grav_data = mujoco.MjData(self.model)
        m = self.model
        self._qadr = np.array([m.jnt_qposadr[m.joint(j).id] for j in self.joint_names])
        self._vadr = np.array([m.jnt_dofadr[m.joint(j).id] for j in self.joint_names])
        if not (np.array_equal(self._qadr, np.arange(n)) and np.array_equal(self._vadr, np.arange(n))):
            raise RuntimeError('the simulator expects the arm joints to be the first qpos/qvel entries in order')
        self._act = np.array([m.actuator(j).id for j in self.joint_names])
        self._tool_site = m.site('tool').id
        self._robot_bodies = self._subtree(m.body(m.jnt_bodyid[m.joint(self.joint_names[0]).id]).id)
        self._robot_geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] in self._robot_bodies]
        # Ball contact broad phase, all robot geoms at once: ids, bounding radii, bodies.
        self._geom_ids = np.array(self._robot_geoms, dtype=int)
        self._geom_rbound = m.geom_rbound[self._geom_ids].copy()
        self._geom_body = [int(m.geom_bodyid[g]) for g in self._robot_geoms]
        self._ball_geom = m.geom('ball').id if self.scene.ball is not None else -1
        self._ball_mocap = int(m.body('ball').mocapid[0]) if self.scene.ball is not None else -1
        self._head_mocap = int(m.body('head').mocapid[0]) if self.scene.head is not None else -1
        last_body = m.jnt_bodyid[m.joint(self.joint_names[-1]).id]
        tool_body = m.site_bodyid[self._tool_site]
        b = tool_body
        while b != last_body and m.body_parentid[b] != last_body:
            b = m.body_parentid[b]
        self._sensor_bodies = self._subtree(b) if b != last_body else {tool_body}
        self._jacp = np.zeros((3, m.nv))
        self._fromto = np.zeros(6)
        self._cforce = np.zeros(6)
        # Views into MjData's fixed-size arrays, made once: every attribute access of
        # the bindings builds a new numpy view (~0.5 µs), and a step reads a dozen.
        d = self.data
        self._q_view, self._dq_view = d.qpos[:n], d.qvel[:n]
        self._qvel = d.qvel
        self._qfrc_applied = d.qfrc_applied
        self._ctrl = d.ctrl[:n] if np.array_equal(self._act, np.arange(m.nu)) else None
        self._p_tool = d.site_xpos[self._tool_site]
        self._geom_xpos = d.geom_xpos
        self._zeros_n, self._zeros_6 = np.zeros(n), np.zeros(6)
        # whether the scene itself may apply forces (else only a set_tool_wrench does)
        self._scene_active = self.scene.ball is not None or self.scene.tool_force is not None \
            or self.scene.operator is not None
        if self.scene.ball is not None:
            ball = self.scene.ball
            self._ball_c = d.mocap_pos[self._ball_mocap]
            self._ball_start, self._ball_dir = ball.start, ball.direction
            self._near = np.zeros(len(self._robot_geoms), dtype=np.int64)
        self.physics_dt_ns = int(round(scene.physics_dt * 1e9))
        self.substeps = scene.substeps
        # whether `advance` may take its short path (then only while no tool wrench is set)
        # the real-loop limits (scene options, each off by default)
        self._elastic = scene.joint_elasticity is not None
        if self._elastic:
            self._K, self._Dj, self._B = scene.joint_elasticity.arrays(n)
        f_bw = scene.torque_bandwidth_hz
        self._c_bw = float(1.0 - np.exp(-2 * np.pi * f_bw * scene.physics_dt)) if f_bw > 0 else 0.0
        self._ft_noise = (np.array([scene.ft_noise_force] * 3 + [scene.ft_noise_torque] * 3)
                          if scene.ft_noise_force > 0 or scene.ft_noise_torque > 0 else None)
        self._per_substep = self._elastic or self._c_bw > 0
        self._plain = (not self._scene_active and self.substeps == 1 and not scene.actuation_delay
                       and self._ctrl is not None and not self._per_substep and self._ft_noise is None)
        self.control_dt_ns = self.physics_dt_ns * self.substeps
        f_ft = scene.ft_filter_hz    # the F/T sensor's first-order filter per physics step (0: ideal)
        self._a_ft = float(np.exp(-2 * np.pi * f_ft * scene.physics_dt)) if f_ft > 0 else 0.0
        self.unstable = 0                  # states MuJoCo flagged (bad qpos/qvel/qacc), refused
        self.unstable_reason = ''
        self._warn_num = self.data.warning.number
        self._warn_ids = [int(w) for w in (mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL,
                                           mujoco.mjtWarning.mjWARN_BADQACC)]
        self._mocap_view = self.data.mocap_pos
        self.reset()

    # ---------------------------------------------------------------- building
    def _add_objects(self, spec) -> None:
        world = spec.worldbody
        sc = self.scene
        if sc.ball is not None:
            body = world.add_body(name='ball', mocap=True, pos=list(sc.ball.start))
            # No MuJoCo contact with the robot (contype/conaffinity bit 2 only; 0/0 would
            # be discarded as visual): the ball's force is an exact linear spring (below).
            body.add_geom(name='ball', type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[sc.ball.radius, 0, 0],
                          contype=2, conaffinity=2, rgba=[0.9, 0.4, 0.1, 0.6])
        if sc.head is not None:
            body = world.add_body(name='head', mocap=True, pos=list(sc.head.position))
            # Real MuJoCo contact with the robot's geoms (contype 1, conaffinity 0).
            body.add_geom(name='head', type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[sc.head.radius, 0, 0],
                          contype=0 if sc.head.contact else 2, conaffinity=1 if sc.head.contact else 2,
                          rgba=[0.9, 0.8, 0.6, 0.6])

    def _subtree(self, root: int) -> set:
        m = self.model
        out = {root}
        for b in range(m.nbody):
            p = b
            while p > 0 and p not in out:
                p = m.body_parentid[p]
            if p in out:
                out.add(b)
        return out

    # ---------------------------------------------------------------- state
    def reset(self, q=None, *, advance: bool = False) -> SimState:
        """Initial configuration at rest; the scene's schedule restarts. Simulated
        time never goes back: with ``advance`` the reset state is stamped one
        control period after the last state, so no consumer sees dt <= 0 or takes
        it for a re-sent state."""
        m, d = self.model, self.data
        t_ns = getattr(self, 't_ns', 0) + (self.control_dt_ns if advance else 0)
        mujoco.mj_resetData(m, d)
        q0 = q if q is not None else (self.scene.initial_q if self.scene.initial_q is not None else self.desc.q_home)
        q0 = np.asarray(q0, dtype=float)
        if q0.shape != (self.n,) or not np.all(np.isfinite(q0)):
            raise ValueError(f'initial configuration must be {self.n} finite values, got {q0!r}')
        d.qpos[:self.n] = q0
        self.t_ns = t_ns
        self._t0_ns = t_ns
        self._tau = np.zeros(self.n)
        self._tau_ext = np.zeros(self.n)
        self._ee = np.zeros(6)
        self._queue = deque()
        self._tool_wrench = np.zeros(6)
        self._tool_wrench_on = False       # whether _tool_wrench has a non-zero entry
        self._tool_wrench_until = None     # t_ns at which a tool wrench with a lifetime falls to zero
        self._q_ok = q0.copy()             # the last state MuJoCo did not flag (restored on a flag)
        self._warn_seen = 0                # (mj_resetData cleared the warning counts)
        self._applied = False              # whether qfrc_applied holds a non-zero force
        self._head_pos = None
        self._tau_m = None                 # the lagged motor torque (torque_bandwidth_hz; None: no command yet)
        self._ft_rng = np.random.default_rng(self.scene.ft_noise_seed) if self._ft_noise is not None else None
        self._ball_pen = {}
        self._ball_s = None                # the mover's travel last written to mocap_pos
        if self.scene.head is not None:
            self.set_head(self.scene.head.position)
        self._place_ball()
        mujoco.mj_forward(m, d)
        self._mocap_ok = d.mocap_pos.copy()
        if self._elastic:
            # at rest, holding the arm: the springs already carry gravity, θ = q + g(q)/K
            self._theta = q0 + self.gravity(q0) / self._K
            self._dtheta = np.zeros(self.n)
        self.operator = None
        if self.scene.operator is not None:
            self.operator = Operator(self.scene.operator, self.scene.physics_dt, d.site_xpos[self._tool_site].copy())
        return self.state()

    def state(self) -> SimState:
        ee = self._ee
        return SimState(self.t_ns, self._q_view.copy(), self._dq_view.copy(), self._tau.copy(),
                        self._tau_ext.copy(), ee[:3].copy(), ee[3:].copy())

    @property
    def scene_time(self) -> float:
        """Seconds since the last reset (the scene schedule's clock)."""
        return (self.t_ns - self._t0_ns) * 1e-9

    # ---------------------------------------------------------------- inputs
    def set_head(self, position) -> None:
        if self.scene.head is None:
            return
        p = np.asarray(position, dtype=float)
        if p.shape != (3,) or not _finite3(p):
            raise ValueError(f'head position must be 3 finite values, got {position!r}')
        self.data.mocap_pos[self._head_mocap] = p

    def set_tool_wrench(self, force, torque=(0.0, 0.0, 0.0), *, lifetime: float = 0.0,
                        max_force: float = math.inf, max_torque: float = math.inf) -> None:
        """A wrench the scene (e.g. a simulated operator) applies at the tool point,
        world axes, until changed or, with ``lifetime`` > 0 [s], for that long
        (simulated time; then zero). Added to any scripted tool_force. Refused
        (ValueError, the old wrench kept) when not finite or when ‖force‖ >
        ``max_force`` [N] or ‖torque‖ > ``max_torque`` [Nm]."""
        w = np.concatenate([np.asarray(force, dtype=float), np.asarray(torque, dtype=float)])
        if w.shape != (6,) or not np.all(np.isfinite(w)):
            raise ValueError(f'tool wrench must be 6 finite values, got {w!r}')
        f, t = float(np.linalg.norm(w[:3])), float(np.linalg.norm(w[3:]))
        if f > max_force or t > max_torque:
            raise ValueError(f'tool wrench |F| = {f:.6g} N, |T| = {t:.6g} Nm beyond the limits {max_force} N, '
                             f'{max_torque} Nm')
        self._tool_wrench = w
        self._tool_wrench_on = bool(w.any())
        self._tool_wrench_until = self.t_ns + int(round(lifetime * 1e9)) if lifetime > 0 and w.any() else None

    def _place_ball(self):
        """The mover at the scene time: BallConfig.position's start + s · direction,
        written only when the travel s changed (it is constant outside the ramps)."""
        if self.scene.ball is not None:
            s = self.scene.ball.offset((self.t_ns - self._t0_ns) * 1e-9)   # at scene_time
            if s != self._ball_s:
                (x, y, z), (u, v, w) = self._ball_start, self._ball_dir
                c = self._ball_c           # element by element: no array built from the tuple
                c[0] = x + s * u
                c[1] = y + s * v
                c[2] = z + s * w
                self._ball_s = s

    # ---------------------------------------------------------------- physics
    def step(self, tau) -> SimState:
        """Apply ``tau`` (already sanitised) for one control period."""
        self.advance(tau)
        return self.state()

    def read_state(self, q: np.ndarray, dq: np.ndarray, tau: np.ndarray, tau_ext: np.ndarray) -> int:
        """The state `state` gives, written into the caller's (n,) arrays instead of a
        fresh SimState (for a loop that keeps its own rows: building the state costs
        ~5 µs a tick); returns t_ns. The F/T wrench is `wrench`."""
        # (x[...] = y: the same copy as x[:] = y, without building a slice, ~0.3 µs less)
        q[...] = self._q_view
        dq[...] = self._dq_view
        tau[...] = self._tau
        tau_ext[...] = self._tau_ext
        return self.t_ns

    def wrench(self) -> np.ndarray:
        """The state's F/T wrench [force; torque] (6,) (a fresh array; SimState's
        ee_force and ee_torque concatenated)."""
        return self._ee.copy()

    def _warnings(self) -> int:
        n, (a, b, c) = self._warn_num, self._warn_ids    # (a live view of MjData's warning counts)
        return int(n[a] + n[b] + n[c])

    def _check_stable(self) -> None:
        """After a control period: a state MuJoCo flagged as unstable (bad qpos,
        qvel or qacc; MuJoCo then resets the data to the model's reference, q = 0)
        is refused: the last unflagged configuration is restored at rest (a stop;
        the head and the ball where they were), counted in ``unstable`` with the
        reason in ``unstable_reason``. Else this state becomes the last good one."""
        if self._warnings() == self._warn_seen:
            self._q_ok[...] = self._q_view
            self._mocap_ok[...] = self._mocap_view
            return
        m, d = self.model, self.data
        names = [mujoco.mjtWarning(i).name for i in self._warn_ids if self._warn_num[i]]
        self.unstable += 1
        self.unstable_reason = (f'MuJoCo flagged the state at t={self.t_ns * 1e-9:.6f} s as unstable '
                                f'({", ".join(names)}); refused: the last good configuration restored at rest')
        t = d.time
        mujoco.mj_resetData(m, d)
        d.time = t
        d.qpos[:self.n] = self._q_ok
        d.mocap_pos[...] = self._mocap_ok
        self._tool_wrench[...] = 0.0
        self._tool_wrench_on = False
        self._applied = False
        mujoco.mj_forward(m, d)
        self._warn_seen = self._warnings()     # (mj_resetData cleared the counts)
        if self._elastic:                      # the drives at rest too, the springs carrying gravity
            self._theta = self._q_ok + self.gravity(self._q_ok) / self._K
            self._dtheta = np.zeros(self.n)
        self._tau_m = None
        self._tau_ext = np.zeros(self.n)
        self._ee = np.zeros(6)

    def advance(self, tau) -> None:
        """`step` without building the state (read it with `state` or `read_state`)."""
        m, d = self.model, self.data
        tau = np.asarray(tau, dtype=float)
        if self._tool_wrench_until is not None and self.t_ns >= self._tool_wrench_until:
            self._tool_wrench[...] = 0.0             # its lifetime is over
            self._tool_wrench_on = False
            self._tool_wrench_until = None
        if self._plain and not (self._tool_wrench_on or self._applied):
            # The common case in fewer steps: one physics step per period, no delay, no
            # scene force (qfrc_applied zero): the loop below with mj_step, its one pass.
            self._ctrl[...] = tau
            mujoco.mj_step(m, d)
            self._after_physics_step(None, None)
            self._tau = tau.copy()
            self._check_stable()
            return
        if self.scene.actuation_delay:
            # the command reaches the joints actuation_delay periods later; until the
            # first one does, the first command acts
            if not self._queue:
                self._queue.extend([tau.copy()] * self.scene.actuation_delay)
            self._queue.append(tau.copy())
            tau = self._queue.popleft()
        if self._ctrl is not None:
            self._ctrl[...] = tau
        else:
            d.ctrl[self._act] = tau
        ball = self.scene.ball is not None
        for _ in range(self.substeps):
            if self._per_substep:
                self._drive(tau)
            if not (self._scene_active or self._tool_wrench_on or self._applied):
                # No force to write between the two halves (qfrc_applied already zero):
                # mj_step is mj_step1 then mj_step2 (the same computation, in one call).
                mujoco.mj_step(m, d)
                ext = ee = None
            else:
                mujoco.mj_step1(m, d)
                ext, ee = self._scene_forces() if self._scene_active or self._tool_wrench_on else (None, None)
                # qfrc_applied is rewritten only when it changes (MuJoCo never writes it)
                if ext is not None:
                    self._qfrc_applied[:] = ext
                    self._applied = True
                elif self._applied:
                    self._qfrc_applied[:] = 0.0
                    self._applied = False
                mujoco.mj_step2(m, d)
            self._after_physics_step(ext, ee)
            if ball:
                self._place_ball()
        self._tau = tau.copy()
        self._check_stable()

    @property
    def motor_torque(self) -> np.ndarray:
        """The motor torque acting now [Nm]: the command after the torque loop's lag
        (torque_bandwidth_hz; the command itself without it)."""
        return (self._tau if self._tau_m is None else self._tau_m).copy()

    @property
    def motor_position(self) -> np.ndarray | None:
        """The motor-side angles θ [rad] of the elastic joints (None: rigid joints)."""
        return self._theta.copy() if self._elastic else None

    def _drive(self, tau: np.ndarray) -> None:
        """One physics step of the drives before MuJoCo's: the torque loop's
        first-order lag on the motor torque, then, with elastic joints, the spring
        torque τ_j = K (θ − q) + D (θ̇ − q̇) as the link's actuation and the motor side
        B θ̈ = τ_m − τ_j by semi-implicit Euler (the link side is MuJoCo's)."""
        if self._c_bw > 0:
            if self._tau_m is None:
                self._tau_m = tau.copy()       # until a command has come, the first one acts
            else:
                self._tau_m += self._c_bw * (tau - self._tau_m)
            tau_m = self._tau_m
        else:
            tau_m = tau
        if self._elastic:
            q, dq = self._q_view, self._dq_view
            tau_j = self._K * (self._theta - q) + self._Dj * (self._dtheta - dq)
            dt = self.scene.physics_dt
            self._dtheta = self._dtheta + dt * (tau_m - tau_j) / self._B
            self._theta = self._theta + dt * self._dtheta
            act = tau_j
        else:
            act = tau_m
        if self._ctrl is not None:
            self._ctrl[...] = act
        else:
            self.data.ctrl[self._act] = act

    def _after_physics_step(self, ext, ee) -> None:
        """The bookkeeping of one physics step, given the scene's generalised forces
        ``ext`` and their F/T wrench ``ee`` (None: none this step): the true external
        torque, the F/T sensor's reading, the clock. Contact forces exist only after
        mj_step2; kinematics are still those of mj_step1, i.e. of the state the forces
        acted at. Without MuJoCo contacts their parts are zero (and not computed)."""
        tau_ext = self._zeros_n if ext is None else ext[:self.n]
        raw = self._zeros_6 if ee is None else ee
        if self.data.ncon > 0:
            tau_ext = tau_ext + self._contact_torque()
            raw = raw + self._contact_wrench_on_tool(self._p_tool)
        self._tau_ext = tau_ext
        if self._ft_noise is not None:
            raw = raw + self._ft_noise * self._ft_rng.standard_normal(6)
        # the F/T sensor's first-order filter (a_ft = 0: ideal)
        a_ft = self._a_ft
        self._ee = raw if a_ft == 0.0 else a_ft * self._ee + (1.0 - a_ft) * raw
        self.t_ns += self.physics_dt_ns

    def _scene_forces(self):
        """Generalised forces of the ball spring and the tool force at the current
        kinematics (after mj_step1), and their part of the F/T sensor's wrench;
        (None, None) when the scene applies none this step."""
        m, d = self.model, self.data
        qfrc = ee = None
        p_tool = self._p_tool
        t = (self.t_ns - self._t0_ns) * 1e-9   # scene_time
        tf = self.scene.tool_force
        tf_on = tf is not None and tf.t_start <= t < tf.t_end
        if self._tool_wrench_on or tf_on or self.operator is not None:
            w = self._tool_wrench.copy()
            if tf_on:
                w[:3] += tf.force
                w[3:] += tf.torque
            mujoco.mj_jacSite(m, d, self._jacp, None, self._tool_site)
            if self.operator is not None:
                w[:3] += self.operator.force(t, p_tool, self._jacp @ self._qvel)
            wl = w.tolist()
            if any(wl):
                qfrc = self._jacp.T @ w[:3]
                if any(wl[3:]):
                    jacr = np.zeros((3, m.nv))
                    mujoco.mj_jacSite(m, d, None, jacr, self._tool_site)
                    qfrc += jacr.T @ w[3:]
                ee = w                     # the tool's part of the F/T wrench (w is ours)
        if self.scene.ball is not None:
            for f, point, body in self._ball_contacts():
                if qfrc is None:
                    qfrc = np.zeros(m.nv)
                    ee = np.zeros(6)
                mujoco.mj_jac(m, d, self._jacp, None, point, body)
                qfrc += np.dot(self._jacp.T, f)   # (np.dot: the same gemv as @, less dispatch)
                if body in self._sensor_bodies:
                    ee[:3] += f
                    ee[3:] += _cross3(point - p_tool, f)
        return qfrc, ee

    def _ball_contacts(self):
        """The ball as a linear spring: F = (k δ + b δ̇) n on the robot, δ the
        penetration depth into a robot geom, n from the ball's centre to the
        robot's surface point, applied at that point."""
        ball = self.scene.ball
        c = self._ball_c
        near = self._near
        # Broad phase over all robot geoms in one compiled pass: only geoms whose
        # bounding sphere reaches the ball get the exact (costly) mj_geomDistance.
        count = ball_near(self._geom_xpos, self._geom_ids, c, ball.radius, self._geom_rbound, near)
        if count == 0:
            self._ball_pen = {}
            return ()
        m, d = self.model, self.data
        g_ball, fromto, last = self._ball_geom, self._fromto, self._ball_pen
        k_s, k_d, dt = ball.stiffness, ball.damping, self.scene.physics_dt
        c0, c1, c2 = c.tolist()
        out = []
        seen = {}
        for k in near[:count].tolist():
            g = self._robot_geoms[k]
            dist = mujoco.mj_geomDistance(m, d, g_ball, g, 0.01, fromto)
            if dist >= 0.0:
                continue
            pen = -dist
            point = fromto[3:6].copy()
            # n = point − c, ‖n‖ and F = mag n / ‖n‖ on floats (the same operations as
            # numpy's on the 3-vectors, n·n summed in order)
            p0, p1, p2 = point.tolist()
            n0, n1, n2 = p0 - c0, p1 - c1, p2 - c2
            nn = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
            if nn < 1e-9:
                continue
            rate = (pen - last.get(g, pen)) / dt
            mag = max(0.0, k_s * pen + k_d * rate)
            seen[g] = pen
            out.append((np.array((mag * n0 / nn, mag * n1 / nn, mag * n2 / nn)), point, self._geom_body[k]))
        self._ball_pen = seen
        return out

    def _contact_torque(self) -> np.ndarray:
        """Joint torque of MuJoCo's contact constraint forces on the robot (the
        rows of efc_J for contacts; friction-loss and limit rows are internal)."""
        d = self.data
        nefc = d.nefc
        if nefc == 0 or d.ncon == 0:
            return np.zeros(self.n)
        rows = np.isin(d.efc_type[:nefc], _CONTACT_TYPES)
        if not rows.any():
            return np.zeros(self.n)
        J = d.efc_J[:nefc * self.model.nv].reshape(nefc, self.model.nv)
        return (J[rows].T @ d.efc_force[:nefc][rows])[:self.n]

    def _contact_wrench_on_tool(self, p_tool) -> np.ndarray:
        m, d = self.model, self.data
        w = np.zeros(6)
        for i in range(d.ncon):
            con = d.contact[i]
            b1, b2 = m.geom_bodyid[con.geom1], m.geom_bodyid[con.geom2]
            if b1 in self._sensor_bodies:
                sign = -1.0
            elif b2 in self._sensor_bodies:
                sign = 1.0
            else:
                continue
            mujoco.mj_contactForce(m, d, i, self._cforce)
            frame = con.frame.reshape(3, 3)
            f = sign * frame.T @ self._cforce[:3]
            w[:3] += f
            w[3:] += _cross3(con.pos - p_tool, f)
        return w

    # ---------------------------------------------------------------- helpers
    def _model_terms(self, q):
        """(g(q), M(q)) from MuJoCo's own model, on a scratch MjData."""
        gd = self._grav_data
        gd.qpos[:] = self.data.qpos
        gd.qpos[:self.n] = q
        gd.qvel[:] = 0.0
        mujoco.mj_fwdPosition(self.model, gd)
        mujoco.mj_fwdVelocity(self.model, gd)
        M = np.zeros((self.model.nv, self.model.nv))
        mujoco.mj_fullM(self.model, gd, M)
        return gd.qfrc_bias[:self.n].copy(), M[:self.n, :self.n]

    def gravity(self, q) -> np.ndarray:
        """g(q) from the simulator's own model."""
        return self._model_terms(q)[0]

    def safe_torque(self, rate: float) -> np.ndarray:
        """The bridge's own hold when no valid command is available: gravity
        compensation from the simulator's model and a damping that brakes every
        joint with the same time constant 1/rate, τ = g(q) − rate · M(q) q̇
        (a gravity-compensated damped stop). Scaling by M keeps the held torque
        stable over a control period for light distal links, where a fixed
        Nm s/rad gain would not be; rate is capped at 0.5 / control period."""
        d = self.data
        g, M = self._model_terms(d.qpos[:self.n])
        rate = min(float(rate), 0.5 / (self.control_dt_ns * 1e-9))
        tau = g - rate * (M @ d.qvel[:self.n])
        return np.clip(tau, -self.tau_max, self.tau_max)

    def tool_pose(self):
        d = self.data
        return d.site_xpos[self._tool_site].copy(), d.site_xmat[self._tool_site].reshape(3, 3).copy()
