"""``ppgeneric/FaultyArm-v0``: the faulty arm as a Gymnasium environment.

The environment does not integrate anything itself. Each episode is one call of
:func:`ppgeneric.sim.loop.simulate` (through :func:`ppgeneric.scenario.assembly.run_setup`),
run in a greenlet, with a controller in the loop that hands the measured state to the
agent and waits for its action. The plant, sensors, faults, disturbances and the base
controller are therefore exactly those of ``ppgeneric run``: with a zero residual an
episode *is* the base controller's run, sample for sample.

Episode
    At ``reset(seed=...)`` a case is drawn from the fault distribution (in a sweep's
    vocabulary: fault modes x joints x levels x start times, plus seeded plant
    perturbations, disturbance and sensor noise seeds) with the environment's
    ``np_random``, so the same seed gives the same plant, faults and noise. The policy
    acts every ``action_every`` control samples (zero-order hold of its action; the base
    controller still runs at the control rate). The episode is ``truncated`` at the
    horizon and ``terminated`` when the run diverges (:class:`ppgeneric.sim.loop.Divergence`).

Action (``Box(-1, 1, (nv,))``)
    ``action="torque"``: ``u = a * effort`` (``effort``: the URDF effort limit, else the
    plant's torque limit, else ``effort=``); ``action="residual"`` (default):
    ``u = u_base + residual_scale * a * effort`` on top of the base controller (``base=``:
    any registered controller, e.g. ``pdg``, ``rl_ppftc``, ``ppftc``). Either is then
    clipped to the controller's torque limit and saturated by the plant.

Observation (``Box(-inf, inf, (dim,))``, float64; :meth:`FaultyArmEnv.observation_layout`)
    measured ``q`` (nq: Pinocchio's (cos, sin) pair for a continuous joint), measured
    ``v`` (nv), ``q_ref`` (nq), ``v_ref`` (nv), the error ``e = q (-) q_ref`` (nv), the
    error over the prescribed envelope ``e / rho(t)`` (nv; 0 while the envelope is
    unbounded), in residual mode the base command ``u_base / effort`` (nv), and with
    ``history = H`` the previous ``H`` decision points' ``e``, ``v`` and applied command
    ``u / effort`` (3 nv each; fault-agnostic: what a real controller could log). Never the
    fault schedule, unless ``oracle=True`` appends the ORACLE block: per joint a one-hot of
    the active fault mode (``len(MODES) x nv``) read off the true plant.

Reward (per decision, over the joints in ``reward_joints``)
    ``r = - w_error * mean_j min((e_j / (error_fraction * rho_j(t)))^2, 1)
    - w_effort * mean_j a_j^2 - w_outside * mean_j [|e_j| >= rho_j(t)]``, with ``e`` the
    measured error at the end of the decision period and ``rho(t)`` the prescribed
    envelope ``tan(aleph(t))`` of the paper's eq. 6 with the scenario's ``T_d`` and the
    task envelope of the campaigns (:func:`ppgeneric.campaigns.assessors.task_envelope`).
    A divergence adds ``-(w_error + w_effort + w_outside)`` for every decision left (as if
    each remaining one were the worst possible), so ending an episode early never pays.
    ``reward_joints="actuated"`` (default) leaves out joints whose actuator is dead
    (stuck, outage, jammed) at that time: the reward, unlike the observation, is the
    designer's and may use the truth; ``"all"`` scores every joint.

``info``
    Every step: ``t`` [s]. At the end of an episode: ``metrics`` (the same dict as a run's
    ``metrics.json``, :func:`ppgeneric.metrics.compute_metrics`, over the horizon), ``case``
    (what was drawn) and ``divergence`` (``None`` or its text).
"""

from __future__ import annotations

import copy
import math
import os
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any

import gymnasium as gym
import numpy as np
import pinocchio as pin
from gymnasium import spaces

from ..campaigns.assessors import task_envelope
from ..campaigns.sweep import FaultGrid, _apply_random, _fault_entries
from ..controllers.registry import REGISTRY, controller_names
from ..errors import PPGenericError, ScenarioError
from ..fault_modes import MODES, TOTAL_LOSS
from ..metrics import compute_metrics
from ..performance import PredefinedTimeAngle
from ..scenario.assembly import Setup, build, build_robot, run_setup
from ..scenario.schema import Scenario, load_scenario, scenario_from_dict, scenario_to_dict
from ..sim.loop import SimulationResult

