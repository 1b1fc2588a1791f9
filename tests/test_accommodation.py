"""Accommodation: partitioned dynamics, the wrapper controller, the scenario kinds, and import hygiene."""

from __future__ import annotations

import ast
import copy
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from conftest import REPO, random_configuration
from ppgeneric.api import run_setup
from ppgeneric.controllers.accommodated import ORACLE_LABEL, Accommodated, PartitionedDynamics
from ppgeneric.controllers.computed_torque import ComputedTorque
from ppgeneric.controllers.controller import NominalDynamics, State
from ppgeneric.controllers.registry import REGISTRY
from ppgeneric.controllers.rl_ppftc import RLPPFTC
from ppgeneric.diagnosis.residual import Diagnoser
from ppgeneric.reference import RefSample
from ppgeneric.scenario.assembly import build
from ppgeneric.scenario.schema import load_scenario, scenario_from_dict, scenario_to_dict

CONTROLLERS = Path(__file__).resolve().parents[1] / "src" / "ppgeneric" / "controllers"


# ---------------------------------------------------------------------------
# Partitioned dynamics: a closed check on the nominal model
# ---------------------------------------------------------------------------


def _closed_check(robot, passive, rng, trials=10):
    model = robot.model
    data = model.createData()
    for _ in range(trials):
        q = random_configuration(model, rng)
        v = rng.uniform(-2, 2, model.nv)
        a_star = rng.uniform(-5, 5, model.nv)
        tau_p = rng.uniform(-3, 3, int(passive.sum()))
        dyn = PartitionedDynamics(robot, passive, tau_p)
        tau = dyn.inverse_dynamics(q, v, a_star)
        assert np.all(tau[passive] == 0.0)  # a dead joint's command is not used
        applied = tau.copy()
        applied[passive] = tau_p  # what the dead joints really apply
        a = pin.aba(model, data, q, v, applied)
        np.testing.assert_allclose(a[~passive], a_star[~passive], atol=1e-10, rtol=0)
        np.testing.assert_allclose(a[passive], dyn.passive_acceleration, atol=1e-10, rtol=0)


def test_partitioned_torque_gives_the_actuated_joints_exactly_their_accelerations_two_link(two_link, rng):
    _closed_check(two_link, np.array([False, True]), rng)
    _closed_check(two_link, np.array([True, False]), rng)


def test_partitioned_torque_gives_the_actuated_joints_exactly_their_accelerations_panda(panda, rng):
    passive = np.zeros(panda.nv, dtype=bool)
    passive[[1, 5]] = True
    _closed_check(panda, passive, rng)


def test_partitioned_dynamics_without_passive_joints_is_rnea(two_link, rng):
    dyn = PartitionedDynamics(two_link, np.zeros(2, dtype=bool))
    q, v, a = rng.uniform(-1, 1, 2), rng.uniform(-1, 1, 2), rng.uniform(-1, 1, 2)
    np.testing.assert_allclose(dyn.inverse_dynamics(q, v, a), NominalDynamics(two_link).inverse_dynamics(q, v, a), atol=1e-12)


def test_passive_torque_from_a_full_vector(two_link):
    dyn = PartitionedDynamics(two_link, np.array([False, True]))
    dyn.set_passive_torque(np.array([9.0, 2.5]))
    np.testing.assert_array_equal(dyn.passive_torque, [2.5])


# ---------------------------------------------------------------------------
# The wrapper, with a scripted diagnoser
# ---------------------------------------------------------------------------


class ScriptedDiagnoser(Diagnoser):
    """Reports given estimates from given times: ``script = [(t, xi_hat, offset, dead), ...]``."""

    def __init__(self, robot, script):
        super().__init__(robot)
        self.script = script
        self.seen_commands: list[np.ndarray] = []

    def update(self, t, state, u_prev):
        self.seen_commands.append(np.array(u_prev))
        for t0, xi, b, dead in self.script:
            if t >= t0:
                self.xi_hat, self.offset, self.dead = np.array(xi, float), np.array(b, float), np.array(dead, bool)
        return self.estimate()


def _ref():
    return RefSample(np.array([0.1, -0.2]), np.array([0.0, 0.1]), np.zeros(2))


