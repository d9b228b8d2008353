"""A real local HTTP server speaking the OpenAI chat-completions API, with scripted faults.

Bound to 127.0.0.1 on an ephemeral port; every behaviour is bounded in time and size.
"""

from __future__ import annotations

import json
import socket
import struct
import threading
import time
from collections import defaultdict, deque
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer


def stage_of(body: dict) -> str:
    system = body["messages"][0]["content"]
    if "single letter" in system:
        return "select"
    if "top-down map" in system:
        return "frontier"
    if "Yes or No" in system:
        return "gate"
    return "caption"


def completion(text: str, top: list[tuple[str, float]] | None) -> dict:
    choice: dict = {"index": 0, "message": {"role": "assistant", "content": text}, "finish_reason": "stop"}
    if top is not None:
        choice["logprobs"] = {
            "content": [
                {
                    "token": top[0][0],
                    "logprob": top[0][1],
                    "top_logprobs": [{"token": t, "logprob": lp} for t, lp in top],
                }
            ]
        }
    return {"id": "x", "object": "chat.completion", "choices": [choice]}


GOOD = {
    "caption": completion("A kitchen with a stove to the left.", None),
    "gate": completion("Yes", [("Yes", -0.2), ("No", -1.8)]),
    "frontier": completion("Yes", [("Yes", -0.1), ("No", -2.4)]),
    "select": completion("B", [("B", -0.3), ("A", -1.5), ("C", -2.5)]),
}


class FakeVLM:
    def __init__(self):
        self.plan: dict[str, deque] = defaultdict(deque)
        self.default: dict[str, str] = {}
        self.requests: list[dict] = []
        self.lock = threading.Lock()
        owner = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"

            def log_message(self, *a):  # quiet
                pass

            def do_POST(self):
                n = int(self.headers.get("Content-Length", "0"))
                body = json.loads(self.rfile.read(n))
                with owner.lock:
                    owner.requests.append({"path": self.path, "headers": dict(self.headers), "body": body})
                    st = stage_of(body)
                    q = owner.plan[st]
                    how = q.popleft() if q else owner.default.get(st, owner.default.get("*", "ok"))
                owner.respond(self, st, how)

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.server.daemon_threads = True
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}"
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.server.shutdown()
        self.server.server_close()

    def stage_requests(self, stage: str) -> list[dict]:
        return [r for r in self.requests if stage_of(r["body"]) == stage]

    @staticmethod
    def _send(h, status: int, payload: bytes, length: int | None = None):
        h.send_response(status)
        h.send_header("Content-Type", "application/json")
        h.send_header("Content-Length", str(len(payload) if length is None else length))
        h.end_headers()
        h.wfile.write(payload)
        h.wfile.flush()

    def respond(self, h, stage: str, how: str):
        if how.startswith("delay:"):
            time.sleep(min(float(how.split(":")[1]), 5.0))
            how = "ok"
        if how == "ok":
            self._send(h, 200, json.dumps(GOOD[stage]).encode())
        elif how.startswith("http_"):
            self._send(h, int(how[5:]), b'{"error": "boom"}')
        elif how == "reset":
            h.connection.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
            h.connection.close()
            h.close_connection = True
        elif how == "malformed":
            self._send(h, 200, b'{"choices": [ not json')
        elif how == "truncated":
            payload = json.dumps(GOOD[stage]).encode()
            self._send(h, 200, payload[:20], length=len(payload))
            h.close_connection = True
        elif how == "huge":
            self._send(h, 200, b" " * 2_000_000)
        elif how == "missing":
            self._send(h, 200, b'{"id": "x", "choices": []}')
        elif how == "nologprobs":
            doc = dict(GOOD[stage])
            doc = {**doc, "choices": [{k: v for k, v in doc["choices"][0].items() if k != "logprobs"}]}
            self._send(h, 200, json.dumps(doc).encode())
        elif how.startswith("letter:"):
            self._send(h, 200, json.dumps(completion(how.split(":")[1], None)).encode())
        else:
            raise ValueError(how)
