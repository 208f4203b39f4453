"""The training runs' configurations: light dataclasses (no jax, no optax), so presets, the CLI and the
trainers import them at the top.

    OptimConfig           AdamW + schedule + clipping + model EMA (`train/optim.py` builds it)
    TokenizerTrainConfig  one SDAT training run (`train/tokenizer.py`; presets `configs/tokenizer.py`)
    PolicyTrainConfig     one policy training run (`train/policy.py`; presets `configs/policy.py`)
"""

from __future__ import annotations

import dataclasses
import json
import pathlib

from mint_jax import hub
from mint_jax.data.config import DataConfig, DatasetSpec
from mint_jax.errors import ConfigError
from mint_jax.policy.config import PolicyConfig
from mint_jax.tokenizer.config import SDATConfig

SCHEDULES = ("constant", "warmup_cosine")


@dataclasses.dataclass(frozen=True)
class OptimConfig:
    """AdamW + schedule + clipping + model EMA. `grad_clip` <= 0 turns clipping off."""

    lr: float = 3e-4
    b1: float = 0.9
    b2: float = 0.95
    eps: float = 1e-8
    weight_decay: float = 0.005
    grad_clip: float = 10.0
    schedule: str = "warmup_cosine"
    warmup_steps: int = 0
    warmup_start_factor: float = 0.005
    final_lr_factor: float = 0.3
    model_ema: float = 0.99
    model_ema_warmup: bool = True
    on_nonfinite: str = "stop"  # a non-finite loss / gradient: 'stop' the run at the next log line, or 'skip'

    def __post_init__(self):
        if self.schedule not in SCHEDULES:
            raise ConfigError(f"OptimConfig.schedule='{self.schedule}' is not one of {SCHEDULES}")
        if not self.lr > 0:
            raise ConfigError(f"OptimConfig.lr must be > 0, got {self.lr}")
        if self.warmup_steps < 0:
            raise ConfigError(f"OptimConfig.warmup_steps must be >= 0, got {self.warmup_steps}")
        if self.on_nonfinite not in ("stop", "skip"):
            raise ConfigError(f"OptimConfig.on_nonfinite='{self.on_nonfinite}' is not 'stop' or 'skip'")
        if not 0.0 <= self.model_ema < 1.0:
            raise ConfigError(f"OptimConfig.model_ema must be in [0, 1), got {self.model_ema}")
        for name in ("b1", "b2"):
            if not 0.0 <= getattr(self, name) < 1.0:
                raise ConfigError(f"OptimConfig.{name} must be in [0, 1), got {getattr(self, name)}")

    def replace(self, **kw) -> OptimConfig:
        return dataclasses.replace(self, **kw)


RECIPES = ("paper", "reference", "custom")


