"""Benchmark of the log tools on a generated 1,000,000-frame log of the canhil network.

Usage::

    .venv/bin/python bench/bench_decode.py [--frames 1000000] [--baseline-frames 100000]
                                           [--repeat 3] [--workdir /tmp/canhil-bench] [--full-baseline]

What it does:

1. Generates the log once (kept in ``--workdir``): the twelve canhil
   messages on their DBC schedule (two at 1 ms, ten at 10 ms, sent back to
   back within each millisecond at the wire time of a frame), every frame
   encoded with :class:`canhil.codec.MessageCodec` (smooth values, real
   counters and CRCs) and written with python-can's writers as candump
   ``.log`` and ``.blf``.
2. End-to-end decode, file to columns on disk (``.npz``), with
   ``tools.decode`` (the vectorized path): frames/s.
3. The baseline in the same run: python-can's reader (``can.LogReader``) and
   cantools' ``decode_message`` for every frame, the values collected in lists
   and saved with ``numpy.savez``. Its rate is the best of ``--repeat`` runs on
   the first ``--baseline-frames`` frames, extrapolated (the fast path's is the
   best of as many runs on all frames); its values are compared with the fast
   path's, array by array, dtype included, and must be identical
   (``--full-baseline``: one more baseline run over all frames to compare them
   all).
4. Peak memory of the fast decode, in a child process: the RSS high-water
   mark (``VmHWM``, reset before the decode) above the RSS after imports,
   against the size of the decoded output (the bytes of the arrays in the
   ``.npz``).
5. ``canhil stats`` throughput (``tools.stats.LogStats`` over the file).

It prints a markdown table for ``BENCHMARKS.md``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import time
from itertools import islice
from pathlib import Path
from typing import Any, cast

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from canhil.buslog import VIRTUAL_EPOCH  # noqa: E402
from canhil.codec import Network  # noqa: E402
from canhil.frames import frame_length_fast  # noqa: E402


def generate(paths: list[Path], n_frames: int, bitrate: int = 500_000) -> None:
    """Write ``n_frames`` of the canhil network to every path (format by suffix)."""
    import can

    from canhil.buslog import open_writer

    net = Network()
    codecs = sorted(net.messages.values(), key=lambda c: c.frame_id)  # arbitration order
    writers = [open_writer(p) for p in paths]
    counters = {c.name: 0 for c in codecs}
    bit_s = 1.0 / bitrate
    written = 0
    ms = 0
    while written < n_frames:
        t = ms * 1e-3
        t_slot = t
        for codec in codecs:
            cycle_ms = (codec.cycle_time_ns or 10_000_000) // 1_000_000
            if ms % cycle_ms:
                continue
            values = {}
            for k, f in enumerate(codec.signal_fields):
                lo = f.minimum if f.minimum is not None else 0.0
                hi = f.maximum if f.maximum is not None else 1.0
                values[f.name] = lo + (hi - lo) * 0.5 * (1.0 + math.sin(0.9 * t + 0.7 * k))
            data = codec.encode(values, counters[codec.name], clamp=True)
            counters[codec.name] = (counters[codec.name] + 1) % 16
            bits = frame_length_fast(codec.frame_id, data)
            t_slot += bits * bit_s
            msg = can.Message(timestamp=VIRTUAL_EPOCH + round(t_slot, 6), arbitration_id=codec.frame_id,
                              is_extended_id=False, data=data, dlc=len(data), channel=0)
            for w in writers:
                w.on_message_received(msg)
            written += 1
            if written >= n_frames:
                break
        ms += 1
    for w in writers:
        w.stop()


def fast_decode(log: Path, out: Path) -> tuple[float, int, int]:
    """(seconds, frames, decoded) of ``tools.decode`` from ``log`` to ``out`` (.npz)."""
    from tools.decode import NpzSink, decode_log, load_dbc
    from tools.problems import Problems

    db = load_dbc(None)
    problems = Problems()
    t0 = time.perf_counter()
    result = decode_log(log, db, NpzSink(out), problems, progress=False)
    dt = time.perf_counter() - t0
    if problems.total:
        raise SystemExit(f"unexpected problems decoding {log}: {problems.summary_lines()}")
    return dt, result.frames, result.decoded


def baseline_decode(log: Path, out: Path, limit: int | None) -> tuple[float, int, dict[str, np.ndarray]]:
    """python-can's reader + cantools ``decode_message`` per frame, saved with ``numpy.savez``."""
    import can
    import cantools

    from dbc import DBC_PATH

    db = cantools.database.load_file(str(DBC_PATH))
    assert isinstance(db, cantools.database.can.Database)
    t0 = time.perf_counter()
    columns: dict[str, list] = {}
    names = {m.frame_id: m.name for m in db.messages}
    count = 0
    reader = can.LogReader(str(log))
    for msg in islice(reader, limit):
        name = names[msg.arbitration_id]
        decoded = db.decode_message(msg.arbitration_id, cast(bytes, msg.data), decode_choices=False)
        assert isinstance(decoded, dict)
        columns.setdefault(f"{name}/timestamp", []).append(msg.timestamp)
        for sig, value in decoded.items():
            columns.setdefault(f"{name}/{sig}", []).append(value)
        count += 1
    arrays = {k: np.array(v) for k, v in columns.items()}
    np.savez(out, **arrays)  # type: ignore[arg-type]
    dt = time.perf_counter() - t0
    if hasattr(reader, "stop"):
        reader.stop()
    return dt, count, arrays


