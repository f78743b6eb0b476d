"""SequenceVecWrapper: per-env primitive loops, mid-sequence episode ends, modes, delay."""

import gymnasium
import numpy as np
import pytest
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecNormalize

from sb3_srl import SequenceVecWrapper, uniform_steps
from tests.envs import CadenceEnv, SplitObservation

N_ENVS = 3


def make_env(i):
    return lambda: Monitor(CadenceEnv(env_id=i, action_dim=2))


@pytest.fixture(params=["dummy", "subproc"])
def venv(request):
    cls = DummyVecEnv if request.param == "dummy" else SubprocVecEnv
    env = cls([make_env(i) for i in range(N_ENVS)])
    yield env
    env.close()


def decision_actions(decision, length, mode):
    """Unique actions: value = 100 * decision + 10 * env + j, so every executed action says where it came from."""
    if mode == "repeat":
        return np.array([[100 * decision + 10 * i, i] for i in range(N_ENVS)], dtype=np.float32)
    return np.array([[[100 * decision + 10 * i + j, i] for j in range(length)] for i in range(N_ENVS)], dtype=np.float32)


def expected_log(env_id, plans):
    """Simulate one env: plans[d] = the k actions the env must execute at decision d (before episode cuts)."""
    env = CadenceEnv(env_id)
    episode, t, log, cut = 0, 0, [], []
    for plan in plans:
        executed = 0
        for action in plan:
            log.append((episode, t, action))
            executed += 1
            t += 1
            if t >= env.episode_length(episode):
                episode, t = episode + 1, 0
                break
        cut.append(executed)
    return log, cut


def check_logs(venv, plans_per_env, infos_per_decision):
    logs = venv.get_attr("log")
    for i in range(N_ENVS):
        expected, cut = expected_log(i, plans_per_env[i])
        got = logs[i]
        assert [(e, t) for e, t, _ in got] == [(e, t) for e, t, _ in expected]
        np.testing.assert_array_equal(np.array([a for _, _, a in got]), np.array([a for _, _, a in expected]))
        assert [infos[i]["n_primitive_steps"] for infos in infos_per_decision] == cut


def run(wrapper, mode, length, n_decisions, plan_for):
    """Step the wrapper; plan_for(i, actions, k) gives what env i must execute for the actions handed over."""
    wrapper.reset()
    plans = [[] for _ in range(N_ENVS)]
    all_infos = []
    for d in range(n_decisions):
        steps = wrapper.next_steps.copy()
        actions = decision_actions(d, length, mode)
        obs, rewards, dones, infos = wrapper.step(actions)
        for i in range(N_ENVS):
            plans[i].append(plan_for(i, actions[i], int(steps[i])))
            executed = infos[i]["primitive_actions"]
            np.testing.assert_allclose(rewards[i], -np.sum(np.square(executed)), rtol=1e-5)
            np.testing.assert_allclose(infos[i]["primitive_rewards"].sum(), rewards[i], rtol=1e-5)
            assert len(infos[i]["primitive_observations"]) == infos[i]["n_primitive_steps"]
            if dones[i]:
                # the reset observation is returned, the terminal one is in the info
                assert obs[i][1] == 0
                assert infos[i]["terminal_observation"][1] == CadenceEnv(i).episode_length(int(obs[i][2]) - 1)
                assert infos[i]["episode"]["l"] == CadenceEnv(i).episode_length(int(obs[i][2]) - 1)
            else:
                np.testing.assert_array_equal(obs[i], infos[i]["primitive_observations"][-1])
        all_infos.append(infos)
    return plans, all_infos


def test_sequence_mode(venv):
    wrapper = SequenceVecWrapper(venv, steps_per_decision=4)
    assert wrapper.action_space.shape == (4, 2)
    plans, infos = run(wrapper, "sequence", 4, 12, lambda i, a, k: list(a[:k]))
    check_logs(venv, plans, infos)


def test_repeat_mode(venv):
    wrapper = SequenceVecWrapper(venv, steps_per_decision=3, mode="repeat")
    assert wrapper.action_space == venv.action_space
    plans, infos = run(wrapper, "repeat", 1, 12, lambda i, a, k: [a] * k)
    check_logs(venv, plans, infos)


def test_stochastic_steps(venv):
    wrapper = SequenceVecWrapper(venv, step_sampler=uniform_steps(1, 5), seed=3)
    assert wrapper.steps_per_decision == 5
    drawn = []
    plan_for = lambda i, a, k: drawn.append(k) or list(a[:k])
    plans, infos = run(wrapper, "sequence", 5, 15, plan_for)
    check_logs(venv, plans, infos)
    assert set(drawn) == {1, 2, 3, 4, 5}


