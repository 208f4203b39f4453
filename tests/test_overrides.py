"""`mint_jax/overrides.py` and `--set` / `--print-config` of `mint train` (in process, no training: the
trainer is replaced by a stub that records the config it is given)."""

import dataclasses
import json
from typing import Literal

import pytest

from mint_jax import cli
from mint_jax.commands import train as train_commands
from mint_jax.configs import policy as policy_presets
from mint_jax.configs import tokenizer as tokenizer_presets
from mint_jax.errors import ConfigError
from mint_jax.overrides import Override, apply, apply_strings, changed, describe, flatten, to_text

TOK = tokenizer_presets.get_preset("sdat_dummy")
POL = policy_presets.get_preset("mint30m_dummy")
M4B = policy_presets.get_preset("mint4b_dummy")


def _set(cfg, *assignments):
    return apply_strings(cfg, assignments)


# ------------------------------------------------------------------------------ types
@pytest.mark.parametrize("text, want", [("7", 7), ("10_000", 10000), (" 3 ", 3)])
def test_int(text, want):
    assert _set(TOK, f"steps={text}").steps == want


@pytest.mark.parametrize("text, want", [("1e-4", 1e-4), ("0.5", 0.5), ("2", 2.0)])
def test_float(text, want):
    lr = _set(TOK, f"optim.lr={text}").optim.lr
    assert lr == want and isinstance(lr, float)


@pytest.mark.parametrize(
    "text, want", [("true", True), ("False", False), ("yes", True), ("off", False), ("1", True), ("0", False)]
)
def test_bool(text, want):
    assert _set(TOK, f"data.shuffle={text}").data.shuffle is want


def test_str_is_taken_as_written():
    assert _set(TOK, "name=my run").name == "my run"
    assert _set(POL, "policy.dropout=0.1", "policy.conditioning=adaln").policy.conditioning == "adaln"
    # 'none' is a string where the field is a plain str (a choice of `freeze`, `vision`, ...)
    assert _set(M4B, "policy.freeze=none").policy.freeze == "none"
    # no evaluation of user text: it stays text, or is refused
    assert _set(TOK, "name=__import__('os').getcwd()").name == "__import__('os').getcwd()"
    with pytest.raises(ConfigError, match="steps expects int"):
        _set(TOK, "steps=__import__('os').getpid()")


def test_optional():
    assert _set(POL, "tokenizer=/ckpt/sdat").tokenizer == "/ckpt/sdat"
    assert _set(POL, "tokenizer=/ckpt/sdat", "tokenizer=none").tokenizer is None
    assert _set(TOK, "data.streams=2").data.streams == 2
    assert _set(TOK, "data.streams=2", "data.streams=null").data.streams is None
    with pytest.raises(ConfigError, match=r"data.state_dim expects int \| None, got 'eight'"):
        _set(TOK, "data.state_dim=eight")


@pytest.mark.parametrize("text", ["1,2,8", "[1,2,8]", "(1, 2, 8)", " [ 1 , 2 , 8 ] "])
def test_tuple_forms(text):
    cfg = _set(POL, f"policy.scales={text}")
    assert cfg.policy.scales == (1, 2, 8) and isinstance(cfg.policy.scales, tuple)


def test_tuples_single_empty_fixed_and_nested():
    assert _set(POL, "policy.scales=4").policy.scales == (4,)
    assert _set(POL, "policy.context.cameras=[primary]", "data.cameras=primary").policy.context.cameras == ("primary",)
    assert _set(TOK, "sdat.branch_weights=").sdat.branch_weights == ()
    assert _set(TOK, "sdat.branch_weights=[]").sdat.branch_weights == ()
    weights = _set(TOK, "sdat.branch_weights=1,2,0.5").sdat.branch_weights
    assert weights == (1.0, 2.0, 0.5) and all(isinstance(w, float) for w in weights)
    assert _set(TOK, "data.image_size=64,32").data.image_size == (64, 32)
    with pytest.raises(ConfigError, match=r"data.image_size expects tuple\[int, int\], got '1,2,3' \(2 items, got 3\)"):
        _set(TOK, "data.image_size=1,2,3")
    groups = _set(TOK, 'sdat.layout.groups=[[pos,[0,1,2]],["rot, all",[3,4,5]]]').sdat.layout.groups
    assert groups == (("pos", (0, 1, 2)), ("rot, all", (3, 4, 5)))
    for bad, why in (
        ("[1,2", "unbalanced"),
        ("1,,2", "empty item"),
        ("[1][2]", "missing comma"),
        ("[[1]]", "a list where a single value belongs"),
    ):
        with pytest.raises(ConfigError, match=why):
            _set(POL, f"policy.scales={bad}")


