"""`mint eval libero` against the real LIBERO simulation (.venv-libero, `make libero-env`).

- the protocol end to end: one real task (libero_spatial 0), 2 trials of 30 policy steps, a random-weight
  `mint30m_dummy` served in this process, the client in .venv-libero, through the real CLI; checks the episodes,
  the requests per episode, results.json's fields, the plot and the video (not success);
- the benchmark's goal check through our client's episode loop: from the init state a no-op policy fails; with
  the goal's object moved by hand onto its target (qpos) the same loop reports success (`libero_worker.py`);
- the client's conversions against independent implementations (robosuite's quat2axisangle, scipy, closed
  forms, the simulator's own data) and the gripper's sign (in the simulator, and against the server's adapter);
- one-shot intent injection: the demos' s1 tokens (`demo_intents`, on the LIBERO fixture) are the injector's of
  each instruction's demo read independently; the client reads the intent file, finds the task's instruction and
  sends step t's tokens with each request (`libero_worker.py`); the protocol test above runs injected;
- the bad requests of the issue, each one line before any simulation starts.

Without .venv-libero the LIBERO tests skip (a failure under MINT_REQUIRE_FIXTURES=1, as in CI).

Measured on a 2-core AMD EPYC beside other work, 2026-12-23: the protocol test 140 s at load ~3 (206 s at
load ~4.5) plus 16 s for the checkpoint; the worker 58-74 s; env creation 9-21 s, robosuite's hard env.reset()
8-16 s, one env.step 0.55-1.2 s (rendering both cameras at 256x256 with Mesa's llvmpipe; physics ~25 ms); with
the dummy policy through the server 0.84 s per policy step (load ~3). All of them are in tests/conftest.py's SLOW.
"""

import ast
import json
import math
import pathlib
import subprocess
import sys
import types

import numpy as np
import pytest

from mint_jax.cli import main
from mint_jax.data.standardize import LIBERO
from mint_jax.errors import ConfigError
from mint_jax.eval import libero, remote
from mint_jax.serve.adapters import LiberoAdapter, ObservationSpec
from tests.checkpoints import random_policy_checkpoint
from tests.fixtures import rlds_path

WORKER = pathlib.Path(__file__).with_name("libero_worker.py")
TRIALS, STEPS, K = 2, 30, 4
TASK0 = "pick up the black bowl between the plate and the ramekin and place it on the plate"  # libero_spatial 0
INTENTS = {TASK0: np.array([[3, 1], [4, 1], [5, 9]], np.int32), "open the drawer": np.array([[2, 6]], np.int32)}


def libero_python() -> pathlib.Path:
    try:
        return remote.env_python("libero")
    except ConfigError as e:  # a failure under MINT_REQUIRE_FIXTURES=1 (tests/conftest.py)
        pytest.skip(str(e))


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> pathlib.Path:
    """`mint30m_dummy` with random weights: cameras primary + wrist (64x64), state 8, 7-D actions."""
    return random_policy_checkpoint(tmp_path_factory.mktemp("libero") / "run")


