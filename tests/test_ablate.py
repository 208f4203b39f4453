"""`mint ablate` (quickstart/ablate.py): every study's variants are valid configurations of the quickstart's presets
(tokenizer and policy fit each other), the study loop (variants x seeds, evaluation-only variants on the first
variant's policy, study.json after each run), the pooled intervals and verdicts, the report and its plot. The real
pipeline's extra evaluations (what the evaluation-only variants run) are tested in tests/test_quickstart.py."""

import json

import pytest

from mint_jax.configs.policy import get_preset as policy_preset
from mint_jax.configs.tokenizer import get_preset as tokenizer_preset
from mint_jax.errors import ConfigError
from mint_jax.eval.report import wilson
from mint_jax.overrides import apply_strings
from mint_jax.policy.frozen_tokenizer import check_tokenizer
from mint_jax.quickstart import ablate


@pytest.mark.parametrize("name", sorted(ablate.STUDIES))
def test_every_variant_is_a_configuration_whose_tokenizer_fits_its_policy(name):
    study = ablate.get_study(name)
    seen = set()
    for v in study.variants:
        tcfg = apply_strings(tokenizer_preset("sdat_sim"), v.tokenizer)
        pcfg = apply_strings(policy_preset("mint30m_sim"), v.policy)
        check_tokenizer(pcfg.policy, tcfg.sdat, horizon=pcfg.data.horizon)
        assert tcfg.data.horizon == tcfg.sdat.horizon == pcfg.data.horizon
        seen.add((tcfg.to_dict().__repr__(), pcfg.to_dict().__repr__(), repr(v.evaluation)))
        if v.evaluation is not None:
            from mint_jax.eval.mjx import EvalConfig

            EvalConfig(tasks=("lift",), **v.evaluation)  # a valid evaluation setting
    assert len(seen) == len(study.variants)  # no two variants are the same run
    with pytest.raises(ConfigError, match="unknown study 'tsne'"):
        ablate.get_study("tsne")


def _fake_runner(success: dict, calls: list):
    """`pipeline.run`'s signature and returned records, with the success of each (variant's sets or evaluation)."""

    def run(where, *, params, dummy, seed, progress, tokenizer_set, policy_set, evaluations):
        calls.append((str(where), seed, tokenizer_set, policy_set, sorted(evaluations or {})))
        key = where.parent.name
        out = {"average_success": success[key][seed], "policy_checkpoint_step": 20}
        recs = {"evaluation": {"outputs": out, "seconds": 60.0}}
        for name in evaluations or {}:
            out = {"average_success": success[name][seed], "policy_checkpoint_step": 20}
            recs[f"evaluation_{name}"] = {"outputs": out, "seconds": 10.0}
        return {"params": {"episodes_per_task": 24}, "tasks": ["lift", "place", "push", "stack"], "records": recs}

    return run


def test_the_study_loop_pools_seeds_and_judges_against_the_papers_choice(tmp_path):
    study = ablate.get_study("ensemble")
    success = {
        "intent": [0.90, 0.875],  # 96 episodes per seed
        "temporal": [0.40, 0.50],  # far below: holds
        "action": [0.875, 0.90],  # the same: not distinguishable
        "none": [1.0, 1.0],  # above: does not hold
    }
    calls = []
    s = ablate.run_study(study, tmp_path, seeds=2, runner=_fake_runner(success, calls), progress=False)
    # one training per seed, the three evaluation-only variants on its policy
    assert [c[1] for c in calls] == [0, 1] and all(c[4] == ["action", "none", "temporal"] for c in calls)
    assert calls[0][0] == str(tmp_path / "ensemble" / "intent" / "seed0")
    row = s["variants"]["intent"]["pooled"]
    assert (row["successes"], row["episodes"]) == (round(0.9 * 96) + round(0.875 * 96), 192)
    assert row["ci95"] == list(wilson(row["successes"], 192))
    assert s["verdicts"] == {
        "temporal": "holds",
        "action": "not distinguishable at this sample size",
        "none": "does not hold",
    }
    assert json.loads((tmp_path / "ensemble" / "study.json").read_text()) == s
    assert s["stage_seconds"] == 2 * (60 + 3 * 10)  # each seed's run once, with its three extra evaluations
    report = (tmp_path / "ensemble" / "report.md").read_text()
    assert "stages took 3.0 min in all" in report
    assert "| `intent` | 93.2 | 90.0, 87.5 |" in report and "does not hold" in report and "success.png" in report
    assert (tmp_path / "ensemble" / "success.png").stat().st_size > 1000


def test_trained_variants_run_each_with_their_own_sets(tmp_path):
    study = ablate.get_study("scales")
    success = {v.name: [0.5] for v in study.variants}
    calls = []
    s = ablate.run_study(study, tmp_path, seeds=1, runner=_fake_runner(success, calls), progress=False)
    assert [c[2] for c in calls] == [v.tokenizer for v in study.variants]
    assert [c[3] for c in calls] == [v.policy for v in study.variants] and all(c[4] == [] for c in calls)
    assert set(s["verdicts"].values()) == {"not distinguishable at this sample size"}
    assert "(1) 42.8" in (tmp_path / "scales" / "report.md").read_text()  # what it cannot run, said
    with pytest.raises(ConfigError, match="--seeds must be >= 1"):
        ablate.run_study(study, tmp_path, seeds=0, runner=_fake_runner(success, []))


def test_the_fake_runner_has_the_pipelines_signature():
    """The loop calls `pipeline.run` (the real pipeline with `evaluations=` runs in tests/test_quickstart.py's end to
    end test): the keywords the loop passes are the ones it takes."""
    import inspect

    from mint_jax.quickstart import pipeline

    taken = list(inspect.signature(pipeline.run).parameters)[1:]  # after the output folder
    passed = list(inspect.signature(_fake_runner({}, [])).parameters)[1:]
    assert set(passed) <= set(taken), set(passed) - set(taken)


