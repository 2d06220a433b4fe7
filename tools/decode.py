"""Decode a CAN log with a DBC into text, CSV, NPZ, Parquet or MF4.

The pipeline streams: a reader (:mod:`tools.readers`) yields chunks of
frames, the vectorized decoder (:mod:`tools.vdecode`) turns each chunk into
one block of columns per message, and a *sink* chosen by the output suffix
writes the blocks:

* no output file: a line per frame on stdout, ``(time) ID#DATA ::
  Message(Signal: value unit, ...)`` as ``cantools decode --single-line``;
* ``.csv``: long form ``timestamp,message,signal,value``, rows in log order;
* ``.npz``: arrays ``"<Message>/timestamp"`` and ``"<Message>/<Signal>"``;
  the columns are spooled to a temporary directory as they come, so memory
  stays bounded by the chunk size, not by the log;
* ``.parquet`` (extra ``parquet``): the long form as a table, written a row
  group per chunk;
* ``.mf4`` (extra ``mf4``): one channel group per message, with units and
  value tables, for measurement tools.

Signals a frame does not carry (multiplexed) are left out of text, CSV and
Parquet and are NaN in NPZ and MF4 (whose multiplexed columns are float64).
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
import zipfile
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from canhil.errors import DbcError, UserError
from tools import problems as pk
from tools.problems import Problems
from tools.readers import DEFAULT_CHUNK_FRAMES, FrameChunk, file_size, read_log
from tools.vdecode import Column, DecodedBlock, Decoder, MessagePlan, SignalPlan, value_list

OUTPUT_SUFFIXES = ("", ".csv", ".npz", ".parquet", ".mf4")


# --- DBC -------------------------------------------------------------------


def load_dbc(path: str | Path | None, problems: Problems | None = None) -> Any:
    """The cantools database of ``path`` (default: the project's ``dbc/canhil.dbc``).

    A DBC that loads only without cantools' strict checks (overlapping
    signals, signals beyond the message) is loaded so and the reason recorded
    as a problem.

    Raises
    ------
    DbcError
        Missing, unreadable or malformed.
    """
    import cantools

    if path is None:
        from dbc import DBC_PATH

        path = DBC_PATH
    path = Path(path)
    if not path.exists():
        raise DbcError(f"{path}: no such DBC file")
    if path.is_dir():
        raise DbcError(f"{path}: is a directory, not a DBC file")
    try:
        db = cantools.database.load_file(str(path), strict=True)
    except OSError as exc:
        raise DbcError(f"{path}: cannot read DBC: {exc.strerror or exc}") from None
    except Exception as strict_exc:  # cantools raises several types for a bad file
        try:
            db = cantools.database.load_file(str(path), strict=False)
        except Exception:
            first = str(strict_exc).strip().splitlines()
            raise DbcError(f"{path}: malformed DBC: {first[0] if first else type(strict_exc).__name__}"
                           ) from None
        if problems is not None:
            problems.add("DBC check", str(path), "", f"loaded without strict checks: {strict_exc}")
    if not isinstance(db, cantools.database.can.Database):
        raise DbcError(f"{path}: not a CAN database")
    if not db.messages:
        raise DbcError(f"{path}: the DBC defines no messages")
    return db


# --- progress --------------------------------------------------------------


@contextmanager
def progress_bar(path: str | Path, enabled: bool | None = None) -> Iterator[Callable[[int], None] | None]:
    """A tqdm bar over the file's bytes on stderr, when stderr is a terminal."""
    if enabled is None:
        enabled = sys.stderr.isatty()
    total = file_size(path)
    if not enabled or total < (1 << 22):
        yield None
        return
    from tqdm import tqdm

    bar = tqdm(total=total, unit="B", unit_scale=True, desc=Path(path).name, file=sys.stderr,
               leave=False)

    def update(done: int) -> None:
        bar.update(max(0, done - bar.n))

    try:
        yield update
    finally:
        bar.close()


# --- sinks -----------------------------------------------------------------


