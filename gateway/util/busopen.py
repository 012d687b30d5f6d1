"""A bus that does not open or fails, in words: python-can's and the operating system's
errors, with what to do about them.

:func:`bus_hint` reads the error number of an exception (an ``OSError``'s ``errno``, a
``can.CanError``'s ``error_code``, or the same of the exception it was raised from) and,
for SocketCAN, says what is missing: the kernel's CAN modules (``EAFNOSUPPORT``), the
device (``ENODEV``, with the CAN devices this machine has: :func:`can_devices`), the link
(``ENETDOWN``) or a permission (``EPERM``, ``EACCES``); for ``udp_multicast``, msgpack.
:data:`CHOOSE_BUS` names the ways
to choose a bus, for the commands that refuse python-can's in-process ``virtual`` bus by
default.
"""

from __future__ import annotations

import errno
from pathlib import Path

#: the network devices of this machine (``/sys/class/net/<name>/type``: ``ARPHRD_*``)
SYS_CLASS_NET = Path("/sys/class/net")
ARPHRD_CAN = 280  #: ``<linux/if_arp.h>``: a CAN device (can0, vcan0, slcan0, …)
#: python-can's ``udp_multicast`` IPv4 group (``UdpMulticastBus.DEFAULT_GROUP_IPv4``)
UDP_MULTICAST_GROUP = "239.74.163.2"

VCAN_RECIPE = "modprobe vcan; ip link add dev vcan0 type vcan; ip link set up vcan0"
UDP_MULTICAST_HINT = (
    "python-can's udp_multicast interface connects processes on one machine: "
    f"`-i udp_multicast -c {UDP_MULTICAST_GROUP}`"
)
CHOOSE_BUS = (
    "choose one with -i/-c (e.g. `-i socketcan -c vcan0`, "
    f"`-i udp_multicast -c {UDP_MULTICAST_GROUP}`), the configuration's [bus] section "
    '(--config: interface = "socketcan", channel = "can0"), or python-can\'s '
    "configuration (~/can.conf, /etc/can.conf, ~/.can, ~/.canrc, or CAN_INTERFACE and "
    "CAN_CHANNEL in the environment); `-i virtual -c NAME` asks for the in-process bus itself"
)


def error_number(err: BaseException | None) -> int | None:
    """The error number of ``err`` or of the exceptions it was raised from (python-can
    wraps the OS's ``OSError`` in a ``CanError`` with its number as ``error_code``)."""
    seen: set[int] = set()
    while err is not None and id(err) not in seen:
        seen.add(id(err))
        number = getattr(err, "errno", None) or getattr(err, "error_code", None)
        if isinstance(number, int) and number > 0:
            return number
        err = err.__cause__ or err.__context__
    return None


def can_devices(root: Path = SYS_CLASS_NET) -> list[str]:
    """The CAN network devices of this machine (their type ``ARPHRD_CAN``), sorted."""
    try:
        entries = list(root.iterdir())
    except OSError:
        return []
    found = []
    for entry in entries:
        try:
            if int((entry / "type").read_text().strip()) == ARPHRD_CAN:
                found.append(entry.name)
        except (OSError, ValueError):
            continue
    return sorted(found)


def _devices_text(root: Path) -> str:
    found = can_devices(root)
    if found:
        return f"this machine's CAN devices: {', '.join(found)}"
    return "this machine has no CAN device"


def _socketcan_hint(number: int, channel: object, root: Path) -> str | None:
    dev = str(channel) if channel not in (None, "") else "can0"
    if number == errno.EAFNOSUPPORT:
        return (
            "this kernel has no SocketCAN (AF_CAN): load the modules: `modprobe can can_raw "
            f"vcan` (a virtual bus: `{VCAN_RECIPE}`); on a kernel without them, "
            f"{UDP_MULTICAST_HINT} (under systemd, RestrictAddressFamilies= must name AF_CAN)"
        )
    if number == errno.ENODEV:
        return (
            f"no CAN device {dev!r} ({_devices_text(root)}): a virtual one: `{VCAN_RECIPE}`; "
            "a real one is named by its driver (can0, …)"
        )
    if number == errno.ENETDOWN:
        return (
            f"the link {dev} is down: `ip link set up {dev}` (a real CAN device needs its "
            f"bitrate: `ip link set {dev} up type can bitrate 500000`)"
        )
    if number in (errno.EPERM, errno.EACCES):
        return (
            "not permitted to open a raw CAN socket: on a stock kernel this needs no "
            "privilege, so a security policy refused it; grant the process CAP_NET_RAW "
            "(systemd: AmbientCapabilities=CAP_NET_RAW; a container: --cap-add NET_RAW) or "
            "allow AF_CAN sockets in its sandbox (RestrictAddressFamilies=, seccomp)"
        )
    return None


def bus_hint(
    err: BaseException, interface: str, channel: object, *, root: Path = SYS_CLASS_NET
) -> str | None:
    """What to do about ``err``, raised opening, reading or writing ``interface`` on
    ``channel``; None when there is nothing to add to its own message."""
    number = error_number(err)
    if interface == "udp_multicast" and "msgpack" in str(err):
        return (
            "python-can's udp_multicast encodes frames with msgpack: `pip install msgpack` "
            "(python-can's multicast extra)"
        )
    if interface == "socketcan":
        if number is None and "interface name too long" in str(err):
            number = errno.ENODEV  # CPython's own check, before the kernel sees the name
        return None if number is None else _socketcan_hint(number, channel, root)
    if number == errno.EAFNOSUPPORT:
        return (
            f"this machine or its sandbox forbids the sockets {interface} needs (under "
            "systemd, RestrictAddressFamilies= must name their family)"
        )
    if number in (errno.EPERM, errno.EACCES):
        return f"not permitted to open the {interface} bus (the device's or socket's permission)"
    return None
