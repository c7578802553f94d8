"""The flight recorder: every input, command, state transition and cycle, written to MCAP files.

Encoding: JSON messages (``message_encoding="json"``) with JSON Schemas
(``schema_encoding="jsonschema"``), the combination Foxglove and the ``mcap`` tools display
without plugins (Foxglove does not decode msgpack). Measured here (``scripts/bench_recorder.py``,
a 16-field cycle message): encoding costs about 7.9 us in JSON against 1.4 us in msgpack, and the
whole write path (encode, MCAP chunk, zstd) about 13 us against 6 us per message. At the daemon's
rate (about 500 messages/s) that is 0.65% against 0.3% of one core, spent on the writer thread,
not on the 100 Hz loop: viewability wins. Chunks are zstd-compressed, so the size on disk is
the same for both (about 15 kB/s, 55 MB/hour, for 5 messages per 10 ms cycle).

Non-blocking: :meth:`Recorder.record` appends to a bounded deque (0.24 us measured) and returns;
a full queue drops the message and counts it. It never blocks and never raises. The writer
thread encodes and writes; it lowers itself to ``SCHED_OTHER`` when the daemon runs real-time,
and yields the GIL after every 4 messages (about 50 us of work), so the loop never waits long
for the GIL behind it.

Crash safety: the writer closes the chunk in progress and writes it to the file
(``mcap.Writer.flush``, then ``os.fdatasync``) every ``flush_interval_s``. Data handed to the
kernel survives a SIGKILL of the process, so a SIGKILL loses at most ``flush_interval_s`` plus
one writer poll (20 ms) of messages; ``fdatasync`` bounds a power loss the same way. A killed
file has no summary and no footer: the ``mcap`` package's ``make_reader`` (a seeking reader)
then fails on the first call (it reads the end of the file as a footer), its ``NonSeekingReader``
raises at the cut after yielding; :func:`lapctl.recorder.reader.read_recording` reads such files
record by record (chunk CRCs checked) and stops cleanly at the cut. The Go CLI
``mcap recover FILE -o OUT`` rewrites one into a complete, indexed file.

Rotation: a new file when the current one reaches ``max_file_mb`` (checked after each write,
so a file may exceed it by one chunk, at most 1/16 of the limit or 1 MiB). Files are named
``<prefix>-<UTC start of the recorder>-<index>.mcap`` so that a run's files sort in order, and
each file is complete in itself (metadata, schemas and channels repeated).
"""

from __future__ import annotations

import contextlib
import os
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
from mcap.writer import CompressionType, Writer

from lapctl.config.models import RecorderConfig
from lapctl.exceptions import ConfigError
from lapctl.recorder.encode import encode
from lapctl.recorder.schemas import CH_RECORDER, schema_for

_BATCH = 4
_POLL_S = 0.02
_RETRY_S = 5.0
_U64 = (1 << 64) - 1
_U32 = (1 << 32) - 1

Opener = Callable[[Path], BinaryIO]


def _open_exclusive(path: Path) -> BinaryIO:
    return open(path, "xb")


@dataclass(frozen=True)
class ChannelSpec:
    """A channel of pre-encoded messages: its topic, schema and message encoding (MCAP terms)."""

    topic: str
    schema_name: str
    schema_encoding: str
    schema_data: bytes
    message_encoding: str


@dataclass(frozen=True)
class RecorderStats:
    """Counters of a :class:`Recorder`; ``accepted == written + unflushed + lost_io + queued``.

    (``queued`` and ``unflushed`` are read while the writer runs, so the sum may be off by the
    message in hand.)
    """

    accepted: int        # messages taken into the queue
    written: int         # messages in the file as of the last flush (handed to the kernel)
    unflushed: int       # messages in the writer's chunk or buffer, not yet flushed
    dropped: int         # messages refused: queue full, or recorder closed
    lost_io: int         # messages taken from the queue while no file could be written
    io_errors: int       # failed file operations (each abandons the current file)
    queued: int          # messages waiting in the queue now
    files: int           # files opened so far
    bytes_written: int   # bytes in the files so far (closed files and the current one)
    current_path: Path | None
    last_error: str