def compare(fast_npz: Path, baseline: dict[str, np.ndarray]) -> tuple[int, int]:
    """(values compared, mismatches) between the fast output and the baseline's first frames."""
    fast = np.load(fast_npz)
    compared = 0
    mismatches = 0
    for key, ref in baseline.items():
        got = fast[key][: ref.shape[0]]
        if got.dtype != ref.dtype or not np.array_equal(got, ref):
            mismatches += int(ref.shape[0])
            print(f"MISMATCH {key}: {got[:3]} ({got.dtype}) vs {ref[:3]} ({ref.dtype})", file=sys.stderr)
        compared += int(ref.shape[0])
    return compared, mismatches


_MEMORY_CHILD = r"""
import json, sys
sys.path.insert(0, {root!r})
from tools.decode import NpzSink, decode_log, load_dbc
from tools.problems import Problems
db = load_dbc(None)
def status(key):
    with open('/proc/self/status') as f:
        for line in f:
            if line.startswith(key + ':'):
                return int(line.split()[1]) * 1024
try:  # reset the high-water mark of this process's RSS (Linux >= 4.0)
    with open('/proc/self/clear_refs', 'w') as f:
        f.write('5')
except OSError:
    pass
before = status('VmRSS')
decode_log({log!r}, db, NpzSink({out!r}), Problems(), progress=False)
print(json.dumps({{"before": before, "peak": status('VmHWM')}}))
"""


def memory(log: Path, out: Path) -> dict[str, int]:
    code = _MEMORY_CHILD.format(root=str(ROOT), log=str(log), out=str(out))
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return json.loads(res.stdout.strip().splitlines()[-1])


def output_bytes(npz: Path) -> int:
    with np.load(npz) as z:
        return sum(z[k].nbytes for k in z.files)


