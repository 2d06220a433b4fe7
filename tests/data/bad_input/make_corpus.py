"""Regenerates the bad-input corpus in this folder (deterministic): ``python tests/data/bad_input/make_corpus.py``.

Each data file comes with ``NAME.expected``: the command, the exit codes without
and with ``--strict``, what stderr must say and how many frames must still be
decoded (checked by ``tests/test_tools_badinput.py``).
"""

import gzip
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

D = Path(__file__).resolve().parent
sys.path.insert(0, str(D.parents[1]))
sys.path.insert(0, str(D.parents[2]))
from test_tools_support import synthetic_messages, write_log  # noqa: E402

TMP = Path(tempfile.mkdtemp(prefix="canhil-corpus-"))
msgs = synthetic_messages(12, seed=1)


def exp(name, **kw):
    lines = [f"# {kw.pop('doc')}"]
    for k, v in kw.items():
        for item in v if isinstance(v, list) else [v]:
            lines.append(f"{k}: {item}")
    (D / f"{name}.expected").write_text("\n".join(lines) + "\n")


# a good log (the base for DBC cases)
write_log(D / "good.log", msgs)
good_lines = (D / "good.log").read_text().splitlines(keepends=True)
exp(
    "good.log",
    doc="a clean candump log: no problem, every frame decoded",
    args="decode {file}",
    exit=0,
    strict_exit=0,
    decoded=12,
)

(D / "malformed.dbc").write_text(
    'VERSION ""\nBU_: ECU\nBO_ 128 ETC_Cmd: 8 ECU\n SG_ CRC : 0|8@1+ (1,0) [0|255 "" PLANT\n SG_ Counter 8|4@1+\n'
)
exp(
    "malformed.dbc",
    doc="a DBC with syntax errors: exit 2 with the file named",
    args="decode good.log --dbc {file}",
    exit=2,
    strict_exit=2,
    stderr="malformed.dbc: malformed DBC",
)
exp(
    "missing_dbc",
    doc="--dbc names no file: exit 2",
    args="decode good.log --dbc no_such.dbc",
    exit=2,
    strict_exit=2,
    stderr="no_such.dbc: no such DBC file",
)
exp(
    "missing_log",
    doc="the log does not exist: exit 2",
    args="decode no_such.log",
    exit=2,
    strict_exit=2,
    stderr="no_such.log: no such log file",
)

(D / "empty.log").write_bytes(b"")
exp(
    "empty.log",
    doc="a 0-byte log: no CAN frame in it, a user error (exit 2)",
    args="decode {file}",
    exit=2,
    strict_exit=2,
    stderr="empty.log: the log is empty (0 bytes): no CAN frame to read",
)
(D / "no_frames.log").write_text("\n   \n\n")
exp(
    "no_frames.log",
    doc="only blank lines: no CAN frame in it, exit 2",
    args="decode {file}",
    exit=2,
    strict_exit=2,
    stderr="no_frames.log: the log contains no CAN frames (read as .log)",
)

rng = np.random.default_rng(5)
(D / "garbage.log").write_bytes(bytes(rng.integers(0, 256, 4000, dtype=np.uint8)))
exp(
    "garbage.log",
    doc="random bytes named .log: every line a problem, no frame at all: exit 2 naming the file",
    args="decode {file}",
    exit=2,
    strict_exit=2,
    stderr=["garbage.log:line 1: not text", "more problem", "problems in all",
            "error: garbage.log: no CAN frame could be read from the log (read as .log)"],
)
# the same random bytes named .asc (python-can's reader): exit 2 as well, for every log tool
(D / "garbage.asc").write_bytes((D / "garbage.log").read_bytes())
exp(
    "garbage.asc",
    doc="random bytes named .asc: no frame at all, exit 2 naming the file (as .blf)",
    args="decode {file}",
    exit=2,
    strict_exit=2,
    stderr="error: garbage.asc: no CAN frame could be read from the log (read as .asc)",
)
exp(
    "stats_garbage_asc",
    doc="stats of random bytes named .asc: exit 2",
    args="stats garbage.asc",
    exit=2,
    strict_exit=2,
    stderr="error: garbage.asc: no CAN frame could be read from the log",
)
exp(
    "plot_garbage_asc",
    doc="plot of random bytes named .asc: exit 2",
    args="plot garbage.asc ThrottlePosition -o {tmp}/p.png",
    exit=2,
    strict_exit=2,
    stderr="error: garbage.asc: no CAN frame could be read from the log",
)
exp(
    "stats_empty",
    doc="stats of a 0-byte log: exit 2",
    args="stats empty.log",
    exit=2,
    strict_exit=2,
    stderr="error: empty.log: the log is empty (0 bytes)",
)
(D / "garbage.blf").write_bytes(bytes(rng.integers(0, 256, 300, dtype=np.uint8)))
exp(
    "garbage.blf",
    doc="random bytes named .blf: not a BLF file, exit 2",
    args="decode {file}",
    exit=2,
    strict_exit=2,
    stderr="garbage.blf: not a BLF file (no 'LOGG' signature at offset 0)",
)
(D / "not_gzip.log.gz").write_text("".join(good_lines))
exp(
    "not_gzip.log.gz",
    doc="a .gz that is not gzip: unreadable, exit 2",
    args="decode {file}",
    exit=2,
    strict_exit=2,
    stderr="not_gzip.log.gz: not a readable gzip file",
)
os.makedirs(D / "directory.log", exist_ok=True)
(D / "directory.log" / ".gitkeep").write_text("")
exp(
    "directory.log",
    doc="a directory where the log should be: exit 2",
    args="decode {file}",
    exit=2,
    strict_exit=2,
    stderr="directory.log: is a directory, not a log file",
)
(D / "unknown_format.xyz").write_text("hello\n")
exp(
    "unknown_format.xyz",
    doc="neither a known suffix nor a recognisable content: exit 2",
    args="decode {file}",
    exit=2,
    strict_exit=2,
    stderr="unknown log format '.xyz'",
)

