"""The live view: the daemon's cycle on the Foxglove WebSocket protocol, for Foxglove's app to
watch the boom while it runs (`foxglove:` in the daemon config, `boomd demo --foxglove`), or a
log played back to it (`boomd replay LOG --foxglove`).

The server is foxglove-sdk's (the `live` extra; imported only when a live view opens, so the
daemon's runtime install goes without it). The messages are the log's own: the same topics,
schema names and JSON (`boomd.mcaplog`), so the committed layout (foxglove/boomd-layout.json)
opens a log file and a live view alike.

Never in the control cycle's way: `LiveView.publish` only puts the finished cycle on a bounded
queue (dropped and counted when full); a thread sends it, and skips the work while no client
subscribes. With the log on, the cycle comes with the log's own encoded messages (/boomd/cycle,
/tf, /boomd/scene), and the thread only hands those bytes to the server: building and encoding
them again there held the interpreter about as long as the log's own encoding took, time the
cycle thread waited for. What the log did not encode (it is off, or logs no transforms), the
thread builds from the record.
"""

from __future__ import annotations

import queue
import sys
import threading
import time

import numpy as np

from boomd.errors import BoomdError, ValidationError

DEFAULT_PORT = 8765  # the Foxglove WebSocket protocol's customary port
LOOPBACK = "127.0.0.1"
# What the live view publishes of a daemon's cycle: topic → schema (boomd.mcaplog.SCHEMAS).
LIVE_TOPICS = {"/boomd/cycle": "boomd.Cycle", "/tf": "foxglove.FrameTransforms",
               "/boomd/scene": "foxglove.SceneUpdate", "/boomd/log": "foxglove.Log"}
SWITCH_INTERVAL_S = 0.0005  # the GIL hand-over while the publisher runs (CPython's default: 5 ms)


def parse_address(text: str | None, what: str = "--foxglove") -> tuple[str, int]:
    """HOST:PORT, :PORT, PORT or HOST (loopback and DEFAULT_PORT where left out); a bad one is
    one line naming `what`."""
    if text is None or text == "":
        return LOOPBACK, DEFAULT_PORT
    host, sep, port_text = str(text).rpartition(":")
    if not sep:
        host, port_text = (("", text) if str(text).isdigit() else (text, str(DEFAULT_PORT)))
    host = host.strip("[]") or LOOPBACK
    try:
        port = int(port_text)
    except ValueError:
        raise ValidationError(what, f"{text!r}: expected HOST:PORT, e.g. {LOOPBACK}:{DEFAULT_PORT}") from None
    if not 0 <= port <= 65535:
        raise ValidationError(what, f"port {port} is outside 0…65535")
    return host, port


def _sdk():
    try:
        import foxglove
    except ImportError as exc:
        raise BoomdError(f"the Foxglove live view needs the `live` extra (pip install 'boomd[live]'): {exc}") from None
    return foxglove


class Server:
    """A Foxglove WebSocket server with one channel per topic, in its own foxglove-sdk context
    (two servers in one process do not share channels). Messages go out as the log's JSON."""

    def __init__(self, host: str, port: int, name: str = "boomd", on_subscribe=None):
        fg = _sdk()
        self._fg = fg
        self.context = fg.Context()
        listener = _Listener(on_subscribe) if on_subscribe is not None else None
        try:
            self.server = fg.start_server(name=name, host=host, port=port, context=self.context,
                                          server_listener=listener)
        except Exception as exc:  # noqa: BLE001 - the SDK raises its own error types
            raise BoomdError(f"foxglove live view: cannot listen on {host}:{port}: {exc}") from None
        self.host = host
        self.channels: dict[str, object] = {}

    @property
    def port(self) -> int:
        return self.server.port

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def channel(self, topic: str, schema_name: str | None):
        """The topic's channel, advertised with the log's JSON schema (schemaless where none)."""
        ch = self.channels.get(topic)
        if ch is None:
            import json

            from boomd.mcaplog import SCHEMAS

            schema = None
            if schema_name in SCHEMAS:
                schema = self._fg.Schema(name=schema_name, encoding="jsonschema",
                                         data=json.dumps(SCHEMAS[schema_name]).encode())
            ch = self._fg.Channel(topic, schema=schema, message_encoding="json", context=self.context)
            self.channels[topic] = ch
        return ch

    def send(self, topic: str, log_time_ns: int, data: bytes) -> None:
        self.channels[topic].log(data, log_time=log_time_ns)

    def close(self) -> None:
        for ch in self.channels.values():
            ch.close()
        self.server.stop()


class _Listener:
    def __init__(self, on_subscribe):
        self._on_subscribe = on_subscribe

    def on_subscribe(self, client, channel) -> None:
        self._on_subscribe(channel.topic)


