"""Suite-wide pytest hooks.

Two tiers: `make test` runs `-m "not slow"` (the fast tier, every module, <= 10 min on 2 cores); `make test-all`
(CI) runs everything. `SLOW` below is the slow tier, with each test's measured time; every test has a time
limit (pyproject's pytest-timeout `timeout`, the slow ones 6x their time, at least 15 min). Under
`MINT_REQUIRE_FIXTURES=1` (CI) any skip is a failure (the hooks at the end).

Both run on two pytest-xdist workers, one file per unit (`--dist loadfile`); with `--no-loadscope-reorder`
files are handed out in collection order (xdist otherwise puts the files with the most tests first), so the
files with slow tests go first and the short ones fill in around them. `SOLO` tests (marked `solo`: several
compiling processes at once, or one after another for minutes) run after the rest in `make test-all`, one at a time
with the machine to themselves: beside the other worker, on two cores, they took 1.7-5.7x their own time and more
CPU time too (2026-12-24), where the rest of the suite is a pair of single processes.

Much of the suite's time is XLA compiling the same programs again in separate processes: a run killed
and resumed, 1 process against 2, a second quickstart. One JAX persistent compilation cache per pytest
run (a fresh temporary folder, removed at the end; shared by the xdist workers and every subprocess
through the environment) lets each of those compile once. `MINT_TEST_COMPILE_CACHE=0` turns it off;
a folder given there is used (and kept) instead.
"""

import os
import shutil
import sys
import tempfile

import pytest

from mint_jax.sim.flags import jaxlib_knows_fusion_emitters_flag as _flag_known  # imports no jax

