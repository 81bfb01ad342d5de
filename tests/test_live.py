"""The Foxglove live view (boomd.live) and the committed layout (foxglove/boomd-layout.json).

A WebSocket client speaks the Foxglove WebSocket protocol to `boomd demo --foxglove` and to
`boomd replay --foxglove` (serverInfo, advertise, subscribe, binary message data); the layout's
every topic, message path and frame is looked up in a demo's log."""

import asyncio
import json
import re
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

pytest.importorskip("foxglove")
websockets = pytest.importorskip("websockets")

from boomd.errors import ValidationError  # noqa: E402
from boomd.live import DEFAULT_PORT, LOOPBACK, LiveView, parse_address  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
LAYOUT = REPO / "foxglove" / "boomd-layout.json"
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
MESSAGE_DATA = 0x01  # the protocol's binary opcode: u8 op, u32 subscription id, u64 log time, payload


def free_port() -> int:
    with socket.socket() as s:
        s.bind((LOOPBACK, 0))
        return s.getsockname()[1]


async def _receive(port: int, topics: set[str], deadline_s: float) -> dict[str, dict]:
    """Connect (retrying until the server is up), subscribe to `topics`, return the first message of each."""
    end = time.monotonic() + deadline_s
    while True:
        try:
            ws = await websockets.connect(f"ws://{LOOPBACK}:{port}", subprotocols=SUBPROTOCOLS, open_timeout=2)
            break
        except OSError:
            if time.monotonic() > end:
                raise
            await asyncio.sleep(0.05)
    got: dict[str, dict] = {}
    async with ws:
        by_sub: dict[int, str] = {}
        while len(got) < len(topics) and time.monotonic() < end:
            try:
                frame = await asyncio.wait_for(ws.recv(), timeout=max(0.1, end - time.monotonic()))
            except asyncio.TimeoutError:
                break
            if isinstance(frame, str):
                msg = json.loads(frame)
                if msg["op"] == "advertise":
                    subs = [{"id": len(by_sub) + i, "channelId": c["id"]}
                            for i, c in enumerate(c for c in msg["channels"] if c["topic"] in topics)]
                    for s, c in zip(subs, [c for c in msg["channels"] if c["topic"] in topics]):
                        by_sub[s["id"]] = c["topic"]
                        assert c["encoding"] == "json" and c["schemaEncoding"] == "jsonschema", c
                    if subs:
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
            elif frame[0] == MESSAGE_DATA:
                sub, log_time = struct.unpack_from("<IQ", frame, 1)
                topic = by_sub[sub]
                got.setdefault(topic, json.loads(frame[13:]))  # strict JSON, as in the log
    return got


def receive(port: int, topics: set[str], deadline_s: float = 60.0) -> dict[str, dict]:
    return asyncio.run(_receive(port, topics, deadline_s))


@pytest.fixture(scope="module")
def demo_live(tmp_path_factory):
    """`boomd demo --foxglove 127.0.0.1:PORT --holes 1` with a client on it; its log afterwards."""
    tmp = tmp_path_factory.mktemp("demo")
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "boomd", "demo", "--holes", "1", "--quiet", "--log-dir",
                             str(tmp), "--foxglove", f"{LOOPBACK}:{port}"], cwd=tmp, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        got = receive(port, {"/tf", "/boomd/cycle", "/boomd/scene"})
    finally:
        out, err = proc.communicate(timeout=300)
    assert proc.returncode in (0, 1), err[-3000:]  # 1: a hole not aligned, which is not this test's subject
    assert f"Foxglove live view on ws://{LOOPBACK}:{port}" in err
    logs = sorted(tmp.glob("boomd-*.mcap"))
    assert logs, err[-2000:]
    return got, logs[0]


def test_a_websocket_client_receives_tf_and_the_cycle_from_the_demo(demo_live):
    got, _ = demo_live
    assert {"/tf", "/boomd/cycle"} <= set(got), sorted(got)
    frames = [t["child_frame_id"] for t in got["/tf"]["transforms"]]
    assert frames[0] == "boom_base" and frames[-1] == "drill_end"
    cycle = got["/boomd/cycle"]
    assert {"state", "q", "limited_output", "compute_ms"} <= set(cycle)


# --- the layout --------------------------------------------------------------------------------------

_TOKEN = re.compile(r"\.([A-Za-z_][A-Za-z0-9_]*)|\[(\d+)\]")