class Recorder:
    """MCAP flight recorder fed from the control loop; see the module docstring.

    ``metadata`` (for example ``{"config_json": cfg.model_dump_json()}``) is written at the start
    of every file as the MCAP metadata record ``lapctl``. ``open_file`` is the storage boundary
    (default: create the file exclusively); tests pass a slow or failing one.

    ``threaded=False`` writes in the caller's thread and never drops a message (``lapctl eval
    --record``: a lockstep run outpaces any writer thread, and a replay needs every tick);
    ``file_name(index)`` names the files (default ``<prefix>-<UTC start>-<index>.mcap``).
    """

    def __init__(
        self,
        cfg: RecorderConfig,
        *,
        metadata: Mapping[str, str] | None = None,
        prefix: str = "lapctl",
        queue_size: int = 4096,
        fsync: bool = True,
        open_file: Opener | None = None,
        threaded: bool = True,
        file_name: Callable[[int], str] | None = None,
    ) -> None:
        self.cfg = cfg
        self.enabled = bool(cfg.enabled)
        self._metadata = {str(k): str(v) for k, v in (metadata or {}).items()}
        self._prefix = prefix
        self._qmax = max(1, int(queue_size))
        self._q: deque[tuple[str, int, Any]] = deque()
        self._fsync = fsync
        self._open_file = open_file or _open_exclusive
        self._max_bytes = max(1024, int(cfg.max_file_mb * 1024 * 1024))
        self._chunk_size = min(1 << 20, max(4096, self._max_bytes // 16))
        self._flush_interval_s = float(cfg.flush_interval_s)
        self._start_label = datetime.now(UTC).strftime("%Y%m%dT%H%M%S.%f")[:-3] + "Z"
        self._closing = False
        self._wake = threading.Event()
        self._accepted = 0
        self._dropped = 0
        self._written = 0
        self._lost_io = 0
        self._io_errors = 0
        self._files = 0
        self._bytes_closed = 0
        self._current_bytes = 0  # position in the current file, kept by the writer thread
        self._last_log_time = 0
        self._unflushed = 0  # messages in the writer since the last successful flush
        self._index = 0
        self._last_error = ""
        self._last_stats: tuple[int, int, int] = (0, 0, 0)
        self._f: BinaryIO | None = None
        self._w: Writer | None = None
        self._path: Path | None = None
        self._channels: dict[str, int] = {}
        self._specs: dict[str, ChannelSpec] = {}
        self._dirty = False
        self._retry_at = 0.0
        self._thread: threading.Thread | None = None
        self._threaded = bool(threaded)
        self._file_name = file_name
        if not self.enabled:
            return
        self.directory = Path(cfg.directory)
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise ConfigError(
                f"recorder.directory {self.directory} cannot be created: {e.strerror}"
            ) from e
        if not os.access(self.directory, os.W_OK | os.X_OK):
            raise ConfigError(f"recorder.directory {self.directory} is not writable")
        if not self._threaded:
            self._open_next()
            if self._w is None:
                raise ConfigError(f"recorder: {self._last_error}")
            return
        self._thread = threading.Thread(target=self._run, name="lapctl-recorder", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ loop side

    def record(self, channel: str, stamp_ns: int, msg: Mapping[str, Any] | bytes) -> None:
        """Queue ``msg`` on ``channel`` at ``stamp_ns`` (ns, the daemon's clock); never blocks.

        ``bytes`` are an already encoded message of a channel declared with :meth:`add_channel`.

        ``msg`` is encoded later on the writer thread: do not mutate it after the call (the
        builders in :mod:`lapctl.recorder.records` return fresh plain dicts). A full queue or a
        closed recorder drops the message and counts it. Never raises.
        """
        if not self.enabled:
            return
        if not self._threaded:
            if self._closing:
                self._dropped += 1
                return
            self._accepted += 1
            self._write((channel, stamp_ns, msg))
            return
        try:
            if self._closing or len(self._q) >= self._qmax:
                self._dropped += 1
                return
            self._q.append((channel, stamp_ns, msg))
            self._accepted += 1
        except Exception:
            self._dropped += 1

    def add_channel(self, spec: ChannelSpec) -> None:
        """Declare a channel whose messages arrive already encoded (bytes to :meth:`record`),
        with its own schema (the live view's Foxglove channels). Call before recording on it."""
        self._specs = {**self._specs, spec.topic: spec}

    def stats(self) -> RecorderStats:
        """A snapshot of the counters (cheap; safe from any thread)."""
        return RecorderStats(
            accepted=self._accepted,
            written=self._written,
            unflushed=self._unflushed,
            dropped=self._dropped,
            lost_io=self._lost_io,
            io_errors=self._io_errors,
            queued=len(self._q),
            files=self._files,
            bytes_written=self._bytes_closed + self._current_bytes,
            current_path=self._path,
            last_error=self._last_error,
        )

    def close(self, timeout_s: float = 5.0) -> bool:
        """Write what is queued, finish the file (summary, footer); True if done in time.

        Idempotent; never raises. Later :meth:`record` calls are dropped and counted.
        """
        if not self._threaded:
            if not self._closing and self.enabled:
                self._closing = True
                self._write_stats(force=True)
                self._close_file()
            self._closing = True
            return True
        self._closing = True
        t = self._thread
        if t is None:
            return True
        self._wake.set()
        t.join(timeout_s)
        if t.is_alive():
            return False
        # A record() that passed the closing check just before close() may have come late.
        while self._q:
            self._q.popleft()
            self._dropped += 1
        return True

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ writer thread

    def _run(self) -> None:
        _lower_own_priority()
        try:
            self._loop()
        except Exception as e:  # a bug here must not take the daemon down: stop recording
            self._io_errors += 1
            self._last_error = f"recorder thread failed: {type(e).__name__}: {e}"
            self._closing = True
            with contextlib.suppress(Exception):
                self._close_file()

    def _loop(self) -> None:
        next_flush = time.monotonic() + self._flush_interval_s
        while True:
            if self._w is None and time.monotonic() >= self._retry_at:
                self._open_next()
            n = 0
            while n < _BATCH and self._q:
                self._write(self._q.popleft())
                n += 1
            now = time.monotonic()
            if now >= next_flush:
                if self._dirty or self._stats_changed():
                    self._flush()
                next_flush = now + self._flush_interval_s
            if self._closing and not self._q:
                break
            if n == 0:
                self._wake.wait(min(_POLL_S, max(0.0, next_flush - now)))
            else:
                time.sleep(0)  # let the control loop take the GIL between batches
        self._write_stats(force=True)
        self._close_file()

    def _open_next(self) -> None:
        for _ in range(1000):
            name = (self._file_name(self._index) if self._file_name is not None
                    else f"{self._prefix}-{self._start_label}-{self._index:04d}.mcap")
            path = self.directory / name
            self._index += 1
            try:
                f = self._open_file(path)
            except FileExistsError:
                continue
            except Exception as e:
                self._fail(f"cannot create {path}: {e}")
                return
            try:
                w = Writer(f, chunk_size=self._chunk_size, compression=CompressionType.ZSTD)
                w.start(profile="", library="lapctl")
                meta = dict(self._metadata)
                meta["file_index"] = str(self._index - 1)
                meta["recorder_start_utc"] = self._start_label
                w.add_metadata("lapctl", meta)
            except Exception as e:
                with contextlib.suppress(Exception):
                    f.close()
                self._fail(f"cannot start {path}: {e}")
                return
            self._f, self._w, self._path = f, w, path
            self._channels = {}
            self._files += 1
            self._dirty = True
            return
        self._fail(f"no free file name in {self.directory}")

    def _channel_id(self, w: Writer, channel: str) -> int:
        cid = self._channels.get(channel)
        if cid is None:
            spec = self._specs.get(channel)
            if spec is not None:
                sid = w.register_schema(name=spec.schema_name, encoding=spec.schema_encoding,
                                        data=spec.schema_data)
                cid = w.register_channel(topic=channel, message_encoding=spec.message_encoding,
                                         schema_id=sid)
            else:
                name, schema = schema_for(channel)
                sid = w.register_schema(name=name, encoding="jsonschema", data=schema)
                cid = w.register_channel(topic=channel, message_encoding="json", schema_id=sid)
            self._channels[channel] = cid
        return cid

    def _write(self, item: tuple[str, int, Any]) -> None:
        if not self._write_raw(*item):
            self._lost_io += 1

    def _write_raw(self, channel: str, stamp_ns: int, msg: Any, count: bool = True) -> bool:
        """Add one message to the current file; False if there is none or it failed.

        ``count``: the message is one of the daemon's (counted as unflushed, then written).
        """
        w = self._w
        if w is None:
            return False
        try:
            log_time = _clamp(stamp_ns, _U64, 0)
            self._last_log_time = max(self._last_log_time, log_time)
            if isinstance(msg, bytes):  # pre-encoded, on a channel from add_channel
                data, publish_time, seq = msg, log_time, 0
            else:
                if not isinstance(msg, Mapping):
                    msg = {"value": msg}
                data = encode(msg)
                publish_time = _clamp(msg.get("stamp_ns"), _U64, log_time)
                seq = _clamp(msg.get("seq"), _U32, 0)
            cid = self._channel_id(w, str(channel))
            w.add_message(cid, log_time=log_time, data=data, publish_time=publish_time,
                          sequence=seq)
        except Exception as e:
            self._fail(f"write to {self._path}: {e}")
            return False
        self._dirty = True
        if count:
            self._unflushed += 1
        try:
            f = self._f
            if f is not None:
                self._current_bytes = f.tell()
            if f is not None and self._current_bytes >= self._max_bytes:
                self._close_file()
                self._open_next()
        except Exception as e:
            self._fail(f"rotate {self._path}: {e}")
        return True

    def _stats_changed(self) -> bool:
        return (self._dropped, self._lost_io, self._io_errors) != self._last_stats

    def _write_stats(self, force: bool = False) -> None:
        if self._w is None or not (force or self._stats_changed()):
            return
        self._last_stats = (self._dropped, self._lost_io, self._io_errors)
        msg = {
            "queued": len(self._q),
            "accepted": self._accepted,
            "written": self._written + self._unflushed,  # flushed with this line
            "dropped": self._dropped,
            "lost_io": self._lost_io,
            "io_errors": self._io_errors,
            "files": self._files,
        }
        # Stamped with the latest message's time (the daemon's clock, whatever it is), and not
        # counted: the recorder's own line is not one of the daemon's messages.
        self._write_raw(CH_RECORDER, self._last_log_time, msg, count=False)

    def _flush(self) -> None:
        self._write_stats()
        w, f = self._w, self._f
        if w is None or f is None:
            return
        try:
            w.flush()
            if self._fsync:
                os.fdatasync(f.fileno())
            self._dirty = False
            self._written += self._unflushed
            self._unflushed = 0
        except Exception as e:
            self._fail(f"flush {self._path}: {e}")

    def _close_file(self) -> None:
        w, f = self._w, self._f
        self._w, self._f = None, None
        if w is None or f is None:
            return
        try:
            w.finish()
            f.flush()
            if self._fsync:
                os.fsync(f.fileno())
            self._bytes_closed += f.tell()
            self._current_bytes = 0
            self._written += self._unflushed
        except Exception as e:
            self._io_errors += 1
            self._last_error = f"finish {self._path}: {e}"
            self._lost_io += self._unflushed
        finally:
            with contextlib.suppress(Exception):
                f.close()
        self._unflushed = 0
        self._dirty = False

    def _fail(self, what: str) -> None:
        """Abandon the current file after an I/O error; try a new one after a pause."""
        self._io_errors += 1
        self._last_error = what
        self._lost_io += self._unflushed  # they were in the chunk or buffer that failed
        self._unflushed = 0
        f = self._f
        self._w, self._f = None, None
        if f is not None:
            self._bytes_closed += self._current_bytes
            self._current_bytes = 0
            with contextlib.suppress(Exception):
                f.close()
        self._retry_at = time.monotonic() + _RETRY_S


def _clamp(value: object, hi: int, default: int) -> int:
    """``value`` as an int in [0, hi]; ``default`` when it is not an integer."""
    if isinstance(value, np.integer):
        value = int(value)
    if isinstance(value, bool) or not isinstance(value, int):
        return default
    return min(max(value, 0), hi)


def _lower_own_priority() -> None:
    """Put the calling thread back on SCHED_OTHER when the process runs real-time."""
    try:
        if os.sched_getscheduler(0) in (os.SCHED_FIFO, os.SCHED_RR):
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (AttributeError, OSError):
        pass
