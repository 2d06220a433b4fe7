"""Log readers that yield frames as chunks of column arrays.

Every reader yields :class:`FrameChunk` objects: about a hundred thousand
frames at a time, one numpy array per field, so that decoding and statistics
work on whole columns and memory stays bounded whatever the log's size.

* candump ``-L`` text (``.log``): :class:`CandumpReader` groups the lines of
  a block by width and reads each group as a byte matrix whose layout (the
  columns of ``(``, ``.``, ``)``, the spaces, ``#``) comes from one line and
  is verified on all: digits and hex digits are checked and converted eight
  characters per 64-bit word (SWAR arithmetic). Lines that do not fit go
  through :func:`parse_candump_line`, which mirrors python-can's
  ``CanutilsLogReader``.
* BLF (``.blf``): :class:`BlfReader` inflates the log containers and reads
  runs of equal-sized ``CAN_MESSAGE`` objects as one strided array; other
  objects (error frames, CAN FD) are unpacked one by one like python-can's
  ``BLFReader``.
* everything else python-can reads (``.asc``, ``.trc``, ``.csv``, ``.mf4``,
  ``.db``): :class:`PythonCanReader`, python-can's own reader classes.

A ``.gz`` suffix is decompressed on the fly for any of them. Values (and
timestamps, to the last bit) are the ones python-can's readers produce for
the same file. Problems (a line that does not parse, garbage between BLF
objects, a truncated file) are recorded in a :class:`~tools.problems.Problems`
with file and line or object number, and reading goes on.
"""

from __future__ import annotations

import itertools
import os
import struct
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from canhil.errors import UserError
from tools import problems as pk
from tools.problems import Problems

DEFAULT_CHUNK_FRAMES = 1 << 17
"""Frames per chunk (about 131 k): large enough for numpy, small enough for the caches."""

CAN_ERR_FLAG = 0x20000000
CAN_ERR_BUSERROR = 0x00000080
ID_MASK = 0x1FFFFFFF

FAST_SUFFIXES = (".log", ".blf")
PYTHON_CAN_SUFFIXES = (".asc", ".trc", ".csv", ".mf4", ".db")
TEXT_SUFFIXES = (".log", ".asc", ".trc", ".csv")
ALL_SUFFIXES = FAST_SUFFIXES + PYTHON_CAN_SUFFIXES

Progress = Callable[[int], None]
"""Called with the number of bytes of the (compressed) file read so far."""


@dataclass
class FrameChunk:
    """A run of frames, one array per field (all of length ``n``).

    ``dlc`` is python-can's ``Message.dlc`` (the DLC code for classic CAN,
    the byte count for CAN FD); ``length`` is the number of valid bytes in
    the row of ``data``, whose other bytes are zero. ``where`` is the line
    number (text formats) or object number (BLF) of each frame, for problem
    reports.
    """

    timestamp: np.ndarray  # float64
    arbitration_id: np.ndarray  # uint32
    is_extended: np.ndarray  # bool
    dlc: np.ndarray  # uint8
    length: np.ndarray  # uint8
    data: np.ndarray  # (n, 8) or (n, 64) uint8
    is_error: np.ndarray  # bool
    is_remote: np.ndarray  # bool
    is_fd: np.ndarray  # bool
    where: np.ndarray  # int64
    where_kind: str = "line"
    """``"line"`` or ``"object"``: what ``where`` counts."""

    @property
    def n(self) -> int:
        return int(self.timestamp.shape[0])

    def __len__(self) -> int:
        return self.n

    def take(self, index: np.ndarray) -> FrameChunk:
        """The rows ``index`` (an integer or boolean array)."""
        return FrameChunk(
            self.timestamp[index], self.arbitration_id[index], self.is_extended[index],
            self.dlc[index], self.length[index], self.data[index], self.is_error[index],
            self.is_remote[index], self.is_fd[index], self.where[index], self.where_kind,
        )

    def payload(self, i: int) -> bytes:
        """Data bytes of row ``i``."""
        return self.data[i, : int(self.length[i])].tobytes()


def empty_chunk(n: int = 0, width: int = 8, where_kind: str = "line") -> FrameChunk:
    return FrameChunk(
        np.zeros(n, np.float64), np.zeros(n, np.uint32), np.zeros(n, bool), np.zeros(n, np.uint8),
        np.zeros(n, np.uint8), np.zeros((n, width), np.uint8), np.zeros(n, bool), np.zeros(n, bool),
        np.zeros(n, bool), np.zeros(n, np.int64), where_kind,
    )


def concat_chunks(chunks: list[FrameChunk]) -> FrameChunk:
    """One chunk of all ``chunks`` (data widened to the widest)."""
    if not chunks:
        return empty_chunk()
    if len(chunks) == 1:
        return chunks[0]
    width = max(c.data.shape[1] for c in chunks)
    datas = [c.data if c.data.shape[1] == width else np.pad(c.data, ((0, 0), (0, width - c.data.shape[1])))
             for c in chunks]
    return FrameChunk(
        np.concatenate([c.timestamp for c in chunks]),
        np.concatenate([c.arbitration_id for c in chunks]),
        np.concatenate([c.is_extended for c in chunks]),
        np.concatenate([c.dlc for c in chunks]),
        np.concatenate([c.length for c in chunks]),
        np.concatenate(datas),
        np.concatenate([c.is_error for c in chunks]),
        np.concatenate([c.is_remote for c in chunks]),
        np.concatenate([c.is_fd for c in chunks]),
        np.concatenate([c.where for c in chunks]),
        chunks[0].where_kind,
    )


class _RowBuffer:
    """Frames collected one by one (slow paths), turned into a chunk at once."""

    def __init__(self, where_kind: str) -> None:
        self.where_kind = where_kind
        self.rows: list[tuple[float, int, bool, int, bytes, bool, bool, bool, int]] = []

    def add(self, timestamp: float, arbitration_id: int, is_extended: bool, dlc: int, data: bytes,
            is_error: bool, is_remote: bool, is_fd: bool, where: int) -> None:
        self.rows.append((timestamp, arbitration_id, is_extended, dlc, data, is_error, is_remote,
                          is_fd, where))

    def __len__(self) -> int:
        return len(self.rows)

    def chunk(self) -> FrameChunk:
        rows = self.rows
        self.rows = []
        n = len(rows)
        width = 64 if any(len(r[4]) > 8 for r in rows) else 8
        out = empty_chunk(n, width, self.where_kind)
        if not n:
            return out
        ts, ids, ext, dlc, datas, err, rtr, fd, where = zip(*rows, strict=True)
        datas = tuple(b"" if r else d for d, r in zip(datas, rtr, strict=True))  # as can.Message
        out.timestamp[:] = ts
        out.arbitration_id[:] = ids
        out.is_extended[:] = ext
        out.dlc[:] = np.minimum(dlc, 255)
        out.is_error[:] = err
        out.is_remote[:] = rtr
        out.is_fd[:] = fd
        out.where[:] = where
        lengths = np.fromiter((len(d) for d in datas), np.int64, n)
        out.length[:] = np.minimum(lengths, width)
        flat = b"".join(d[:width].ljust(width, b"\0") for d in datas)
        out.data[:] = np.frombuffer(flat, np.uint8).reshape(n, width)
        return out


