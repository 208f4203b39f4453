"""Every (tokenizer preset, policy preset) pair the documentation gives fits, at full size (issue 27 §1).

The commands are read from the README, docs/ and every docstring and comment of configs/ and mint_jax/:
`mint train tokenizer --config T --workdir W` says workdir W holds a T tokenizer (else W's last part names the
preset), `mint train policy --config P ... --tokenizer W` pairs T with P, and `--init-from W2` (a `mint train
policy --config P1 --workdir W2` run) pairs P1's parameters with P's. Each pair is checked the way training
checks it (`check_tokenizer`: scales, codebook, code dim, the data's horizon) and by shapes alone
(`jax.eval_shape`, nothing allocated): the tokenizer encodes a chunk of the policy data's horizon, its
teacher-forcing inputs feed the policy, whose logits have one row per token and one column per code; an
`--init-from` pair has the same parameter tree. A mismatch through the CLI names both values and the presets
that fit."""

import dataclasses
import functools
import pathlib
import re

import jax
import jax.numpy as jnp
import pytest

from mint_jax.cli import main
from mint_jax.configs import policy as policy_presets
from mint_jax.configs import tokenizer as tokenizer_presets
from mint_jax.policy.frozen_tokenizer import check_tokenizer
from mint_jax.policy.model import build_policy
from mint_jax.policy.observation import dummy_observation
from mint_jax.policy.weights import tree_differences
from mint_jax.tokenizer.model import SDAT
from mint_jax.train.policy import token_targets
from tests.fixtures import REPO_ROOT, rlds_path, untrained_tokenizer

DOCS = ["README.md", "docs/*.md", "configs/*.py", "mint_jax/**/*.py", "launch/*", "benchmarks/README.md"]


def _spans(path: pathlib.Path) -> list[str]:
    """Command candidates: lines (with `\\` continuations joined) and inline-code spans (whitespace collapsed,
    so a docstring's command wrapped over lines is one span)."""
    text = path.read_text(errors="replace").replace("\\\n", " ")
    flat = " ".join(text.split())
    return text.splitlines() + flat.split("`")[1::2]


def _flag(span: str, flag: str) -> str | None:
    m = re.search(rf"{flag}[ =]([^\s`'\"),;]+)", span)
    return m.group(1).rstrip(".") if m else None


@functools.lru_cache(maxsize=1)
def documented():
    """(tokenizer pairs {(T, P): [where]}, init pairs {(P1, P): [where]}, what could not be resolved)."""
    tok_workdirs, pol_workdirs, tok_uses, init_uses = {}, {}, [], []
    files = sorted({p for pat in DOCS for p in REPO_ROOT.glob(pat) if p.is_file()})
    for path in files:
        where = str(path.relative_to(REPO_ROOT))
        for span in _spans(path):
            for kind, cmd in re.findall(r"mint train (tokenizer|policy) (.*?)(?=mint train |$)", span):
                config, workdir = _flag(cmd, "--config"), _flag(cmd, "--workdir")
                if not config or not re.fullmatch(r"\w+", config) or config.isupper():  # a usage line's NAME
                    continue
                if kind == "tokenizer":
                    tok_workdirs.setdefault(workdir, config)
                    continue
                pol_workdirs.setdefault(workdir, config)
                if tok := _flag(cmd, "--tokenizer"):
                    tok_uses.append((tok, config, where))
                if init := _flag(cmd, "--init-from"):
                    init_uses.append((init.split("@")[0], config, where))
    unknown: list[str] = []

    def pairs(uses, workdirs, presets, flag, kind):
        out = {}
        for w, p, where in uses:
            made = workdirs.get(w) or pathlib.PurePath(w).name
            if made not in presets:
                unknown.append(f"{where}: {flag} {w} (no `mint train {kind} --config X --workdir {w}` anywhere)")
                continue
            out.setdefault((made, p), []).append(where)
        return out

    tokenizers = pairs(tok_uses, tok_workdirs, tokenizer_presets.PRESETS, "--tokenizer", "tokenizer")
    inits = pairs(init_uses, pol_workdirs, policy_presets.PRESETS, "--init-from", "policy")
    return tokenizers, inits, unknown