def test_mapping_and_tuple_items():
    cfg = _set(
        TOK, 'data.datasets.0.keys={"action": "action", "state": "observation/state"}', "data.datasets.0.weight=2"
    )
    spec = cfg.data.datasets[0]
    assert spec.keys == {"action": "action", "state": "observation/state"} and spec.weight == 2.0
    assert _set(TOK, "data.datasets.0.keys=none").data.datasets[0].keys is None
    with pytest.raises(ConfigError, match="a JSON object"):
        _set(TOK, "data.datasets.0.keys=action=action")
    with pytest.raises(ConfigError, match=r"data.datasets holds 1 DatasetSpecs: index it by 0..0, got '1'"):
        _set(TOK, "data.datasets.1.weight=2")


@dataclasses.dataclass(frozen=True)
class _Inner:
    mode: Literal["fast", "exact"] = "fast"
    level: Literal[1, 2, 3] = 1


@dataclasses.dataclass(frozen=True)
class _Outer:
    inner: _Inner = _Inner()
    ratio: float = 0.5

    def __post_init__(self):
        if not 0 <= self.ratio <= 1:
            raise ConfigError(f"ratio must be in [0, 1], got {self.ratio}")


def test_literal_choices():
    cfg = _set(_Outer(), "inner.mode=exact", "inner.level=3")
    assert cfg.inner == _Inner("exact", 3)
    with pytest.raises(ConfigError, match=r"inner.mode expects one of fast, exact, got 'slow' \(one of fast, exact\)"):
        _set(_Outer(), "inner.mode=slow")
    with pytest.raises(ConfigError, match="inner.level expects one of 1, 2, 3, got '4'"):
        _set(_Outer(), "inner.level=4")
    with pytest.raises(ConfigError, match="inner.level expects one of 1, 2, 3, got 4"):
        apply(_Outer(), [Override.typed("inner.level", 4)])


# ------------------------------------------------------------------------------ paths and validation
def test_nested_paths_and_the_rest_unchanged():
    cfg = _set(POL, "policy.context.max_text_len=32", "optim.warmup_steps=3", "data.pad_mode=zero")
    assert (cfg.policy.context.max_text_len, cfg.optim.warmup_steps, cfg.data.pad_mode) == (32, 3, "zero")
    assert [p for p, _ in changed(POL, cfg)] == ["data.pad_mode", "optim.warmup_steps", "policy.context.max_text_len"]
    assert POL == policy_presets.get_preset("mint30m_dummy")  # the input is not changed
    assert _set(POL) is POL


def test_last_override_of_a_path_wins():
    assert _set(TOK, "steps=3", "steps=4").steps == 4


def test_validation_errors_name_the_override():
    with pytest.raises(ConfigError, match=r"^--set optim.lr=-1: OptimConfig.lr must be > 0, got -1.0$"):
        _set(TOK, "optim.lr=-1")
    with pytest.raises(ConfigError, match=r"^--set data.batch_size=0: DataConfig.batch_size must be >= 1"):
        _set(TOK, "data.batch_size=0")
    with pytest.raises(
        ConfigError,
        match=r"^--set policy.context.vision=tiny: ContextConfig.vision='tiny' is not "
        r"one of \('small', ",
    ):
        _set(POL, "policy.context.vision=tiny")
    with pytest.raises(ConfigError, match="ratio must be in"):
        _set(_Outer(), "ratio=2")
    # a check across two configs (TokenizerTrainConfig: data.horizon == sdat.horizon)
    with pytest.raises(ConfigError, match=r"^--set data.horizon=16: data horizon 16 != tokenizer horizon 8$"):
        _set(TOK, "data.horizon=16")


