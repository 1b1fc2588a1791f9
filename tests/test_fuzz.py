"""Property-based fuzzing of every input file through the CLI entry point, in-process (issue 14).

Generated inputs: scenario files with one to three fields set to a valid or an invalid
value (NaN, +-inf, -1, 0, 1e300, 1e-300, 1e12, strings, booleans, empty lists, ...);
random kinematic chains (URDF) with corrupted inertials, axes and limits; study and
sweep files with a field changed. Each case goes through ``ppgeneric.cli.main.main``
with a time limit (:data:`CASE_SECONDS`) and must end in one of:

- a clean error: exit 2 and exactly one line on stderr, starting ``ppgeneric: error:``;
- a completed run (exit 0) whose whole-run metrics are finite;
- a diverged run (exit 3) whose divergence is reported in ``metrics.json``;

never a traceback or an internal error (exit 1), a hang (over the time limit), a
MemoryError, or a non-finite value accepted: an input holding NaN or inf must be a
clean error. Study and sweep validation is being rewritten elsewhere: for those files
only the outcome classes are asserted, and they are checked without running the
campaign (a sweep with ``--dry-run``, a study with its engine replaced by a stub).

Profiles (``HYPOTHESIS_PROFILE``): ``ci`` (default; derandomized, about 560 examples,
under a minute on 2 cores when idle: docs/input.md), ``thorough`` (ten times more, random).
"""

from __future__ import annotations

import contextlib
import copy
import io
import json
import math
import os
import signal
import tempfile
from pathlib import Path

import numpy as np
import pytest
import tomllib

from conftest import REPO, SCENARIOS

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, Phase, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from ppgeneric.cli.main import main  # noqa: E402
from ppgeneric.scenario.toml import dumps  # noqa: E402

