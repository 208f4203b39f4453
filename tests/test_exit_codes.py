"""Exit codes of `mint` (the table in `mint_jax/errors.py`), each reached through `mint_jax.cli.main` in
this process: 0 success and a closed pipe; an unexpected exception propagates (Python exits 1 with its
traceback); 2 every `MintError` subclass in the package and argparse's usage errors, as one `mint: error:`
line; 130 Ctrl-C. What Ctrl-C keeps: the step loop checkpoints the last finished step (fast, a counter
state), and a real SIGINT during `mint train tokenizer` (slow tier: one compile) exits 130 with a
checkpoint that `--resume` continues, and that `--resume` with a changed tokenizer config refuses."""

import ast
import contextlib
import importlib
import io
import json
import os
import pathlib
import signal
import sys

import pytest

import mint_jax
from mint_jax import cli
from mint_jax.cli import main
from mint_jax.errors import EXIT_INPUT, EXIT_INTERRUPTED, EXIT_OK, EXIT_TERMINATED, DataError, MintError
from tests.fixtures import fixtures_root, rlds_path

PACKAGE = pathlib.Path(mint_jax.__file__).parent
STATS_ARGS = ["data", "stats", "--dataset", "/nowhere", "--out", "/nowhere/out.json"]


def _error_classes() -> list[type]:
    """Every MintError subclass of the package: the modules whose source defines a class deriving from a
    `...Error` are imported (found in the source, so a class a module adds or moves is covered without
    editing a list here), and their classes that derive from MintError collected."""
    found = []
    for f in sorted(PACKAGE.rglob("*.py")):
        tree = ast.parse(f.read_text())
        bases = [
            getattr(b, "id", getattr(b, "attr", ""))
            for n in ast.walk(tree)
            if isinstance(n, ast.ClassDef)
            for b in n.bases
        ]
        if not any(b.endswith("Error") for b in bases):
            continue
        mod = importlib.import_module(".".join(f.relative_to(PACKAGE.parent).with_suffix("").parts))
        found += [
            c
            for c in vars(mod).values()
            if isinstance(c, type) and issubclass(c, MintError) and c.__module__ == mod.__name__
        ]
    return found


def _raise(exc):
    def command(args):
        raise exc

    return command


ERROR_CLASSES = _error_classes()


def test_the_table_covers_the_classes():
    names = {c.__name__ for c in ERROR_CLASSES}
    # the three of errors.py and the modules' own (checkpoints, training, observations, conversions, ...)
    assert {
        "MintError",
        "DataError",
        "ConfigError",
        "CheckpointError",
        "TrainError",
        "PolicyCheckpointError",
        "ObservationError",
        "ConversionError",
    } <= names, names
    assert (EXIT_OK, EXIT_INPUT, EXIT_INTERRUPTED) == (0, 2, 130)
    doc = sys.modules["mint_jax.errors"].__doc__
    for code in ("0 ", "1 ", "2 ", "130 "):
        assert f"\n    {code}" in doc, code


@pytest.mark.parametrize("cls", ERROR_CLASSES, ids=lambda c: c.__name__)
def test_every_mint_error_exits_2_with_one_line(cls, monkeypatch, capsys):
    """2 for bad input; a class may declare the table's 143 instead (a SIGTERM turned into an error on the way
    out: `eval/remote.Terminated`), never another code."""
    msg = f"/data/x.json: key 'mean': {cls.__name__} raised"
    monkeypatch.setattr(cli, "cmd_data_stats", _raise(cls(msg)))
    monkeypatch.delenv("MINT_DEBUG", raising=False)
    assert cls.exit_code == (EXIT_TERMINATED if cls.__name__ == "Terminated" else EXIT_INPUT)
    assert main(STATS_ARGS) == cls.exit_code
    assert capsys.readouterr().err == f"mint: error: {msg}\n"


def test_mint_debug_reraises(monkeypatch):
    monkeypatch.setattr(cli, "cmd_data_stats", _raise(DataError("bad", path="/d")))
    monkeypatch.setenv("MINT_DEBUG", "1")
    with pytest.raises(DataError, match="/d: bad"):
        main(STATS_ARGS)


def test_a_bug_is_not_reported_as_bad_input(monkeypatch):
    """Anything but a MintError propagates: `mint` then exits 1 with the traceback (Python's own status)."""
    monkeypatch.setattr(cli, "cmd_data_stats", lambda args: {}["missing"])
    with pytest.raises(KeyError, match="missing"):
        main(STATS_ARGS)


def test_broken_pipe_exits_0(monkeypatch):
    monkeypatch.setattr(cli, "cmd_data_stats", _raise(BrokenPipeError()))
    err = io.StringIO()
    monkeypatch.setattr(sys, "stderr", err)
    assert main(STATS_ARGS) == EXIT_OK
    assert err.closed  # nothing more is written to the closed pipe


