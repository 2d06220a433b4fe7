"""``canhil decode``: values equal cantools' for each input format, through each output format.

The reference is python-can's reader of the same file and cantools'
``decode_message`` for every frame. CLI tests call ``canhil.cli.main(argv)``.
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any, cast

import can
import cantools
import numpy as np
import pytest
from test_tools_support import synthetic_messages, write_log

from canhil.cli import main
from dbc import DBC_PATH

INPUTS = [".log", ".blf", ".asc", ".trc", ".csv", ".log.gz"]
OUTPUTS = ["text", ".csv", ".npz", ".parquet", ".mf4"]

Frame = tuple[float, str, dict[str, Any], can.Message]


@pytest.fixture(scope="module")
def db() -> Any:
    return cantools.database.load_file(str(DBC_PATH))


def reference(path: Path, db: Any, choices: bool = False) -> list[Frame]:
    """python-can + cantools, frame by frame (frames the DBC does not know are skipped)."""
    out = []
    with can.LogReader(str(path)) as reader:
        for msg in reader:
            if msg.is_error_frame or msg.is_remote_frame:
                continue
            try:
                message = db.get_message_by_frame_id(msg.arbitration_id)
            except KeyError:
                continue
            values = db.decode_message(msg.arbitration_id, msg.data, decode_choices=choices)
            values = {k: (v if isinstance(v, (int, float)) else str(v)) for k, v in values.items()}
            out.append((msg.timestamp, message.name, values, msg))
    return out


def _number(text: str) -> int | float | str:
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text


def _same(a: Any, b: Any) -> bool:
    return type(a) is type(b) and (repr(a) == repr(b) if isinstance(a, float) else a == b)


def read_csv(path: Path) -> list[tuple[float, str, dict[str, Any]]]:
    frames: list[tuple[float, str, dict[str, Any]]] = []
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["timestamp", "message", "signal", "value"]
    for t, message, signal, value in rows[1:]:
        ts = float(t)
        if not frames or frames[-1][0] != ts or frames[-1][1] != message or signal in frames[-1][2]:
            frames.append((ts, message, {}))
        frames[-1][2][signal] = _number(value)
    return frames


def _per_message(ref: list[Frame]) -> dict[str, tuple[np.ndarray, dict[str, list[Any]]]]:
    out: dict[str, tuple[list[float], dict[str, list[Any]]]] = {}
    for t, name, values, _ in ref:
        ts, cols = out.setdefault(name, ([], {}))
        ts.append(t)
        for k, v in values.items():
            cols.setdefault(k, []).append(v)
    return {k: (np.array(v[0]), v[1]) for k, v in out.items()}


def check_columns(got: dict[str, tuple[np.ndarray, dict[str, np.ndarray]]], ref: list[Frame]) -> None:
    expected = _per_message(ref)
    assert set(got) == set(expected)
    for name, (ts, cols) in expected.items():
        got_ts, got_cols = got[name]
        np.testing.assert_array_equal(got_ts, ts)
        assert set(got_cols) == set(cols)
        for sig, values in cols.items():
            arr = got_cols[sig]
            assert [(_same(a, b)) for a, b in zip(arr.tolist(), values, strict=True)] == [True] * len(values), \
                (name, sig)


def run_decode(log: Path, output: str, tmp_path: Path, capsys: pytest.CaptureFixture[str], *extra: str
               ) -> tuple[Any, str]:
    """Decode ``log`` into ``output`` and read the result back."""
    if output == "text":
        assert main(["decode", str(log), *extra]) == 0
        return capsys.readouterr().out, ""
    out = tmp_path / f"out{output}"
    assert main(["decode", str(log), "-o", str(out), *extra]) == 0
    err = capsys.readouterr().err
    return out, err


def read_back(out: Any, output: str, db: Any) -> dict[str, tuple[np.ndarray, dict[str, np.ndarray]]]:
    if output == ".npz":
        z = np.load(out)
        result: dict[str, tuple[np.ndarray, dict[str, np.ndarray]]] = {}
        for key in z.files:
            name, sig = key.split("/")
            entry = result.setdefault(name, (np.zeros(0), {}))
            if sig == "timestamp":
                result[name] = (z[key], entry[1])
            else:
                entry[1][sig] = z[key]
        return result
    if output == ".parquet":
        import pyarrow.parquet as pq

        table = pq.read_table(out).to_pylist()
        frames: list[tuple[float, str, dict[str, Any]]] = []
        for row in table:
            if not frames or frames[-1][0] != row["timestamp"] or frames[-1][1] != row["message"] \
                    or row["signal"] in frames[-1][2]:
                frames.append((row["timestamp"], row["message"], {}))
            frames[-1][2][row["signal"]] = row["value"]
        return _columns_of(frames, db, as_float=True)
    if output == ".mf4":
        from asammdf import MDF

        result = {}
        with MDF(str(out)) as mdf:
            for i, group in enumerate(mdf.groups):
                group = cast(Any, group)
                name = group.channel_group.acq_name
                cols = {}
                ts = None
                for ch in group.channels[1:]:
                    sig = mdf.get(ch.name, group=i, raw=True)
                    cols[ch.name] = sig.samples
                    ts = sig.timestamps
                assert ts is not None
                result[name] = (ts, cols)
        return result
    raise AssertionError(output)


def _columns_of(frames: list[tuple[float, str, dict[str, Any]]], db: Any, as_float: bool = False
                ) -> dict[str, tuple[np.ndarray, dict[str, np.ndarray]]]:
    out: dict[str, tuple[list[float], dict[str, list[Any]]]] = {}
    for t, name, values in frames:
        ts, cols = out.setdefault(name, ([], {}))
        ts.append(t)
        for k, v in values.items():
            cols.setdefault(k, []).append(v)
    return {k: (np.array(v[0]), {s: np.array(x, dtype=object) for s, x in v[1].items()})
            for k, v in out.items()}


def text_lines(ref: list[Frame], db: Any) -> list[str]:
    lines = []
    for t, name, values, msg in ref:
        message = db.get_message_by_name(name)
        parts = []
        for sig in message.signals:
            v = values[sig.name]
            unit = f" {sig.unit}" if sig.unit and not isinstance(v, str) else ""
            parts.append(f"{sig.name}: {v}{unit}")
        ident = f"{msg.arbitration_id:03X}"
        lines.append(f"({t:.6f}) {ident}#{bytes(msg.data).hex().upper()} :: {name}({', '.join(parts)})")
    return lines


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    base = tmp_path_factory.mktemp("logs")
    messages = synthetic_messages(360, seed=21, extras=True)
    return {suffix: write_log(base / f"net{suffix}", messages) for suffix in INPUTS}


@pytest.mark.parametrize("output", OUTPUTS)
@pytest.mark.parametrize("suffix", INPUTS)
def test_round_trip_equals_cantools(suffix: str, output: str, logs: dict[str, Path], db: Any,
                                    tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    if output == ".parquet":
        pytest.importorskip("pyarrow")
    if output == ".mf4":
        pytest.importorskip("asammdf")
    log = logs[suffix]
    ref = reference(log, db)
    out, err = run_decode(log, output, tmp_path, capsys)
    if output == "text":
        assert out.splitlines() == text_lines(ref, db)
        return
    assert f"decoded {len(ref)} of " in err
    if output == ".csv":
        got = read_csv(out)
        assert [(t, n) for t, n, _ in got] == [(t, n) for t, n, _, _ in ref]
        for (_, _, values), (_, _, expected, _) in zip(got, ref, strict=True):
            assert all(_same(values[k], v) for k, v in expected.items()), (values, expected)
        return
    got_cols = read_back(out, output, db)
    if output == ".parquet":  # the long-form value column is float64
        ref = [(t, n, {k: float(v) for k, v in vals.items()}, m) for t, n, vals, m in ref]
        got_cols = {k: (ts, {s: np.array([float(x) for x in a]) for s, a in cols.items()})
                    for k, (ts, cols) in got_cols.items()}
    check_columns(got_cols, ref)


def test_choices_in_text_and_csv(logs: dict[str, Path], db: Any, tmp_path: Path,
                                 capsys: pytest.CaptureFixture[str]) -> None:
    ref = reference(logs[".blf"], db, choices=True)
    out, _ = run_decode(logs[".blf"], "text", tmp_path, capsys, "--choices")
    assert out.splitlines() == text_lines(ref, db)
    assert "Valve: " in out and any(label in out for label in ("HOLD", "VACUUM", "VENT", "RESERVED"))
    path, _ = run_decode(logs[".blf"], ".csv", tmp_path, capsys, "--choices")
    got = read_csv(path)
    for (_, _, values), (_, _, expected, _) in zip(got, ref, strict=True):
        assert all(_same(values[k], v) for k, v in expected.items())


def test_message_and_signal_filters(logs: dict[str, Path], tmp_path: Path,
                                    capsys: pytest.CaptureFixture[str]) -> None:
    path, _ = run_decode(logs[".log"], ".npz", tmp_path, capsys, "--messages", "ETC_*,Wheel_Speeds",
                         "--signals", "*Speed,ETC_Cmd.MotorVoltage", "--signals", "Throttle*")
    keys = set(np.load(path).files)
    assert keys == {"ETC_Cmd/timestamp", "ETC_Cmd/MotorVoltage", "ETC_Sensor/timestamp",
                    "ETC_Sensor/ThrottlePosition", "ETC_Sensor/ThrottleSensor2",
                    "Wheel_Speeds/timestamp", "Wheel_Speeds/DrivenWheelSpeed",
                    "Wheel_Speeds/UndrivenWheelSpeed"}


def test_filter_matching_nothing_is_a_user_error(logs: dict[str, Path], capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["decode", str(logs[".log"]), "--messages", "Nope*"]) == 2
    assert "error: no message or signal of the DBC matches" in capsys.readouterr().err


def test_unknown_output_suffix(logs: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["decode", str(logs[".log"]), "-o", str(tmp_path / "x.xlsx")]) == 2
    assert "unknown output format '.xlsx'" in capsys.readouterr().err


def test_missing_extra_names_the_package(logs: dict[str, Path], tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    import builtins

    real_import = builtins.__import__

    def no_optional(name: str, *args: Any, **kwargs: Any) -> Any:
        if name.split(".")[0] in ("pyarrow", "asammdf"):
            raise ImportError(f"No module named {name!r}")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_optional)
    assert main(["decode", str(logs[".log"]), "-o", str(tmp_path / "x.parquet")]) == 2
    assert "error: writing .parquet needs pyarrow: pip install canhil[parquet]" in capsys.readouterr().err
    assert main(["decode", str(logs[".log"]), "-o", str(tmp_path / "x.mf4")]) == 2
    assert "error: writing .mf4 needs asammdf: pip install canhil[mf4]" in capsys.readouterr().err


def test_npz_spills_to_disk_and_streams_back(logs: dict[str, Path], db: Any, tmp_path: Path) -> None:
    """A tiny spool limit forces every column through temporary files; values stay identical."""
    from tools.decode import NpzSink, decode_log
    from tools.problems import Problems

    out = tmp_path / "spilled.npz"
    sink = NpzSink(out, spool_limit=1)
    decode_log(logs[".blf"], db, sink, Problems(), chunk_frames=50)
    check_columns(read_back(out, ".npz", db), reference(logs[".blf"], db))


def test_multiplexed_npz_has_nan_where_absent(tmp_path: Path) -> None:
    data = Path(__file__).parent / "data" / "bad_input"
    log = tmp_path / "mux.log"
    log.write_text("(1.000000) can0 064#0010000000000000\n(1.001000) can0 064#0120000000000000\n")
    out = tmp_path / "mux.npz"
    assert main(["decode", str(log), "--dbc", str(data / "mux.dbc"), "-o", str(out)]) == 0
    z = np.load(out)
    np.testing.assert_array_equal(z["Mux/Sel"], [0, 1])
    assert z["Mux/A"][0] == 0x0010 * 0.5 + 1 and np.isnan(z["Mux/A"][1])
    assert np.isnan(z["Mux/B"][0]) and z["Mux/B"][1] == 0x20
