"""The live view over a real WebSocket connection (Foxglove protocol), fed by the real daemon."""

import asyncio
import collections
import json
import struct
import threading
import time
from dataclasses import replace

import can
import pytest
from conftest import wait_for

pytest.importorskip("foxglove")
websockets = pytest.importorskip("websockets")
jsonschema = pytest.importorskip("jsonschema")
from mcap.reader import make_reader  # noqa: E402

from gateway.bus.codec import NetworkCodec, Status  # noqa: E402
from gateway.cli import main  # noqa: E402
from gateway.config import BusConfig, Config  # noqa: E402
from gateway.errors import DamperGatewayError  # noqa: E402
from gateway.recording.live import Fanout, LiveView, parse_address, recorder_for  # noqa: E402
from gateway.runtime import Gateway  # noqa: E402
from gateway.sim import load_scenario  # noqa: E402
from gateway.sim.emulator import Emulator  # noqa: E402

#: the Foxglove WebSocket protocol's subprotocols: the SDK serves "foxglove.sdk.v1"
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
SAMPLES = 300


async def _connect(port):
    ws = await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS)
    info = json.loads(await asyncio.wait_for(ws.recv(), 5))
    assert info["op"] == "serverInfo" and info["name"] == "damper-gateway"
    return ws


async def _advertised(ws, topics):
    channels = {}
    while not set(topics) <= set(channels):
        msg = json.loads(await asyncio.wait_for(ws.recv(), 5))
        if msg["op"] == "advertise":
            channels.update({c["topic"]: c for c in msg["channels"]})
    return channels


def _data(frame: bytes):
    """A message-data frame: opcode 1, subscription id, log time (ns), JSON payload."""
    opcode, sub, log_time = struct.unpack_from("<BIQ", frame)
    assert opcode == 1
    return sub, log_time, json.loads(frame[13:])


@pytest.mark.slow
def test_the_daemon_live_over_websocket_and_recorded_alongside(tmp_path, default_observer):
    config = Config(
        bus=BusConfig("virtual", "test-live"), stale_after_s=1.0, record_dir=tmp_path / "rec"
    )
    codec = NetworkCodec()
    recorder = recorder_for(config, codec, default_observer, ("127.0.0.1", 0))
    assert isinstance(recorder, Fanout)
    view = next(s for s in recorder.sinks if isinstance(s, LiveView))
    gateway = Gateway(config, observer=default_observer, codec=codec, recorder=recorder)
    gateway.open()
    thread = threading.Thread(target=gateway.run, daemon=True)
    thread.start()
    topics = {
        "est": "/observer/RL",
        "force": "/can/test-live/decoded/FORCE_RL",
        "truth": "/can/test-live/decoded/TRUTH_RL",
        "counters": "/gateway/counters",
    }

    def emulate():
        bus = config.bus.open(
            can_filters=[{"can_id": codec["FORCE_RL"].frame_id, "can_mask": 0x7FF}]
        )
        try:
            scenario = replace(load_scenario("iso-c"), duration_s=2.0)
            Emulator(scenario, config, bus, codec=codec).run(SAMPLES)
        finally:
            bus.shutdown()

    async def session():
        ws = await _connect(view.port)
        try:
            channels = await _advertised(ws, view.topics)
            for c in channels.values():  # every advertised schema is a JSON Schema
                assert c["encoding"] == "json" and c["schemaEncoding"] == "jsonschema"
                jsonschema.validators.Draft202012Validator.check_schema(json.loads(c["schema"]))
            assert channels[topics["est"]]["schemaName"] == "damper_gateway/Estimate"
            assert channels[topics["force"]]["schemaName"] == "FORCE_RL"
            subs = {name: i for i, name in enumerate(topics)}
            await ws.send(
                json.dumps(
                    {
                        "op": "subscribe",
                        "subscriptions": [
                            {"id": subs[name], "channelId": channels[topic]["id"]}
                            for name, topic in topics.items()
                        ],
                    }
                )
            )
            deadline = time.monotonic() + 5
            while view.subscribed < len(topics) and time.monotonic() < deadline:
                await asyncio.sleep(0.01)
            emulator = asyncio.create_task(asyncio.to_thread(emulate))
            got = collections.defaultdict(list)
            statuses = []
            while len(got[subs["est"]]) < SAMPLES or len(got[subs["force"]]) < SAMPLES:
                frame = await asyncio.wait_for(ws.recv(), 10)
                if isinstance(frame, str):
                    msg = json.loads(frame)
                    if msg["op"] == "status":
                        statuses.append(msg)
                    continue
                sub, log_time, payload = _data(frame)
                got[sub].append((log_time, payload))
            await emulator
            return channels, subs, got, statuses
        finally:
            await ws.close()

    try:
        channels, subs, got, statuses = asyncio.run(session())
    finally:
        gateway.stop()
        thread.join(10)
    schema = {name: json.loads(channels[topic]["schema"]) for name, topic in topics.items()}
    for name, sub in subs.items():
        for _, payload in got[sub]:
            jsonschema.validate(payload, schema[name])
    est, force = got[subs["est"]], got[subs["force"]]
    assert [p["samples"] for _, p in est] == list(range(1, SAMPLES + 1))
    # the estimate is what the force frame carries
    for (_, e), (_, f) in zip(est[:SAMPLES], force[:SAMPLES], strict=True):
        assert abs(e["force_n"] - f["DamperForce"]) <= 0.006
        assert f["Status"] == e["status_code"] and e["status"] == Status(f["Status"]).name
    assert all(t > 1.6e18 for t, _ in est)  # the frames' timestamps, in ns
    assert len(got[subs["truth"]]) >= SAMPLES - 1
    assert any(s["message"].startswith("corner RL: ") for s in statuses)
    assert view.dropped == 0 and view.sent > 0
    # the MCAP recorder behind the same fan-out got the same samples
    assert len(recorder.files) == 1
    with open(recorder.files[0], "rb") as fh:
        recorded = [
            json.loads(m.data) for _, _, m in make_reader(fh).iter_messages(topics=["/observer/RL"])
        ]
    assert [r["force_n"] for r in recorded[:SAMPLES]] == [p["force_n"] for _, p in est]


