"""The vcan bench (bench/vcan): gateway and emulator as separate processes over SocketCAN.

On a kernel with vcan it runs here; otherwise inside Debian's kernel under qemu (`make test`
installs qemu, the kernel, busybox and can-utils as root on Debian). One bench run feeds
every test below.
"""

import json
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import missing_system_package

pytestmark = [pytest.mark.vcan, pytest.mark.timeout(1300)]  # the bench itself may take 1200 s

RUN = Path(__file__).resolve().parents[1] / "bench" / "vcan" / "run.py"


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    out = tmp_path_factory.mktemp("vcan") / "result.json"
    r = subprocess.run(
        [sys.executable, str(RUN), "--json", str(out)], capture_output=True, text=True, timeout=1200
    )
    if r.returncode == 3:
        pytest.skip(missing_system_package(r.stdout.strip()))
    assert out.exists(), r.stdout[-3000:] + r.stderr[-3000:]
    return json.loads(out.read_text())


@pytest.mark.parametrize(
    "check",
    [
        "startup",
        "nrmse",
        "kernel_filters",
        "candump_cantools",
        "link_down_up",
        "bad_crc",
        "realtime_pacing",
        "faults",
        "four_corners",
    ],
)
def test_vcan_bench(bench, check):
    assert "bench" not in bench["checks"], bench["checks"].get("bench")
    assert bench["checks"][check]["passed"], json.dumps(bench["checks"][check], indent=1)
