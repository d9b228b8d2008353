"""CLIP's byte-level BPE tokenizer: text -> 77 token ids, exactly as CLIP ViT-B/32 was trained.

Ids: 49406 start of text, 49407 end of text (the text tower pools at the first occurrence of the
largest id), 0 padding. The merge list is vendored (``data/README.md``: origin and MIT licence).
Text is cleaned the way CLIP does it (HTML entities unescaped twice, Unicode NFC, whitespace
collapsed, lower-cased) except for ftfy's mojibake repair, which only changes text that was
mis-decoded on its way here.
"""

from __future__ import annotations

import gzip
import html
import unicodedata
from functools import lru_cache
from itertools import pairwise
from pathlib import Path

import numpy as np
import regex

VOCAB_FILE = Path(__file__).parent / "data" / "bpe_simple_vocab_16e6.txt.gz"
CONTEXT_LENGTH = 77
N_MERGES = 49152 - 256 - 2
SOT, EOT = "<|startoftext|>", "<|endoftext|>"

_PATTERN = regex.compile(
    r"""'s|'t|'re|'ve|'m|'ll|'d|[\p{L}]+|[\p{N}]|[^\s\p{L}\p{N}]+""",
    regex.IGNORECASE,
)


@lru_cache(maxsize=1)
def byte_alphabet() -> dict[int, str]:
    """Every byte mapped to a printable character (printable Latin-1 bytes map to themselves), so
    BPE works on strings without whitespace or control characters."""
    keep = [*range(ord("!"), ord("~") + 1), *range(ord("¡"), ord("¬") + 1), *range(ord("®"), ord("ÿ") + 1)]
    table = {b: chr(b) for b in keep}
    extra = 0
    for b in range(256):
        if b not in table:
            table[b] = chr(256 + extra)
            extra += 1
    return table


def _clean(text: str) -> str:
    text = html.unescape(html.unescape(unicodedata.normalize("NFC", text)))
    return " ".join(text.split()).strip().lower()


def _pairs(word: tuple[str, ...]) -> set[tuple[str, str]]:
    return set(pairwise(word))


class ClipTokenizer:
    def __init__(self, vocab_file: Path = VOCAB_FILE):
        with gzip.open(vocab_file, "rt", encoding="utf-8") as f:
            lines = f.read().split("\n")
        merges = [tuple(line.split()) for line in lines[1 : N_MERGES + 1]]
        symbols = list(byte_alphabet().values())
        symbols += [s + "</w>" for s in symbols]
        symbols += ["".join(m) for m in merges]
        symbols += [SOT, EOT]
        self.encoder = {s: i for i, s in enumerate(symbols)}
        self.ranks = {m: i for i, m in enumerate(merges)}
        self.sot, self.eot = self.encoder[SOT], self.encoder[EOT]
        # Marker strings inside a text are plain text (as in open_clip): a user's description can
        # never end the sequence early or move the tower's pooling position.
        self._cache: dict[str, list[str]] = {}

    def _bpe(self, token: str) -> list[str]:
        """Merge the characters of one pre-token by rank, lowest first, until no pair is known."""
        if token in self._cache:
            return self._cache[token]
        word = (*token[:-1], token[-1] + "</w>")
        pairs = _pairs(word)
        while pairs:
            best = min(pairs, key=lambda p: self.ranks.get(p, float("inf")))
            if best not in self.ranks:
                break
            first, second = best
            merged: list[str] = []
            i = 0
            while i < len(word):
                if i < len(word) - 1 and word[i] == first and word[i + 1] == second:
                    merged.append(first + second)
                    i += 2
                else:
                    merged.append(word[i])
                    i += 1
            word = tuple(merged)
            pairs = _pairs(word) if len(word) > 1 else set()
        out = list(word)
        self._cache[token] = out
        return out

    def encode(self, text: str) -> list[int]:
        """Token ids of ``text`` without start/end markers."""
        alphabet = byte_alphabet()
        ids: list[int] = []
        for piece in _PATTERN.findall(_clean(text)):
            mapped = "".join(alphabet[b] for b in piece.encode("utf-8"))
            ids.extend(self.encoder[s] for s in self._bpe(mapped))
        return ids

    def tokenize(self, texts: list[str] | str, context_length: int = CONTEXT_LENGTH) -> np.ndarray:
        """(B, 77) int64: start, tokens, end, zero padding. Too-long texts are cut and still end
        with the end token (what open_clip does; OpenAI's clip with truncate=True)."""
        if isinstance(texts, str):
            texts = [texts]
        out = np.zeros((len(texts), context_length), dtype=np.int64)
        for row, text in enumerate(texts):
            ids = [self.sot, *self.encode(text), self.eot]
            if len(ids) > context_length:
                ids = ids[:context_length]
                ids[-1] = self.eot
            out[row, : len(ids)] = ids
        return out


@lru_cache(maxsize=1)
def default_tokenizer() -> ClipTokenizer:
    return ClipTokenizer()