# The slow tier: `make test-all` (CI) runs it, `make test` does not. Only tests that cannot be made cheap: whole
# runs end to end (a trainer through the CLI, its module fixture's run included), several processes, minutes of
# MJX or full-size compilation. Seconds: the first two measured in `make test-all` on a fresh clone (2-core AMD
# EPYC, beside the other xdist worker, 2026-12-22), the next eight on the CI machine (2026-12-21, before the
# fast-compile flag below), the rest in `make test` on 2026-12-22 beside other work (load ~6, so high). Each gets a
# time limit of 6x that (at least 15 min: in a fresh-clone test-all on 2026-12-24, beside the other worker, they
# ran 1.7-5.7x slower than these), and the files holding them run first so the short ones fill in.
# What stays in the fast tier of the same modules: the trainers' steps, optimizers, presets and resume checks
# in process (test_mint4b, test_tokenizer_train, test_load_errors), the step loop and its signal hook
# (test_train_resilience), the layouts and rules of sharding (test_sharding, test_fsdp_layout), MJX's tasks,
# controller and success checks (test_sim).
SLOW = {
    "test_quickstart.py::test_quickstart_dummy_end_to_end": 502,  # 4 quickstart runs (2 interrupted) + 3 evals (+ one
    # extra evaluation stage since 2026-12-24, 162 s alone)
    "test_quickstart.py::test_quickstart_without_the_recovery_round": 74,  # one dummy quickstart (2026-12-25, alone)
    # two dummy pipelines, the held-out demos, a fine-tuning, 5 evaluations, then all skipped (2026-12-25, beside a
    # quickstart-sized run; 515 s in a fresh clone's test-all beside a study)
    "test_oneshot.py::test_oneshot_dummy_end_to_end": 267,
    "test_multihost_train.py::test_mint4b_dummy_fsdp_two_processes_match_one_through_preemption": 492,
    "test_multihost_train.py::test_sdat_dummy_two_processes_match_one": 300,
    "test_exact_resume.py::test_sdat_dummy_killed_and_resumed_is_bit_exact": 135,
    "test_exact_resume.py::test_mint30m_dummy_killed_and_resumed_is_bit_exact": 120,
    "test_sim.py::test_warp_backend_matches_mujoco_c_and_runs_the_evaluator": 105,
    # the experts on MJX-JAX (compiling MJX's physics); their MuJoCo C variants ([c], seconds) stay in the fast tier
    "test_sim.py::test_experts_solve_every_task[jax]": 80,
    "test_sim.py::test_demos_round_trip_through_the_data_layer[jax]": 80,
    "test_policy_train.py::test_overfits_a_small_set": 144,
    "test_policy_train.py::test_mint4b_dummy_cli_from_openpi": 109,
    "test_policy_train.py::test_cli_run_and_resume": 71,  # its module fixture trains mint30m_dummy via the CLI
    "test_policy_train.py::test_inference_api": 10,
    "test_policy_train.py::test_intent_injection": 10,
    "test_tokenizer_train.py::test_workdir_layout": 121,  # its module fixture trains sdat_dummy via the CLI
    "test_tokenizer_train.py::test_loss_falls": 5,
    "test_tokenizer_train.py::test_checkpoint_loads_and_partials_improve_with_scale": 20,
    "test_tokenizer_train.py::test_resume_continues": 30,
    "test_tokenizer_train.py::test_existing_workdir_needs_a_flag": 5,
    "test_tokenizer_train.py::test_paper_codebook_is_its_ema": 10,
    "test_mint4b_sharded.py::test_dummy_losses_on_2x4_mesh_equal_one_device": 111,
    "test_mint4b_sharded.py::test_full_size_train_step_compiles_sharded": 83,
    "test_sim.py::test_mjx_matches_mujoco_c": 96,
    "test_train_resilience.py::test_sigterm_checkpoints_and_resume_continues": 78,
    # the real LIBERO simulation in .venv-libero (2-core EPYC beside other work, load 3-5, 2026-12-23): one task,
    # 2 trials of 30 steps through the server (0.8-1.3 s per rendered env step; 140-206 s + 16 s for the checkpoint);
    # the worker's env checks (one env, 58-74 s, in the first test's setup)
    "test_libero.py::test_cli_runs_two_trials_of_one_task_through_the_server": 206,
    "test_libero.py::test_a_goal_state_set_by_hand_is_success_and_the_init_state_is_not": 74,  # the worker's run
    "test_libero.py::test_conversions_match_independent_implementations": 1,
    "test_libero.py::test_gripper_sign_agrees_with_the_simulator_and_the_server": 1,
    # one served episode of a random-weight checkpoint with the demos' statistics (most of it the server's compile;
    # the whole file 74 s beside a test-all run, 2026-12-24)
    "test_metaworld.py::test_an_episode_through_the_server": 60,
    "test_libero.py::test_the_client_sends_the_demos_intent_at_every_step": 74,  # the worker's run (above)
    # LIBERO in MJX against the reference (2-core EPYC beside two ablation studies, 2026-12-25): the bundle's export
    # in .venv-libero (~70 s, the first test's setup) and 30 env steps of two Warp envs (~66 s with the compile)
    "test_libero_mjx.py::test_the_controller_commands_what_robosuite_commanded": 50,
    "test_libero_mjx.py::test_the_warp_env_follows_the_reference_step_for_step": 66,
    "test_libero_mjx.py::test_a_portable_bundle_has_the_same_physics_without_the_asset_paths": 10,
    "test_libero_mjx.py::test_the_goal_check_agrees_with_the_benchmarks_own[libero_spatial-0-names0-verdicts0]": 30,
    "test_libero_mjx.py::test_the_goal_check_agrees_with_the_benchmarks_own[libero_object-0-names1-verdicts1]": 60,
    "test_libero_mjx.py::test_the_goal_check_agrees_with_the_benchmarks_own[libero_goal-0-names2-verdicts2]": 60,
    "test_libero_mjx.py::test_the_goal_check_agrees_with_the_benchmarks_own[libero_goal-7-names3-verdicts3]": 60,
    # Variants of a compile-bound check (one new program each); the first stays in the fast tier, these run in
    # test-all. CPU seconds in a `make test` beside other work (load 4-6), 2026-12-24:
    "test_mint4b.py::test_train_steps_reduce_loss": 104,  # its compile (test-all trains MINT-4B thrice more)
    "test_mint4b.py::test_cached_decode_equals_joint_pass[True]": 26,  # [False] stays
    "test_mint4b.py::test_inference_variants_decode_the_same[unrolled]": 16,  # [xla_attention] stays
    "test_policy_model.py::test_cached_decode_equals_full_pass[adaln]": 35,  # [film] stays
    "test_policy_model.py::test_cached_decode_equals_full_pass[none_learned_zero]": 20,
    "test_policy_model.py::test_cached_decode_equals_full_pass[state_only]": 17,
    "test_policy_model.py::test_unrolled_layers_compute_the_same": 37,  # test_mint4b's [unrolled] in test-all too
    "test_multihost.py::test_two_hosts_disjoint_complete[bridge_dataset-train[:5]-element]": 37,  # [libero...] stays
}

# Run alone, after the rest (`make test-all`: `-m "not solo"` on two workers, then `-m solo` on one).
SOLO = {
    "test_quickstart.py::test_quickstart_dummy_end_to_end",
    "test_multihost_train.py::test_mint4b_dummy_fsdp_two_processes_match_one_through_preemption",
    "test_multihost_train.py::test_sdat_dummy_two_processes_match_one",
}

_CACHE_ENV = "JAX_COMPILATION_CACHE_DIR"
_made_cache = None


