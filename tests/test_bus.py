"""The loop on back-to-back python-can virtual buses."""

import threading
import time
from dataclasses import replace

import can
import numpy as np
import pytest
from can.interfaces.virtual import VirtualBus
from conftest import wait_for

from gateway.bus.codec import NetworkCodec, Status
from gateway.config import BusConfig, Config
from gateway.observer import Observer
from gateway.recording.writer import open_recorder
from gateway.runtime import Gateway
from gateway.sim import load_scenario
from gateway.sim.emulator import Emulator
from gateway.sim.loopback import run_lockstep
from gateway.sim.plant import simulate
from gateway.util.metrics import nrmse


@pytest.fixture
def scenario():
    return replace(load_scenario("iso-c"), duration_s=2.0)


@pytest.mark.slow
def test_over_the_bus_within_10_percent_of_offline(scenario, default_observer):
    run = run_lockstep(scenario, observer=default_observer)
    sim = simulate(scenario)
    assert len(run.force_n) == len(sim.time_s) == len(run.true_force_n)
    bus = nrmse(run.force_n, run.true_force_n, sim.time_s)
    offline = nrmse(
        Observer(default_observer).run(sim.accel, sim.duty_cycle)[0], sim.force_n, sim.time_s
    )
    assert bus < 1.10 * offline and bus < 0.0234
    c = run.gateway.corners["RL"].counters
    assert c.accel == len(sim.time_s) and c.bad_crc == c.repeated == c.lost == 0


@pytest.mark.slow
def test_lockstep_is_deterministic_bit_for_bit(scenario):
    short = replace(scenario, duration_s=0.5)
    a, b = run_lockstep(short), run_lockstep(short)
    force_id = NetworkCodec()["FORCE_RL"].frame_id
    frames_a = [bytes(m.data) for m in a.frames if m.arbitration_id == force_id]
    frames_b = [bytes(m.data) for m in b.frames if m.arbitration_id == force_id]
    assert len(frames_a) == 501 and frames_a == frames_b


def _gateway_thread(config, observer):
    gw = Gateway(config, observer=observer, recorder=open_recorder(config, observer_file=observer))
    gw.open()
    t = threading.Thread(target=gw.run, daemon=True)
    t.start()
    return gw, t


def test_corrupted_and_repeated_frames_are_rejected_and_counted(default_observer):
    config = Config(bus=BusConfig("virtual", "test-reject"), stale_after_s=1.0)
    codec = NetworkCodec()
    accel = codec["ACCEL_RL"]
    gw = Gateway(config, observer=default_observer)
    loop = gw.corners["RL"]
    now = time.monotonic()

    def msg(data: bytes) -> can.Message:
        return can.Message(arbitration_id=accel.frame_id, is_extended_id=False, data=data)

    good = accel.encode({"SprungAccel": 1.0, "UnsprungAccel": 2.0}, 0)
    assert gw.handle(msg(good), now) is not None
    state = loop.observer.x.copy()
    bad = bytearray(accel.encode({"SprungAccel": 50.0, "UnsprungAccel": 2.0}, 1))
    bad[2] ^= 0x10
    assert gw.handle(msg(bad), now) is None
    assert gw.handle(msg(good), now) is None  # counter 0 again
    np.testing.assert_array_equal(loop.observer.x, state)  # the estimate is untouched
    assert loop.counters.bad_crc == 1 and loop.counters.repeated == 1 and loop.counters.accel == 1
    jump = accel.encode({"SprungAccel": 1.0, "UnsprungAccel": 2.0}, 4)  # 1, 2, 3 lost
    assert gw.handle(msg(jump), now) is not None
    assert loop.counters.lost == 3 and loop.counters.bridged == 3


