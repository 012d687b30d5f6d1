"""systemd's notification protocol (sd_notify), in a few lines and no dependency.

Datagrams of ``KEY=VALUE`` lines to the AF_UNIX socket named by ``NOTIFY_SOCKET`` (a path,
or ``@name`` for the abstract namespace). Nothing at all happens when it is unset.
"""

from __future__ import annotations

import logging
import os
import socket

log = logging.getLogger("gateway.notify")  # the name it has always logged under


class Notifier:
    """``READY=1``, ``WATCHDOG=1``, ``STATUS=…``, ``STOPPING=1`` to systemd, if it listens."""

    def __init__(self, environ: dict[str, str] | None = None) -> None:
        env = os.environ if environ is None else environ
        address = env.get("NOTIFY_SOCKET", "")
        self.address: str | None = None
        self.sock: socket.socket | None = None
        if address:
            self.address = "\0" + address[1:] if address.startswith("@") else address
            self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
        usec = env.get("WATCHDOG_USEC", "")
        pid = env.get("WATCHDOG_PID", "")
        #: half the watchdog period systemd expects, or None when there is no watchdog
        self.watchdog_interval_s: float | None = None
        if usec.isdigit() and int(usec) > 0 and (not pid or pid == str(os.getpid())):
            self.watchdog_interval_s = int(usec) / 2e6

    @property
    def enabled(self) -> bool:
        return self.sock is not None

    def send(self, *lines: str) -> bool:
        if self.sock is None or self.address is None:
            return False
        try:
            self.sock.sendto("\n".join(lines).encode(), self.address)
            return True
        except OSError as err:
            log.debug("sd_notify failed: %s", err)
            return False

    def ready(self, status: str = "") -> bool:
        return self.send("READY=1", *([f"STATUS={status}"] if status else []))

    def watchdog(self) -> bool:
        return self.send("WATCHDOG=1")

    def status(self, text: str) -> bool:
        return self.send(f"STATUS={text}")

    def stopping(self) -> bool:
        return self.send("STOPPING=1")

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close()
            self.sock = None