def storage_dtype(plan: MessagePlan, sp: SignalPlan) -> np.dtype:
    """The array dtype a signal is stored with in NPZ / MF4 columns."""
    if sp.name in plan.multiplexed_names:
        return np.dtype(np.float64)
    if sp.is_float or sp.conversion == "linear":
        return np.dtype(np.float64)
    lo, hi = sp.raw_range()
    scale, offset = (1, 0) if sp.conversion == "identity" else (sp.scale, sp.offset)
    vals = (lo * scale + offset, hi * scale + offset)
    if min(vals) >= -(1 << 63) and max(vals) < (1 << 63):
        return np.dtype(np.int64)
    if min(vals) >= 0 and max(vals) < (1 << 64):
        return np.dtype(np.uint64)
    return np.dtype(np.float64)


def stored_values(plan: MessagePlan, col: Column) -> np.ndarray:
    """A column as stored in NPZ / MF4 (NaN where a multiplexed signal is absent)."""
    dtype = storage_dtype(plan, col.signal)
    values = col.values
    if values.dtype == object:
        values = np.array([float(v) for v in values.tolist()], np.float64)
    values = values.astype(dtype, copy=False)
    if col.present is not None:
        values = np.where(col.present, values, np.nan)
    return values


class Sink:
    """Where decoded blocks go."""

    def write(self, blocks: list[DecodedBlock], chunk: FrameChunk) -> None:
        raise NotImplementedError

    def close(self) -> None:
        """Finish the output."""

    def abort(self) -> None:
        """Give up (an error): remove what is half written."""


def _fmt_value(value: Any) -> str:
    return repr(value) if isinstance(value, float) else str(value)


def _chunk_order(per_block: list[list[tuple[np.ndarray, list[str]]]]) -> list[str]:
    """The lines of all blocks in log order (by row in the chunk, then by signal)."""
    keys = []
    texts: list[str] = []
    for cols in per_block:
        for j, (rows, lines) in enumerate(cols):
            keys.append(rows.astype(np.int64) * 4096 + j)
            texts.extend(lines)
    if not keys:
        return []
    order = np.argsort(np.concatenate(keys), kind="stable")
    return [texts[i] for i in order.tolist()]


class TextSink(Sink):
    """A readable line per frame (``cantools decode --single-line`` style)."""

    def __init__(self, stream: TextIO, choices: bool) -> None:
        self.stream = stream
        self.choices = choices

    def write(self, blocks: list[DecodedBlock], chunk: FrameChunk) -> None:
        per_block = []
        for blk in blocks:
            cols = list(blk.columns.values())
            values = [value_list(c, self.choices) for c in cols]
            units = [(" " + c.signal.unit) if c.signal.unit else "" for c in cols]
            names = [c.signal.name for c in cols]
            ident = (f"{blk.plan.frame_id:08X}" if blk.plan.is_extended else f"{blk.plan.frame_id:03X}")
            lines = []
            ts = blk.timestamp.tolist()
            data = chunk.data[blk.rows, : blk.plan.length]
            lengths = chunk.length[blk.rows].tolist()
            for i, t in enumerate(ts):
                parts = []
                for name, vals, unit in zip(names, values, units, strict=True):
                    v = vals[i]
                    if v is None:
                        continue
                    parts.append(f"{name}: {v}" + ("" if isinstance(v, str) else unit))
                hexdata = data[i, : min(lengths[i], blk.plan.length)].tobytes().hex().upper()
                lines.append(f"({t:.6f}) {ident}#{hexdata} :: {blk.plan.name}({', '.join(parts)})\n")
            per_block.append([(blk.rows, lines)])
        self.stream.write("".join(_chunk_order(per_block)))

    def close(self) -> None:
        self.stream.flush()


class CsvSink(Sink):
    """Long form ``timestamp,message,signal,value`` (exact: Python's shortest float repr)."""

    def __init__(self, path: Path, choices: bool) -> None:
        self.path = path
        self.choices = choices
        try:
            self.file = open(path, "w", encoding="utf-8", newline="")  # noqa: SIM115
        except OSError as exc:
            raise UserError(f"{path}: cannot write: {exc.strerror or exc}") from None
        self.file.write("timestamp,message,signal,value\n")

    def write(self, blocks: list[DecodedBlock], chunk: FrameChunk) -> None:
        per_block = []
        for blk in blocks:
            ts = [repr(t) for t in blk.timestamp.tolist()]
            cols = []
            for name, col in blk.columns.items():
                prefix = f",{blk.plan.name},{name},"
                vals = value_list(col, self.choices)
                rows = blk.rows
                if col.present is not None:
                    rows = rows[col.present]
                lines = [t + prefix + _csv_field(v) + "\n"
                         for t, v in zip(ts, vals, strict=True) if v is not None]
                cols.append((rows, lines))
            per_block.append(cols)
        self.file.write("".join(_chunk_order(per_block)))

    def close(self) -> None:
        self.file.close()

    def abort(self) -> None:
        self.file.close()


