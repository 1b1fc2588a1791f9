"""Controllers by name, for scenario files, studies, sweeps and ``--controller``.

Each controller's own module holds its parameter model (a pydantic model with
``extra="forbid"``), its factory, its display name and its ``run --robot``
defaults, and calls :func:`register` at import. Controllers from other
packages register through the entry-point group ``ppgeneric.controllers``
(see :func:`load_plugins`); nothing here changes when one is added.

:data:`REGISTRY` fills itself on first use: the built-in controllers, then the
installed plug-ins, in every process that asks (so Dask workers and process
pools find the same controllers as the client, provided the plug-in is
installed there too).
"""

from __future__ import annotations

import importlib
import inspect
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from typing import Any, Callable, Iterator

import numpy as np
from pydantic import BaseModel, ConfigDict

from ..errors import PPGenericError
from ..model import Robot
from .controller import Controller

#: The entry-point group an outside package registers its controllers under.
ENTRY_POINT_GROUP = "ppgeneric.controllers"

FloatOrList = float | list[float]


class Params(BaseModel):
    """Base of every controller's parameter model: unknown keys are refused, and NaN or inf in any float."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


_Params = Params  # the name the built-in modules used


#: ``factory(robot, params, ctx) -> Controller``; ``ctx`` holds what the scenario
#: knows beyond the controller table: ``torque_limit`` [N m] (or None), ``T_d`` [s],
#: ``home`` (the reference's home configuration), ``faults`` (ORACLE kinds only).
Factory = Callable[[Robot, Any, dict], Controller]


@dataclass
class ControllerSpec:
    """A registered controller.

    Attributes:
        name: the ``kind`` in scenario files and ``--controller``.
        params: its parameter model (a :class:`Params` subclass).
        factory: builds the controller from the nominal robot, validated parameters and the context.
        description: one line for reports and ``--help``.
        display: the name in tables and plots (default: ``name``).
        robot_defaults: the controller table ``run --robot`` starts from (beside ``kind``): a dict,
            or a function ``(robot, home) -> dict`` of the nominal robot and the reference's home
            (tangent offsets about neutral), for defaults derived from the model by a rule
            (:meth:`defaults_for`; docs/arms.md, "Comparison controllers on any arm").
    """

    name: str
    params: type[BaseModel]
    factory: Factory
    description: str
    display: str = ""
    robot_defaults: dict | Callable[[Robot, np.ndarray], dict] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.display = self.display or self.name

    def defaults_for(self, robot: Robot, home: np.ndarray | None = None) -> dict:
        """The ``run --robot`` controller table (beside ``kind``) for ``robot`` at ``home`` (tangent offsets, default 0)."""
        if callable(self.robot_defaults):
            h = np.zeros(robot.nv) if home is None else np.asarray(home, dtype=float)
            return dict(self.robot_defaults(robot, h))
        return dict(self.robot_defaults)


class PluginError(PPGenericError, ValueError):
    """A plug-in controller that cannot be registered (names the entry point and why)."""


class _Registry(dict):
    """A dict of :class:`ControllerSpec` that loads the built-ins and plug-ins on first use."""

    _loaded = False
    _loading = False

    def _load(self) -> None:
        if self._loaded or self._loading:
            return
        self._loading = True
        try:
            importlib.import_module("ppgeneric.controllers")  # the built-ins register at import
            load_plugins()
            self._loaded = True
        finally:
            self._loading = False

    def __getitem__(self, name: str) -> ControllerSpec:
        self._load()
        try:
            return dict.__getitem__(self, name)
        except KeyError:
            raise KeyError(f"unknown controller {name!r}; valid: {', '.join(sorted(dict.keys(self)))}") from None

    def __contains__(self, name: object) -> bool:
        self._load()
        return dict.__contains__(self, name)

    def __iter__(self) -> Iterator[str]:
        self._load()
        return dict.__iter__(self)

    def __len__(self) -> int:
        self._load()
        return dict.__len__(self)

    def get(self, name: str, default: Any = None) -> Any:
        self._load()
        return dict.get(self, name, default)

    def keys(self):  # type: ignore[override]
        self._load()
        return dict.keys(self)

    def values(self):  # type: ignore[override]
        self._load()
        return dict.values(self)

    def items(self):  # type: ignore[override]
        self._load()
        return dict.items(self)


REGISTRY: dict[str, ControllerSpec] = _Registry()


def register(
    name: str,
    params: type[BaseModel],
    factory: Factory,
    description: str,
    display: str | None = None,
    robot_defaults: dict | Callable[[Robot, np.ndarray], dict] | None = None,
) -> ControllerSpec:
    """Register a controller under ``name`` (a name registered twice is an error naming both)."""
    if dict.__contains__(REGISTRY, name):
        old = dict.__getitem__(REGISTRY, name)
        raise PluginError(f"controller {name!r} is registered twice ({old.factory.__module__} and {factory.__module__})")
    rd = robot_defaults if callable(robot_defaults) else dict(robot_defaults or {})
    spec = ControllerSpec(name, params, factory, description, display or name, rd)
    dict.__setitem__(REGISTRY, name, spec)
    return spec


def _spec_from_class(name: str, cls: type[Controller]) -> ControllerSpec:
    """A Controller subclass as a plug-in: ``Params`` (optional), ``from_params`` (optional)."""
    params = getattr(cls, "Params", None) or Params
    if not (inspect.isclass(params) and issubclass(params, BaseModel)):
        raise PluginError(f"plug-in {name!r}: {cls.__name__}.Params must be a pydantic model, got {params!r}")
    if hasattr(cls, "from_params"):
        factory: Factory = cls.from_params  # type: ignore[attr-defined]
    else:
        def factory(robot: Robot, p: BaseModel, ctx: dict) -> Controller:
            return cls(robot, torque_limit=ctx.get("torque_limit"), **p.model_dump())
    doc = (inspect.getdoc(cls) or cls.__name__).splitlines()[0]
    return ControllerSpec(name, params, factory, getattr(cls, "description", doc), getattr(cls, "display", name),
                          dict(getattr(cls, "robot_defaults", {})))


def load_plugins() -> list[str]:
    """Register the controllers of installed packages (entry-point group ``ppgeneric.controllers``).

    An entry point ``name = "module:object"`` names either a :class:`ControllerSpec`
    or a :class:`Controller` subclass (its parameter model in a nested ``Params``
    class, built with ``from_params(robot, params, ctx)`` if it has one, else
    ``cls(robot, torque_limit=..., **params)``). Returns the names registered.
    """
    names = []
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        if dict.__contains__(REGISTRY, ep.name):
            continue  # already registered in this process
        try:
            obj = ep.load()
        except Exception as e:  # a broken plug-in must not break the built-ins
            raise PluginError(f"plug-in controller {ep.name!r} ({ep.value}) failed to load: {type(e).__name__}: {e}") from e
        if isinstance(obj, ControllerSpec):
            spec = obj if obj.name == ep.name else ControllerSpec(ep.name, obj.params, obj.factory, obj.description, obj.display,
                                                                  obj.robot_defaults)
        elif inspect.isclass(obj) and issubclass(obj, Controller):
            spec = _spec_from_class(ep.name, obj)
        else:
            raise PluginError(f"plug-in controller {ep.name!r} ({ep.value}) is neither a ControllerSpec nor a Controller subclass")
        dict.__setitem__(REGISTRY, ep.name, spec)
        names.append(ep.name)
    return names


def controller_names() -> list[str]:
    """Every registered controller's name, sorted."""
    return sorted(REGISTRY)


