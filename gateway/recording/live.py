"""The live view: decoded channels, estimate and health over the Foxglove WebSocket protocol.

``damper-gateway run --live [HOST:]PORT`` (and ``emulate``, ``demo``) serves, with the
``foxglove-sdk`` package (the ``live`` extra), what the recording holds, on the same topics
and with the same JSON schemas, so one Foxglove layout serves a bench run as it happens and
its recording afterwards:

``/can/<channel>/decoded/<MESSAGE>``  each DBC message's signals, physical values (schema
                                      name: the message's name)
``/observer/<corner>``                force, status, states, innovation, latency
                                      (``damper_gateway/Estimate``)
``/gateway/counters``                 the loop's counters, every second
                                      (``damper_gateway/Counters``)

and the health of each corner as Foxglove status messages (a warning while ``STALE`` or
``DEGRADED``, shown by the app's problems list). ``log_time`` is the frame's timestamp in ns.

:class:`LiveView` takes the calls the daemon makes on its recorder (``step``, ``frame``,
``counters``, ``flush``, ``stop``; ``sent``, ``dropped``, ``failed``, ``files``) and is a
python-can :class:`~can.Listener` too (for :class:`can.Notifier`, as the emulator uses it).
It never blocks the loop: with no client subscribed a call returns at once; otherwise it
appends the record to a bounded queue (full: dropped and counted), and a publisher thread
decodes, serialises and hands each message to the SDK, which queues it per client (the
oldest dropped for a slow client, ``message_backlog_size``) and sends it from its own
thread. The publisher yields the interpreter lock after every record, so the loop never
waits for more than one record's work. :class:`Fanout` feeds several such sinks (the MCAP
recorder and the live view) behind the one the daemon calls.
"""

from __future__ import annotations

import argparse
import collections
import logging
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import can

from gateway.bus.codec import NetworkCodec, Status
from gateway.errors import DamperGatewayError
from gateway.recording.sink import observer_schema
from gateway.recording.writer import open_recorder
from gateway.runtime import NullRecorder, Recorder, Step
from gateway.util.deps import require

if TYPE_CHECKING:  # the SDK is optional: imported when a view starts
    from foxglove.websocket import ServerListener

log = logging.getLogger("gateway.live")  # the name it has always logged under

DEFAULT_HOST = "127.0.0.1"
QUEUE_RECORDS = 20_000  #: records waiting for the publisher (20 s of one corner at 1 kHz)
BACKLOG_MESSAGES = 4096  #: the SDK's queue per client
_IDLE_S = 0.01  #: the publisher's sleep with nothing to publish

COUNTERS_SCHEMA = {
    "title": "damper_gateway/Counters",
    "type": "object",
    "description": "the loop's counters per corner",
    "additionalProperties": {"type": "object", "additionalProperties": {"type": "integer"}},
}


def estimate_schema(state_names: tuple[str, ...] | list[str]) -> dict[str, Any]:
    """``damper_gateway/Estimate``, the recording's ``/observer/<corner>`` schema, with the
    status names enumerated."""
    schema = observer_schema(list(state_names))
    schema["properties"]["status"]["enum"] = [s.name for s in Status]
    return schema


def message_schema(codec_message: Any) -> dict[str, Any]:
    """A DBC message's decoded signals (all of them, as ``decode_simple`` returns them)."""
    return {
        "title": codec_message.name,
        "type": "object",
        "description": f"{codec_message.name} (0x{codec_message.frame_id:X}), physical values",
        "properties": {s.name: {"type": "number"} for s in codec_message.signals},
    }


def parse_address(text: str) -> tuple[str, int]:
    """``[HOST:]PORT`` → (host, port); the host defaults to 127.0.0.1, IPv6 in brackets."""
    host, sep, port = text.rpartition(":")
    host = host.strip("[]") if sep else DEFAULT_HOST
    try:
        number = int(port)
    except ValueError:
        number = -1
    if not 0 <= number <= 65535 or (sep and not host):
        raise DamperGatewayError(
            f"--live {text!r}: expected [HOST:]PORT, e.g. 8765 or 0.0.0.0:8765 (all interfaces)"
        )
    return host, number