def test_wrapper_divides_computed_torque_by_xi_hat_and_zeroes_a_dead_joint(two_link):
    script = [(0.0, [1, 1], [0, 0], [0, 0]), (0.002, [0.5, 1], [0, 0], [0, 0]), (0.004, [0.5, 0], [0, 2.0], [0, 1])]
    ctl = Accommodated(ComputedTorque(two_link), ScriptedDiagnoser(two_link, script))
    plain = ComputedTorque(two_link)
    s = State(np.array([0.0, 0.1]), np.array([0.2, 0.0]))
    ctl.reset(0.0, s, 1e-3)
    plain.reset(0.0, s, 1e-3)
    u0 = ctl.compute(0.0, s, _ref())
    np.testing.assert_allclose(u0, plain.compute(0.0, s, _ref()))
    u2 = ctl.compute(0.002, s, _ref())
    np.testing.assert_allclose(u2, plain.compute(0.002, s, _ref()) / np.array([0.5, 1.0]))
    assert isinstance(ctl.inner.dyn, NominalDynamics) and not isinstance(ctl.inner.dyn, PartitionedDynamics)
    u4 = ctl.compute(0.004, s, _ref())
    assert isinstance(ctl.inner.dyn, PartitionedDynamics)
    np.testing.assert_array_equal(ctl.inner.dyn.passive_torque, [2.0])
    assert u4[1] == 0.0
    # joint 1's torque: the partitioned nominal dynamics with joint 2 passive at 2 N m, divided by 0.5
    e, de = s.q - _ref().q, s.v - _ref().v
    a_star = -ctl.inner.kd * de - ctl.inner.kp * e
    expect = PartitionedDynamics(two_link, [False, True], 2.0).inverse_dynamics(s.q, s.v, a_star)[0] / 0.5
    assert u4[0] == pytest.approx(expect, rel=1e-12)
    # the diagnoser was fed the previous commands
    np.testing.assert_allclose(ctl.diagnoser.seen_commands[-1], u2)
    # reset restores the nominal dynamics
    ctl.reset(0.0, s, 1e-3)
    assert not isinstance(ctl.inner.dyn, PartitionedDynamics)


def test_wrapper_hands_xi_hat_to_rl_ppftc_and_does_not_divide_twice(two_link):
    script = [(0.0, [0.6, 1.0], [0, 0], [0, 0])]
    inner = RLPPFTC(two_link)
    ctl = Accommodated(inner, ScriptedDiagnoser(two_link, script))
    s = State(np.array([0.0, 0.1]), np.zeros(2))
    ctl.reset(0.0, s, 1e-3)
    ctl.compute(0.0, s, _ref())  # first sample: the diagnoser has nothing yet
    ref_ctl = RLPPFTC(two_link)
    ref_ctl.reset(0.0, s, 1e-3)
    ref_ctl.compute(0.0, s, _ref())
    ref_ctl.set_effectiveness(np.array([0.6, 1.0]))
    u = ctl.compute(0.001, s, _ref())
    np.testing.assert_allclose(u, ref_ctl.compute(0.001, s, _ref()), rtol=1e-12)
    np.testing.assert_allclose(ctl.telemetry()["xi_hat"], [0.6, 1.0])
    assert ctl.report()["accommodation"]["effectiveness_division"] == "inner controller"


def test_offset_compensation_subtracts_b_hat_before_dividing(two_link):
    script = [(0.0, [0.5, 1.0], [3.0, -1.0], [0, 0])]
    ctl = Accommodated(ComputedTorque(two_link), ScriptedDiagnoser(two_link, script), offset_compensation=True)
    plain = ComputedTorque(two_link)
    s = State(np.array([0.0, 0.1]), np.array([0.2, 0.0]))
    ctl.reset(0.0, s, 1e-3)
    ctl.compute(0.0, s, _ref())
    u = ctl.compute(0.001, s, _ref())
    np.testing.assert_allclose(u, (plain.compute(0.001, s, _ref()) - [3.0, -1.0]) / [0.5, 1.0], rtol=1e-12)


def test_monitor_only_passes_the_command_unchanged(two_link):
    script = [(0.0, [0.3, 0.0], [0, 5.0], [0, 1])]
    ctl = Accommodated(ComputedTorque(two_link), ScriptedDiagnoser(two_link, script), accommodate=False)
    plain = ComputedTorque(two_link)
    s = State(np.array([0.0, 0.1]), np.array([0.2, 0.0]))
    ctl.reset(0.0, s, 1e-3)
    for k in range(3):
        np.testing.assert_allclose(ctl.compute(k * 1e-3, s, _ref()), plain.compute(k * 1e-3, s, _ref()))
    assert "fdi_xi_hat" in ctl.telemetry()