settings.register_profile("ci", derandomize=True, deadline=None, database=None, print_blob=True,
                          phases=[Phase.explicit, Phase.generate],  # no shrinking: a failure is reported as found, in bounded time
                          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
settings.register_profile("thorough", deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
PROFILE = os.environ.get("HYPOTHESIS_PROFILE", "ci")
settings.load_profile(PROFILE)
#: examples per test in each profile
EXAMPLES = {
    "ci": {"scenario": 360, "chain": 120, "robot": 12, "sweep": 40, "study": 30},
    "thorough": {"scenario": 3600, "chain": 1200, "robot": 120, "sweep": 400, "study": 300},
}[PROFILE]
#: time limit of one case [s] (a tiny run takes well under a second; the first one compiles)
CASE_SECONDS = 60.0
#: time limit of one validation-only case (a sweep's dry run, a study with its engine stubbed) [s]
VALIDATE_SECONDS = 15.0
RUN_HORIZON = "0.03"  # [s] every run is this short (--horizon): the files' own values are still validated

pytestmark = pytest.mark.timeout(600)

NAN, INF = float("nan"), float("inf")
#: values a field may be set to: invalid ones and plausible ones
ODD = [NAN, INF, -INF, -1, -1.0, 0, 0.0, 1e300, -1e300, 1e-300, 1e12, -1e12, "x", "1.0", "", True, False, [], [NAN], [1.0, INF],
       {}, 0.5, 1, 2, 1.0, 3.0, 20.0, 0.1, 0.05, [0.1, 0.2], [0.0, 0.0], [0.3], 10**12, -5]
VALUES = st.one_of(st.sampled_from(ODD), st.floats(allow_nan=True, allow_infinity=True, width=64),
                   st.integers(min_value=-(2**62), max_value=2**62))


@pytest.fixture(autouse=True, scope="module")
def _traceback_folder(tmp_path_factory):
    """Tracebacks of internal errors (cli.main.write_traceback) go to a temporary cache, not the user's."""
    mp = pytest.MonkeyPatch()
    mp.setenv("XDG_CACHE_HOME", str(tmp_path_factory.mktemp("cache")))
    mp.delenv("PPGENERIC_TRACEBACK", raising=False)
    yield
    mp.undo()


class Hang(BaseException):
    """A case over its time limit (a BaseException: the CLI's handler must not swallow it)."""


@contextlib.contextmanager
def time_limit(seconds: float):
    def _raise(signum, frame):
        raise Hang(f"over {seconds} s")

    previous = signal.signal(signal.SIGALRM, _raise)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def run_cli(argv: list[str], seconds: float = CASE_SECONDS) -> tuple[int, str]:
    """``main(argv)`` in-process with a time limit; (exit code, stderr). A MemoryError or a hang fails the test."""
    err, out = io.StringIO(), io.StringIO()
    with time_limit(seconds), contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        code = main(argv)
    return code, err.getvalue()


def has_nonfinite(x) -> bool:
    if isinstance(x, float):
        return not math.isfinite(x)
    if isinstance(x, dict):
        return any(has_nonfinite(v) for v in x.values())
    if isinstance(x, (list, tuple)):
        return any(has_nonfinite(v) for v in x)
    return False


def assert_outcome(code: int, err: str, out_dir: Path, must_refuse: bool, why: str) -> None:
    """The three allowed outcome classes (module docstring)."""
    assert code in (0, 2, 3), f"exit {code} ({why}): {err}"
    if os.environ.get("FUZZ_STATS"):  # FUZZ_STATS=FILE: append each outcome (to see what the profile exercises)
        with open(os.environ["FUZZ_STATS"], "a") as f:
            f.write(f"{code} {err.strip()[:160]!r}\n")
    if code == 2:
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("ppgeneric: error:"), f"not one clean line ({why}): {err!r}"
        assert "Traceback" not in err
        return
    assert not must_refuse, f"a non-finite or corrupted input was accepted ({why}), exit {code}"
    metrics_path = out_dir / "metrics.json"
    if not metrics_path.is_file():  # a study or sweep (stubbed / dry run): no run was made
        return
    metrics = json.loads(metrics_path.read_text())
    if code == 0:
        assert metrics["completed"], why
        whole = metrics["all_joints"]["whole"]
        for k in ("RMSE", "ME", "SD", "MAE"):
            assert whole[k] is not None and math.isfinite(whole[k]), f"non-finite metric {k} = {whole[k]} ({why})"
    else:
        assert metrics["divergence"] and metrics["divergence"]["reason"], f"exit 3 without a reported divergence ({why})"


# --------------------------------------------------------------------------- scenario files

BASE = tomllib.loads((SCENARIOS / "paper_2dof.toml").read_text())
BASE["robot"]["source"] = str(REPO / "urdf" / "two_link.urdf")
BASE["simulation"]["horizon"] = 0.05
BASE["metrics"]["steady_from"] = 0.0

#: dotted paths of the fields the fuzzer sets (every section; the extra ones add a table first)
FIELDS = [
    "robot.gravity", "robot.locked_positions.joint1", "plant.torque_limit", "plant.perturbation.random_size",
    "plant.perturbation.seed", "plant.perturbation.viscous", "plant.perturbation.coulomb", "plant.perturbation.coulomb_velocity",
    "plant.perturbation.links.link1.mass_scale", "plant.perturbation.links.link1.com_offset", "plant.perturbation.links.link2.inertia_scale",
    "disturbance.0.scale", "disturbance.0.omega", "faults.0.start", "faults.0.end", "faults.0.effectiveness", "faults.1.value",
    "faults.1.amplitude", "faults.1.omega", "intermittent_faults.0.rate", "intermittent_faults.0.mean_duration",
    "intermittent_faults.0.start_after", "intermittent_faults.0.effectiveness", "intermittent_faults.0.seed",
    "reference.offset", "initial.q", "initial.q.0", "initial.v", "controller.aleph_inf", "controller.kappa",
    "controller.clamp_fraction", "controller.xi_min", "controller.T_d", "controller.velocity_limit", "controller.effectiveness_belief",
    "controller.gains.k1", "controller.gains.r1", "controller.gains.epsilon", "controller.gains.braking_margin", "controller.gains.phi0",
    "simulation.horizon", "simulation.control_rate", "simulation.substeps", "simulation.T_d", "metrics.steady_from",
    "sensors.encoder_counts", "sensors.velocity_noise", "sensors.delay_steps", "diagnosis.observer_gain", "diagnosis.dwell",
]


def _set(data: dict, path: str, value) -> None:
    keys = path.split(".")
    if keys[0] == "intermittent_faults" and "intermittent_faults" not in data:
        data["intermittent_faults"] = [{"joint": "joint1", "mode": "loe", "effectiveness": 0.5}]
    if keys[0] == "sensors" and "sensors" not in data:
        data["sensors"] = {}
    if keys[0] == "diagnosis" and "diagnosis" not in data:
        data["diagnosis"] = {}
    t = data
    for k in keys[:-1]:
        if isinstance(t, list):
            t = t[int(k)]
        else:
            if not isinstance(t.get(k, {}), (dict, list)):
                t[k] = {}
            t = t.setdefault(k, {})
    if isinstance(t, list):
        i = int(keys[-1])
        if i < len(t):
            t[i] = value
    else:
        t[keys[-1]] = value


@st.composite
def scenarios(draw):
    data = copy.deepcopy(BASE)
    if draw(st.booleans()):  # half the cases: another controller (before the changes, which may set its fields)
        data["controller"] = {"kind": draw(st.sampled_from(["ctc", "pdg", "ftc", "ppc", "rl_nn", "ppftc"]))}
    changes = draw(st.lists(st.tuples(st.sampled_from(FIELDS), VALUES), min_size=1, max_size=3, unique_by=lambda c: c[0]))
    for path, value in changes:
        _set(data, path, value)
    return data, changes


@settings(max_examples=EXAMPLES["scenario"])
@given(scenarios())
def test_fuzz_scenario_files(case):
    data, changes = case
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "fuzz.toml"
        try:
            path.write_text(dumps(data))
        except TypeError:
            return  # not representable as TOML
        out = Path(d) / "out"
        code, err = run_cli(["run", str(path), "--out", str(out), "--horizon", RUN_HORIZON, "--no-progress", "--no-plots", "--no-html"])
        assert_outcome(code, err, out, has_nonfinite([v for _, v in changes]), f"changes {changes!r}")


# --------------------------------------------------------------------------- random chains (URDF)


@st.composite
def chains(draw):
    """A random serial chain; returns (URDF text, corrupted?) with an independent check of what is corrupted."""
    n = draw(st.integers(1, 3))
    corrupt = False
    links = ['<link name="base"/>']
    joints = []
    masses = []
    for i in range(n):
        kind = draw(st.sampled_from(["ok"] * 6 + ["mass", "inertia", "triangle", "com", "axis", "limits", "massless"]))
        mass, ixx, iyy, izz, com = 1.0 + i, 0.02, 0.05, 0.05, 0.2
        axis, lower, upper, jtype = draw(st.sampled_from(["0 0 1", "0 1 0", "1 0 0", "0 0.6 0.8"])), -1.5, 1.5, "revolute"
        if draw(st.booleans()):
            jtype = "continuous"
        if kind == "mass":
            mass = draw(st.sampled_from([-1.0, NAN, INF, -1e-6]))
            corrupt = True
        elif kind == "inertia":
            ixx = draw(st.sampled_from([-0.02, NAN, INF]))
            corrupt = True
        elif kind == "triangle":
            ixx, iyy, izz = 0.01, 0.01, 0.05  # 0.01 + 0.01 < 0.05
            corrupt = True
        elif kind == "com":
            com = draw(st.sampled_from([NAN, INF]))
            corrupt = True
        elif kind == "axis":
            axis = draw(st.sampled_from(["0 0 0", "nan 0 1", "inf 0 0"]))
            corrupt = True
        elif kind == "limits":
            jtype = "revolute"
            lower, upper = draw(st.sampled_from([(1.0, -1.0), (NAN, 1.0), (-1.0, INF)]))
            corrupt = True
        elif kind == "massless":
            mass, ixx, iyy, izz = 0.0, 0.0, 0.0, 0.0
        masses.append(mass)
        links.append(f'<link name="l{i}"><inertial><origin xyz="{com} 0 0"/><mass value="{mass}"/>'
                     f'<inertia ixx="{ixx}" iyy="{iyy}" izz="{izz}" ixy="0" ixz="0" iyz="0"/></inertial></link>')
        parent = "base" if i == 0 else f"l{i - 1}"
        limit = f'<limit lower="{lower}" upper="{upper}" effort="{50 * (n - i)}" velocity="5"/>'
        joints.append(f'<joint name="j{i}" type="{jtype}"><parent link="{parent}"/><child link="l{i}"/>'
                      f'<origin xyz="0 0 {0.3 if i else 0.1}"/><axis xyz="{axis}"/>{limit}</joint>')
    if all(m == 0 for m in masses):
        corrupt = True  # kinematic-only
    return '<?xml version="1.0"?>\n<robot name="chain">\n' + "\n".join(links + joints) + "\n</robot>\n", corrupt, n


def _chain_scenario(urdf: Path, n: int, controller: str) -> dict:
    return {
        "name": "chain", "robot": {"source": str(urdf)},
        "reference": {"kind": "sinusoid", "terms": [{"joint": f"j{i}", "amplitude": 0.1, "omega": 1.0} for i in range(n)]},
        "initial": {"error": [0.02] * n}, "controller": {"kind": controller},
        "simulation": {"horizon": 0.05, "T_d": 0.02}, "metrics": {"steady_from": 0.0},
    }


@settings(max_examples=EXAMPLES["chain"])
@given(chains(), st.sampled_from(["ctc", "pdg", "rl_ppftc"]))
def test_fuzz_random_chains_in_a_scenario(chain, controller):
    text, corrupt, n = chain
    with tempfile.TemporaryDirectory() as d:
        urdf = Path(d) / "chain.urdf"
        urdf.write_text(text)
        path = Path(d) / "chain.toml"
        path.write_text(dumps(_chain_scenario(urdf, n, controller)))
        out = Path(d) / "out"
        code, err = run_cli(["run", str(path), "--out", str(out), "--no-progress", "--no-plots", "--no-html"])
        assert_outcome(code, err, out, corrupt, f"chain:\n{text}")


@settings(max_examples=EXAMPLES["robot"])
@given(chains())
def test_fuzz_random_chains_with_derived_defaults(chain):
    """``ppgeneric run --robot CHAIN.urdf``: the defaults derived for any arm, on random (and broken) chains."""
    text, corrupt, n = chain
    with tempfile.TemporaryDirectory() as d:
        urdf = Path(d) / "chain.urdf"
        urdf.write_text(text)
        out = Path(d) / "out"
        code, err = run_cli(["run", "--robot", str(urdf), "--controller", "ctc", "--horizon", RUN_HORIZON, "--out", str(out),
                             "--no-progress", "--no-plots", "--no-html"])
        assert_outcome(code, err, out, corrupt, f"chain:\n{text}")


# --------------------------------------------------------------------------- sweep and study files (outcome classes only)


def _file_with(name: str, changes) -> dict:
    data = tomllib.loads((SCENARIOS / name).read_text())
    data["base"] = str(SCENARIOS / data["base"])
    for path, value in changes:
        _set(data, path, value)
    return data


SWEEP_FIELDS = ["override.simulation.horizon", "random.samples", "random.seed", "random.perturbation_size", "grid.faults.starts",
                "grid.faults.params.loe.effectiveness", "success.aleph_inf", "report.worst", "name", "grid.controllers"]
STUDY_FIELDS = ["horizon", "workers", "settling_tolerance", "controller_params.ftc.lam", "comparison.q", "initial_conditions.q",
                "T_d_sweep.values", "fault_cases.0.faults.0.effectiveness", "fault_cases.0.faults.0.start", "name"]


@settings(max_examples=EXAMPLES["sweep"])
@given(st.lists(st.tuples(st.sampled_from(SWEEP_FIELDS), VALUES), min_size=1, max_size=2, unique_by=lambda c: c[0]))
def test_fuzz_sweep_files(changes):
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "sweep.toml"
        try:
            path.write_text(dumps(_file_with("paper_campaign.toml", changes)))
        except TypeError:
            return
        code, err = run_cli(["sweep", str(path), "--dry-run", "--out", str(Path(d) / "out")], VALIDATE_SECONDS)
        assert_outcome(code, err, Path(d) / "out", False, f"sweep changes {changes!r}")


@settings(max_examples=EXAMPLES["study"])
@given(st.lists(st.tuples(st.sampled_from(STUDY_FIELDS), VALUES), min_size=1, max_size=2, unique_by=lambda c: c[0]))
def test_fuzz_study_files(changes):
    """The study is loaded and validated by the CLI; its engine is replaced by a stub that writes an empty summary."""
    import importlib

    cli_study = importlib.import_module("ppgeneric.cli.study")
    real = cli_study.run_study

    def stub(study, out, **kw):
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "study.json").write_text(json.dumps({"runs": 0, "failed": 0, "diverged": 0, "wall_s": 0.0}))
        return out

    cli_study.run_study = stub
    try:
        with tempfile.TemporaryDirectory() as d:
            path = Path(d) / "study.toml"
            try:
                path.write_text(dumps(_file_with("paper_study_quick.toml", changes)))
            except TypeError:
                return
            code, err = run_cli(["study", str(path), "--out", str(Path(d) / "out"), "--no-progress"], VALIDATE_SECONDS)
            assert_outcome(code, err, Path(d) / "out", False, f"study changes {changes!r}")
    finally:
        cli_study.run_study = real


def test_profiles_give_at_least_500_examples():
    assert sum(EXAMPLES.values()) >= 500
    assert np.isfinite(CASE_SECONDS)