def test_changes_that_only_fit_together_apply_at_once():
    cfg = _set(TOK, "data.horizon=16", "sdat.horizon=16", "sdat.scales=1,2,8")
    assert (cfg.data.horizon, cfg.sdat.horizon, cfg.sdat.latent_len) == (16, 16, 8)
    with pytest.raises(ConfigError, match=r"^--set sdat.horizon=16, --set sdat.scales=1,2,4: last scale 4"):
        _set(TOK, "data.horizon=16", "sdat.horizon=16", "sdat.scales=1,2,4")


def test_unknown_fields_list_the_fields_and_suggest():
    with pytest.raises(ConfigError) as e:
        _set(TOK, "optim.lrr=1e-4")
    msg = str(e.value)
    assert msg.startswith("--set optim.lrr=1e-4: unknown field 'optim.lrr': optim (OptimConfig) has fields lr, b1,")
    assert msg.endswith("did you mean 'optim.lr'?")
    with pytest.raises(
        ConfigError,
        match=r"unknown field 'lr': TokenizerTrainConfig has fields name, sdat, .*"
        r"did you mean 'optim.lr'\?",
    ):
        _set(TOK, "lr=1e-4")
    with pytest.raises(ConfigError, match=r"did you mean 'data.batch_size'\?"):
        _set(POL, "data.batchsize=8")
    with pytest.raises(ConfigError, match=r"has fields .*on_nonfinite$"):
        _set(TOK, "optim.zzz=1")


def test_malformed_overrides():
    with pytest.raises(ConfigError, match=r"--set expects KEY=VALUE \(e.g. optim.lr=1e-4\), got 'steps'"):
        Override.parse("steps")
    with pytest.raises(ConfigError, match="is not a dotted path"):
        _set(TOK, "optim..lr=1")
    with pytest.raises(ConfigError, match="optim.lr is a value of type float, not a config: it has no field 'x'"):
        _set(TOK, "optim.lr.x=1")
    with pytest.raises(
        ConfigError,
        match=r"sdat.layout is a config \(ActionLayout\): set its fields one by one, "
        r"e.g. sdat.layout.groups=",
    ):
        _set(TOK, "sdat.layout=single_arm")
    with pytest.raises(ConfigError, match="data.datasets is a tuple of DatasetSpec configs"):
        _set(TOK, "data.datasets=/data/x")
    for text, why in (
        ("steps=1.5", "steps expects int, got '1.5'"),
        ("data.shuffle=maybe", r"\(true or false\)"),
        ("optim.lr=fast", "optim.lr expects float"),
    ):
        with pytest.raises(ConfigError, match=why):
            _set(TOK, text)


def test_typed_values_are_checked():
    assert apply(TOK, [Override.typed("optim.lr", 1)]).optim.lr == 1.0
    assert apply(POL, [Override.typed("policy.scales", [1, 2, 8])]).policy.scales == (1, 2, 8)
    with pytest.raises(ConfigError, match=r"^--steps x: steps expects int, got 'x'$"):
        apply(TOK, [Override.typed("steps", "x", "--steps x")])
    with pytest.raises(ConfigError, match="steps expects int, got True"):
        apply(TOK, [Override.typed("steps", True)])


PRESETS = [("tokenizer", n) for n in sorted(tokenizer_presets.PRESETS)] + [
    ("policy", n) for n in sorted(policy_presets.PRESETS)
]


@pytest.mark.parametrize("kind, name", PRESETS)
def test_every_field_of_every_preset_round_trips(kind, name):
    """`--set PATH=<to_text(value)>` gives every leaf of every preset back: each field's type parses."""
    cfg = (tokenizer_presets if kind == "tokenizer" else policy_presets).get_preset(name, data_root="/data")
    leaves = flatten(cfg)
    assert len(leaves) > 40
    assert apply_strings(cfg, [f"{p}={to_text(v)}" for p, v in leaves.items()]) == cfg
    assert describe(cfg, cfg) == ""


# ------------------------------------------------------------------------------ the command line
def _args(*argv):
    return cli.build_parser().parse_args(["train", *argv])


def _effective(*argv):
    args = _args(*argv)
    return train_commands.effective_config(args, args.train_command)[1]