def stats_rate(log: Path) -> tuple[float, int]:
    from tools.decode import load_dbc
    from tools.problems import Problems
    from tools.readers import read_log
    from tools.stats import LogStats

    db = load_dbc(None)
    t0 = time.perf_counter()
    st = LogStats(db)
    for chunk in read_log(log, Problems()):
        st.add(chunk)
    res = st.result()
    return time.perf_counter() - t0, res["frames"]


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, numpy {np.__version__}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--frames", type=int, default=1_000_000)
    parser.add_argument("--baseline-frames", type=int, default=100_000)
    parser.add_argument("--full-baseline", action="store_true",
                        help="also run the baseline on every frame and compare all values")
    parser.add_argument("--workdir", type=Path, default=Path("/tmp/canhil-bench"))
    parser.add_argument("--regenerate", action="store_true")
    parser.add_argument("--repeat", type=int, default=3,
                        help="runs of each measurement (the best is reported, for both sides)")
    args = parser.parse_args(argv)
    work: Path = args.workdir
    work.mkdir(parents=True, exist_ok=True)
    logs = [work / f"canhil_{args.frames}.log", work / f"canhil_{args.frames}.blf"]
    if args.regenerate or not all(p.exists() for p in logs):
        t0 = time.perf_counter()
        generate(logs, args.frames)
        print(f"generated {args.frames} frames in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    subset = min(args.baseline_frames, args.frames)
    rows: list[dict[str, Any]] = []
    for log in logs:
        fmt = "candump .log" if log.suffix == ".log" else "BLF"
        out = work / (log.stem + log.suffix.replace(".", "_") + ".npz")
        best = math.inf
        frames = 0
        for _ in range(max(1, args.repeat)):
            dt, frames, decoded = fast_decode(log, out)
            best = min(best, dt)
        assert decoded == frames == args.frames, (decoded, frames)
        base_out = work / (log.stem + log.suffix.replace(".", "_") + "_baseline.npz")
        base_rate = 0.0
        bcount = 0
        barrays: dict[str, np.ndarray] = {}
        for _ in range(max(1, args.repeat)):
            bdt, bcount, barrays = baseline_decode(log, base_out, subset)
            base_rate = max(base_rate, bcount / bdt)
        if args.full_baseline:  # every frame, for the comparison (and its rate, if better)
            bdt, bcount, barrays = baseline_decode(log, base_out, None)
            base_rate = max(base_rate, bcount / bdt)
        compared, mismatches = compare(out, barrays)
        mem = memory(log, out)
        size = output_bytes(out)
        sdt, sframes = min(stats_rate(log) for _ in range(max(1, args.repeat)))
        fast_rate = frames / best
        peak_delta = mem["peak"] - mem["before"]
        rows.append({
            "format": fmt, "file_mb": log.stat().st_size / 1e6, "fast_s": best, "fast_rate": fast_rate,
            "base_rate": base_rate, "base_frames": bcount, "speedup": fast_rate / base_rate,
            "compared": compared, "mismatches": mismatches, "out_mb": size / 1e6,
            "peak_mb": peak_delta / 1e6, "peak_ratio": peak_delta / size, "stats_rate": sframes / sdt,
        })
        print(json.dumps(rows[-1]), file=sys.stderr)
    print()
    print(f"Machine: {machine()}  ")
    print(f"Command: `.venv/bin/python bench/bench_decode.py --frames {args.frames} "
          f"--baseline-frames {args.baseline_frames} --repeat {args.repeat}"
          f"{' --full-baseline' if args.full_baseline else ''}`  ")
    print(f"Log: {args.frames:,} frames of the canhil network (12 messages, DBC schedule), "
          "encoded with canhil.codec, written with python-can's writers.  ")
    base_note = (f"rate: best of {args.repeat} runs on the first {subset:,} frames, extrapolated"
                 + ("; values compared on all frames" if args.full_baseline else
                    f"; values compared on those {subset:,} frames"))
    print(f"Baseline: python-can `LogReader` + cantools `decode_message` per frame, lists → "
          f"`numpy.savez` ({base_note}).")
    print()
    print("| format | file | canhil decode → .npz | baseline | speed-up (target ≥ 20×) | values identical "
          "| peak memory above imports / decoded output (target ≤ 3×) | canhil stats (target ≥ 1 M/s) |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        same = "yes" if r["mismatches"] == 0 else f"NO ({r['mismatches']} differ)"
        print(f"| {r['format']} | {r['file_mb']:.0f} MB | {r['fast_rate'] / 1e6:.2f} M frames/s "
              f"({r['fast_s']:.2f} s) | {r['base_rate'] / 1e3:.1f} k frames/s | {r['speedup']:.0f}× | "
              f"{same} ({r['compared']:,} values) | {r['peak_mb']:.0f} MB / {r['out_mb']:.0f} MB = "
              f"{r['peak_ratio']:.2f}× | {r['stats_rate'] / 1e6:.2f} M frames/s |")
    ok = all(r["speedup"] >= 20 and r["mismatches"] == 0 and r["peak_ratio"] <= 3 and
             r["stats_rate"] >= 1e6 for r in rows)
    print()
    print("all targets met" if ok else "TARGETS MISSED")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
