"""Zenoh plumbing every service shares: sessions, typed pub/sub/query, liveliness, metrics.

Zenoh callbacks run on Zenoh's own threads and must not block, so a subscription either
decodes and hands the message to a quick callback, or pushes the raw sample into an
:class:`Inbox` that the service's loop drains (drop-oldest for frames, lossless for commands
and results). A sample that is too large or does not decode is counted by cause and dropped, with
at most one log line per key and cause a minute; a consumer counts the samples it cannot use itself
the same way (:meth:`Bus.reject`).
"""

from __future__ import annotations

import json
import logging
import re
import threading
import time
from collections import Counter, deque
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from typing import Any, Generic, TypeVar

import msgspec
import zenoh

from shared.config import CommonSettings, ZenohSettings
from shared.limits import MAX_SMALL_BYTES, LimitExceeded
from shared.messages import Message
from shared.topics import Delivery, Service, Topic, alive_key

M = TypeVar("M", bound=Message)
log = logging.getLogger("timesight.bus")


class BusError(RuntimeError):
    """A Zenoh session could not be opened or a query failed; the message says why."""


class DecodeFailure(ValueError):
    """A sample that is not a valid message of its topic's type (or too large to try)."""

    def __init__(self, cause: str, detail: str) -> None:
        super().__init__(f"{cause}: {detail}")
        self.cause = cause
        self.detail = detail


class Rejected(ValueError):
    """Raised by a subscriber's handler for a valid message it cannot use; the bus counts it under ``cause``
    like a bad sample (one log line a minute, no traceback) instead of as a handler bug."""

    def __init__(self, cause: str, detail: str) -> None:
        super().__init__(f"{cause}: {detail}")
        self.cause = cause
        self.detail = detail


# ------------------------------------------------------------------------------ sessions


def zenoh_config(settings: ZenohSettings) -> zenoh.Config:
    """A zenoh.Config from our settings; multicast scouting stays off unless asked for."""
    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps(settings.mode))
    cfg.insert_json5("connect/endpoints", json.dumps(settings.connect))
    listen = settings.listen or (["tcp/127.0.0.1:0"] if settings.mode == "peer" else [])
    cfg.insert_json5("listen/endpoints", json.dumps(listen))
    cfg.insert_json5("scouting/multicast/enabled", json.dumps(settings.multicast_scouting))
    cfg.insert_json5("transport/shared_memory/enabled", json.dumps(settings.shared_memory))
    cfg.insert_json5("connect/timeout_ms", json.dumps(settings.connect_timeout_ms))
    if settings.user:
        cfg.insert_json5("transport/auth/usrpwd/user", json.dumps(settings.user))
        cfg.insert_json5("transport/auth/usrpwd/password", json.dumps(settings.password))
    return cfg


def open_session(settings: ZenohSettings) -> zenoh.Session:
    """Open a session. A client with no reachable router fails at once with BusError;
    a peer opens immediately and attaches whenever a router appears (or comes back)."""
    try:
        return zenoh.open(zenoh_config(settings))
    except zenoh.ZError as e:
        raise BusError(
            f"cannot open a Zenoh {settings.mode} session (connect={settings.connect}, listen={settings.listen}): {e}"
        ) from e


# ------------------------------------------------------------------------------- metrics


# Drops that are the design working (a newer frame replaced an older one), not a fault: counted, not warned.
EXPECTED_DROPS = frozenset({"overwritten"})
DROP_LOG_INTERVAL_S = 60.0  # at most one warning per key and cause this often: a bad publisher cannot flood the log


class BusMetrics:
    """Thread-safe counters of samples received and dropped, by key suffix and cause.

    ``clock`` (monotonic seconds) paces the drop warnings: the first drop of a key and cause is logged at
    once, later ones at most every DROP_LOG_INTERVAL_S with the number dropped meanwhile.
    """

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self._lock = threading.Lock()
        self._clock = clock
        self.received: Counter[str] = Counter()
        self.dropped: Counter[tuple[str, str]] = Counter()
        self._logged: dict[tuple[str, str], tuple[float, int]] = {}  # (name, cause) -> (time, count) of the last line

    def count_received(self, name: str) -> None:
        with self._lock:
            self.received[name] += 1

    def count_dropped(self, name: str, cause: str, detail: str, traceback: bool = False) -> None:
        """Count one drop; ``traceback`` (inside an ``except`` block) adds the exception's to the lines logged."""
        kind = (name, cause)
        now = self._clock()
        with self._lock:
            self.dropped[kind] += 1
            total = self.dropped[kind]
            last = self._logged.get(kind)
            due = cause not in EXPECTED_DROPS and (last is None or now - last[0] >= DROP_LOG_INTERVAL_S)
            if due:
                self._logged[kind] = (now, total)
        if not due:
            log.debug("dropped a sample on %s (%s): %s", name, cause, detail)
        elif last is None:
            log.warning(
                "dropped a sample on %s (%s): %s; drops of this kind are counted, logged at most every %.0f s",
                name, cause, detail, DROP_LOG_INTERVAL_S, exc_info=traceback,
            )  # fmt: skip
        else:
            log.warning(
                "dropped %d samples on %s (%s) in the last %.0f s (%d in all), the latest: %s",
                total - last[1], name, cause, now - last[0], total, detail, exc_info=traceback,
            )  # fmt: skip

    def snapshot(self) -> dict[str, Any]:
        with self._lock:
            return {
                "received": dict(self.received),
                "dropped": {f"{n}:{c}": v for (n, c), v in self.dropped.items()},
            }