# ---------------------------------------------------------------------------
# Controllers never see the plant or its fault schedule
# ---------------------------------------------------------------------------

FORBIDDEN = ("ppgeneric.sim.plant", "ppgeneric.sim.faults", "ppgeneric.perturb", "ppgeneric.sim.sensors", "ppgeneric.fdi_evaluation",
             "ppgeneric.report.diagnosis_plots", "ppgeneric.sim.loop")


def _imports(path: Path, package: str) -> set[str]:
    """Absolute names of every module ``path`` imports (relative imports resolved against ``package``)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            out.add(mod)
            out.update(f"{mod}.{a.name}" for a in node.names)  # "from .. import plant"
    return out


def _module_file(name: str) -> Path | None:
    root = REPO / "src"
    p = root.joinpath(*name.split("."))
    if p.with_suffix(".py").is_file():
        return p.with_suffix(".py")
    if (p / "__init__.py").is_file():
        return p / "__init__.py"
    return None


def test_controllers_never_import_the_plant_or_its_faults():
    """Every controllers/*.py, and every ppgeneric module they import (transitively), by ast."""
    files = sorted(CONTROLLERS.glob("*.py"))
    assert any(f.name == "accommodated.py" for f in files)
    seen: dict[str, Path] = {}
    todo = [(f"ppgeneric.controllers.{f.stem}" if f.stem != "__init__" else "ppgeneric.controllers", f) for f in files]
    while todo:
        name, path = todo.pop()
        if name in seen:
            continue
        seen[name] = path
        package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
        for mod in _imports(path, package):
            bad = [f for f in FORBIDDEN if mod == f or mod.startswith(f)]
            assert not bad, f"{path.relative_to(REPO)} (reached from the controllers) imports {mod}"
            if mod.startswith("ppgeneric"):
                f = _module_file(mod)
                if f is not None:
                    todo.append((mod, f))
    assert "ppgeneric.diagnosis.residual" in seen  # the diagnoser is checked too


def test_only_the_labelled_oracle_is_told_the_faults():
    told = {name for name, spec in REGISTRY.items() if "faults" in spec.params.model_fields}
    oracles = {"rl_ppftc_oracle", "task_reconfig_oracle"}  # the labelled ORACLE variants, and only they
    assert told == oracles
    for name in oracles:
        assert ORACLE_LABEL in REGISTRY[name].description and name.endswith("_oracle")
    assert all("ORACLE" not in spec.description for name, spec in REGISTRY.items() if name not in oracles)


# ---------------------------------------------------------------------------
# Scenario kinds
# ---------------------------------------------------------------------------


def _accommodated_dict(**changes):
    sc = load_scenario(REPO / "scenarios" / "paper_2dof_accommodated.toml")
    d = scenario_to_dict(sc)
    for key, val in changes.items():
        d[key] = val
    return d


def test_the_oracle_is_told_the_scenarios_faults_as_data():
    d = _accommodated_dict()
    d["controller"] = {**d["controller"], "kind": "rl_ppftc_oracle"}
    setup = build(scenario_from_dict(d, REPO / "scenarios"))
    ctl = setup.controller
    assert ctl.oracle and ctl.name == "rl_ppftc_oracle"
    told = [(f["joint"], f["mode"], f["start"]) for f in ctl.diagnoser.faults]
    truth = [(setup.robot.joint_names[f.joint], f.mode, f.start) for f in setup.plant.faults.faults]
    assert told == truth
    assert ctl.report()["oracle"] == ORACLE_LABEL


def test_a_diagnosis_section_monitors_any_controller():
    d = _accommodated_dict(diagnosis={"dead_threshold": 0.15})
    d["controller"] = {"kind": "pdg", "omega": 10.0}
    ctl = build(scenario_from_dict(d, REPO / "scenarios")).controller
    assert isinstance(ctl, Accommodated) and not ctl.accommodate
    assert ctl.diagnoser.gains.dead_threshold == 0.15
    assert ctl.diagnoser.gains.delay_steps == 1  # the scenario's sensor delay


def test_ctc_fdi_is_computed_torque_inside():
    d = _accommodated_dict()
    d["controller"] = {"kind": "ctc_fdi", "omega": 20.0, "diagnosis": {"dwell": 0.08}}
    ctl = build(scenario_from_dict(d, REPO / "scenarios")).controller
    assert isinstance(ctl.inner, ComputedTorque) and ctl.accommodate
    assert ctl.diagnoser.gains.dwell == 0.08
    assert ctl.report()["accommodation"]["effectiveness_division"] == "wrapper"


def test_main_fault_short_run_declares_joint_2_and_estimates_joint_1():
    """The paper's main fault with sensor noise, 3 s: joint 2 dead within 0.5 s, xi_1 within 0.1 of 0.7 by 2.5 s."""
    d = _accommodated_dict()
    d["simulation"] = {**d["simulation"], "horizon": 3.0}
    setup = build(scenario_from_dict(d, REPO / "scenarios"))
    result = run_setup(setup)
    decl = result.controller_report["diagnosis"]["declarations"]
    assert [x["joint"] for x in decl] == ["joint2"]
    assert 1.5 < decl[0]["t"] <= 2.0
    xi = result.signals["fdi_xi_hat"]
    t = result.t
    assert np.all(np.abs(xi[t >= 2.5, 0] - 0.7) <= 0.1)
    # joint 1 keeps tracking once joint 2 is passive in its model
    late = t >= 2.5
    assert np.sqrt(np.mean(result.error[late, 0] ** 2)) < 0.002


def test_oracle_and_ctc_fdi_kinds_validate_like_their_bases():
    d = copy.deepcopy(_accommodated_dict())
    d["controller"] = {"kind": "rl_ppftc_oracle", "faults": [{"joint": "joint1", "mode": "loe", "start": 1.0, "effectiveness": 0.7}]}
    ctl = build(scenario_from_dict(d, REPO / "scenarios")).controller
    assert [f["mode"] for f in ctl.diagnoser.faults] == ["loe"]  # told explicitly, not copied
    d["controller"] = {"kind": "ctc_fdi", "omega": 10.0, "gains": {}}
    from ppgeneric.errors import ScenarioError

    with pytest.raises(ScenarioError, match="gains"):
        scenario_from_dict(d, REPO / "scenarios")


# ---------------------------------------------------------------------------
# Issue 17: the locked-joint model
# ---------------------------------------------------------------------------


def test_locked_joints_give_the_reduced_model_inverse_dynamics(panda, rng):
    """Joints 2 and 6 locked (a = v = 0): the actuated torques are the RNEA of pin.buildReducedModel at the measured q."""
    model = panda.model
    locked = np.zeros(panda.nv, dtype=bool)
    locked[[1, 5]] = True
    free_ids = np.flatnonzero(~locked)
    for _ in range(5):
        q = random_configuration(model, rng)
        v = rng.uniform(-2, 2, model.nv)
        v[locked] = rng.uniform(-1e-3, 1e-3, 2)  # measured: almost still (the model takes them as exactly still)
        a_star = rng.uniform(-5, 5, model.nv)
        dyn = PartitionedDynamics(panda, locked, locked=locked)
        tau = dyn.inverse_dynamics(q, v, a_star)
        assert np.all(tau[locked] == 0.0)
        red = pin.buildReducedModel(model, [int(j) + 1 for j in np.flatnonzero(locked)], q)  # joint ids: tangent index + 1
        rd = red.createData()
        np.testing.assert_allclose(tau[free_ids], pin.rnea(red, rd, q[free_ids], v[free_ids], a_star[free_ids]), atol=1e-9, rtol=0)


def test_locked_and_passive_joints_together(panda, rng):
    """Joint 2 locked, joint 6 passive: on the plant with joint 2 held, the actuated joints get exactly a*."""
    model = panda.model
    locked = np.zeros(panda.nv, dtype=bool)
    passive = locked.copy()
    locked[1], passive[5] = True, True
    keep = np.flatnonzero(~locked)
    for _ in range(5):
        q = random_configuration(model, rng)
        v = rng.uniform(-2, 2, model.nv)
        v[1] = 0.0
        a_star = rng.uniform(-5, 5, model.nv)
        dyn = PartitionedDynamics(panda, passive | locked, 1.5, locked=locked)
        tau = dyn.inverse_dynamics(q, v, a_star)
        red = pin.buildReducedModel(model, [2], q)
        rd = red.createData()
        applied = tau[keep].copy()
        applied[list(keep).index(5)] = 1.5
        a = pin.aba(red, rd, q[keep], v[keep], applied)
        k5 = list(keep).index(5)
        mask = np.ones(len(keep), dtype=bool)
        mask[k5] = False
        np.testing.assert_allclose(a[mask], a_star[keep][mask], atol=1e-9, rtol=0)
        np.testing.assert_allclose(a[k5], dyn.passive_acceleration[0], atol=1e-9, rtol=0)


# ---------------------------------------------------------------------------
# Issue 18: the per-step path without its numpy overhead gives the same numbers, bit for bit
# ---------------------------------------------------------------------------


def _partitioned_by_the_formulas(dyn, q, v, a):
    """The partitioned torque as written before the index tuples were cached: fresh ``np.ix_`` and ``np.linalg.solve``."""
    P, A, L = dyn._P, dyn._A, dyn._L
    if L.size:
        v = np.array(v, dtype=float)
        v[L] = 0.0
    M, h = dyn.mass(q), dyn.nonlinear(q, v)
    a_A = np.asarray(a, dtype=float)[A]
    tau = np.zeros(dyn.model.nv)
    if P.size:
        a_P = np.linalg.solve(M[np.ix_(P, P)], dyn.passive_torque - h[P] - M[np.ix_(P, A)] @ a_A)
        tau[A] = M[np.ix_(A, A)] @ a_A + M[np.ix_(A, P)] @ a_P + h[A]
        return tau, a_P
    tau[A] = M[np.ix_(A, A)] @ a_A + h[A]
    return tau, None


def test_cached_partition_path_is_bitwise_the_formulas_on_random_masks(panda, rng):
    model = panda.model
    for _ in range(40):
        dead = rng.random(model.nv) < 0.35
        if not dead.any():
            dead[rng.integers(model.nv)] = True
        locked = dead & (rng.random(model.nv) < 0.4)
        dyn = PartitionedDynamics(panda, dead, locked=locked)
        dyn.set_passive_torque(rng.uniform(-3, 3, model.nv))  # the wrapper's (nv,) vector
        q = random_configuration(model, rng)
        v, a = rng.uniform(-2, 2, model.nv), rng.uniform(-5, 5, model.nv)
        want, a_P = _partitioned_by_the_formulas(dyn, q, v, a)
        got = dyn.inverse_dynamics(q, v, a)
        assert got.tobytes() == want.tobytes()
        if a_P is not None:
            assert dyn.passive_acceleration.tobytes() == a_P.tobytes()


def test_set_passive_torque_fast_path_is_the_general_one(panda, rng):
    dead = np.zeros(panda.nv, dtype=bool)
    dead[[2, 4]] = True
    dyn = PartitionedDynamics(panda, dead)
    full = rng.uniform(-3, 3, panda.nv)
    dyn.set_passive_torque(full)
    np.testing.assert_array_equal(dyn.passive_torque, full[[2, 4]])
    full[2] = 99.0  # a copy, not a view of the caller's vector
    assert dyn.passive_torque[0] != 99.0
    dyn.set_passive_torque([1.0, 2.0])
    np.testing.assert_array_equal(dyn.passive_torque, [1.0, 2.0])
    dyn.set_passive_torque(0.5)
    np.testing.assert_array_equal(dyn.passive_torque, [0.5, 0.5])


def test_solve_small_is_np_linalg_solve_bitwise_and_raises_on_a_singular_matrix(rng):
    from ppgeneric.dynamics import solve_small

    for k in (1, 2, 3, 5, 7):
        for _ in range(200):
            B = rng.normal(size=(k, k)) * 10.0 ** rng.uniform(-3, 3)
            A = B @ B.T + 1e-3 * np.eye(k)  # SPD, as a principal block of a mass matrix
            b = rng.normal(size=k) * 10.0 ** rng.uniform(-3, 3)
            assert solve_small(A, b).tobytes() == np.linalg.solve(A, b).tobytes()
    with pytest.raises(np.linalg.LinAlgError), np.errstate(all="ignore"):
        solve_small(np.zeros((2, 2)), np.ones(2))