class LiveView:
    """The daemon's side: `publish` (in the cycle) queues the finished record; the thread turns it
    into /boomd/cycle, /tf, /boomd/scene and the events into /boomd/log."""

    def __init__(self, model, plan, clock, host: str = LOOPBACK, port: int = DEFAULT_PORT, queue_size: int = 64):
        self.model, self.plan, self.clock = model, plan, clock
        self.server = Server(host, port)
        for topic, schema in LIVE_TOPICS.items():
            self.server.channel(topic, schema)
        self.queue: queue.Queue = queue.Queue(maxsize=queue_size)
        self.dropped = 0
        self.published = 0
        self._scene_hole: object = -1
        self._switch_interval = sys.getswitchinterval()
        sys.setswitchinterval(min(self._switch_interval, SWITCH_INTERVAL_S))
        self._thread = threading.Thread(target=self._drain, name="boomd-live", daemon=True)
        self._thread.start()

    @classmethod
    def for_daemon(cls, daemon) -> "LiveView":
        """The live view of `daemon` from its config's `foxglove:` section; its events go to /boomd/log
        as well as to whatever `daemon.on_event` already did."""
        f = daemon.cfg.foxglove
        view = cls(daemon.model, daemon.plan, daemon.clock, f["host"], f["port"], f["queue"])
        before = daemon.on_event

        def on_event(level, text):
            view.event(level, text)
            if before is not None:
                before(level, text)
        daemon.on_event = on_event
        daemon._event(2, f"foxglove live view on {view.server.url}")
        return view

    @property
    def url(self) -> str:
        return self.server.url

    # --- in the cycle: only a put --------------------------------------------------------

    def _put(self, item) -> None:
        try:
            self.queue.put_nowait(item)
        except queue.Full:
            self.dropped += 1

    def publish(self, record: dict, pose, encoded: dict[str, bytes] | None = None) -> None:
        """The cycle's finished record, its FK (None while a joint is unknown) and, by topic, the
        messages the log encoded of it this cycle (sent as they are)."""
        self._put(("cycle", record, None if pose is None else pose.frames, encoded or {}))

    def event(self, level: int, text: str) -> None:
        self._put(("event", self.clock.wall_ns(self.clock.now()), level, text))

    # --- the publisher thread ---------------------------------------------------------------

    def _drain(self) -> None:
        while True:
            item = self.queue.get()
            if item is None:
                return
            try:
                self._send(item)
            except Exception as exc:  # noqa: BLE001 - the live view must never take the daemon down
                print(f"boomd: warning: foxglove live view: {exc!r}", file=sys.stderr)

    def _send(self, item) -> None:
        from boomd.daemon import SCENE_EVERY
        from boomd.mcaplog import encode_json, frame_transforms, log_message, scene_update

        ch = self.server.channels
        if item[0] == "event":
            _, ns, level, text = item
            if ch["/boomd/log"].has_sinks():
                self.server.send("/boomd/log", ns, encode_json(log_message(ns, level, text)))
            return
        _, record, frames, encoded = item
        ns = self.clock.wall_ns(record["t"])
        if ch["/boomd/cycle"].has_sinks():
            self.server.send("/boomd/cycle", ns, encoded.get("/boomd/cycle") or encode_json(record))
        if frames is None:
            return
        if ch["/tf"].has_sinks():
            self.server.send("/tf", ns, encoded.get("/tf") or encode_json(frame_transforms(self.model, record["q"], ns)))
        hole = record["hole_index"]
        if "/tf" in encoded:  # the log wrote the transforms: its scene goes when it wrote one
            if "/boomd/scene" in encoded and ch["/boomd/scene"].has_sinks():
                self.server.send("/boomd/scene", ns, encoded["/boomd/scene"])
        elif record["cycle"] % SCENE_EVERY == 1 or hole != self._scene_hole:  # the log's rule (Daemon._write_log)
            self._scene_hole = hole
            if ch["/boomd/scene"].has_sinks():
                target = ((np.asarray(record["target_collar_mm"]), np.asarray(record["target_toe_mm"]))
                          if hole is not None else ())
                self.server.send("/boomd/scene", ns, encode_json(scene_update(frames, ns, *target)))
        self.published += 1

    def close(self) -> None:
        """Stop the thread (what is queued is sent first) and the server; once."""
        if not self._thread.is_alive():
            return
        try:
            self.queue.put(None, timeout=1.0)
        except queue.Full:
            pass
        self._thread.join(timeout=2.0)
        sys.setswitchinterval(self._switch_interval)
        self.server.close()


def play_log(paths, host: str = LOOPBACK, port: int = DEFAULT_PORT, speed: float = 1.0,
             wait_s: float | None = None, out=sys.stderr, server_ready=None) -> int:
    """Every message of a log's files to a Foxglove WebSocket server with the logged intervals
    divided by `speed`, once a client has subscribed (or after `wait_s`, if given). Returns the
    number of messages sent."""
    from boomd.mcaplog import encode_json, read_log

    if not speed > 0:
        raise BoomdError(f"--speed {speed:g}: must be positive")
    messages = []
    for path in paths:
        messages += read_log(path).messages
    subscribed = threading.Event()
    server = Server(host, port, name="boomd replay", on_subscribe=lambda topic: subscribed.set())
    try:
        for m in messages:
            server.channel(m.topic, m.schema)
        print(f"boomd replay: {len(messages)} messages on {server.url}; waiting for a Foxglove client "
              f"(Ctrl-C stops)", file=out, flush=True)
        if server_ready is not None:
            server_ready(server)
        subscribed.wait(wait_s)
        if not messages:
            return 0
        t0, start = messages[0].log_time_ns, time.monotonic()
        for m in messages:
            delay = start + (m.log_time_ns - t0) / 1e9 / speed - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            server.send(m.topic, m.log_time_ns, encode_json(m.data))
        time.sleep(0.2)  # the server's queue to the client drains
        return len(messages)
    finally:
        server.close()
