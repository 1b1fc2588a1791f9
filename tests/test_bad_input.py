"""Issue 14: every class of bad input gets one clear line and exit 2 (or a recorded divergence), never a traceback.

Each case goes through the command's entry point in-process (``ppgeneric.cli.main.main``),
as a user would; docs/input.md lists the same classes and what they get.
"""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest
import tomllib

from conftest import REPO, SCENARIOS, TWO_LINK_URDF
from ppgeneric import fields
from ppgeneric.cli.main import main
from ppgeneric.controllers.rl_ppftc import MAX_RBF_CENTRES
from ppgeneric.errors import URDFError
from ppgeneric.model import load_urdf, read_urdf_document
from ppgeneric.scenario.toml import dumps
from ppgeneric.sim.plant import LinkPerturbation, Perturbation, perturb_document

ONE_JOINT = """<?xml version="1.0"?>
<robot name="one_joint">
  <link name="base"/>
  <link name="arm">
    <inertial><origin xyz="{com} 0 0"/><mass value="{mass}"/>
      <inertia ixx="{ixx}" iyy="{iyy}" izz="0.1" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <joint name="shoulder" type="revolute">
    <parent link="base"/><child link="arm"/><axis xyz="{axis}"/>
    <limit lower="{lower}" upper="{upper}" effort="50" velocity="5"/>
  </joint>
</robot>
"""
GOOD = dict(com="0.5", mass="1.0", ixx="0.01", iyy="0.1", axis="0 1 0", lower="-2", upper="2")


def _urdf(tmp_path: Path, name: str = "arm", **changes) -> Path:
    path = tmp_path / f"{name}.urdf"
    path.write_text(ONE_JOINT.format(**{**GOOD, **changes}))
    return path


def _cli(argv: list[str], capsys) -> tuple[int, str]:
    code = main(argv)
    err = capsys.readouterr().err.strip()
    return code, err


# --------------------------------------------------------------------------- URDFs

BAD_URDFS = [
    (dict(mass="-1.0"), ["link 'arm'", "mass", ">= 0"]),
    (dict(mass="nan"), ["link 'arm'", "mass", "nan"]),
    (dict(com="nan"), ["link 'arm'", "centre of mass", "not finite"]),
    (dict(ixx="-0.01"), ["link 'arm'", "positive semi-definite"]),
    (dict(ixx="nan"), ["link 'arm'", "not finite"]),
    (dict(ixx="0.01", iyy="0.01"), ["link 'arm'", "triangle inequality"]),
    (dict(axis="0 0 0"), ["joint 'shoulder'", "axis is zero"]),
    (dict(axis="nan 0 1"), ["joint 'shoulder'", "axis"]),
    (dict(lower="2", upper="-2"), ["joint 'shoulder'", "lower", "upper"]),
    (dict(lower="nan"), ["joint 'shoulder'", "lower", "finite"]),
    (dict(mass="abc"), ["not a valid URDF"]),
    (dict(mass="0"), ["kinematic-only", "'arm'", "mass and inertia"]),
]


@pytest.mark.parametrize("changes, fragments", BAD_URDFS, ids=[str(c) for c, _ in BAD_URDFS])
def test_bad_urdf_is_refused_naming_the_link_or_joint(tmp_path, capsys, changes, fragments):
    path = _urdf(tmp_path, **changes)
    code, err = _cli(["run", "--robot", str(path), "--horizon", "0.1", "--out", str(tmp_path / "out"), "--no-progress"], capsys)
    assert code == 2, err
    assert len(err.splitlines()) == 1 and err.startswith("ppgeneric: error:"), err
    for frag in fragments:
        assert frag in err, (frag, err)
    assert not (tmp_path / "out" / "metrics.json").exists()


def test_kinematic_only_urdf_names_its_massless_links(tmp_path):
    text = ONE_JOINT.format(**GOOD)
    start, end = text.index("<inertial>"), text.index("</inertial>") + len("</inertial>")
    path = tmp_path / "kinematic.urdf"
    path.write_text(text[:start] + text[end:])
    with pytest.raises(URDFError, match=r"kinematic-only.*'base', 'arm'.*dynamics simulation needs"):
        read_urdf_document(path)