def layout_references(layout: dict) -> tuple[set[str], set[str]]:
    """Every message path (a string or key that starts with '/') and every frame id the layout names."""
    paths, frames = set(), set()

    def walk(node, key=None):
        if isinstance(node, dict):
            for k, v in node.items():
                if isinstance(k, str) and k.startswith("/"):
                    paths.add(k)
                if k.startswith("frame:"):
                    frames.add(k.removeprefix("frame:"))
                walk(v, k)
        elif isinstance(node, list):
            for v in node:
                walk(v, key)
        elif isinstance(node, str):
            if node.startswith("/"):
                paths.add(node)
            elif key in ("followTf", "frameId") and node:
                frames.add(node)
    walk(layout["configById"])
    return paths, frames


def resolves(messages: list[dict], fields: str) -> bool:
    """Whether `fields` (".a.b[2]") reaches a value in at least one of the messages."""
    tokens = _TOKEN.findall(fields)
    assert "".join(f".{n}" if n else f"[{i}]" for n, i in tokens) == fields, f"cannot parse {fields!r}"
    for m in messages:
        node = m
        for name, index in tokens:
            if name and isinstance(node, dict) and name in node:
                node = node[name]
            elif index and isinstance(node, list) and int(index) < len(node):
                node = node[int(index)]
            else:
                break
        else:
            return True
    return False


def test_every_topic_path_and_frame_of_the_layout_is_in_a_demo_log(demo_live):
    from boomd.mcaplog import read_log

    _, log = demo_live
    layout = json.loads(LAYOUT.read_text())
    panels = {k.split("!")[0] for k in layout["configById"]}
    assert {"3D", "Plot", "StateTransitions", "RosOut"} <= panels
    for node in _leaves(layout["layout"]):
        assert node in layout["configById"], node
    paths, frames = layout_references(layout)
    contents = read_log(log)
    by_topic: dict[str, list[dict]] = {}
    for m in contents.messages:
        by_topic.setdefault(m.topic, []).append(m.data)
    assert {"/tf", "/boomd/scene", "/boomd/log"} <= {p.split(".")[0] for p in paths}
    for path in sorted(paths):
        topic, dot, rest = path.partition(".")
        topic, bracket, tail = topic.partition("[")
        assert topic in by_topic, f"{path}: no channel {topic} in the log"
        fields = dot + rest if dot else ""
        assert not bracket and (not fields or resolves(by_topic[topic], fields)), f"{path}: not in any {topic} message"
    logged_frames = {t[k] for m in by_topic["/tf"] for t in m["transforms"] for k in ("parent_frame_id", "child_frame_id")}
    logged_frames |= {e["frame_id"] for m in by_topic["/boomd/scene"] for e in m["entities"]}
    assert frames and frames <= logged_frames, frames - logged_frames


def _leaves(node):
    if isinstance(node, str):
        yield node
    else:
        yield from _leaves(node["first"])
        yield from _leaves(node["second"])


def test_a_path_the_log_lacks_is_found_missing():
    """The lookup itself: a misspelt field or an index past the end does not resolve."""
    msgs = [{"q": [1.0, 2.0], "state": "IDLE"}]
    assert resolves(msgs, ".q[1]") and resolves(msgs, ".state")
    assert not resolves(msgs, ".q[2]") and not resolves(msgs, ".stat")


# --- replay ------------------------------------------------------------------------------------------

def test_replay_plays_a_log_to_a_websocket_client(demo_live, tmp_path):
    _, log = demo_live
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "boomd", "replay", str(log), "--foxglove", f"{LOOPBACK}:{port}",
                             "--speed", "20"], cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        got = receive(port, {"/tf", "/boomd/cycle", "/sim/true_q"})
    finally:
        out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err[-3000:]
    assert {"/tf", "/boomd/cycle", "/sim/true_q"} <= set(got), (sorted(got), err[-2000:])
    assert re.search(r"played \d+ messages", out)


# --- the parts -----------------------------------------------------------------------------------------

def test_addresses():
    assert parse_address(None) == (LOOPBACK, DEFAULT_PORT)
    assert parse_address("") == (LOOPBACK, DEFAULT_PORT)
    assert parse_address("0.0.0.0:9000") == ("0.0.0.0", 9000)
    assert parse_address(":9001") == (LOOPBACK, 9001)
    assert parse_address("9002") == (LOOPBACK, 9002)
    assert parse_address("localhost") == ("localhost", DEFAULT_PORT)
    for bad in ("host:port", "127.0.0.1:70000"):
        with pytest.raises(ValidationError, match="--foxglove"):
            parse_address(bad)


class _Clock:
    def now(self):
        return 0.0

    def wall_ns(self, t):
        return int(t * 1e9)