@pytest.fixture(scope="module")
def worker(tmp_path_factory) -> dict:
    """libero_worker.py's checks, run once in .venv-libero (with an intent file written by the main side)."""
    python = libero_python()
    intents = libero.write_intents(INTENTS, tmp_path_factory.mktemp("intents") / "inject_tokens.npz")
    r = subprocess.run(
        [str(python), str(WORKER), str(libero.CLIENT), str(intents)],
        capture_output=True,
        text=True,
        timeout=900,
        check=False,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    print(f"\nLIBERO env create {out['env_create_s']:.1f} s, reset {out['reset_s']:.1f} s, "
          f"step {out['env_step_s']:.3f} s")  # fmt: skip
    return out


@pytest.mark.parametrize(
    "tasks, trials, workers, pieces",
    [
        ((0, 1, 2), 50, 2, [[((0, 2), 0, 50)], [((1,), 0, 50)]]),  # tasks dealt out whole
        ((4,), 50, 3, [[((4,), 0, 17)], [((4,), 17, 16)], [((4,), 33, 17)]]),  # one task's trials cut in three
        ((0, 1), 10, 3, [[((0,), 0, 5), ((1,), 5, 5)], [((0,), 5, 5)], [((1,), 0, 5)]]),
        ((0,), 2, 8, [[((0,), 0, 1)], [((0,), 1, 1)]]),  # never more workers than episodes
    ],
)
def test_the_work_plan_covers_every_episode_once(tasks, trials, workers, pieces):
    plan = libero.work_plan(libero.LiberoConfig(suite="libero_spatial", tasks=tasks, trials=trials, workers=workers))
    assert plan == pieces
    covered = sorted((t, k) for w in plan for ts, first, n in w for t in ts for k in range(first, first + n))
    assert covered == sorted((t, k) for t in tasks for k in range(trials))


# ------------------------------------------------------------------ the protocol, end to end
def test_cli_runs_two_trials_of_one_task_through_the_server(checkpoint, tmp_path, capsys):
    """Two clients at once (`--workers 2`: trial 0 and trial 1 of the task, one env each) against one server."""
    libero_python()
    out = tmp_path / "eval"
    argv = ["eval", "libero", "--checkpoint", str(checkpoint), "--suite", "libero_spatial", "--task", "0"]
    argv += ["--trials", str(TRIALS), "--max-steps", str(STEPS), "--replan-every", str(K), "--video", "1"]
    argv += ["--workers", "2", "--inject-demos", str(rlds_path("libero_spatial_no_noops"))]
    assert main([*argv, "--out", str(out), "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "libero_spatial success" in printed and f"{out}/results.json" in printed

    res = json.loads((out / "results.json").read_text())
    assert res["suite"] == "libero_spatial" and res["episodes"] == TRIALS
    (name, task), = res["tasks"].items()  # fmt: skip
    assert task["task_id"] == 0 and name.startswith("pick_up_the_black_bowl")
    assert task["instruction"].startswith("pick up the black bowl") and task["episodes"] == TRIALS
    lo, hi = task["ci95"]
    assert 0 <= lo <= task["success_rate"] <= hi <= 1
    suite = res["groups"]["libero_spatial"]
    assert suite["episodes"] == TRIALS and suite["tasks"] == [name]
    for ep in res["episode_log"]:  # one request per K policy steps; an episode stops early only on success
        assert ep["task_id"] == 0 and ep["trial"] in (0, 1)
        assert ep["steps"] == STEPS or (ep["success"] and ep["steps"] < STEPS), ep
        assert ep["requests"] == math.ceil(ep["steps"] / K), ep
        assert ep["injected"] == ep["requests"], ep  # every planned chunk kept the demo's intent
    assert sorted(ep["trial"] for ep in res["episode_log"]) == [0, 1]
    assert res["checkpoint"]["step"] == 5 and res["checkpoint"]["path"] == str(checkpoint)
    assert res["config"] | {"tasks": [0], "trials": TRIALS, "max_steps": STEPS, "replan_every": K} == res["config"]
    assert res["config"]["inject"] and (out / "inject_tokens.npz").exists()
    assert res["server"]["layout"] == "libero" and res["server"]["n_action_steps"] == K
    assert res["environment"]["mujoco"] == "2.3.7" and res["environment"]["robosuite"] == "1.4.0"
    t = res["timing"]
    assert t["policy_steps"] == sum(ep["steps"] for ep in res["episode_log"])
    for key in ("wall_s", "serve_and_compile_s", "env_create_s", "reset_s", "step_ms", "env_step_ms", "request_ms"):
        assert t[key] > 0, key
    (video,) = res["videos"]
    assert pathlib.Path(video).stat().st_size > 1000 and pathlib.Path(video).parent == out / "videos"
    assert (out / "success.png").stat().st_size > 1000
    print(
        f"\nLIBERO through the server: env create {t['env_create_s']:.1f} s, reset {t['reset_s']:.1f} s, "
        f"policy step {t['step_ms']:.0f} ms (env.step {t['env_step_ms']:.0f} ms, request {t['request_ms']:.0f} ms), "
        f"wall {t['wall_s']:.0f} s"
    )


# ------------------------------------------------------------------ the goal check, by hand
def test_a_goal_state_set_by_hand_is_success_and_the_init_state_is_not(worker):
    g = worker["goal"]
    assert g["goal"] == ["on", "akita_black_bowl_1", "plate_1"]
    assert g["before"]["success"] is False and g["before"]["steps"] == 5
    assert g["after"]["success"] is True and g["after"]["steps"] == 1
    assert g["check_success_after"] is True
    assert worker["init_states"] == [libero.INIT_STATES, 92]  # 50 fixed init states of the flattened sim state


# ------------------------------------------------------------------ intent injection
def test_the_client_sends_the_demos_intent_at_every_step(worker):
    inj = worker["injection"]
    assert inj["file"] == {k: v.tolist() for k, v in INTENTS.items()}  # the main side's file, read by the client
    assert inj["sent"] == [INTENTS[TASK0][min(t, 2)].tolist() for t in range(5)]  # step t's, held at the last
    assert inj["episode"]["requests"] == inj["episode"]["injected"] == 5
    assert "no demonstration of 'stack the towers of hanoi' in" in inj["missing"] and "2 instructions" in inj["missing"]


def test_demo_intents_are_the_injectors_tokens_of_each_instructions_demo(checkpoint):
    """On the LIBERO fixture (6 demos, one per instruction): the s1 tokens of each demo per start step, from its raw
    actions read by TFDS itself."""
    import tensorflow_datasets as tfds

    from mint_jax.policy.api import Policy
    from mint_jax.policy.injection import IntentInjector

    policy = Policy.load(checkpoint)
    path = rlds_path("libero_spatial_no_noops")
    got = libero.demo_intents(policy, str(path))
    want = {}
    for ep in tfds.as_numpy(tfds.builder_from_directory(str(path / "1.0.0")).as_dataset(split="train")):
        steps = list(ep["steps"])
        key = libero.instruction_key(steps[0]["language_instruction"].decode())
        actions = np.stack([s["action"] for s in steps]).astype(np.float32)  # LIBERO's raw: gripper -1 open
        want[key] = np.asarray(IntentInjector.from_demo(policy, actions).tokens[0])
    assert sorted(got) == sorted(want) and len(got) == 6 and TASK0 in got
    for k in want:
        np.testing.assert_array_equal(got[k], want[k], err_msg=k)
        assert got[k].shape == (len(want[k]), policy.cfg.scales[0]) and got[k].dtype == np.int32
    with pytest.raises(ConfigError, match="no instruction has a demonstration number 1 .* of one instruction: 1"):
        libero.demo_intents(policy, str(path), episode=1)


def test_inject_episode_needs_inject_demos():
    with pytest.raises(ConfigError, match="--inject-episode needs --inject-demos"):
        libero.LiberoConfig(suite="libero_10", inject_episode=2)


# ------------------------------------------------------------------ conversions
def test_conversions_match_independent_implementations(worker):
    c = worker["conversions"]
    assert c["max_diff_robosuite"] < 1e-12  # the training data's own formula
    assert c["max_diff_rotation_matrix"] < 1e-9  # the same rotation as scipy's from the quaternion
    assert c["max_diff_scipy_rotvec_w_nonneg"] < 1e-9  # and scipy's rotation vector where angle <= pi
    identity, minus_identity, x180, y90, tiny = c["special"]
    assert identity == minus_identity == tiny == [0.0, 0.0, 0.0]
    np.testing.assert_allclose(x180, [math.pi, 0, 0], atol=1e-12)
    np.testing.assert_allclose(y90, [0, math.pi / 2, 0], atol=1e-6)
    assert c["rotate_180_is_rot90_twice"] and c["rotate_180_contiguous"]
    s = worker["state"]
    assert s["state_shape"] == [libero.STATE_DIM]
    # against the simulator's data (the observation is sampled a physics substep apart: ~1e-5)
    assert s["max_diff_eef_pos"] < 1e-4 and s["max_diff_eef_rotation"] < 1e-3 and s["max_diff_gripper_qpos"] < 1e-4


def test_gripper_sign_agrees_with_the_simulator_and_the_server(worker):
    g = worker["gripper"]
    assert g["gap_closed"] < g["gap_start"] - 0.03  # +1 (= -GRIPPER_OPEN) closes the fingers
    assert g["gap_opened"] > g["gap_closed"] + 0.03  # GRIPPER_OPEN opens them
    adapter = LiberoAdapter(ObservationSpec(("primary", "wrist"), (64, 64), 8, True, True))
    canonical = np.zeros((2, 7), np.float32)
    canonical[:, -1] = [LIBERO.gripper.open, LIBERO.gripper.closed]  # raw LIBERO values -> canonical below
    canonical[:, -1] = LIBERO.gripper.to_canonical(canonical[:, -1])
    opened, closed = adapter.actions_out(canonical)[:, -1]
    assert opened == g["gripper_open_action"] == -1.0 and closed == 1.0


# ------------------------------------------------------------------ bad requests: one line, no simulation
def _client_constant(name: str):
    tree = ast.parse(libero.CLIENT.read_text())
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", None) == name for t in node.targets):
            return ast.literal_eval(node.value)
    raise AssertionError(f"{name} not in {libero.CLIENT}")


def test_client_and_main_side_agree_on_the_suites():
    assert _client_constant("MAX_STEPS") == {s: steps for s, (_, steps) in libero.SUITES.items()}
    assert {s: steps for s, (_, steps) in libero.SUITES.items()} == {
        "libero_spatial": 220, "libero_object": 280, "libero_goal": 300, "libero_10": 520, "libero_90": 400,
    }  # fmt: skip
    assert _client_constant("WAIT_STEPS") == 10 and _client_constant("GRIPPER_OPEN") == -1.0


@pytest.fixture
def no_simulation(monkeypatch):
    """Any client started fails the test; the libero venv "exists" (this Python)."""
    monkeypatch.setenv("MINT_LIBERO_PYTHON", sys.executable)

    def refuse(*a, **k):
        raise AssertionError("a simulation started")

    monkeypatch.setattr(remote, "run_client", refuse)


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--suite", "libero_100"], "unknown LIBERO suite 'libero_100' (known: libero_spatial,"),
        (["--suite", "libero_goal", "--task", "3", "10"], "task(s) [10] not in libero_goal, which has tasks 0..9"),
        (["--suite", "libero_10", "--trials", "51"], "--trials 51 must be in 1..50"),
        (["--suite", "libero_10", "--checkpoint", "/nonexistent/ckpt"], "/nonexistent/ckpt: no such checkpoint"),
    ],
)
def test_bad_requests_are_one_line_before_any_simulation(argv, message, no_simulation, tmp_path, capsys):
    base = ["eval", "libero", "--checkpoint", str(tmp_path / "missing"), "--out", str(tmp_path / "o")]
    assert main(base + argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("mint: error: ") and message in err and err.count("\n") == 1, err


def test_a_missing_libero_environment_names_the_make_target(monkeypatch, tmp_path, capsys):
    monkeypatch.setenv("MINT_LIBERO_PYTHON", str(tmp_path / "no-python"))
    argv = ["eval", "libero", "--checkpoint", str(tmp_path), "--suite", "libero_10", "--out", str(tmp_path / "o")]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "no libero environment" in err and "make libero-env" in err and err.count("\n") == 1, err


def _stub(action_dim=7, cameras=("primary", "wrist"), state_dim=8, stats_dim=8):
    """What check_policy reads of a Policy: the SDAT action dim, the context, the statistics' state length."""
    ctx = types.SimpleNamespace(cameras=cameras, vision="small", image_size=(64, 64), state_dim=state_dim, text="bytes")
    return types.SimpleNamespace(
        sdat_cfg=types.SimpleNamespace(action_dim=action_dim),
        cfg=types.SimpleNamespace(context=ctx),
        normalizer=types.SimpleNamespace(state_dim=stats_dim),
    )


@pytest.mark.parametrize(
    "stub, message",
    [
        (_stub(action_dim=4), "the checkpoint's actions have 4 dimensions; LIBERO takes 7"),
        (_stub(cameras=("primary", "left")), "the checkpoint also reads ['left']"),
        (_stub(state_dim=39, stats_dim=39), "the checkpoint's state has 39 dimensions; LIBERO sends 8"),
    ],
)
def test_checkpoints_that_do_not_fit_libero_are_refused(stub, message):
    with pytest.raises(ConfigError) as e:
        libero.check_policy(stub)
    assert message in str(e.value) and "\n" not in str(e.value)
    libero.check_policy(_stub())  # the dummy's layout fits
    libero.check_policy(_stub(state_dim=0, stats_dim=0, cameras=("primary",)))  # no state, one camera


def test_a_real_checkpoint_with_other_cameras_is_refused_by_the_cli(no_simulation, tmp_path, capsys):
    import dataclasses

    from mint_jax.configs.policy import get_preset as policy_preset
    from mint_jax.configs.tokenizer import get_preset as tokenizer_preset
    from tests.checkpoints import policy_checkpoint

    pcfg = policy_preset("mint30m_dummy").policy
    pcfg = dataclasses.replace(pcfg, context=dataclasses.replace(pcfg.context, cameras=("primary", "left")))
    wd = policy_checkpoint(tmp_path / "run", pcfg, tokenizer_preset("sdat_dummy").sdat, state_dim=8)
    argv = ["eval", "libero", "--checkpoint", str(wd), "--suite", "libero_10", "--out", str(tmp_path / "o")]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "the checkpoint also reads ['left']" in err and err.count("\n") == 1, err
    assert not (tmp_path / "o").exists()
