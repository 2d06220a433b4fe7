"""``canhil diag``: a UDS tester for canhil's ECU (or any ECU on 0x7E0/0x7E8) on a python-can bus.

Examples
--------
::

    canhil diag read-dtc                         # DTCs with status & 0x2F, names and status bits
    canhil diag read-dtc --mask 0xFF --snapshot --extended
    canhil diag read F195 Setpoint Angle         # DIDs by number or name
    canhil diag clear                            # all DTCs (or: clear U1100-83)
    canhil diag session extended --hold 10       # stay there 10 s with TesterPresent
    canhil diag reset

A negative response prints the service and the NRC in words and exits 1, as does
no answer; a bad argument exits 2.
"""

from __future__ import annotations

import argparse
import sys
import time

from canhil.cli.common import add_bus_arguments, bus_from_args
from canhil.errors import UserError
from canhil.isotp.client import BusUdsClient, NoResponse
from ecu.diagnostics import services as s
from ecu.diagnostics.dtc import EXT_RECORDS, dtc_code, dtc_text, status_words
from ecu.diagnostics.monitors import DTC_SPECS

EXIT_FAILED = 1
s_rx = 0x7E8
DTC_NAMES = {spec.code: spec.name for spec in DTC_SPECS.values()}
DID_BY_NAME = {name.lower(): did for did, name in s.DID_NAMES.items()}


class NegativeResponse(Exception):  # noqa: N818
    def __init__(self, sid: int, code: int) -> None:
        super().__init__(f"{s.describe_service(sid)} (0x{sid:02X}): negative response 0x{code:02X} "
                         f"{s.describe_nrc(code)}")


def _check(request: bytes, response: bytes) -> bytes:
    if response[0] == s.NEGATIVE_RESPONSE and len(response) >= 3:
        raise NegativeResponse(response[1], response[2])
    if response[0] != request[0] + s.POSITIVE_OFFSET:
        raise NegativeResponse(request[0], s.GENERAL_REJECT)
    return response


def _did(text: str) -> int:
    key = text.strip().lower()
    if key in DID_BY_NAME:
        return DID_BY_NAME[key]
    try:
        value = int(key.removeprefix("0x"), 16)
    except ValueError:
        raise UserError(f"DID {text!r}: not a hex number nor one of "
                        f"{', '.join(s.DID_NAMES.values())}") from None
    if not 0 <= value <= 0xFFFF:
        raise UserError(f"DID {text!r} is outside 0x0000..0xFFFF")
    return value


def _mask(text: str) -> int:
    try:
        value = int(text, 0)
    except ValueError:
        raise UserError(f"--mask {text!r} is not a number (e.g. 0x2F)") from None
    if not 0 <= value <= 0xFF:
        raise UserError(f"--mask {text!r} is outside 0x00..0xFF")
    return value


def _format_did(did: int, data: bytes) -> str:
    name = s.DID_NAMES.get(did, "")
    try:
        value = s.decode_did(did, data)
        shown = (", ".join(f"{v:g}" for v in value) if isinstance(value, tuple)
                 else value if isinstance(value, str) else f"{value:g}")
    except (KeyError, ValueError, IndexError):
        shown = data.hex(" ")
    return f"0x{did:04X} {name}: {shown}"


def _read_dids(client: BusUdsClient, dids: list[int]) -> list[str]:
    lines = []
    for did in dids:  # one per request: the sizes of foreign DIDs are not known
        request = bytes([s.READ_DATA_BY_IDENTIFIER]) + did.to_bytes(2, "big")
        response = _check(request, client.request(request))
        lines.append(_format_did(did, response[3:]))
    return lines


def _read_dtc(client: BusUdsClient, args: argparse.Namespace) -> list[str]:
    mask = _mask(args.mask)
    request = bytes([s.READ_DTC_INFORMATION, 0x02, mask])
    response = _check(request, client.request(request))
    lines = [f"status availability mask 0x{response[2]:02X}; DTCs with status & 0x{mask:02X}:"]
    body = response[3:]
    if not body:
        lines.append("  none")
    for k in range(0, len(body) - 3, 4):
        code = int.from_bytes(body[k:k + 3], "big")
        status = body[k + 3]
        name = DTC_NAMES.get(code, "")
        lines.append(f"  {dtc_text(code)} {name}: status 0x{status:02X} ({', '.join(status_words(status)) or '-'})")
        if args.snapshot:
            req = bytes([s.READ_DTC_INFORMATION, 0x04]) + code.to_bytes(3, "big") + b"\x01"
            snap = _check(req, client.request(req))[6:]
            if len(snap) < 2:
                lines.append("    snapshot: none")
            else:
                pos, parts = 2, []
                for _ in range(snap[1]):
                    did = int.from_bytes(snap[pos:pos + 2], "big")
                    size = s.DID_SIZES.get(did, 0)
                    parts.append(_format_did(did, snap[pos + 2:pos + 2 + size]).split(" ", 1)[1])
                    pos += 2 + size
                lines.append(f"    snapshot {snap[0]}: " + "; ".join(parts))
        if args.extended:
            req = bytes([s.READ_DTC_INFORMATION, 0x06]) + code.to_bytes(3, "big") + b"\xff"
            ext = _check(req, client.request(req))[6:]
            names = {EXT_RECORDS[0]: "occurrences", EXT_RECORDS[1]: "ageing", EXT_RECORDS[2]: "failed cycles"}
            lines.append("    extended data: " + ", ".join(
                f"{names.get(ext[i], hex(ext[i]))} {ext[i + 1]}" for i in range(0, len(ext) - 1, 2)))
    return lines