def test_keyboard_interrupt_exits_130(monkeypatch, capsys):
    monkeypatch.setattr(cli, "cmd_data_stats", _raise(KeyboardInterrupt()))
    assert main(STATS_ARGS) == EXIT_INTERRUPTED
    assert capsys.readouterr().err == "mint: interrupted\n"


@pytest.mark.parametrize(
    "argv,needle",
    [
        (["data", "stats", "--out", "o.json"], "the following arguments are required: --dataset"),
        (["data", "frobnicate"], "invalid choice: 'frobnicate'"),
        (
            ["train", "policy", "--config", "mint30m_dummy", "--workdir", "w", "--steps", "many"],
            "argument --steps: invalid int value: 'many'",
        ),
        (
            ["eval", "mjx", "--checkpoint", "c", "--out", "o", "--ensemble", "vote"],
            "argument --ensemble: invalid choice",
        ),
    ],
)
def test_usage_errors_exit_2(argv, needle, capsys, monkeypatch):
    monkeypatch.setenv("XLA_FLAGS", os.environ.get("XLA_FLAGS", ""))  # `mint eval` may add its MJX flag
    assert main(argv) == EXIT_INPUT
    assert needle in capsys.readouterr().err


def test_help_exits_0(capsys):
    assert main(["data", "inspect", "--help"]) == EXIT_OK
    assert "--dataset" in capsys.readouterr().out


def test_bad_keys_pair_exits_2(capsys):
    """`--keys action` (no '=PATH') is a ConfigError naming the pair: exit 2 (it was SystemExit(str): 1)."""
    libero = rlds_path("libero_10_no_noops")
    assert (
        main(
            [
                "data",
                "stats",
                "--dataset",
                str(libero),
                "--layout",
                "generic",
                "--keys",
                "action",
                "--out",
                "/nowhere/o.json",
            ]
        )
        == EXIT_INPUT
    )
    assert capsys.readouterr().err == (
        "mint: error: --keys expects NAME=PATH pairs (e.g. action=action), got 'action'\n"
    )


def test_data_error_from_a_real_command(tmp_path, capsys):
    out = tmp_path / "stats.json"
    assert main(["data", "stats", "--dataset", str(tmp_path / "missing"), "--out", str(out)]) == EXIT_INPUT
    err = capsys.readouterr().err
    assert err.startswith("mint: error: ") and str(tmp_path / "missing") in err and err.count("\n") == 1
    assert not out.exists()


def test_config_error_from_a_real_command(tmp_path, capsys):
    assert main(["train", "tokenizer", "--config", "sdat_dumy", "--workdir", str(tmp_path / "w")]) == EXIT_INPUT
    err = capsys.readouterr().err
    assert "'sdat_dumy'" in err and "sdat_dummy" in err and err.count("\n") == 1


# ------------------------------------------------------------------ Ctrl-C in the step loop (fast)
class _Log:
    """The logger's part in `run_loop`: SIGINT (Ctrl-C) arrives while step `at`'s metrics are logged."""

    def __init__(self, at=None):
        self.at = at

    def step(self, i, metrics, batch_size):
        if i == self.at:
            signal.raise_signal(signal.SIGINT)
        return {"total": float(metrics)}


def _loop(log, saves, *, batches=None, save=None):
    """`run_loop` over a counter state (10 steps, a checkpoint every 2) under Python's default SIGINT
    handler; `saves` gets (state, step, wait) of every checkpoint."""
    from mint_jax.train.common import run_loop

    def record(state, step, wait=False):
        saves.append((state, step, wait))
        return step

    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        run_loop(
            0,
            lambda st, b: (st + 1, b, 1),
            iter(range(100)) if batches is None else batches,
            start=0,
            steps=10,
            log=log,
            checkpoint_every=2,
            on_nonfinite="stop",
            save=save or record,
        )
    finally:
        signal.signal(signal.SIGINT, old)


def test_ctrl_c_checkpoints_the_last_finished_step():
    saves = []
    with pytest.raises(KeyboardInterrupt):
        _loop(_Log(at=3), saves)
    # the periodic save of step 2, then step 3's state (finished when the signal came), waited for
    assert saves == [(2, 2, False), (3, 3, True)]


