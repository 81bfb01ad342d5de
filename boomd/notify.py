"""systemd's notify protocol (sd_notify(3)) over $NOTIFY_SOCKET, an AF_UNIX datagram socket.

With Type=notify the service manager waits for READY=1; with WatchdogSec it expects WATCHDOG=1
at least every $WATCHDOG_USEC and restarts the service otherwise; STATUS= shows in
`systemctl status`. Without $NOTIFY_SOCKET every call is a no-op, so the daemon runs the same
outside systemd. `log_line` writes one event per line, with the journal's priority prefix when
stderr is the journal.
"""

from __future__ import annotations

import os
import socket
import sys
import syslog

from boomd.mcaplog import DEBUG, ERROR, FATAL, INFO, WARNING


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


def stderr_is_journal(stream=None) -> bool:
    """True when `stream` (stderr) is connected to journald: systemd sets $JOURNAL_STREAM to the
    device and inode of that stream (systemd.exec(5)), which a redirect would change."""
    value = os.environ.get("JOURNAL_STREAM", "")
    dev, _, ino = value.partition(":")
    if not (dev.isdigit() and ino.isdigit()):
        return False
    try:
        st = os.fstat((stream or sys.stderr).fileno())
    except (OSError, ValueError, AttributeError):
        return False
    return (st.st_dev, st.st_ino) == (int(dev), int(ino))


# foxglove.Log levels (the daemon's events) → syslog priorities.
SYSLOG_PRIORITY = {DEBUG: syslog.LOG_DEBUG, INFO: syslog.LOG_INFO, WARNING: syslog.LOG_WARNING,
                   ERROR: syslog.LOG_ERR, FATAL: syslog.LOG_CRIT}
_PLAIN_WORD = {syslog.LOG_WARNING: "warning: ", syslog.LOG_ERR: "error: ", syslog.LOG_CRIT: "error: "}


def log_line(priority: int, text: str, stream=None) -> None:
    """One event as one line on stderr: `<N>text` when stderr is the journal (sd-daemon(3): journald
    takes N as the priority, so `journalctl -p warning` filters), `boomd: [warning: ]text` otherwise."""
    stream = stream or sys.stderr
    text = " ".join(str(text).split("\n"))
    if stderr_is_journal(stream):
        line = f"<{priority}>{text}"
    else:
        line = f"boomd: {_PLAIN_WORD.get(priority, '')}{text}"
    try:
        stream.write(line + "\n")
        stream.flush()
    except (OSError, ValueError):
        pass  # a closed stderr must not stop the daemon