def _csv_field(value: Any) -> str:
    text = _fmt_value(value)
    if isinstance(value, str) and any(c in text for c in ',"\n\r'):
        text = '"' + text.replace('"', '""') + '"'
    return text


class ColumnSpool:
    """Columns appended chunk by chunk, kept in memory up to a limit, else in temporary files."""

    def __init__(self, limit_bytes: int = 64 << 20, directory: str | None = None) -> None:
        self.limit = limit_bytes
        self.directory = directory
        self._tmp: str | None = None
        self.memory: dict[str, list[np.ndarray]] = {}
        self.dtypes: dict[str, np.dtype] = {}
        self.counts: dict[str, int] = {}
        self.on_disk: dict[str, str] = {}
        self.buffered = 0
        self.order: list[str] = []

    def add(self, key: str, values: np.ndarray) -> None:
        if key not in self.dtypes:
            self.dtypes[key] = values.dtype
            self.counts[key] = 0
            self.memory[key] = []
            self.order.append(key)
        values = np.ascontiguousarray(values, dtype=self.dtypes[key])
        self.memory[key].append(values)
        self.counts[key] += values.shape[0]
        self.buffered += values.nbytes
        if self.buffered > self.limit:
            self.spill()

    def spill(self) -> None:
        if self._tmp is None:
            self._tmp = tempfile.mkdtemp(prefix="canhil-decode-", dir=self.directory)
        for i, key in enumerate(self.order):
            parts = self.memory[key]
            if not parts:
                continue
            path = self.on_disk.setdefault(key, os.path.join(self._tmp, f"{i}.bin"))
            with open(path, "ab") as f:
                for part in parts:
                    f.write(part.tobytes() if not part.flags.c_contiguous else part.data.cast("B"))
            self.memory[key] = []
        self.buffered = 0

    def array(self, key: str) -> np.ndarray:
        """The whole column (read back from disk if it was spilled)."""
        parts = self.memory.get(key, [])
        if key in self.on_disk:
            disk = np.fromfile(self.on_disk[key], dtype=self.dtypes[key])
            parts = [disk, *parts]
        if not parts:
            return np.zeros(0, self.dtypes.get(key, np.float64))
        return parts[0] if len(parts) == 1 else np.concatenate(parts)

    def stream_to(self, key: str, out: Any, block: int = 16 << 20) -> None:
        """Write the column's bytes to ``out`` without holding it all in memory."""
        if key in self.on_disk:
            with open(self.on_disk[key], "rb") as f:
                while True:
                    data = f.read(block)
                    if not data:
                        break
                    out.write(data)
        for part in self.memory.get(key, []):
            out.write(part.data.cast("B"))

    def drop(self, key: str) -> None:
        self.memory.pop(key, None)
        path = self.on_disk.pop(key, None)
        if path is not None:
            os.unlink(path)

    def cleanup(self) -> None:
        self.memory.clear()
        if self._tmp is not None:
            shutil.rmtree(self._tmp, ignore_errors=True)
            self._tmp = None