def test_entity_bomb_and_malformed_xml_are_refused_without_recovery(tmp_path):
    bomb = tmp_path / "bomb.urdf"
    levels = ['<!ENTITY a0 "aaaaaaaaaa">'] + [f'<!ENTITY a{i} "{("&a%d;" % (i - 1)) * 10}">' for i in range(1, 9)]
    bomb.write_text('<?xml version="1.0"?>\n<!DOCTYPE robot [\n' + "\n".join(levels) + ']>\n<robot name="&a8;"><link name="b"/></robot>\n')
    with pytest.raises(URDFError, match="(?i)entit"):  # lxml's amplification guard or ours: never expanded, never recovered
        read_urdf_document(bomb)
    small = tmp_path / "small.urdf"  # below lxml's amplification limit: refused by ppgeneric's own check
    small.write_text('<?xml version="1.0"?>\n<!DOCTYPE robot [<!ENTITY a "x">]>\n<robot name="&a;"><link name="b"/></robot>\n')
    with pytest.raises(URDFError, match="declares XML entities"):
        read_urdf_document(small)
    external = tmp_path / "external.urdf"
    external.write_text('<?xml version="1.0"?>\n<!DOCTYPE robot [<!ENTITY x SYSTEM "file:///etc/passwd">]>\n<robot name="&x;"/>\n')
    with pytest.raises(URDFError, match="(?i)external entity"):
        read_urdf_document(external)
    truncated = tmp_path / "truncated.urdf"
    truncated.write_text(TWO_LINK_URDF.read_text()[:-200])
    with pytest.raises(URDFError, match="malformed XML"):
        read_urdf_document(truncated)


def test_point_mass_link_loads_and_runs_on_the_nominal_plant(tmp_path, capsys):
    """The documented point-mass case: mass > 0, zero rotational inertia, accepted (the plant is not perturbed)."""
    path = _urdf(tmp_path, "point", ixx="0", iyy="0").read_text().replace('izz="0.1"', 'izz="0"')
    (tmp_path / "point.urdf").write_text(path)
    robot = load_urdf(tmp_path / "point.urdf")
    assert robot.model.inertias[1].mass == pytest.approx(1.0)
    out = tmp_path / "out"
    code, err = _cli(["run", "--robot", str(tmp_path / "point.urdf"), "--horizon", "0.3", "--out", str(out), "--no-progress", "--no-plots"], capsys)
    assert code == 0, err
    assumptions = json.loads((out / "assumptions.json").read_text())
    assert "not perturbed" in " ".join(assumptions["warnings"])


def test_single_joint_arm_runs_end_to_end(tmp_path, capsys):
    path = _urdf(tmp_path, "one_joint")
    out = tmp_path / "out"
    code, err = _cli(["run", "--robot", str(path), "--horizon", "1.0", "--out", str(out), "--no-progress"], capsys)
    assert code == 0, err
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["completed"] and list(metrics["all_joints"]["per_joint"]) == ["shoulder"]
    assert np.isfinite(metrics["all_joints"]["whole"]["RMSE"]) and metrics["all_joints"]["whole"]["RMSE"] < 0.1
    assert (out / "tracking.png").is_file()


def test_nan_com_offset_is_refused_by_the_plant_too():
    with pytest.raises(Exception, match="centre of mass is not finite"):
        perturb_document(str(TWO_LINK_URDF), Perturbation(links={"link1": LinkPerturbation(com_offset=(float("nan"), 0.0, 0.0))}))


# --------------------------------------------------------------------------- scenario files


@pytest.fixture
def base() -> dict:
    data = tomllib.loads((SCENARIOS / "paper_2dof.toml").read_text())
    data["robot"]["source"] = str(REPO / "urdf" / "two_link.urdf")
    data["simulation"]["horizon"] = 0.05
    data["metrics"]["steady_from"] = 0.0
    return data


def _with(data: dict, path: str, value) -> dict:
    d = copy.deepcopy(data)
    t = d
    keys = path.split(".")
    for k in keys[:-1]:
        t = t[int(k)] if isinstance(t, list) else t.setdefault(k, {})
    if isinstance(t, list):
        t[int(keys[-1])] = value
    else:
        t[keys[-1]] = value
    return d