def test_status_init_ok_stale_ok_when_the_emulator_pauses(scenario, default_observer):
    # timeouts far above any scheduling hiccup of the lockstep run itself on a loaded machine
    config = Config(
        bus=BusConfig("virtual", "test-stale"), stale_after_s=1.0, duty_timeout_s=2.0, init_s=0.2
    )
    codec = NetworkCodec()
    force = codec["FORCE_RL"]
    capture = config.bus.open()
    gw, thread = _gateway_thread(config, default_observer)
    emu_bus = config.bus.open(can_filters=[{"can_id": force.frame_id, "can_mask": 0x7FF}])
    try:
        emu = Emulator(scenario, config, emu_bus, codec=codec)
        emu.run(400)  # 0.4 s: INIT for 0.2 s, then OK
        # the bench pauses: STALE (the frame saying so sent as the status turns)
        wait_for(lambda: gw.corners["RL"].status is Status.STALE, "the corner is STALE")
        emu.run(100)  # and resumes: OK again
    finally:
        gw.stop()
        thread.join(5)
        emu_bus.shutdown()
    statuses = []
    while (m := capture.recv(timeout=0.0)) is not None:
        if m.arbitration_id != force.frame_id:
            continue
        s = Status(force.decode(m.data)["Status"])
        if not statuses or statuses[-1] != s:
            statuses.append(s)
    capture.shutdown()
    assert statuses == [Status.INIT, Status.OK, Status.STALE, Status.OK]
    assert gw.corners["RL"].counters.stale_events == 1


def test_no_duty_cycle_frames_is_degraded(default_observer):
    gw = Gateway(Config(bus=BusConfig("virtual", "test-degraded")), observer=default_observer)
    accel = gw.corners["RL"].accel
    out = gw.handle(
        can.Message(
            arbitration_id=accel.frame_id,
            is_extended_id=False,
            data=accel.encode({"SprungAccel": 0.0}, 0),
        ),
        time.monotonic(),
    )
    assert gw.corners["RL"].force.decode(out.data)["Status"] == Status.DEGRADED


def test_extended_frames_with_a_matching_id_are_ignored(default_observer):
    gw = Gateway(Config(bus=BusConfig("virtual", "test-ext")), observer=default_observer)
    accel = gw.corners["RL"].accel
    msg = can.Message(
        arbitration_id=accel.frame_id,
        is_extended_id=True,
        data=accel.encode({"SprungAccel": 0.0}, 0),
    )
    assert gw.handle(msg, time.monotonic()) is None and gw.corners["RL"].counters.accel == 0


def test_kernel_style_filters_cover_exactly_the_needed_ids(default_observer):
    gw = Gateway(Config(corners=("FL", "RL")), observer=default_observer)
    ids = {f["can_id"] for f in gw.can_filters}
    assert ids == {0x100, 0x110, 0x102, 0x112, 0x120, 0x122}  # FORCE: another sender
    assert all(f["can_mask"] == 0x7FF for f in gw.can_filters)