def address_argument(text: str) -> tuple[str, int]:
    """``argparse`` type of ``--live``."""
    try:
        return parse_address(text)
    except DamperGatewayError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def add_live_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--live",
        metavar="[HOST:]PORT",
        type=address_argument,
        help="serve the decoded channels, the estimate and the health to the "
        "Foxglove app (WebSocket; HOST defaults to 127.0.0.1, 0.0.0.0 for "
        "every interface; needs the 'live' extra)",
    )


def check_live(args: argparse.Namespace) -> None:
    """Before any work: with ``--live``, the foxglove-sdk package is there (else one
    :class:`~gateway.errors.DependencyError`, exit 2)."""
    if getattr(args, "live", None) is not None:
        require("--live", "live", "foxglove")


class _Subscriptions:
    """The SDK's server listener: which channels have a subscriber (called on its thread)."""

    def __init__(self) -> None:
        self.by_channel: collections.Counter[int] = collections.Counter()
        self.clients: set[int] = set()

    def on_subscribe(self, client: Any, channel: Any) -> None:
        self.by_channel[channel.id] += 1
        self.clients.add(client.id)

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        self.by_channel[channel.id] -= 1
        if self.by_channel[channel.id] <= 0:
            del self.by_channel[channel.id]


class LiveView(Recorder, can.Listener):
    """A Foxglove WebSocket server fed as the daemon feeds its recorder; never blocks the caller."""

    active = True
    sent: int = 0  #: records published
    dropped: int = 0  #: records dropped: the publisher was behind

    def __init__(
        self,
        host: str = DEFAULT_HOST,
        port: int = 8765,
        *,
        codec: NetworkCodec | None = None,
        channel: str = "can0",
        corners: tuple[str, ...] = ("RL",),
        state_names: tuple[str, ...] = (),
        name: str = "damper-gateway",
        queue_records: int = QUEUE_RECORDS,
        health_from: dict[int, str] | None = None,
    ) -> None:
        """Serve on ``host:port`` (0: any free port, then :attr:`port`); ``channel`` names the
        bus in the topics; ``health_from`` maps a force frame's ID to its corner, for the
        health when no estimate comes (a view of the bus, as the emulator's)."""
        require("the live view", "live", "foxglove")
        import foxglove

        self._foxglove = foxglove
        self.codec = codec or NetworkCodec()
        self.bus_channel = channel
        self.state_names = tuple(state_names)
        self.status: dict[str, Status] = {}
        self._health_from = dict(health_from or {})
        self._watch: tuple[can.Notifier, can.BusABC] | None = None
        self._queue: collections.deque[tuple[Any, ...]] = collections.deque()
        self._max = queue_records
        self._subs = _Subscriptions()
        self._context = foxglove.Context()
        self._channels: dict[str, Any] = {}
        self._decoded: dict[int, Any] = {}
        for fid, c in self.codec.by_id.items():
            self._decoded[fid] = self._channel(
                f"/can/{channel}/decoded/{c.name}", message_schema(c.message)
            )
        self._estimate = {
            corner: self._channel(f"/observer/{corner}", estimate_schema(self.state_names))
            for corner in corners
        }
        self._counters = self._channel("/gateway/counters", COUNTERS_SCHEMA)
        try:
            self.server = foxglove.start_server(
                name=name,
                host=host,
                port=port,
                context=self._context,
                server_listener=cast("ServerListener", self._subs),
                message_backlog_size=BACKLOG_MESSAGES,
            )
        except Exception as err:  # the SDK raises its own error types for bind failures
            raise DamperGatewayError(f"--live {host}:{port}: cannot serve: {err}") from None
        self.host = host
        self.port = self.server.port
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._publish_loop, name="live-view", daemon=True)
        self._thread.start()
        log.info(
            "live view on ws://%s:%d (Foxglove: open connection, Foxglove WebSocket)",
            host,
            self.port,
        )

    @classmethod
    def for_gateway(
        cls, address: tuple[str, int], config: Any, codec: NetworkCodec, observer_file: Any
    ) -> LiveView:
        """The daemon's view: its bus channel, corners and observer states."""
        return cls(
            *address,
            codec=codec,
            channel=str(config.bus.channel),
            corners=config.corners,
            state_names=tuple(observer_file.state_names),
        )

    def _channel(self, topic: str, schema: dict[str, Any]) -> Any:
        ch = self._foxglove.Channel(topic, schema=schema, context=self._context)
        self._channels[topic] = ch
        return ch

    @property
    def topics(self) -> list[str]:
        return list(self._channels)

    @property
    def subscribed(self) -> int:
        """Channels with at least one subscriber."""
        return len(self._subs.by_channel)

    # ---- the loop's side: one check, one append --------------------------------------------
    def _push(self, record: tuple[Any, ...]) -> None:
        if not self._subs.by_channel:
            return
        if len(self._queue) >= self._max:
            self.dropped += 1
            if self.dropped in (1, 100, 10_000):
                log.warning("live view: %d records dropped (the publisher is behind)", self.dropped)
            return
        self._queue.append(record)

    def frame(self, msg: can.Message, direction: str) -> None:
        self._push(("frame", msg))

    def on_message_received(self, msg: can.Message) -> None:  # python-can Listener
        self._push(("frame", msg))

    def step(self, step: Step) -> None:
        s = step
        self._push(
            (
                "step",
                s.rx,
                s.tx,
                s.corner,
                s.force_n,
                s.status,
                s.samples,
                s.latency_us,
                s.innovation.tolist(),
                s.states.tolist(),
            )
        )

    def counters(self, record: dict[str, Any], timestamp: float) -> None:
        self._push(("counters", record, timestamp))

    def flush(self) -> None:
        """Nothing to do: the publisher thread drains the queue."""

    # ---- the publisher thread ---------------------------------------------------------------
    def _publish_loop(self) -> None:
        queue = self._queue
        while not self._stop.is_set():
            try:
                record = queue.popleft()
            except IndexError:
                time.sleep(_IDLE_S)
                continue
            try:
                self._publish(record)
                self.sent += 1
            except Exception as err:  # never let a bad record end the view
                log.warning("live view: record not published: %s", err)
            time.sleep(0)  # let the loop have the interpreter lock

    def _publish(self, record: tuple[Any, ...]) -> None:
        kind = record[0]
        if kind == "frame":
            self._publish_frame(record[1])
        elif kind == "step":
            (_, rx, tx, corner, force, status, samples, latency_us, innovation, states) = record
            self._publish_frame(rx)
            self._publish_frame(tx)
            self._health(corner, Status(status))
            ch = self._estimate.get(corner)
            if ch is not None and ch.has_sinks():
                named = dict(zip(self.state_names, states, strict=False))
                ch.log(
                    {
                        "corner": corner,
                        "force_n": force,
                        "status": Status(status).name,
                        "status_code": status,
                        "states": named,
                        "innovation_mps2": innovation,
                        "latency_us": latency_us,
                        "samples": samples,
                    },
                    log_time=int(rx.timestamp * 1e9),
                )
        elif kind == "counters":
            _, counts, timestamp = record
            if self._counters.has_sinks():
                self._counters.log(counts, log_time=int(timestamp * 1e9))

    def _publish_frame(self, msg: can.Message) -> None:
        ch = self._decoded.get(msg.arbitration_id)
        if ch is None or msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame:
            return
        codec = self.codec.by_id[msg.arbitration_id]
        if len(msg.data) != codec.length:
            return
        corner = self._health_from.get(msg.arbitration_id)
        if corner is not None:
            status = int(codec.decode(msg.data).get("Status", -1))
            if status in Status._value2member_map_:
                self._health(corner, Status(status))
        if ch.has_sinks():
            ch.log(codec.decode(msg.data), log_time=int(msg.timestamp * 1e9))

    def _health(self, corner: str, status: Status) -> None:
        """A Foxglove status message when a corner's status changes."""
        if self.status.get(corner) is status:
            return
        self.status[corner] = status
        level = self._foxglove.StatusLevel
        bad = status in (Status.STALE, Status.DEGRADED)
        self.server.publish_status(
            f"corner {corner}: {status.name}",
            level.Warning if bad else level.Info,
            id=f"status-{corner}",
        )

    def watch(self, bus: can.BusABC) -> LiveView:
        """Feed the view every frame ``bus`` receives (a :class:`can.Notifier` of its own);
        :meth:`stop` stops it and shuts ``bus`` down."""
        self._watch = (can.Notifier(bus, [self], timeout=0.1), bus)
        return self

    def stop(self, timeout: float = 5.0) -> None:
        """Stop the publisher and the server (records still queued are not sent)."""
        if self._stop.is_set():
            return
        if self._watch is not None:  # the notifier stops its listeners: this, again
            (notifier, bus), self._watch = self._watch, None
            notifier.stop()
            bus.shutdown()
        self._stop.set()
        self._thread.join(timeout)
        self.server.stop()
        log.info("live view: %d records published, %d dropped", self.sent, self.dropped)


