"""PaliGemma prompt tokenisation as openpi's `PaligemmaTokenizer.tokenize` does it, for π0.5 (state
as text) and π0 (no state), from a SentencePiece model file (the PaliGemma tokenizer).

Letters: B batch, S state dim, T max_len (token slots).

    tok = PaligemmaTokenizer("paligemma_tokenizer.model", max_len=48)
    tokens_T, mask_T = tok.tokenize("pick up the bowl", state_S)            # π0.5; state=None: π0
    tokens_BT, mask_BT = tok.tokenize_batch(prompts, states_BS)            # host-side numpy, int32 / bool

Text is cleaned as `prompt.strip().replace("_", " ").replace("\\n", " ")`, then:

    π0.5  encode(f"Task: {text}, State: {state_str};\\nAction: ", add_bos=True)      (no EOS)
          state_str: the state (already normalised to [-1, 1]) digitised into 256 bins over [-1, 1],
          `np.digitize(state, np.linspace(-1, 1, 257)[:-1]) - 1`, space-separated; below -1 gives -1,
          1 and above give 255
    π0    encode(text, add_bos=True) + encode("\\n")   ("\\n" alone: the start-of-answer token)

Ids are right-padded with 0 (mask False) to T; a longer prompt is cut to T with a logged warning,
as openpi does. Checked against the strings openpi fed to sentencepiece
(`fixtures/openpi_pi05_tiny/reference_prompt_format.json`) and the `tokenized_prompt` /
`tokenized_prompt_mask` of openpi's LIBERO policy (`reference_policy_libero.npz`, π0 format, built
with `stand_in_tokenizer.model`) in `tests/test_paligemma_prompt.py`.
"""

from __future__ import annotations

import logging
import os
import pathlib
from collections.abc import Sequence

import numpy as np

from mint_jax.errors import MintError

log = logging.getLogger(__name__)

STATE_BINS = 256
PAD_ID = 0


class PaligemmaPromptError(MintError):
    """The SentencePiece model file cannot be used, or a prompt / state has the wrong form."""


def clean_prompt(prompt) -> str:
    """openpi's cleaning: strip, '_' -> ' ', newline -> ' '. Accepts str, bytes and 0-d numpy strings."""
    if isinstance(prompt, np.ndarray) and prompt.ndim == 0:
        prompt = prompt.item()
    if isinstance(prompt, (bytes, np.bytes_)):
        prompt = prompt.decode("utf-8")
    if not isinstance(prompt, str):
        raise PaligemmaPromptError(f"prompt must be a string, got {type(prompt).__name__}: {prompt!r:.80}")
    return prompt.strip().replace("_", " ").replace("\n", " ")


def discretize_state(state_S) -> np.ndarray:
    """(S,) state in [-1, 1] -> (S,) int64 bin ids in [0, 255]; values below -1 give -1, 1 and above 255."""
    state_S = np.asarray(state_S)
    if state_S.ndim != 1 or not np.issubdtype(state_S.dtype, np.number):
        raise PaligemmaPromptError(
            f"state must be a 1-D numeric vector, got shape {state_S.shape} dtype {state_S.dtype}"
        )
    # float64 holds every float32/float16 value exactly, so the bins compare as openpi's do.
    edges = np.linspace(-1.0, 1.0, STATE_BINS + 1)[:-1]
    return np.digitize(state_S.astype(np.float64), bins=edges) - 1


def sentencepiece_calls(prompt, state_S=None) -> list[tuple[str, bool, bool]]:
    """The (text, add_bos, add_eos) encode calls whose ids, concatenated, are the prompt's tokens."""
    text = clean_prompt(prompt)
    if state_S is None:
        return [(text, True, False), ("\n", False, False)]
    state_str = " ".join(str(int(v)) for v in discretize_state(state_S))
    return [(f"Task: {text}, State: {state_str};\nAction: ", True, False)]


class PaligemmaTokenizer:
    """openpi's `PaligemmaTokenizer` over a local SentencePiece model file."""

    def __init__(self, model_path: str | os.PathLike, max_len: int = 48):
        import sentencepiece

        path = pathlib.Path(model_path)
        if not path.exists():
            raise PaligemmaPromptError(
                f"{path}: no such SentencePiece model file (PaliGemma's is gs://big_vision/paligemma_tokenizer.model)"
            )
        if path.is_dir():
            raise PaligemmaPromptError(f"{path}: is a directory, not a SentencePiece model file")
        try:
            self._sp = sentencepiece.SentencePieceProcessor(model_file=str(path))
        except (RuntimeError, OSError) as e:
            raise PaligemmaPromptError(f"{path}: not a SentencePiece model ({e})") from None
        if int(max_len) < 1:
            raise PaligemmaPromptError(f"max_len must be at least 1, got {max_len}")
        self.path, self.max_len = path, int(max_len)

    @property
    def vocab_size(self) -> int:
        return self._sp.get_piece_size()

    def encode(self, prompt, state_S=None) -> list[int]:
        """Untruncated, unpadded ids (BOS first) of the π0.5 (state given) or π0 (state None) prompt."""
        ids: list[int] = []
        for text, bos, eos in sentencepiece_calls(prompt, state_S):
            ids += self._sp.encode(text, add_bos=bos, add_eos=eos)
        return ids

    def tokenize(self, prompt, state_S=None) -> tuple[np.ndarray, np.ndarray]:
        """-> tokens (T,) int32 right-padded with 0, mask (T,) bool; longer prompts are truncated to T."""
        ids = self.encode(prompt, state_S)
        if len(ids) > self.max_len:
            log.warning(
                "prompt is %d tokens, more than max_len=%d: truncating (as openpi does; raise "
                "max_token_len if this happens often): %.80r",
                len(ids),
                self.max_len,
                clean_prompt(prompt),
            )
            ids = ids[: self.max_len]
        tokens_T = np.full((self.max_len,), PAD_ID, np.int32)
        tokens_T[: len(ids)] = ids
        mask_T = np.zeros((self.max_len,), bool)
        mask_T[: len(ids)] = True
        return tokens_T, mask_T

    def tokenize_batch(self, prompts: Sequence, states_BS=None) -> tuple[np.ndarray, np.ndarray]:
        """-> tokens (B, T) int32, mask (B, T) bool. `states_BS`: None (π0) or one state per prompt (π0.5)."""
        if states_BS is not None and len(states_BS) != len(prompts):
            raise PaligemmaPromptError(f"{len(prompts)} prompts but {len(states_BS)} states")
        tokens_BT = np.zeros((len(prompts), self.max_len), np.int32)
        mask_BT = np.zeros((len(prompts), self.max_len), bool)
        for i, p in enumerate(prompts):
            tokens_BT[i], mask_BT[i] = self.tokenize(p, None if states_BS is None else states_BS[i])
        return tokens_BT, mask_BT