# --- opening ---------------------------------------------------------------


def log_format(path: str | Path) -> tuple[str, bool]:
    """The log's base suffix (``.log``, ``.blf``...) and whether it is gzip-compressed."""
    suffixes = [s.lower() for s in Path(path).suffixes]
    gz = bool(suffixes) and suffixes[-1] == ".gz"
    if gz:
        suffixes = suffixes[:-1]
    base = suffixes[-1] if suffixes else ""
    return base, gz


def _sniff(head: bytes) -> str:
    if head.startswith(b"LOGG"):
        return ".blf"
    text = head.lstrip()
    if text.startswith(b"("):
        return ".log"
    if text.lower().startswith((b"date ", b"base ")):
        return ".asc"
    if text.startswith(b";$FILEVERSION") or text.startswith(b";"):
        return ".trc"
    if text.startswith(b"timestamp,arbitration_id"):
        return ".csv"
    return ""


class _SafeGzip:
    """A gzip stream whose damage (truncation, bad data) ends it as a problem, not an exception.

    Inflated here with :func:`zlib.decompressobj` rather than :class:`gzip.GzipFile`,
    which drops the data it has buffered when the stream turns out to be cut:
    every byte that inflates before the damage is returned, so a log cut short
    keeps all its complete lines and objects. Concatenated members are read
    in turn. Until the first byte has inflated, damage raises (the file is not
    gzip at all).
    """

    _BLOCK = 1 << 20

    def __init__(self, raw: BinaryIO, name: str, problems: Problems) -> None:
        self.raw = raw
        self.name = name
        self.problems = problems
        self.failed = False
        self._z = zlib.decompressobj(16 + zlib.MAX_WBITS)
        self._buf = bytearray()
        self._pos = 0
        self._eof = False
        self._inflated = 0

    def _problem(self, why: str) -> None:
        self.failed = True
        self._eof = True
        self.problems.add(pk.TRUNCATED, self.name, "",
                          f"gzip stream ends early or is damaged ({why}); read what came before")

    def _inflate(self, data: bytes) -> None:
        while data:
            try:
                out = self._z.decompress(data)
            except zlib.error as exc:
                if not self._inflated:
                    raise
                self._problem(str(exc))
                return
            self._inflated += len(out)
            self._buf += out
            if not self._z.eof:
                return
            data = self._z.unused_data
            if not data.strip(b"\0"):
                return  # zero padding after the last member, as gzip allows
            self._z = zlib.decompressobj(16 + zlib.MAX_WBITS)

    def _fill(self, want: int) -> None:
        """Inflate until ``want`` bytes are buffered (``-1``: all) or the stream ends."""
        while not self._eof and (want < 0 or len(self._buf) - self._pos < want):
            chunk = self.raw.read(self._BLOCK)
            if not chunk:
                self._eof = True
                if not self._z.eof:
                    self._buf += self._z.flush()
                    self._problem("Compressed file ended before the end-of-stream marker was reached")
                return
            self._inflate(chunk)
        if self._pos > self._BLOCK:
            del self._buf[: self._pos]
            self._pos = 0

    def read(self, size: int = -1) -> bytes:
        self._fill(size)
        end = len(self._buf) if size < 0 else min(len(self._buf), self._pos + size)
        return self._take(end)

    def _take(self, end: int) -> bytes:
        with memoryview(self._buf) as view:
            out = bytes(view[self._pos:end])
        self._pos = end
        return out

    def readline(self, size: int = -1) -> bytes:
        while True:
            nl = self._buf.find(b"\n", self._pos)
            if nl >= 0 or self._eof:
                end = nl + 1 if nl >= 0 else len(self._buf)
                if size >= 0:
                    end = min(end, self._pos + size)
                return self._take(end)
            self._fill(len(self._buf) - self._pos + self._BLOCK)

    def peek(self, size: int) -> bytes:
        self._fill(size)
        return bytes(self._buf[self._pos:self._pos + size])

    def close(self) -> None:
        self.raw.close()


def read_log(
    path: str | Path, problems: Problems, *, chunk_frames: int = DEFAULT_CHUNK_FRAMES,
    progress: Progress | None = None, fmt: str | None = None,
) -> Iterator[FrameChunk]:
    """The frames of a log file, chunk by chunk.

    Parameters
    ----------
    path
        The log; format by suffix (``.log`` candump, ``.blf``, ``.asc``,
        ``.trc``, ``.csv``, ``.mf4``, ``.db``, each optionally ``.gz``), or
        sniffed from the content for another suffix.
    problems
        Where bad lines and objects are recorded.
    chunk_frames
        Frames per chunk, roughly.
    progress
        Called with the bytes read so far after each chunk.
    fmt
        Force a format (a suffix such as ``".log"``).

    Raises
    ------
    UserError
        The file is missing or unreadable, or its format is unknown.
    """
    path = Path(path)
    name = str(path)
    if not path.exists():
        raise UserError(f"{name}: no such log file")
    if path.is_dir():
        raise UserError(f"{name}: is a directory, not a log file")
    try:
        raw = open(path, "rb")  # noqa: SIM115 - closed below
    except OSError as exc:
        raise UserError(f"{name}: cannot read log: {exc.strerror or exc}") from None
    base, gz = log_format(path)
    if fmt is not None:
        base = fmt if fmt.startswith(".") else "." + fmt
    try:
        stream: BinaryIO
        if gz:
            gzf = _SafeGzip(raw, name, problems)
            try:
                head = gzf.peek(64)
            except (OSError, EOFError, zlib.error) as exc:
                raise UserError(f"{name}: not a readable gzip file: {exc}") from None
            stream = gzf  # type: ignore[assignment]
        else:
            stream = raw
            head = raw.read(64)
            raw.seek(0)
        if base not in ALL_SUFFIXES:
            sniffed = _sniff(head)
            if not sniffed:
                if not head:
                    raise UserError(f"{name}: the log is empty (0 bytes): no CAN frame to read")
                raise UserError(
                    f"{name}: unknown log format {base or '(no suffix)'!r}; use one of "
                    f"{', '.join(ALL_SUFFIXES)} (optionally .gz)")
            base = sniffed
        if not head:
            raise UserError(f"{name}: the log is empty (0 bytes): no CAN frame to read")

        def tell() -> int:
            return raw.tell()

        reader: Iterator[FrameChunk]
        if base == ".log":
            reader = iter(CandumpReader(stream, name, problems, chunk_frames, tell, progress))
        elif base == ".blf":
            reader = iter(BlfReader(stream, name, problems, chunk_frames, tell, progress))
        else:
            reader = iter(PythonCanReader(path, stream, base, gz, name, problems, chunk_frames,
                                          tell, progress))
        frames = 0
        for chunk in reader:
            frames += chunk.n
            if chunk.n:
                yield chunk
        if frames == 0:
            raise UserError(no_frames_message(name, base, gz, problems))
    finally:
        raw.close()


