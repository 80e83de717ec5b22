"""MCAP log writer for one test: the schemas, channels and metadata of the log contract.

A thin layer over :class:`~rtht.log.mcap_writer.ChunkedWriter` (mcap's own ``Writer`` costs
~5 µs a message; see that module). The test's :class:`~rtht.log.schema.LogLayout`
gives the schemas of ``/rtht/cycle``, ``/rtht/model`` and ``/rtht/sim`` (absent without truth);
the per-cycle methods take payloads the caller already packed with the layout's structs and do
nothing but hand them to mcap, because they run once per cycle for hours.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import os
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from types import TracebackType
from typing import Any

from mcap.writer import CompressionType

from .mcap_writer import ChunkedWriter
from .schema import (
    LOG_SCHEMA,
    LOG_SCHEMA_NAME,
    MESSAGE_ENCODING,
    METADATA_CRC_KEY,
    METADATA_NAME,
    PROFILE,
    SCHEMA_ENCODING,
    TOPIC_CYCLE,
    TOPIC_EVENTS,
    TOPIC_MODEL,
    TOPIC_SIM,
    LogLayout,
    MessageLayout,
    encode_event,
    format_event_message,
    metadata_crc,
)

__all__ = ["RESERVE_S", "LogWriter", "log_bytes_bound", "reserve_bytes"]

# Per message: its record header (opcode, length, channel, sequence, two times: 31 B) and its
# entry in the chunk's message index (16 B).
_MESSAGE_OVERHEAD = 31 + 16
_LOG_MARGIN = 16 << 20  # schemas, metadata, events, the summary and the last chunk's slack

_COMPRESSION = {
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
    "none": CompressionType.NONE,
    "": CompressionType.NONE,
}

_SEQ_MASK = 0xFFFF_FFFF
Buffer = bytes | bytearray | memoryview  # MCAP message sequence is uint32


def _library() -> str:
    try:
        return f"rtht {version('rtht')}"
    except PackageNotFoundError:
        return "rtht unknown"


#: Seconds of records the log keeps preallocated ahead of its end (see :func:`reserve_bytes`):
#: the daemon's reaction to a full disk (a flush, a poll, the ABORT: about 1 s), the fault ramp
#: (0.5 s by default, and a rate-capped ramp across the stroke takes 2 stroke / (ramp_rate x
#: velocity): 0.8 s on the shipped rigs), the hold after it, and room to spare.
RESERVE_S = 30.0
_RESERVE_MARGIN = 8 << 20  # two 1 MiB chunks (one being filled, one closing), the summary
_FALLOC_FL_KEEP_SIZE = 1
_libc: Any = None


def reserve_bytes(layout: LogLayout, rate_hz: float, seconds: float = RESERVE_S) -> int:
    """Bytes to keep allocated ahead of the log's end so that ``seconds`` of records, the
    chunk in progress and the closing summary fit on a disk that is otherwise full."""
    return log_bytes_bound(int(seconds * rate_hz) + 1, layout) - _LOG_MARGIN + _RESERVE_MARGIN


def _fallocate_keep_size(fd: int, offset: int, length: int) -> None:
    """Allocate ``[offset, offset + length)`` of the file without changing its size (Linux
    ``fallocate(FALLOC_FL_KEEP_SIZE)``): writes there then need no free space."""
    global _libc
    if _libc is None:
        _libc = ctypes.CDLL(None, use_errno=True)
        _libc.fallocate.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_int64, ctypes.c_int64]
    if _libc.fallocate(fd, _FALLOC_FL_KEEP_SIZE, offset, length) != 0:
        err = ctypes.get_errno()
        raise OSError(err, os.strerror(err))


def _cut(fd: int, size: int) -> None:
    """Truncate to ``size`` and free every block past it, a reserve included (a truncate to
    the same size frees nothing on tmpfs: go one byte past first)."""
    os.ftruncate(fd, size + 1)
    os.ftruncate(fd, size)


def log_bytes_bound(cycles: int, layout: LogLayout) -> int:
    """Bytes a log of ``cycles`` records may take: the records uncompressed (sensor noise
    compresses poorly, so zstd's gain is not counted on) plus a fixed margin. The daemon
    refuses a test whose bound exceeds the free space of the log disk."""
    per = layout.cycle.size + layout.model.size + 2 * _MESSAGE_OVERHEAD
    if layout.sim is not None:
        per += layout.sim.size + _MESSAGE_OVERHEAD
    return cycles * per + _LOG_MARGIN


class LogWriter:
    """Writes one rtht test log (MCAP, ros2 profile, CDR messages).

    The file is created exclusively: an existing log is never overwritten. Call :meth:`flush`
    at least once a second so a crash loses at most that much: it closes the current chunk
    and writes it out, leaving a file that :func:`rtht.log.reader.open_log` can salvage.

    With ``reserve`` bytes (:func:`reserve_bytes`), the writer keeps that much allocated ahead
    of the file's end, renewed at every flush. When the disk cannot give it any more, the
    flush sets :attr:`disk_full` (and raises nothing): what follows (the fault ramp, the
    summary) is written into the reserve, which needs no free space. :meth:`close` gives
    back what is left of it. A filesystem without fallocate gets no reserve
    (:attr:`reserved` False).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        metadata: dict[str, str],
        layout: LogLayout,
        *,
        chunk_size: int = 1 << 20,
        compression: str | CompressionType = "zstd",
        reserve: int = 0,
    ) -> None:
        bad = [k for k, v in metadata.items() if not (isinstance(k, str) and isinstance(v, str))]
        if bad:
            raise TypeError(f"log metadata must map str to str; bad entries: {bad!r}")
        if isinstance(compression, str):
            try:
                compression = _COMPRESSION[compression.lower()]
            except KeyError:
                raise ValueError(
                    f"unknown compression {compression!r}; expected one of zstd, lz4, none"
                ) from None

        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "xb")  # noqa: SIM115 - lives as long as the writer
        self._closed = False
        try:
            self._writer = ChunkedWriter(self._file, chunk_size=chunk_size, compression=compression)
            self._writer.start(profile=PROFILE, library=_library())
            register_schema = self._writer.register_schema
            register_channel = self._writer.register_channel

            def channel(topic: str, msg: MessageLayout) -> int:
                schema = register_schema(msg.schema_name, SCHEMA_ENCODING, msg.text.encode())
                return register_channel(topic, MESSAGE_ENCODING, schema)

            self._cycle_channel = channel(TOPIC_CYCLE, layout.cycle)
            self._model_channel = channel(TOPIC_MODEL, layout.model)
            log_schema = register_schema(LOG_SCHEMA_NAME, SCHEMA_ENCODING, LOG_SCHEMA.encode())
            self._event_channel = register_channel(TOPIC_EVENTS, MESSAGE_ENCODING, log_schema)
            self._sim_channel = 0
            if layout.sim is not None:
                self._sim_channel = channel(TOPIC_SIM, layout.sim)
            # The record carries its own CRC: replay checks the config it runs on.
            meta = {**metadata, METADATA_CRC_KEY: metadata_crc(metadata)}
            self._writer.add_metadata(METADATA_NAME, meta)
            self._file.flush()  # the header and the config on disk (schemas, channels: in chunk 1)
        except BaseException:
            self._discard()  # we created it exclusively: a half-written header is no log
            raise
        # Bound method kept in an attribute: one lookup less per message on the hot path.
        self._add_message = self._writer.add_message
        self.layout = layout
        if layout.sim is None:
            self.write_sim = self._no_sim  # type: ignore[method-assign]  # no check per call
        self.cycles = 0
        self._sim_seq = self._model_seq = 0
        self._event_seq = 0
        self._flushed = self._file.tell()  # file offset after the last successful flush
        self._reserve = reserve
        #: The disk could not extend the reserve: it is full, and the log lives on what is left.
        self.disk_full = False
        self.reserved = False  # the filesystem keeps the reserve (fallocate works there)
        if reserve:
            try:
                self._extend()
            except BaseException:
                self._discard()
                raise

    def _discard(self) -> None:
        """Close and remove the file this writer created (its buffer may not fit the disk)."""
        with contextlib.suppress(OSError):
            self._file.close()
        with contextlib.suppress(OSError):
            self._file.raw.close()
        self.path.unlink(missing_ok=True)

    def _extend(self) -> None:
        """Keep ``reserve`` bytes allocated past the flushed end (a no-op once the disk is
        full). At open, a disk without that much room is an OSError (ENOSPC)."""
        if self.disk_full:
            return
        try:
            _fallocate_keep_size(self._file.fileno(), self._flushed, self._reserve)
        except OSError as exc:
            if exc.errno in (errno.EOPNOTSUPP, errno.ENOSYS, errno.EINVAL):
                self._reserve = 0  # this filesystem keeps no reserve: write as without one
                return
            if exc.errno not in (errno.ENOSPC, errno.EDQUOT) or not self.reserved:
                raise
            self.disk_full = True
            return
        self.reserved = True

    def write_record(self, log_time_ns: int, cycle: Buffer, model: Buffer, sim: Buffer) -> None:
        """Append one cycle's whole record: its ``/rtht/cycle``, ``/rtht/model`` and (with
        truth) ``/rtht/sim`` payloads, any bytes-like views (copied into the chunk at once).
        The hot path of both recorders: one call a cycle, no copy of the payloads first."""
        seq = self.cycles
        s = seq & _SEQ_MASK
        add = self._add_message
        add(self._cycle_channel, log_time_ns, cycle, log_time_ns, s)
        add(self._model_channel, log_time_ns, model, log_time_ns, s)
        if self._sim_channel:
            add(self._sim_channel, log_time_ns, sim, log_time_ns, s)
        self.cycles = seq + 1

    def write_cycle(self, log_time_ns: int, payload: bytes) -> None:
        """Append one ``/rtht/cycle`` message (payload packed with ``layout.cycle.struct``)."""
        seq = self.cycles
        self._add_message(self._cycle_channel, log_time_ns, payload, log_time_ns, seq & _SEQ_MASK)
        self.cycles = seq + 1

    def write_model(self, log_time_ns: int, payload: bytes) -> None:
        """Append one ``/rtht/model`` message (payload packed with ``layout.model.struct``)."""
        seq = self._model_seq
        self._add_message(self._model_channel, log_time_ns, payload, log_time_ns, seq & _SEQ_MASK)
        self._model_seq = seq + 1

    def write_sim(self, log_time_ns: int, payload: bytes) -> None:
        """Append one ``/rtht/sim`` message (payload packed with ``layout.sim.struct``)."""
        seq = self._sim_seq
        self._add_message(self._sim_channel, log_time_ns, payload, log_time_ns, seq & _SEQ_MASK)
        self._sim_seq = seq + 1

    def _no_sim(self, log_time_ns: int, payload: bytes) -> None:
        raise RuntimeError("this log's layout has no /rtht/sim: its backend has no truth")

    def event(
        self,
        log_time_ns: int,
        level: int,
        name: str,
        message: str,
        details: dict[str, Any] | None = None,
    ) -> None:
        """Append one ``/rtht/events`` message; see :func:`~rtht.log.schema.encode_event`."""
        payload = encode_event(log_time_ns, level, name, format_event_message(message, details))
        seq = self._event_seq
        self._add_message(self._event_channel, log_time_ns, payload, log_time_ns, seq & _SEQ_MASK)
        self._event_seq = seq + 1

    def flush(self) -> None:
        """Close the current chunk and push everything to the OS (no fsync: a crash of this
        process loses nothing flushed; a power cut is the disk's business)."""
        self._writer.flush()
        self._flushed = self._file.tell()
        if self._reserve:
            self._extend()

    def abandon(self) -> None:
        """After a failed write (a full disk): cut the file back to the end of the last
        successful flush and close it without writing anything more, so it ends on a whole
        chunk that a non-seeking read salvages (mcap's own finish would write the half-done
        chunk again, and the buffer after it)."""
        if self._closed:
            return
        self._closed = True
        raw = self._file.raw
        with contextlib.suppress(OSError, ValueError):
            _cut(self._file.fileno(), self._flushed)  # the raw file's descriptor
        with contextlib.suppress(OSError, ValueError):
            raw.close()  # first: the buffered close below then cannot write its buffer
        with contextlib.suppress(OSError, ValueError):
            self._file.close()

    def close(self) -> None:
        """Write the summary and footer and close the file. Safe to call twice."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.finish()
            if self.reserved:  # the rest of the reserve back to the disk
                _cut(self._file.fileno(), self._file.tell())
        finally:
            self._file.close()

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