try:
    import greenlet as _greenlet
except ImportError as e:  # pragma: no cover - the [gym] extra installs it
    raise ImportError("ppgeneric.envs needs greenlet and gymnasium: pip install 'ppgeneric[gym]'") from e

ENV_ID = "ppgeneric/FaultyArm-v0"
ACTIONS = ("residual", "torque")
_TOTAL_CODES = np.array([MODES.index(m) for m in TOTAL_LOSS])

#: the paper's fault distribution (scenarios/paper_campaign.toml): every Table I mode (and no fault)
#: on each joint, starting in the transient (1 s) or in the steady window (4 s), the paper's levels
PAPER_FAULTS: dict[str, Any] = {
    "modes": "all",
    "joints": "all",
    "starts": [1.0, 4.0],
    "params": {"loe": {"effectiveness": 0.7}, "stuck": {"value": 2.0}, "bias": {"value": 2.0, "amplitude": 1.0, "omega": 2.0}},
}
#: ... over seeded plant perturbations of 10-30 % (the campaign's random axes)
PAPER_RANDOM: dict[str, Any] = {"perturbation_seed": True, "perturbation_size": [0.1, 0.3]}


@dataclass(frozen=True)
class RewardWeights:
    """Weights of the reward (module docstring); all >= 0."""

    error: float = 1.0
    effort: float = 0.01
    outside: float = 1.0
    error_fraction: float = 0.05

    def __post_init__(self) -> None:
        for k in ("error", "effort", "outside"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"reward weight {k!r} must be finite and >= 0, got {v}")
        if not (math.isfinite(self.error_fraction) and self.error_fraction > 0):
            raise ValueError(f"reward error_fraction must be > 0, got {self.error_fraction}")

    @property
    def worst(self) -> float:
        return self.error + self.effort + self.outside


@dataclass(frozen=True)
class RandomDraws:
    """Which seeds an episode draws (the campaigns' ``[random]`` axes; ``sensor_seed`` also reseeds sensor noise)."""

    perturbation_seed: bool = True
    perturbation_size: float | tuple[float, float] | None = None
    disturbance_seed: bool = False
    sensor_seed: bool = False

    @classmethod
    def of(cls, d: RandomDraws | dict | None) -> RandomDraws:
        if d is None or isinstance(d, RandomDraws):
            return d or cls()
        allowed = {"perturbation_seed", "perturbation_size", "disturbance_seed", "sensor_seed"}
        extra = sorted(set(d) - allowed)
        if extra:
            raise ScenarioError(f"random: unknown key(s) {extra}; valid: {', '.join(sorted(allowed))}")
        size = d.get("perturbation_size")
        if size is not None:
            lo, hi = (size, size) if isinstance(size, (int, float)) else tuple(size)
            if not (0 <= lo <= hi < 1):
                raise ScenarioError(f"random.perturbation_size: need 0 <= lo <= hi < 1, got {size}")
            size = float(lo) if lo == hi else (float(lo), float(hi))
        return cls(bool(d.get("perturbation_seed", True)), size, bool(d.get("disturbance_seed", False)), bool(d.get("sensor_seed", False)))


@dataclass
class Case:
    """One drawn episode: its fault entry, seeds and the scenario built from them."""

    index: int
    axes: dict
    draw: dict
    scenario: Scenario = field(repr=False)

    def to_dict(self) -> dict:
        return {"fault_case": self.index, **self.axes, **{k: v for k, v in self.draw.items() if v is not None}}


