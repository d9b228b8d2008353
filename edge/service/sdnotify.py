"""A small sd_notify client (the datagram protocol of sd_notify(3)), no libsystemd needed.

``$NOTIFY_SOCKET`` names an AF_UNIX datagram socket: a path, or ``@name`` for the abstract
namespace. Each message is newline-separated ``KEY=value`` fields. ``$WATCHDOG_USEC`` (and
``$WATCHDOG_PID``, when it names this process) ask for ``WATCHDOG=1`` more often than that; we
feed at half of it. Outside systemd (no ``$NOTIFY_SOCKET``) every call is a no-op.
"""

from __future__ import annotations

import logging
import os
import socket
from collections.abc import Mapping

log = logging.getLogger("edge.service.sdnotify")


class SdNotifier:
    def __init__(self, address: str | None, watchdog_usec: int | None = None):
        self.address = address or None
        self.watchdog_interval_s = watchdog_usec / 2e6 if watchdog_usec else None
        self.sent = 0
        self._sock: socket.socket | None = None
        self._warned = False

    @classmethod
    def from_env(cls, environ: Mapping[str, str] | None = None) -> SdNotifier:
        env = os.environ if environ is None else environ
        usec = None
        raw = env.get("WATCHDOG_USEC", "")
        pid = env.get("WATCHDOG_PID", "")
        if raw.isdigit() and int(raw) > 0 and (not pid or pid == str(os.getpid())):
            usec = int(raw)
        return cls(env.get("NOTIFY_SOCKET"), usec)

    @property
    def enabled(self) -> bool:
        return self.address is not None

    def notify(self, **fields: str | int) -> bool:
        """Send one message; False (logged once) when there is no socket or it cannot be reached."""
        if self.address is None:
            return False
        for k, v in fields.items():
            if "\n" in str(v) or "=" in k:
                raise ValueError(f"sd_notify field {k}={v!r} must be one line")
        payload = "\n".join(f"{k}={v}" for k, v in fields.items()).encode("utf-8")
        addr = "\0" + self.address[1:] if self.address.startswith("@") else self.address
        try:
            if self._sock is None:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
                self._sock.setblocking(False)
            self._sock.sendto(payload, addr)
        except OSError as exc:
            if not self._warned:
                log.warning("sd_notify to %s failed: %s", self.address, exc)
                self._warned = True
            return False
        self.sent += 1
        return True

    def ready(self, status: str = "") -> bool:
        return self.notify(READY=1, **({"STATUS": status} if status else {}))

    def watchdog(self) -> bool:
        return self.notify(WATCHDOG=1)

    def status(self, text: str) -> bool:
        return self.notify(STATUS=text.replace("\n", " ")[:400])

    def stopping(self) -> bool:
        return self.notify(STOPPING=1)

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
