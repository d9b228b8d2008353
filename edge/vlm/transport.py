"""One HTTP call with hard limits: connect and read timeouts, a response size cap, typed failures."""

from __future__ import annotations

import json
import threading
from pathlib import Path

import requests

from edge.config.schema import VLMConfig
from edge.vlm.protocol import BadAnswer


def api_key(cfg: VLMConfig) -> str | None:
    """From the environment variable, else the key file; never logged."""
    import os

    key = os.environ.get(cfg.api_key_env)
    if key:
        return key.strip()
    if cfg.api_key_file:
        path = Path(cfg.api_key_file)
        if not path.is_file():
            raise FileNotFoundError(f"vlm.api_key_file: {path} does not exist")
        return path.read_text().strip()
    return None


class Transport:
    """Thread-safe: one requests.Session per worker thread."""

    def __init__(self, cfg: VLMConfig):
        self.cfg = cfg
        self.url = cfg.base_url.rstrip("/") + "/v1/chat/completions"
        key = api_key(cfg)
        self._headers = {"Content-Type": "application/json"}
        if key:
            self._headers["Authorization"] = f"Bearer {key}"
        self._local = threading.local()

    def _session(self) -> requests.Session:
        s = getattr(self._local, "session", None)
        if s is None:
            s = requests.Session()
            self._local.session = s
        return s

    def post(self, body: dict, read_timeout: float) -> dict:
        cfg = self.cfg
        try:
            resp = self._session().post(
                self.url,
                data=json.dumps(body),
                headers=self._headers,
                stream=True,
                timeout=(cfg.connect_timeout_s, max(0.01, min(cfg.timeout_s, read_timeout))),
                verify=cfg.verify_tls,
            )
        except requests.exceptions.ConnectTimeout:
            raise BadAnswer("timeout", "connect") from None
        except requests.exceptions.ReadTimeout:
            raise BadAnswer("timeout", "read") from None
        except requests.exceptions.SSLError as exc:
            raise BadAnswer("tls", type(exc).__name__) from None
        except requests.exceptions.ConnectionError as exc:
            raise BadAnswer("unreachable", type(exc).__name__) from None
        with resp:
            if resp.status_code != 200:
                raise BadAnswer(f"http_{resp.status_code}")
            declared = resp.headers.get("Content-Length")
            if declared and declared.isdigit() and int(declared) > cfg.max_body_bytes:
                raise BadAnswer("too_large", f"{declared} bytes")
            chunks, size = [], 0
            try:
                for chunk in resp.iter_content(65536):
                    size += len(chunk)
                    if size > cfg.max_body_bytes:
                        raise BadAnswer("too_large", f"over {cfg.max_body_bytes} bytes")
                    chunks.append(chunk)
            except requests.exceptions.ChunkedEncodingError:
                raise BadAnswer("truncated") from None
            except requests.exceptions.ConnectionError as exc:
                kind = "timeout" if "timed out" in str(exc).lower() else "truncated"
                raise BadAnswer(kind) from None
            raw = b"".join(chunks)
        if declared and declared.isdigit() and len(raw) < int(declared):
            raise BadAnswer("truncated", f"{len(raw)} of {declared} bytes")
        try:
            data = json.loads(raw)
        except (json.JSONDecodeError, UnicodeDecodeError):
            raise BadAnswer("non_json") from None
        if not isinstance(data, dict):
            raise BadAnswer("missing_field", "top level is not an object")
        return data