def display_name(kind: str) -> str:
    """The display name of a controller kind (the kind itself if unknown)."""
    spec = REGISTRY.get(kind)
    return spec.display if spec is not None else kind


#: The control rate the ``run --robot`` scenarios run at [Hz] (``scenario.derive``: ``control_rate = 1000``).
ROBOT_CONTROL_RATE = 1000.0
#: Closed-loop bandwidth of the comparison baselines' ``--robot`` defaults as a fraction of the control rate
#: (issue 17, docs/arms.md "Comparison controllers on any arm"): omega = 2 pi f_c / 200.
BANDWIDTH_FRACTION = 1.0 / 200.0


def comparison_bandwidth(control_rate: float = ROBOT_CONTROL_RATE) -> float:
    """The ``--robot`` default natural frequency ``omega`` [rad/s] of PD+G, CTC and CTC + diagnosis.

    One rule for every arm: ``omega = 2 pi f_c / 200`` (31.4 rad/s, 5 Hz at 1 kHz), well under the
    control rate (the zero-order hold lags by ``omega dt / 2 = 0.016 rad``), with each joint's stiffness
    scaled by its nominal inertia: PD+G ``Kp_i = omega^2 M0_ii(q_home)``, ``Kd_i = 2 omega M0_ii(q_home)``;
    CTC ``M0(q) (omega^2 e + 2 omega e')``. The static error a model error ``delta_tau`` leaves is
    ``M0^-1 delta_tau / omega^2``: at the former 10 rad/s, 10 % inertial error on the light distal joints
    of the Kinova, Z1 and xArm7 left them outside the 0.2 rad envelope fault-free.
    """
    if not control_rate > 0:
        raise ValueError(f"control rate must be > 0 Hz, got {control_rate}")
    return round(2.0 * np.pi * control_rate * BANDWIDTH_FRACTION, 4)


def _arr(x):
    return None if x is None else np.asarray(x, dtype=float)


__all__ = ["BANDWIDTH_FRACTION", "ENTRY_POINT_GROUP", "REGISTRY", "ROBOT_CONTROL_RATE", "comparison_bandwidth", "ControllerSpec", "FloatOrList", "Params", "PluginError", "controller_names",
           "display_name", "load_plugins", "register"]