def test_delay(venv):
    k, n = 3, 1
    wrapper = SequenceVecWrapper(venv, steps_per_decision=k, delay=n)
    assert wrapper.action_space.shape == (k + n, 2)
    carry = [None] * N_ENVS
    episode_done = [False] * N_ENVS

    def plan_for(i, a, steps):
        # a new plan arrives n steps late: the previous plan's actions k..k+n-1 cover those steps
        plan = list(a[:steps]) if carry[i] is None else [*carry[i], *a[n:steps]]
        carry[i] = list(a[steps : steps + n])
        return plan

    wrapper.reset()
    plans = [[] for _ in range(N_ENVS)]
    all_infos = []
    for d in range(12):
        actions = decision_actions(d, k + n, "sequence")
        _, _, dones, infos = wrapper.step(actions)
        for i in range(N_ENVS):
            plans[i].append(plan_for(i, actions[i], k))
            if dones[i]:
                carry[i] = None  # no previous plan at an episode start
                episode_done[i] = True
        all_infos.append(infos)
    check_logs(venv, plans, all_infos)
    assert all(episode_done)


def test_monitor_counts_primitive_steps():
    venv = DummyVecEnv([make_env(i) for i in range(N_ENVS)])
    wrapper = SequenceVecWrapper(venv, steps_per_decision=4)
    wrapper.reset()
    for d in range(10):
        wrapper.step(decision_actions(d, 4, "sequence"))
    for i, monitor in enumerate(venv.envs):
        lengths = monitor.get_episode_lengths()
        assert lengths == [CadenceEnv(i).episode_length(e) for e in range(len(lengths))]
        assert monitor.get_total_steps() == len(monitor.unwrapped.log)


@pytest.mark.parametrize("kind", ["dict", "tuple"])
@pytest.mark.parametrize("mode", ["sequence", "repeat"])
def test_dict_and_tuple_observations_are_stacked_per_part_as_sb3s_vecenvs_stack_them(kind, mode):
    flat = SequenceVecWrapper(DummyVecEnv([make_env(i) for i in range(N_ENVS)]), steps_per_decision=3, mode=mode)
    split_envs = DummyVecEnv([lambda i=i: SplitObservation(make_env(i)(), kind) for i in range(N_ENVS)])
    split = SequenceVecWrapper(split_envs, steps_per_decision=3, mode=mode)
    key = (lambda part: ["head", "tail"][part]) if kind == "dict" else (lambda part: part)

    def check(flat_obs, split_obs):
        assert isinstance(split_obs, dict if kind == "dict" else tuple)
        np.testing.assert_array_equal(split_obs[key(0)], flat_obs[..., :2])
        np.testing.assert_array_equal(split_obs[key(1)], flat_obs[..., 2:])

    check(flat.reset(), split.reset())
    for decision in range(6):  # episodes of 3-8 steps: some end mid-sequence
        actions = decision_actions(decision, 3, mode)
        flat_obs, _, flat_dones, flat_infos = flat.step(actions)
        split_obs, _, split_dones, split_infos = split.step(actions)
        check(flat_obs, split_obs)
        np.testing.assert_array_equal(flat_dones, split_dones)
        for flat_info, split_info in zip(flat_infos, split_infos):
            check(flat_info["primitive_observations"], split_info["primitive_observations"])
            assert split_info["n_primitive_steps"] == flat_info["n_primitive_steps"]


def test_bad_input():
    venv = DummyVecEnv([make_env(i) for i in range(N_ENVS)])
    with pytest.raises(TypeError, match="DummyVecEnv or SubprocVecEnv directly"):
        SequenceVecWrapper(VecNormalize(venv), steps_per_decision=2)
    with pytest.raises(TypeError, match=r"got \w*TimeLimit: make one with stable_baselines3.common.env_util.make_vec_env"):
        SequenceVecWrapper(gymnasium.make("Pendulum-v1"), steps_per_decision=2)
    with pytest.raises(ValueError, match="Unknown mode"):
        SequenceVecWrapper(venv, steps_per_decision=2, mode="hold")
    with pytest.raises(ValueError, match="`steps_per_decision` must be an integer >= 1"):
        SequenceVecWrapper(venv, steps_per_decision=0)
    with pytest.raises(ValueError, match="Give `steps_per_decision`"):
        SequenceVecWrapper(venv)
    with pytest.raises(ValueError, match="`delay` must be an integer with 0 <= delay < k"):
        SequenceVecWrapper(venv, steps_per_decision=2, delay=2)
    with pytest.raises(ValueError, match="low <= high"):
        uniform_steps(3, 1)
    wrapper = SequenceVecWrapper(venv, steps_per_decision=4)
    wrapper.reset()
    with pytest.raises(ValueError, match="this decision needs 4"):
        wrapper.step(np.zeros((N_ENVS, 2, 2), np.float32))
    with pytest.raises(ValueError, match="sequence mode takes sequences of shape"):
        wrapper.step(np.zeros((N_ENVS, 2), np.float32))
    repeat = SequenceVecWrapper(venv, steps_per_decision=4, mode="repeat")
    with pytest.raises(ValueError, match="repeat mode takes one action per env"):
        repeat.step(np.zeros((N_ENVS, 4, 2), np.float32))
