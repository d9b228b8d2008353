"""CLIP's BPE tokenizer against token ids produced by open_clip 4.3.0's SimpleTokenizer."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from edge.perception.tokenizer import CONTEXT_LENGTH, VOCAB_FILE, ClipTokenizer, default_tokenizer

# Reference ids: open_clip 4.3.0 (open_clip/tokenizer.py, SimpleTokenizer()(text)), cut after the end token.
REFERENCE = {
    "a photo of a cat": [49406, 320, 1125, 539, 320, 2368, 49407],
    "A Photo   of a CAT!": [49406, 320, 1125, 539, 320, 2368, 256, 49407],
    "the couch's left arm, near 2 lamps": [49406, 518, 12724, 568, 1823, 4793, 267, 2252, 273, 23424, 49407],
    "it's a TV-stand (oak) & a café chair": [
        49406, 585, 568, 320, 1583, 268, 2087, 263, 7221, 264, 261, 320, 15304, 4269, 49407,
    ],
    "potted plant": [49406, 48581, 3912, 49407],
    "washing machine": [49406, 13029, 4169, 49407],
    "a red sofa next to the window; 3.5m away": [
        49406, 320, 736, 15723, 1131, 531, 518, 4879, 282, 274, 269, 276, 332, 1520, 49407,
    ],
    "日本の椅子": [49406, 39121, 44353, 21575, 162, 97, 227, 35751, 494, 49407],
    # Marker strings inside a text stay text: they cannot end the sequence early.
    "<|startoftext|> hi <|endoftext|>": [
        49406, 27, 347, 993, 6659, 4160, 91, 285, 1883, 27, 347, 40786, 4160, 91, 285, 49407,
    ],
    "chair": [49406, 4269, 49407],
}  # fmt: skip


def test_the_issue_sequence_exactly():
    ids = default_tokenizer().tokenize("a photo of a cat")
    assert ids.shape == (1, 77) and ids.dtype == np.int64
    assert ids[0, :7].tolist() == [49406, 320, 1125, 539, 320, 2368, 49407]
    assert not ids[0, 7:].any()


def test_matches_open_clip_on_punctuation_case_numbers_and_unicode():
    tok = default_tokenizer()
    for text, want in REFERENCE.items():
        got = tok.tokenize(text)[0]
        assert got[: len(want)].tolist() == want, text
        assert not got[len(want) :].any(), text


def test_long_text_is_cut_to_77_and_still_ends_with_the_end_token():
    ids = default_tokenizer().tokenize("the small wooden bedside table " * 20)[0]
    # open_clip: 75 content tokens (the phrase's 5 ids repeated), then the end token
    assert ids[0] == 49406 and ids[-1] == 49407
    assert ids[1:76].tolist() == [518, 2442, 9057, 47473, 2175] * 15


def test_vocabulary_size_and_markers():
    tok = ClipTokenizer(VOCAB_FILE)
    assert len(tok.encoder) == 49408
    assert (tok.sot, tok.eot) == (49406, 49407)


@settings(max_examples=60, deadline=None)
@given(st.text(max_size=120))
def test_any_text_gives_a_well_formed_sequence(text):
    ids = default_tokenizer().tokenize([text, text])
    assert ids.shape == (2, CONTEXT_LENGTH)
    row = ids[0]
    assert (ids[0] == ids[1]).all()  # deterministic
    assert row[0] == 49406
    end = int(np.flatnonzero(row == 49407)[0])
    assert (row[1:end] < 49406).all() and (row[1:end] >= 0).all()  # markers only at the ends
    assert not row[end + 1 :].any()  # zero padding after the end token
