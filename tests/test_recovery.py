"""Recovery demonstrations (`eval/recovery.py`): the policy drives, the scripted expert finishes from where it got."""

import jax
import numpy as np
import pytest

from mint_jax.errors import ConfigError
from mint_jax.sim import tasks as sim_tasks


@pytest.fixture(scope="module")
def policy():
    from tests.tiny import sim_policy

    return sim_policy()


def test_continuations_start_where_the_policy_left_the_envs(policy):
    """Each kept episode starts at its env's state at the switch step (the policy's closed loop, here a random one),
    runs the expert to a success within the horizon, and the counts add up."""
    from mint_jax.eval.mjx import EvalConfig, Evaluator
    from mint_jax.eval.recovery import collect_recovery

    tasks = ("lift", "push")
    eps, stats = collect_recovery(policy, tasks, 3, seed=4, max_switch=0.5, segment=10, progress=False)
    assert sum(s["attempts"] for s in stats.values()) == 6
    assert sum(s["successes"] for s in stats.values()) == len(eps) >= 4, stats
    starts = {e.state[0].tobytes(): e for e in eps}
    # the same closed loop, re-run here: the envs' states at every segment boundary
    cfg = EvalConfig(tasks=tasks, num_envs=6, episodes_per_task=3, segment=10, seed=4, env_batch=6, record_envs=0)
    ev = Evaluator(policy, cfg)
    carry, seen, moved = ev.init_carry(0), {}, 0
    for k in range(9):
        obs = np.asarray(carry.env.obs)
        for i in range(6):
            seen.setdefault(obs[i].tobytes(), (k * 10, i))
        carry = ev.segment(carry)
    for key, e in starts.items():
        assert key in seen, f"{e.task}: its first state is none the policy's loop visited"
        step, env = seen[key]
        task = sim_tasks.get_task(tasks[env % 2])
        assert e.task == task.name and step < 0.5 * task.horizon
        assert step + len(e) <= task.horizon
        moved += step > 0
    assert moved >= 1  # some continuation starts after the policy's own steps
    for t in tasks:
        assert 0 <= stats[t]["mean_switch_step"] < 0.5 * sim_tasks.get_task(t).horizon


def test_tracking_the_expert_leaves_the_policys_loop_unchanged(policy):
    """`track_expert` advances the expert's phase in the envs' info and nothing else: the states match the loop
    without it, step for step."""
    from mint_jax.eval.mjx import EvalConfig, Evaluator

    out = []
    for track in (False, True):
        cfg = EvalConfig(tasks=("lift",), num_envs=2, episodes_per_task=1, segment=10, track_expert=track)
        ev = Evaluator(policy, cfg)
        out.append(jax.device_get(ev.segment(ev.init_carry(0)).env))
    np.testing.assert_array_equal(out[0].obs, out[1].obs)
    assert (np.asarray(out[0].info["phase"]) == 0).all()  # untracked: the phase of the reset


def test_bad_settings_are_refused(policy):
    from mint_jax.eval.recovery import collect_recovery

    with pytest.raises(ConfigError, match="max_switch"):
        collect_recovery(policy, ("lift",), 1, max_switch=0.0, progress=False)
    with pytest.raises(ConfigError, match="episodes_per_task"):
        collect_recovery(policy, ("lift",), 0, progress=False)