class NpzSink(Sink):
    """``"<Message>/timestamp"`` and ``"<Message>/<Signal>"`` arrays in an ``.npz`` (uncompressed)."""

    def __init__(self, path: Path, spool_limit: int = 64 << 20) -> None:
        self.path = path
        self._check_writable(path)
        self.spool = ColumnSpool(spool_limit, directory=None)
        self.plans: dict[str, MessagePlan] = {}

    @staticmethod
    def _check_writable(path: Path) -> None:
        try:
            with open(path, "ab"):
                pass
        except OSError as exc:
            raise UserError(f"{path}: cannot write: {exc.strerror or exc}") from None

    def write(self, blocks: list[DecodedBlock], chunk: FrameChunk) -> None:
        for blk in blocks:
            name = blk.plan.name
            self.plans.setdefault(name, blk.plan)
            self.spool.add(f"{name}/timestamp", blk.timestamp)
            for sig, col in blk.columns.items():
                self.spool.add(f"{name}/{sig}", stored_values(blk.plan, col))

    def close(self) -> None:
        try:
            with zipfile.ZipFile(self.path, "w", zipfile.ZIP_STORED, allowZip64=True) as zf:
                for key in self.spool.order:
                    dtype = self.spool.dtypes[key]
                    count = self.spool.counts[key]
                    with zf.open(key + ".npy", "w", force_zip64=True) as f:
                        np.lib.format.write_array_header_1_0(
                            f, {"descr": np.lib.format.dtype_to_descr(dtype), "fortran_order": False,
                                "shape": (count,)})
                        self.spool.stream_to(key, f)
                    self.spool.drop(key)
        finally:
            self.spool.cleanup()

    def abort(self) -> None:
        self.spool.cleanup()


class ParquetSink(Sink):
    """The long form as a Parquet table, a row group per chunk."""

    def __init__(self, path: Path) -> None:
        try:
            import pyarrow as pa
            import pyarrow.parquet as pq
        except ImportError:
            raise UserError("writing .parquet needs pyarrow: pip install canhil[parquet]") from None
        self.pa, self.pq = pa, pq
        self.schema = pa.schema([
            ("timestamp", pa.float64()), ("message", pa.dictionary(pa.int32(), pa.string())),
            ("signal", pa.dictionary(pa.int32(), pa.string())), ("value", pa.float64()),
        ])
        try:
            self.writer = pq.ParquetWriter(str(path), self.schema)
        except OSError as exc:
            raise UserError(f"{path}: cannot write: {exc}") from None
        self.messages: dict[str, int] = {}
        self.signals: dict[str, int] = {}

    def _code(self, table: dict[str, int], name: str) -> int:
        if name not in table:
            table[name] = len(table)
        return table[name]

    def write(self, blocks: list[DecodedBlock], chunk: FrameChunk) -> None:
        ts, msg, sig, val, key = [], [], [], [], []
        for blk in blocks:
            mcode = self._code(self.messages, blk.plan.name)
            for j, (name, col) in enumerate(blk.columns.items()):
                values = col.values
                values = (np.array([float(v) for v in values.tolist()]) if values.dtype == object
                          else values.astype(np.float64))
                t, rows = blk.timestamp, blk.rows
                if col.present is not None:
                    values, t, rows = values[col.present], t[col.present], rows[col.present]
                ts.append(t)
                val.append(values)
                msg.append(np.full(t.shape[0], mcode, np.int32))
                sig.append(np.full(t.shape[0], self._code(self.signals, name), np.int32))
                key.append(rows.astype(np.int64) * 4096 + j)
        if not ts:
            return
        order = np.argsort(np.concatenate(key), kind="stable")
        pa = self.pa
        mnames = pa.array(list(self.messages), pa.string())
        snames = pa.array(list(self.signals), pa.string())
        table = pa.Table.from_arrays([
            pa.array(np.concatenate(ts)[order]),
            pa.DictionaryArray.from_arrays(pa.array(np.concatenate(msg)[order]), mnames),
            pa.DictionaryArray.from_arrays(pa.array(np.concatenate(sig)[order]), snames),
            pa.array(np.concatenate(val)[order]),
        ], schema=self.schema)
        self.writer.write_table(table)

    def close(self) -> None:
        self.writer.close()

    def abort(self) -> None:
        self.writer.close()