def _finished_run(where, seed: int, tokenizer_set=(), policy_set=()):
    """A run folder whose records say what `pipeline.run(where, seed=seed, ...)` with these sets trained (no files)."""
    from mint_jax.quickstart import pipeline
    from mint_jax.quickstart import stages as st
    from mint_jax.sim import tasks as sim_tasks

    p = pipeline.resolve_params()
    tcfg, pcfg = pipeline.configs(where, p, dummy=False, seed=seed, tokenizer_set=tokenizer_set, policy_set=policy_set)
    demos = {"tasks": list(sim_tasks.DEFAULT_SUITE), "episodes": p["episodes"], "demo_noise": p["demo_noise"]}
    inputs = {
        "demos": {**demos, "seed": seed, "physics": "mujoco"},
        "tokenizer": {"config": tcfg.to_dict()},
        "policy": {"config": pcfg.to_dict()},
        "evaluation": {"seed": seed + 1},
    }
    (where / "stages").mkdir(parents=True)
    (where / "sdat").mkdir()
    (where / "sdat" / "weights.bin").write_bytes(b"\1" * 4)
    for name, inp in inputs.items():
        rec = {"stage": name, "inputs": st.portable(inp, where), "complete": True, "outputs": {}, "id": name}
        st.record_path(where / "stages", name).write_text(json.dumps(rec))


def test_a_variant_that_restates_the_defaults_is_a_copy_of_the_run_made_so(tmp_path):
    """`horizon`'s h8 and `objective`'s scalewise_time set what the presets already say: they start as copies of the
    scales study's default run of the same seed (its records and folders), not as trainings of their own; a variant
    that differs (h16, L1), another seed or a folder with records of its own finds none."""
    from mint_jax.quickstart import stages as st

    default = tmp_path / "scales" / "s1_2_4" / "seed0"
    _finished_run(default, 0, *ablate._scales("1,2,4"))
    horizon, objective = ablate.get_study("horizon"), ablate.get_study("objective")
    h = {v.name: v for v in horizon.variants}
    o = {v.name: v for v in objective.variants}
    where = tmp_path / "horizon" / "h8" / "seed0"
    assert ablate.same_run(tmp_path, where, h["h8"], 0) == default
    assert ablate.same_run(tmp_path, tmp_path / "objective" / "t" / "seed0", o["scalewise_time"], 0) == default
    assert ablate.same_run(tmp_path, where, h["h16"], 0) is None
    assert ablate.same_run(tmp_path, where, o["scalewise_l1"], 0) is None
    assert ablate.same_run(tmp_path, tmp_path / "horizon" / "h8" / "seed1", h["h8"], 1) is None
    st.seed_run(default, where, ablate.MAIN_STAGES, ablate.MAIN_DIRS)
    assert (where / "sdat" / "weights.bin").read_bytes() == b"\1" * 4
    assert sorted(p.name for p in (where / "stages").iterdir()) == sorted(
        f"{n}.json" for n in ("demos", "tokenizer", "policy", "evaluation")
    )
    assert ablate.same_run(tmp_path, where, h["h8"], 0) is None  # it has records of its own now

    calls = []  # the loop copies before it runs the pipeline there (whose own checks then skip the stages)
    success = {v.name: [0.5] for v in horizon.variants}
    ablate.run_study(horizon, tmp_path / "copy", seeds=1, runner=_fake_runner(success, calls), progress=False)
    assert not (tmp_path / "copy" / "horizon" / "h8" / "seed0" / "stages").exists()  # nothing finished there
    _finished_run(tmp_path / "copy" / "scales" / "s1_2_4" / "seed0", 0, *ablate._scales("1,2,4"))
    ablate.run_study(horizon, tmp_path / "copy", seeds=1, runner=_fake_runner(success, calls), progress=False)
    assert (tmp_path / "copy" / "horizon" / "h8" / "seed0" / "sdat" / "weights.bin").exists()
    assert not (tmp_path / "copy" / "horizon" / "h16" / "seed0" / "stages").exists()


def test_variants_runs_a_subset_with_the_papers_choice(tmp_path):
    """`--variants`: only the named variants train (the first trains anyway where an evaluation-only one needs its
    policy); the others are 'not run' in the report; unknown names and a subset without the paper's choice are
    errors naming them."""
    objective = ablate.get_study("objective")
    success = {v.name: [0.5] for v in objective.variants}
    calls = []
    only = ("scalewise_l1", "terminal_time")
    s = ablate.run_study(
        objective, tmp_path, seeds=1, runner=_fake_runner(success, calls), progress=False, variants=only
    )
    assert [c[0].split("/")[-2] for c in calls] == list(only)
    assert set(s["verdicts"]) == {"terminal_time"}
    assert "| `scalewise_band` | - | not run |" in (tmp_path / "objective" / "report.md").read_text()
    ensemble = ablate.get_study("ensemble")
    success = {v.name: [0.5] for v in ensemble.variants}
    calls = []
    s = ablate.run_study(
        ensemble, tmp_path, seeds=1, runner=_fake_runner(success, calls), progress=False, variants=("intent", "none")
    )
    assert [c[4] for c in calls] == [["none"]] and set(s["verdicts"]) == {"none"}
    with pytest.raises(ConfigError, match="h64 not in study horizon"):
        ablate.run_study(ablate.get_study("horizon"), tmp_path, runner=_fake_runner({}, []), variants=("h16", "h64"))
    with pytest.raises(ConfigError, match="must include 'h16'"):
        ablate.run_study(ablate.get_study("horizon"), tmp_path, runner=_fake_runner({}, []), variants=("h8", "h32"))