# --------------------------------------------------------------------------------- codec

# msgspec names the field of a failed constraint: "Expected `array` of length <= 512 - at `$.entities`".
_ERROR_PATH = re.compile(r" - at `\$([^`]*)`$")
_INDEX = re.compile(r"\[\d+\]")
# Fields whose length constraint is a message limit (shared/limits.py), with list indices written [].
LIMITED_FIELDS = frozenset(
    {".entities", ".relations", ".timings_ms"} | {".entities[]." + f for f in ("mask.runs", "points", "attributes")}
)


def _is_over_limit(error: msgspec.ValidationError) -> bool:
    if isinstance(error.__cause__, LimitExceeded):
        return True
    at = _ERROR_PATH.search(str(error))
    return at is not None and "of length <=" in str(error) and _INDEX.sub("[]", at.group(1)) in LIMITED_FIELDS


class Codec(Generic[M]):
    """One typed msgpack decoder per message type, built once."""

    def __init__(self, cls: type[M]) -> None:
        self.cls = cls
        self.encoding = cls.encoding()
        self._schema_prefix = "application/msgpack;timesight/"
        self._decoder = msgspec.msgpack.Decoder(cls)
        self._encoder = msgspec.msgpack.Encoder()

    def encode(self, msg: M) -> bytes:
        if not isinstance(msg, self.cls):
            raise TypeError(f"expected {self.cls.__name__}, got {type(msg).__name__}")
        return self._encoder.encode(msg)

    def decode(self, payload: bytes, encoding: str = "") -> M:
        """Decode one payload; raises DecodeFailure with cause schema, decode, over_limit or invalid.

        A sample without a timesight schema in its encoding (e.g. a bridge that sets none)
        is decoded as the expected type; one naming another schema or version is refused.
        A list over its limit (shared/limits.py) is refused from its length header, before its items
        are decoded.
        """
        if encoding.startswith(self._schema_prefix) and encoding != self.encoding:
            raise DecodeFailure("schema", f"encoding {encoding!r}, expected {self.encoding!r}")
        try:
            return self._decoder.decode(payload)
        except msgspec.ValidationError as e:
            raise DecodeFailure("over_limit" if _is_over_limit(e) else "invalid", str(e)) from e
        except msgspec.DecodeError as e:
            raise DecodeFailure("decode", str(e)) from e

    def decode_sample(self, payload: zenoh.ZBytes, encoding: zenoh.Encoding, max_bytes: int) -> M:
        """Decode a received payload; one over ``max_bytes`` is refused (cause too_large) before it is copied."""
        size = len(payload)
        if size > max_bytes:
            raise DecodeFailure("too_large", f"{size} bytes, more than the {max_bytes} allowed on this key")
        return self.decode(payload.to_bytes(), str(encoding))


_CODECS: dict[type[Message], Codec[Any]] = {}


def codec_for(cls: type[M]) -> Codec[M]:
    codec = _CODECS.get(cls)
    if codec is None:
        codec = _CODECS[cls] = Codec(cls)
    return codec


# --------------------------------------------------------------------------------- inbox


