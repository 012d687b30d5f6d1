"""The checks of the vcan bench, run where a vcan0 exists (see run.py).

The gateway runs as its own process (``python -m gateway run`` over ``socketcan``/``vcan0``,
recording to MCAP); this process is the plant emulator. Checks, on the real kernel path:

- force NRMSE of an ISO 8608 run in lockstep, against the offline figure of the same samples;
- kernel filters: a ``cangen`` flood of unrelated IDs during that run never reaches the
  gateway (its recording holds none of them) and costs no sample;
- ``candump`` output decodes with ``cantools decode`` and the project's DBC;
- ``ip link set vcan0 down`` / ``up``: the gateway reports it and carries on, no restart;
- a ``cansend`` frame with a bad CRC: rejected and counted;
- real-time pacing exercised at a low rate (the guest cannot keep 1 kHz);
- a run with faults (a second gateway process): frames dropped, swapped, with counter 15 or
  a wrong DLC, a counter restart, stuck values, and a ``cangen`` node babbling on the
  accelerometer's ID: each counted under its own name, the gateway alive to the end;
- four corners on CAN FD (a third gateway process, corners FL FR RL RR, the four-corner
  bench network ``dbc/damper_bench_fd.dbc``, recording): the vehicle scenario's four corners
  from one ``damper-gateway emulate`` process (the bench node, which sends the four corners'
  truth in one frame) in lockstep, every frame CAN FD with the bit-rate switch (vcan0 has
  the CAN FD MTU, 72), every sample of every corner answered, and in the recording each
  rear road the front's delayed by wheelbase / speed.

Prints one line ``VCAN-RESULT {json}``.
"""

from __future__ import annotations

import argparse
import dataclasses
import glob
import json
import re
import signal
import subprocess
import sys
import time
import traceback
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

DBC = ROOT / "dbc" / "damper_bench.dbc"
FD_DBC = ROOT / "dbc" / "damper_bench_fd.dbc"
CANFD_MTU = "72"  #: struct canfd_frame: a vcan carries CAN FD frames with this MTU
SAMPLES = 1500