TOKENIZER_ALIASES = [
    ("--steps", "7", "steps"),
    ("--seed", "3", "seed"),
    ("--checkpoint-every", "2", "checkpoint_every"),
    ("--log-every", "2", "log_every"),
    ("--batch-size", "8", "data.batch_size"),
    ("--data-streams", "2", "data.streams"),
    ("--eval-chunks", "0", "eval_chunks"),
    ("--codebook-mode", "reference", "sdat.codebook_mode"),
]
POLICY_ALIASES = [
    ("--steps", "7", "steps"),
    ("--batch-size", "2", "data.batch_size"),
    ("--eval-every", "5", "eval_every"),
    ("--tokenizer", "/ckpt/sdat", "tokenizer"),
    ("--fsdp", "2", "fsdp"),
    ("--init-from-openpi", "/w/pi05", "init_from_openpi"),
    ("--freeze", "vision", "policy.freeze"),
]


@pytest.mark.parametrize("flag, value, path", TOKENIZER_ALIASES)
def test_tokenizer_alias_equals_set(flag, value, path):
    base = ("tokenizer", "--config", "sdat_dummy")
    cfg = _effective(*base, flag, value)
    assert cfg == _effective(*base, "--set", f"{path}={value}") != _effective(*base)


@pytest.mark.parametrize("flag, value, path", POLICY_ALIASES)
def test_policy_alias_equals_set(flag, value, path):
    base = ("policy", "--config", "mint4b_dummy")
    cfg = _effective(*base, flag, value)
    assert cfg == _effective(*base, "--set", f"{path}={value}") != _effective(*base)


def test_switches_and_norm_stats_equal_set():
    base = ("policy", "--config", "mint4b_dummy", "--init-from-openpi", "/w/pi05")
    assert _effective(*base, "--expert-from-openpi") == _effective(
        *base, "--set", "policy.expert_adarms=true", "--set", "expert_from_openpi=true"
    )
    assert _effective(*base, "--no-openpi-init") == _effective(*base, "--set", "init_from_openpi=none")
    two = ("tokenizer", "--config", "sdat_dummy", "--dataset", "/d/a", "--dataset", "/d/b")
    assert _effective(*two, "--norm-stats", "/s.json") == _effective(
        *two, "--set", "data.datasets.0.norm_stats=/s.json", "--set", "data.datasets.1.norm_stats=/s.json"
    )


def _old_policy_config(args):
    """The hand-written chain `commands/train.py` had before `overrides.py` (the reference of the aliases)."""
    cfg = policy_presets.get_preset(args.config, data_root=args.data_root)
    if args.dataset:
        cfg = cfg.with_datasets(args.dataset)
    over = {
        k: getattr(args, k)
        for k in ("steps", "seed", "checkpoint_every", "log_every", "eval_every")
        if getattr(args, k) is not None
    }
    if args.batch_size is not None:
        over["data"] = cfg.data.replace(batch_size=args.batch_size)
    if args.data_streams is not None:
        over["data"] = over.get("data", cfg.data).replace(streams=args.data_streams)
    cfg = cfg.replace(**over) if over else cfg
    if args.init_from_openpi:
        cfg = cfg.replace(init_from_openpi=args.init_from_openpi)
    if args.no_openpi_init:
        cfg = cfg.replace(init_from_openpi=None, expert_from_openpi=False)
    if args.expert_from_openpi:
        pol = cfg.policy if cfg.policy.expert_adarms else cfg.policy.replace(expert_adarms=True)
        cfg = cfg.replace(policy=pol, expert_from_openpi=True)
    if args.fsdp is not None:
        cfg = cfg.replace(fsdp=args.fsdp)
    if args.freeze:
        cfg = cfg.replace(policy=cfg.policy.replace(freeze=args.freeze))
    return cfg.replace(tokenizer=args.tokenizer or cfg.tokenizer)  # was passed to train(), which does this


@pytest.mark.parametrize(
    "argv",
    [
        (
            "--steps",
            "9",
            "--batch-size",
            "2",
            "--data-streams",
            "2",
            "--seed",
            "1",
            "--log-every",
            "3",
            "--eval-every",
            "4",
        ),
        ("--init-from-openpi", "/w/pi05", "--expert-from-openpi", "--freeze", "backbone", "--fsdp", "-1"),
        (
            "--init-from-openpi",
            "/w/pi05",
            "--no-openpi-init",
            "--tokenizer",
            "/t",
            "--dataset",
            "/d/a",
            "--checkpoint-every",
            "5",
        ),
    ],
)
def test_alias_flags_behave_as_before(argv):
    args = _args("policy", "--config", "mint4b_dummy", *argv)
    assert train_commands.effective_config(args, "policy")[1] == _old_policy_config(args)