class _Hook:
    """The controller in the loop: the base controller (residual mode) plus the agent's action.

    Duck-types :class:`ppgeneric.controllers.controller.Controller` for
    :func:`ppgeneric.sim.loop.simulate`: telemetry is the base controller's, handed through
    unchanged, so a run with a zero action records exactly what the base controller's run does.
    """

    def __init__(self, env: FaultyArmEnv, base, residual: bool, scale: np.ndarray, limit: np.ndarray, every: int, K: int) -> None:
        self.env, self.base, self.residual = env, base, residual
        self.scale, self.limit, self.every, self.K = scale, limit, every, K
        self.neg_limit, self.clip = -limit, bool(np.isfinite(limit).any())
        self.name = ("policy+" + base.name) if residual else "policy"
        self.action = np.zeros_like(scale)
        self.delta = np.zeros_like(scale)  # the torque the action adds (residual) or is (torque) [N m]
        self.u = np.zeros_like(scale)
        self.u_base = np.zeros_like(scale)
        self.k = 0
        self.final_report: dict | None = None
        self.last = None

    # -- the Controller interface, the base controller's where it has one
    def reset(self, t0, state, dt) -> None:
        self.k = 0
        self.base.reset(t0, state, dt)

    @property
    def telemetry_row(self) -> int:
        return self.base.telemetry_row

    @telemetry_row.setter
    def telemetry_row(self, k: int) -> None:
        self.base.telemetry_row = k

    def telemetry(self):
        return self.base.telemetry()

    def telemetry_layout(self):
        return self.base.telemetry_layout() if hasattr(self.base, "telemetry_layout") else None

    def bind_telemetry(self, buffers) -> None:
        if hasattr(self.base, "bind_telemetry"):
            self.base.bind_telemetry(buffers)

    def report(self) -> dict:
        return self.final_report if self.final_report is not None else self.base.report()

    def compute(self, t, state, ref):
        k = self.k
        self.k = k + 1
        if k == self.K:  # the horizon: the run's report as a run of the horizon ends it
            self.final_report = copy.deepcopy(self.base.report())  # a snapshot: a report may hold live objects
        u_base = self.base.compute(t, state, ref) if self.residual else None
        if k % self.every == 0 and k <= self.K:
            self.last = (t, state, ref, u_base)  # k == K: the final observation (the run goes one period past the horizon for it)
            a = self.env._yield_to_agent(k // self.every, t, state, ref, u_base)
            if a is not None:
                self.action = a
                self.delta = a * self.scale
        if self.residual:
            u = u_base + self.delta
            self.u_base = u_base
        else:
            u = self.delta
        # the controller's own clipping (the base already clipped u_base: a zero action leaves it as it is)
        if self.clip:
            np.minimum(np.maximum(u, self.neg_limit, out=self.u), self.limit, out=self.u)
            return self.u
        self.u[:] = u
        return self.u


class FaultyArmEnv(gym.Env):
    """The faulty arm (module docstring: episode, action, observation, reward, info).

    Args:
        scenario: a scenario file or :class:`~ppgeneric.scenario.schema.Scenario` (default:
            ``scenarios/paper_2dof_nofault.toml``'s arm, the paper's two-link arm); or
        robot: instead of a scenario, a URDF path or example-robot-data name, with
            ``run --robot``'s derived defaults (``robot_options``: ``derive_scenario``'s keyword
            arguments, e.g. ``T_d``, ``perturbation``, ``seed``).
        horizon: episode length [s] (default: the scenario's).
        faults: the fault distribution in a sweep's ``[grid.faults]`` vocabulary (``modes``,
            ``joints``, ``starts``, ``params`` with one or more level tables per mode,
            ``duration``); ``None`` keeps the scenario's own faults; :data:`PAPER_FAULTS`
            is the paper campaign's.
        random: seeds drawn per episode (:class:`RandomDraws` or its dict).
        action: ``"residual"`` or ``"torque"``.
        base: the base controller of the residual (a registered kind or a table with
            ``kind``); default the scenario's controller. The scenario controller's
            envelope parameters are passed on where the base has them (as a sweep does).
        residual_scale: the residual's range as a fraction of the effort limit.
        effort: torque scale [N m] where the robot has no finite effort limit.
        action_every: control samples per decision (>= 1; the action is held in between).
        history: decision points of fault-agnostic history in the observation.
        oracle: append the ORACLE block (the true active fault modes) to the observation.
        reward: :class:`RewardWeights` or its dict.
        reward_joints: ``"actuated"`` or ``"all"``.

    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        scenario: Scenario | str | os.PathLike | None = None,
        *,
        robot: str | None = None,
        robot_options: dict | None = None,
        horizon: float | None = None,
        faults: dict | None = None,
        random: RandomDraws | dict | None = None,
        action: str = "residual",
        base: str | dict | None = None,
        residual_scale: float = 0.1,
        effort: float | np.ndarray | None = None,
        action_every: int = 1,
        history: int = 0,
        oracle: bool = False,
        reward: RewardWeights | dict | None = None,
        reward_joints: str = "actuated",
    ) -> None:
        super().__init__()
        if action not in ACTIONS:
            raise ValueError(f"action must be one of {', '.join(ACTIONS)}, got {action!r}")
        if reward_joints not in ("actuated", "all"):
            raise ValueError(f"reward_joints must be 'actuated' or 'all', got {reward_joints!r}")
        if int(action_every) < 1 or int(action_every) != action_every:
            raise ValueError(f"action_every must be an integer >= 1, got {action_every}")
        if int(history) < 0 or int(history) != history:
            raise ValueError(f"history must be an integer >= 0, got {history}")
        if not (math.isfinite(residual_scale) and residual_scale > 0):
            raise ValueError(f"residual_scale must be > 0, got {residual_scale}")
        if scenario is not None and robot is not None:
            raise PPGenericError(f"give a scenario ({scenario!r}) or robot= ({robot!r}), not both")
        if robot is not None:
            from ..scenario.derive import derive_scenario

            opts = {"horizon": horizon or 10.0, **(robot_options or {})}
            opts.setdefault("T_d", min(2.0, 0.5 * opts["horizon"]))
            sc = derive_scenario(robot, **opts).scenario
        else:
            from ..scenario.locate import find_scenario

            sc = scenario if isinstance(scenario, Scenario) else load_scenario(find_scenario(str(scenario or "paper_2dof_nofault")))
        self.action_mode, self.residual_scale = action, float(residual_scale)
        self.action_every, self.history, self.oracle = int(action_every), int(history), bool(oracle)
        self.reward_weights = reward if isinstance(reward, RewardWeights) else RewardWeights(**(reward or {}))
        self.reward_joints = reward_joints
        self.random = RandomDraws.of(random)
        self.robot = build_robot(sc)
        n, nq = self.robot.nv, self.robot.nq
        self._base_dict = scenario_to_dict(sc)
        self._base_dir = sc.base_dir
        if horizon is not None:
            self._base_dict["simulation"]["horizon"] = float(horizon)
        if base is not None:
            self._base_dict["controller"] = self._base_controller(base, self._base_dict["controller"])
        self.horizon = float(self._base_dict["simulation"]["horizon"])
        self.control_dt = 1.0 / float(self._base_dict["simulation"]["control_rate"])
        self.K = int(round(self.horizon / self.control_dt))  # control samples in the horizon
        if self.K % self.action_every:
            raise ValueError(f"action_every = {self.action_every} must divide the {self.K} control samples of the horizon")
        self.decisions = self.K // self.action_every
        self.fault_grid = None if faults is None else _fault_grid(faults)
        limits = dict(zip(self.robot.joint_names, self.robot.effort_limit.tolist()))
        self._fault_cases = _fault_entries(self.fault_grid, self.robot.joint_names, limits) if self.fault_grid else None
        self._sc = scenario_from_dict(self._base_dict, self._base_dir, "FaultyArmEnv")
        setup = build(self._sc, self.robot)  # checks the scenario once, here, and gives the limits
        self.effort = self._effort(effort, setup)
        self.limit = np.asarray(setup.controller.torque_limit, dtype=float) if hasattr(setup.controller, "torque_limit") else np.full(n, np.inf)
        # the task envelope of the campaigns, from the scenario as given (the same whatever base= runs)
        judged = SimpleNamespace(scenario=sc, robot=self.robot)
        self.envelope_angle = PredefinedTimeAngle(float(self._sc.simulation.T_d), np.arctan(task_envelope(judged)))
        self.base_name = setup.controller.name
        # spaces
        self._layout: list[tuple[str, int]] = [("q", nq), ("v", n), ("q_ref", nq), ("v_ref", n), ("error", n), ("error_over_envelope", n)]
        if action == "residual":
            self._layout.append(("u_base_over_effort", n))
        for h in range(1, self.history + 1):
            self._layout += [(f"history[-{h}].error", n), (f"history[-{h}].v", n), (f"history[-{h}].u_over_effort", n)]
        if self.oracle:
            self._layout.append(("ORACLE.fault_mode_one_hot", len(MODES) * n))
        dim = sum(m for _, m in self._layout)
        self.observation_space = spaces.Box(-np.inf, np.inf, (dim,), dtype=np.float64)
        self.action_space = spaces.Box(-1.0, 1.0, (n,), dtype=np.float32)
        self._glet = None
        self._setup: Setup | None = None
        self._case: Case | None = None
        self._flat = self.robot.nq == self.robot.nv
        self._uniform = np.full(n, 1.0 / n)
        self._tables()

    # ------------------------------------------------------------------ construction helpers
    @staticmethod
    def _base_controller(base: str | dict, scenario_ctrl: dict) -> dict:
        d = {"kind": base} if isinstance(base, str) else dict(base)
        kind = d.get("kind")
        if kind not in REGISTRY:
            raise ScenarioError(f"base: unknown controller {kind!r}; valid: {', '.join(controller_names())}")
        if kind == scenario_ctrl.get("kind"):
            return {**scenario_ctrl, **d}
        fields = REGISTRY[kind].params.model_fields
        common = {k: v for k, v in scenario_ctrl.items() if k in ("aleph_inf", "kappa", "clamp_fraction") and k in fields}
        return {**common, **d}

    def _effort(self, effort, setup: Setup) -> np.ndarray:
        n = self.robot.nv
        if effort is not None:
            e = np.broadcast_to(np.asarray(effort, dtype=float), (n,)).copy()
        else:
            e = self.robot.effort_limit.copy()
            bad = ~(np.isfinite(e) & (e > 0))
            e[bad] = np.asarray(setup.plant.torque_limit, dtype=float)[bad]
        bad = ~(np.isfinite(e) & (e > 0))
        if bad.any():
            names = [self.robot.joint_names[i] for i in np.flatnonzero(bad)]
            raise ValueError(f"joint(s) {names} have no finite effort limit in the URDF or the plant: give effort= [N m]")
        return e

    def observation_layout(self) -> list[tuple[str, int]]:
        """``(name, size)`` of the observation's blocks, in order."""
        return list(self._layout)

    # ------------------------------------------------------------------ episodes
    @property
    def fault_cases(self) -> int:
        """Number of fault entries of the distribution (1: the scenario's own faults)."""
        return 1 if self._fault_cases is None else len(self._fault_cases)

    def draw_case(self, rng: np.random.Generator, index: int | None = None) -> Case:
        """The episode's case: a fault entry (uniformly, or entry ``index``) and seeds drawn with ``rng``."""
        d = copy.deepcopy(self._base_dict)
        axes: dict = {"fault_mode": "base", "fault_joint": None, "fault_start": None}
        idx = -1
        if self._fault_cases is not None:
            drawn = int(rng.integers(len(self._fault_cases)))  # always drawn, so that index= does not shift the seeds
            idx = drawn if index is None else int(index)
            if not 0 <= idx < len(self._fault_cases):
                raise IndexError(f"fault case {idx} out of range: the distribution has {len(self._fault_cases)}")
            axes, faults, intermittent = self._fault_cases[idx]
            axes = dict(axes)
            if faults is not None:
                d["faults"] = copy.deepcopy(faults)
            if intermittent is not None:
                d["intermittent_faults"] = copy.deepcopy(intermittent)
        r = self.random
        pseed, dseed, iseed, sseed = (int(x) for x in rng.integers(0, 2**31 - 1, size=4))
        u = float(rng.uniform())
        size = None
        if r.perturbation_size is not None:
            lo, hi = (r.perturbation_size, r.perturbation_size) if isinstance(r.perturbation_size, (int, float)) else r.perturbation_size
            size = lo + (hi - lo) * u
        draw = {"perturbation_seed": pseed if r.perturbation_seed else None, "perturbation_size": size,
                "disturbance_seed": dseed if r.disturbance_seed else None, "intermittent_seed": iseed if d.get("intermittent_faults") else None}
        _apply_random(d, draw)
        if r.sensor_seed and d.get("sensors"):
            d["sensors"]["seed"] = sseed
            draw["sensor_seed"] = sseed
        return Case(idx, axes, draw, scenario_from_dict(d, self._base_dir, "FaultyArmEnv episode"))

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """A new episode.

        ``options``: ``{"fault_case": i}`` takes fault entry ``i`` of the distribution (seeds drawn as usual);
        ``{"case": Case}`` replays a drawn case (its scenario as it is).
        """
        super().reset(seed=seed)
        self._stop()
        options = options or {}
        case = options.get("case") or self.draw_case(self.np_random, options.get("fault_case"))
        self._case = case
        self._setup = setup = build(case.scenario, self.robot)
        residual = self.action_mode == "residual"
        self._hook = _Hook(self, setup.controller, residual, self.effort * (self.residual_scale if residual else 1.0),
                           self.limit, self.action_every, self.K)
        setup.controller = self._hook
        self._hist = np.zeros((max(self.history, 1), 3, self.robot.nv))
        self._has_faults = bool(setup.plant.faults)
        self._decision = 0
        self._result: SimulationResult | None = None
        self._glet = _greenlet.greenlet(self._episode)
        self._caller = _greenlet.getcurrent()
        self._glet.parent = self._caller
        msg = self._glet.switch()
        if msg[0] != "obs":  # diverged before the first decision (cannot happen at k = 0: the run starts there)
            raise RuntimeError("the episode ended before its first observation")
        return msg[1], {"t": 0.0, "case": case.to_dict()}

    def _episode(self):
        return ("done", run_setup(self._setup, horizon=self.horizon + self.action_every * self.control_dt))

    def _yield_to_agent(self, i, t, state, ref, u_base):
        """Decision ``i`` (at ``t = i * action_every * control_dt``): hand the observation over, take the action."""
        obs = self._observe(i, state, ref, u_base)
        return self._caller.switch(("obs", obs, i, t, state, ref))

    def step(self, action):
        if self._glet is None or self._glet.dead:
            raise RuntimeError("step() after the episode ended: call reset()")
        a = np.asarray(action, dtype=float).reshape(self.robot.nv)
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action must be finite, got {a}")
        a = np.minimum(np.maximum(a, -1.0), 1.0)
        hook = self._hook
        # history: this decision point's e, v and the command it leads to (base + action)
        if self.history:
            t, state, ref, u_base = hook.last
            self._hist[1:] = self._hist[:-1]
            self._hist[0, 0] = self._error(state.q, ref.q)
            self._hist[0, 1] = state.v
            u = (u_base + a * hook.scale) if u_base is not None else a * hook.scale
            self._hist[0, 2] = np.minimum(np.maximum(u, -self.limit), self.limit) / self.effort
        self._caller = _greenlet.getcurrent()
        self._glet.parent = self._caller
        msg = self._glet.switch(a)
        self._decision += 1
        if msg[0] == "obs":
            _, obs, i, t, state, ref = msg
            reward = self._reward(i, t, state, ref, a)
            if i < self.decisions:
                return obs, reward, False, False, {"t": t}
            # the horizon: let the run finish (the action is held for the one period past it that produced this observation)
            msg = self._glet.switch(None)
            result = _first(msg[1], self.K)
            return obs, reward, False, True, self._final_info(result, t)
        # the run ended early: it diverged
        result = msg[1]
        t, state, ref, u_base = hook.last
        obs = self._observe(int(round(t / (self.action_every * self.control_dt))), state, ref, u_base)
        reward = -self.reward_weights.worst * (self.decisions - self._decision + 1)
        return obs, float(reward), True, False, self._final_info(result, float(result.t[-1]) if len(result.t) else 0.0)

    def _final_info(self, result: SimulationResult, t: float) -> dict:
        self._result = result
        metrics = compute_metrics(result, self._setup.steady_from, self._setup.plant.faults)
        return {"t": t, "metrics": metrics, "case": self._case.to_dict(),
                "divergence": None if result.divergence is None else str(result.divergence)}

    @property
    def result(self) -> SimulationResult | None:
        """The last finished episode's recorded run (over the horizon)."""
        return self._result

    @property
    def setup(self) -> Setup | None:
        """The current episode's setup (plant, faults, ...): for evaluation, never for a policy."""
        return self._setup

    # ------------------------------------------------------------------ observation and reward
    def _error(self, q, q_ref) -> np.ndarray:
        return q - q_ref if self._flat else pin.difference(self.robot.model, q_ref, q)

    def _rho(self, t: float | np.ndarray) -> np.ndarray:
        """The prescribed envelope ``tan(aleph(t))`` [rad or m] (inf while ``aleph = pi/2``); ``t`` (m,) gives (m, nv)."""
        t = np.asarray(t, dtype=float)
        a = self.envelope_angle.value(np.broadcast_to(t[..., None], t.shape + (self.robot.nv,)))
        with np.errstate(over="ignore"):
            return np.where(a >= 0.5 * np.pi - 1e-12, np.inf, np.tan(a))

    def _tables(self) -> None:
        """Per decision point: ``1 / rho`` and the reward's ``1 / (error_fraction rho)`` (the envelope depends on t alone)."""
        t = np.arange(self.decisions + 1) * (self.action_every * self.control_dt)
        self._rho_table = self._rho(t)
        self._inv_rho = 1.0 / self._rho_table
        self._inv_scaled = self._inv_rho / self.reward_weights.error_fraction
        self._dead_lut = np.isin(np.arange(len(MODES)), _TOTAL_CODES)

    def _observe(self, i: int, state, ref, u_base) -> np.ndarray:
        e = self._error(state.q, ref.q)
        parts = [state.q, state.v, ref.q, ref.v, e, e * self._inv_rho[i]]
        if u_base is not None:
            parts.append(u_base / self.effort)
        if self.history:
            parts.append(self._hist[: self.history].reshape(-1))
        if self.oracle:  # labelled: the true plant's fault modes
            oh = np.zeros((self.robot.nv, len(MODES)))
            oh[np.arange(self.robot.nv), self._setup.plant.faults.mode_codes(i * self.action_every * self.control_dt)] = 1.0
            parts.append(oh.reshape(-1))
        return np.concatenate(parts)

    def _reward(self, i: int, t: float, state, ref, a) -> float:
        w = self.reward_weights
        e = self._error(state.q, ref.q)
        n = self.robot.nv
        if self.reward_joints == "actuated" and self._has_faults:
            live = ~self._dead_lut[self._setup.plant.faults.mode_codes(t)]
            m = int(live.sum())
            if m == 0:
                return float(-w.effort * (a @ a) / n)
            weights = live / m
        else:
            weights = self._uniform
        x = e * self._inv_scaled[i]
        track = np.minimum(x * x, 1.0)
        outside = np.abs(e) * self._inv_rho[i] >= 1.0
        return float(-w.error * (track @ weights) - w.effort * (a @ a) / n - w.outside * (outside @ weights))

    # ------------------------------------------------------------------ lifecycle
    def _stop(self) -> None:
        if self._glet is not None and not self._glet.dead:
            self._glet.throw(_greenlet.GreenletExit)
        self._glet = None

    def close(self) -> None:
        self._stop()
        super().close()


def _fault_grid(faults: dict) -> FaultGrid:
    from pydantic import ValidationError

    try:
        return FaultGrid.model_validate(faults)
    except ValidationError as e:
        raise ScenarioError(f"faults: {e}") from None


def _first(result: SimulationResult, K: int) -> SimulationResult:
    """The first ``K`` samples of a result (the run over the horizon; later samples never change earlier ones)."""
    if len(result.t) <= K:
        return result
    # a divergence in the period past the horizon is not the horizon's run's
    arrays = {k: getattr(result, k)[:K] for k in ("t", "q", "v", "q_ref", "v_ref", "a_ref", "error", "commanded_torque",
                                                 "applied_torque", "disturbance", "fault_mode")}
    return SimulationResult(signals={k: v[:K] for k, v in result.signals.items()}, joint_names=result.joint_names, dt=result.dt,
                            divergence=None, controller_report=result.controller_report,
                            controller_name=result.controller_name, **arrays)