def sh(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(list(args), capture_output=True, text=True, check=check)


def wait_for(path: Path, text: str, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if path.exists() and text in path.read_text(errors="replace"):
            return True
        time.sleep(0.2)
    return False


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--workdir", required=True)
    ap.add_argument("--only", choices=("four_corners",), help="run that check alone")
    args = ap.parse_args()
    work = Path(args.workdir)
    work.mkdir(parents=True, exist_ok=True)
    checks: dict[str, dict] = {}
    try:
        if args.only:
            vcan_up()
            checks[args.only] = four_corner_run(work)
        else:
            run_checks(work, checks)
    except Exception:
        checks["bench"] = {"passed": False, "error": traceback.format_exc()[-2000:]}
    passed = bool(checks) and all(c.get("passed") for c in checks.values())
    print("VCAN-RESULT " + json.dumps({"passed": passed, "checks": checks}), flush=True)
    return 0 if passed else 1


def vcan_up() -> None:
    """vcan0, up, with the CAN FD MTU (it carries classic and CAN FD frames)."""
    if not Path("/sys/class/net/vcan0").exists():
        sh("ip", "link", "add", "dev", "vcan0", "type", "vcan")
    sh("ip", "link", "set", "vcan0", "down")
    sh("ip", "link", "set", "vcan0", "mtu", CANFD_MTU)
    sh("ip", "link", "set", "up", "vcan0")


def _gateway_config(work: Path) -> Path:
    """The first gateway's configuration: socketcan on vcan0, recording to work/rec."""
    config = work / "gateway.toml"
    config.write_text(f"""
[bus]
interface = "socketcan"
channel = "vcan0"
bitrate = 1000000
[gateway]
stale_after_s = 3.0
duty_timeout_s = 5.0
init_s = 0.5
[record]
dir = "{work / 'rec'}"
""")
    return config


@dataclasses.dataclass
class Drive:
    """What the emulator's phases of :func:`run_checks` measured."""

    scenario: object
    lockstep_s: float
    paced_s: float
    stats: object  #: the paced run's emulator statistics
    send_errors: int


def _drive(cfg, bus, codec) -> Drive:
    """The emulator's phases against the running gateway: a lockstep run under a flood of
    unrelated IDs, the link down and up, a bad CRC, real-time pacing at a low rate."""
    from gateway.sim import Emulator
    from gateway.sim import load_scenario

    # 1. lockstep ISO 8608 run, with a flood of unrelated IDs
    scenario = dataclasses.replace(load_scenario("iso-c"), duration_s=(SAMPLES - 1) / 1000.0)
    flood = [subprocess.Popen(["cangen", "vcan0", "-g", "1", "-I", ident, "-L", "8", "-D", "r"])
             for ident in ("7F0", "300")]
    emu = Emulator(scenario, cfg, bus, codec=codec, reply_timeout_s=20.0)
    t0 = time.monotonic()
    emu.run(SAMPLES)
    lockstep_s = time.monotonic() - t0
    for p in flood:
        p.terminate()
        p.wait()

    # 2. the link goes down and up again
    sh("ip", "link", "set", "vcan0", "down")
    time.sleep(2.5)
    sh("ip", "link", "set", "vcan0", "up")
    time.sleep(2.5)
    more = dataclasses.replace(scenario, duration_s=0.299, seed=scenario.seed + 1)
    emu2 = Emulator(more, cfg, bus, codec=codec, reply_timeout_s=20.0)
    emu2.run()

    # 3. a frame with a bad CRC
    accel = codec["ACCEL_RL"]
    good = bytearray(accel.encode({"SprungAccel": 1.0, "UnsprungAccel": 1.0}, 5))
    good[0] ^= 0xFF
    sh("cansend", "vcan0", f"{accel.frame_id:03X}#{bytes(good).hex().upper()}")
    time.sleep(0.5)

    # 4. real-time pacing at a low rate (20 Hz, the plant at 2 kHz: the guest cannot keep 1 kHz)
    slow = dataclasses.replace(scenario, duration_s=1.0, sample_rate_hz=20.0, plant_rate_hz=2000.0)
    emu3 = Emulator(slow, cfg, bus, codec=codec, pacing="realtime")
    t0 = time.monotonic()
    stats = emu3.run()
    paced_s = time.monotonic() - t0
    time.sleep(1.0)                      # let the gateway take the last paced sample
    bus.shutdown()
    send_errors = emu.stats.send_errors + emu2.stats.send_errors + emu3.stats.send_errors
    return Drive(scenario, lockstep_s, paced_s, stats, send_errors)


def _recorded_checks(work: Path, codec, drive: Drive, counters: dict, dropped, dump_text: str,
                     checks: dict) -> None:
    """From the recording: the force NRMSE against the offline figure, the kernel filters."""
    from gateway.util.metrics import nrmse
    from gateway.observer import Observer, ObserverFile
    from gateway.sim import simulate
    from gateway.recording.reader import read_recordings
    from gateway.recording.review import bus_force_nrmse, force_series

    lockstep_s, send_errors = drive.lockstep_s, drive.send_errors
    rec = read_recordings(sorted(glob.glob(str(work / "rec" / "*.mcap"))))
    series = force_series(rec, codec, "RL")          # phase 1: the first SAMPLES samples
    if series.true_force_n is None:
        raise RuntimeError("no truth frames in the recording")
    bus_nrmse = bus_force_nrmse(series.force_n[:SAMPLES], series.true_force_n[:SAMPLES], 1000.0)
    sim = simulate(drive.scenario)
    offline = nrmse(Observer(ObserverFile.load()).run(sim.accel, sim.duty_cycle)[0],
                    sim.force_n, sim.time_s)
    checks["nrmse"] = {"passed": bool(bus_nrmse < 1.1 * offline and bus_nrmse < 0.0234),
                       "bus": bus_nrmse, "offline": offline, "samples": SAMPLES,
                       "lockstep_s": round(lockstep_s, 1),
                       "recorder": dropped.groups() if dropped else None,
                       "recorded_force_frames": len(series.force_n),
                       "ms_per_sample": round(1e3 * lockstep_s / SAMPLES, 2)}
    seen_ids = {f.id for f in rec.frames if f.direction == "rx"}
    flood_lines = sum(1 for ln in dump_text.splitlines() if " 7F0 " in ln or " 300 " in ln)
    checks["kernel_filters"] = {
        "passed": bool(flood_lines > 100 and not seen_ids & {0x7F0, 0x300}
                       and int(counters.get("accel", 0)) == SAMPLES + 300 + 21 - send_errors),
        "flood_frames_on_the_bus": flood_lines, "ids_the_gateway_saw": sorted(seen_ids),
        "accel_counted": int(counters.get("accel", 0)), "accel_sent": SAMPLES + 300 + 21,
        "emulator_send_errors": send_errors}


def _bus_checks(log: str, returncode, counters: dict, drive: Drive, dump_text: str,
                checks: dict) -> None:
    """From candump and the gateway's log: cantools decodes every frame, the link down and
    up reported, the bad CRC counted, the paced run's timing."""
    stats, paced_s = drive.stats, drive.paced_s
    decoded = subprocess.run([sys.executable, "-m", "cantools", "decode", "--single-line",
                              str(DBC)], input=dump_text, capture_output=True, text=True)
    n_force = decoded.stdout.count("FORCE_RL(")
    n_accel = decoded.stdout.count("ACCEL_RL(")
    captured_force = sum(1 for ln in dump_text.splitlines() if " 122 " in ln)
    captured_accel = sum(1 for ln in dump_text.splitlines() if " 102 " in ln)
    # every frame candump captured decodes (candump itself may drop some under the flood)
    checks["candump_cantools"] = {"passed": decoded.returncode == 0 and n_force == captured_force
                                  and n_accel == captured_accel and n_force > 0.9 * SAMPLES,
                                  "force_frames": [captured_force, n_force],
                                  "accel_frames": [captured_accel, n_accel]}
    checks["link_down_up"] = {"passed": "link vcan0 is down" in log and "is up again" in log
                              and returncode == 0,
                              "reported": [ln for ln in log.splitlines() if "link vcan0" in ln][:4]}
    checks["bad_crc"] = {"passed": int(counters.get("bad_crc", 0)) == 1,
                         "bad_crc": int(counters.get("bad_crc", 0))}
    checks["realtime_pacing"] = {"passed": stats.samples == 21 and 0.9 < paced_s < 2.0,
                                 "samples": stats.samples, "seconds": round(paced_s, 2),
                                 "late": stats.late,
                                 "max_lateness_ms": round(stats.max_lateness_s * 1e3, 1)}


def run_checks(work: Path, checks: dict) -> None:
    vcan_up()
    config = _gateway_config(work)
    t_start = time.monotonic()
    gw_log = work / "gateway.log"
    gateway = subprocess.Popen([sys.executable, "-m", "gateway", "run", "--config", str(config)],
                               stderr=open(gw_log, "w"), cwd=ROOT)  # noqa: SIM115 - the process's
    dump = open(work / "candump.txt", "w")  # noqa: SIM115 - candump's stdout until it ends
    candump = subprocess.Popen(["candump", "vcan0"], stdout=dump)

    # imported while the gateway starts (the guest takes long over them; the wait below
    # starts after them), as the helpers below use them
    from gateway.bus.codec import NetworkCodec
    from gateway.config import load_config
    from gateway.sim import Emulator  # noqa: F401
    from gateway.util.metrics import nrmse  # noqa: F401
    from gateway.observer import Observer, ObserverFile  # noqa: F401
    from gateway.sim import simulate  # noqa: F401
    from gateway.recording.reader import read_recordings  # noqa: F401
    from gateway.recording.review import bus_force_nrmse, force_series  # noqa: F401
    from gateway.sim import load_scenario  # noqa: F401

    codec = NetworkCodec(DBC)
    cfg = load_config(config)
    force_id = codec["FORCE_RL"].frame_id
    if not wait_for(gw_log, "open, corners", 240):
        raise RuntimeError("the gateway did not open the bus: " + gw_log.read_text()[-2000:])
    checks["startup"] = {"passed": True, "seconds": round(time.monotonic() - t_start, 1)}
    bus = cfg.bus.open(can_filters=[{"can_id": force_id, "can_mask": 0x7FF, "extended": False}])
    drive = _drive(cfg, bus, codec)

    gateway.send_signal(signal.SIGTERM)
    gateway.wait(timeout=120)
    candump.terminate()
    candump.wait()
    dump.close()
    log = gw_log.read_text(errors="replace")
    counters = dict(re.findall(r"(\w+)=(\d+)", next(
        ln for ln in reversed(log.splitlines()) if "corner RL: accel=" in ln)))
    dropped = re.search(r"recording: (\d+) records to the writer, (\d+) dropped", log)
    dump_text = (work / "candump.txt").read_text(errors="replace")
    _recorded_checks(work, codec, drive, counters, dropped, dump_text, checks)
    _bus_checks(log, gateway.returncode, counters, drive, dump_text, checks)
    checks["faults"] = fault_run(work, config, cfg, codec, drive.scenario)
    try:                     # its own verdict: a failure here leaves the checks above standing
        checks["four_corners"] = four_corner_run(work)
    except Exception:
        checks["four_corners"] = {"passed": False, "error": traceback.format_exc()[-2000:]}


def fault_run(work: Path, config: Path, cfg, codec, scenario) -> dict:
    """A second gateway (no recording) and an emulator injecting faults, in lockstep."""
    from gateway.sim import Emulator
    from gateway.sim import Fault, FaultPlan

    gw_log = work / "gateway-faults.log"
    plain = work / "gateway-faults.toml"             # the same configuration, no recording
    plain.write_text(config.read_text().split("[record]")[0])
    gateway = subprocess.Popen([sys.executable, "-m", "gateway", "run", "--config", str(plain)],
                               stderr=open(gw_log, "w"), cwd=ROOT)  # noqa: SIM115 - the process's
    if not wait_for(gw_log, "open, corners", 240):
        raise RuntimeError("the fault gateway did not open the bus: " + gw_log.read_text()[-2000:])
    force_id = codec["FORCE_RL"].frame_id
    bus = cfg.bus.open(can_filters=[{"can_id": force_id, "can_mask": 0x7FF, "extended": False}])
    plan = FaultPlan((Fault("drop", rate=0.05), Fault("reorder", rate=0.03),
                      Fault("bad_counter", rate=0.02), Fault("wrong_length", rate=0.02),
                      Fault("restart_counter", start_s=0.1575),      # counter 7 → 0
                      Fault("stuck", start_s=0.25, duration_s=0.05)), seed=9)
    faulty = dataclasses.replace(scenario, duration_s=0.399, seed=scenario.seed + 2)
    emu = Emulator(faulty, cfg, bus, codec=codec, reply_timeout_s=20.0, faults=plan,
                   fault_reply_timeout_s=1.0)
    babble = subprocess.Popen(["cangen", "vcan0", "-g", "2", "-I",
                               f"{codec['ACCEL_RL'].frame_id:03X}", "-L", "6", "-D", "r"])
    try:
        emu.run()
    finally:
        babble.terminate()
        babble.wait()
        bus.shutdown()
    time.sleep(1.0)
    gateway.send_signal(signal.SIGTERM)
    gateway.wait(timeout=120)
    log = gw_log.read_text(errors="replace")
    line = next((ln for ln in reversed(log.splitlines()) if "corner RL: accel=" in ln), "")
    c = {k: int(v) for k, v in re.findall(r"(\w+)=(\d+)", line)}
    want = ("lost", "late", "bad_counter", "wrong_length", "restarts", "sensor_faults", "bad_crc")
    return {"passed": gateway.returncode == 0 and all(c.get(k, 0) > 0 for k in want)
            and c.get("errors", 1) == 0 and c.get("accel", 0) > 300,
            "counters": {k: c.get(k) for k in (*want, "accel", "errors")},
            "unanswered": emu.stats.unanswered, "returncode": gateway.returncode}


FOUR_CORNER_S = 0.25         #: short: the emulator and a gateway share the guest's 2 CPUs


def _four_config(work: Path, corners: tuple[str, ...]) -> Path:
    """The four-corner gateway's configuration: CAN FD on vcan0, recording to work/rec-four."""
    config = work / "gateway-four.toml"
    config.write_text(f"""
[bus]
interface = "socketcan"
channel = "vcan0"
fd = true
bitrate = 1000000
data_bitrate = 5000000
[gateway]
dbc = "{FD_DBC}"
corners = {list(corners)!r}
stale_after_s = 3.0
duty_timeout_s = 5.0
init_s = 0.1
[record]
dir = "{work / 'rec-four'}"
[messages]
truth = "TRUTH"
""".replace("'", '"'))
    return config


def four_corner_run(work: Path) -> dict:
    """A gateway with four corners and the emulator of the four, on CAN FD, in lockstep."""
    from gateway.bus.codec import NetworkCodec
    from gateway.recording.reader import read_recordings
    from gateway.recording.review import force_series
    from gateway.sim import load_scenario

    codec = NetworkCodec(FD_DBC)

    corners = ("FL", "FR", "RL", "RR")
    config = _four_config(work, corners)
    gw_log = work / "gateway-four.log"
    with open(gw_log, "w") as gw_err:
        gateway = subprocess.Popen([sys.executable, "-m", "gateway", "run", "--config",
                                    str(config)], stderr=gw_err, cwd=ROOT)
    if not wait_for(gw_log, "open, corners", 240):
        raise RuntimeError("the four-corner gateway did not open the bus: "
                           + gw_log.read_text()[-2000:])
    t0 = time.monotonic()
    candump = subprocess.Popen(["candump", "-L", "vcan0"], stdout=subprocess.PIPE, text=True)
    emulator = subprocess.Popen(
        [sys.executable, "-m", "gateway", "emulate", "--scenario", "vehicle-iso-c",
         "--pacing", "lockstep", "--duration", str(FOUR_CORNER_S), "--config", str(config)],
        stderr=subprocess.PIPE, text=True, cwd=ROOT)
    output = emulator.communicate(timeout=600)[1]
    elapsed = time.monotonic() - t0
    time.sleep(1.0)
    gateway.send_signal(signal.SIGTERM)
    gateway.wait(timeout=120)
    candump.send_signal(signal.SIGINT)
    dumped = candump.communicate(timeout=30)[0].splitlines()
    # candump -L: "(t) vcan0 123##<flags><data>" for CAN FD (flags: 1 BRS, 2 ESI, 4 FDF),
    # "123#<data>" for classic
    fd_flags = {int(ln.split()[2].split("##")[1][:1], 16) for ln in dumped if "##" in ln}
    classic = sum("##" not in ln for ln in dumped if ln.startswith("("))
    log = gw_log.read_text(errors="replace")
    n = round(FOUR_CORNER_S * 1000) + 1
    counters = {}
    for c in corners:
        line = next((ln for ln in reversed(log.splitlines()) if f"corner {c}: accel=" in ln), "")
        counters[c] = {k: int(v) for k, v in re.findall(r"(\w+)=(\d+)", line)}
    rec = read_recordings(sorted(glob.glob(str(work / "rec-four" / "*.mcap"))))
    series = {c: force_series(rec, codec, c) for c in corners}
    sc = load_scenario("vehicle-iso-c")
    assert sc.vehicle is not None
    k = round(sc.vehicle.wheelbase_m / sc.vehicle.speed.speeds_mps[0] * 1000)
    roads = {c: r for c in corners if (r := series[c].road_m) is not None and len(r) >= n}
    if len(roads) < len(corners):
        return {"passed": False, "error": "no truth frames in the four-corner recording"}
    road_error = max(float(np.max(np.abs(roads[f"R{s}"][k:n] - roads[f"F{s}"][:n - k])))
                     for s in "LR")
    return {"passed": gateway.returncode == 0 and emulator.returncode == 0
            and classic == 0 and bool(fd_flags)
            and all(f & 1 and not f & 2 for f in fd_flags)  # every frame FD, BRS, no ESI
            and all(counters[c].get("accel") == n and counters[c].get("lost") == 0
                    and counters[c].get("errors") == 0 for c in corners)
            and all(len(series[c].force_n) == n for c in corners) and road_error <= 1e-4,
            "samples_per_corner": n, "seconds": round(elapsed, 1),
            "counters": {c: {k: counters[c].get(k) for k in ("accel", "lost", "errors")}
                         for c in corners},
            "force_frames": {c: len(series[c].force_n) for c in corners},
            "rear_road_minus_front_delayed_max_m": road_error,
            "frames_seen_by_candump": len(dumped), "classic_frames": classic,
            "fd_flags": sorted(fd_flags),
            "emulator": output.strip().splitlines()[-1:]}


if __name__ == "__main__":
    sys.exit(main())
