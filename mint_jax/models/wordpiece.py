"""BERT WordPiece tokenisation from a HF `tokenizer.json` (pure Python; no `tokenizers` dependency).

    tok = WordPieceTokenizer.from_dir("path/with/tokenizer.json")
    ids, mask = tok.encode_batch(["pick up the bowl"], max_len=32)    # [CLS] ... [SEP], right-padded

Implements what `BertNormalizer` + `BertPreTokenizer` + `WordPiece` + the `[CLS] A [SEP]` template
do: clean text (drop control chars, whitespace -> space), space around CJK ideographs, lowercase
and strip accents (NFD, drop combining marks) when configured, split on whitespace and punctuation,
then greedy longest-match-first word pieces with the `##` continuation prefix (`[UNK]` for a word
with no match or longer than `max_input_chars_per_word`).
"""

from __future__ import annotations

import json
import pathlib
import unicodedata

import numpy as np

from mint_jax.errors import MintError
from mint_jax.models.byte_text import PromptTooLongError


class TokenizerFileError(MintError):
    pass


def _is_punct(ch: str) -> bool:
    cp = ord(ch)
    if 33 <= cp <= 47 or 58 <= cp <= 64 or 91 <= cp <= 96 or 123 <= cp <= 126:
        return True
    return unicodedata.category(ch).startswith("P")


def _is_cjk(cp: int) -> bool:
    return (
        0x4E00 <= cp <= 0x9FFF
        or 0x3400 <= cp <= 0x4DBF
        or 0x20000 <= cp <= 0x2A6DF
        or 0x2A700 <= cp <= 0x2B73F
        or 0x2B740 <= cp <= 0x2B81F
        or 0x2B820 <= cp <= 0x2CEAF
        or 0xF900 <= cp <= 0xFAFF
        or 0x2F800 <= cp <= 0x2FA1F
    )


def _is_control(ch: str) -> bool:
    if ch in "\t\n\r":
        return False
    return unicodedata.category(ch) in ("Cc", "Cf")


def _is_whitespace(ch: str) -> bool:
    return ch in " \t\n\r" or unicodedata.category(ch) == "Zs"


class WordPieceTokenizer:
    def __init__(
        self,
        vocab: dict[str, int],
        *,
        lowercase: bool = True,
        strip_accents: bool | None = None,
        clean_text: bool = True,
        handle_chinese_chars: bool = True,
        unk: str = "[UNK]",
        cls: str = "[CLS]",
        sep: str = "[SEP]",
        pad_id: int = 0,
        prefix: str = "##",
        max_chars: int = 100,
    ):
        self.vocab = vocab
        self.lowercase = lowercase
        self.strip_accents = lowercase if strip_accents is None else strip_accents
        self.clean_text, self.cjk = clean_text, handle_chinese_chars
        self.prefix, self.max_chars = prefix, max_chars
        for t in (unk, cls, sep):
            if t not in vocab:
                raise TokenizerFileError(f"special token {t!r} is not in the vocabulary")
        self.unk_id, self.cls_id, self.sep_id, self.pad_id = vocab[unk], vocab[cls], vocab[sep], pad_id

    @staticmethod
    def from_dir(path) -> WordPieceTokenizer:
        p = pathlib.Path(path)
        f = p / "tokenizer.json" if p.is_dir() else p
        try:
            d = json.loads(f.read_text())
        except FileNotFoundError:
            raise TokenizerFileError(f"{f}: no such tokenizer file") from None
        except (OSError, json.JSONDecodeError) as e:
            raise TokenizerFileError(f"{f}: unreadable tokenizer.json ({e})") from None
        model, norm = d.get("model") or {}, d.get("normalizer") or {}
        if model.get("type") != "WordPiece":
            raise TokenizerFileError(f"{f}: model type {model.get('type')!r}, only WordPiece (BERT) is supported")
        if norm and norm.get("type") != "BertNormalizer":
            raise TokenizerFileError(f"{f}: normalizer {norm.get('type')!r}, only BertNormalizer is supported")
        pad = (d.get("padding") or {}).get("pad_id", 0)
        return WordPieceTokenizer(
            model["vocab"],
            lowercase=norm.get("lowercase", True),
            strip_accents=norm.get("strip_accents"),
            clean_text=norm.get("clean_text", True),
            handle_chinese_chars=norm.get("handle_chinese_chars", True),
            unk=model.get("unk_token", "[UNK]"),
            pad_id=pad,
            prefix=model.get("continuing_subword_prefix", "##"),
            max_chars=model.get("max_input_chars_per_word", 100),
        )

    # ------------------------------------------------------------------
    def normalize(self, text: str) -> str:
        out = []
        for ch in text:
            cp = ord(ch)
            if self.clean_text:
                if cp == 0 or cp == 0xFFFD or _is_control(ch):
                    continue
                if _is_whitespace(ch):
                    ch = " "
            if self.cjk and _is_cjk(cp):
                out.append(f" {ch} ")
            else:
                out.append(ch)
        s = "".join(out)
        if self.strip_accents:
            s = "".join(c for c in unicodedata.normalize("NFD", s) if unicodedata.category(c) != "Mn")
        if self.lowercase:
            s = s.lower()
        return s

    def pre_tokenize(self, text: str) -> list[str]:
        words, cur = [], []
        for ch in text:
            if _is_whitespace(ch):
                if cur:
                    words.append("".join(cur))
                    cur = []
            elif _is_punct(ch):
                if cur:
                    words.append("".join(cur))
                    cur = []
                words.append(ch)
            else:
                cur.append(ch)
        if cur:
            words.append("".join(cur))
        return words

    def word_pieces(self, word: str) -> list[int]:
        if len(word) > self.max_chars:
            return [self.unk_id]
        ids, start = [], 0
        while start < len(word):
            end, found = len(word), None
            while start < end:
                piece = word[start:end] if start == 0 else self.prefix + word[start:end]
                if piece in self.vocab:
                    found = self.vocab[piece]
                    break
                end -= 1
            if found is None:
                return [self.unk_id]
            ids.append(found)
            start = end
        return ids

    def encode(self, text) -> list[int]:
        """`[CLS] pieces [SEP]` ids of one text."""
        if isinstance(text, (bytes, np.bytes_)):
            text = text.decode("utf-8")
        ids = [self.cls_id]
        for w in self.pre_tokenize(self.normalize(str(text))):
            ids.extend(self.word_pieces(w))
        return ids + [self.sep_id]

    def encode_batch(self, texts, max_len: int) -> tuple[np.ndarray, np.ndarray]:
        """-> ids (B, max_len) int32 right-padded, mask (B, max_len) bool. Too long raises (no truncation)."""

        out = np.full((len(texts), max_len), self.pad_id, np.int32)
        mask = np.zeros((len(texts), max_len), bool)
        for i, t in enumerate(texts):
            ids = self.encode(t)
            if len(ids) > max_len:
                raise PromptTooLongError(
                    f"language instruction {i} is {len(ids)} word pieces with [CLS]/[SEP], "
                    f"the policy's context holds max_text_len={max_len}: {str(t)[:80]!r}"
                )
            out[i, : len(ids)] = ids
            mask[i, : len(ids)] = True
        return out, mask
