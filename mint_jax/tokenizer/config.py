"""SDAT configuration: the action layout and every architecture / quantizer / loss choice.

`SDATConfig.reference(build_vqvae_model_kwargs, horizon)` maps the constructor arguments of MINT's
released PyTorch tokenizer (`SDAT.model.build_vqvae_model`) onto this config, so any member of that
model family converts (`interop/sdat_torch.py`). Presets live in `configs/tokenizer.py`.
"""

from __future__ import annotations

import dataclasses
import json
import logging

import numpy as np

from mint_jax.errors import ConfigError

# the released PyTorch code's `build_vqvae_model` arguments that shape the model, and those that only set its init
REFERENCE_ARGS = (
    *("codebook_size", "codebook_dim", "ch", "ch_mult", "action_dim", "dropout", "patchwise", "beta", "znorm"),
    *("quant_conv_ks", "quant_resi", "share_quant_resi", "patch_nums"),
)
REFERENCE_INIT_ARGS = ("vae_init", "vocab_init")


@dataclasses.dataclass(frozen=True)
class ActionLayout:
    """Which action dims are continuous (in named groups) and which are binary grippers.

    Each continuous group is one patchwise branch (its own MLP embedding and head, its own conv
    group in the grouped levels); each gripper dim is a branch with a 2-class embedding and a
    2-logit head. Grippers are excluded from the DCT and spectral losses.

    `gripper_threshold`: a gripper value > threshold is class 1 (the reference uses 0 for its -1/+1
    grippers; use 0.5 for mint's canonical [0, 1] data). `gripper_values`: the (class 0, class 1)
    values decoding writes back (reference -1/+1).
    """

    groups: tuple[tuple[str, tuple[int, ...]], ...] = (("pos", (0, 1, 2)), ("rot", (3, 4, 5)))
    grippers: tuple[int, ...] = (6,)
    gripper_threshold: float = 0.0
    gripper_values: tuple[float, float] = (-1.0, 1.0)

    def __post_init__(self):
        dims = [d for _, g in self.groups for d in g] + list(self.grippers)
        if sorted(dims) != list(range(len(dims))):
            raise ConfigError(
                f"action layout must cover dims 0..D-1 exactly once, got groups "
                f"{self.groups} and grippers {self.grippers}"
            )
        if not self.groups:
            raise ConfigError("action layout needs at least one continuous group")

    @property
    def action_dim(self) -> int:
        return sum(len(g) for _, g in self.groups) + len(self.grippers)

    @property
    def continuous_dims(self) -> tuple[int, ...]:
        """Continuous dims in branch order (= the order of the model's continuous outputs)."""
        return tuple(d for _, g in self.groups for d in g)

    @property
    def num_branches(self) -> int:
        return len(self.groups) + len(self.grippers)

    @property
    def output_dim(self) -> int:
        """Raw decoder output: continuous dims (branch order) then 2 logits per gripper."""
        return len(self.continuous_dims) + 2 * len(self.grippers)

    @staticmethod
    def single_arm(gripper_threshold: float = 0.0, gripper_values=(-1.0, 1.0)) -> ActionLayout:
        """7-D [pos3, rot3, gripper] (the reference layout)."""
        return ActionLayout(gripper_threshold=gripper_threshold, gripper_values=tuple(gripper_values))

    @staticmethod
    def bimanual(gripper_threshold: float = 0.0, gripper_values=(-1.0, 1.0)) -> ActionLayout:
        """14-D [l_pos3, l_rot3, l_grip, r_pos3, r_rot3, r_grip] (ALOHA-style order)."""
        return ActionLayout(
            groups=(
                ("left_pos", (0, 1, 2)),
                ("left_rot", (3, 4, 5)),
                ("right_pos", (7, 8, 9)),
                ("right_rot", (10, 11, 12)),
            ),
            grippers=(6, 13),
            gripper_threshold=gripper_threshold,
            gripper_values=tuple(gripper_values),
        )


SPECTRAL_LOSSES = ("mse", "l1", "weighted", "band")
CODEBOOK_MODES = ("reference", "paper")


