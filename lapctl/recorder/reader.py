"""Read recordings, including files cut short by a crash (no summary, no footer, a torn record).

The ``mcap`` package's seeking reader (``make_reader`` on a file) needs the footer and fails on
a killed file; its ``NonSeekingReader`` raises at the cut. Here the file is read record by record
with ``mcap.stream_reader.StreamReader`` (chunk CRCs checked, so a torn last chunk is detected
rather than decoded), and reading stops quietly at the first record that cannot be read.
Messages come out in file order, which is the order the daemon handed them to the recorder.
"""

from __future__ import annotations

import contextlib
import io
from collections.abc import Generator, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.exceptions import InvalidMagic
from mcap.records import Channel, Footer, Message, Metadata
from mcap.stream_reader import StreamReader

from lapctl.exceptions import LapctlError
from lapctl.recorder.encode import decode

_MAGIC = b"\x89MCAP0\r\n"
# A record longer than this is taken as garbage at a torn end, not allocated.
_RECORD_LIMIT = 256 * 1024 * 1024


class RecordingError(LapctlError):
    """A file that is not a recording at all (unreadable, or not MCAP)."""


@dataclass
class RecordingInfo:
    """What :func:`read_recording` found in one file (filled in while it reads)."""

    path: Path
    messages: int = 0
    per_channel: dict[str, int] = field(default_factory=dict)
    first_stamp_ns: int | None = None
    last_stamp_ns: int | None = None
    complete: bool = False   # footer and closing magic read: the file was closed properly
    error: str = ""          # why reading stopped before the footer ("" when complete)
    undecodable: int = 0     # messages whose JSON could not be parsed (skipped)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)


def read_recording(
    path: str | Path,
    info: RecordingInfo | None = None,
    *,
    restore_nonfinite: bool = True,
    channels: Iterable[str] | None = None,
) -> Generator[tuple[str, int, Any], None, None]:
    """Yield ``(channel, stamp_ns, msg)`` of one MCAP file in file order; tolerates a cut end.

    ``stamp_ns`` is the message's log time (the daemon's clock when recorded), ``msg`` the
    decoded JSON. ``info`` (optional) is filled with counts, metadata and whether the file was
    complete. Raises :class:`RecordingError` only if the file cannot be opened or is not MCAP.
    """
    path = Path(path)
    info = info if info is not None else RecordingInfo(path)
    wanted = None if channels is None else set(channels)
    try:
        f = open(path, "rb")  # noqa: SIM115 - closed below; the generator may be abandoned
    except OSError as e:
        raise RecordingError(f"cannot open recording {path}: {e.strerror}") from e
    with f:
        head = f.read(len(_MAGIC))
        if len(head) < len(_MAGIC) and _MAGIC.startswith(head):
            info.error = "file ends before the MCAP header (killed right after creation)"
            return
        if head != _MAGIC:
            raise RecordingError(f"{path} is not an MCAP file")
        f.seek(0, io.SEEK_SET)
        topics: dict[int, str] = {}
        other: set[int] = set()
        reader = StreamReader(f, validate_crcs=True, record_size_limit=_RECORD_LIMIT)
        records = reader.records
        footer = False
        while True:
            try:
                rec = next(records)
            except StopIteration:
                info.complete = footer
                break
            except InvalidMagic:
                info.error = "no closing magic after the footer"
                break
            except Exception as e:
                info.error = f"stopped at a torn or unreadable record: {type(e).__name__} {e}"
                break
            if isinstance(rec, Channel):
                topics[rec.id] = rec.topic
                if rec.message_encoding != "json":
                    other.add(rec.id)  # the live view's protobuf channels: not ours to decode
            elif isinstance(rec, Message):
                if rec.channel_id in other:
                    continue
                topic = topics.get(rec.channel_id)
                if topic is None:
                    info.undecodable += 1
                    continue
                if wanted is not None and topic not in wanted:
                    continue
                try:
                    msg = decode(rec.data, restore_nonfinite)
                except ValueError:
                    info.undecodable += 1
                    continue
                info.messages += 1
                info.per_channel[topic] = info.per_channel.get(topic, 0) + 1
                if info.first_stamp_ns is None:
                    info.first_stamp_ns = rec.log_time
                info.last_stamp_ns = rec.log_time
                yield topic, rec.log_time, msg
            elif isinstance(rec, Metadata):
                info.metadata[rec.name] = dict(rec.metadata)
            elif isinstance(rec, Footer):
                footer = True
        if not info.complete and not info.error:
            info.error = "no footer (the writer did not close the file)"


def recording_files(paths: Iterable[str | Path]) -> list[Path]:
    """The ``.mcap`` files named by ``paths`` (files as given, directories sorted by name)."""
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            out.extend(sorted(q for q in p.iterdir() if q.suffix == ".mcap"))
        else:
            out.append(p)
    return out


def read_recordings(
    paths: Iterable[str | Path], infos: list[RecordingInfo] | None = None, **kwargs: Any
) -> Iterator[tuple[str, int, Any]]:
    """:func:`read_recording` over several files (rotated parts of one run, in name order)."""
    for p in recording_files(paths):
        info = RecordingInfo(p)
        if infos is not None:
            infos.append(info)
        yield from read_recording(p, info, **kwargs)


def read_metadata(path: str | Path) -> dict[str, dict[str, str]]:
    """The metadata records of ``path`` written before its first message (the recorder's)."""
    path = Path(path)
    info = RecordingInfo(path)
    it = read_recording(path, info)
    with contextlib.suppress(StopIteration):
        next(it)  # the recorder writes its metadata before any message
    it.close()
    return info.metadata