@dataclasses.dataclass(frozen=True)
class TokenizerTrainConfig:
    """Everything one tokenizer training run needs (presets: `configs/tokenizer.py`).

    recipe:          which optimizer settings `optim` follows: 'paper' (the paper's table),
                     'reference' (the released trainer), 'custom' (neither; say why in the preset).
    steps:           total optimizer steps (the schedule's T).
    eval_chunks:     chunks of a deterministic pass over the data evaluated after training (0: none).
    """

    name: str
    sdat: SDATConfig
    data: DataConfig
    optim: OptimConfig
    recipe: str = "custom"
    steps: int = 1000
    log_every: int = 100
    checkpoint_every: int = 1000
    keep_checkpoints: int = 3
    eval_chunks: int = 1024
    seed: int = 0

    def __post_init__(self):
        if self.recipe not in RECIPES:
            raise ConfigError(f"recipe '{self.recipe}' is not one of {RECIPES}")
        if self.data.horizon != self.sdat.horizon:
            raise ConfigError(f"data horizon {self.data.horizon} != tokenizer horizon {self.sdat.horizon}")
        for name in ("steps", "log_every", "checkpoint_every", "keep_checkpoints"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.eval_chunks < 0:
            raise ConfigError(f"eval_chunks must be >= 0, got {self.eval_chunks}")

    def replace(self, **kw) -> TokenizerTrainConfig:
        return dataclasses.replace(self, **kw)

    def with_datasets(self, paths) -> TokenizerTrainConfig:
        """Point the preset at other datasets (equal weights, split 'train', auto layout, statistics
        computed at start unless `norm_stats` is set on the data config's specs)."""
        paths = list(paths)
        if not paths:
            return self
        specs = tuple(DatasetSpec(path=_local_or_hub(p)) for p in paths)
        return self.replace(data=self.data.replace(datasets=specs))

    def with_norm_stats(self, path) -> TokenizerTrainConfig:
        return self.replace(data=_with_norm_stats(self.data, path))

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["sdat"] = self.sdat.to_dict()
        return json.loads(json.dumps(d, default=lambda o: dict(o) if hasattr(o, "items") else list(o)))


@dataclasses.dataclass(frozen=True)
class PolicyTrainConfig:
    """One policy training run (presets: `configs/policy.py`).

    tokenizer:    SDAT checkpoint dir or tokenizer training workdir (CLI `--tokenizer` overrides).
    augment:      random shift + brightness/contrast jitter of the images inside the step.
    eval_every:   steps between held-batch evaluations (0: only at the end).
    eval_batch:   chunks in the held evaluation batch (the first of an unshuffled pass).
    init_from_openpi: MINT-4B: a π0.5 / π0 openpi checkpoint whose SigLIP + PaliGemma LLM initialise the
                  backbone (`interop/openpi.init_from_openpi`; CLI `--init-from-openpi`, `--no-openpi-init`).
    expert_from_openpi: also take the action expert from it (needs `expert_adarms`, π0.5's expert shapes).
    init_from:    fine-tuning: a MINT policy checkpoint `DIR[@STEP]` (a `mint train policy` workdir or checkpoint
                  folder, latest step by default) whose EMA parameters initialise every leaf (the architecture
                  must be this run's; the optimizer state starts fresh). Its frozen tokenizer is the run's unless
                  `tokenizer` is given. Statistics: `train/norm_stats.py` (this run's data, not the checkpoint's).
    fsdp:         1: data parallel (state replicated on every local device, batch split); N > 1 or -1 (all local
                  devices): a (data, fsdp) mesh (`mint_jax/sharding.py`), parameters and optimizer state sharded over
                  `fsdp`, created sharded (never whole on one device), the step jitted with explicit shardings.
    fsdp_min_size_mb: with fsdp, a state leaf (parameter, optimizer moment) smaller than this many MiB stays
                  replicated, one this large or larger is split over `fsdp` (`sharding.leaf_spec`'s size rule). 4 MiB
                  for the full-size presets (MINT-4B's 18 large weights are 9 MiB to 4.5 GiB, its other 28 at most
                  2.6 MiB: splitting those would only add collectives); the dummy presets set it low enough that
                  their KiB-sized weights shard too.
    """

    name: str
    policy: PolicyConfig
    data: DataConfig
    optim: OptimConfig
    tokenizer: str | None = None
    steps: int = 1000
    log_every: int = 100
    checkpoint_every: int = 1000
    keep_checkpoints: int = 3
    eval_every: int = 0
    eval_batch: int = 64
    augment: bool = True
    seed: int = 0
    init_from_openpi: str | None = None
    expert_from_openpi: bool = False
    init_from: str | None = None
    fsdp: int = 1
    fsdp_min_size_mb: float = 4.0

    def __post_init__(self):
        if self.fsdp == 0 or self.fsdp < -1:
            raise ConfigError(f"fsdp must be -1 (all local devices) or >= 1, got {self.fsdp}")
        if not self.fsdp_min_size_mb >= 0:  # also rejects NaN
            raise ConfigError(f"fsdp_min_size_mb must be >= 0 (MiB), got {self.fsdp_min_size_mb}")
        if self.init_from and self.init_from_openpi:
            raise ConfigError(
                f"init_from {self.init_from!r} and init_from_openpi {self.init_from_openpi!r}: a run starts from "
                "one checkpoint (a fine-tuning run from a MINT checkpoint: --init-from with --no-openpi-init)"
            )
        if (self.init_from_openpi or self.expert_from_openpi) and self.policy.backbone != "paligemma":
            raise ConfigError("init_from_openpi / expert_from_openpi initialise MINT-4B (backbone 'paligemma')")
        if self.expert_from_openpi and not self.init_from_openpi:
            raise ConfigError("expert_from_openpi needs init_from_openpi (the checkpoint to read)")
        for name in ("steps", "log_every", "checkpoint_every", "keep_checkpoints"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.eval_every < 0 or self.eval_batch < 0:
            raise ConfigError(f"eval_every {self.eval_every} / eval_batch {self.eval_batch} must be >= 0")
        if self.data.actions_only:
            raise ConfigError("policy training needs images: the data config is actions_only")
        ctx = self.policy.context
        if ctx.vision != "none" and tuple(self.data.image_size) != tuple(ctx.image_size):
            raise ConfigError(f"data image_size {self.data.image_size} != policy image_size {ctx.image_size}")
        missing = [c for c in ctx.cameras if ctx.vision != "none" and c not in self.data.cameras]
        if missing:
            raise ConfigError(
                f"the policy reads cameras {missing} that the data config does not load "
                f"(data cameras {list(self.data.cameras)})"
            )

    def replace(self, **kw) -> PolicyTrainConfig:
        return dataclasses.replace(self, **kw)

    def with_datasets(self, paths) -> PolicyTrainConfig:
        paths = list(paths)
        if not paths:
            return self
        specs = tuple(DatasetSpec(path=_local_or_hub(p)) for p in paths)
        return self.replace(data=self.data.replace(datasets=specs))

    def with_norm_stats(self, path) -> PolicyTrainConfig:
        """Every dataset normalised with the statistics file `path` (e.g. the checkpoint a fine-tuning starts from)."""
        return self.replace(data=_with_norm_stats(self.data, path))

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        return json.loads(json.dumps(d, default=lambda o: dict(o) if hasattr(o, "items") else list(o)))


def _with_norm_stats(data: DataConfig, path) -> DataConfig:
    return data.replace(datasets=tuple(dataclasses.replace(s, norm_stats=str(path)) for s in data.datasets))


def _local_or_hub(path) -> str:
    """A `--dataset` path as given: `~` expanded, `hf://` paths kept as they are (`mint_jax/hub.py`)."""
    return str(path) if hub.is_hub(str(path)) else str(pathlib.Path(path).expanduser())