class Mf4Sink(Sink):
    """One MDF 4 channel group per message (units, comments, value tables)."""

    def __init__(self, path: Path, spool_limit: int = 64 << 20) -> None:
        try:
            import asammdf  # noqa: F401
        except ImportError:
            raise UserError("writing .mf4 needs asammdf: pip install canhil[mf4]") from None
        NpzSink._check_writable(path)
        self.path = path
        self.spool = ColumnSpool(spool_limit)
        self.plans: dict[str, MessagePlan] = {}
        self.first_time: float | None = None

    def write(self, blocks: list[DecodedBlock], chunk: FrameChunk) -> None:
        for blk in blocks:
            if self.first_time is None or (blk.n and float(blk.timestamp[0]) < self.first_time):
                self.first_time = float(blk.timestamp[0]) if blk.n else self.first_time
            self.plans.setdefault(blk.plan.name, blk.plan)
            self.spool.add(f"{blk.plan.name}/timestamp", blk.timestamp)
            for sig, col in blk.columns.items():
                self.spool.add(f"{blk.plan.name}/{sig}", stored_values(blk.plan, col))

    def close(self) -> None:
        from datetime import datetime, timezone

        from asammdf import MDF, Signal

        try:
            mdf = MDF(version="4.10")
            if self.first_time is not None:
                mdf.header.start_time = datetime.fromtimestamp(self.first_time, tz=timezone.utc)
            for name, plan in self.plans.items():
                ts = self.spool.array(f"{name}/timestamp")
                signals = []
                for sp in plan.signals:
                    values = self.spool.array(f"{name}/{sp.name}")
                    conversion: dict[str, object] | None = None
                    if sp.choices and sp.conversion == "identity" and values.dtype.kind in "iu":
                        conversion = {}
                        for i, (raw, label) in enumerate(sorted(sp.choices.items())):
                            conversion[f"val_{i}"] = raw
                            conversion[f"text_{i}"] = label.encode()
                    signals.append(Signal(samples=values, timestamps=ts, name=sp.name, unit=sp.unit,
                                          comment=sp.comment or "", conversion=conversion))
                if signals:
                    mdf.append(signals, acq_name=name, comment=plan.comment or name)
            mdf.save(str(self.path), overwrite=True)
            mdf.close()
        finally:
            self.spool.cleanup()

    def abort(self) -> None:
        self.spool.cleanup()


def open_sink(output: str | Path | None, choices: bool, stream: TextIO | None = None) -> Sink:
    """The sink for an output path (by suffix; ``None`` or ``-``: text on ``stream``/stdout)."""
    if output is None or str(output) == "-":
        return TextSink(stream or sys.stdout, choices)
    path = Path(output)
    suffix = path.suffix.lower()
    if suffix == ".csv":
        return CsvSink(path, choices)
    if suffix == ".npz":
        return NpzSink(path)
    if suffix == ".parquet":
        return ParquetSink(path)
    if suffix in (".mf4", ".mdf"):
        return Mf4Sink(path)
    raise UserError(f"{path}: unknown output format {suffix or '(no suffix)'!r}; "
                    "use .csv, .npz, .parquet or .mf4, or no -o for text on stdout")


# --- the pipeline ------------------------------------------------------------


@dataclass
class DecodeResult:
    frames: int
    decoded: int
    per_message: dict[str, int]


def decode_log(
    log: str | Path, db: Any, sink: Sink, problems: Problems, *,
    messages: Sequence[str] | None = None, signals: Sequence[str] | None = None,
    choices: bool = False, chunk_frames: int = DEFAULT_CHUNK_FRAMES, progress: bool | None = None,
    fmt: str | None = None,
) -> DecodeResult:
    """Decode ``log`` with ``db`` into ``sink``; problems go to ``problems``.

    The sink is closed (or aborted on an exception) before returning.
    """
    decoder = Decoder(db, messages, signals, choices)
    if not decoder.plans:
        sink.abort()
        raise UserError("no message or signal of the DBC matches --messages/--signals")
    name = str(log)
    try:
        with progress_bar(log, progress) as update:
            for chunk in read_log(log, problems, chunk_frames=chunk_frames, progress=update,
                                  fmt=fmt):
                blocks = decoder.decode(chunk, problems, name)
                sink.write(blocks, chunk)
    except BaseException:
        sink.abort()
        raise
    counts = decoder.counts
    if counts.frames and not counts.decoded and not messages and not signals:
        # frames, but not one of them decodes: the wrong DBC (or the wrong log), not an empty result
        sink.abort()
        raise UserError(f"{name}: none of the {counts.frames} frames is a message of the DBC; "
                        "is --dbc the log's network?")
    sink.close()
    return DecodeResult(decoder.counts.frames, decoder.counts.decoded, dict(decoder.counts.per_message))


__all__ = [
    "CsvSink", "DecodeResult", "Mf4Sink", "NpzSink", "ParquetSink", "Sink", "TextSink", "decode_log",
    "load_dbc", "open_sink", "pk",
]