def no_frames_message(name: str, base: str, gz: bool, problems: Problems) -> str:
    """Why a log that yielded no frame at all is an error (a user error: exit 2).

    Whatever the suffix, a file from which not one CAN frame can be read is not
    a log of that format (random bytes named ``.asc`` as much as ``.blf``), or
    holds nothing: decoding or analysing it would only print an empty result.
    """
    fmt = f"{base}{'.gz' if gz else ''}"
    first = next((p for p in problems.shown if p.file == name), None)
    if first is None:
        return f"{name}: the log contains no CAN frames (read as {fmt})"
    where = f"{first.where}: " if first.where else ""
    return (f"{name}: no CAN frame could be read from the log (read as {fmt}); "
            f"first problem: {where}{first.message}")


def read_all(path: str | Path, problems: Problems, **kwargs: Any) -> FrameChunk:
    """Every frame of a log in one chunk (for small logs and tests)."""
    return concat_chunks(list(read_log(path, problems, **kwargs)))


# --- candump -L ------------------------------------------------------------

_POW10F = np.array([10.0 ** k for k in range(19)])
_MAX_EXACT = 1 << 53


_MIN_GROUP = 16
"""Lines of one width needed to parse them as a matrix (fewer go line by line)."""


def _template_of(row: bytes) -> tuple[int, int, int, int, int, int, bool, bool] | None:
    """Delimiter columns of a candump line: (dot, close, space2, hash, data_end, end, direction, cr)."""
    end = len(row) - 1  # the newline
    cr = end > 0 and row[end - 1] == 13
    if cr:
        end -= 1
    if not row.startswith(b"("):
        return None
    close = row.find(b")")
    if close < 0 or row[close + 1:close + 2] != b" ":
        return None
    dot = row.find(b".", 0, close)
    space2 = row.find(b" ", close + 2)
    if space2 < 0:
        return None
    hash_ = row.find(b"#", space2)
    if hash_ < 0:
        return None
    direction = end >= 2 and row[end - 2] == 32 and row[end - 1] in b"RTrt"
    data_end = end - 2 if direction else end
    n_int, n_frac = dot - 1, close - dot - 1
    n_id, n_data = hash_ - space2 - 1, data_end - hash_ - 1
    if dot < 2 or n_frac < 0 or n_int + n_frac > 17 or space2 <= close + 2:
        return None
    if not 1 <= n_id <= 8 or n_data < 0 or n_data > 16 or n_data % 2:
        return None
    return dot, close, space2, hash_, data_end, end, direction, cr


_ASCII_ZERO = np.uint64(0x3030303030303030)
_LOW_NIBBLES = np.uint64(0x0F0F0F0F0F0F0F0F)
_HIGH_NIBBLES = np.uint64(0xF0F0F0F0F0F0F0F0)
_ONES = np.uint64(0x0101010101010101)
_BIT5 = np.uint64(0x2020202020202020)
_SIX = np.uint64(0x0606060606060606)
_HIGH_BITS = np.uint64(0x8080808080808080)
_LOW_BYTES = np.uint64(0x00FF00FF00FF00FF)
_LOW_HALVES = np.uint64(0x0000FFFF0000FFFF)


def _swar_number(words: np.ndarray, base: int) -> np.ndarray:
    """The values of 8 digits per uint64 word (first digit in the lowest byte), digits 0..base-1."""
    u = np.uint64
    v = ((words * u(base * 256 + 1)) >> u(8)) & _LOW_BYTES
    v = ((v * u(base * base * 65536 + 1)) >> u(16)) & _LOW_HALVES
    return (v * u(base ** 4 * (1 << 32) + 1)) >> u(32)


