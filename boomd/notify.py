"""systemd's notify protocol (sd_notify(3)) over $NOTIFY_SOCKET, an AF_UNIX datagram socket.

With Type=notify the service manager waits for READY=1; with WatchdogSec it expects WATCHDOG=1
at least every $WATCHDOG_USEC and restarts the service otherwise; STATUS= shows in
`systemctl status`. Without $NOTIFY_SOCKET every call is a no-op, so the daemon runs the same
outside systemd.
"""

from __future__ import annotations

import os
import socket


class Notifier:
    def __init__(self, address: str | None = None, enabled: bool = True):
        address = os.environ.get("NOTIFY_SOCKET") if address is None else address
        self.address = None
        self.sock = None
        self.errors = 0
        self.sent = 0
        if not enabled or not address:
            return
        if address[0] == "@":  # abstract namespace
            address = "\0" + address[1:]
        elif address[0] != "/":
            return  # vsock and other families: not for this daemon
        self.address = address
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
        self.sock.setblocking(False)

    @property
    def enabled(self) -> bool:
        return self.sock is not None

    @staticmethod
    def watchdog_interval_s() -> float | None:
        """The watchdog period systemd asked for ($WATCHDOG_USEC, for this pid), or None."""
        usec = os.environ.get("WATCHDOG_USEC")
        pid = os.environ.get("WATCHDOG_PID")
        if not usec or (pid and pid.isdigit() and int(pid) != os.getpid()):
            return None
        try:
            return int(usec) / 1e6
        except ValueError:
            return None

    def send(self, *fields: str) -> bool:
        """Send one datagram of newline-separated KEY=VALUE fields; never blocks or raises."""
        if self.sock is None:
            return False
        try:
            self.sock.sendto("\n".join(fields).encode(), self.address)
            self.sent += 1
            return True
        except OSError:
            self.errors += 1
            return False

    def ready(self, status: str | None = None) -> bool:
        return self.send("READY=1", *([f"STATUS={status}"] if status else []))

    def watchdog(self, status: str | None = None) -> bool:
        return self.send("WATCHDOG=1", *([f"STATUS={status}"] if status else []))

    def status(self, text: str) -> bool:
        return self.send(f"STATUS={text}")

    def stopping(self, status: str | None = None) -> bool:
        return self.send("STOPPING=1", *([f"STATUS={status}"] if status else []))

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close()
            self.sock = None