def test_ctrl_c_saves_nothing_twice_or_unfinished(capsys):
    def batches(n):  # Ctrl-C while waiting for batch n + 1
        yield from range(n)
        raise KeyboardInterrupt

    saves = []
    with pytest.raises(KeyboardInterrupt):
        _loop(_Log(), saves, batches=batches(4))
    assert saves == [(2, 2, False), (4, 4, False)]  # step 4 was already checkpointed: not again
    saves.clear()
    with pytest.raises(KeyboardInterrupt):
        _loop(_Log(), saves, batches=batches(0))
    assert saves == []  # no step finished: nothing to keep

    def failing(st, step, wait=False):
        raise RuntimeError("donated buffer")

    with pytest.raises(KeyboardInterrupt):  # a save that fails does not hide the interrupt
        _loop(_Log(at=1), saves, save=failing)
    assert "could not save the interrupted state (RuntimeError: donated buffer)" in capsys.readouterr().out


# ------------------------------------------------------------------ Ctrl-C on a real training run (slow tier)
INTERRUPT_AT = 3


def _train(workdir, *extra) -> tuple[int, str]:
    rlds_path("libero_10_no_noops")
    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(out):
        rc = main(
            [
                "train",
                "tokenizer",
                "--config",
                "sdat_dummy",
                "--workdir",
                str(workdir),
                "--data-root",
                str(fixtures_root() / "rlds"),
                "--log-every",
                "1",
                "--checkpoint-every",
                "1000",
                "--eval-chunks",
                "0",
                "--no-progress",
                *extra,
            ]
        )
    return rc, out.getvalue()


def _steps(workdir) -> list[int]:
    return sorted(int(p.name) for p in (workdir / "checkpoints").iterdir() if p.name.isdigit())


@pytest.fixture(scope="module")
def interrupted(tmp_path_factory):
    """`mint train tokenizer --steps 10` that gets SIGINT (Ctrl-C) while the host logs step 3's metrics."""
    from mint_jax.train.logging import TrainLogger

    wd = tmp_path_factory.mktemp("ctrl_c") / "run"
    log_step = TrainLogger.step

    def step(self, i, *a, **kw):
        rec = log_step(self, i, *a, **kw)
        if i == INTERRUPT_AT:
            signal.raise_signal(signal.SIGINT)  # Python's handler raises KeyboardInterrupt right here
        return rec

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(TrainLogger, "step", step)
        old = signal.signal(signal.SIGINT, signal.default_int_handler)  # what an interactive `mint` has
        try:
            rc, out = _train(wd, "--steps", "10")
        finally:
            signal.signal(signal.SIGINT, old)
    return wd, rc, out


@pytest.mark.slow  # one sdat_dummy compile (~45 s CPU, 108 s beside other jobs), shared by 3 tests
def test_ctrl_c_exits_130_and_keeps_a_checkpoint(interrupted):
    from mint_jax.tokenizer.checkpoint import load_tokenizer

    wd, rc, out = interrupted
    assert rc == EXIT_INTERRUPTED, out[-2000:]
    assert f"mint: interrupted at step {INTERRUPT_AT}; saving a checkpoint" in out and "mint: interrupted\n" in out
    assert _steps(wd) == [INTERRUPT_AT]  # no periodic checkpoint before it (--checkpoint-every 1000)
    _, _, assets = load_tokenizer(wd)
    assert assets["source"]["step"] == INTERRUPT_AT
    assert (wd / "data_state" / str(INTERRUPT_AT)).is_dir()  # the data position went with it


@pytest.mark.slow  # one sdat_dummy compile (~45 s CPU, 108 s beside other jobs), shared by 3 tests
def test_resume_with_a_changed_config_is_refused(interrupted):
    wd, _, _ = interrupted
    before = (_steps(wd), (wd / "config.json").read_text())
    mode = json.loads(before[1])["sdat"]["codebook_mode"]
    other = {"paper": "reference", "reference": "paper"}[mode]
    rc, out = _train(wd, "--resume", "--steps", "12", "--codebook-mode", other)
    assert rc == EXIT_INPUT, out[-2000:]
    [line] = [x for x in out.splitlines() if x.startswith("mint: error:")]
    assert f"differs from the run in {wd.resolve()} in ['codebook_mode']" in line, line
    assert (_steps(wd), (wd / "config.json").read_text()) == before  # nothing trained or rewritten


@pytest.mark.slow  # one sdat_dummy compile (~45 s CPU, 108 s beside other jobs), shared by 3 tests
def test_resume_after_ctrl_c_continues(interrupted):
    wd, _, _ = interrupted
    rc, out = _train(wd, "--resume", "--steps", str(INTERRUPT_AT + 1))
    assert rc == EXIT_OK, out[-2000:]
    assert f"resuming {wd.resolve()} from step {INTERRUPT_AT}" in out
    steps = [json.loads(x)["step"] for x in (wd / "metrics.jsonl").read_text().splitlines()]
    assert steps == list(range(1, INTERRUPT_AT + 2))
    assert json.loads((wd / "config.json").read_text())["resumed_from_step"] == INTERRUPT_AT
