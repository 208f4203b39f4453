"""PaliGemma prompt tokenisation against openpi (π0.5 tiny fixture): the exact strings openpi fed to
sentencepiece, the LIBERO policy's `tokenized_prompt`, padding, truncation, state bins and errors."""

import json
import logging
import re

import numpy as np
import pytest
import sentencepiece

from mint_jax.errors import MintError
from mint_jax.models.paligemma_prompt import (
    PaligemmaPromptError,
    PaligemmaTokenizer,
    clean_prompt,
    discretize_state,
    sentencepiece_calls,
)
from tests.fixtures import fixture_path

TASK = "Pick up the black bowl"


@pytest.fixture(scope="module")
def fx():
    return fixture_path("openpi_pi05_tiny")


@pytest.fixture(scope="module")
def ref_format(fx):
    return json.loads((fx / "reference_prompt_format.json").read_text())


@pytest.fixture(scope="module")
def sp(fx):
    return sentencepiece.SentencePieceProcessor(model_file=str(fx / "stand_in_tokenizer.model"))


@pytest.fixture(scope="module")
def tok(fx):
    return PaligemmaTokenizer(fx / "stand_in_tokenizer.model", max_len=48)


def _calls(ref_format):
    return [(c["text"], c["add_bos"], c["add_eos"]) for c in ref_format["calls"]]


def test_strings_match_openpi(ref_format):
    state = np.asarray(ref_format["state"], np.float32)  # 0.9990000128746033 is float32(0.999)
    np.testing.assert_array_equal(discretize_state(state), [0, 64, 128, 160, 255, 255, 255, -1])
    calls = _calls(ref_format)
    assert sentencepiece_calls(TASK, state) == calls[:1]
    assert calls[0][0] == "Task: Pick up the black bowl, State: 0 64 128 160 255 255 255 -1;\nAction: "
    assert sentencepiece_calls(TASK) == calls[1:] == [(TASK, True, False), ("\n", False, False)]
    # Cleaning happens before either format is built.
    assert sentencepiece_calls("  Pick_up the black\nbowl \n", state) == calls[:1]


def test_ids_are_sentencepiece_encoding_of_openpi_strings(tok, sp, ref_format):
    state = np.asarray(ref_format["state"], np.float32)
    (pi05_text, bos, eos), (pi0_text, bos0, eos0), (nl, bos1, eos1) = _calls(ref_format)
    want05 = sp.encode(pi05_text, add_bos=bos, add_eos=eos)
    want0 = sp.encode(pi0_text, add_bos=bos0, add_eos=eos0) + sp.encode(nl, add_bos=bos1, add_eos=eos1)
    assert want05[0] == sp.bos_id() == 2 and sp.eos_id() not in want05
    assert want0 == [2, 85, 303, 307, 263, 266, 378, 320, 309, 4]  # BOS ... "\n" (id 4)

    ids, mask = tok.tokenize(TASK, state)
    assert ids.shape == mask.shape == (48,) and ids.dtype == np.int32 and mask.dtype == bool
    assert len(want05) == 48 and mask.all()  # the π0.5 string fills max_len=48 exactly
    np.testing.assert_array_equal(ids, want05)

    ids, mask = tok.tokenize(TASK)
    np.testing.assert_array_equal(ids[: len(want0)], want0)
    assert (ids[len(want0) :] == 0).all()
    np.testing.assert_array_equal(mask, np.arange(48) < len(want0))


def test_libero_policy_prompt_reproduced(fx, tok, sp):
    """openpi's LIBERO policy (pi05_libero: discrete_state_input=False) tokenised the prompt in π0
    format with the stand-in tokenizer; the state does not enter the prompt."""
    ref = np.load(fx / "reference_policy_libero.npz")
    prompt, want_ids, want_mask = (
        str(ref["example/prompt"]),
        ref["model_input/tokenized_prompt"],
        ref["model_input/tokenized_prompt_mask"],
    )
    assert want_ids.max() < sp.get_piece_size() == 400  # ids of the stand-in, not of the 2048-vocab model
    assert sp.decode(want_ids[want_mask].tolist()) == prompt + "\n"
    ids, mask = tok.tokenize(prompt)
    np.testing.assert_array_equal(ids, want_ids)
    np.testing.assert_array_equal(mask, want_mask)
    assert mask.sum() == 27
    # Not the π0.5 discrete-state format (neither with the raw nor the normalised model-input state).
    for state in (ref["example/observation/state"], ref["model_input/state"][:8]):
        assert not np.array_equal(tok.tokenize(prompt, state)[0], want_ids)


def test_padding_and_mask(fx, sp):
    tok = PaligemmaTokenizer(fx / "stand_in_tokenizer.model", max_len=12)
    ids, mask = tok.tokenize("go")
    want = sp.encode("go", add_bos=True) + sp.encode("\n")
    assert len(want) < 12
    np.testing.assert_array_equal(ids, want + [0] * (12 - len(want)))
    np.testing.assert_array_equal(mask, [True] * len(want) + [False] * (12 - len(want)))