@dataclasses.dataclass(frozen=True)
class SDATConfig:
    """Architecture, quantizer and loss of one SDAT tokenizer (defaults = the released model)."""

    horizon: int = 16
    layout: ActionLayout = ActionLayout()
    # encoder / decoder
    ch: int = 48
    ch_mult: tuple[int, ...] = (2, 4, 8)
    num_res_blocks: int = 2
    dropout: float = 0.1
    patchwise: bool = True  # per-branch MLP embedding + heads, grouped convs in early levels
    d_embed: int = 8  # per-branch embedding width (patchwise)
    grouped_depth: int = 2  # levels [0, grouped_depth) use grouped convs (patchwise)
    embed_norm: str = "layer"  # 'layer' | 'none' (patchwise embedding MLP)
    init_gain: float = 0.1  # xavier-normal gain of every conv kernel: the release's 0.1, 1.0 = plain Xavier
    # quantizer
    codebook_size: int = 512
    code_dim: int = 32
    scales: tuple[int, ...] = (1, 2, 4)
    distance: str = "cosine"  # 'cosine' (reference znorm=True) | 'l2'
    quant_conv_ks: int = 3
    quant_resi: float = 0.5  # rho of phi_k(x) = (1 - rho) x + rho conv_k(x); 0 = identity
    share_quant_resi: int = 0  # 0: one phi per scale; 1: one shared phi; n>1: n phis, partially shared
    num_phi: int = 0  # non-shared: number of phis (0 = number of scales)
    beta: float = 0.25  # commitment weight
    codebook_mode: str = "reference"  # 'reference' (gradient) | 'paper' (EMA, Laplace smoothing)
    ema_decay: float = 0.99  # paper mode
    ema_eps: float = 1e-5  # paper mode: Laplace smoothing
    dead_code_threshold: float = 0.0  # paper mode: restart codes whose EMA count falls below this (0 = off)
    # losses (weights of the reference trainer)
    w_vq: float = 1.0
    w_l1: float = 1.0
    w_l2: float = 1.0
    w_dct: float = 0.05
    branch_weights: tuple[float, ...] = ()  # per-branch L1/CE weights (empty = all 1)
    spectral_loss: str = "mse"  # 'mse' (reference) | 'l1' | 'weighted' | 'band'
    spectral_gamma: float = 1.0  # 'weighted': weight of frequency f is (1 + f)^gamma, normalised to mean 1
    band_sizes: tuple[int, ...] = ()  # 'band': lowest m_k frequencies scale k reconstructs (empty = even split)
    dct_channels: tuple[int, ...] = ()  # output channels of the spectral term (empty = the continuous ones)

    def __post_init__(self):
        lay, n_lev = self.layout, len(self.ch_mult)
        if self.horizon % (2 ** (n_lev - 1)):
            raise ConfigError(f"horizon {self.horizon} is not divisible by 2^{n_lev - 1} (ch_mult {self.ch_mult})")
        if len(self.scales) < 2 or list(self.scales) != sorted(set(self.scales)):
            raise ConfigError(f"scales {self.scales} must be >= 2 strictly increasing token counts")
        if self.scales[-1] != self.latent_len:
            raise ConfigError(
                f"last scale {self.scales[-1]} must equal the latent length "
                f"{self.latent_len} = horizon {self.horizon} / 2^{n_lev - 1}"
            )
        if self.distance not in ("cosine", "l2"):
            raise ConfigError(f"distance must be 'cosine' or 'l2', got {self.distance!r}")
        if not self.init_gain > 0:
            raise ConfigError(f"init_gain must be > 0, got {self.init_gain!r}")
        if self.codebook_mode not in CODEBOOK_MODES:
            raise ConfigError(f"codebook_mode must be one of {CODEBOOK_MODES}, got {self.codebook_mode!r}")
        if self.spectral_loss not in SPECTRAL_LOSSES:
            raise ConfigError(f"spectral_loss must be one of {SPECTRAL_LOSSES}, got {self.spectral_loss!r}")
        if self.patchwise:
            g = lay.num_branches
            if self.ch % g or any((self.ch * m) % g for m in self.ch_mult):
                raise ConfigError(
                    f"patchwise grouped convs need ch*ch_mult divisible by the {g} "
                    f"branches, got ch={self.ch}, ch_mult={self.ch_mult}"
                )
        elif lay.grippers:
            raise ConfigError(
                "without patchwise branches there are no gripper heads: list every dim "
                "in a continuous group (the reference family's non-patchwise model)"
            )
        if self.branch_weights and len(self.branch_weights) != lay.num_branches:
            raise ConfigError(
                f"branch_weights has {len(self.branch_weights)} entries, the layout has {lay.num_branches} branches"
            )
        if self.band_sizes and len(self.band_sizes) != len(self.scales):
            raise ConfigError(f"band_sizes {self.band_sizes} needs one entry per scale {self.scales}")
        widths = {self.ch, *(self.ch * m for m in self.ch_mult)}
        bad = sorted(w for w in widths if w >= 8 and w % 8)
        if bad:
            raise ConfigError(
                f"channel widths {bad} (ch={self.ch} x ch_mult={self.ch_mult}) must be "
                "multiples of 8: GroupNorm uses 8 groups from 8 channels up"
            )
        if self.quant_conv_ks % 2 == 0:
            raise ConfigError(f"quant_conv_ks must be odd, got {self.quant_conv_ks}")

    # ------------------------------------------------------------------ derived
    @property
    def action_dim(self) -> int:
        return self.layout.action_dim

    @property
    def latent_len(self) -> int:
        return self.horizon // (2 ** (len(self.ch_mult) - 1))

    @property
    def num_scales(self) -> int:
        return len(self.scales)

    @property
    def tokens_per_chunk(self) -> int:
        return sum(self.scales)

    @property
    def phi_count(self) -> int:
        if abs(self.quant_resi) <= 1e-6:
            return 0
        if self.share_quant_resi == 0:
            return self.num_phi or len(self.scales)
        return 1 if self.share_quant_resi == 1 else self.share_quant_resi

    def phi_index(self, k: int) -> int:
        """The phi used at scale k (0-based), as the reference picks it: the tick nearest k/(K-1)."""

        n = self.phi_count
        if n <= 1:
            return 0
        ticks = np.linspace(1 / 3 / n, 1 - 1 / 3 / n, n) if n == 4 else np.linspace(1 / 2 / n, 1 - 1 / 2 / n, n)
        return int(np.argmin(np.abs(ticks - k / (len(self.scales) - 1))))

    @property
    def spectral_dims(self) -> tuple[int, ...]:
        """Raw output channels that enter the DCT term: the continuous ones unless `dct_channels`
        says otherwise (the non-patchwise reference slices channels [:6] whatever they hold)."""
        return self.dct_channels or tuple(range(len(self.layout.continuous_dims)))

    # ------------------------------------------------------------------ I/O
    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @staticmethod
    def from_dict(d: dict) -> SDATConfig:
        d = dict(d)
        lay = d.pop("layout", None)
        tup = lambda v: tuple(tuple(x) if isinstance(x, list) else x for x in v)  # noqa: E731
        if lay is not None:
            lay = ActionLayout(
                groups=tuple((n, tuple(g)) for n, g in lay["groups"]),
                grippers=tuple(lay["grippers"]),
                gripper_threshold=float(lay["gripper_threshold"]),
                gripper_values=tuple(lay["gripper_values"]),
            )
            d["layout"] = lay
        fields = {f.name for f in dataclasses.fields(SDATConfig)}
        unknown = set(d) - fields
        if unknown:
            raise ConfigError(f"unknown SDAT config keys {sorted(unknown)}")
        for k in ("ch_mult", "scales", "branch_weights", "band_sizes", "dct_channels"):
            if k in d:
                d[k] = tup(d[k])
        return SDATConfig(**d)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2)

    @staticmethod
    def reference(kwargs: dict, horizon: int, **overrides) -> SDATConfig:
        """From `build_vqvae_model(**kwargs)` arguments of the released PyTorch code + the horizon."""
        used, init_only = set(REFERENCE_ARGS), set(REFERENCE_INIT_ARGS)
        ignored = sorted(set(kwargs) - used - init_only)
        if ignored:
            # build_vqvae_model(**kwargs) silently drops what it does not know (e.g. codebook_reset,
            # default_qresi_counts): so do we, but say so.

            logging.getLogger(__name__).warning(
                "ignoring reference arguments the reference builder also ignores: %s", ignored
            )
        pw = kwargs.get("patchwise") or {"enable": False}
        action_dim = int(kwargs.get("action_dim", 7))
        if pw.get("enable", False):
            if action_dim != 7:
                raise ConfigError(f"the reference patchwise model is 7-D only, got action_dim={action_dim}")
            layout = ActionLayout.single_arm()
        else:
            # no patchwise: every dim is a plain continuous input/output channel
            layout = ActionLayout(groups=(("all", tuple(range(action_dim))),), grippers=())
        cfg = dict(
            horizon=int(horizon),
            layout=layout,
            ch=int(kwargs.get("ch", 128)),
            ch_mult=tuple(kwargs.get("ch_mult", (1, 2, 2, 4))),
            dropout=float(kwargs.get("dropout", 0.0)),
            patchwise=bool(pw.get("enable", False)),
            d_embed=int(pw.get("d_embed", 64)),
            grouped_depth=int(pw.get("grouped_depth", 2)),
            embed_norm=pw.get("norm", "layer"),
            codebook_size=int(kwargs.get("codebook_size", 4096)),
            code_dim=int(kwargs.get("codebook_dim", 32)),
            scales=tuple(kwargs.get("patch_nums", (1, 2, 4))),
            distance="cosine" if kwargs.get("znorm", True) else "l2",
            quant_conv_ks=int(kwargs.get("quant_conv_ks", 3)),
            quant_resi=float(kwargs.get("quant_resi", 0.5)),
            share_quant_resi=int(kwargs.get("share_quant_resi", 4)),
            beta=float(kwargs.get("beta", 0.25)),
            branch_weights=tuple(pw.get("per_branch_weights", ())) if pw.get("enable", False) else (),
            dct_channels=() if pw.get("enable", False) else tuple(range(min(6, action_dim))),
        )
        cfg.update(overrides)
        return SDATConfig(**cfg)