# truncated BLF: 3 containers, cut inside the last one
big = synthetic_messages(3000, seed=2)
tmp = write_log(TMP / "full.blf", big)
raw = tmp.read_bytes()
(D / "truncated.blf").write_bytes(raw[: len(raw) - 3000])
import can  # noqa: E402

recovered_blf = sum(1 for _ in can.BLFReader(str(D / "truncated.blf")))
assert 0 < recovered_blf < len(big)
exp(
    "truncated.blf",
    doc="a BLF cut inside its last log container: every frame before the cut is decoded "
        "(as many as python-can's BLFReader recovers)",
    args="decode {file}",
    exit=0,
    strict_exit=1,
    stderr="file ends inside a log container",
    decoded=recovered_blf,
)
# garbage between BLF objects: insert 37 junk bytes after the first container
first_obj = raw.index(b"LOBJ", 144)
size = int.from_bytes(raw[first_obj + 8 : first_obj + 12], "little")
cut = first_obj + size + size % 4
(D / "garbage_inside.blf").write_bytes(raw[:cut] + b"JUNK" * 9 + b"J" + raw[cut:])
exp(
    "garbage_inside.blf",
    doc="junk bytes between two BLF containers: skipped, every frame still decoded",
    args="decode {file}",
    exit=0,
    strict_exit=1,
    stderr="no BLF object here (b'JUNK'); skipped 37 bytes of garbage",
    decoded=3000,
)
# truncated gzip
gz = gzip.compress("".join(good_lines).encode(), mtime=0)
(D / "truncated.log.gz").write_bytes(gz[: len(gz) - 40])
import zlib  # noqa: E402

inflated = zlib.decompressobj(31).decompress((D / "truncated.log.gz").read_bytes())
complete_lines = inflated.count(b"\n")
assert 0 < complete_lines < len(good_lines)
exp(
    "truncated.log.gz",
    doc="a gzip stream cut short: every complete line before the cut is decoded",
    args="decode {file}",
    exit=0,
    strict_exit=1,
    stderr=["gzip stream ends early or is damaged", "line 11: expected '(TIME) CHANNEL ID#DATA'"],
    decoded=complete_lines,
)

# bad text lines
bad = list(good_lines[:3])
bad.insert(1, "(17672256x0.000100) can0 080#00112233445566 R\n")  # line 2
bad.append("(1767225600.000900) can0 080-0011223344556677 R\n")  # line 5
bad.append("(1767225600.001000) can0 080#0011223 R\n")  # line 6
bad.append("(1767225600.001100) can0 080#00112233445566ZZ R\n")  # line 7
bad.append("this is not a candump line\n")  # line 8
bad += good_lines[3:6]
(D / "bad_lines.log").write_text("".join(bad))
exp(
    "bad_lines.log",
    doc="lines that do not parse are named with their line number; the good ones are decoded",
    args="decode {file}",
    exit=0,
    strict_exit=1,
    stderr=[
        "bad_lines.log:line 2: timestamp '(17672256x0.000100)' is not a number",
        "bad_lines.log:line 5: frame '080-0011223344556677' has no '#'",
        "bad_lines.log:line 6: data '0011223' has an odd number of hex digits",
        "bad_lines.log:line 7: data '00112233445566ZZ' is not hexadecimal",
        "bad_lines.log:line 8: expected '(TIME) CHANNEL ID#DATA'",
        "5 × unparsable line",
    ],
    decoded=6,
)
many = []
for i in range(40):
    many.append(good_lines[i % 12])
    many.append(f"({1767225600 + i}.5) can0 12G#00 R\n")
(D / "many_problems.log").write_text("".join(many))
exp(
    "many_problems.log",
    doc="40 bad lines: the first 10 named, the other 30 counted",
    args="decode {file}",
    exit=0,
    strict_exit=1,
    stderr=[
        "many_problems.log:line 2: identifier '12G' is not hexadecimal",
        "… and 30 more problems not shown",
        "40 problems in all: 40 × unparsable line",
    ],
    decoded=40,
)

