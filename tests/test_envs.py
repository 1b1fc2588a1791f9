"""ppgeneric.envs: the Gymnasium environment steps the same loop as ``simulate`` (issue 20)."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")
pytest.importorskip("greenlet")

from gymnasium.utils.env_checker import check_env  # noqa: E402

import ppgeneric.envs as envs  # noqa: E402
from conftest import SCENARIOS  # noqa: E402
from ppgeneric.envs import PAPER_FAULTS, FaultyArmEnv, evaluate  # noqa: E402
from ppgeneric.errors import PPGenericError, ScenarioError  # noqa: E402
from ppgeneric.metrics import compute_metrics  # noqa: E402
from ppgeneric.scenario.assembly import build, run_setup  # noqa: E402
from ppgeneric.scenario.schema import load_scenario, scenario_from_dict, scenario_to_dict, with_horizon  # noqa: E402

PAPER = SCENARIOS / "paper_2dof.toml"  # main fault: joint 1 LOE 0.7 from 1 s, joint 2 stuck at 2 N m from 1.5 s


def same(a: dict, b: dict) -> bool:
    """Equal dicts, NaN equal to NaN (a metric over an empty window is NaN)."""
    return json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)


def small(**kw) -> FaultyArmEnv:
    return FaultyArmEnv(**{"horizon": 0.5, "faults": PAPER_FAULTS, "action_every": 10, **kw})


def rollout(env, seed, actions):
    obs, info = env.reset(seed=seed)
    out = [obs]
    rewards = []
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        out.append(obs)
        rewards.append(r)
        if term or trunc:
            break
    return np.array(out), np.array(rewards), info


def test_registered_and_check_env_passes():
    assert envs.ENV_ID in gym.registry
    env = gym.make(envs.ENV_ID, horizon=0.5, faults=PAPER_FAULTS, action_every=10)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped, skip_render_check=True)
        check_env(small(action="torque", history=2, oracle=True), skip_render_check=True)
    # the only remarks: the observation is unbounded (measured states and errors have no a-priori bound)
    assert all("infinity" in str(w.message) for w in caught), [str(w.message) for w in caught]
    env.close()


def test_observation_layout_and_spaces():
    env = small(history=3, oracle=True)
    n = env.robot.nv
    assert sum(m for _, m in env.observation_layout()) == env.observation_space.shape[0]
    assert env.action_space.shape == (n,) and np.all(env.action_space.low == -1) and np.all(env.action_space.high == 1)
    names = [k for k, _ in env.observation_layout()]
    assert names[-1].startswith("ORACLE")
    assert not any("fault" in k for k in [k for k, _ in small().observation_layout()])  # no fault block without the flag


def test_seeded_reset_reproduces_plant_faults_and_noise():
    kw = {"faults": {**PAPER_FAULTS, "starts": [0.2]}, "random": {"perturbation_size": [0.1, 0.3], "sensor_seed": True}}
    sc = scenario_to_dict(load_scenario(SCENARIOS / "paper_2dof_nofault.toml"))
    sc["sensors"] = {"encoder_counts": 4096, "velocity_noise": 0.01, "delay_steps": 1, "seed": 3}
    base = scenario_from_dict(sc, str(SCENARIOS))
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, size=(60, 2))
    a, b, c = (small(scenario=base, **kw) for _ in range(3))
    oa, ra, ia = rollout(a, 123, actions)
    ob, rb, ib = rollout(b, 123, actions)
    oc, rc, ic = rollout(c, 124, actions)
    assert np.array_equal(oa, ob) and np.array_equal(ra, rb)
    assert ia["case"] == ib["case"] and same(ia["metrics"], ib["metrics"])
    assert ia["case"] != ic["case"] and not np.array_equal(oa, oc)
    # again on the same environment object (its state does not leak from the previous episode)
    oa2, ra2, _ = rollout(a, 123, actions)
    assert np.array_equal(oa, oa2) and np.array_equal(ra, ra2)


def test_observation_is_fault_agnostic_unless_oracle():
    # the same seed draws the same plant whatever fault entry is taken: until a fault acts, nothing observed differs
    faults = {"modes": ["stuck", "loe"], "joints": ["joint1"], "starts": [0.1]}
    env = small(faults=faults)
    assert env.draw_case(np.random.default_rng(1), 0).draw == env.draw_case(np.random.default_rng(1), 1).draw
    obs = []
    for i in (0, 1):
        o, _ = env.reset(seed=5, options={"fault_case": i})
        seen = [o] + [env.step(np.zeros(2))[0] for _ in range(20)]  # 0.2 s at 10 samples per decision
        obs.append(np.array(seen))
    assert np.array_equal(obs[0][:11], obs[1][:11])  # up to t = 0.1 s, the fault's start
    assert not np.array_equal(obs[0][12:], obs[1][12:])  # then the two faults act differently
    env = small(faults=faults, oracle=True)
    o0 = env.reset(seed=5, options={"fault_case": 0})[0]
    for _ in range(11):
        o0 = env.step(np.zeros(2))[0]
    k = env.observation_space.shape[0] - len(envs.faulty_arm.MODES) * 2
    assert o0[k:].reshape(2, -1)[0].argmax() == envs.faulty_arm.MODES.index("stuck")  # the ORACLE block names it
    assert o0[k:].reshape(2, -1)[1].argmax() == envs.faulty_arm.MODES.index("normal")


def test_torque_action_scaled_to_effort_limits():
    env = FaultyArmEnv(PAPER, horizon=0.02, action="torque", action_every=1)
    assert np.array_equal(env.effort, env.robot.effort_limit) and np.allclose(env.effort, 200.0)  # urdf/two_link.urdf
    env.reset(seed=0)
    acts = [np.array([0.5, -0.25]), np.array([1.0, -1.0]), np.array([3.0, -7.0])]  # the last is clipped to the box
    for a in acts:
        env.step(a)
    while True:
        *_, term, trunc, _ = env.step(np.zeros(2))
        if term or trunc:
            break
    u = env.result.commanded_torque
    assert np.array_equal(u[0], [100.0, -50.0]) and np.array_equal(u[1], [200.0, -200.0]) and np.array_equal(u[2], [200.0, -200.0])
    # a limited plant: the controller's limit clips, the plant saturates at the same limit
    lim = FaultyArmEnv(SCENARIOS / "paper_2dof_limited.toml", horizon=0.02, action="torque", effort=400.0)
    assert np.allclose(lim.limit, 200.0)
    lim.reset(seed=0)
    lim.step(np.array([1.0, 0.25]))
    for _ in range(19):
        lim.step(np.zeros(2))
    assert np.array_equal(lim.result.commanded_torque[0], [200.0, 100.0])


def test_residual_scaling():
    env = FaultyArmEnv(PAPER, horizon=0.01, base="pdg", residual_scale=0.1)
    ref = FaultyArmEnv(PAPER, horizon=0.01, base="pdg")
    for e, a in ((env, np.array([0.5, -1.0])), (ref, np.zeros(2))):
        e.reset(seed=0)
        e.step(a)
        for _ in range(9):
            e.step(a)
    assert np.allclose(env.result.commanded_torque[0] - ref.result.commanded_torque[0], [10.0, -20.0], rtol=0, atol=1e-12)


@pytest.mark.parametrize("kind,every", [("rl_ppftc", 1), ("rl_ppftc", 10), ("pdg", 7), ("ppftc", 10)])
def test_zero_residual_is_the_base_controllers_run(kind, every):
    horizon = 2.1  # both of the main fault's faults active
    # random: the scenario file's own plant seed, so that the run to compare with is the file's
    env = FaultyArmEnv(PAPER, horizon=horizon, base=kind, action_every=every, random={"perturbation_seed": False})
    steps, (obs, info) = 0, env.reset(seed=0)
    while True:
        obs, r, term, trunc, info = env.step(np.zeros(2))
        steps += 1
        assert np.all(np.isfinite(obs)) and np.isfinite(r)
        if term or trunc:
            break
    assert trunc and not term and steps == env.decisions
    sc = load_scenario(PAPER)
    d = scenario_to_dict(sc)
    d["controller"] = env._base_dict["controller"]
    sc = with_horizon(scenario_from_dict(d, sc.base_dir), horizon)
    setup = build(sc)
    res = run_setup(setup)
    mine = env.result
    for key, val in res.arrays().items():
        got = mine.arrays()[key]
        assert got.shape == val.shape, key
        assert np.allclose(got, val, rtol=0, atol=1e-12, equal_nan=True), key
    assert np.array_equal(setup.plant.model.inertias[1].toDynamicParameters(), env.setup.plant.model.inertias[1].toDynamicParameters())
    m_run = compute_metrics(res, setup.steady_from, setup.plant.faults)
    m_env = info["metrics"]
    assert m_env["controller"] == "policy+" + m_run["controller"]
    m_env = {**m_env, "controller": m_run["controller"]}
    assert same(m_env, m_run)


def test_zero_residual_on_a_drawn_case_is_that_cases_run():
    env = small(horizon=1.5, base="ppftc", random={"perturbation_size": [0.1, 0.3]})
    env.reset(seed=42)
    while not any(env.step(np.zeros(2))[2:4]):
        pass
    setup = build(env._case.scenario)
    res = run_setup(setup, horizon=1.5)
    assert env._case.draw["perturbation_size"] is not None
    for key, val in res.arrays().items():
        assert np.allclose(env.result.arrays()[key], val, rtol=0, atol=1e-12, equal_nan=True), key


def test_divergence_terminates():
    sc = scenario_to_dict(load_scenario(SCENARIOS / "paper_2dof_nofault.toml"))
    sc["plant"]["hard_stops"] = False
    base = scenario_from_dict(sc, str(SCENARIOS))
    env = FaultyArmEnv(base, horizon=5.0, action="torque", effort=5e4, action_every=10)
    env.reset(seed=0)
    steps = 0
    while True:
        obs, r, term, trunc, info = env.step(np.ones(2))
        steps += 1
        if term or trunc:
            break
    assert term and not trunc and steps < env.decisions
    assert info["divergence"] is not None and not info["metrics"]["completed"]
    assert r <= -env.reward_weights.worst * (env.decisions - steps)  # the rest of the episode at the worst reward
    assert np.all(np.isfinite(obs))
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(2))


def test_vector_envs_run():
    fns = [lambda: small() for _ in range(2)]
    vec = gym.vector.SyncVectorEnv(fns)
    obs, _ = vec.reset(seed=[1, 2])
    assert obs.shape == (2, vec.single_observation_space.shape[0])
    for _ in range(60):  # past one episode of 50 decisions: autoreset
        obs, r, term, trunc, info = vec.step(vec.action_space.sample())
        assert np.all(np.isfinite(obs)) and np.all(np.isfinite(r))
    vec.close()


def test_async_vector_env_runs():
    vec = gym.vector.AsyncVectorEnv([lambda: small() for _ in range(2)])
    obs, _ = vec.reset(seed=[1, 2])
    for _ in range(55):
        obs, r, term, trunc, info = vec.step(vec.action_space.sample())
    assert np.all(np.isfinite(obs))
    vec.close()


def test_smoke_1000_steps():
    env = gym.make(envs.ENV_ID, faults=PAPER_FAULTS, horizon=1.0, action_every=1, history=2)
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=0)
    total, steps = 0.0, 0
    while True:
        obs, r, term, trunc, info = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
        total += r
        steps += 1
        assert env.observation_space.contains(obs)
        assert -env.unwrapped.reward_weights.worst <= r <= 0
        if term or trunc:
            break
    assert steps == 1000 and trunc
    assert info["metrics"]["simulated_time"] == pytest.approx(1.0)
    env.close()


def test_evaluate_table():
    kw = {"horizon": 2.5, "faults": {"modes": ["normal", "loe"], "joints": ["joint1"], "starts": [1.0]}, "action_every": 10, "base": "pdg"}
    df = evaluate(None, kw, seeds=(7,), baselines=("pdg", "rl_ppftc"))
    assert len(df) == 2 * 3 and set(df["method"]) == {"policy", "pdg", "rl_ppftc"}
    pol, pdg = df[df["method"] == "policy"].reset_index(), df[df["method"] == "pdg"].reset_index()
    for col in ("steady_RMSE_actuated", "return", "excursion_ratio"):  # the zero policy on PD+G is PD+G
        assert np.array_equal(pol[col], pdg[col]) and np.all(np.isfinite(pol[col]))
    assert not np.array_equal(pol["steady_RMSE_actuated"], df[df["method"] == "rl_ppftc"]["steady_RMSE_actuated"])
    assert "| policy |" in envs.summary_table(df)
    assert len(envs.case_table(df).splitlines()) == 2 + 2  # header + one row per case


def test_bad_input_is_named():
    with pytest.raises(ValueError, match="action must be one of"):
        small(action="torques")
    with pytest.raises(ScenarioError, match="unknown controller"):
        small(base="nope")
    with pytest.raises(ScenarioError, match="unknown fault mode"):
        small(faults={"modes": ["broken"]})
    with pytest.raises(ValueError, match="divide"):
        small(action_every=7)
    with pytest.raises(PPGenericError, match="not both"):
        FaultyArmEnv(PAPER, robot="ur5")
    env = small()
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(2))
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan, 0.0]))


def _block(env, obs, name):
    i = 0
    for key, m in env.observation_layout():
        if key == name:
            return obs[i:i + m]
        i += m
    raise KeyError(name)


@pytest.mark.parametrize("joints", ["all", "actuated"])
def test_reward_is_the_documented_formula(joints):
    # joint 2 stuck from t = 0: "actuated" scores joint 1 alone; horizon past T_d = 2 s so that the envelope is finite
    faults = {"modes": ["stuck"], "joints": ["joint2"], "starts": [0.0]}
    env = FaultyArmEnv(PAPER, horizon=2.5, faults=faults, action_every=50, reward_joints=joints)
    w = env.reward_weights
    env.reset(seed=3)
    rng = np.random.default_rng(3)
    seen = 0
    while True:
        a = rng.uniform(-1, 1, 2)
        obs, r, term, trunc, info = env.step(a)
        eor = _block(env, obs, "error_over_envelope")
        live = np.array([True, joints == "all"])
        x = eor[live] / w.error_fraction
        expected = -w.error * np.mean(np.minimum(x * x, 1.0)) - w.effort * np.mean(a * a) - w.outside * np.mean(np.abs(eor[live]) >= 1.0)
        assert r == pytest.approx(expected, rel=1e-12, abs=1e-15)
        seen += np.any(np.abs(eor) > 0)
        if term or trunc:
            break
    assert seen > 10  # the envelope became finite and the error terms were exercised
    assert np.allclose(_block(env, obs, "error_over_envelope"), _block(env, obs, "error") / np.tan(0.78))  # rho = tan(aleph_inf) after T_d


def test_robot_option_derives_a_scenario(tmp_path):
    from conftest import TWO_LINK_URDF

    env = FaultyArmEnv(robot=str(TWO_LINK_URDF), horizon=0.3, faults={"modes": ["loe"], "joints": "first_middle_last", "starts": [0.1]},
                       action_every=10)
    assert env.robot.nv == 2 and env.base_name == "rl_ppftc_fdi"  # run --robot's recommended controller
    obs, info = env.reset(seed=0)
    while True:
        obs, r, term, trunc, info = env.step(env.action_space.sample())
        if term or trunc:
            break
    assert trunc and info["metrics"]["simulated_time"] == pytest.approx(0.3)


def test_continuous_joints_observe_cos_sin():
    # Kinova: continuous joints (nq = 9, nv = 6): q is observed as Pinocchio's (cos, sin) pairs, the error in the tangent space
    env = FaultyArmEnv(SCENARIOS / "kinova_nofault.toml", horizon=0.05, action_every=10, random={"perturbation_seed": False})
    assert (env.robot.nq, env.robot.nv) == (9, 6)
    obs, _ = env.reset(seed=0)
    q = obs[:9]
    pairs = [i for i in range(env.robot.model.njoints - 1) if env.robot.model.joints[i + 1].nq == 2]
    assert len(pairs) == 3
    for j in pairs:
        iq = env.robot.model.joints[j + 1].idx_q
        assert q[iq] ** 2 + q[iq + 1] ** 2 == pytest.approx(1.0, abs=1e-9)
    while True:
        obs, r, term, trunc, info = env.step(np.zeros(6))
        if term or trunc:
            break
    setup = build(with_horizon(load_scenario(SCENARIOS / "kinova_nofault.toml"), 0.05))
    res = run_setup(setup)
    assert np.allclose(env.result.error, res.error, rtol=0, atol=1e-12) and np.allclose(env.result.q, res.q, rtol=0, atol=1e-12)