# The suite compiles far more than it runs, so every process of it (subprocesses: `tests.fixtures.xla_flags`) gets
# XLA:CPU flags that halve compilation: LLVM's optimisation level 0 (tests/test_policy_model.py's cached-decode
# tests: 91 -> 42 CPU-s) and XLA:CPU's older fusion emitters instead of its MLIR ones (`sdat_family`'s forward
# 4.4 -> 2.2 CPU-s to compile; the MINT-4B train step and the four cached-decode tests 244 -> 153 CPU-s;
# 2026-12-24; the second flag only where jaxlib knows it, < 0.11: `mint_jax/sim/flags.py`). `MINT_TEST_XLA_OPT=1`
# keeps XLA's defaults.
FAST_COMPILE_FLAGS = ("--xla_backend_optimization_level=0", *(("--xla_cpu_use_fusion_emitters=false",) * _flag_known()))


def pytest_configure(config):
    """Before xdist starts its workers (they inherit os.environ) and before the tests import jax."""
    global _made_cache
    if hasattr(config, "workerinput"):  # an xdist worker: the controller has set the environment
        return
    flags = os.environ.get("XLA_FLAGS", "")
    if os.environ.get("MINT_TEST_XLA_OPT") != "1":
        extra = [f for f in FAST_COMPILE_FLAGS if f.split("=")[0] not in flags]
        os.environ["XLA_FLAGS"] = " ".join([flags, *extra]).strip()
    want = os.environ.get("MINT_TEST_COMPILE_CACHE", "")
    if want == "0" or _CACHE_ENV in os.environ:
        return
    if want:
        os.makedirs(want, exist_ok=True)
        path = want
    else:
        path = _made_cache = tempfile.mkdtemp(prefix="mint-test-xla-")
    os.environ[_CACHE_ENV] = path
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")  # the suite's programs are small
    if "jax" in sys.modules:  # imported by a plugin before the environment was set
        import jax

        jax.config.update("jax_compilation_cache_dir", path)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)


def pytest_unconfigure(config):
    if _made_cache is not None:
        shutil.rmtree(_made_cache, ignore_errors=True)


def _check_listed_tests_exist(items) -> None:
    """A name in SLOW / SOLO whose file was collected must match a test of it (a renamed test or variant would
    otherwise silently return to the fast tier)."""
    files = {item.path.name for item in items}
    names = {f"{item.path.name}::{n}" for item in items for n in (item.name, item.originalname)}
    stale = sorted(k for k in (*SLOW, *SOLO) if k.split("::")[0] in files and k not in names)
    if stale:
        raise pytest.UsageError(f"tests/conftest.py names tests that do not exist: {stale}")


def _slow_seconds(item) -> int | None:
    for key in (f"{item.path.name}::{item.name}", f"{item.path.name}::{item.originalname}"):  # one variant, or all
        if key in SLOW:
            return SLOW[key]
    return 300 if item.get_closest_marker("slow") else None  # marked in its file


def pytest_collection_modifyitems(config, items):
    if not any("::" in a for a in config.args):  # whole files collected (no single test named)
        _check_listed_tests_exist(items)
    file_seconds: dict[str, int] = {}
    for item in items:
        if f"{item.path.name}::{item.originalname}" in SOLO:
            item.add_marker(pytest.mark.solo)
        secs = _slow_seconds(item)
        if secs is not None:
            item.add_marker(pytest.mark.slow)
            if not item.get_closest_marker("timeout"):
                item.add_marker(pytest.mark.timeout(max(900, 6 * secs)))
            file_seconds[item.path.name] = file_seconds.get(item.path.name, 0) + secs
    # the files with the most slow seconds first (`--dist loadfile --no-loadscope-reorder` keeps this order)
    rank = {name: i for i, name in enumerate(sorted(file_seconds, key=lambda f: -file_seconds[f]))}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: file order kept otherwise


def _required() -> bool:
    return os.environ.get("MINT_REQUIRE_FIXTURES") == "1"


def _as_failure(rep):
    reason = rep.longrepr[2] if isinstance(rep.longrepr, tuple) else str(rep.longrepr)
    rep.outcome = "failed"
    rep.longrepr = f"skipped under MINT_REQUIRE_FIXTURES=1, where every test must run: {reason}"


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item, call):
    """Under MINT_REQUIRE_FIXTURES=1 (CI) a skip of any kind (a missing fixture, `importorskip`, a skip mark)
    is a failure, so a CI run cannot pass by skipping."""
    rep = yield
    if _required() and rep.skipped and not hasattr(rep, "wasxfail"):
        _as_failure(rep)
    return rep


@pytest.hookimpl(wrapper=True)
def pytest_make_collect_report(collector):
    """The same for a whole module skipped at import (a module-level `importorskip`)."""
    rep = yield
    if _required() and rep.skipped:
        _as_failure(rep)
    return rep
