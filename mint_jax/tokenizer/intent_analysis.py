"""What the intent token encodes: s1 against the expert's phase labels (the paper's t-SNE claim as a number).

The paper shows s1 tokens forming coherent behaviour clusters with the spectral objective and fragmented ones
without. Here that is measured on demonstrations that carry the expert's phase per step (`mint sim demos` writes
`steps/phase`): every chunk of every episode (as the tokenizer trained on them: its statistics, horizon and pad
mode) is encoded, and its s1 id is compared with the phase at the chunk's first step.

    res = analyze(Tokenizer.load(CKPT), DEMOS_DIR)       # {'nmi': {'phase': ..}, 'chance': {..}, ...}
    plot_latents(path, res, phase_names)                  # PCA of the scale-1 latent, coloured by phase

Numbers: the normalised mutual information (arithmetic normalisation, sklearn's default) between s1 ids and the
phase, the task, and (task, phase); beside each, its chance level (the mean NMI with the labels shuffled across
chunks, 5 draws): many codes over few chunks score above 0 by chance alone. `mint tokenizer analyze` writes both.
"""

from __future__ import annotations

import jax
import numpy as np

from mint_jax.data.config import DataConfig, DatasetSpec
from mint_jax.data.normalize import stats_from_asset
from mint_jax.errors import DataError
from mint_jax.files import figure, save_figure

CHANCE_DRAWS = 5


def entropy(labels) -> float:
    """Shannon entropy (nats) of the empirical distribution of `labels` (1-D)."""
    _, counts = np.unique(np.asarray(labels), return_counts=True)
    p = counts / counts.sum()
    return float(-(p * np.log(p)).sum())


def normalized_mutual_information(a, b) -> float:
    """I(a; b) / ((H(a) + H(b)) / 2) of two label arrays of one length; 1.0 when both are constant."""
    a, b = np.asarray(a).ravel(), np.asarray(b).ravel()
    if a.shape != b.shape or a.size == 0:
        raise ValueError(f"label arrays must be non-empty and of one length, got {a.shape} and {b.shape}")
    _, ai = np.unique(a, return_inverse=True)
    _, bi = np.unique(b, return_inverse=True)
    joint = np.zeros((ai.max() + 1, bi.max() + 1))
    np.add.at(joint, (ai, bi), 1.0)
    pxy = joint / a.size
    px, py = pxy.sum(1, keepdims=True), pxy.sum(0, keepdims=True)
    nz = pxy > 0
    mi = float((pxy[nz] * np.log(pxy[nz] / (px @ py)[nz])).sum())
    ha, hb = entropy(a), entropy(b)
    if ha + hb == 0.0:
        return 1.0
    return max(0.0, mi / ((ha + hb) / 2.0))


def _text(x) -> str:
    return x.decode() if isinstance(x, bytes) else str(x)


def _ids(tokens) -> np.ndarray:
    """(N, n_1) s1 indices -> one id per chunk (the tuple's id when scale 1 has several tokens)."""
    t = np.asarray(tokens).reshape(len(tokens), -1)
    return np.unique(t, axis=0, return_inverse=True)[1].ravel() if t.shape[1] > 1 else t[:, 0]


def _phases(directory: str) -> dict[str, np.ndarray]:
    from mint_jax.data import lerobot, rlds
    from mint_jax.data.dataset import iterate_numpy

    source = rlds.open_rlds(lerobot.rlds_copy(str(directory)), "train")  # any layout: only steps/phase is read
    if not rlds.has_path(source.features.get_serialized_info(), "steps/phase"):
        raise DataError(
            f"{directory}: the episodes have no steps/phase; the s1 analysis needs the expert's phase per step "
            "(`mint sim demos` writes it)",
            key="steps/phase",
        )
    eps = rlds.read_episodes(source, ["phase"])
    return {_text(e["episode_id"]): e["steps"]["phase"] for e in iterate_numpy(eps, source.files)}


def chunks_with_phases(tok, directory: str, max_chunks: int | None = None) -> dict:
    """Every chunk of the dataset at `directory` in the tokenizer's units, with its episode's task (instruction
    index), the phase at its first step and its step: {'actions' (N, H, D), 'phase', 'task', 'step', 'tasks'}."""
    from mint_jax.data.pipeline import Loader

    asset = tok.assets.get("norm_stats") or {}
    trained = ((tok.assets.get("source") or {}).get("config") or {}).get("data") or {}
    dcfg = DataConfig(
        datasets=(DatasetSpec(str(directory)),),
        horizon=tok.cfg.horizon,
        batch_size=512,
        normalization=asset.get("normalization", "none"),
        clip_normalized=asset.get("clip_normalized", True),
        pad_mode=trained.get("pad_mode", "hold"),
        short_episodes=trained.get("short_episodes", "pad"),
        actions_only=True,
        cameras=(),
        shuffle=False,
        repeat=False,
    )
    phases = _phases(directory)
    loader = Loader(dcfg, process_index=0, process_count=1, norm_stats=[stats_from_asset(asset)])
    out = {"actions": [], "phase": [], "step": [], "language": []}
    have = 0
    for batch in loader:
        eids = [_text(e) for e in batch["episode_id"]]
        out["actions"].append(batch["actions"])
        out["step"].append(batch["step"])
        out["phase"].append(np.array([phases[e][s] for e, s in zip(eids, batch["step"])], np.int32))
        out["language"].append(np.array([_text(x) for x in batch["language"]]))
        have += len(eids)
        if max_chunks and have >= max_chunks:
            break
    if not have:
        raise DataError(f"{directory}: no chunks to analyse")
    res = {k: np.concatenate(v)[:max_chunks] for k, v in out.items()}
    names, task = np.unique(res.pop("language"), return_inverse=True)
    return {**res, "task": task.astype(np.int32), "tasks": [str(n) for n in names]}