NAN, INF = float("nan"), float("inf")
BAD_SCENARIOS = [
    ("initial.q", [NAN, 0.0], ["initial.q", "finite"]),
    ("initial.q", [1e300, 0.0], ["initial.q", "within"]),
    ("initial.q", [4.0, 0.0], ["initial.q", "joint limits", "joint1"]),
    ("initial.q", [0.1], ["initial.q", "2 values"]),
    ("simulation.horizon", 1e12, ["simulation", f"{fields.MAX_CONTROL_SAMPLES:,}"]),
    ("simulation.horizon", 1e300, ["simulation", "control samples"]),
    ("simulation.control_rate", 1e12, ["simulation", "control samples"]),
    ("simulation.substeps", 10**12, ["simulation.substeps", f"{fields.MAX_SUBSTEPS}"]),
    ("simulation", {"horizon": 30.0, "substeps": 500}, ["simulation", "plant steps", f"{fields.MAX_PLANT_STEPS:,}"]),
    ("simulation.horizon", 1e-9, ["simulation", "at least one control sample"]),
    ("simulation.horizon", True, ["simulation.horizon", "valid number"]),
    ("simulation.horizon", "1.0", ["simulation.horizon", "valid number"]),
    ("metrics.steady_from", NAN, ["metrics.steady_from", "finite"]),
    ("metrics.steady_from", INF, ["metrics.steady_from", "finite"]),
    ("metrics.steady_from", 5.0, ["metrics.steady_from", "within the horizon"]),
    ("controller.kappa", INF, ["controller.kappa", "finite"]),
    ("controller.gains", {"k1": INF}, ["controller.gains", "k1", "finite"]),
    ("controller.gains", {"r1": MAX_RBF_CENTRES + 1}, ["controller.gains", "r1", "RBF centres"]),
    ("plant.perturbation.links", {"link1": {"com_offset": [NAN, 0.0, 0.0]}}, ["plant.perturbation.links.link1.com_offset", "finite"]),
    ("plant.perturbation.seed", -1, ["plant.perturbation.seed", "greater than or equal to 0"]),
    ("intermittent_faults", [{"joint": "joint1", "mode": "loe", "rate": 1e6, "effectiveness": 0.5}],
     ["intermittent_faults", f"{fields.MAX_FAULT_EVENTS:,}"]),
    ("sensors", {"delay_steps": 10**9}, ["sensors.delay_steps", "at most"]),
    ("reference.terms", [{"joint": "joint1", "amplitude": 0.1, "omega": 1e9}], ["reference.terms.0.omega", "within"]),
]


@pytest.mark.parametrize("key, value, fragments", BAD_SCENARIOS, ids=[f"{k}={v!r}"[:60] for k, v, _ in BAD_SCENARIOS])
def test_bad_scenario_value_exits_2_in_one_line(tmp_path, capsys, base, key, value, fragments):
    path = tmp_path / "bad.toml"
    path.write_text(dumps(_with(base, key, value)))
    code, err = _cli(["run", str(path), "--out", str(tmp_path / "out"), "--no-progress", "--no-plots", "--no-html"], capsys)
    assert code == 2, err
    assert len(err.splitlines()) == 1 and err.startswith("ppgeneric: error:"), err
    for frag in fragments:
        assert frag in err, (frag, err)


def test_horizon_override_is_checked_too(tmp_path, capsys):
    code, err = _cli(["run", str(SCENARIOS / "paper_2dof.toml"), "--horizon", "1e300", "--out", str(tmp_path / "o"), "--no-progress"], capsys)
    assert code == 2 and "control samples" in err and len(err.splitlines()) == 1


@pytest.mark.parametrize("name, command", [("paper_campaign.toml", "sweep"), ("paper_study_quick.toml", "study")])
def test_run_given_a_sweep_or_study_file_names_the_command(tmp_path, capsys, name, command):
    code, err = _cli(["run", str(SCENARIOS / name), "--out", str(tmp_path / "o"), "--no-progress"], capsys)
    assert code == 2
    assert f"is a {command} file" in err and f"`ppgeneric {command} " in err and "unknown key" not in err