class Fanout(Recorder):
    """Several recorders behind the one the daemon calls (MCAP recorder, live view)."""

    active = True

    def __init__(self, *sinks: Recorder) -> None:
        self.sinks = [s for s in sinks if s is not None]

    def step(self, step: Step) -> None:
        for s in self.sinks:
            s.step(step)

    def frame(self, msg: can.Message, direction: str) -> None:
        for s in self.sinks:
            s.frame(msg, direction)

    def untimed_frame(self, msg: can.Message) -> None:
        for s in self.sinks:
            s.untimed_frame(msg)

    def counters(self, record: dict[str, Any], timestamp: float) -> None:
        for s in self.sinks:
            s.counters(record, timestamp)

    def flush(self) -> None:
        for s in self.sinks:
            s.flush()

    def on_message_received(self, msg: can.Message) -> None:
        self.frame(msg, "rx")

    def stop(self, timeout: float | None = None) -> None:
        """Stop every sink (with ``timeout``, else each its own default), even when one
        fails (the first failure is raised after)."""
        error: BaseException | None = None
        for s in self.sinks:
            try:
                if timeout is None:
                    s.stop()
                else:
                    s.stop(timeout)
            except Exception as err:
                error = error or err
        if error is not None:
            raise error

    @property
    def sent(self) -> int:
        return sum(s.sent for s in self.sinks)

    @property
    def dropped(self) -> int:
        return sum(s.dropped for s in self.sinks)

    @property
    def failed(self) -> BaseException | None:
        return next((s.failed for s in self.sinks if s.failed is not None), None)

    @property
    def files(self) -> list[Path]:
        return [f for s in self.sinks for f in s.files]