def test_print_config_is_the_applied_config(capsys, monkeypatch):
    def no_training(*a, **kw):
        raise AssertionError("--print-config must not train")

    monkeypatch.setattr("mint_jax.train.tokenizer.train", no_training)
    argv = [
        "train",
        "tokenizer",
        "--config",
        "sdat_dummy",
        "--steps",
        "5",
        "--set",
        "optim.lr=1e-4",
        "--set",
        "sdat.layout.gripper_threshold=0.25",
    ]
    assert cli.main(argv + ["--print-config"]) == 0
    printed = json.loads(capsys.readouterr().out)
    cfg = _effective(*argv[1:])
    assert printed == cfg.to_dict()
    assert (printed["steps"], printed["optim"]["lr"], printed["sdat"]["layout"]["gripper_threshold"]) == (5, 1e-4, 0.25)


def test_the_trainer_gets_the_effective_config(capsys, monkeypatch, tmp_path):
    """What `train` receives (and writes to WORKDIR/config.json as `cfg.to_dict()`), and the start line."""
    seen = {}
    # Patch the attribute of the real module: `from mint_jax.train import policy` returns the package's
    # attribute once another test has imported it, so a stub in sys.modules alone would not be seen.
    monkeypatch.setattr(
        "mint_jax.train.policy.train",
        lambda cfg, workdir, **kw: seen.update(cfg=cfg, workdir=workdir, kw=kw) or {"trained_steps": 0},
    )
    monkeypatch.setattr("mint_jax.train.distributed.initialize_from_args", lambda args: None)
    argv = [
        "train",
        "policy",
        "--config",
        "mint30m_dummy",
        "--workdir",
        str(tmp_path),
        "--tokenizer",
        "/t",
        "--batch-size",
        "2",
        "--set",
        "optim.lr=1e-4",
        "--set",
        "policy.label_smoothing=0.1",
    ]
    assert cli.main(argv) == 0
    assert seen["cfg"] == _effective(*argv[1:]) and seen["workdir"] == str(tmp_path)
    assert "tokenizer" not in seen["kw"]
    line = capsys.readouterr().out.splitlines()[0]
    assert line == (
        f"mint: config mint30m_dummy with data.batch_size=2, optim.lr=0.0001, policy.label_smoothing=0.1, "
        f"tokenizer=/t; the full config goes to {tmp_path / 'config.json'}"
    )


@pytest.mark.parametrize(
    "argv, why",
    [
        (
            ["train", "tokenizer", "--config", "sdat_dummy", "--set", "optim.lrr=1", "--print-config"],
            "--set optim.lrr=1: unknown field 'optim.lrr'",
        ),
        (
            ["train", "policy", "--config", "mint30m_dummy", "--workdir", "w", "--set", "steps"],
            "--set expects KEY=VALUE",
        ),
        (
            ["train", "policy", "--config", "mint30m_dummy", "--workdir", "w", "--set", "steps=0"],
            "--set steps=0: steps must be >= 1, got 0",
        ),
        (
            ["train", "policy", "--config", "mint30m_dummy", "--workdir", "w", "--batch-size", "0"],
            "--batch-size 0: DataConfig.batch_size must be >= 1, got 0",
        ),
        (["train", "policy", "--config", "mint30m_dummy"], "--workdir is required"),
        (
            [
                "convert",
                "openpi",
                "--checkpoint",
                "c",
                "--out",
                "o",
                "--config",
                "mint4b_dummy",
                "--set",
                "policy.nope=1",
            ],
            "--set policy.nope=1: unknown field 'policy.nope'",
        ),
    ],
)
def test_bad_set_exits_2(argv, why, capsys, monkeypatch):
    monkeypatch.delenv("MINT_DEBUG", raising=False)
    monkeypatch.setattr("mint_jax.train.distributed.initialize_from_args", lambda args: pytest.fail("initialised"))
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"mint: error: {why}"), err