def test_unexpected_exception_is_one_line_and_a_traceback_file(tmp_path, capsys, monkeypatch):
    import importlib

    cli_main = importlib.import_module("ppgeneric.cli.run")  # the run command looks its scenario up there

    def boom(name):
        raise ZeroDivisionError("deep inside")

    monkeypatch.setattr(cli_main, "find_scenario", boom)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    monkeypatch.delenv("PPGENERIC_TRACEBACK", raising=False)
    code, err = _cli(["run", "--out", str(tmp_path / "missing")], capsys)
    assert code == 1 and len(err.splitlines()) == 1
    assert "ZeroDivisionError: deep inside" in err and "Traceback" not in err
    written = Path(err.split("full traceback: ")[1])
    assert written.parent == tmp_path / "cache" / "ppgeneric"
    assert "Traceback (most recent call last)" in written.read_text() and "boom" in written.read_text()


def test_registry_and_fields_share_the_rbf_cap():
    assert MAX_RBF_CENTRES == fields.MAX_RBF_CENTRES


# --------------------------------------------------------------------------- simulation-time guards


class _Scripted:
    """A duck-typed controller: returns ``command(k)`` at step k, or raises what it returns if an exception."""

    name = "scripted"

    def __init__(self, n, command):
        self.n, self.command, self.k = n, command, 0

    def reset(self, t0, state, dt):
        self.k = 0

    def compute(self, t, state, ref):
        out = self.command(self.k)
        self.k += 1
        if isinstance(out, BaseException):
            raise out
        return np.asarray(out, dtype=float)

    def telemetry(self):
        return {}

    def report(self):
        return {}


@pytest.mark.parametrize("command, reason", [
    (lambda k: np.array([NAN, 0.0]) if k == 3 else np.zeros(2), "command is NaN or inf"),
    (lambda k: np.array([0.0, INF]) if k == 3 else np.zeros(2), "command is NaN or inf"),
    (lambda k: ZeroDivisionError("division by zero") if k == 3 else np.zeros(2), "ZeroDivisionError"),
    (lambda k: np.array([1e300, 0.0]), "NaN or inf"),  # the plant's state overflows
])
def test_non_finite_command_or_state_is_a_recorded_divergence(two_link, command, reason):
    from ppgeneric.reference import paper_reference
    from ppgeneric.sim.loop import simulate
    from ppgeneric.sim.plant import Plant

    ref = paper_reference(two_link.model)
    r0 = ref.sample(0.0)
    result = simulate(Plant(two_link, torque_limit=np.inf), _Scripted(2, command), ref, r0.q, r0.v, 0.05)
    assert not result.completed and reason in result.divergence.reason, result.divergence
    assert result.divergence.joint in ("joint1", "joint2")
    # the state recorded is finite; a non-finite command is recorded only at the sample the divergence names
    assert np.all(np.isfinite(result.error))
    assert np.all(np.isfinite(result.commanded_torque[:-1]))
    if result.t.size and not np.all(np.isfinite(result.commanded_torque[-1])):
        assert result.divergence.t == pytest.approx(result.t[-1]) and "command" in result.divergence.reason


def test_huge_initial_state_via_the_api_is_a_divergence_not_a_zero_division(two_link):
    from ppgeneric.controllers.rl_ppftc import RLPPFTC
    from ppgeneric.reference import paper_reference
    from ppgeneric.sim.loop import simulate
    from ppgeneric.sim.plant import Plant

    # with its hard stops the plant refuses such a start up front, naming the joint (a clean error)
    with pytest.raises(ValueError, match="joint1.*outside its stops"):
        simulate(Plant(two_link), RLPPFTC(two_link), paper_reference(two_link.model), np.array([1e300, 0.0]), np.zeros(2), 0.05)
    # without stops the controller meets the huge state: a recorded divergence, not a ZeroDivisionError
    plant = Plant(two_link, hard_stops=False)
    result = simulate(plant, RLPPFTC(two_link), paper_reference(two_link.model), np.array([1e300, 0.0]), np.zeros(2), 0.05)
    assert not result.completed or np.all(np.isfinite(result.commanded_torque))