def test_the_documentation_pairs_what_it_should():
    """The scan finds the pairs the README and presets document (so a broken scan cannot pass as 'no pairs')."""
    tokenizers, inits, unknown = documented()
    assert not unknown, unknown
    assert {
        ("sdat_libero", "mint30m_libero"),
        ("sdat_bridge", "mint30m_bridge"),
        ("sdat_bridge", "mint4b_bridge"),
        ("sdat_libero", "mint4b_libero"),
        ("sdat_dummy", "mint30m_dummy"),
        ("sdat_dummy", "mint4b_dummy"),
        ("sdat_sim", "mint30m_sim"),
        ("sdat_metaworld", "mint30m_metaworld"),
    } <= set(tokenizers), sorted(tokenizers)
    assert {("mint30m_bridge", "mint30m_libero_from_bridge"), ("mint4b_bridge", "mint4b_libero_from_bridge")} <= set(
        inits
    ), sorted(inits)
    for p in policy_presets.PRESETS:  # every policy preset is documented with a tokenizer or an init checkpoint
        assert any(p == q for _, q in tokenizers) or any(p == q for _, q in inits), p


def _without_weight_files(pcfg):
    """MINT-30M's pretrained encoders (SigLIP, DINOv2, BERT) read their shapes from weight files that cannot be
    downloaded here: where those are absent, the default patch encoder and byte prompt stand in (the tokens, what
    pairs a policy with its tokenizer, do not depend on the encoders)."""
    ctx = pcfg.context
    paths = [ctx.vision_encoder_path, ctx.dinov2_path, ctx.text_encoder_path]
    if pcfg.backbone == "paligemma" or all(p is None or pathlib.Path(p).exists() for p in paths):
        return pcfg
    default = type(ctx)()
    return pcfg.replace(context=dataclasses.replace(ctx, vision=default.vision, patch=default.patch, text="bytes"))


def _tokenizer_pairs():
    return sorted(documented()[0])


@pytest.mark.parametrize("tok, pol", _tokenizer_pairs())
def test_a_documented_tokenizer_fits_its_policy(tok, pol):
    scfg = tokenizer_presets.get_preset(tok).sdat
    pcfg_run = policy_presets.get_preset(pol)
    pcfg, horizon = _without_weight_files(pcfg_run.policy), pcfg_run.data.horizon
    check_tokenizer(pcfg, scfg, horizon, where=f"{tok} (documented in {documented()[0][(tok, pol)]})")
    sdat = SDAT(scfg)
    actions = jax.ShapeDtypeStruct((2, horizon, scfg.action_dim), jnp.float32)
    tok_params = jax.eval_shape(lambda a: sdat.init(jax.random.PRNGKey(0), a)["params"], actions)
    targets, tf_in = jax.eval_shape(lambda p, a: token_targets(sdat, p, a), tok_params, actions)
    n_tokens = sum(pcfg.scales)
    assert targets.shape == (2, n_tokens) and tf_in.shape == (2, n_tokens - pcfg.scales[0], scfg.code_dim)
    obs = jax.tree.map(lambda x: jax.ShapeDtypeStruct((2, *x.shape[1:]), x.dtype), dummy_observation(pcfg))
    (logits, _), _ = jax.eval_shape(
        lambda o, t: build_policy(pcfg).init_with_output(jax.random.PRNGKey(0), o, t), obs, tf_in
    )
    assert logits.shape == (2, n_tokens, scfg.codebook_size)


@pytest.mark.parametrize("pre, pol", sorted(documented()[1]))
def test_a_documented_init_checkpoint_has_the_policys_parameters(pre, pol):
    def shapes(name):
        pcfg = policy_presets.get_preset(name).policy
        obs, n = dummy_observation(pcfg), pcfg.num_action_tokens - pcfg.scales[0]
        tf_in = jnp.zeros((1, n, pcfg.code_dim), jnp.float32)
        return jax.eval_shape(lambda k: build_policy(pcfg).init(k, obs, tf_in)["params"], jax.random.PRNGKey(0))

    assert tree_differences(shapes(pre), shapes(pol)) == []


def test_a_mismatch_through_the_cli_names_both_values_and_the_presets_that_fit(tmp_path, capsys):
    """An `sdat_dummy` tokenizer (scales 1/2/4, codebook 64 x 8) for `mint30m_sim_dummy` (its own tokens)."""
    tok = untrained_tokenizer(tmp_path / "sdat", str(rlds_path("libero_10_no_noops").parent))
    argv = ["train", "policy", "--config", "mint30m_sim_dummy", "--workdir", str(tmp_path / "p"), "--tokenizer"]
    assert main([*argv, str(tok)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    sim = policy_presets.get_preset("mint30m_sim_dummy")
    assert f"codebook_size: policy {sim.policy.codebook_size} vs tokenizer 64" in err[0]
    fit = err[0].split("tokenizer presets that fit this policy: ")[1].split(";")[0].split(", ")
    assert "sdat_sim_dummy" in fit and "sdat_dummy" not in fit
    assert (
        "policy presets that fit this tokenizer: " in err[0]
        and "mint30m_dummy" in err[0].split("fit this tokenizer")[1]
    )