def test_truncation_logs_a_warning(fx, tok, ref_format, caplog):
    state = np.asarray(ref_format["state"], np.float32)
    full = tok.encode(TASK, state)
    assert len(full) == 48
    with caplog.at_level(logging.WARNING, logger="mint_jax.models.paligemma_prompt"):
        tok.tokenize(TASK, state)  # exact fit: no warning
        assert not caplog.records
        short = PaligemmaTokenizer(fx / "stand_in_tokenizer.model", max_len=47)
        ids, mask = short.tokenize(TASK, state)
    np.testing.assert_array_equal(ids, full[:47])
    assert ids.shape == (47,) and mask.all()
    assert len(caplog.records) == 1 and caplog.records[0].levelno == logging.WARNING
    msg = caplog.records[0].getMessage()
    assert "48 tokens" in msg and "max_len=47" in msg and "truncating" in msg


def test_state_bins():
    edges = np.linspace(-1, 1, 257)[:-1]
    np.testing.assert_array_equal(discretize_state(edges), np.arange(256))  # an edge opens its bin
    np.testing.assert_array_equal(discretize_state(np.nextafter(edges, -np.inf)), np.arange(256) - 1)
    np.testing.assert_array_equal(discretize_state(np.nextafter(edges[1:], np.inf)), np.arange(1, 256))
    vals = np.array(
        [
            -1.0,
            1.0,
            0.999,
            np.float32(0.999),
            1.5,
            -2.0,
            np.nextafter(-1.0, -2),
            np.nextafter(1.0, 0),
            0.0,
            -0.5,
            0.25,
            1 - 1 / 128,
            np.nextafter(1 - 1 / 128, 0),
        ]
    )
    np.testing.assert_array_equal(discretize_state(vals), [0, 255, 255, 255, 255, -1, -1, 255, 128, 64, 160, 255, 254])
    # float32 input bins exactly as openpi's np.digitize on the float32 array does.
    rng = np.random.default_rng(0)
    x32 = rng.uniform(-1.2, 1.2, 4096).astype(np.float32)
    np.testing.assert_array_equal(discretize_state(x32), np.digitize(x32, bins=edges) - 1)


def test_clean_prompt():
    assert clean_prompt("  pick_up the\nbowl \n") == "pick up the bowl"
    assert clean_prompt(b"put_it\nthere ") == "put it there"
    assert clean_prompt(np.asarray("open the drawer")) == "open the drawer"


def test_batch(tok, ref_format):
    state = np.asarray(ref_format["state"], np.float32)
    prompts = [TASK, "put the bowl on the plate", b"open_the drawer"]
    states = np.stack([state, -state, np.zeros_like(state)])
    ids, mask = tok.tokenize_batch(prompts, states)
    assert ids.shape == mask.shape == (3, 48) and ids.dtype == np.int32 and mask.dtype == bool
    for i, (p, s) in enumerate(zip(prompts, states)):
        one_ids, one_mask = tok.tokenize(p, s)
        np.testing.assert_array_equal(ids[i], one_ids)
        np.testing.assert_array_equal(mask[i], one_mask)
    ids0, mask0 = tok.tokenize_batch(prompts)
    np.testing.assert_array_equal(ids0[1], tok.tokenize(prompts[1])[0])
    assert (mask0.sum(1) < mask.sum(1)).all()  # π0 prompts carry no state text
    with pytest.raises(PaligemmaPromptError, match="3 prompts but 2 states"):
        tok.tokenize_batch(prompts, states[:2])


def test_model_file_errors(tmp_path):
    missing = tmp_path / "nope.model"
    with pytest.raises(PaligemmaPromptError, match=f"{re.escape(str(missing))}: no such SentencePiece model file"):
        PaligemmaTokenizer(missing)
    with pytest.raises(PaligemmaPromptError, match=f"{re.escape(str(tmp_path))}: is a directory"):
        PaligemmaTokenizer(tmp_path)
    bad = tmp_path / "bad.model"
    bad.write_bytes(b"this is not a sentencepiece model")
    with pytest.raises(PaligemmaPromptError, match=f"{re.escape(str(bad))}: not a SentencePiece model"):
        PaligemmaTokenizer(bad)
    assert issubclass(PaligemmaPromptError, MintError)


def test_input_errors(tok):
    with pytest.raises(PaligemmaPromptError, match="max_len must be at least 1"):
        PaligemmaTokenizer(tok.path, max_len=0)
    with pytest.raises(PaligemmaPromptError, match=r"state must be a 1-D numeric vector, got shape \(2, 4\)"):
        tok.tokenize(TASK, np.zeros((2, 4)))
    with pytest.raises(PaligemmaPromptError, match="prompt must be a string, got int"):
        tok.tokenize(3)