class Inbox(Generic[M]):
    """Queue between Zenoh's callback threads and one consumer.

    ``capacity=None`` never drops (commands, results, detections); a capacity keeps only the
    newest samples (frames: the latest frame wins, a slow consumer never builds a backlog).
    Samples are decoded on arrival (large byte fields are zero-copy views, so a frame costs a few
    microseconds), so every malformed sample is counted as such, even one a newer frame would replace.
    """

    def __init__(
        self, name: str, codec: Codec[M], capacity: int | None, metrics: BusMetrics, max_bytes: int = MAX_SMALL_BYTES
    ) -> None:
        self.name = name
        self._codec = codec
        self._max_bytes = max_bytes
        self._capacity = capacity
        self._metrics = metrics
        self._items: deque[M] = deque()
        self._cond = threading.Condition()
        self._closed = False

    def push(self, sample: zenoh.Sample) -> None:
        """Zenoh callback: decode the sample, queue it and return at once."""
        self._metrics.count_received(self.name)
        try:
            msg = self._codec.decode_sample(sample.payload, sample.encoding, self._max_bytes)
        except DecodeFailure as e:
            self._metrics.count_dropped(self.name, e.cause, e.detail)
            return
        with self._cond:
            if self._capacity is not None and len(self._items) >= self._capacity:
                self._items.popleft()
                self._metrics.count_dropped(self.name, "overwritten", "a newer sample replaced it")
            self._items.append(msg)
            self._cond.notify()

    def get(self, timeout: float | None = None) -> M | None:
        """Block up to ``timeout`` s for the next valid message; None on timeout or close."""
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._cond:
            while not self._items and not self._closed:
                remaining = None if deadline is None else deadline - time.monotonic()
                if remaining is not None and remaining <= 0:
                    return None
                self._cond.wait(remaining)
            return self._items.popleft() if self._items else None

    def pending(self) -> int:
        with self._cond:
            return len(self._items)

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()


# ------------------------------------------------------------------------------- the bus


class TypedPublisher(Generic[M]):
    def __init__(self, publisher: zenoh.Publisher, codec: Codec[M], key: str) -> None:
        self._publisher = publisher
        self._codec = codec
        self.key = key

    def put(self, msg: M) -> None:
        self._publisher.put(self._codec.encode(msg))

    def wait_matched(self, timeout_s: float) -> bool:
        """Wait until a subscriber matches this key; False on timeout. A publisher declared a moment ago
        may not know of the subscribers yet and drops what it puts meanwhile (their declarations reach
        it through the router asynchronously, even when their liveliness token already did)."""
        deadline = time.monotonic() + timeout_s
        while not self._publisher.matching_status.matching:  # type: ignore[attr-defined]  # the stub says bool
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.01)
        return True

    def undeclare(self) -> None:
        self._publisher.undeclare()  # type: ignore[no-untyped-call]


QoS: dict[Delivery, dict[str, Any]] = {
    Delivery.LATEST: {"congestion_control": zenoh.CongestionControl.DROP},
    Delivery.BEST_EFFORT: {"congestion_control": zenoh.CongestionControl.DROP},
    Delivery.RELIABLE: {"congestion_control": zenoh.CongestionControl.BLOCK, "priority": zenoh.Priority.DATA_HIGH},
}


