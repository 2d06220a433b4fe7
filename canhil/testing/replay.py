"""Replay: the tester-side frames of a recorded log, sent again with fresh counters and CRCs.

A recorded log (any format the log tools read: BLF, ASC, candump, TRC, CSV, ...)
is read frame by frame; the frames of the replayed messages (by default every
periodic message the DBC says the ``TESTER`` sends) are decoded with the DBC,
their signals overridden where asked, and kept with their times from the first
replayed frame. The bench's tester sends them again at those times
(:class:`canhil.testing.plan.BenchTester`): each through the DBC encoder, so the
alive counter and the CRC are the sender's own, fresh, whatever the recording
held. ``remap`` maps a recorded identifier onto a DBC message (a log of a
network where the message had another id).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from canhil.codec import Network
from canhil.errors import UserError

Override = float | Callable[[float], float]
"""A replaced signal value: a constant or a function of the time since the replay started (s)."""


@dataclass(frozen=True)
class ReplayFrame:
    """One frame to send: ``offset_ns`` after the replay starts, ``message`` with ``values``."""

    offset_ns: int
    message: str
    values: dict[str, float]


@dataclass(frozen=True)
class Replay:
    """The frames of one replay, and where they came from."""

    source: str
    frames: tuple[ReplayFrame, ...]
    overrides: Mapping[tuple[str, str], Override]
    messages: tuple[str, ...]

    @property
    def duration_s(self) -> float:
        """Time from the first frame to the last."""
        return self.frames[-1].offset_ns * 1e-9 if self.frames else 0.0


def parse_id(text: str, network: Network, what: str) -> int:
    """A frame id given as a number (``0x201``, ``513``) or a DBC message name."""
    text = text.strip()
    try:
        return int(text, 0)
    except ValueError:
        pass
    if text in network.messages:
        return network[text].frame_id
    raise UserError(f"{what} {text!r}: neither a frame id (0x201, 513) nor a DBC message")


def parse_remap(items: Sequence[str], network: Network) -> dict[int, str]:
    """``--remap FROM=TO`` items (ids or message names): recorded id -> DBC message."""
    out: dict[int, str] = {}
    for item in items:
        src, eq, dst = item.partition("=")
        if not eq:
            raise UserError(f"--remap {item!r}: expected FROM=TO (e.g. 0x201=Driver_Cmd)")
        frame_id = parse_id(src, network, "--remap source")
        codec = network.lookup(parse_id(dst, network, "--remap target"))
        if codec is None:
            raise UserError(f"--remap {item!r}: {dst.strip()!r} is no message of the DBC")
        out[frame_id] = codec.name
    return out


def parse_overrides(items: Sequence[str], network: Network) -> dict[str, float]:
    """``--override Message.Signal=VALUE`` items, checked against the DBC."""
    from canhil.testing.profiles import split_signal

    out: dict[str, float] = {}
    for item in items:
        name, eq, value = item.partition("=")
        if not eq:
            raise UserError(f"--override {item!r}: expected Message.Signal=VALUE")
        split_signal(name.strip(), network)
        try:
            out[name.strip()] = float(value)
        except ValueError:
            raise UserError(f"--override {item!r}: {value!r} is not a number") from None
    return out


def default_messages(network: Network) -> tuple[str, ...]:
    """The periodic messages the DBC's ``TESTER`` sends (the stimulus, not diagnostics)."""
    return tuple(c.name for c in network.sent_by("TESTER") if c.cycle_time_ns)


def load_replay(path: str | Path, network: Network, *, messages: Sequence[str] | None = None,
                overrides: Mapping[str, Override] | None = None,
                remap: Mapping[int, str] | None = None) -> Replay:
    """Read ``path`` and keep the frames of ``messages`` (default :func:`default_messages`).

    Raises :class:`~canhil.errors.UserError` naming the file for a file that cannot be read, a
    message or signal the DBC lacks, a frame that does not decode, or a log without any frame to replay.
    """
    from canhil.testing.profiles import split_signal
    from tools.problems import Problems
    from tools.readers import read_all

    path = Path(path)
    chosen = tuple(messages) if messages else default_messages(network)
    for message_name in chosen:
        if message_name not in network.messages:
            raise UserError(f"replay {path}: no message {message_name!r} in the DBC")
    over: dict[tuple[str, str], Override] = {}
    for key, value in (overrides or {}).items():
        message, signal = split_signal(key, network)
        if message not in chosen:
            raise UserError(f"replay {path}: override {key}: {message} is not replayed (replayed: {', '.join(chosen)})")
        over[(message, signal)] = value
    remap = dict(remap or {})
    chunk = read_all(path, Problems(max_shown=0))
    frames: list[ReplayFrame] = []
    t_first: float | None = None
    ids = chunk.arbitration_id.tolist()
    ext = chunk.is_extended.tolist()
    bad = (chunk.is_error | chunk.is_remote).tolist()
    for i in range(chunk.n):
        if bad[i]:
            continue
        target = remap.get(ids[i])
        codec = network[target] if target is not None else network.lookup(ids[i], ext[i])
        if codec is None or codec.name not in chosen:
            continue
        t = float(chunk.timestamp[i])
        payload = chunk.payload(i)
        try:
            values = codec.decode(payload)
        except Exception as exc:  # cantools and the fast path raise several kinds
            raise UserError(f"{path}: frame {i + 1} (id 0x{ids[i]:X}, {codec.name}, t={t:.6f} s, "
                            f"data {payload.hex()}) does not decode: {exc}") from None
        if t_first is None:
            t_first = t
        frames.append(ReplayFrame(round((t - t_first) * 1e9), codec.name,
                                  {k: float(v) for k, v in values.items()}))
    if not frames:
        raise UserError(f"{path}: no frame of {', '.join(chosen)} to replay"
                        + (f" (remapped ids: {', '.join(f'0x{k:X}' for k in remap)})" if remap else ""))
    seen = {f.message for f in frames}
    return Replay(str(path), tuple(frames), over, tuple(m for m in chosen if m in seen))