# ASC with a broken line (python-can fallback reader)
write_log(TMP / "good.asc", msgs)
asc = (TMP / "good.asc").read_text().splitlines(keepends=True)
frame_lines = [i for i, l in enumerate(asc) if " Rx " in l]
k = frame_lines[3]
asc[k] = asc[k].replace(" d 8 ", " d 8 zz ", 1)
(D / "bad_line.asc").write_text("".join(asc))
exp(
    "bad_line.asc",
    doc="an ASC line python-can cannot parse: named by line, reading resumes after it",
    args="decode {file}",
    exit=0,
    strict_exit=1,
    stderr=f"bad_line.asc:line {k + 1}: python-can's ASCReader cannot parse this line",
    decoded=11,
)

# frames shorter than their message, unknown ids, error and remote frames
L = good_lines
short = [L[0], L[1].replace("#", "#", 1).split("#")[0] + "#00112233 R\n", L[2]]
(D / "short_frames.log").write_text("".join(short))
exp(
    "short_frames.log",
    doc="a frame with fewer bytes than its DBC message: named, not decoded",
    args="decode {file}",
    exit=0,
    strict_exit=1,
    stderr="short_frames.log:line 2: PTA_ValveCmd (0x90) has 4 data bytes, the DBC says 8; frame not decoded",
    decoded=2,
)
unk = [
    L[0],
    "(1767225600.000150) can0 7FF#0011223344556677 R\n",
    L[1],
    "(1767225600.000250) can0 1ABCDEF0#00 R\n",
    L[2],
]
(D / "unknown_ids.log").write_text("".join(unk))
exp(
    "unknown_ids.log",
    doc="ids the DBC does not define: named with the id, counted per id",
    args="decode {file}",
    exit=0,
    strict_exit=1,
    stderr=[
        "unknown_ids.log:line 2: id 0x7FF is not in the DBC",
        "unknown_ids.log:line 4: id 0x1ABCDEF0 is not in the DBC",
    ],
    decoded=3,
)
(D / "unknown_only.log").write_text("".join(u for u in unk if "7FF#" in u or "1ABCDEF0#" in u)
                                     + "(1767225600.000300) can0 00000100#0011223344556677 R\n")
exp(
    "unknown_only.log",
    doc="frames, but none is a message of the DBC (0x100 extended is not ETC_Sensor's 0x100): exit 2",
    args="decode {file}",
    exit=2,
    strict_exit=2,
    stderr="error: unknown_only.log: none of the 3 frames is a message of the DBC",
)
exp(
    "stats_unknown_only",
    doc="stats of a log of unknown ids still reports the bus: problems, not an error",
    args="stats unknown_only.log",
    exit=0,
    strict_exit=1,
    stderr="id 0x00000100 is not in the DBC (1 frames)",
)
er = [L[0], "(1767225600.000150) can0 20000080#0000000000000000\n", L[1], "(1767225600.000250) can0 100#R R\n", L[2]]
(D / "error_remote.log").write_text("".join(er))
exp(
    "error_remote.log",
    doc="error and remote frames: named, not decoded",
    args="decode {file}",
    exit=0,
    strict_exit=1,
    stderr=["error_remote.log:line 2: error frame", "error_remote.log:line 4: remote frame (id 0x100)"],
    decoded=3,
)

# multiplexed DBC and an unknown multiplexer value
(D / "mux.dbc").write_text("""VERSION ""
BS_:
BU_: N
BO_ 100 Mux: 8 N
 SG_ Sel M : 0|4@1+ (1,0) [0|15] "" N
 SG_ A m0 : 8|16@1- (0.5,1) [-16000|16000] "V" N
 SG_ B m1 : 8|8@1+ (1,0) [0|255] "" N
""")
(D / "mux_unknown.log").write_text(
    "(1.000000) can0 064#0010000000000000\n(1.001000) can0 064#0710000000000000\n(1.002000) can0 064#0120000000000000\n"
)
exp(
    "mux_unknown.log",
    doc="a multiplexer value with no signals in the DBC: named, not decoded",
    args="decode {file} --dbc mux.dbc",
    exit=0,
    strict_exit=1,
    stderr="mux_unknown.log:line 2: Mux: multiplexer value has no signals in the DBC",
    decoded=2,
)
# stats and plot on bad input
exp(
    "stats_unknown_ids",
    doc="stats counts unknown ids as problems",
    args="stats unknown_ids.log",
    exit=0,
    strict_exit=1,
    stderr="id 0x7FF is not in the DBC (1 frames)",
)
exp(
    "plot_bad_lines",
    doc="plot draws the good lines and names the bad ones",
    args="plot bad_lines.log ThrottlePosition -o {tmp}/p.png",
    exit=0,
    strict_exit=1,
    stderr="bad_lines.log:line 2: timestamp",
)
exp(
    "plot_unknown_signal",
    doc="plot of a signal the DBC lacks: exit 2 with a suggestion",
    args="plot good.log ThrottlePositon -o {tmp}/p.png",
    exit=2,
    strict_exit=2,
    stderr="no signal 'ThrottlePositon' in the DBC; did you mean ThrottlePosition",
)
print(f"wrote {len(list(D.glob('*.expected')))} cases to {D}")