def _run(args: argparse.Namespace) -> int:
    # validate before opening the bus: a bad argument is a user error (exit 2)
    dids = [_did(d) for d in args.dids] if args.action == "read" else []
    if args.action == "read-dtc":
        _mask(args.mask)
    group = 0xFFFFFF
    if args.action == "clear" and args.dtc and args.dtc.lower() != "all":
        try:
            group = dtc_code(args.dtc)
        except ValueError as exc:
            raise UserError(f"clear {args.dtc!r}: {exc} (or 'all')") from None
    if args.timeout <= 0:
        raise UserError(f"--timeout must be positive, got {args.timeout}")
    bus = bus_from_args(args)
    try:
        client = BusUdsClient(bus, p2_s=args.timeout)
        if args.action == "read":
            lines = _read_dids(client, dids)
        elif args.action == "read-dtc":
            lines = _read_dtc(client, args)
        elif args.action == "clear":
            request = bytes([s.CLEAR_DIAGNOSTIC_INFORMATION]) + group.to_bytes(3, "big")
            _check(request, client.request(request))
            lines = [f"cleared {'all DTCs' if group == 0xFFFFFF else dtc_text(group)}"]
        elif args.action == "session":
            sub = {"default": s.DEFAULT_SESSION, "extended": s.EXTENDED_SESSION}[args.session]
            request = bytes([s.DIAGNOSTIC_SESSION_CONTROL, sub])
            response = _check(request, client.request(request))
            p2 = int.from_bytes(response[2:4], "big")
            p2_star = int.from_bytes(response[4:6], "big") * 10
            lines = [f"session {args.session}: P2 {p2} ms, P2* {p2_star} ms"]
            if args.hold:
                end = time.monotonic() + args.hold
                while time.monotonic() < end:
                    _check(b"\x3e\x00", client.request(b"\x3e\x00"))
                    time.sleep(min(2.0, max(0.0, end - time.monotonic())))
                lines.append(f"held {args.hold:g} s with TesterPresent")
        else:  # reset
            request = bytes([s.ECU_RESET, 0x01])
            _check(request, client.request(request))
            lines = ["ECU reset (hard)"]
    except NegativeResponse as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except NoResponse as exc:
        print(f"error: no answer from the ECU on 0x{s_rx:03X}: {exc}", file=sys.stderr)
        return EXIT_FAILED
    finally:
        bus.shutdown()
    print("\n".join(lines))
    return 0


def add_subparser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``diag`` to the ``canhil`` command line."""
    parser = subparsers.add_parser(
        "diag", help="UDS tester: read DTCs and DIDs, clear DTCs, change session (ISO-TP 0x7E0/0x7E8)",
        description="A UDS (ISO 14229-1) tester over ISO-TP (0x7E0 -> 0x7E8) on any python-can bus, "
                    "for the ECU of `canhil ecu` (or any ECU on those ids). A negative response or no answer "
                    "prints the service and the reason and exits 1.")
    add_bus_arguments(parser)
    parser.add_argument("--timeout", type=float, default=1.0, metavar="SECONDS",
                        help="wait this long for a response (P2; after a response-pending: 5 s)")
    actions = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    rd = actions.add_parser("read-dtc", help="ReadDTCInformation 0x19 0x02: DTCs by status mask")
    rd.add_argument("--mask", default="0x2F", help="status mask (default 0x2F: failed, pending, confirmed, "
                                                  "failed since clear)")
    rd.add_argument("--snapshot", action="store_true", help="also each DTC's snapshot record (0x19 0x04)")
    rd.add_argument("--extended", action="store_true", help="also each DTC's extended data (0x19 0x06)")
    rdid = actions.add_parser("read", help="ReadDataByIdentifier 0x22")
    rdid.add_argument("dids", nargs="+", metavar="DID",
                      help=f"hex number or name ({', '.join(s.DID_NAMES.values())})")
    cl = actions.add_parser("clear", help="ClearDiagnosticInformation 0x14")
    cl.add_argument("dtc", nargs="?", default=None, help="one DTC (e.g. U1100-83); default all")
    se = actions.add_parser("session", help="DiagnosticSessionControl 0x10")
    se.add_argument("session", choices=("default", "extended"))
    se.add_argument("--hold", type=float, default=0.0, metavar="SECONDS",
                    help="keep the session this long with TesterPresent every 2 s (S3 is 5 s)")
    actions.add_parser("reset", help="ECUReset 0x11 0x01 (hard reset: a new operation cycle)")
    parser.set_defaults(func=_run)


__all__ = ["add_subparser"]