def _swar_decimal(words: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(digit values, every byte a decimal digit) of 8 ASCII characters per uint64 word."""
    valid = ((words & _HIGH_NIBBLES) == _ASCII_ZERO) & (
        (((words & _LOW_NIBBLES) + _SIX) & _HIGH_NIBBLES) == 0)
    return words & _LOW_NIBBLES, valid


def _swar_hex(words: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(nibbles, every byte a hex digit) of 8 ASCII characters per uint64 word.

    A character maps to ``(c & 15) + 9 * bit6``; it is a hex digit exactly when
    that nibble is at most 15 and spells ``c`` back (with ``c``'s letter case).
    """
    u = np.uint64
    nib = (words & _LOW_NIBBLES) + ((words >> u(6)) & _ONES) * u(9)
    small = ((nib + u(0x7070707070707070)) & _HIGH_BITS) == 0
    ge10 = ((nib + _SIX) >> u(4)) & _ONES
    spelled = (nib + _ASCII_ZERO + ge10 * u(7)) | (words & _BIT5 & (ge10 * u(255)))
    return nib, small & (spelled == words)


def _padded_words(rows: np.ndarray, first: int, stop: int, width: int, right: bool) -> np.ndarray:
    """Columns ``first:stop`` of ``rows`` in a ``width``-byte field padded with ASCII '0', as uint64 words."""
    n = rows.shape[0]
    buf = np.full((n, width), 0x30, np.uint8)
    k = stop - first
    if k:
        if right:
            buf[:, width - k:] = rows[:, first:stop]
        else:
            buf[:, :k] = rows[:, first:stop]
    return buf.view("<u8")


def _parse_template(rows: np.ndarray) -> tuple[FrameChunk | None, np.ndarray]:
    """Parse ``(n, width)`` candump lines of one layout; returns the frames and which rows fit.

    Every byte of a fitting row is checked: delimiters at their columns,
    decimal digits, hexadecimal id and data (SWAR arithmetic on 8 characters
    per 64-bit word), a printable channel name.
    """
    n, width = rows.shape
    template = None
    for probe in range(min(n, 4)):
        template = _template_of(rows[probe * (n // 4 if n >= 4 else 1)].tobytes())
        if template is not None:
            break
    if template is None:
        return None, np.zeros(n, bool)
    dot, close, space2, hash_, data_end, end, direction, cr = template
    ok = (rows[:, 0] == 40) & (rows[:, dot] == 46) & (rows[:, close] == 41) & (rows[:, close + 1] == 32)
    ok &= rows[:, space2] == 32
    ok &= rows[:, hash_] == 35
    if direction:
        last = rows[:, end - 1] | np.uint8(0x20)
        ok &= (rows[:, end - 2] == 32) & ((last == 114) | (last == 116))
    if cr:
        ok &= rows[:, end] == 13
    for j in range(close + 2, space2):
        ok &= (rows[:, j] - np.uint8(33)) < 94  # printable, no space
    # timestamp: all its digits as one integer (exact below 2**53), then one division
    n_int, n_frac = dot - 1, close - dot - 1
    buf = np.full((n, 24), 0x30, np.uint8)
    buf[:, 24 - n_frac - n_int:24 - n_frac] = rows[:, 1:dot]
    if n_frac:
        buf[:, 24 - n_frac:] = rows[:, dot + 1:close]
    digits, valid = _swar_decimal(buf.view("<u8"))
    ok &= valid[:, 0] & valid[:, 1] & valid[:, 2]
    parts = _swar_number(digits, 10)
    total = (parts[:, 0] * np.uint64(10 ** 16) + parts[:, 1] * np.uint64(10 ** 8) + parts[:, 2])
    ok &= total < np.uint64(_MAX_EXACT)
    timestamp = total.astype(np.float64) / _POW10F[n_frac]
    # identifier: up to 8 hex digits, right-aligned in one word
    nib, valid = _swar_hex(_padded_words(rows, space2 + 1, hash_, 8, right=True))
    ok &= valid[:, 0]
    can_id = _swar_number(nib[:, 0], 16).astype(np.uint32)
    # data: up to 16 hex digits, left-aligned in two words
    n_bytes = (data_end - hash_ - 1) // 2
    if n_bytes:
        nib, valid = _swar_hex(_padded_words(rows, hash_ + 1, data_end, 16, right=False))
        ok &= valid[:, 0] & valid[:, 1]
        pairs = ((nib & _LOW_BYTES) << np.uint64(4)) | ((nib >> np.uint64(8)) & _LOW_BYTES)
        payload = np.ascontiguousarray(pairs.view(np.uint8)[:, 0::2])
        if n_bytes < 8:
            payload[:, n_bytes:] = 0
    else:
        payload = np.zeros((n, 8), np.uint8)
    if not ok.all():
        timestamp, can_id, payload = timestamp[ok], can_id[ok], payload[ok]
    m = timestamp.shape[0]
    chunk = FrameChunk(
        timestamp, can_id & np.uint32(ID_MASK), np.full(m, hash_ - space2 - 1 > 3),
        np.full(m, n_bytes, np.uint8), np.full(m, n_bytes, np.uint8), payload, np.zeros(m, bool),
        np.zeros(m, bool), np.zeros(m, bool), np.zeros(m, np.int64), "line",
    )
    err = ((can_id & CAN_ERR_FLAG) != 0) & ((can_id & CAN_ERR_BUSERROR) != 0)
    if err.any():
        # python-can: Message(timestamp=t, is_error_frame=True), nothing else
        chunk.is_error[err] = True
        chunk.arbitration_id[err] = 0
        chunk.is_extended[err] = True
        chunk.dlc[err] = 0
        chunk.length[err] = 0
        chunk.data[err] = 0
    return chunk, ok


class CandumpReader:
    """Fast reader of ``candump -L`` logs (python-can's ``.log`` format).

    Lines of the form ``(1767225600.000100) can0 080#0011223344556677`` (with
    an optional `` R``/`` T`` direction) are parsed a block at a time, as
    matrices of lines of equal width (at least 16 of them). Every other
    non-empty line is parsed by :func:`parse_candump_line`,
    which follows python-can's ``CanutilsLogReader`` (CAN FD ``##``, remote
    ``#R``, error frames with ``CAN_ERR_FLAG``) and reports what does not
    parse as a problem with its line number.
    """

    def __init__(self, stream: BinaryIO, name: str, problems: Problems,
                 chunk_frames: int = DEFAULT_CHUNK_FRAMES, tell: Callable[[], int] | None = None,
                 progress: Progress | None = None) -> None:
        self.stream = stream
        self.name = name
        self.problems = problems
        self.block_bytes = max(1 << 16, chunk_frames * 48)
        self.tell = tell
        self.progress = progress

    def __iter__(self) -> Iterator[FrameChunk]:
        line0 = 1
        tail = b""
        while True:
            block = self.stream.read(self.block_bytes)
            if not block:
                if tail:
                    yield self._parse_block(tail + b"\n", line0)
                break
            if tail:
                block = tail + block
            cut = block.rfind(b"\n")
            if cut < 0:
                tail = block
                continue
            tail = block[cut + 1:]
            body = block[: cut + 1]
            chunk = self._parse_block(body, line0)
            line0 += body.count(b"\n")
            if self.progress is not None and self.tell is not None:
                self.progress(self.tell())
            yield chunk
        if self.progress is not None and self.tell is not None:
            self.progress(self.tell())

    def _parse_block(self, block: bytes, line0: int) -> FrameChunk:
        """The frames of whole lines ``block`` (ends with a newline); line ``line0`` first."""
        b = np.frombuffer(block, np.uint8)
        width = block.find(b"\n") + 1
        groups: list[tuple[np.ndarray, np.ndarray]] = []  # (line indices, (n, width) rows)
        rest: list[np.ndarray] = []
        if len(block) % width == 0 and (b[width - 1::width] == 10).all():
            n = len(block) // width
            starts = np.arange(n, dtype=np.int64) * width
            groups.append((np.arange(n), b.reshape(n, width)))
        else:
            nl = np.flatnonzero(b == 10)
            n = nl.shape[0]
            starts = np.empty(n, np.int64)
            starts[0] = 0
            starts[1:] = nl[:-1] + 1
            widths = nl - starts + 1
            values, counts = np.unique(widths, return_counts=True)
            for w, c in zip(values.tolist(), counts.tolist(), strict=True):
                idx = np.flatnonzero(widths == w)
                if c >= _MIN_GROUP and w > 1:
                    rows = np.lib.stride_tricks.sliding_window_view(b, w)[starts[idx]]
                    groups.append((idx, rows))
                else:
                    rest.append(idx)
        parts: list[FrameChunk] = []
        for idx, rows in groups:
            chunk, ok = _parse_template(rows)
            if chunk is not None:
                chunk.where = (line0 + idx[ok]).astype(np.int64)
                parts.append(chunk)
                if not ok.all():
                    rest.append(idx[~ok])
            else:
                rest.append(idx)
        if rest:
            slow = np.sort(np.concatenate(rest))
            buf = _RowBuffer("line")
            ends = np.empty(n, np.int64)
            ends[:-1] = starts[1:]
            ends[-1] = len(block)
            for i in slow.tolist():
                self._slow_line(block[starts[i]:ends[i]], line0 + i, buf)
            if len(buf):
                parts.append(buf.chunk())
        if not parts:
            return empty_chunk()
        merged = concat_chunks(parts)
        if len(parts) > 1:
            merged = merged.take(np.argsort(merged.where, kind="stable"))
        return merged

    def _slow_line(self, raw_line: bytes, lineno: int, rows: _RowBuffer) -> None:
        where = f"{lineno}"
        try:
            text = raw_line.decode("utf-8")
        except UnicodeDecodeError as exc:
            self.problems.add(pk.GARBAGE, self.name, f"line {where}",
                              f"not text (byte 0x{raw_line[exc.start]:02X} at column {exc.start + 1})")
            return
        try:
            parsed = parse_candump_line(text)
        except ValueError as exc:
            self.problems.add(pk.PARSE, self.name, f"line {where}", str(exc))
            return
        if parsed is not None:
            rows.add(*parsed, lineno)


def parse_candump_line(line: str) -> tuple[float, int, bool, int, bytes, bool, bool, bool] | None:
    """One ``candump -L`` line as python-can's ``CanutilsLogReader`` reads it.

    Returns ``None`` for an empty line, else ``(timestamp, arbitration_id,
    is_extended, dlc, data, is_error, is_remote, is_fd)``.

    Raises
    ------
    ValueError
        The line does not parse (the message says why).
    """
    temp = line.strip()
    if not temp:
        return None
    shown = temp if len(temp) <= 60 else temp[:57] + "..."
    fields = temp.split()
    if temp[-2:].lower() in (" r", " t"):
        fields = fields[:-1]
    if len(fields) != 3:
        raise ValueError(f"expected '(TIME) CHANNEL ID#DATA', got {shown!r}")
    timestamp_string, _channel, frame = fields
    if not (timestamp_string.startswith("(") and timestamp_string.endswith(")")):
        raise ValueError(f"timestamp {timestamp_string!r} is not '(seconds)' in {shown!r}")
    try:
        timestamp = float(timestamp_string[1:-1])
    except ValueError:
        raise ValueError(f"timestamp {timestamp_string!r} is not a number") from None
    if "#" not in frame:
        raise ValueError(f"frame {frame!r} has no '#' between id and data")
    can_id_string, data = frame.split("#", maxsplit=1)
    is_extended = len(can_id_string) > 3
    try:
        can_id = int(can_id_string, 16)
    except ValueError:
        raise ValueError(f"identifier {can_id_string!r} is not hexadecimal") from None
    if can_id < 0 or can_id > 0xFFFFFFFF:
        raise ValueError(f"identifier {can_id_string!r} is out of range")
    is_fd = False
    if data and data[0] == "#":
        is_fd = True
        if len(data) < 2 or data[1] not in "0123456789ABCDEFabcdef":
            raise ValueError(f"CAN FD frame {frame!r} lacks its flags digit after '##'")
        data = data[2:]
    if data and data[0].lower() == "r":
        is_remote = True
        try:
            dlc = int(data[1:]) if len(data) > 1 else 0
        except ValueError:
            raise ValueError(f"remote frame {frame!r}: DLC {data[1:]!r} is not a number") from None
        payload = b""
    else:
        is_remote = False
        if len(data) % 2:
            raise ValueError(f"data {data!r} has an odd number of hex digits")
        try:
            payload = bytes.fromhex(data)
        except ValueError:
            raise ValueError(f"data {data!r} is not hexadecimal") from None
        if len(payload) > (64 if is_fd else 8):
            raise ValueError(f"{len(payload)} data bytes, more than a "
                             f"{'CAN FD' if is_fd else 'classic CAN'} frame holds")
        dlc = len(payload)
    if can_id & CAN_ERR_FLAG and can_id & CAN_ERR_BUSERROR:
        return timestamp, 0, True, 0, b"", True, False, False
    return timestamp, can_id & ID_MASK, is_extended, dlc, payload, False, is_remote, is_fd


# --- BLF ---------------------------------------------------------------------

_FILE_HEADER = struct.Struct("<4sLBBBBBBBBQQLL8H8H")
_OBJ_BASE = struct.Struct("<4sHHLL")
_OBJ_V1 = struct.Struct("<LHHQ")
_OBJ_V2 = struct.Struct("<LBxHQ8x")
_CONTAINER = struct.Struct("<H6xL4x")
_CAN_MSG = struct.Struct("<HBBL8s")
_CAN_FD_MSG = struct.Struct("<HBBLLBBB5x64s")
_CAN_FD_MSG_64 = struct.Struct("<BBBBLLLLLLLHBBL")
_CAN_ERROR_EXT = struct.Struct("<HHLBBBxLLH2x8s")
LOG_CONTAINER = 10
CAN_MESSAGE = 1
CAN_MESSAGE2 = 86
CAN_ERROR_EXT = 73
CAN_FD_MESSAGE = 100
CAN_FD_MESSAGE_64 = 101
_DLC2LEN = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
_BLF_MAX_OBJECT = 1 << 24
_LOBJ = int.from_bytes(b"LOBJ", "little")


def _systemtime_to_timestamp(st: tuple[int, ...]) -> float:
    import datetime

    try:
        t = datetime.datetime(st[0], st[1], st[3], st[4], st[5], st[6], st[7] * 1000,
                              tzinfo=datetime.timezone.utc)
        return t.timestamp()
    except ValueError:
        return 0


class BlfReader:
    """Fast reader of Vector BLF logs (the objects python-can's ``BLFReader`` reads).

    The log containers are inflated as they come; inside, runs of objects
    of one size and type (the usual ``CAN_MESSAGE`` stream) are read with a
    strided numpy gather, any other object one by one. Timestamps are
    computed as python-can does (``ticks / 1e9`` or ``/ 1e5``, plus the file
    start time), to the same float.
    """

    def __init__(self, stream: BinaryIO, name: str, problems: Problems,
                 chunk_frames: int = DEFAULT_CHUNK_FRAMES, tell: Callable[[], int] | None = None,
                 progress: Progress | None = None) -> None:
        self.stream = stream
        self.name = name
        self.problems = problems
        self.chunk_frames = chunk_frames
        self.parse_bytes = max(1 << 16, chunk_frames * 32)
        self.tell = tell
        self.progress = progress
        self.objects = 0
        self._pending: list[FrameChunk] = []
        self._pending_n = 0
        self._rows = _RowBuffer("object")
        self._offset = 0

    def _problem(self, kind: str, where: str, message: str) -> None:
        self.problems.add(kind, self.name, where, message)

    def __iter__(self) -> Iterator[FrameChunk]:
        header = self.stream.read(_FILE_HEADER.size)
        if len(header) < _FILE_HEADER.size or not header.startswith(b"LOGG"):
            if len(header) < 4 or not header.startswith(b"LOGG"):
                raise UserError(f"{self.name}: not a BLF file (no 'LOGG' signature at offset 0)")
            raise UserError(f"{self.name}: truncated BLF file header ({len(header)} bytes)")
        fields = _FILE_HEADER.unpack(header)
        self.start_timestamp = _systemtime_to_timestamp(fields[14:22])
        header_size = fields[1]
        rest = header_size - _FILE_HEADER.size
        if rest > 0:
            self.stream.read(rest)
        self._offset = max(header_size, _FILE_HEADER.size)
        pieces: list[bytes] = []
        pending = 0
        carry = b""
        while True:
            off = self._offset
            base = carry + self.stream.read(_OBJ_BASE.size - len(carry))
            carry = b""
            if not base:
                break
            if len(base) < _OBJ_BASE.size:
                self._problem(pk.TRUNCATED, f"offset 0x{off:X}",
                              f"file ends inside an object header ({len(base)} of 16 bytes)")
                break
            signature, _, _, obj_size, obj_type = _OBJ_BASE.unpack(base)
            if signature != b"LOBJ":
                skipped, carry = self._resync(base)
                self._problem(pk.GARBAGE, f"offset 0x{off:X}",
                              f"no BLF object here ({base[:4]!r}); skipped {skipped} bytes of garbage"
                              + ("" if carry else " to the end of the file"))
                self._offset = off + skipped
                if not carry:
                    break
                continue
            if obj_size < _OBJ_BASE.size or obj_size > _BLF_MAX_OBJECT:
                self._problem(pk.GARBAGE, f"offset 0x{off:X}",
                              f"BLF object of impossible size {obj_size}; skipped to the next object")
                skipped, carry = self._resync(base[4:])
                self._offset = off + 4 + skipped
                if not carry:
                    break
                continue
            body = self.stream.read(obj_size - _OBJ_BASE.size)
            truncated = len(body) < obj_size - _OBJ_BASE.size
            self.stream.read(obj_size % 4)
            self._offset = off + obj_size + obj_size % 4
            if obj_type != LOG_CONTAINER:
                continue
            if len(body) < _CONTAINER.size:
                self._problem(pk.TRUNCATED, f"offset 0x{off:X}",
                              f"file ends inside a log container ({len(body) + 16} of {obj_size} bytes)")
                break
            method, _ = _CONTAINER.unpack_from(body)
            payload = body[_CONTAINER.size:]
            if method == 0:
                data = payload
            elif method == 2:
                try:
                    data = zlib.decompressobj().decompress(payload)
                except zlib.error as exc:
                    self._problem(pk.GARBAGE, f"offset 0x{off:X}",
                                  f"log container does not inflate ({exc}); skipped")
                    continue
            else:
                self._problem(pk.UNSUPPORTED, f"offset 0x{off:X}",
                              f"log container with unknown compression method {method}; skipped")
                continue
            if truncated:
                self._problem(pk.TRUNCATED, f"offset 0x{off:X}",
                              f"file ends inside a log container ({len(body) + 16} of {obj_size} bytes);"
                              f" read the {len(data)} bytes it inflates to")
            pieces.append(data)
            pending += len(data)
            if pending >= self.parse_bytes:  # parse many containers at once: long runs
                buffer = b"".join(pieces)
                consumed = self._parse(buffer, final=False)
                buffer = buffer[consumed:]
                pieces, pending = [buffer], len(buffer)
                yield from self._flush(False)
                if self.progress is not None and self.tell is not None:
                    self.progress(self.tell())
            if truncated:
                break
        buffer = b"".join(pieces)
        if buffer:
            consumed = self._parse(buffer, final=True)
            if consumed < len(buffer):
                self._problem(pk.TRUNCATED, f"object {self.objects + 1}",
                              f"log ends inside an object ({len(buffer) - consumed} bytes left over)")
        yield from self._flush(True)

    def _resync(self, start: bytes) -> tuple[int, bytes]:
        """Skip to the next ``LOBJ``; returns (bytes skipped, the 16 bytes from there)."""
        window = start
        skipped = 0
        while True:
            at = window.find(b"LOBJ")
            if at >= 0:
                rest = window[at:]
                need = _OBJ_BASE.size - len(rest)
                if need > 0:
                    rest += self.stream.read(need)
                    return skipped + at, rest if len(rest) >= 4 else b""
                # the bytes after the header are still to come from the stream: push back
                head, extra = rest[:_OBJ_BASE.size], rest[_OBJ_BASE.size:]
                if extra:
                    self.stream = _Prepend(extra, self.stream)  # type: ignore[assignment]
                return skipped + at, head
            more = self.stream.read(1 << 16)
            if not more:
                return skipped + len(window), b""
            keep = window[-3:]
            skipped += len(window) - len(keep)
            window = keep + more

    def _flush(self, final: bool) -> Iterator[FrameChunk]:
        if len(self._rows):
            self._pending.append(self._rows.chunk())
            self._pending_n += self._pending[-1].n
        if self._pending_n >= self.chunk_frames or (final and self._pending_n):
            merged = concat_chunks(self._pending)
            self._pending, self._pending_n = [], 0
            if merged.n > 1 and (np.diff(merged.where) < 0).any():
                merged = merged.take(np.argsort(merged.where, kind="stable"))
            yield merged

    def _parse(self, data: bytes, final: bool) -> int:
        """Read the complete objects in ``data``; returns how many bytes were consumed."""
        b = np.frombuffer(data, np.uint8)
        n = len(data)
        pos = 0
        unpack_base = _OBJ_BASE.unpack_from
        while True:
            if pos + 16 > n:
                return pos
            found = data.find(b"LOBJ", pos, pos + 8)
            if found < 0:
                if pos + 8 > n and not final:
                    return pos
                nxt = data.find(b"LOBJ", pos + 1)
                self._problem(pk.GARBAGE, f"object {self.objects + 1}",
                              f"no BLF object where one should start; skipped "
                              f"{(nxt if nxt >= 0 else n) - pos} bytes")
                if nxt < 0:
                    return n
                pos = nxt
                continue
            pos = found
            _, header_size, version, obj_size, obj_type = unpack_base(data, pos)
            if obj_size < 16:
                self._problem(pk.GARBAGE, f"object {self.objects + 1}",
                              f"BLF object of impossible size {obj_size}; skipped")
                pos += 4
                continue
            if pos + obj_size > n:
                return pos
            if obj_type in (CAN_MESSAGE, CAN_MESSAGE2) and version in (1, 2) and obj_size >= (
                    48 if version == 1 else 56):
                pos = self._can_run(data, b, pos, obj_size, obj_type, version)
                continue
            self.objects += 1
            self._other(data, pos, header_size, version, obj_size, obj_type)
            pos += obj_size

    def _can_run(self, data: bytes, b: np.ndarray, pos: int, obj_size: int, obj_type: int,
                 version: int) -> int:
        """Read the run of CAN_MESSAGE objects of one size that starts at ``pos``."""
        n = len(data)
        count = (n - pos) // obj_size

        def field(offset: int, dtype: str, rows: int) -> np.ndarray:
            """One field of every object of the run, as a strided (unaligned) view."""
            return np.ndarray((rows,), dtype, buffer=data, offset=pos + offset, strides=(obj_size,))

        same = field(0, "<u4", count) == _LOBJ
        same &= field(6, "<u2", count) == version
        same &= field(8, "<u4", count) == obj_size
        same &= field(12, "<u4", count) == obj_type
        k = count if same.all() else max(int(np.argmin(same)), 1)
        flags = field(16, "<u4", k)
        ticks = field(24, "<u8", k)
        body_at = 32 if version == 1 else 40
        channel_flags = field(body_at + 2, "u1", k)
        dlc = field(body_at + 3, "u1", k).copy()
        can_id = field(body_at + 4, "<u4", k)
        payload = np.lib.stride_tricks.as_strided(
            b[pos + body_at + 8:], shape=(k, 8), strides=(obj_size, 1), writeable=False).copy()
        remote = (channel_flags & 0x80) != 0
        length = np.where(remote, 0, np.minimum(dlc, 8)).astype(np.uint8)  # python-can: no data
        if (length < 8).any():
            payload = np.where(np.arange(8) < length[:, None], payload, np.uint8(0))
        exact = ticks < (1 << 53)
        scale = np.where(flags == 1, 1e5, 1e9)
        timestamp = ticks.astype(np.float64) / scale + self.start_timestamp
        if not exact.all():
            from decimal import Decimal

            for i in np.flatnonzero(~exact).tolist():
                factor = Decimal("1e-5") if flags[i] == 1 else Decimal("1e-9")
                timestamp[i] = float(Decimal(int(ticks[i])) * factor) + self.start_timestamp
        first = self.objects + 1
        self.objects += k
        chunk = FrameChunk(
            timestamp, can_id & np.uint32(ID_MASK), (can_id & np.uint32(0x80000000)) != 0,
            dlc, length.astype(np.uint8), payload, np.zeros(k, bool),
            remote, np.zeros(k, bool), first + np.arange(k, dtype=np.int64),
            "object",
        )
        if len(self._rows):
            self._pending.append(self._rows.chunk())
            self._pending_n += self._pending[-1].n
        self._pending.append(chunk)
        self._pending_n += k
        return pos + k * obj_size

    def _other(self, data: bytes, pos: int, header_size: int, version: int, obj_size: int,
               obj_type: int) -> None:
        """One object that is not in a CAN_MESSAGE run, as python-can reads it."""
        if obj_type not in (CAN_MESSAGE, CAN_MESSAGE2, CAN_ERROR_EXT, CAN_FD_MESSAGE,
                            CAN_FD_MESSAGE_64):
            return
        where = self.objects
        p = pos + 16
        try:
            if version == 1:
                flags, _, _, ticks = _OBJ_V1.unpack_from(data, p)
                p += _OBJ_V1.size
            elif version == 2:
                flags, _, _, ticks = _OBJ_V2.unpack_from(data, p)
                p += _OBJ_V2.size
            else:
                self._problem(pk.UNSUPPORTED, f"object {where}",
                              f"BLF object header version {version} is unknown; skipped")
                return
            from decimal import Decimal

            factor = Decimal("1e-5") if flags == 1 else Decimal("1e-9")
            timestamp = float(Decimal(ticks) * factor) + self.start_timestamp
            rows = self._rows
            if obj_type in (CAN_MESSAGE, CAN_MESSAGE2):
                _, cflags, dlc, can_id, can_data = _CAN_MSG.unpack_from(data, p)
                rows.add(timestamp, can_id & ID_MASK, bool(can_id & 0x80000000), dlc,
                         can_data[:dlc], False, bool(cflags & 0x80), False, where)
            elif obj_type == CAN_ERROR_EXT:
                m = _CAN_ERROR_EXT.unpack_from(data, p)
                dlc, can_id, can_data = m[5], m[7], m[9]
                rows.add(timestamp, can_id & ID_MASK, bool(can_id & 0x80000000), dlc,
                         can_data[:dlc], True, False, False, where)
            elif obj_type == CAN_FD_MESSAGE:
                _, cflags, dlc, can_id, _, _, fd_flags, valid, can_data = _CAN_FD_MSG.unpack_from(data, p)
                rows.add(timestamp, can_id & ID_MASK, bool(can_id & 0x80000000), _DLC2LEN[dlc & 15],
                         can_data[:valid], False, bool(cflags & 0x80), bool(fd_flags & 1), where)
            else:
                m = _CAN_FD_MSG_64.unpack_from(data, p)
                dlc, valid, can_id, fd_flags, ext_off = m[1], m[2], m[4], m[6], m[13]
                field = min(valid, (ext_off or obj_size) - header_size - _CAN_FD_MSG_64.size)
                start = p + _CAN_FD_MSG_64.size
                msg_data = data[start:start + field].ljust(valid, b"\0")
                rows.add(timestamp, can_id & ID_MASK, bool(can_id & 0x80000000), _DLC2LEN[dlc & 15],
                         msg_data, False, bool(fd_flags & 0x10), bool(fd_flags & 0x1000), where)
        except struct.error:
            self._problem(pk.TRUNCATED, f"object {where}", "BLF object shorter than its type needs")


class _Prepend:
    """A binary stream with some bytes put back in front."""

    def __init__(self, head: bytes, stream: BinaryIO) -> None:
        self.head = head
        self.stream = stream

    def read(self, size: int = -1) -> bytes:
        if not self.head:
            return self.stream.read(size)
        if size < 0:
            out, self.head = self.head + self.stream.read(), b""
            return out
        out, self.head = self.head[:size], self.head[size:]
        if len(out) < size:
            out += self.stream.read(size - len(out))
        return out


# --- python-can fallback ---------------------------------------------------


class _TrackedLines:
    """A text file for python-can's readers that knows the current line number."""

    def __init__(self, lines: Iterator[tuple[int, str]], name: str) -> None:
        self._lines = lines
        self.line = 0
        self.name = name
        self.closed = False
        self.consumed: list[str] = []
        self.keep = True

    def __iter__(self) -> _TrackedLines:
        return self

    def __next__(self) -> str:
        self.line, text = next(self._lines)
        if self.keep:
            self.consumed.append(text)
        return text

    def readline(self) -> str:
        try:
            return next(self)
        except StopIteration:
            return ""

    def close(self) -> None:
        self.closed = True


def _numbered_lines(stream: BinaryIO, name: str, problems: Problems) -> Iterator[tuple[int, str]]:
    """``(line number, text)`` of a binary stream; a line that is not UTF-8 is a problem, skipped."""
    lineno = 0
    while True:
        raw = stream.readline()
        if not raw:
            return
        lineno += 1
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError as exc:
            problems.add(pk.GARBAGE, name, f"line {lineno}",
                         f"not text (byte 0x{raw[exc.start]:02X} at column {exc.start + 1})")
            continue
        if text.endswith("\r\n"):
            text = text[:-2] + "\n"
        yield lineno, text


class PythonCanReader:
    """python-can's reader for ``fmt``, its messages as chunks.

    A text log is fed line by line, so an exception names its line; reading
    then resumes after that line (the header lines read before the first
    frame are replayed, so ASC base and time settings survive).
    """

    def __init__(self, path: Path, stream: BinaryIO, fmt: str, gz: bool, name: str,
                 problems: Problems, chunk_frames: int = DEFAULT_CHUNK_FRAMES,
                 tell: Callable[[], int] | None = None, progress: Progress | None = None) -> None:
        self.path = path
        self.stream = stream
        self.fmt = fmt
        self.gz = gz
        self.name = name
        self.problems = problems
        self.chunk_frames = chunk_frames
        self.tell = tell
        self.progress = progress

    def _reader_class(self) -> Any:
        import can.io.player

        if self.fmt == ".mf4":
            try:
                import asammdf  # noqa: F401
            except ImportError:
                raise UserError(f"{self.name}: reading .mf4 logs needs asammdf: "
                                "pip install canhil[mf4]") from None
        return can.io.player.MESSAGE_READERS[self.fmt]

    def __iter__(self) -> Iterator[FrameChunk]:
        cls = self._reader_class()
        rows = _RowBuffer("line" if self.fmt in TEXT_SUFFIXES else "object")
        if self.fmt in TEXT_SUFFIXES:
            yield from self._text(cls, rows)
        else:
            yield from self._binary(cls, rows)
        if len(rows):
            yield rows.chunk()

    def _add(self, rows: _RowBuffer, msg: Any, where: int) -> None:
        data = bytes(msg.data) if msg.data is not None else b""
        rows.add(float(msg.timestamp), int(msg.arbitration_id), bool(msg.is_extended_id),
                 int(msg.dlc), data, bool(msg.is_error_frame), bool(msg.is_remote_frame),
                 bool(msg.is_fd), where)

    def _text(self, cls: Any, rows: _RowBuffer) -> Iterator[FrameChunk]:
        lines = _numbered_lines(self.stream, self.name, self.problems)
        header: list[tuple[int, str]] = []
        replay: list[tuple[int, str]] = []
        first_frame = True
        while True:
            feed = _TrackedLines(_chain(replay, lines), self.name)
            feed.keep = first_frame
            try:
                reader = cls(feed)
                for msg in reader:
                    if first_frame:
                        first_frame = False
                        feed.keep = False
                        header = [(0, t) for t in feed.consumed[:-1]]
                    self._add(rows, msg, feed.line)
                    if len(rows) >= self.chunk_frames:
                        if self.progress is not None and self.tell is not None:
                            self.progress(self.tell())
                        yield rows.chunk()
                return
            except Exception as exc:  # python-can raises many types on bad lines
                shown = str(exc) or type(exc).__name__
                self.problems.add(pk.PARSE, self.name, f"line {feed.line}",
                                  f"python-can's {cls.__name__} cannot parse this line: {shown}")
                if first_frame:
                    header = [(0, t) for t in feed.consumed[:-1]]
                replay = list(header)
                first_frame = False

    def _binary(self, cls: Any, rows: _RowBuffer) -> Iterator[FrameChunk]:
        count = 0
        tmp: str | None = None
        try:
            source = str(self.path)
            if self.gz:
                # python-can's MF4 and SQLite readers open a path: inflate to a scratch file first
                import shutil
                import tempfile

                with tempfile.NamedTemporaryFile(suffix=self.fmt, prefix="canhil-", delete=False) as out:
                    tmp = out.name
                    shutil.copyfileobj(self.stream, out)
                source = tmp
            reader = cls(source)
            for msg in reader:
                count += 1
                self._add(rows, msg, count)
                if len(rows) >= self.chunk_frames:
                    yield rows.chunk()
            stop = getattr(reader, "stop", None)
            if callable(stop):
                stop()
        except Exception as exc:  # the whole rest of the file is lost
            shown = str(exc) or type(exc).__name__
            self.problems.add(pk.TRUNCATED if count else pk.GARBAGE, self.name, f"object {count + 1}",
                              f"python-can's {cls.__name__} stopped: {shown}")
        finally:
            if tmp is not None:
                os.unlink(tmp)


def _chain(first: list[tuple[int, str]], rest: Iterator[tuple[int, str]]) -> Iterator[tuple[int, str]]:
    # itertools.chain, not a generator: closing a dropped feed must not close ``rest``
    return itertools.chain(first, rest)


def file_size(path: str | Path) -> int:
    try:
        return os.path.getsize(path)
    except OSError:
        return 0
