"""Actuator fault diagnosis from measurements: momentum residual, effectiveness, dead joints.

Spec section 10 (``shared/spec/rl_ppftc.md``). The diagnoser knows what a
real drive controller knows: the *nominal* model, the measured state and the
torque it commanded itself (saturated to the limits it was told, as a drive
would report it). It never sees the plant or the fault schedule.

**Residual** (De Luca and Mattone's generalised-momentum observer). With
``p = M0(q) v`` and ``M0' = C0 + C0^T``::

    r(t) = K_O ( p(t) - p(0) - int_0^t ( u + C0^T v - G0 - f0(v) + r ) ds )

so that ``r' = K_O (tau_unexplained - r)``: ``r`` is a first-order low-pass,
time constant ``1/K_O``, of the torque the nominal model cannot explain,
``(xi - 1) u + gamma + d`` plus model error. ``f0(v) = D0 v + F0 tanh(v / v_c)``
is the nominal model's drive loss (issue 17: the viscous damping ``D0`` and the
Coulomb friction ``F0`` of :mod:`ppgeneric.drives` that the nominal robot carries,
smoothed as the plant smooths it, ``v_c`` = ``friction_velocity``): with it the
residual reads the *actuator's* torque error, not the drive's friction as well
(a free-swinging dead joint's friction changes with its speed and, unmodelled,
read as a live actuator). :attr:`Diagnoser.loss_filtered` is ``f0`` through the
same low-pass, discretised the same way: ``r - loss_filtered`` is, to rounding,
the residual of a diagnoser that does not model the losses (what the wrapping
controller cancels as a disturbance estimate, and what a dead joint's passive
torque counts, in the terms of a nominal inverse dynamics without friction).
Discretised at the control rate
with the command held over each period (exact for the zero-order hold), the
trapezoidal rule for ``C0^T v - G0`` and an implicit step for ``r`` (stable for
any ``K_O dt``).

**Effectiveness and offset.** Per joint, the residual is fitted online as
``r_i = (xi_i - 1) u_f,i + b_i``, where ``u_f`` is the command through the
same low-pass as ``r`` (so the fit is exact for constant ``xi, b``). A
normalised gradient moves the fit error ``eps = r - (xi_hat - 1) u_f - b_hat``
into both estimates::

    xi_hat' = gamma_xi u_f eps / (u_f^2 + u_e^2)     (only while |u_f| >= u_e)
    b_hat'  = gamma_b eps

with ``xi_hat`` projected onto [0, 1]. The normalisation makes the rate of
``xi_hat`` independent of the torque's size, and ``u_e`` (the excitation
level) freezes ``xi_hat`` when the command is too small to say anything about
the actuator's gain: it cannot wind up. When the command hardly varies (the
paper's reference moves slowly, so ``u`` is mostly gravity), ``xi`` and ``b``
cannot be told apart from the data; the split of a sudden change of the
residual between them is set by ``gamma_xi / (gamma_xi + gamma_b)``: faults are
abrupt, model error is not, so most of a step goes to ``xi_hat``. Once the
command moves (the accommodated controller changes ``u`` by ``1/xi_hat``, a
controller fighting a dead joint changes it a lot), the data separates them.

At the start of a run the arm's initial transient (a large error, large
accelerations) fills the residual with model error that is neither a gain nor
an offset. The diagnoser starts *calibrating*: it holds ``xi_hat = 1`` and
lets ``b_hat`` follow the residual fast; it arms (switches to the fit above)
once at least ``calibration`` seconds have passed and the residual has been
explained (``|eps|`` low-passed over 20 ms below ``quiet_band + quiet_fraction
|u_f|``) on every joint for ``quiet_time``, and at ``calibration_max`` at the
latest. Arming at a fixed time instead, while the transient still rang,
drove ``xi_hat`` of healthy joints to 0 for tens of milliseconds in about half
of 20 perturbed plants. A fault that is already present while the diagnoser
calibrates is absorbed into ``b_hat`` as if it were model error (nothing in a
steady residual tells a fault present from the start from a wrong model).

**Dead joints.** A joint is declared dead (a stuck or lost actuator: applied
torque independent of the command) once ``xi_hat`` has stayed below
``dead_threshold`` for ``dwell`` seconds. Then ``xi_hat = 0`` is latched for
the rest of the run (with its drive disabled there is no excitation to show
that it recovered), ``b_hat`` restarts from what the residual shows with the
command taken out (``r + u_f``) and follows the residual at
``gamma_calibration``: it is the torque the dead joint still applies, in the
nominal model's terms (the stuck torque plus the disturbance and what the
model misses at that joint), and what accommodation uses as its passive torque.

**Locked joints (issue 17).** A jammed joint, or a dead one resting on its
hard stop, is held at zero velocity by a constraint; its momentum residual then
reads the constraint's torque, which hides the actuator. With ``lock_test``
the diagnoser knows the hard stops from the nominal model's position limits
(:meth:`Robot.hard_stops`, the URDF's limits: what a controller may know) and
is told, by the wrapping controller, the tracking error and the reference
velocity (:meth:`set_reference`). A joint is *locked* once it has been still
(``|v| < still_speed``) for ``lock_time`` while it should move: its reference
moves away from it (``|v_ref| > move_speed`` and ``e v_ref <= 0``, so that ``|e|``
grows; a healthy joint that lingers at a reversal of its motion while the
reference comes back towards it is not locked: the UR5's elbow, fault-free, was
declared so), or it rests on a stop with
its reference more than ``stop_margin`` inside the range; and its residual
has moved, since the sample before it came to rest, by more than a floor plus
``significance`` x the joint's residual noise: the constraint that holds a
locked joint takes the load the nominal model puts on the joint (the impulse of
the stop, then the push of the controller); a healthy joint that only lingers,
or one whose command is saturated, leaves its residual where it was. The floor
(:meth:`Diagnoser._lock_floor`, issue 17) is what a healthy still joint's
residual can show without a constraint: its drive's static friction, which the
nominal loss (0 at rest) does not hold, of the order of the nominal Coulomb
friction ``F0``; and the momentum of a joint that reads still (``|v| <
still_speed``), ``2 K still_speed M0_ii / (1 + K dt)``; capped at the
sensitivity test's ``excitation`` (before, the floor was that 1 N m on every
joint: a third of the torque limit of chain:10's last joint, whose jam took
0.15 s to push its residual that far). A healthy drive
would move such a joint, so a locked joint is also declared dead (its
command does nothing). A joint already declared dead (free) that comes to
rest on a stop is locked too. A locked joint is *released* as soon as it moves
again (``|v| > move_speed``); if the lock test alone had declared it, its dead
declaration is withdrawn (the sensitivity test may declare it again, as a
free dead joint). :attr:`locked` is what the accommodation uses to hold the
joint (``a = 0``) instead of letting it swing.

:class:`OracleDiagnoser` is the labelled upper bound: it is *told* the fault
schedule (as plain parameters from the scenario) and reports the truth.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import NamedTuple, Sequence

import numpy as np
import pinocchio as pin

from ..drives import FRICTION_VELOCITY, drive_loss
from ..dynamics import NominalDynamics, State, torque_limits
from ..fault_modes import TOTAL_LOSS
from ..model import Robot

try:  # the compiled update is optional: the numpy code below is the reference
    from . import _kernels as _DK
except ImportError:  # pragma: no cover - numba missing
    _DK = None


@dataclass(frozen=True)
class DiagnoserGains:
    """Parameters of :class:`Diagnoser` (all per joint where it makes sense).

    Attributes:
        observer_gain: ``K_O`` [1/s]: bandwidth of the momentum residual.
        gamma_xi: rate [1/s] at which the fit error moves into ``xi_hat``.
        gamma_b: rate [1/s] at which the fit error moves into ``b_hat``.
        calibration: shortest time [s] from the start during which
            ``xi_hat = 1`` is held and ``b_hat`` follows the residual at
            ``gamma_calibration``; the estimator arms only once the residual
            has then been quiet (below) for ``quiet_time``, and at
            ``calibration_max`` at the latest.
        calibration_max: longest calibration [s].
        gamma_calibration: offset rate [1/s] during calibration (and of a dead joint's offset).
        quiet_time: how long [s] the residual must be explained before arming.
        quiet_band: ``|eps|`` (low-passed over 20 ms) counts as explained below
            ``quiet_band + quiet_fraction |u_f|`` [N m].
        quiet_fraction: relative part of the quiet band [-].
        excitation: ``u_e`` [N m]: below ``|u_f| < u_e`` the gain estimate is frozen.
        xi_leak: pull of ``xi_hat`` towards 1 [1/s] (0: none); trades a slow
            forgetting of a real loss for robustness to a slowly drifting model error.
        dead_threshold: ``xi_hat`` below which a joint counts as dead [-].
        dwell: time [s] ``xi_hat`` must stay below the threshold before the declaration.
        delay_steps: known measurement delay [control periods]: the measured
            state is paired with the command that was applied when it was sampled.
        dead_test: ``"sensitivity"`` (default): a joint is dead when, over the
            last ``window`` seconds, its command moved significantly (more than
            the floor ``min(excitation, 2 F0)`` + ``significance`` times the joint's own residual noise)
            and the torque the observed motion implies (``u_f + r``) moved *along*
            the command's move by less than ``dead_sensitivity`` times it (signed,
            ``dtau / du``: an effectiveness ``xi >= 0`` moves it by ``xi du``; a move
            against the command, such as an outage's own step, is not the actuator's),
            for ``dwell`` seconds (and the joint is off track, if the wrapping
            controller says so);
            ``"xi"``: ``xi_hat`` below ``dead_threshold`` for ``dwell`` (the
            paper-preset scenarios).
        window: [s] of the sensitivity test.
        sensitivity_command: the command whose move the sensitivity test compares the implied
            torque's move with: ``"applied"`` (default), the command the drive was sent; or
            ``"demand"`` (issue 17), the inner controller's demand before the wrapping controller's
            estimate-based compensations: ``xi_hat (clip(u) + c)`` with ``c`` the part of ``u`` that
            cancels the residual as a disturbance estimate and ``xi_hat`` the effectiveness ``u`` was
            divided by (both told by :meth:`Diagnoser.command_issued`; with the clip, a saturated
            command's demand moves only with its cancellation), through its own copy of the
            low-pass of ``u_f``. A healthy joint whose command only moves to cancel a slowly varying
            disturbance, or to follow a changing ``xi_hat``, then shows no excitation (and cannot
            read as dead); a dead one still does, as the inner controller reacts to its error.
        test_excitation_fraction: 0 (default): the sensitivity test counts a move as
            significant above a floor + ``significance`` x the joint's residual noise, the floor
            ``min(excitation, 2 F0)`` where the nominal drive has Coulomb friction ``F0``, the absolute
            ``excitation`` [N m] on a bare joint (:meth:`Diagnoser._excitation_floor`; the lock test's floor is
            capped there); > 0 (issue 17, an option): with that floor replaced,
            per joint, by this fraction of the joint's torque limit (scale-free: the same on a light
            wrist and a heavy shoulder). The fit's ``u_e`` stays ``excitation``.
        dead_sensitivity: the implied torque must move by less than this
            fraction of the command's move [-] (a 20 % effectiveness is not dead).
        significance: command move, in units of the joint's residual noise, that counts [-].
        noise_time: time constant [s] of each joint's residual-noise estimate
            (how much ``r`` moves over a window while the joint tracks, counting the
            smaller of ``r``'s own move and the implied torque's: a dead joint's
            residual moves by minus its command's move, which is the fault, not noise).
        lock_test: run the locked-joint test (module docstring; needs
            :meth:`Diagnoser.set_reference` each sample). Its floor is
            ``min(test_excitation, F0 + 2 K still_speed M0_ii / (1 + K dt))`` per joint
            (:meth:`Diagnoser._lock_floor`), plus ``significance`` x the residual noise.
        still_speed: [rad/s] below which a joint counts as still.
        move_speed: [rad/s] reference speed above which a joint should move; and the
            speed above which a locked joint counts as moving again.
        lock_time: [s] a joint must be still while it should move before it is locked.
        stop_tolerance: [rad or m] distance to a position limit that counts as resting on the stop.
        stop_margin: [rad or m] a joint on its stop should move when its reference is this far inside.
        friction_velocity: ``v_c`` [rad/s] of the nominal Coulomb friction ``F0 tanh(v / v_c)``
            in the residual's drive loss (the plant's default smoothing).
        arm_gate: where the wrapping controller gates the declarations by tracking
            (:meth:`Diagnoser.set_off_track`): True (default), a joint may be declared while it is
            off track, or while another joint is and the test has suspected this one, without a
            break, since before that joint went off (the cause before its effect); False, only
            while it is itself off track. A dead joint whose stuck torque about holds it near its
            reference throws its neighbours off instead, through the couplings of a plan that
            counts on its torque (issue 17: chain:12:7's stuck j1, suspected from 4.1 s, within
            0.1 rad until 7.9 s, while j12 left its envelope at 6 s). A suspicion that starts only
            with another joint's excursion is read through that excursion's model error (a bare
            light joint's runaway makes a healthy shoulder read as dead) and stays gated.

    """

    observer_gain: float = 30.0
    gamma_xi: float = 30.0
    gamma_b: float = 1.0
    calibration: float = 0.5
    calibration_max: float = 3.0
    gamma_calibration: float = 20.0
    quiet_time: float = 0.2
    quiet_band: float = 1.0
    quiet_fraction: float = 0.05
    excitation: float = 1.0
    xi_leak: float = 0.0
    dead_threshold: float = 0.1
    dwell: float = 0.05
    delay_steps: int = 0
    noise_time: float = 1.0
    dead_test: str = "sensitivity"
    window: float = 0.1
    significance: float = 3.0
    dead_sensitivity: float = 0.05
    sensitivity_command: str = "applied"
    test_excitation_fraction: float = 0.0
    lock_test: bool = False
    still_speed: float = 2e-3
    move_speed: float = 0.02
    lock_time: float = 0.06
    stop_tolerance: float = 1e-3
    stop_margin: float = 0.05
    friction_velocity: float = FRICTION_VELOCITY
    arm_gate: bool = True

    def __post_init__(self) -> None:
        for name in ("friction_velocity", "still_speed", "move_speed", "lock_time", "stop_tolerance", "stop_margin"):
            if not getattr(self, name) > 0:
                raise ValueError(f"diagnoser {name} must be > 0, got {getattr(self, name)}")
        if not self.move_speed > self.still_speed:
            raise ValueError(f"diagnoser move_speed ({self.move_speed}) must be above still_speed ({self.still_speed})")
        if self.dead_test not in ("sensitivity", "xi"):
            raise ValueError(f"diagnoser dead_test must be 'sensitivity' or 'xi', got {self.dead_test!r}")
        if self.sensitivity_command not in ("applied", "demand"):
            raise ValueError(f"diagnoser sensitivity_command must be 'applied' or 'demand', got {self.sensitivity_command!r}")
        if not 0 <= self.test_excitation_fraction < 1:
            raise ValueError(f"diagnoser test_excitation_fraction must be in [0, 1), got {self.test_excitation_fraction}")
        if not 0 < self.dead_sensitivity < 1:
            raise ValueError(f"diagnoser dead_sensitivity must be in (0, 1), got {self.dead_sensitivity}")
        if not (self.window > 0 and self.significance > 0):
            raise ValueError(f"diagnoser window and significance must be > 0, got {self.window}, {self.significance}")
        if not self.noise_time > 0:
            raise ValueError(f"diagnoser noise_time must be > 0, got {self.noise_time}")
        for name in ("observer_gain", "gamma_xi", "gamma_calibration", "excitation"):
            if not getattr(self, name) > 0:
                raise ValueError(f"diagnoser {name} must be > 0, got {getattr(self, name)}")
        for name in ("gamma_b", "calibration", "calibration_max", "xi_leak", "dwell", "quiet_time", "quiet_band", "quiet_fraction"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"diagnoser {name} must be >= 0, got {getattr(self, name)}")
        if not 0 < self.dead_threshold < 1:
            raise ValueError(f"diagnoser dead_threshold must be in (0, 1), got {self.dead_threshold}")
        if int(self.delay_steps) != self.delay_steps or self.delay_steps < 0:
            raise ValueError(f"diagnoser delay_steps must be a whole number >= 0, got {self.delay_steps}")


class Estimate(NamedTuple):
    """The diagnoser's output at one control sample (every field (nv,)).

    Attributes:
        residual: momentum residual ``r`` [N m].
        xi_hat: estimated actuator effectiveness in [0, 1] [-].
        offset: estimated additive torque ``b_hat`` [N m] (what the actuator
            applies on top of ``xi_hat u``, plus what the nominal model misses).
        dead: joints declared dead (latched).

    """

    residual: np.ndarray
    xi_hat: np.ndarray
    offset: np.ndarray
    dead: np.ndarray


class Diagnoser:
    """Momentum residual, per-joint effectiveness and offset, dead-joint declaration.

    Args:
        robot: the nominal robot.
        gains: :class:`DiagnoserGains`.
        torque_limit: the limits the controller was told [N m]; the command is
            clipped to them before use (the plant saturates it the same way).

    Call :meth:`reset` at the start of a run, then :meth:`update` once per
    control sample with the measured state and the command of the previous
    sample.

    """

    name = "momentum_observer"
    oracle = False

    def __init__(self, robot: Robot, gains: DiagnoserGains | None = None, torque_limit: np.ndarray | float | None = None) -> None:
        self.robot = robot
        self.n = robot.nv
        self.gains = gains or DiagnoserGains()
        self.dyn = NominalDynamics(robot)
        self.torque_limit = torque_limits(robot, torque_limit)
        #: the nominal drive losses (viscous damping, Coulomb friction per joint) the robot carries, or zeros
        drives = getattr(robot, "drives", None)
        self.damping = np.zeros(self.n) if drives is None else np.asarray(drives.damping, dtype=float).copy()
        self.friction = np.zeros(self.n) if drives is None else np.asarray(drives.friction, dtype=float).copy()
        self.has_losses = bool(np.any(self.damping) or np.any(self.friction))
        #: the hard stops as the nominal model's position limits give them: (idx_v, idx_q, lower, upper)
        self.stops = robot.hard_stops()
        self.reset(0.0, State(self.dyn.neutral, np.zeros(self.n)), 1e-3)

    @property
    def locks(self) -> bool:
        """The locked-joint test runs (the wrapper must call :meth:`set_reference`)."""
        return bool(self.gains.lock_test)

    # ------------------------------------------------------------------ run
    def reset(self, t0: float, state: State, dt: float) -> None:
        n = self.n
        self.dt = float(dt)
        self.t0 = float(t0)
        self.residual = np.zeros(n)
        self.u_filtered = np.zeros(n)
        #: the sensitivity test's command (``sensitivity_command``) through the low-pass of ``u_f``
        self.u_test_filtered = np.zeros(n)
        #: the cancellation and the effectiveness divisor of the last command issued (command_issued), (2, n)
        self._demand_next = np.vstack([np.zeros(n), np.ones(n)])
        self._demands: list[np.ndarray] = []
        self.xi_hat = np.ones(n)
        self.offset = np.zeros(n)
        self.dead = np.zeros(n, dtype=bool)
        self.excited = np.zeros(n, dtype=bool)
        self.declared_at = np.full(n, np.nan)
        self._below = np.zeros(n)
        self.armed = False
        self.armed_at: float | None = None
        self._quiet = 0.0
        self._eps_lp = np.zeros(n)
        M0 = self.dyn.mass(state.q)
        self._p0 = M0 @ state.v
        self._mass_diag = np.diag(M0).copy()
        self._integral = np.zeros(n)
        self._beta_prev = self._beta(state)
        #: the nominal drive loss through the residual's low-pass (zeros without losses), and its state
        self.loss_filtered = np.zeros(n)
        self._loss_integral = np.zeros(n)
        self._loss_prev = self.drive_loss(state.v)
        self._commands: list[np.ndarray] = []
        self._steps = 0
        self._declarations: list[dict] = []
        self.off_track: np.ndarray | None = None
        m = max(int(round(self.gains.window / self.dt)), 1)
        self._hist_u = np.zeros((m, n))
        self._hist_tau = np.zeros((m, n))
        self._hist_uf = np.zeros((m, n))  # u_f (the residual's noise); the same as _hist_u with the applied command
        #: the sensitivity and lock tests' excitation per joint [N m] (test_excitation_fraction; :meth:`_excitation_floor`)
        f = self.gains.test_excitation_fraction
        exc = np.full(n, float(self.gains.excitation))
        self.test_excitation = np.where(np.isfinite(self.torque_limit), f * self.torque_limit, exc) if f > 0 else self._excitation_floor(exc)
        self._hist_k = 0
        self._hist_full = False
        self._noise_dr2 = np.zeros(n)
        self._suspect_age = np.full(n, np.inf)
        self._suspect_since = np.full(n, np.inf)  # the arm gate: since when each joint is suspected without a break
        self._arm_off_since = np.inf  # and since when some joint is off track
        self._u_last = np.zeros(n)
        self.sensitivity = np.ones(n)
        self.locked = np.zeros(n, dtype=bool)
        self._still_age = np.zeros(n)
        self._should_age = np.zeros(n)
        self._r_prev = np.zeros(n)
        self._r_still0 = np.zeros(n)
        self._lock_declared = np.zeros(n, dtype=bool)
        self._saved = np.zeros((2, n))  # xi_hat, offset before a lock declaration (restored at its release)
        self._ref_e: np.ndarray | None = None
        self._ref_v: np.ndarray | None = None
        self._state = state
        self._releases: list[dict] = []
        self._tel_bufs: tuple | None = None
        #: the momentum observer itself (not a subclass such as the oracle) runs in compiled kernels
        #: unless :meth:`disable_compiled` asked for the numpy reference
        self._compiled = _DK is not None and type(self) is Diagnoser and not self._numpy_only
        #: the compiled path runs :func:`._kernels.update_full` (the sensitivity test, the lock test, the
        #: tracking gate: exactly the numpy operations); else :func:`._kernels.update` (the xi_hat test alone,
        #: which has no use for the sensitivity test's command)
        self._full = self._compiled and (self.gains.dead_test == "sensitivity" or bool(self.gains.lock_test) or self._gated)
        if self._compiled:
            self._pack()

    _numpy_only = False

    def _pack(self) -> None:
        """Move the state into the packed buffers of :mod:`._kernels`; the attributes become views."""
        n, g = self.n, self.gains
        X = np.zeros((len(_DK.ROWS), n))
        for row, name in ((_DK.RES, "residual"), (_DK.UF, "u_filtered"), (_DK.XI, "xi_hat"), (_DK.OFF, "offset"), (_DK.BELOW, "_below"),
                          (_DK.EPSLP, "_eps_lp"), (_DK.P0, "_p0"), (_DK.INTEG, "_integral"), (_DK.BPREV, "_beta_prev"),
                          (_DK.LOSSLP, "loss_filtered"), (_DK.LOSSINT, "_loss_integral"), (_DK.LOSSPREV, "_loss_prev"),
                          (_DK.UTF, "u_test_filtered")):
            X[row] = getattr(self, name)
            setattr(self, name, X[row])
        X[_DK.LIM] = self.torque_limit
        X[_DK.TEXC] = self.test_excitation
        X[_DK.DAMP], X[_DK.FRIC] = self.damping, self.friction
        # the sensitivity and lock tests' state (used by the full kernel)
        for row, name in ((_DK.SENS, "sensitivity"), (_DK.NOISE2, "_noise_dr2"), (_DK.SAGE, "_suspect_age"), (_DK.SUSP0, "_suspect_since"), (_DK.ULAST, "_u_last"),
                          (_DK.STILL, "_still_age"), (_DK.SHOULD, "_should_age"), (_DK.RPREV, "_r_prev"), (_DK.RSTILL0, "_r_still0")):
            X[row] = getattr(self, name)
            setattr(self, name, X[row])
        X[_DK.SAVXI:_DK.SAVOFF + 1] = self._saved
        self._saved = X[_DK.SAVXI:_DK.SAVOFF + 1]
        F = np.zeros((len(_DK.FLAGS), n), dtype=np.bool_)
        F[_DK.DEAD], F[_DK.EXC] = self.dead, self.excited
        F[_DK.LOCKED], F[_DK.LOCKDECL] = self.locked, self._lock_declared
        self.dead, self.excited = F[_DK.DEAD], F[_DK.EXC]
        self.locked, self._lock_declared = F[_DK.LOCKED], F[_DK.LOCKDECL]
        self._X, self._F = X, F
        self._H = np.zeros((3,) + self._hist_u.shape)
        self._hist_u, self._hist_tau, self._hist_uf = self._H[0], self._H[1], self._H[2]
        self._W = np.zeros((2, n, n))
        iv, iq, lo, hi = self.stops
        self._STP = np.ascontiguousarray(np.array([iv, iq, lo, hi], dtype=float).reshape(4, len(iv)))
        S = np.zeros(len(_DK.SCALARS))
        S[_DK.S_T0], S[_DK.S_ARMEDAT] = self.t0, np.nan
        S[_DK.S_CLIP] = float(not g.delay_steps)
        S[_DK.S_LOSSES] = float(self.has_losses)
        S[_DK.S_SENS] = float(g.dead_test == "sensitivity")
        S[_DK.S_LOCK] = float(bool(g.lock_test))
        S[_DK.S_DEMAND] = float(g.sensitivity_command == "demand")
        S[_DK.S_ARMOFF0] = self._arm_off_since
        self._S = S
        self._G = np.array([self.dt] + [float(getattr(g, k)) for k in _DK.GAINS[1:]])
        self._tel_full = self._tel_none = (np.zeros((7, 1, n)), 0, np.zeros(1), np.zeros((1, n)))
        self._tanh_in = np.zeros(n)  # v / v_c, the drive loss's tanh argument (_full_inputs)

    def _excitation_floor(self, exc: np.ndarray) -> np.ndarray:
        """The command move that counts as significant, without its noise term, per joint [N m] (issue 17).

        ``min(excitation, 2 F0)`` on a joint whose nominal drive has Coulomb friction ``F0 > 0``, ``excitation``
        elsewhere (a bare joint: no drive data to scale by). A live actuator moves the torque the motion
        implies by ``xi du``; what can hide such a move on a healthy joint is its static friction, which holds
        the joint over a band of ``2 F0`` (from ``-F0`` to ``F0``) that the nominal loss (0 at rest) does not
        model; the residual's noise is the test's own ``significance`` term. The absolute 1 N m of before
        stays the cap (every joint with ``2 F0`` above it keeps it). Below it, on a light joint, 1 N m could be
        more than the command can move at all: the Bravo 7's joint 6 has a torque limit of 0.59 N m, so its
        stuck, lost or jammed actuator was never declared (a command clipped to +-0.59 N m never moves by
        1 N m + 3 sigma); its floor is now 2 x 0.020 N m.
        """
        has = self.friction > 0
        return np.where(has, np.minimum(exc, 2.0 * self.friction), exc)

    def drive_loss(self, v: np.ndarray) -> np.ndarray:
        """``f0(v) = D0 v + F0 tanh(v / v_c)`` [N m]: the nominal drives' loss at the velocity ``v``."""
        if not self.has_losses:
            return np.zeros(self.n)
        v = np.asarray(v, dtype=float)
        return drive_loss(self.damping, self.friction, v, self.gains.friction_velocity)

    def _beta(self, state: State) -> np.ndarray:
        """``C0(q, v)^T v - G0(q) - f0(v)`` [N m]."""
        beta = self.dyn.coriolis(state.q, state.v).T @ state.v - self.dyn.gravity(state.q)
        if self.has_losses:
            beta = beta - self.drive_loss(state.v)
        return beta

    def update(self, t: float, state: State, u_prev: np.ndarray) -> Estimate:
        """Advance by one control period to the measured ``state`` at ``t``.

        Args:
            t: time of the measurement [s].
            state: measured state at ``t``.
            u_prev: the command issued at the previous sample (held until ``t``) [N m].

        """
        if self._compiled:
            if self._full:
                return self._update_full(t, state, u_prev)
            return self._update_compiled(t, state, u_prev)
        g, dt = self.gains, self.dt
        demand = g.sensitivity_command == "demand"
        self._commands.append(np.clip(np.asarray(u_prev, dtype=float), -self.torque_limit, self.torque_limit))
        if demand:
            self._demands.append(self._demand_next)
        if len(self._commands) <= g.delay_steps:
            return self.estimate()  # the measurement still shows the initial state
        u = self._commands.pop(0)  # the command applied while the measured state evolved
        if demand:  # with the compensations it carried taken out: what the inner controller asked for
            c = self._demands.pop(0)
            u_test = c[1] * (u + c[0])
        self._u_last = u
        self._state = state
        # ---- generalised-momentum residual (implicit in r, trapezoidal in beta)
        beta = self._beta(state)
        M0 = self.dyn.mass(state.q)
        p = M0 @ state.v
        self._mass_diag = np.diag(M0).copy()  # M0_ii: the lock test's momentum resolution (_lock_floor)
        K = g.observer_gain
        base = self._integral + dt * (u + 0.5 * (beta + self._beta_prev))
        self.residual = K * (p - self._p0 - base) / (1.0 + K * dt)
        self._integral = base + dt * self.residual
        self._beta_prev = beta
        if self.has_losses:  # f0 through the same filter: r - loss_filtered is the residual without f0 in the model
            loss = self.drive_loss(state.v)
            lbase = self._loss_integral + dt * 0.5 * (loss + self._loss_prev)
            self.loss_filtered = K * lbase / (1.0 + K * dt)
            self._loss_integral = lbase - dt * self.loss_filtered
            self._loss_prev = loss
        # the command through the same low-pass: r = (xi - 1) u_f + b exactly for constant xi, b
        self.u_filtered = (self.u_filtered + K * dt * u) / (1.0 + K * dt)
        if demand:
            self.u_test_filtered = (self.u_test_filtered + K * dt * u_test) / (1.0 + K * dt)
        self._estimate_step(t)
        self._steps += 1
        return self.estimate()

    def advance(self, t: float, state: State, u_prev: np.ndarray, mass_gravity_fresh: bool = False, record_row: int = -1) -> bool:
        """:meth:`update` without building the :class:`Estimate` (a monitor that only records).

        ``mass_gravity_fresh``: ``self.dyn.data`` already holds ``M0`` and ``G0`` at
        ``state.q`` (a controller sharing this nominal dynamics computed them this
        sample), so ``crba`` and the gravity are not evaluated again.
        ``record_row``: also write the telemetry of this sample there (bound buffers);
        returns whether it did (else call :meth:`record_telemetry`).
        """
        if self._compiled:
            if self._full:
                return bool(self._update_full(t, state, u_prev, False, mass_gravity_fresh, record_row))
            return bool(self._update_compiled(t, state, u_prev, False, mass_gravity_fresh, record_row))
        self.update(t, state, u_prev)
        return False

    def _load_command(self, u_prev: np.ndarray) -> bool:
        """Put the command applied while the measured state evolved into the kernels' row ``U``.

        With a measurement delay the commands wait in a queue (clipped here); False while the
        measurement still shows the initial state. Without one, ``u_prev`` itself (clipped in the kernel).
        """
        X, delay = self._X, self.gains.delay_steps
        demand = self.gains.sensitivity_command == "demand"
        if delay:
            self._commands.append(np.clip(np.asarray(u_prev, dtype=float), -self.torque_limit, self.torque_limit))
            if demand:
                self._demands.append(self._demand_next)
            if len(self._commands) <= delay:
                return False
            X[_DK.U] = self._commands.pop(0)
            if demand:
                X[_DK.CANC:_DK.DGAIN + 1] = self._demands.pop(0)
        else:
            X[_DK.U] = u_prev  # clipped in the kernel
            if demand:
                X[_DK.CANC:_DK.DGAIN + 1] = self._demand_next
        return True

    def _update_compiled(self, t: float, state: State, u_prev: np.ndarray, estimate: bool = True,
                         mass_gravity_fresh: bool = False, record_row: int = -1) -> Estimate | bool | None:
        """:meth:`update` with the arithmetic in one kernel (the same operations, joint by joint)."""
        X, delay = self._X, self.gains.delay_steps
        if not self._load_command(u_prev):
            return self.estimate() if estimate else False
        q, v = state.q, state.v
        m, d = self.dyn.model, self.dyn.data
        pin.computeCoriolisMatrix(m, d, q, v)
        if not mass_gravity_fresh:
            pin.computeGeneralizedGravity(m, d, q)
            pin.crba(m, d, q)
        T = self._tel_block
        recorded = T is not None and record_row >= 0
        if recorded:
            new = _DK.update_record(X, self._F, self._S, self._G, d.M, d.C, d.g, np.asarray(v, dtype=float), float(t), not delay,
                                    self.has_losses, record_row, T, self._tel_bufs[5])
        else:
            new = _DK.update(X, self._F, self._S, self._G, d.M, d.C, d.g, np.asarray(v, dtype=float), float(t), not delay,
                             self.has_losses)
        if not self.armed and self._S[0]:
            self.armed, self.armed_at = True, float(self._S[3])
        if new:
            for i in np.flatnonzero(self._F[_DK.NEW]):
                self._record_declaration(int(i), t)
        self._steps += 1
        if new and recorded:  # a declaration changed the state after the kernel wrote the sample
            self.record_telemetry(record_row)
        return self.estimate() if estimate else recorded

    def _update_full(self, t: float, state: State, u_prev: np.ndarray, estimate: bool = True,
                     mass_gravity_fresh: bool = False, record_row: int = -1) -> Estimate | bool:
        """:meth:`update` of the sensitivity and lock tests and the tracking gate in one kernel
        (:func:`._kernels.update_full`: the numpy path's operations, in its order, to the bit).

        Python only calls Pinocchio and writes down the declarations and releases the kernel flags.
        """
        if not self._load_command(u_prev):
            return self.estimate() if estimate else False
        q, v = self._full_inputs(state, mass_gravity_fresh)
        d = self.dyn.data
        recorded = record_row >= 0 and self._tel_full is not self._tel_none
        T, i0, A, L = self._tel_full
        events = _DK.update_full(self._X, self._F, self._S, self._G, self._H, self._W, d.M, d.C, d.g, q, v, float(t), self._STP,
                                 record_row if recorded else -1, T, i0, A, L)
        self._full_done(t, events)
        return self.estimate() if estimate else recorded

    def _full_inputs(self, state: State, mass_gravity_fresh: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """What :func:`._kernels.update_full` reads besides the packed state: Pinocchio's ``C``, ``g`` and ``M`` at the
        measured state in ``self.dyn.data`` (``mass_gravity_fresh``: ``g`` and ``M`` are there already) and the drive
        loss's ``tanh(v / v_c)`` in its row (numpy's: numba's differs in the last bit). Returns ``q, v`` as the kernel takes them."""
        self._state = state
        q = np.ascontiguousarray(state.q, dtype=float)
        v = np.ascontiguousarray(state.v, dtype=float)
        m, d = self.dyn.model, self.dyn.data
        pin.computeCoriolisMatrix(m, d, q, v)
        if not mass_gravity_fresh:
            pin.computeGeneralizedGravity(m, d, q)
            pin.crba(m, d, q)
        if self.has_losses:
            np.tanh(np.divide(v, self.gains.friction_velocity, out=self._tanh_in), out=self._X[_DK.TANH])
        return q, v

    def _full_done(self, t: float, events: int) -> None:
        """After :func:`._kernels.update_full`: the armed time, the declarations and releases it flagged, the step count."""
        if not self.armed and self._S[_DK.S_ARMED]:
            self.armed, self.armed_at = True, float(self._S[_DK.S_ARMEDAT])
        if events:
            self._write_events(t)
        self._steps += 1

    def _write_events(self, t: float) -> None:
        """The declarations and releases :func:`._kernels.update_full` flagged, as the numpy path writes them."""
        F, names = self._F, self.robot.joint_names
        for i in np.flatnonzero(F[_DK.RELEASED]):
            self._releases.append({"joint": names[i], "t": float(t), "dead_withdrawn": bool(F[_DK.WITHDRAWN, i])})
        for i in np.flatnonzero(F[_DK.LOCKDEAD]):
            self._declarations.append({"joint": names[i], "t": float(t), "xi_hat": 0.0, "offset": float(self.offset[i]),
                                       "test": "lock", "locked": True, "at_stop": True, "already_dead": True})
        for i in np.flatnonzero(F[_DK.NEWLOCK]):
            self.declared_at[i] = t
            self._declarations.append({"joint": names[i], "t": float(t), "xi_hat": float(self.xi_hat[i]), "offset": float(self.offset[i]),
                                       "test": "lock", "locked": True, "at_stop": bool(F[_DK.ONSTOP, i])})
        for i in np.flatnonzero(F[_DK.NEW]):
            self.declared_at[i] = t
            self._declarations.append({"joint": names[i], "t": float(t), "xi_hat": float(self.xi_hat[i]), "offset": float(self.offset[i])})

    def _estimate_step(self, t: float) -> None:
        self._fit(t)
        self._declare(t)

    def _fit(self, t: float) -> None:
        g, dt = self.gains, self.dt
        uf = self.u_filtered
        theta = self.xi_hat - 1.0
        eps = self.residual - (theta * uf + self.offset)
        if not self.armed:
            self.excited[:] = False
            self.offset = self.offset + dt * g.gamma_calibration * eps
            a = dt / (0.02 + dt)
            self._eps_lp = self._eps_lp + a * (eps - self._eps_lp)
            quiet = np.all(np.abs(self._eps_lp) <= g.quiet_band + g.quiet_fraction * np.abs(uf))
            self._quiet = self._quiet + dt if quiet else 0.0
            elapsed = t - self.t0
            if (elapsed >= g.calibration and self._quiet >= g.quiet_time - 1e-12) or elapsed >= g.calibration_max:
                self.armed, self.armed_at = True, float(t)
            return
        live = ~self.dead
        self.excited = (np.abs(uf) >= g.excitation) & live
        ue2 = g.excitation**2
        d_theta = np.where(self.excited, dt * g.gamma_xi * uf * eps / (uf * uf + ue2), 0.0)
        theta = np.where(live, theta + d_theta - dt * g.xi_leak * theta, -1.0)
        # a dead joint's offset is all there is to estimate: it follows the residual fast
        self.offset = self.offset + dt * np.where(live, g.gamma_b, g.gamma_calibration) * eps
        self.xi_hat = np.clip(1.0 + theta, 0.0, 1.0)

    def expect_off_track(self) -> None:
        """The wrapping controller will gate the declarations (:meth:`set_off_track`): the compiled path then
        runs the full kernel, which knows the gate, from the start (also after :meth:`reset`)."""
        self._gated = True
        if self._compiled:
            self._full = True

    _gated = False

    def disable_compiled(self) -> None:
        """Run the numpy update (the reference implementation) from now on, also after :meth:`reset`; call before a run."""
        self._numpy_only = True
        self._compiled = self._full = False

    def set_off_track(self, off_track: np.ndarray | None) -> None:
        """Which joints are failing to track (told by the controller that wraps the diagnoser).

        While set, a joint is declared dead only while it is also off track, or (gains ``arm_gate``) while
        another joint is and this one was suspected since before: a command that cancels a slowly varying
        disturbance reads, in closed loop, exactly like a dead actuator (the residual is minus the command),
        but an arm that tracks needs no accommodation. ``None``: no such gate.
        """
        self.off_track = None if off_track is None else np.asarray(off_track, dtype=bool)
        if self._compiled:
            if self.off_track is None:
                self._S[_DK.S_HASOFF] = 0.0
            else:
                if not self._full:  # the xi_hat kernel knows no gate
                    if self._steps or self._tel_bufs is not None:
                        raise RuntimeError("Diagnoser.set_off_track: call expect_off_track() before the run (the compiled "
                                           "xi_hat kernel knows no tracking gate)")
                    self._full = True  # before the first update: the whole run is on the full kernel
                self._F[_DK.OFFT] = self.off_track
                self._S[_DK.S_HASOFF] = 1.0

    def _sensitivity_step(self) -> np.ndarray:
        """Update the window of ``u_f`` and ``u_f + r``; return the joints that look dead now."""
        g = self.gains
        tau = self.u_filtered + self.residual  # the torque the observed motion implies (nominal model)
        # the command it is compared with: the applied one, or the inner controller's demand (sensitivity_command)
        cmd = self.u_test_filtered if g.sensitivity_command == "demand" else self.u_filtered
        k = self._hist_k
        du = cmd - self._hist_u[k]
        dtau = tau - self._hist_tau[k]
        duf = self.u_filtered - self._hist_uf[k]
        self._hist_u[k], self._hist_tau[k], self._hist_uf[k] = cmd, tau, self.u_filtered
        self._hist_k = (k + 1) % len(self._hist_u)
        if self._hist_k == 0:
            self._hist_full = True
        dr = dtau - duf  # the move of the residual r itself
        # what the noise estimate learns: the move of r that neither hypothesis explains. A live actuator
        # explains the implied torque's move (r's own move is the noise: dr), a dead one the residual's
        # (r moves by minus the command's move, the implied torque stays: dtau). The smaller of the two:
        # a dead joint's residual, moving with the command it ignores, is the fault, not noise (issue 17:
        # on chain:10's light last joint learning dr raised the noise 13-fold in the 0.3 s its command took
        # to saturate, and the test's significance with it, and the dead joint was never declared)
        d2 = np.minimum(dr * dr, dtau * dtau)
        a = self.dt / g.noise_time
        if not (self._hist_full and self.armed):
            if self._hist_full:
                self._noise_dr2 = self._noise_dr2 + a * (d2 - self._noise_dr2)
            return np.zeros(self.n, dtype=bool)
        noise = np.sqrt(self._noise_dr2)
        moved = np.abs(du) > self.test_excitation + g.significance * noise
        # the implied torque's move along the command's (signed): an actuator of effectiveness xi >= 0 moves
        # it by xi du, the same way; a move against the command is not the actuator's (an outage's own step,
        # minus the torque lost, against the controller's push: issue 17, it hid the xArm7's and chain:6's
        # outages until their commands saturated and stopped moving)
        with np.errstate(divide="ignore", invalid="ignore"):
            along = np.where(moved, dtau / du, 1.0)
        self.sensitivity = np.where(moved, along, self.sensitivity)
        suspect = moved & (along < g.dead_sensitivity)
        # remembered for one window: the command may saturate (and stop moving) before the joint is off track;
        # a significant move that the torque did follow clears the suspicion
        # and it persists while the command sits on its limit (a saturated command cannot move: no new evidence;
        # the UR5's stuck shoulder: dead by this test 0.2 s after the fault, off track only 1.5 s later)
        saturated = np.abs(self._u_last) >= self.torque_limit
        age = np.where(saturated & (self._suspect_age < g.window), self._suspect_age, self._suspect_age + self.dt)
        self._suspect_age = np.where(suspect, 0.0, np.where(moved, np.inf, age))
        suspect = self._suspect_age < g.window
        # the joint's own residual noise: how much r moves over a window while nothing is suspect
        calm = ~suspect if self.off_track is None else ~suspect & ~self.off_track
        cap = (self.test_excitation + g.significance * noise) ** 2  # one outlier does not make the joint noisy
        self._noise_dr2 = np.where(calm, self._noise_dr2 + a * (np.minimum(d2, cap) - self._noise_dr2), self._noise_dr2)
        return suspect

    def set_reference(self, error: np.ndarray, v_ref: np.ndarray) -> None:
        """The tracking error ``q - q_ref`` (tangent) and the reference velocity (told by the wrapping controller; lock test)."""
        self._ref_e = np.asarray(error, dtype=float)
        self._ref_v = np.asarray(v_ref, dtype=float)
        if self._compiled:
            self._X[_DK.REFE], self._X[_DK.REFV] = self._ref_e, self._ref_v
            self._S[_DK.S_HASREF] = 1.0

    def at_stop(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(at_lower, at_upper)`` (nv,) masks: the joint rests on (or beyond) a hard stop of the nominal model."""
        iv, iq, lo, hi = self.stops
        low, up = np.zeros(self.n, dtype=bool), np.zeros(self.n, dtype=bool)
        if iv.size:
            tol = self.gains.stop_tolerance
            low[iv] = q[iq] <= lo + tol
            up[iv] = q[iq] >= hi - tol
        return low, up

    def _lock_step(self, t: float) -> None:
        """The locked-joint test (module docstring): lock, declare, release."""
        g, dt = self.gains, self.dt
        state = self._state
        v = np.asarray(state.v, dtype=float)
        still = np.abs(v) < g.still_speed
        # the residual just before the joint came to rest: a constraint that holds it shows as a move of r since then
        self._r_still0 = np.where(still & (self._still_age == 0.0), self._r_prev, self._r_still0)
        self._r_prev = self.residual.copy()
        self._still_age = np.where(still, self._still_age + dt, 0.0)
        low, up = self.at_stop(state.q)
        on_stop = low | up
        should = np.zeros(self.n, dtype=bool)
        if self._ref_v is not None:
            e = self._ref_e
            # the reference moves away from the still joint (|e| grows): a healthy joint that lags at a
            # reversal while the reference comes back towards it (e v_ref > 0) is waiting, not locked
            should = (np.abs(self._ref_v) > g.move_speed) & (e * self._ref_v <= 0.0)
            should |= (low & (e < -g.stop_margin)) | (up & (e > g.stop_margin))  # the reference is well inside the range
        self._should_age = np.where(should, self._should_age + dt, 0.0)
        # release: a locked joint that moves again
        moving = self.locked & (np.abs(v) > g.move_speed)
        for i in np.flatnonzero(moving):
            self.locked[i] = False
            withdrawn = bool(self._lock_declared[i])
            if withdrawn:
                self.dead[i] = False
                self._lock_declared[i] = False
                self.xi_hat[i], self.offset[i] = self._saved[0, i], self._saved[1, i]
                self._below[i] = 0.0
                self._suspect_age[i] = np.inf
            self._releases.append({"joint": self.robot.joint_names[i], "t": float(t), "dead_withdrawn": withdrawn})
        if not self.armed:
            return
        long_still = self._still_age >= g.lock_time - 1e-12
        # a free dead joint that comes to rest on a stop is held by it
        for i in np.flatnonzero(self.dead & ~self.locked & long_still & on_stop):
            self.locked[i] = True
            self._declarations.append({"joint": self.robot.joint_names[i], "t": float(t), "xi_hat": 0.0, "offset": float(self.offset[i]),
                                       "test": "lock", "locked": True, "at_stop": True, "already_dead": True})
        held = np.abs(self.residual - self._r_still0) > self._lock_floor() + g.significance * np.sqrt(self._noise_dr2)
        new = ~self.dead & long_still & (self._should_age >= g.lock_time - 1e-12) & held
        for i in np.flatnonzero(new):
            self._saved[:, i] = self.xi_hat[i], self.offset[i]
            self._record_declaration(int(i), t)
            self.locked[i] = True
            self._lock_declared[i] = True
            self._declarations[-1].update({"test": "lock", "locked": True, "at_stop": bool(on_stop[i])})

    def _lock_floor(self) -> np.ndarray:
        """The lock test's floor per joint [N m]: the most a healthy still joint's residual can move without a constraint.

        ``min(test_excitation, F0 + 2 K v_s M0_ii / (1 + K dt))`` (issue 17), with ``F0`` the nominal drive's Coulomb
        friction, ``K`` the observer gain, ``v_s`` = ``still_speed`` and ``M0_ii`` the nominal mass matrix's diagonal
        (with the armature) at the measured ``q`` (the compiled kernel reads it from its own ``M0``; there
        ``_mass_diag`` keeps the reset's). The lock test looks only at a joint that has been still for
        ``lock_time`` while it should move; what its residual can then show without a constraint holding it:

        - *static friction the nominal model does not hold*: the nominal loss ``F0 tanh(v / v_c)`` is 0 at rest, a
          real drive sticks up to its breakaway torque, of the order of its Coulomb friction (``F0`` is the model's
          value of it); and the plant's Coulomb friction, perturbed from ``F0`` (by 10 % in the campaigns), leaves
          ``|F - F0| tanh(v / v_c) < F0`` in the residual as the joint comes to rest;
        - *the momentum of a joint that reads still*: the residual reads ``K p / (1 + K dt)`` with ``p = M0 v``, and a
          joint counts as still at ``|v| < v_s``: the measurement error of its own velocity (under ``v_s`` when it
          reads still) at the two samples compared moves ``r`` by up to about ``2 K v_s M0_ii / (1 + K dt)`` (white velocity noise of
          ``+-2e-4 rad/s`` on a 1.8 kg m^2 joint: 0.02 N m, against this term's 0.21 N m);
        - model error that drifts while the joint is still (the gravity error as the other joints move, noise):
          what ``significance`` x the residual noise, added by the test, bounds.

        Capped at the sensitivity test's ``test_excitation`` (1 N m by default, as before on every joint whose bound
        is above it: the heavy joints keep their floor). On a light joint the absolute 1 N m was a third of its torque
        limit (chain:10's last joint: 3 N m, ``F0`` = 0.1 N m, ``M0_ii`` = 0.019 kg m^2): the jam's push took 0.15 s to
        reach it; its floor is now 0.10 N m.
        """
        g = self.gains
        K = g.observer_gain
        c = 2.0 * K * g.still_speed / (1.0 + K * self.dt)
        return np.minimum(self.test_excitation, self.friction + c * self._mass_diag)

    def _declare(self, t: float) -> None:
        g = self.gains
        if g.lock_test:
            self._lock_step(t)
        suspect = self._sensitivity_step() if g.dead_test == "sensitivity" else self.xi_hat < g.dead_threshold
        self._suspect_since[:] = np.where(suspect, np.minimum(self._suspect_since, t), np.inf)
        below = suspect & ~self.dead
        if self.off_track is not None:
            gate = self.off_track
            if g.arm_gate:  # while some joint is off track, open for a joint suspected since before then
                arm_off = bool(self.off_track.any())
                self._arm_off_since = min(self._arm_off_since, t) if arm_off else np.inf
                if arm_off:
                    gate = gate | (self._suspect_since < self._arm_off_since)
            below &= gate
        self._below = np.where(below, self._below + self.dt, 0.0)
        new = below & (self._below >= g.dwell - 1e-12)
        for i in np.flatnonzero(new):
            self._record_declaration(i, t)

    def _record_declaration(self, i: int, t: float) -> None:
        # dead: the applied torque does not depend on the command (xi = 0), and what it
        # applies is what the residual shows with the command taken out
        self.offset[i] = self.residual[i] + self.u_filtered[i]
        self.xi_hat[i] = 0.0
        self.dead[i] = True
        self.declared_at[i] = t
        self._declarations.append(
            {"joint": self.robot.joint_names[i], "t": float(t), "xi_hat": float(self.xi_hat[i]), "offset": float(self.offset[i])}
        )

    @property
    def reads_demand(self) -> bool:
        """The sensitivity test reads the inner controller's demand: :meth:`command_issued` needs ``cancelled``."""
        return self.gains.sensitivity_command == "demand"

    def command_issued(self, t: float, u: np.ndarray, cancelled: np.ndarray | None = None,
                       divisor: np.ndarray | None = None) -> None:
        """The command the controller issued at ``t``, and the estimate-based compensations it carries.

        The wrapping controller made ``u = demand / divisor - cancelled`` from the inner controller's
        ``demand``: ``cancelled`` cancels the residual as a disturbance estimate (None: nothing),
        ``divisor`` is the effectiveness the demand was divided by (None: 1). With
        ``sensitivity_command = "demand"`` the sensitivity test compares the implied torque with
        ``divisor (clip(u) + cancelled)`` (paired with ``u`` when it arrives, after any measurement
        delay). The oracle latches ``u``.
        """
        if self.reads_demand:
            nxt = np.empty((2, self.n))
            nxt[0] = 0.0 if cancelled is None else cancelled
            nxt[1] = 1.0 if divisor is None else divisor
            self._demand_next = nxt

    # ------------------------------------------------------------------ outputs
    def estimate(self) -> Estimate:
        return Estimate(self.residual.copy(), self.xi_hat.copy(), self.offset.copy(), self.dead.copy())

    def passive_torque(self) -> np.ndarray:
        """The torque each joint applies with its command at 0, as far as the nominal model sees it [N m].

        The actuator's torque ``b_hat`` less the nominal drive loss (low-passed like the
        residual): the torque a nominal inverse dynamics without friction must be given.
        """
        return self.offset - self.loss_filtered

    TELEMETRY_KEYS = ("fdi_residual", "fdi_xi_hat", "fdi_offset", "fdi_dead", "fdi_excited", "fdi_armed")

    def telemetry_layout(self) -> dict[str, tuple[int, ...]] | None:
        """Per-sample shapes of :meth:`telemetry` if :meth:`record_telemetry` can write it into buffers (compiled path)."""
        if not self._compiled:
            return None
        if self._full:  # the numpy path's keys, in its order (fdi_sensitivity, fdi_noise and fdi_locked too)
            return {k: np.shape(v) for k, v in self.telemetry().items()}
        return {k: (() if k == "fdi_armed" else (self.n,)) for k in self.TELEMETRY_KEYS}

    #: the per-joint signals the full kernel writes as consecutive rows of one block
    FULL_ROWS = ("fdi_residual", "fdi_xi_hat", "fdi_offset", "fdi_dead", "fdi_excited", "fdi_sensitivity", "fdi_noise")
    _tel_full: tuple | None = None
    _tel_none: tuple | None = None
    _tel_dict: dict | None = None

    def _bind_full(self, buffers: dict[str, np.ndarray] | None) -> None:
        """Find the buffers of :meth:`telemetry` as rows ``i0 ..`` of one block (the loop's layout) for the kernel."""
        self._tel_full, self._tel_dict = self._tel_none, None
        if buffers is None:
            return
        self._tel_dict = {k: buffers[k] for k in self.telemetry()}
        first = buffers[self.FULL_ROWS[0]]
        base = first.base
        if not (isinstance(base, np.ndarray) and base.ndim == 3 and base.flags.c_contiguous and base.dtype == np.float64):
            return
        stride = base.strides[0]
        i0, rem = divmod(first.ctypes.data - base.ctypes.data, stride)
        if rem or not 0 <= i0 <= base.shape[0] - len(self.FULL_ROWS):
            return
        if not all(buffers[k].ctypes.data == base[i0 + j].ctypes.data and buffers[k].shape == base[i0 + j].shape
                   for j, k in enumerate(self.FULL_ROWS)):
            return
        A = buffers["fdi_armed"]
        L = buffers.get("fdi_locked", self._tel_none[3])
        if not (A.dtype == np.float64 and A.ndim == 1 and A.flags.c_contiguous and L.dtype == np.float64 and L.ndim == 2
                and L.flags.c_contiguous):
            return
        self._tel_full = (base, int(i0), A, L)

    _tel_block: np.ndarray | None = None

    def bind_telemetry(self, buffers: dict[str, np.ndarray] | None) -> None:
        if self._full:
            self._bind_full(buffers)
            return
        self._tel_bufs = None if buffers is None else tuple(buffers[k] for k in self.TELEMETRY_KEYS)
        self._tel_block = None
        if buffers is not None:  # the five per-joint signals as rows of one block: recorded by the update kernel
            rows = self.TELEMETRY_KEYS[:5]
            base = buffers[rows[0]].base
            if (isinstance(base, np.ndarray) and base.ndim == 3 and base.shape[0] == len(rows) and base.flags.c_contiguous
                    and all(buffers[k].ctypes.data == base[i].ctypes.data and buffers[k].shape == base[i].shape for i, k in enumerate(rows))):
                self._tel_block = base

    def record_telemetry(self, row: int) -> None:
        """Write :meth:`telemetry` into row ``row`` of the bound buffers."""
        if self._full:
            if self._tel_full is not self._tel_none:
                _DK.record_full(row, self._X, self._F, self._S, *self._tel_full)
            else:  # buffers of another layout: copied from the dict
                for k, val in self.telemetry().items():
                    self._tel_dict[k][row] = val
            return
        _DK.record(row, self._X, self._F, self._S, *self._tel_bufs)

    def telemetry(self) -> dict[str, np.ndarray]:
        out = {
            "fdi_residual": self.residual.copy(),
            "fdi_xi_hat": self.xi_hat.copy(),
            "fdi_offset": self.offset.copy(),
            "fdi_dead": self.dead.astype(np.int8),
            "fdi_excited": self.excited.astype(np.int8),
            "fdi_sensitivity": np.clip(self.sensitivity, -1e3, 1e3),
            "fdi_noise": np.sqrt(self._noise_dr2),
            "fdi_armed": np.int8(self.armed),
        }
        if self.gains.lock_test:
            out["fdi_locked"] = self.locked.astype(np.int8)
        return out

    def report(self) -> dict:
        names = self.robot.joint_names
        return {
            "diagnoser": self.name,
            "oracle": self.oracle,
            "armed_at": self.armed_at,
            "gains": asdict(self.gains),
            "declarations": list(self._declarations),
            "releases": list(self._releases),
            "final_xi_hat": dict(zip(names, self.xi_hat.tolist())),
            "final_offset": dict(zip(names, self.offset.tolist())),
        }


# ---------------------------------------------------------------------------
# The labelled oracle
# ---------------------------------------------------------------------------

TOTAL_LOSS_MODES = TOTAL_LOSS


class OracleDiagnoser(Diagnoser):
    """ORACLE, an upper bound for comparison only: told the fault schedule, reports the truth.

    It gets the faults as plain parameters (copied from the scenario's fault
    list by the scenario builder; it imports nothing of the plant), declares a
    stuck or out joint dead at the fault's start, reports the told
    effectiveness of a loss of effectiveness and the told torque of a stuck
    actuator or a bias, and no disturbance or model error (which it is not
    told). It still runs the momentum residual, for the record.

    Args:
        robot: the nominal robot.
        faults: dicts with ``joint`` (name), ``mode``, ``start``, ``end``,
            ``effectiveness``, ``value``, ``amplitude``, ``omega`` (as in a
            scenario's ``[[faults]]``).

    """

    name = "oracle"
    oracle = True

    def __init__(self, robot: Robot, faults: Sequence[dict], gains: DiagnoserGains | None = None, torque_limit=None) -> None:
        names = robot.joint_names
        self.faults = []
        for k, f in enumerate(faults):
            if f["joint"] not in names:
                raise ValueError(f"oracle fault {k}: unknown joint {f['joint']!r}; the robot's joints are: {', '.join(names)}")
            self.faults.append({**f, "index": names.index(f["joint"])})
        self.faults.sort(key=lambda f: f["start"])
        super().__init__(robot, gains, torque_limit)

    def reset(self, t0: float, state: State, dt: float) -> None:
        super().reset(t0, state, dt)
        self._latched: dict[int, float] = {}

    def passive_torque(self) -> np.ndarray:
        """The told actuator torque (as before the drive-loss model: the oracle's verdicts do not move with it)."""
        return self.offset.copy()

    def _active(self, i: int, t: float) -> tuple[int, dict] | None:
        current = None
        for k, f in enumerate(self.faults):
            if f["index"] == i and f["start"] <= t and (f.get("end") is None or t < f["end"]):
                current = (k, f)
        return current

    def _truth(self, t: float) -> None:
        xi = np.ones(self.n)
        b = np.zeros(self.n)
        dead = np.zeros(self.n, dtype=bool)
        for i in range(self.n):
            act = self._active(i, t)
            if act is None:
                continue
            k, f = act
            mode = f["mode"]
            if mode == "loe":
                xi[i] = f["effectiveness"]
            elif mode == "bias":
                b[i] = (f.get("value") or 0.0) + f.get("amplitude", 0.0) * np.sin(f.get("omega", 0.0) * t)
            elif mode in TOTAL_LOSS_MODES:
                xi[i], dead[i] = 0.0, True
                if mode == "stuck":
                    b[i] = f["value"] if f.get("value") is not None else self._latched.get(k, 0.0)
        for i in np.flatnonzero(dead & ~self.dead):
            self.offset[i] = b[i]
            self.xi_hat[i] = 0.0
            self._record_declaration(i, t)
        self.dead = dead  # told when a fault ends, too
        self.xi_hat, self.offset = xi, b

    def update(self, t: float, state: State, u_prev: np.ndarray) -> Estimate:
        super().update(t, state, u_prev)
        self._truth(t)  # also while the residual still waits for a delayed measurement
        return self.estimate()

    def _estimate_step(self, t: float) -> None:
        pass  # told, not estimated

    def command_issued(self, t: float, u: np.ndarray, cancelled: np.ndarray | None = None,
                       divisor: np.ndarray | None = None) -> None:
        """Latch the own command at a stuck fault's first sample (a stuck fault with no given value holds it)."""
        for k, f in enumerate(self.faults):
            if f["mode"] == "stuck" and f.get("value") is None and k not in self._latched and f["start"] <= t:
                if f.get("end") is None or t < f["end"]:
                    self._latched[k] = float(np.clip(u[f["index"]], -self.torque_limit[f["index"]], self.torque_limit[f["index"]]))
