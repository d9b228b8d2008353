"""OpenAI-compatible chat completions: build request bodies, parse answers into probabilities.

Nothing from the server is executed: bodies are parsed as JSON and read field by field; every
way an answer can be unusable raises BadAnswer with a short ``kind`` that telemetry counts.
"""

from __future__ import annotations

import base64
import math
from typing import Any

import cv2
import numpy as np


class BadAnswer(Exception):
    def __init__(self, kind: str, detail: str = ""):
        super().__init__(f"{kind}: {detail}" if detail else kind)
        self.kind = kind
        self.detail = detail


def image_url(rgb: np.ndarray, max_side: int, quality: int) -> str:
    """An RGB image as a base64 JPEG data URL, downscaled to ``max_side``."""
    h, w = rgb.shape[:2]
    scale = min(1.0, max_side / max(h, w))
    img = (
        rgb
        if scale >= 1.0
        else cv2.resize(rgb, (round(w * scale), round(h * scale)), interpolation=cv2.INTER_AREA)
    )
    ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(img[..., ::-1]), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ValueError("could not encode image as JPEG")
    return "data:image/jpeg;base64," + base64.b64encode(buf.tobytes()).decode("ascii")


def chat_body(
    model: str, system: str, text: str, images: list[str], max_tokens: int, top_logprobs: int
) -> dict:
    content: list[dict[str, Any]] = [{"type": "text", "text": text}]
    content += [{"type": "image_url", "image_url": {"url": url}} for url in images]
    body: dict[str, Any] = {
        "model": model,
        "messages": [{"role": "system", "content": system}, {"role": "user", "content": content}],
        "max_tokens": max_tokens,
        "temperature": 0,
    }
    if top_logprobs > 0:
        body["logprobs"] = True
        body["top_logprobs"] = top_logprobs
    return body


def message_text(resp: Any) -> str:
    try:
        text = resp["choices"][0]["message"]["content"]
    except (KeyError, IndexError, TypeError):
        raise BadAnswer("missing_field", "choices[0].message.content") from None
    if not isinstance(text, str):
        raise BadAnswer("missing_field", "choices[0].message.content is not text")
    return text


def first_token_logprobs(resp: Any) -> dict[str, float] | None:
    """{token text: logprob} for the first generated token, or None when the server sent none."""
    try:
        entries = resp["choices"][0]["logprobs"]["content"]
    except (KeyError, IndexError, TypeError):
        return None
    if not isinstance(entries, list) or not entries or not isinstance(entries[0], dict):
        return None
    first = entries[0]
    out: dict[str, float] = {}
    for alt in first.get("top_logprobs") or [first]:
        tok, lp = (
            alt.get("token") if isinstance(alt, dict) else None,
            alt.get("logprob") if isinstance(alt, dict) else None,
        )
        if isinstance(tok, str) and isinstance(lp, (int, float)) and math.isfinite(lp):
            key = tok.strip().lstrip("Ġ▁").lower()
            out[key] = max(out.get(key, -math.inf), float(lp))
    return out or None


def _softmax(lps: list[float]) -> list[float]:
    m = max(lps)
    e = [math.exp(x - m) for x in lps]
    s = sum(e)
    return [x / s for x in e]


def yes_probability(resp: Any) -> tuple[float, str]:
    """Perception_PR: softmax over the Yes/No first-token logprobs, else parsed from the text."""
    lps = first_token_logprobs(resp)
    if lps and ("yes" in lps or "no" in lps):
        p_yes, _ = _softmax([lps.get("yes", -1e9), lps.get("no", -1e9)])
        return p_yes, "logprobs"
    words = message_text(resp).strip().lower().lstrip("*\"' ").split()
    if words and words[0].startswith("yes"):
        return 1.0, "text"
    if words and words[0].startswith("no"):
        return 0.0, "text"
    raise BadAnswer("unparseable", "expected Yes or No")


def letter_probabilities(resp: Any, letters: list[str]) -> tuple[list[float], str]:
    """A probability per marker letter: softmax over the letters' first-token logprobs, else
    one-hot from the text. A letter that names no marker is a bad answer."""
    lps = first_token_logprobs(resp)
    keys = [c.lower() for c in letters]
    if lps and any(k in lps for k in keys):
        return _softmax([lps.get(k, -1e9) for k in keys]), "logprobs"
    text = message_text(resp).strip().lstrip("*\"'([ ")
    if not text:
        raise BadAnswer("unparseable", "empty answer")
    first = text[0].upper()
    if first not in letters:
        raise BadAnswer("wrong_letter", f"{first!r} is not one of {''.join(letters)}")
    return [1.0 if c == first else 0.0 for c in letters], "text"