def test_publish_only_queues_and_drops_when_the_publisher_falls_behind(model, monkeypatch):
    """The cycle never waits for the live view: with the publisher thread stuck, publish returns and
    counts what did not fit."""
    stuck = threading.Event()
    sent = []

    def slow_send(self, item):
        stuck.wait(10)
        sent.append(item)

    monkeypatch.setattr(LiveView, "_send", slow_send)
    view = LiveView(model, None, _Clock(), LOOPBACK, 0, queue_size=4)
    try:
        record = {"t": 0.0, "cycle": 1}
        for _ in range(20):
            view.publish(record, None)
        assert view.dropped >= 20 - 4 - 1  # four queued, at most one taken by the stuck thread
        assert sys.getswitchinterval() <= 0.0005  # the cycle thread gets the interpreter back quickly
    finally:
        stuck.set()
        view.close()
    assert len(sent) == 20 - view.dropped


def test_the_publisher_sends_the_logs_bytes_and_encodes_only_what_the_log_did_not(model):
    """With the log on, the cycle comes with the log's encoded messages: the thread sends those
    bytes as they are. Without them (log off) it encodes the same messages from the record."""
    import numpy as np

    from boomd.kinematics import forward
    from boomd.mcaplog import encode_json, frame_transforms

    class Subscribed:
        def has_sinks(self):
            return True

    view = LiveView(model, None, _Clock(), LOOPBACK, 0)
    channels, view.server.channels = view.server.channels, {t: Subscribed() for t in view.server.channels}
    sent = []
    view.server.send = lambda topic, ns, data: sent.append((topic, data))
    try:
        q = np.full(model.n_joints, 0.1)
        record = {"t": 2.0, "cycle": 3, "q": q.tolist(), "hole_index": None, "target_collar_mm": [], "target_toe_mm": []}
        frames = forward(model, q).frames
        view._send(("cycle", record, frames, {"/boomd/cycle": b"{\"logged\":1}", "/tf": b"{\"tf\":1}"}))
        assert sent == [("/boomd/cycle", b"{\"logged\":1}"), ("/tf", b"{\"tf\":1}")]  # the log wrote no scene
        sent.clear()
        view._send(("cycle", record, frames, {"/boomd/cycle": b"1", "/tf": b"2", "/boomd/scene": b"3"}))
        assert sent == [("/boomd/cycle", b"1"), ("/tf", b"2"), ("/boomd/scene", b"3")]
        sent.clear()
        view._send(("cycle", dict(record, cycle=6), frames, {}))
        assert [t for t, _ in sent] == ["/boomd/cycle", "/tf", "/boomd/scene"]
        assert sent[0][1] == encode_json(dict(record, cycle=6))
        assert sent[1][1] == encode_json(frame_transforms(model, q, 2_000_000_000))
    finally:
        view.server.channels = channels
        view.close()


def test_the_config_section_is_optional_and_checked(tmp_path):
    import yaml

    from boomd.config import load_config, default_config_path

    raw = yaml.safe_load(default_config_path().read_text())
    assert raw["foxglove"]["enabled"] is False and raw["foxglove"]["host"] == LOOPBACK
    del raw["foxglove"]
    path = tmp_path / "boomd.yaml"
    path.write_text(yaml.safe_dump(raw))
    assert load_config(path).foxglove == load_config(None).foxglove  # absent: the packaged values (off)
    raw["foxglove"] = {"enabled": True, "port": 9100}
    path.write_text(yaml.safe_dump(raw))
    assert load_config(path).foxglove == {**load_config(None).foxglove, "enabled": True, "port": 9100}
    raw["foxglove"] = {"port": 70000}
    path.write_text(yaml.safe_dump(raw))
    with pytest.raises(ValidationError, match=r"foxglove\.port"):
        load_config(path)


def test_the_daemon_config_opt_in_publishes_cycles_transforms_and_events(tmp_path, model):
    """`foxglove: {enabled: true}` opens a live view with the bus; the cycle, /tf and the events
    reach a client. Without the opt-in there is no live view."""
    from boomd.can import OperatorCommand
    from daemon_harness import Rig

    (tmp_path / "off").mkdir()
    off = Rig(tmp_path / "off", model).open()
    try:
        assert off.daemon.live is None
    finally:
        off.close()
    port = free_port()
    r = Rig(tmp_path, model, foxglove={"enabled": True, "port": port}).open()
    result: dict = {}
    client = threading.Thread(target=lambda: result.update(receive(port, {"/boomd/cycle", "/tf", "/boomd/log"}, 30)))
    client.start()
    try:
        for i in range(3000):
            if not client.is_alive():
                break
            r.cycle()
            if i % 10 == 5:
                r.operator(OperatorCommand.SEEK if i % 20 == 5 else OperatorCommand.STOP, 0)
            time.sleep(0.01)
        client.join(30)
        assert r.daemon.live.dropped == 0
    finally:
        r.daemon.shutdown("test")
        r.close()
    assert {"/boomd/cycle", "/tf", "/boomd/log"} <= set(result), sorted(result)
    assert result["/boomd/log"]["name"] == "boomd" and " -> " in result["/boomd/log"]["message"]