@pytest.mark.slow
def test_daemon_stops_cleanly_on_sigterm(tmp_path):
    import os
    import signal
    import socket
    import subprocess
    import sys

    notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    notify.bind(str(tmp_path / "notify"))
    notify.settimeout(30)
    env = {**os.environ, "NOTIFY_SOCKET": str(tmp_path / "notify")}
    proc = subprocess.Popen(
        [sys.executable, "-m", "gateway", "run", "-i", "virtual", "-c", "solo"],
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    deadline = time.monotonic() + 30
    lines = []
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        lines.append(line)
        if "open" in line:
            break
    said = notify.recv(4096)
    while said.startswith(b"STATUS=loading the compiled"):  # the compiled kernel, loading
        said = notify.recv(4096)
    assert said.startswith(b"READY=1")  # the bus is open
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, "".join(lines) + err
    assert "SIGTERM: stopping" in err and "corner RL: accel=0" in err
    notify.settimeout(0.5)
    rest = []
    try:
        while True:
            rest.append(notify.recv(4096))
    except TimeoutError:
        pass
    assert rest and rest[-1] == b"STOPPING=1"
    notify.close()


def test_every_frame_crosses_back_to_back_virtual_buses():
    codec = NetworkCodec()
    a, b = BusConfig("virtual", "roundtrip").open(), BusConfig("virtual", "roundtrip").open()
    sent = []
    for c in codec.by_name.values():
        data = c.encode(
            {s.name: 0.5 * (s.maximum or 1) for s in c.message.signals if s.name in c.signal_names},
            3,
        )
        a.send(can.Message(arbitration_id=c.frame_id, data=data, is_extended_id=False))
        sent.append((c, data))
    for c, data in sent:
        m = b.recv(timeout=1.0)
        assert m.arbitration_id == c.frame_id and bytes(m.data) == data
        assert c.check(m.data) == (True, 3) and c.decode(m.data) == c.decode(data)
    a.shutdown()
    b.shutdown()


def test_emulate_command_paces_in_real_time(capsys):
    from gateway.cli import main

    t0 = time.monotonic()
    assert (
        main(
            [
                "emulate",
                "--road",
                "sine",
                "--duration",
                "0.2",
                "--pacing",
                "realtime",
                "-i",
                "virtual",
                "-c",
                "emulate-cli",
            ]
        )
        == 0
    )
    elapsed = time.monotonic() - t0
    err = capsys.readouterr().err
    assert "flags: 201 samples" in err and 0.19 < elapsed < 5.0


@pytest.mark.slow
def test_lockstep_with_injected_faults_over_the_bus(scenario):
    from gateway.sim.faults import Fault, FaultPlan

    faulty = replace(
        scenario,
        duration_s=0.6,
        faults=FaultPlan(
            (
                Fault("drop", rate=0.1),
                Fault("corrupt_crc", rate=0.02),
                Fault("stuck", start_s=0.3, duration_s=0.1),
            ),
            seed=3,
        ),
    )
    run = run_lockstep(faulty)
    c = run.gateway.corners["RL"].counters
    assert c.lost > 20 and c.bad_crc > 0 and c.sensor_faults == 1
    assert Status.SENSOR_FAULT in set(run.status.tolist())
    assert run.emulator.stats.unanswered >= c.bad_crc


def test_emulate_command_takes_fault_flags(capsys):
    from gateway.cli import main

    assert (
        main(
            [
                "emulate",
                "--road",
                "sine",
                "--duration",
                "0.1",
                "--pacing",
                "realtime",
                "--fault",
                "drop:rate=0.5",
                "--fault-seed",
                "2",
                "-i",
                "virtual",
                "-c",
                "emulate-faults",
            ]
        )
        == 0
    )
    err = capsys.readouterr().err
    frames = int(err.split("samples, ")[1].split(" frames")[0])
    assert frames < 0.8 * 3 * 101  # about half of the 101 samples' frames dropped
    assert main(["emulate", "--fault", "explode", "-i", "virtual", "-c", "x"]) == 2


def test_health_frames_carry_the_observer_health(scenario):
    run = run_lockstep(replace(scenario, duration_s=0.5))
    health = NetworkCodec()["HEALTH_RL"]
    frames = [m for m in run.frames if m.arbitration_id == health.frame_id]
    assert frames, "no HEALTH_RL frame"
    v = health.decode(frames[-1].data)
    assert health.check(frames[-1].data)[0]
    assert v["Adaptation"] == 1 and v["FaultFlags"] == 0  # the bank settles for 2 s
    assert v["AdaptedMs"] == pytest.approx(2.27, abs=0.02)
    loop = run.gateway.corners["RL"]
    obs = loop.observer

    def sent():
        h, v = obs.health(), health.decode(loop.health_frame())
        assert v["NormalizedInnovation"] == pytest.approx(min(h.nis, 25.5), abs=0.051)
        assert v["SprungOffset"] == pytest.approx(h.offsets_mps2[0], abs=0.0051)
        assert v["UnsprungOffset"] == pytest.approx(h.offsets_mps2[1], abs=0.0051)
        assert v["AdaptedMs"] == pytest.approx(h.parameters["ms"], abs=0.0101)
        assert v["AdaptedC0"] == pytest.approx(h.parameters["c0"], abs=0.101)
        return h, v

    h, v = sent()
    assert h.offsets_mps2 != (0.0, 0.0) and v["Adaptation"] == 1
    # another member selected: its parameters go out; a frozen bank says so
    members = obs.members
    j = next(i for i, (p, _) in enumerate(members) if p.ms < 2.0 and p.c0 > 70.0)
    state = obs.snapshot()
    obs.restore(state._replace(bank=(j, *state.bank[1:4], True, *state.bank[5:])))
    h, v = sent()
    assert h.parameters["ms"] == members[j][0].ms < 2.0 and v["Adaptation"] == 3
    assert v["AdaptedMs"] == pytest.approx(members[j][0].ms, abs=0.0101)
    obs.restore(state)
    assert sent()[0].parameters["ms"] == 2.27


def test_a_silent_bus_is_warned_about_with_the_likely_causes(caplog, monkeypatch, default_observer):
    import logging

    import gateway.runtime.health as health

    monkeypatch.setattr(health, "SILENT_WARNING_S", 0.5)
    gw, thread = _gateway_thread(Config(bus=BusConfig("virtual", "test-silent")), default_observer)
    with caplog.at_level(logging.WARNING, logger="gateway.daemon"):
        wait_for(lambda: "wrong channel or bitrate" in caplog.text, "the silent-bus warning")
        gw.stop()
        thread.join(5)
    assert "no valid ACCEL_RL frame (0x102)" in caplog.text
    assert "wrong channel or bitrate" in caplog.text


def _reference_codecs(loop) -> None:
    """Give a corner cantools' own decoding and encoding in place of the generated ones."""
    from gateway.bus.codec import E2EStatus
    from gateway.runtime.corner import _FORCE_PACKED

    def unpacker(codec, names):
        def unpack(data):
            status, counter = codec.verify(data)
            if status is not E2EStatus.OK:
                return None
            v = codec.decode_reference(data)
            return (counter, *(v[n] for n in names))

        return unpack

    loop._unpack_accel = unpacker(loop.accel, ("SprungAccel", "UnsprungAccel"))
    loop._unpack_duty = unpacker(loop.duty, ("DutyCycle",))
    loop._frame_force = lambda counter, *v: loop.force.frame(
        bytearray(loop.force.encode_reference(dict(zip(_FORCE_PACKED, v, strict=True)), counter))
    )


@pytest.mark.slow
def test_the_fast_path_answers_as_the_reference_codecs_frame_for_frame(default_observer):
    """Every frame of a run with bus and sensor faults (lost, late, duplicated, corrupted,
    restarted, stuck, railed): the generated codecs give the same force frames, bit for
    bit, and the same counters as cantools' encoding and decoding in their place."""
    from gateway.sim.faults import Fault, FaultInjector, FaultPlan, frame_stream

    sim = simulate(replace(load_scenario("iso-d-switching"), duration_s=3.0))
    faults = (
        Fault("drop", rate=0.05),
        Fault("reorder", rate=0.02),
        Fault("duplicate", rate=0.02),
        Fault("corrupt_crc", rate=0.01),
        Fault("bad_counter", rate=0.01),
        Fault("wrong_length", rate=0.01),
        Fault("restart_counter", start_s=1.2),
        Fault("stuck", start_s=1.5, duration_s=0.1),
        Fault("railed", start_s=2.0, duration_s=0.05, value=1.0),
        Fault("drop", start_s=2.5, duration_s=0.03),
    )
    fast, ref = (Gateway(Config(), observer=default_observer) for _ in range(2))
    _reference_codecs(ref.corners["RL"])
    loop = fast.corners["RL"]
    inj = FaultInjector(FaultPlan(faults, 5), "RL")
    answered = 0
    for t, msg, _ in frame_stream(sim, loop.accel, loop.duty, None, inj):
        a, b = fast.handle(msg, t), ref.handle(msg, t)
        assert (a is None) == (b is None)
        if a is not None:
            assert a.data == b.data and a.arbitration_id == b.arbitration_id
            answered += 1
    ca, cb = fast.corners["RL"].counters, ref.corners["RL"].counters
    assert ca == cb and answered == ca.accel > 2500
    assert ca.lost and ca.late and ca.repeated and ca.bad_crc and ca.bad_counter
    assert ca.wrong_length and ca.repaired and ca.sensor_faults == 2


def test_lockstep_judges_gaps_by_the_counter_alone():
    run = run_lockstep(replace(load_scenario("iso-c"), duration_s=0.05))
    assert all(loop.accel_seq.period_s is None for loop in run.gateway.corners.values())
    gw = Gateway(Config())  # a daemon judges them by arrival time too
    assert gw.corners["RL"].accel_seq.period_s == pytest.approx(1e-3)


class _FlakyBus(VirtualBus):
    """A virtual bus whose receive fails while ``down`` is set (an interface going down)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.down = threading.Event()

    def _recv_internal(self, timeout):
        if self.down.is_set():
            raise can.CanOperationError("Network is down")
        return super()._recv_internal(timeout)


def test_a_bus_going_down_and_up_is_ridden_out(caplog, default_observer):
    import logging

    config = Config(bus=BusConfig("virtual", "test-flaky"), stale_after_s=0.05)
    codec = NetworkCodec()
    accel, force = codec["ACCEL_RL"], codec["FORCE_RL"]
    gw = Gateway(config, observer=default_observer)
    gw.bus = _FlakyBus(channel="test-flaky")
    gw.bus.down.set()
    src = can.Bus(interface="virtual", channel="test-flaky")
    thread = threading.Thread(target=gw.run, daemon=True)

    def sample(k):
        data = accel.encode({"SprungAccel": 0.1, "UnsprungAccel": -0.2}, k)
        src.send(can.Message(arbitration_id=accel.frame_id, is_extended_id=False, data=data))

    with caplog.at_level(logging.INFO, logger="gateway.daemon"):
        thread.start()
        rl = gw.corners["RL"]
        wait_for(lambda: rl.counters.recv_errors >= 10, "several failed receives, one warning")
        assert gw.corners["RL"].counters.accel == 0
        gw.bus.down.clear()
        wait_for(
            lambda: "bus back" in caplog.text, "the loop's pause after a failure, then 'bus back'"
        )
        for k in range(1, 4):
            sample(k)
        wait_for(lambda: gw.corners["RL"].counters.accel >= 3, "the three frames handled", 5)
        gw.stop()
        thread.join(5)
    answers = []
    while (m := src.recv(0.0)) is not None:
        if m.arbitration_id == force.frame_id:
            answers.append(m)
    src.shutdown()
    assert caplog.text.count("bus error: Network is down") == 1
    assert "bus back" in caplog.text
    assert gw.corners["RL"].counters.accel == 3 and len(answers) >= 3


def test_frames_the_filters_would_drop_are_neither_handled_nor_recorded(tmp_path, default_observer):
    """python-can filters the virtual bus in Python: the gateway leaves that to its dispatch
    by ID, and records what kernel filters would have passed, nothing else."""
    from gateway.recording.reader import read_recordings

    config = Config(bus=BusConfig("virtual", "test-nofilter"), record_dir=tmp_path)
    codec = NetworkCodec()
    accel, duty = codec["ACCEL_RL"], codec["DUTY_RL"]
    gw, thread = _gateway_thread(config, default_observer)
    assert gw.bus.filters is None  # python-can's own check: none
    src = can.Bus(interface="virtual", channel="test-nofilter")
    a = accel.encode({"SprungAccel": 0.1, "UnsprungAccel": -0.2}, 1)
    frames = [
        can.Message(arbitration_id=accel.frame_id, is_extended_id=False, data=a),
        can.Message(arbitration_id=accel.frame_id, is_extended_id=True, data=a),
        can.Message(arbitration_id=0x7F0, is_extended_id=False, data=a),
        can.Message(arbitration_id=duty.frame_id, is_extended_id=False, data=duty.encode({}, 1)),
    ]
    for m in frames:
        src.send(m)
    wait_for(lambda: gw.corners["RL"].counters.duty >= 1, "the duty-cycle frame handled", 5)
    gw.stop()
    thread.join(10)
    src.shutdown()
    rec = read_recordings(gw.recorder.files)
    rx = [(f.id, f.is_extended) for f in rec.frames if f.direction == "rx"]
    assert rx == [(accel.frame_id, False), (duty.frame_id, False)]
    assert gw.corners["RL"].counters.accel == 1 and gw.corners["RL"].counters.unexpected == 0
