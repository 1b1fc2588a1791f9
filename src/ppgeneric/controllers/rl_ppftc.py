"""RL-PPFTC: identifier-critic-actor prescribed-performance fault-tolerant control, for n joints.

Spec sections 3-7 (``shared/spec/rl_ppftc.md``); paper eqs. 6-30. Per control
step, with ``e = q - q_d`` (tangent space):

Step 1 (virtual velocity, eq. 23)::

    (z1, varpi, h) = transformation(t, e)              # z1' = varpi e' - h
    x1 = [z1, aleph, q_d, v_d]                         # per joint, 4-D
    alpha = -(k1 z1 + 1/2 W_A1.Omega1 + W_U1.Omega1) / varpi

Step 2 (fault-tolerant torque, eq. 28)::

    z2 = v - alpha
    x2 = [z2, aleph, q, v, v_d]                        # per joint, 5-D
    u = (C0 v + G0 + M0 (-k2 z2 - varpi z1 - 1/2 W_A2.Omega2 - W_U2.Omega2
                         - phi s(z2))) / xi_hat

(one RNEA on the nominal model), and the six weight laws of eqs. 20-24 and 30
integrated at the control rate (explicit Euler over the control period).

The critic and actor laws contain neither the error nor the cost: they are
linear decays (spec section 7b). From any start both weight sets decay to
zero at a rate of at least ``Gamma mu``; after about a second the controller
is backstepping plus identifiers plus the robust term. This class implements
the laws as written; :meth:`RLPPFTC.report` and the tests make the decay
visible rather than hiding it.

Where the spec departs from the paper, the spec is the default and the paper
an option (:meth:`RLPPFTC.paper`): per-joint robust gains (paper: one scalar
gain fed by ``||z2||_1``), ``tanh`` robust term (paper: ``sign``), clamping of
an error that reaches its envelope at 90 % of it, the virtual velocity
saturated to the joint velocity limits and anti-windup on the adaptive laws
(paper: unsaturated).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace
from typing import Any

import numpy as np
import pinocchio as pin
from pydantic import Field, field_validator

from ..drives import drive_loss
from ..model import Robot
from ..performance import ExponentialFunnel, Identity, PredefinedTimeTan, Transformation
from ..rbf import RBFFeatures, column_dot, gram_apply, halton_centres
from ..reference import RefSample
from .controller import Controller, NominalDynamics, State
from .registry import FloatOrList, Params, _arr, register

try:  # the compiled kernels are optional: the numpy path is the reference
    from . import _rl_io_kernels as _IO
    from . import _rl_kernels as _K

    _HAVE_NUMBA = True
except ImportError:  # pragma: no cover - numba missing
    _K = _IO = None
    _HAVE_NUMBA = False


@dataclass(frozen=True)
class RLPPFTCGains:
    """Gains and switches of RL-PPFTC (defaults: spec section 7; paper gains k1, k2, mu).

    Attributes:
        k1, k2: step-1 and step-2 feedback gains [1/s].
        mu: the actor-critic's ``mu`` (> 0).
        gamma_u1, gamma_u2: identifier learning rates.
        lambda_u: identifier leakage.
        gamma_a, gamma_c: actor and critic learning rates.
        gamma_phi, lambda_phi: robust gain adaptation rate and leakage.
        phi0: initial robust gain (>= 0).
        epsilon: width of ``tanh(z2/epsilon)`` [rad/s].
        critic_init, actor_init: initial critic and actor weights (every entry).
        r1, r2: centres of the step-1 and step-2 networks.
        width: RBF width ``b``.
        centre_box: centres spread over ``[-centre_box, centre_box]``.
        centre_seed: seed of the scrambled Halton centres.
        actor_critic: use the actor-critic terms (off: PPC / PPFTC baselines).
        robust: use the robust fault term ``phi s(z2)``.
        robust_fn: ``"tanh"`` (default) or ``"sign"`` (paper).
        robust_gain: ``"per_joint"`` (default) or ``"scalar"`` (paper).
        exact_feedforward: use the closed form ``U1 = -(varpi v_d + h)`` instead of learning it.
        command_filter: time constant [s] of a first-order filter giving
            ``alpha'`` explicitly (dynamic surface); 0 leaves ``alpha'`` to the identifier.
        velocity_saturation: clip ``alpha`` to the joint velocity limits.
        anti_windup: no adaptation in the direction that deepens a saturation.
        braking_limit: where torque limits are finite, also limit ``|alpha - v_d|``
            to ``sqrt(2 a_b |e|)``, the speed from which the joint can still stop
            within its error, with ``a_b = braking_margin (limit - |G0|) / M0_ii``
            (the arm cannot brake harder than its actuators allow).
        braking_margin: fraction of the available deceleration planned with.
        rearm: where a joint's error reaches ``clamp_fraction`` of its envelope,
            restart that joint's predefined-time envelope from the current error
            instead of clamping (the envelope starts unbounded, so the restarted
            one is valid for any error, and it is back at ``tan(aleph_inf)``
            ``T_d`` later). A clamped error freezes ``z1`` at a point where
            ``varpi`` is largest: the desired acceleration of a faulty joint then
            demands, through the off-diagonal terms of ``M0``, torques its
            lighter neighbours do not have, and they leave their envelopes too.
        torque_scaling: where the command exceeds the torque limits, scale the
            desired acceleration (keeping its direction in joint space) so that
            ``M0 w + C0 v + G0`` fits, instead of letting the plant clip each
            joint independently (which distorts the direction and couples the joints).
        saturation_partition: where a joint's command still exceeds its limit after the
            scaling (its bias alone does, e.g. a joint believed nearly ineffective), plan
            with what that joint can deliver: its command at the limit, ``xi_hat`` of it
            applied, and the other joints' torques from the partitioned dynamics with that
            joint's torque given (:class:`~.accommodated.PartitionedDynamics`), repeated
            while another joint saturates. Without it the other joints' torques carry
            ``M0_ij w_j`` for an acceleration ``w_j`` the joint cannot reach (issue 17:
            chain:10's stuck joint 8 demands 100 rad/s^2, 3-5 N m on its light last joint
            whose limit is 3 N m).
        drive_compensation: add the nominal drives' loss along the reference, ``f0(v_d) = D0 v_d +
            F0 tanh(v_d / v_c)`` (the viscous damping ``D0`` and Coulomb friction ``F0`` the nominal robot
            carries, ``robot.drives``; ``v_c`` = :data:`ppgeneric.drives.FRICTION_VELOCITY`), to the torque:
            ``u = (M0 w + C0 v + G0 + f0(v_d)) / xi_hat``. A feedforward of the reference velocity, not of
            the measured one: it closes no loop, so a plant whose damping or friction is below the nominal
            is not left with a negative one (``f0(v)`` of the measured ``v`` was measured: it limit-cycles on a
            UR5 seed, the elbow's 200 N m s/rad and ``F0 / v_c`` = 500 N m s/rad near rest, sampled at 1 kHz);
            the loss of the deviation ``v - v_d`` stays the damping it physically is. Off (the family's
            default) the second identifier and the robust term must learn the loss, up to 59 N m at the UR5's
            elbow along the reference, and drift (docs/arms.md, "Comparison controllers on any arm"). On in
            ``rl_ppftc``'s ``--robot`` defaults only.
    """

    k1: float = 30.0
    k2: float = 20.0
    mu: float = 2.7
    gamma_u1: float = 5.0
    gamma_u2: float = 20.0
    lambda_u: float = 0.01
    gamma_a: float = 2.0
    gamma_c: float = 1.0
    gamma_phi: float = 2.0
    lambda_phi: float = 0.1
    phi0: float = 0.0
    epsilon: float = 0.05
    critic_init: float = 0.5
    actor_init: float = 0.5
    r1: int = 21
    r2: int = 28
    width: float = 2.0
    centre_box: float = np.pi
    centre_seed: int = 0
    actor_critic: bool = True
    robust: bool = True
    robust_fn: str = "tanh"
    robust_gain: str = "per_joint"
    exact_feedforward: bool = False
    command_filter: float = 0.0
    velocity_saturation: bool = True
    anti_windup: bool = True
    braking_limit: bool = True
    braking_margin: float = 0.5
    torque_scaling: bool = True
    rearm: bool = True
    saturation_partition: bool = True
    drive_compensation: bool = False

    def __post_init__(self) -> None:
        positive = ("k1", "k2", "mu", "gamma_u1", "gamma_u2", "gamma_a", "gamma_c", "gamma_phi", "epsilon", "width", "centre_box")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"RL-PPFTC gain {name} must be > 0, got {getattr(self, name)}")
        for name in ("lambda_u", "lambda_phi", "phi0", "command_filter"):
            if getattr(self, name) < 0:
                raise ValueError(f"RL-PPFTC gain {name} must be >= 0, got {getattr(self, name)}")
        if self.r1 < 1 or self.r2 < 1:
            raise ValueError("RL-PPFTC needs r1, r2 >= 1 centres")
        if self.robust_fn not in ("tanh", "sign"):
            raise ValueError(f"robust_fn must be 'tanh' or 'sign', got {self.robust_fn!r}")
        if self.robust_gain not in ("per_joint", "scalar"):
            raise ValueError(f"robust_gain must be 'per_joint' or 'scalar', got {self.robust_gain!r}")


#: The spec document's choices (``preset = "spec"``) where today's defaults depart from them:
#: the error clamped at its envelope and each joint's torque clipped by the plant.
SPEC_SWITCHES = dict(torque_scaling=False, rearm=False, saturation_partition=False)

#: The framework's design (``preset = "default"``) where it departs from :class:`RLPPFTCGains`'
#: field defaults (the spec's RL-PPFTC): the first layer's feedforward in closed form,
#: ``U1 = -(varpi v_d + h)``, which needs only the reference velocity and the error
#: transformation, both known to the controller, instead of learning it with the first identifier.
#: Learned, it lags the reference by ``1/k1`` = 33 ms on every joint (docs/task_space.md: 1.9 mm on
#: the Panda's circle, 0.25 mm in closed form). Measured before it became the default (docs/arms.md,
#: "Feedforward"): 8 arms, fault-free over 10 plant seeds and 7 fault modes on 3 joints each.
DEFAULT_SWITCHES = dict(exact_feedforward=True)

#: The paper's own choices where the spec departs from it.
PAPER_SWITCHES = dict(
    robust_fn="sign", robust_gain="scalar", velocity_saturation=False, anti_windup=False, braking_limit=False, torque_scaling=False,
    rearm=False, saturation_partition=False,
)


class RLPPFTC(Controller):
    """RL-PPFTC for an n-joint arm (spec sections 3-7).

    Args:
        robot: nominal robot.
        transformation: error transformation (default: predefined-time ``tan``
            with ``T_d``, ``aleph_inf``, ``kappa``, ``clamp_fraction``).
        gains: :class:`RLPPFTCGains`.
        T_d, aleph_inf, kappa, clamp_fraction: of the default transformation.
        effectiveness_belief: ``xi_hat`` per joint (default 1, fault-agnostic),
            clipped to ``[xi_min, 1]``; a fault estimator may update it
            (:meth:`set_effectiveness`).
        xi_min: lower clip of the belief.
        velocity_limit: ``alpha`` saturation [rad/s]; default the URDF's
            velocity limits (missing ones: no saturation).
        torque_limit: the actuator limits the controller is told [N m], used
            for anti-windup and the saturation report.
    """

    name = "rl_ppftc"

    def __init__(
        self,
        robot: Robot,
        transformation: Transformation | None = None,
        gains: RLPPFTCGains | None = None,
        T_d: float = 2.0,
        aleph_inf: float | np.ndarray = 0.78,
        kappa: float = 2.0,
        clamp_fraction: float = 0.9,
        effectiveness_belief: np.ndarray | float | None = None,
        xi_min: float = 0.05,
        velocity_limit: np.ndarray | float | None = None,
        torque_limit: np.ndarray | float | None = None,
        backend: str = "auto",
    ) -> None:
        super().__init__(robot, torque_limit)
        n = self.n
        self.gains = gains or RLPPFTCGains()
        drives = getattr(robot, "drives", None)
        #: the nominal drives' (D0, F0) of the loss feedforward (gains ``drive_compensation``), or None: no feedforward
        self._drive_loss = None
        if self.gains.drive_compensation and drives is not None and (np.any(drives.damping) or np.any(drives.friction)):
            self._drive_loss = (np.asarray(drives.damping, dtype=float).reshape(n).copy(),
                                np.asarray(drives.friction, dtype=float).reshape(n).copy())
        self.transformation = transformation or PredefinedTimeTan(n, T_d, aleph_inf, kappa, clamp_fraction)
        g = self.gains
        self.feat1 = RBFFeatures(halton_centres(g.r1, 4, -g.centre_box, g.centre_box, g.centre_seed), g.width)
        self.feat2 = RBFFeatures(halton_centres(g.r2, 5, -g.centre_box, g.centre_box, g.centre_seed + 1), g.width)
        if not 0 < xi_min <= 1:
            raise ValueError(f"xi_min must be in (0, 1], got {xi_min}")
        self.xi_min = float(xi_min)
        self._xi_default = np.ones(n) if effectiveness_belief is None else np.broadcast_to(np.asarray(effectiveness_belief, float), (n,)).copy()
        if velocity_limit is None:
            vl = robot.velocity_limit.copy()
            vl[(vl <= 0) | ~np.isfinite(vl)] = np.inf
        else:
            vl = np.broadcast_to(np.asarray(velocity_limit, float), (n,)).copy()
        self.velocity_limit = vl
        #: per joint: braking needs a finite torque limit (issue 14: one unlimited joint no longer turns it off on all)
        self._brakes = np.isfinite(self.torque_limit)
        self._limited = bool(np.any(self._brakes))
        if backend not in ("auto", "numba", "numpy"):
            raise ValueError(f"backend must be 'auto', 'numba' or 'numpy', got {backend!r}")
        compiled_ok = isinstance(self.transformation, (PredefinedTimeTan, ExponentialFunnel, Identity))
        if backend == "numba" and not compiled_ok:
            raise ValueError("the numba backend compiles the predefined-time tan, exponential funnel and identity transformations only")
        self.backend = "numba" if (backend == "numba" or (backend == "auto" and compiled_ok and _HAVE_NUMBA)) else "numpy"
        self._alloc()

    # ------------------------------------------------------------------ presets
    @classmethod
    def paper(cls, robot: Robot, gains: RLPPFTCGains | None = None, **kw) -> "RLPPFTC":
        """The paper's own choices: scalar robust gain, ``sign``, no saturation handling."""
        return cls(robot, gains=replace(gains or RLPPFTCGains(), **PAPER_SWITCHES), **kw)

    # ------------------------------------------------------------------ state
    def _alloc(self) -> None:
        n, g = self.n, self.gains
        self.W_U1 = np.zeros((g.r1, n))
        self.W_C1 = np.full((g.r1, n), g.critic_init if g.actor_critic else 0.0)
        self.W_A1 = np.full((g.r1, n), g.actor_init if g.actor_critic else 0.0)
        self.W_U2 = np.zeros((g.r2, n))
        self.W_C2 = np.full((g.r2, n), g.critic_init if g.actor_critic else 0.0)
        self.W_A2 = np.full((g.r2, n), g.actor_init if g.actor_critic else 0.0)
        self.phi = np.full(n, g.phi0)
        self.xi_hat = np.clip(self._xi_default, self.xi_min, 1.0)
        self._xi_changed = True
        self.index1 = np.zeros(n)  # performance index of step 1, paper Fig. 10
        self.index2 = np.zeros(n)
        self.alpha_f = None
        self._tel: dict[str, np.ndarray] = {}
        self._episodes: list[dict] = []
        self._open: dict[int, dict] = {}
        self._clamped_samples = np.zeros(n, dtype=int)
        self._alpha_sat_steps = np.zeros(n, dtype=int)
        self._torque_sat_steps = np.zeros(n, dtype=int)
        self._steps = 0
        self._t_last = 0.0
        self._rearms: list[dict] = []
        self._can_rearm = self.gains.rearm and isinstance(self.transformation, PredefinedTimeTan)
        if isinstance(self.transformation, PredefinedTimeTan):
            self.transformation.reset()
        if self.backend == "numba":
            self._alloc_buffers()

    def _alloc_buffers(self) -> None:
        """Packed buffers of the compiled path; the weights become views into them."""
        n, g = self.n, self.gains
        R = _K.R
        self._V = np.zeros((len(_K.ROWS), n))
        self._B = np.zeros((4, n), dtype=np.bool_)
        self._I = np.zeros((3, n), dtype=np.int64)
        self._W1 = np.stack([self.W_U1, self.W_C1, self.W_A1])
        self._W2 = np.stack([self.W_U2, self.W_C2, self.W_A2])
        self.W_U1, self.W_C1, self.W_A1 = self._W1
        self.W_U2, self.W_C2, self.W_A2 = self._W2
        V = self._V
        V[R["phi"]] = self.phi
        V[R["vlim"]] = self.velocity_limit
        tr = self.transformation
        tan = isinstance(tr, PredefinedTimeTan)
        if tan:
            V[R["aleph_inf"]] = tr.angle.aleph_inf
        V[R["u_lim"]] = self.torque_limit
        V[R["xi_hat"]] = self.xi_hat
        if hasattr(tr, "t0"):  # the predefined-time envelope's per-joint start (the funnel and the identity have none)
            V[R["t0"]] = tr.t0
            tr.t0 = V[R["t0"]]  # one array: a restart in either path is seen by both
        self.phi, self.index1, self.index2 = V[R["phi"]], V[R["index1"]], V[R["index2"]]
        self._clamped_samples, self._alpha_sat_steps, self._torque_sat_steps = self._I
        self._X1, self._X2 = np.zeros((n, 4)), np.zeros((n, 5))
        self._Om1, self._Om2 = np.zeros((g.r1, n)), np.zeros((g.r2, n))
        self._norms = np.zeros((6, n))
        self._P = np.array([g.k1, g.k2, g.epsilon, self.transformation.clamp_fraction, g.command_filter or 1.0, self.dt,
                            g.gamma_u1, g.gamma_u2, g.lambda_u, g.gamma_a, g.gamma_c, g.mu, g.gamma_phi, g.lambda_phi,
                            self.feat1._inv_b2, self.feat2._inv_b2,
                            0.0, tr.angle.T_d if tan else 1.0, tr.angle.kappa if tan else 2.0, g.braking_margin])
        self._F = np.array([g.exact_feedforward, g.actor_critic, g.robust, g.robust_fn == "sign", g.velocity_saturation,
                            g.braking_limit and self._limited, False, g.robust_gain == "scalar", g.anti_windup,
                            g.command_filter > 0, not tan], dtype=np.int64)
        self._IO = np.array([R[k] for k in _IO.IO_ROWS], dtype=np.int64)
        self._transform_kind = "tan" if tan else ("funnel" if isinstance(tr, ExponentialFunnel) else "identity")
        self._brake = bool(self._F[5])
        self._live_of = None
        self._clamped_i8 = np.zeros(n, dtype=np.int8)
        self._none_clamped = bytes(n)  # B[0].tobytes() with no joint clamped
        self._rows = {k: V[R[k]] for k in _K.ROWS}
        self._c1, self._c2 = self.feat1.centres, self.feat2.centres
        self._tel = {
            "z1": self._rows["z1"],
            "z2": self._rows["z2"],
            "alpha": self._rows["alpha"],
            "envelope": self._rows["bound"],
            "weight_norms": self._norms,
            "robust_gain": self.phi,
            "index1": self.index1,
            "index2": self.index2,
            "xi_hat": self.xi_hat,
            "clamped": self._clamped_i8,
        }

    def reset(self, t0: float, state: State, dt: float) -> None:
        """Start a run afresh: initial weights, robust gain, belief, counters, and the control period ``dt`` [s]."""
        super().reset(t0, state, dt)
        self._alloc()

    def set_effectiveness(self, xi_hat: np.ndarray) -> None:
        self.xi_hat = np.clip(np.asarray(xi_hat, dtype=float), self.xi_min, 1.0)
        self._xi_changed = True
        if "xi_hat" in self._tel:
            self._tel["xi_hat"] = self.xi_hat

    # ------------------------------------------------------------------ step
    def compute(self, t: float, state: State, ref: RefSample) -> np.ndarray:
        if self.backend == "numba":
            return self._compute_compiled(t, state, ref)
        return self._compute_numpy(t, state, ref)

    def _compute_compiled(self, t: float, state: State, ref: RefSample, mass_gravity_fresh: bool = False,
                          copy: bool = True) -> np.ndarray:
        """The same step as :meth:`_compute_numpy`, its arithmetic in numba kernels.

        ``mass_gravity_fresh``: ``self.dyn.data`` already holds ``M0`` and ``G0`` at ``state.q`` (the
        accommodation's diagnoser evaluated them this sample in the same data), so ``crba`` and the gravity
        are not evaluated again (the same ``q``: the same numbers). ``copy=False``: return the packed row
        of the command itself (valid until the next step).
        """
        g, dyn, rows, V, B, P, F = self.gains, self.dyn, self._rows, self._V, self._B, self._P, self._F
        q, v = state.q, state.v
        e = rows["e"]
        model, data = dyn.model, dyn.data
        if dyn is not self._live_of:  # views of Pinocchio's outputs in this dynamics' data (stable while it lives)
            self._live_of, self._live = dyn, (data.g, data.M, data.tau)
        live_g, live_M, live_tau = self._live
        brake = self._brake
        if dyn.flat:  # inputs straight from the state, the reference and Pinocchio's live data
            if brake and not mass_gravity_fresh:  # braking limit needs the nominal G0 and diag(M0)
                pin.computeGeneralizedGravity(model, data, q)
                pin.crba(model, data, q)
            _IO.load(V, self._IO, q, v, ref.q, ref.v, live_g, live_M, brake)
        else:
            e[:] = dyn.error(q, ref.q)
            rows["v"][:] = v
            rows["vd"][:] = ref.v
            rows["qd_t"][:] = dyn.tangent(ref.q)
            rows["q_t"][:] = dyn.tangent(q)
            if brake:
                if mass_gravity_fresh:
                    rows["gravity"][:] = live_g
                    rows["m_diag"][:] = live_M.diagonal()
                else:
                    rows["gravity"][:] = dyn.gravity(q)
                    rows["m_diag"][:] = dyn.mass_diagonal(q)
        if self._steps == 0:
            self.transformation.check_initial(e)
            P[5] = self.dt
        if self._xi_changed:
            rows["xi_hat"][:] = self.xi_hat
            self._xi_changed = False
        P[16] = t
        kind = self._transform_kind
        if kind == "funnel":
            tr = self.transformation
            _IO.funnel(V, self._IO, B, t, tr.rho0, tr.rho_inf, tr.rate, tr.clamp_fraction, float(np.exp(-tr.rate * t)))
        elif kind == "identity":
            _IO.identity(V, self._IO, B)
        filt = g.command_filter > 0
        if filt:  # (else F[6] stays 0)
            F[6] = self._steps > 0
        W1, W2, c1, c2, X1, X2, O1, O2 = self._W1, self._W2, self._c1, self._c2, self._X1, self._X2, self._Om1, self._Om2
        n_viol = _K.packed_pre(V, B, P, F, W1, W2, c1, c2, X1, X2, O1, O2)
        if self._can_rearm and B[0].tobytes() != self._none_clamped:  # B[0].any(), without a numpy reduction
            self._rearm(t, e, B[0].copy())
            n_viol = _K.packed_pre(V, B, P, F, W1, W2, c1, c2, X1, X2, O1, O2)
        if filt and self._steps == 0:  # the filter starts at the first virtual velocity
            rows["alpha_f"][:] = rows["alpha"]
            F[6] = 1
            n_viol = _K.packed_pre(V, B, P, F, W1, W2, c1, c2, X1, X2, O1, O2)
        if n_viol or self._open:
            self._track_envelope(t, e, rows["bound"], B[1])
        ff = None if self._drive_loss is None else self.drive_feedforward(ref.v)
        if type(dyn) is NominalDynamics:
            pin.rnea(model, data, q, v, rows["w"])
            saturated = _IO.finish(V, B, self._IO, live_tau if ff is None else live_tau + ff)
        else:  # e.g. the partitioned dynamics of a dead joint (accommodation)
            tau = dyn.inverse_dynamics(q, v, rows["w"])
            rows["u"][:] = tau if ff is None else tau + ff
            saturated = _K.finish_torque(V, B)
        if saturated:
            rows["u"][:] = self._saturated(q, v, rows["w"], rows["u"], ff)
        _K.packed_adapt(V, B, self._I, P, F, W1, W2, O1, O2, self._norms)
        bufs = self._tel_bufs
        if bufs is not None:
            if self._tel_block is not None:
                _IO.record_packed(self.telemetry_row, V, self._IO, B, self._norms, self._tel_block, bufs[-1])
            else:
                _IO.record(self.telemetry_row, V, self._IO, B, self._norms, *bufs)
        else:
            self._clamped_i8[:] = B[0]
        self._steps += 1
        self._t_last = t
        return rows["u"].copy() if copy else rows["u"]

    # ------------------------------------------------------------------ telemetry buffers
    _TEL_KEYS = ("z1", "z2", "alpha", "envelope", "robust_gain", "index1", "index2", "xi_hat", "clamped", "weight_norms")
    _tel_bufs: tuple | None = None

    def telemetry_layout(self) -> dict[str, tuple[int, ...]] | None:
        if self.backend != "numba":
            return None
        n = self.n
        return {k: ((6, n) if k == "weight_norms" else (n,)) for k in self._TEL_KEYS}

    _tel_block: np.ndarray | None = None

    def bind_telemetry(self, buffers: dict[str, np.ndarray] | None) -> None:
        self._tel_bufs = None if buffers is None else tuple(buffers[k] for k in self._TEL_KEYS)
        self._tel_block = None
        if buffers is not None:  # the nine (K, n) signals as rows of one block: one kernel argument
            base = buffers["z1"].base
            rows = self._TEL_KEYS[:-1]
            if (isinstance(base, np.ndarray) and base.ndim == 3 and base.shape[0] == len(rows) and base.flags.c_contiguous
                    and all(np.shares_memory(buffers[k], base) and buffers[k].ctypes.data == base[i].ctypes.data
                            and buffers[k].shape == base[i].shape for i, k in enumerate(rows))):
                self._tel_block = base
        if buffers is None:
            self._clamped_i8[:] = self._B[0]

    def _compute_numpy(self, t: float, state: State, ref: RefSample) -> np.ndarray:
        """Reference implementation: vectorised numpy, one allocation per intermediate."""
        g, dt, dyn = self.gains, self.dt, self.dyn
        q, v = state.q, state.v
        e = dyn.error(q, ref.q)
        if self._steps == 0:
            self.transformation.check_initial(e)
        tr = self.transformation(t, e)
        if self._can_rearm and np.any(tr.clamped):
            self._rearm(t, e, tr.clamped)
            tr = self.transformation(t, e)
        z1, varpi, h = tr.z1, tr.varpi, tr.h
        self._track_envelope(t, e, tr.bound, tr.violated)
        self._clamped_samples += tr.clamped

        # ---- step 1: virtual velocity
        q_d = dyn.tangent(ref.q)
        X1 = np.column_stack((z1, tr.angle, q_d, ref.v))
        Om1 = self.feat1(X1)
        U1 = -(varpi * ref.v + h) if g.exact_feedforward else column_dot(self.W_U1, Om1)
        A1 = column_dot(self.W_A1, Om1) if g.actor_critic else 0.0
        alpha_raw = -(g.k1 * z1 + 0.5 * A1 + U1) / varpi
        alpha = alpha_raw
        if g.braking_limit and self._limited:
            M = dyn.mass(q)
            room = np.where(self._brakes, np.maximum(self.torque_limit - np.abs(dyn.gravity(q)), 0.0), 0.0)
            a_b = g.braking_margin * room / np.diag(M)
            vb = np.where(self._brakes, np.sqrt(2.0 * a_b * np.abs(e)), np.inf)
            alpha = np.clip(alpha, ref.v - vb, ref.v + vb)
        if g.velocity_saturation:
            alpha = np.clip(alpha, -self.velocity_limit, self.velocity_limit)
        alpha_sat = alpha != alpha_raw
        if g.command_filter > 0:
            if self.alpha_f is None:
                self.alpha_f = alpha.copy()
            alpha_dot = (alpha - self.alpha_f) / g.command_filter
            alpha_used = self.alpha_f
        else:
            alpha_dot = 0.0
            alpha_used = alpha

        # ---- step 2: fault-tolerant torque
        z2 = v - alpha_used
        X2 = np.column_stack((z2, tr.angle, dyn.tangent(q), v, ref.v))
        Om2 = self.feat2(X2)
        U2 = column_dot(self.W_U2, Om2)
        A2 = column_dot(self.W_A2, Om2) if g.actor_critic else 0.0
        if g.robust:
            s = np.tanh(z2 / g.epsilon) if g.robust_fn == "tanh" else np.sign(z2)
            robust = self.phi * s
        else:
            s = np.zeros(self.n)
            robust = 0.0
        w = alpha_dot - g.k2 * z2 - varpi * z1 - 0.5 * A2 - U2 - robust
        ff = self.drive_feedforward(ref.v)
        tau = dyn.inverse_dynamics(q, v, w)
        u = (tau if ff is None else tau + ff) / self.xi_hat
        u_sat = np.abs(u) > self.torque_limit
        if np.any(u_sat):
            u = self._saturated(q, v, w, u, ff)

        # ---- adaptation (explicit Euler over the control period)
        if not g.exact_feedforward:
            dW = dt * g.gamma_u1 * (Om1 * z1[None, :] - g.lambda_u * self.W_U1)
            if g.anti_windup and np.any(alpha_sat):
                # alpha grows when U1 falls: block the direction that deepens the saturation
                dU = column_dot(dW, Om1)
                deepen = alpha_sat & (np.sign(-dU) == np.sign(alpha_raw - alpha))  # the saturated side
                dW[:, deepen] = 0.0
            self.W_U1 += dW
        dW = dt * g.gamma_u2 * (Om2 * z2[None, :] - g.lambda_u * self.W_U2)
        dphi = None
        if g.robust:
            if g.robust_gain == "per_joint":
                dphi = dt * g.gamma_phi * (np.abs(z2) - g.lambda_phi * self.phi)
            else:
                dphi = np.full(self.n, dt * g.gamma_phi * (np.abs(z2).sum() - g.lambda_phi * self.phi[0]))
        if g.anti_windup and np.any(u_sat):
            # diagonal approximation: joint i's own adaptation moves u_i through M0_ii > 0
            sgn = np.sign(u)
            deepen = u_sat & (np.sign(-column_dot(dW, Om2)) == sgn)
            dW[:, deepen] = 0.0
            if dphi is not None:
                deepen_phi = u_sat & (np.sign(-dphi * s) == sgn) & (dphi != 0)
                if g.robust_gain == "per_joint":
                    dphi[deepen_phi] = 0.0
                elif np.any(deepen_phi):
                    dphi[:] = 0.0
        self.W_U2 += dW
        if dphi is not None:
            self.phi = np.maximum(self.phi + dphi, 0.0)
        if g.actor_critic:
            for W_C, W_A, Om in ((self.W_C1, self.W_A1, Om1), (self.W_C2, self.W_A2, Om2)):
                dC = -dt * g.gamma_c * gram_apply(Om, W_C, g.mu)
                dA = -dt * gram_apply(Om, g.gamma_a * (W_A - W_C) + g.gamma_c * W_C, g.mu)
                W_C += dC
                W_A += dA
        if g.command_filter > 0:
            self.alpha_f = self.alpha_f + dt * alpha_dot

        # ---- bookkeeping
        self.index1 += dt * (z1 * z1 + alpha * alpha)
        self.index2 += dt * (z2 * z2 + u * u)
        self._alpha_sat_steps += alpha_sat
        self._torque_sat_steps += u_sat
        self._steps += 1
        self._t_last = t
        self._tel = {
            "z1": z1,
            "z2": z2,
            "alpha": alpha,
            "envelope": tr.bound,
            "weight_norms": self._weight_norms(),
            "robust_gain": self.phi.copy(),
            "index1": self.index1.copy(),
            "index2": self.index2.copy(),
            "xi_hat": self.xi_hat.copy(),
            "clamped": tr.clamped.astype(np.int8),
        }
        return u

    def drive_feedforward(self, v_d: np.ndarray) -> np.ndarray | None:
        """``f0(v_d) = D0 v_d + F0 tanh(v_d / v_c)`` [N m], the nominal drives' loss along the reference
        (gains ``drive_compensation``); None when off or the robot has no drive loss."""
        if self._drive_loss is None:
            return None
        return drive_loss(*self._drive_loss, v_d)

    def _rearm(self, t: float, e: np.ndarray, joints: np.ndarray) -> None:
        """Restart the envelope of ``joints`` at ``t`` (gains ``rearm``) and record it."""
        self.transformation.rearm(joints, t)
        names = self.robot.joint_names
        for i in np.flatnonzero(joints):
            if len(self._rearms) < 1000:
                self._rearms.append({"joint": names[i], "t": float(t), "error": float(e[i])})

    def _saturated(self, q: np.ndarray, v: np.ndarray, w: np.ndarray, u: np.ndarray, ff: np.ndarray | None) -> np.ndarray:
        """The command ``u`` (some joint over its limit) after the torque scaling and the saturation partition
        (gains ``torque_scaling``, ``saturation_partition``); ``ff``: the drive-loss feedforward in ``u``, or None."""
        g = self.gains
        if g.torque_scaling:
            h = self.dyn.nonlinear(q, v)
            hv = (h if ff is None else h + ff) / self.xi_hat
            u = hv + self._fit_scale(u - hv, hv) * (u - hv)
        if g.saturation_partition:
            u = self._partition_saturated(q, v, w, u, ff)
        return u

    def _partition_saturated(self, q: np.ndarray, v: np.ndarray, w: np.ndarray, u: np.ndarray,
                             ff: np.ndarray | None = None) -> np.ndarray:
        """The command with every joint still over its limit planned at the limit (gain ``saturation_partition``).

        The saturated set ``S`` starts as the joints with ``|u| > limit``; each is expected to
        apply ``xi_hat`` of ``sign(u) limit`` (its own command is kept: over the limit, the plant
        applies the limit either way). The other actuated joints' torques are
        the partitioned inverse dynamics of ``w`` with ``S`` passive under that torque (with the current
        dynamics' own passive and locked joints kept), divided by ``xi_hat``. A joint that then exceeds
        its limit joins ``S``; at most ``n`` passes. With every actuated joint saturated, the command is
        the clipped one. ``ff``: the drive-loss feedforward in ``u`` (gains ``drive_compensation``), or None.
        """
        from .accommodated import PartitionedDynamics  # a controller module, imported only on this rare path

        dyn, lim, xi = self.dyn, self.torque_limit, self.xi_hat
        n = self.n
        passive0 = np.asarray(getattr(dyn, "passive", np.zeros(n, dtype=bool)), dtype=bool)
        locked0 = np.asarray(getattr(dyn, "locked", np.zeros(n, dtype=bool)), dtype=bool)
        actuated = ~passive0 & ~locked0
        tau_pass = np.zeros(n)
        if passive0.any():
            tau_pass[passive0] = dyn.passive_torque
        u = np.array(u, dtype=float)
        over = lim * (1.0 + 1e-9)  # the scaling fits joints *to* their limit: only what it could not fit counts
        S = actuated & (np.abs(u) > over)
        for _ in range(n):
            if not S.any() or not (actuated & ~S).any():
                break
            applied = xi[S] * (np.sign(u[S]) * lim[S])
            tau_pass[S] = applied if ff is None else applied - ff[S]  # what is left after the drive loss
            part = PartitionedDynamics(self.robot, passive0 | S, tau_pass, locked=locked0)
            tau = part.inverse_dynamics(q, v, w)
            new = (tau if ff is None else tau + ff) / xi
            new[S] = u[S]  # its own command is kept: the plant applies its limit either way
            new[~actuated] = u[~actuated]
            u = new
            more = actuated & ~S & (np.abs(u) > over)
            if not more.any():
                break
            S |= more
        return u

    def _fit_scale(self, b: np.ndarray, c: np.ndarray) -> float:
        """Largest ``s`` in [0, 1] with ``|c + s b| <= limit`` for every joint that can fit."""
        lim = self.torque_limit
        with np.errstate(divide="ignore", invalid="ignore"):
            upper = np.where(b > 0, (lim - c) / b, np.where(b < 0, (-lim - c) / b, np.inf))
        upper = upper[np.abs(c) < lim]  # a joint whose bias alone exceeds its limit cannot fit
        return float(np.clip(upper.min(), 0.0, 1.0)) if upper.size else 0.0

    WEIGHT_NAMES = ("U1", "C1", "A1", "U2", "C2", "A2")

    def _weight_norms(self) -> np.ndarray:
        """(6, n) per-joint norms of ``W_U1, W_C1, W_A1, W_U2, W_C2, W_A2`` (paper Fig. 9)."""
        return np.stack([np.linalg.norm(W, axis=0) for W in (self.W_U1, self.W_C1, self.W_A1, self.W_U2, self.W_C2, self.W_A2)])

    # ------------------------------------------------------------------ envelope
    def _track_envelope(self, t: float, e: np.ndarray, bound: np.ndarray, violated: np.ndarray) -> None:
        """Record each episode of an error at or beyond its envelope (onset, end, worst size)."""
        if not (self._open or violated.any()):
            return
        for i in range(self.n):
            ep = self._open.get(i)
            if violated[i]:
                ratio = float(abs(e[i]) / bound[i])
                if ep is None:
                    ep = {"joint": self.robot.joint_names[i], "t_start": float(t), "t_end": None, "max_ratio": ratio, "max_error": float(abs(e[i]))}
                    self._open[i] = ep
                    self._episodes.append(ep)
                else:
                    ep["max_ratio"] = max(ep["max_ratio"], ratio)
                    ep["max_error"] = max(ep["max_error"], float(abs(e[i])))
            elif ep is not None:
                self._open.pop(i)["t_end"] = float(t)

    # ------------------------------------------------------------------ outputs
    def telemetry(self) -> dict[str, np.ndarray]:
        return self._tel

    def report(self) -> dict:
        names = self.robot.joint_names
        return {
            "gains": asdict(self.gains),
            "envelope": {
                "violations": len(self._episodes),
                "episodes": self._episodes,
                "clamped_samples": dict(zip(names, self._clamped_samples.tolist())),
                "clamp_fraction": self.transformation.clamp_fraction,
                "rearms": list(self._rearms),
            },
            "saturation": {
                "alpha_saturated_s": dict(zip(names, (self._alpha_sat_steps * self.dt).tolist())),
                "torque_saturated_s": dict(zip(names, (self._torque_sat_steps * self.dt).tolist())),
            },
            "final_weight_norms": {k: v.tolist() for k, v in zip(self.WEIGHT_NAMES, self._weight_norms())},
            "backend": self.backend,
            "final_robust_gain": self.phi.tolist(),
        }


# --------------------------------------------------------------------------- registration


_GAIN_FIELDS = {f.name for f in fields(RLPPFTCGains)}

#: Centres of one RBF network at most (``r1``, ``r2``); the same cap as ``ppgeneric.fields.MAX_RBF_CENTRES``.
MAX_RBF_CENTRES = 1_000


#: Envelope defaults per preset: ``aleph_inf`` [rad] and ``clamp_fraction``. ``"default"`` is the
#: one set that holds on every arm (docs/arms.md): a steady envelope of tan(0.2) = 0.2 rad, the
#: envelope restarted where the error reaches 70 % of it; ``"spec"`` and ``"paper"``: the paper's
#: tan(0.78) = 0.99 rad, clamped at 90 %.
PRESET_ENVELOPE = {"default": (0.2, 0.7), "spec": (0.78, 0.9), "paper": (0.78, 0.9)}


class RLPPFTCParams(Params):
    """RL-PPFTC: envelope, presets, gains (any field of :class:`RLPPFTCGains`).

    ``preset``: ``"default"`` (:class:`RLPPFTCGains` as defined with :data:`DEFAULT_SWITCHES`,
    the feedforward in closed form, and the envelope of :data:`PRESET_ENVELOPE`), ``"spec"`` (the spec's choices: clamped error, no
    torque scaling) or ``"paper"`` (the paper's: also scalar ``sign`` robust
    term, no saturation handling). Unset ``aleph_inf`` / ``clamp_fraction``
    come from the preset.
    """

    preset: str = "default"
    T_d: float | None = Field(default=None, description="prescribed time [s]; default the scenario's T_d")
    aleph_inf: FloatOrList | None = None
    kappa: float = 2.0
    clamp_fraction: float | None = None
    effectiveness_belief: FloatOrList | None = None
    xi_min: float = 0.05
    velocity_limit: FloatOrList | None = None
    gains: dict[str, Any] = Field(default_factory=dict)

    @field_validator("preset")
    @classmethod
    def _preset(cls, v: str) -> str:
        if v not in PRESET_ENVELOPE:
            raise ValueError(f"preset must be one of {', '.join(PRESET_ENVELOPE)}, got {v!r}")
        return v

    @field_validator("gains")
    @classmethod
    def _gains(cls, v: dict) -> dict:
        unknown = sorted(set(v) - _GAIN_FIELDS)
        if unknown:
            raise ValueError(f"unknown gain(s) {unknown}; valid gains: {', '.join(sorted(_GAIN_FIELDS))}")
        types = {f.name: f.type for f in fields(RLPPFTCGains)}
        for name, val in v.items():
            want = types[name] if isinstance(types[name], str) else types[name].__name__
            if want == "bool":
                ok = isinstance(val, bool)
            elif want == "str":
                ok = isinstance(val, str)
            elif want == "int":
                ok = isinstance(val, int) and not isinstance(val, bool)
            else:
                ok = isinstance(val, (int, float)) and not isinstance(val, bool) and math.isfinite(val)
            if not ok:
                raise ValueError(f"gain {name!r} must be a {'finite ' if want == 'float' else ''}{want}, got {val!r}")
            if name in ("r1", "r2") and val > MAX_RBF_CENTRES:
                raise ValueError(f"gain {name!r}: at most {MAX_RBF_CENTRES:,} RBF centres (docs/input.md), got {val}")
        try:
            RLPPFTCGains(**v)
        except ValueError as e:
            raise ValueError(str(e)) from None
        return v


def rl_ppftc_gains(p: RLPPFTCParams, **overrides: Any) -> RLPPFTCGains:
    base = dict(PAPER_SWITCHES) if p.preset == "paper" else dict(SPEC_SWITCHES) if p.preset == "spec" else dict(DEFAULT_SWITCHES)
    base.update(overrides)
    base.update(p.gains)
    return RLPPFTCGains(**base)


def _family_kwargs(p: RLPPFTCParams, ctx: dict) -> dict:
    return dict(
        effectiveness_belief=_arr(p.effectiveness_belief),
        xi_min=p.xi_min,
        velocity_limit=_arr(p.velocity_limit),
        torque_limit=ctx.get("torque_limit"),
    )


def _envelope(p: RLPPFTCParams) -> tuple:
    """``(aleph_inf, clamp_fraction)``: the table's, else the preset's (:data:`PRESET_ENVELOPE`)."""
    a, c = PRESET_ENVELOPE[p.preset]
    return (a if p.aleph_inf is None else p.aleph_inf), (c if p.clamp_fraction is None else p.clamp_fraction)


def _envelope_kwargs(p: RLPPFTCParams, ctx: dict) -> dict:
    a, c = _envelope(p)
    return dict(T_d=p.T_d if p.T_d is not None else ctx["T_d"], aleph_inf=_arr(a), kappa=p.kappa, clamp_fraction=c)


def _rl_ppftc(robot: Robot, p: RLPPFTCParams, ctx: dict) -> Controller:
    return RLPPFTC(robot, gains=rl_ppftc_gains(p), **_envelope_kwargs(p, ctx), **_family_kwargs(p, ctx))


#: ``run --robot`` defaults of the RL-PPFTC family (PPC too): none beyond the kind; the family runs on its own
#: defaults (preset "default": envelope tan(0.2) = 0.2 rad, restarted at 70 % of it, torque scaling), nothing per arm.
ROBOT_DEFAULTS: dict = {}

#: ``run --robot`` defaults of the plain ``rl_ppftc`` comparison: the family's, and the torque also supplies the
#: nominal drive loss its model carries (``gains.drive_compensation``; docs/arms.md "Comparison controllers on any
#: arm": without it the UR5's 200 N m s/rad drives leave it outside its envelope fault-free). Only this kind:
#: ``rl_ppftc_fdi`` cancels the loss through its diagnoser's residual and keeps its behaviour. A controller table
#: with its own ``gains`` replaces this one (the tables merge one level deep): add ``drive_compensation = true`` to it.
RL_PPFTC_ROBOT_DEFAULTS: dict = {"gains": {"drive_compensation": True}}

register("rl_ppftc", RLPPFTCParams, _rl_ppftc,
         "RL-PPFTC (spec sections 3-7): predefined-time envelope, identifier-critic-actor, robust fault term",
         display="RL-PPFTC", robot_defaults=RL_PPFTC_ROBOT_DEFAULTS)