def _accel_message(codec, counter):
    return can.Message(
        arbitration_id=codec["ACCEL_RL"].frame_id,
        is_extended_id=False,
        data=codec["ACCEL_RL"].encode({"SprungAccel": 1.0}, counter),
        timestamp=time.time(),
    )


def test_nothing_is_queued_without_a_subscriber_and_a_full_queue_drops_and_counts():
    codec = NetworkCodec()
    view = LiveView("127.0.0.1", 0, codec=codec, channel="q", queue_records=1)
    try:
        for k in range(50):
            view.frame(_accel_message(codec, k % 15), "rx")
        assert view.dropped == 0 and view.sent == 0  # no client: nothing to do

        async def subscribe_and_flood():
            ws = await _connect(view.port)
            try:
                topic = "/can/q/decoded/ACCEL_RL"
                channels = await _advertised(ws, [topic])
                await ws.send(
                    json.dumps(
                        {
                            "op": "subscribe",
                            "subscriptions": [{"id": 7, "channelId": channels[topic]["id"]}],
                        }
                    )
                )
                while view.subscribed < 1:
                    await asyncio.sleep(0.01)
                messages = [_accel_message(codec, k % 15) for k in range(2000)]
                for m in messages:  # faster than any publisher
                    view.frame(m, "rx")
                sub, _, payload = _data(await asyncio.wait_for(ws.recv(), 5))
                assert sub == 7 and payload["SprungAccel"] == pytest.approx(1.0, abs=0.005)
            finally:
                await ws.close()

        asyncio.run(subscribe_and_flood())
        assert view.dropped > 0
        wait_for(lambda: view.sent + view.dropped >= 2000, "every record sent or dropped", 5)
        assert view.sent + view.dropped == 2000
    finally:
        view.stop()


@pytest.mark.parametrize(
    "text,expected",
    [("8765", ("127.0.0.1", 8765)), ("0.0.0.0:9000", ("0.0.0.0", 9000)), ("[::1]:0", ("::1", 0))],
)
def test_live_address(text, expected):
    assert parse_address(text) == expected


@pytest.mark.parametrize("text", ["", "x", "host:", ":80", "1:99999", "-1"])
def test_bad_live_address_is_a_clean_error(text, capsys):
    with pytest.raises(DamperGatewayError, match="expected \\[HOST:\\]PORT"):
        parse_address(text)
    with pytest.raises(SystemExit) as exit_:
        main(["run", "--live", text])
    assert exit_.value.code == 2 and "--live" in capsys.readouterr().err


def test_a_port_in_use_is_a_clean_error():
    view = LiveView("127.0.0.1", 0, channel="busy")
    try:
        with pytest.raises(DamperGatewayError, match=f"--live 127.0.0.1:{view.port}: cannot serve"):
            LiveView("127.0.0.1", view.port, channel="busy2")
    finally:
        view.stop()


def _free_port():
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_emulate_live_serves_the_bus_frames():
    port = _free_port()
    argv = [
        "emulate",
        "--road",
        "sine",
        "--duration",
        "3",
        "-i",
        "virtual",
        "-c",
        "emu-live",
        "--live",
        f"127.0.0.1:{port}",
    ]
    result = {}

    async def client():
        for _ in range(500):  # until the emulator's view is up
            try:
                ws = await _connect(port)
                break
            except OSError:
                await asyncio.sleep(0.01)
        try:
            topics = [f"/can/emu-live/decoded/{n}" for n in ("ACCEL_RL", "TRUTH_RL")]
            channels = await _advertised(ws, topics)
            assert "/observer/RL" not in channels  # no estimate without a gateway
            await ws.send(
                json.dumps(
                    {
                        "op": "subscribe",
                        "subscriptions": [
                            {"id": i, "channelId": channels[t]["id"]} for i, t in enumerate(topics)
                        ],
                    }
                )
            )
            got = collections.defaultdict(list)
            while min(len(got[0]), len(got[1])) < 100:
                frame = await asyncio.wait_for(ws.recv(), 5)
                if isinstance(frame, bytes):
                    sub, _, payload = _data(frame)
                    jsonschema.validate(payload, json.loads(channels[topics[sub]]["schema"]))
                    got[sub].append(payload)
            result["got"] = got
        finally:
            await ws.close()

    thread = threading.Thread(target=lambda: asyncio.run(client()), daemon=True)
    thread.start()
    assert main(argv) == 0  # the emulator in the main thread (signals)
    thread.join(10)
    got = result["got"]
    assert {"SprungAccel", "UnsprungAccel", "CRC", "Counter"} <= set(got[0][0])
    assert any(p["TrueDamperForce"] != 0 for p in got[1])