def analyze(tok, directory: str, max_chunks: int | None = None, seed: int = 0, batch: int = 1024) -> dict:
    """s1 of every chunk (`chunks_with_phases`) against its phase and task: NMI, chance levels, codes used; also
    the scale-1 latents' two principal components for the picture (`plot_latents`)."""
    data = chunks_with_phases(tok, directory, max_chunks)
    acts = data["actions"]

    def s1_and_pooled_latent(model, a):  # one encoder pass: the s1 indices and the latent averaged over time
        f = model.latent(a)
        return model.quantizer(f)["idx"][0], f.mean(axis=1)

    enc = jax.jit(lambda p, a: tok.model.apply({"params": p}, a, method=s1_and_pooled_latent))
    s1, lat = [], []
    for i in range(0, len(acts), batch):
        a = acts[i : i + batch]
        pad = batch - len(a)
        ids, z = jax.device_get(enc(tok.params, np.concatenate([a, np.repeat(a[-1:], pad, 0)]) if pad else a))
        s1.append(np.asarray(ids)[: len(a)])
        lat.append(np.asarray(z)[: len(a)])
    ids = _ids(np.concatenate(s1))
    z = np.concatenate(lat).astype(np.float64)
    labels = {"phase": data["phase"], "task": data["task"], "task_phase": data["task"] * 1000 + data["phase"]}
    rng = np.random.default_rng(seed)
    nmi = {k: normalized_mutual_information(ids, v) for k, v in labels.items()}
    chance = {
        k: float(np.mean([normalized_mutual_information(ids, rng.permutation(v)) for _ in range(CHANCE_DRAWS)]))
        for k, v in labels.items()
    }
    zc = z - z.mean(0)
    _, sv, vt = np.linalg.svd(zc, full_matrices=False)
    var = sv**2 / max((sv**2).sum(), 1e-30)
    return {
        "chunks": int(len(ids)),
        "codes_used": int(len(np.unique(ids))),
        "codebook_size": int(tok.cfg.codebook_size),
        "nmi": nmi,
        "chance": chance,
        "tasks": data["tasks"],
        "pca_variance": [float(v) for v in var[:2]],
        # arrays for the picture (not written to JSON)
        "_pc": zc @ vt[:2].T,
        "_phase": data["phase"],
        "_task": data["task"],
        "_s1": ids,
    }


def plot_latents(path, res: dict, phase_names=None, title: str = "") -> None:
    """Two panels: the scale-1 latents' first two principal components coloured by the expert's phase, and by
    the s1 id (the 12 most used codes in colour, the rest grey); the NMI figures in the titles."""
    pc, phase, s1 = res["_pc"], res["_phase"], res["_s1"]
    fig = figure(10, 4.2)
    ax1, ax2 = fig.subplots(1, 2)
    for p in np.unique(phase):
        m = phase == p
        name = phase_names[p] if phase_names is not None and p < len(phase_names) else f"phase {p}"
        ax1.scatter(pc[m, 0], pc[m, 1], s=3, alpha=0.5, label=name)
    ax1.legend(fontsize=6, markerscale=3, loc="best")
    ax1.set_title(f"by expert phase: NMI(s1, phase) {res['nmi']['phase']:.3f} (chance {res['chance']['phase']:.3f})",
                  fontsize=8)  # fmt: skip
    codes, counts = np.unique(s1, return_counts=True)
    top = codes[np.argsort(-counts)[:12]]
    rest = ~np.isin(s1, top)
    ax2.scatter(pc[rest, 0], pc[rest, 1], s=3, c="0.8", label="other codes")
    for c in top:
        m = s1 == c
        ax2.scatter(pc[m, 0], pc[m, 1], s=3, alpha=0.6, label=f"s1 = {c}")
    ax2.legend(fontsize=5, markerscale=3, loc="best", ncol=2)
    ax2.set_title(f"by s1 id: {res['codes_used']} of {res['codebook_size']} codes used", fontsize=8)
    for ax in (ax1, ax2):
        ax.set_xlabel(f"PC 1 ({100 * res['pca_variance'][0]:.0f}% of variance)", fontsize=7)
        ax.set_ylabel(f"PC 2 ({100 * res['pca_variance'][1]:.0f}%)", fontsize=7)
        ax.tick_params(labelsize=6)
    fig.suptitle(title or f"scale-1 latents of {res['chunks']} chunks", fontsize=9)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