class Borrowed(Recorder):
    """A sink lent to one run: every call goes through but :meth:`stop` (the owner stops it),
    so one live view serves several runs in turn (``demo``)."""

    def __init__(self, sink: Recorder) -> None:
        self.sink = sink
        self.active = sink.active

    def __getattr__(self, name: str) -> Any:
        return getattr(self.sink, name)

    def step(self, step: Step) -> None:
        self.sink.step(step)

    def frame(self, msg: can.Message, direction: str) -> None:
        self.sink.frame(msg, direction)

    def counters(self, record: dict[str, Any], timestamp: float) -> None:
        self.sink.counters(record, timestamp)

    def flush(self) -> None:
        self.sink.flush()

    def stop(self, timeout: float = 30.0) -> None:
        """Nothing: the owner stops the sink."""

    @property
    def sent(self) -> int:
        return self.sink.sent

    @property
    def dropped(self) -> int:
        return self.sink.dropped

    @property
    def failed(self) -> BaseException | None:
        return self.sink.failed

    @property
    def files(self) -> list[Path]:
        return self.sink.files


def watch_bus(address: tuple[str, int], config: Any, codec: NetworkCodec, corner: str) -> LiveView:
    """A live view of the bus itself (no estimate: the frames, the force frames' status):
    its own bus handle, on the configured bus, feeds it."""
    force_id = codec[config.message("force", corner)].frame_id
    view = LiveView(
        *address,
        codec=codec,
        channel=str(config.bus.channel),
        corners=(),
        health_from={force_id: corner},
    )
    try:
        return view.watch(config.bus.open())
    except BaseException:
        view.stop()
        raise


def recorder_for(
    config: Any, codec: NetworkCodec, observer_file: Any, live: tuple[str, int] | None = None
) -> Any:
    """What to hand the daemon as its recorder: the MCAP recorder (``record.dir``), the live
    view (``live``: host, port), both through a :class:`Fanout`, or None.

    A live view that cannot start (its port in use, no foxglove-sdk) is one logged error:
    the view is a window on the run, so the gateway estimates (and records) without it."""
    sinks: list[Recorder] = []
    if config.record_dir is not None:
        sinks.append(open_recorder(config, codec, observer_file))
    if live is not None:
        try:
            sinks.append(LiveView.for_gateway(live, config, codec, observer_file))
        except DamperGatewayError as err:
            log.error("live view off: %s; the gateway runs without it", err)
        except BaseException:
            for s in sinks:
                s.stop()
            raise
    if not sinks:
        return NullRecorder()
    return sinks[0] if len(sinks) == 1 else Fanout(*sinks)