class Bus:
    """A service's view of the Zenoh network for one robot id.

    Owns the session and everything declared through it; :meth:`close` undeclares in
    reverse order and closes the session (use it as a context manager).
    """

    def __init__(self, session: zenoh.Session, robot: str, prefix: str = "timesight") -> None:
        self.session = session
        self.robot = robot
        self.prefix = prefix
        self.metrics = BusMetrics()
        self._owned: list[Any] = []
        self._inboxes: list[Inbox[Any]] = []
        self._closed = False

    @classmethod
    def open(cls, settings: CommonSettings) -> Bus:
        return cls(open_session(settings.zenoh), settings.robot, settings.key_prefix)

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- keys
    def key(self, topic: Topic[Any] | Service[Any], robot: str | None = None) -> str:
        return topic.key(robot or self.robot, self.prefix)

    # -- publishing
    def publisher(self, topic: Topic[M], robot: str | None = None) -> TypedPublisher[M]:
        codec = codec_for(topic.type)
        key = self.key(topic, robot)
        pub = self.session.declare_publisher(key, encoding=zenoh.Encoding(codec.encoding), **QoS[topic.delivery])
        self._owned.append(pub)
        return TypedPublisher(pub, codec, key)

    # -- subscribing
    def subscribe(
        self, topic: Topic[M], on_message: Callable[[M], None], robot: str | None = None
    ) -> zenoh.Subscriber[None]:
        """Decode on Zenoh's thread and call ``on_message``, which must return quickly.

        ``on_message`` raises :class:`Rejected` for a message it cannot use: counted under its cause.
        """
        codec = codec_for(topic.type)
        name = topic.suffix

        def callback(sample: zenoh.Sample) -> None:
            self.metrics.count_received(name)
            try:
                msg = codec.decode_sample(sample.payload, sample.encoding, topic.max_bytes)
            except DecodeFailure as e:
                self.metrics.count_dropped(name, e.cause, e.detail)
                return
            try:
                on_message(msg)
            except Rejected as e:
                self.metrics.count_dropped(name, e.cause, e.detail)
            except Exception as e:  # a handler bug must not kill Zenoh's thread, nor flood the log
                self.metrics.count_dropped(name, "handler_error", repr(e), traceback=True)

        # on Zenoh's receiving thread (indirect=False): the default hands each sample to a Python thread
        # through an unbounded channel, which a consumer slower than its publisher fills without limit
        handler = zenoh.handlers.Callback(callback, indirect=False)
        sub = self.session.declare_subscriber(self.key(topic, robot), handler)
        self._owned.append(sub)
        return sub

    def inbox(self, topic: Topic[M], capacity: int | None = None, robot: str | None = None) -> Inbox[M]:
        """Subscribe into a queue; ``capacity`` keeps only the newest samples (None: lossless)."""
        box: Inbox[M] = Inbox(topic.suffix, codec_for(topic.type), capacity, self.metrics, topic.max_bytes)
        # push on Zenoh's receiving thread, as subscribe() does: a capacity bounds nothing behind an unbounded channel
        handler = zenoh.handlers.Callback(box.push, indirect=False)
        sub = self.session.declare_subscriber(self.key(topic, robot), handler)
        self._owned.append(sub)
        self._inboxes.append(box)
        return box

    def reject(self, topic: Topic[Any], cause: str, detail: str) -> None:
        """Count a message of ``topic`` that decoded but that this service cannot use (e.g. Detections the map
        store's core refuses), under ``cause`` in the drop counters; logged like a bad sample, no traceback."""
        self.metrics.count_dropped(topic.suffix, cause, detail)

    # -- queries
    def serve(
        self,
        service: Service[M],
        handler: Callable[[Mapping[str, str]], M],
        robot: str | None = None,
    ) -> None:
        """Answer queries on ``service`` with ``handler(parameters)``; an exception becomes a reply error."""
        codec = codec_for(service.reply_type)
        encoding = zenoh.Encoding(codec.encoding)

        def callback(query: zenoh.Query) -> None:
            params = dict(query.parameters)  # type: ignore[call-overload]
            try:
                reply = handler(params)
            except Exception as e:
                query.reply_err(f"{type(e).__name__}: {e}")
                return
            query.reply(query.key_expr, codec.encode(reply), encoding=encoding)

        self._owned.append(self.session.declare_queryable(self.key(service, robot), callback))

    def query(
        self,
        service: Service[M],
        parameters: Mapping[str, str] | None = None,
        timeout_s: float = 3.0,
        robot: str | None = None,
    ) -> M:
        """Ask ``service`` and return the first valid reply; raises BusError otherwise (blocks)."""
        codec = codec_for(service.reply_type)
        selector = self.key(service, robot)
        if parameters:
            selector += "?" + ";".join(f"{k}={v}" for k, v in parameters.items())
        errors: list[str] = []
        for reply in self.session.get(selector, timeout=timeout_s):
            if reply.ok is not None:
                try:
                    return codec.decode_sample(reply.ok.payload, reply.ok.encoding, service.max_bytes)
                except DecodeFailure as e:
                    errors.append(str(e))
            elif reply.err is not None:
                errors.append(reply.err.payload.to_string())
        raise BusError(f"no valid reply from {selector} within {timeout_s} s" + (f": {errors}" if errors else ""))

    # -- liveliness
    def declare_alive(self, service: str) -> zenoh.LivelinessToken:
        token = self.session.liveliness().declare_token(alive_key(self.robot, service, self.prefix))
        self._owned.append(token)
        return token

    def alive_services(self, timeout_s: float = 1.0, robot: str | None = None) -> set[str]:
        """Names of the services whose liveliness token is up for ``robot`` (blocks)."""
        pattern = f"{self.prefix}/{robot or self.robot}/alive/*"
        return {
            str(r.ok.key_expr).rsplit("/", 1)[-1]
            for r in self.session.liveliness().get(pattern, timeout=timeout_s)
            if r.ok
        }

    def wait_for_services(self, names: set[str], timeout_s: float, robot: str | None = None) -> set[str]:
        """Poll liveliness until every name is up or the timeout passes; returns those missing."""
        deadline = time.monotonic() + timeout_s
        while True:
            missing = names - self.alive_services(robot=robot)
            if not missing or time.monotonic() >= deadline:
                return missing
            time.sleep(0.1)

    def routers(self) -> list[str]:
        return [str(z) for z in self.session.info.routers_zid()]

    # -- teardown
    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for box in self._inboxes:
            box.close()
        for entity in reversed(self._owned):
            try:
                entity.undeclare()
            except zenoh.ZError:
                log.debug("undeclare failed during close", exc_info=True)
        self._owned.clear()
        self.session.close()  # type: ignore[no-untyped-call]


@contextmanager
def open_bus(settings: CommonSettings) -> Iterator[Bus]:
    with Bus.open(settings) as bus:
        yield bus
