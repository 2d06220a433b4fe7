"""Create and remove SocketCAN virtual CAN (``vcan``) interfaces.

This is what ``canhil vcan up`` / ``canhil vcan down`` run. It shells out to
the two standard tools, ``modprobe`` (kmod) and ``ip`` (iproute2), exactly as a
user would by hand::

    modprobe vcan
    ip link add dev vcan0 type vcan
    ip link set dev vcan0 mtu 16      # 72 with fd=True
    ip link set dev vcan0 up

Every function is idempotent: an interface that already exists is reused, one
that is already up is left alone. Whatever stops the set-up (not root, a kernel
without ``CONFIG_CAN_VCAN``, no ``ip``) is raised as a :class:`VcanError` whose
message says what is missing and how to get it.

:func:`vcan_available` answers the same question without changing anything, for
pytest skip markers.

Notes
-----
The kernel creates a ``vcan`` with MTU 72 (CAN FD) by default; ``vcan_up`` sets
MTU 16 (classic CAN only) on an interface it creates without ``fd=True``, so a
classic-CAN bench rejects FD frames as a classic bus would. An existing FD
interface is not narrowed back to classic CAN: it carries classic frames too.
"""

from __future__ import annotations

import json
import os
import platform
import shutil
import socket
import subprocess
from dataclasses import dataclass
from pathlib import Path

from canhil.errors import CanhilError

__all__ = [
    "CAN_MTU",
    "CANFD_MTU",
    "VcanError",
    "VcanLink",
    "vcan_available",
    "vcan_down",
    "vcan_link",
    "vcan_up",
]

CAN_MTU = 16
"""MTU of a classic CAN interface: ``sizeof(struct can_frame)``."""

CANFD_MTU = 72
"""MTU of a CAN FD capable interface: ``sizeof(struct canfd_frame)``."""

_CAP_NET_ADMIN = 12  # bit number in /proc/<pid>/status CapEff
_IFNAMSIZ = 16  # kernel limit on interface names, including the NUL
_SBIN_DIRS = ("/usr/local/sbin", "/usr/sbin", "/sbin")  # not on a user's PATH on Debian
_TOOL_TIMEOUT_S = 30.0
_MODULE_DIR = Path("/lib/modules")
_SYS_MODULE_VCAN = Path("/sys/module/vcan")


class VcanError(CanhilError):
    """A vcan interface cannot be created, raised or removed; the message says why."""


@dataclass(frozen=True)
class VcanLink:
    """State of one network interface as ``ip -details link show`` reports it.

    Attributes
    ----------
    channel : str
        Interface name, e.g. ``"vcan0"``.
    kind : str
        Link kind: ``"vcan"`` for a virtual CAN interface, ``""`` for a real
        adapter (or whatever ``ip`` reports, e.g. ``"vxcan"``).
    link_type : str
        Link-layer type: ``"can"`` for any SocketCAN interface.
    mtu : int
        Maximum transfer unit in bytes: 16 classic CAN, 72 CAN FD.
    is_up : bool
        Whether the administrative UP flag is set.
    """

    channel: str
    kind: str
    link_type: str
    mtu: int
    is_up: bool

    @property
    def is_fd(self) -> bool:
        """Whether the interface carries CAN FD frames (MTU 72 or more)."""
        return self.mtu >= CANFD_MTU

    def describe(self) -> str:
        """One line for the CLI, e.g. ``"vcan0: up, MTU 16 (classic CAN)"``."""
        state = "up" if self.is_up else "down"
        flavour = "CAN FD" if self.is_fd else "classic CAN"
        return f"{self.channel}: {state}, MTU {self.mtu} ({flavour})"


# ---------------------------------------------------------------------------
# messages: what is missing and how to get it


def _message_no_ip() -> str:
    return (
        "the `ip` command (iproute2) is not installed or not on PATH; install it "
        "(Debian/Ubuntu: `sudo apt-get install iproute2`, Fedora: `sudo dnf install iproute`)"
    )


def _message_not_root(channel: str, action: str, detail: str) -> str:
    ip = _find_tool("ip") or "ip"
    return (
        f"cannot {action} {channel}: not permitted ({detail}); creating and configuring "
        "network interfaces needs root or the CAP_NET_ADMIN capability. Run it with sudo "
        f"(`sudo canhil vcan up --channel {channel}`), or once grant the capability to "
        f"`ip`: `sudo setcap cap_net_admin+ep {ip}`"
    )


def _message_no_kernel(channel: str, detail: str) -> str:
    return (
        f"cannot create {channel}: kernel {platform.release()} has no vcan support "
        f"({detail}); it needs CONFIG_CAN_VCAN (=m or =y, with CONFIG_CAN). Use a kernel "
        "that has it (e.g. install your distribution's extra kernel modules), or run "
        "without SocketCAN: `--interface udp_multicast`"
    )


# ---------------------------------------------------------------------------
# small helpers


def _find_tool(name: str) -> str | None:
    """Full path of ``name`` on PATH or in the sbin directories, or ``None``."""
    search = os.pathsep.join([os.environ.get("PATH", os.defpath), *_SBIN_DIRS])
    return shutil.which(name, path=search)


def _run(argv: list[str]) -> subprocess.CompletedProcess[str]:
    """Run one tool, capturing its output; never raises for a non-zero exit."""
    try:
        return subprocess.run(argv, capture_output=True, text=True, check=False, timeout=_TOOL_TIMEOUT_S)
    except subprocess.TimeoutExpired as exc:
        raise VcanError(f"`{' '.join(argv)}` did not finish within {exc.timeout:g} s") from exc
    except OSError as exc:
        raise VcanError(f"cannot run `{argv[0]}`: {exc}") from exc


def _ip() -> str:
    ip = _find_tool("ip")
    if ip is None:
        raise VcanError(_message_no_ip())
    return ip


def _check_channel(channel: str) -> None:
    if (
        not channel
        or len(channel) >= _IFNAMSIZ
        or channel in (".", "..")
        or any(c in channel for c in "/:")
        or any(c.isspace() for c in channel)
    ):
        raise ValueError(
            f"invalid interface name {channel!r}: needs 1 to {_IFNAMSIZ - 1} characters, "
            "no '/', ':' or whitespace (e.g. 'vcan0')"
        )


def _is_permission_error(stderr: str) -> bool:
    text = stderr.lower()
    return "operation not permitted" in text or "permission denied" in text


def _is_unsupported_error(stderr: str) -> bool:
    text = stderr.lower()
    return (
        "unknown device type" in text
        or "operation not supported" in text
        or "not found in directory" in text  # modprobe: FATAL: Module vcan not found ...
        or "module vcan not found" in text
    )


def _has_net_admin() -> bool:
    """Whether this process is root or holds CAP_NET_ADMIN in its effective set."""
    if os.geteuid() == 0:
        return True
    try:
        status = Path("/proc/self/status").read_text()
    except OSError:
        return False
    for line in status.splitlines():
        if line.startswith("CapEff:"):
            return bool(int(line.split()[1], 16) >> _CAP_NET_ADMIN & 1)
    return False


def _kernel_vcan_missing() -> str | None:
    """Why the running kernel cannot have a vcan interface, or ``None`` if it can.

    A heuristic that changes nothing: the module is loaded (or built in), or it
    is listed in ``/lib/modules/<release>``. Only :func:`vcan_available` relies
    on it; :func:`vcan_up` tries for real.
    """
    if _SYS_MODULE_VCAN.exists():
        return None
    if not hasattr(socket, "AF_CAN"):
        return f"no SocketCAN on {platform.system()}"
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
    except OSError as exc:
        return f"not even CONFIG_CAN: opening a CAN_RAW socket fails with {exc.strerror!r}"
    release_dir = _MODULE_DIR / platform.release()
    if not release_dir.is_dir():
        return f"vcan is not loaded and there is no module directory {release_dir}"
    for index in ("modules.builtin", "modules.dep"):
        try:
            lines = (release_dir / index).read_text().splitlines()
        except OSError:
            continue
        for line in lines:
            path = line.split(":", 1)[0]
            if path.rsplit("/", 1)[-1].split(".ko", 1)[0] == "vcan":
                return None
    return f"vcan is not loaded, not built in, and not in {release_dir}/modules.dep"


# ---------------------------------------------------------------------------
# public API


def vcan_link(channel: str = "vcan0") -> VcanLink | None:
    """Read the state of one interface, or ``None`` if it does not exist.

    Parameters
    ----------
    channel : str
        Interface name.

    Returns
    -------
    VcanLink or None

    Raises
    ------
    VcanError
        ``ip`` is missing or its answer cannot be understood.
    ValueError
        ``channel`` is not a valid interface name.
    """
    _check_channel(channel)
    ip = _ip()
    result = _run([ip, "-details", "-json", "link", "show", "dev", channel])
    if result.returncode != 0:
        if "does not exist" in result.stderr or "cannot find device" in result.stderr.lower():
            return None
        raise VcanError(f"`ip link show dev {channel}` failed: {result.stderr.strip()}")
    try:
        (entry,) = json.loads(result.stdout)
        return VcanLink(
            channel=str(entry.get("ifname", channel)),
            kind=str(entry.get("linkinfo", {}).get("info_kind", "")),
            link_type=str(entry.get("link_type", "")),
            mtu=int(entry["mtu"]),
            is_up="UP" in entry.get("flags", []),
        )
    except (ValueError, KeyError, TypeError) as exc:
        raise VcanError(
            f"cannot understand `ip -details -json link show dev {channel}` "
            f"(iproute2 too old?): {result.stdout[:200]!r}"
        ) from exc


def _ip_link(channel: str, action: str, *args: str) -> None:
    """Run ``ip link <args>`` and turn a failure into a telling VcanError."""
    result = _run([_ip(), "link", *args])
    if result.returncode == 0:
        return
    stderr = result.stderr.strip() or f"exit status {result.returncode}"
    if _is_permission_error(stderr):
        raise VcanError(_message_not_root(channel, action, stderr))
    if _is_unsupported_error(stderr):
        raise VcanError(_message_no_kernel(channel, f"`ip link {' '.join(args)}`: {stderr}"))
    raise VcanError(f"cannot {action} {channel}: `ip link {' '.join(args)}` failed: {stderr}")


def _load_vcan_module() -> str:
    """``modprobe vcan`` if the module is not there yet; returns modprobe's complaint or ``""``.

    A failure is not raised here: ``ip link add ... type vcan`` makes the kernel
    load the module itself, and a user with CAP_NET_ADMIN but not
    CAP_SYS_MODULE can get that far. The caller uses the complaint to explain
    a later failure.
    """
    if _SYS_MODULE_VCAN.exists():
        return ""
    modprobe = _find_tool("modprobe")
    if modprobe is None:
        return "modprobe (kmod) is not installed"
    result = _run([modprobe, "vcan"])
    return "" if result.returncode == 0 else result.stderr.strip() or "modprobe vcan failed"


def vcan_up(channel: str = "vcan0", fd: bool = False) -> VcanLink:
    """Create (if needed) and raise a virtual CAN interface.

    Parameters
    ----------
    channel : str
        Interface name, ``"vcan0"`` by default.
    fd : bool
        Make it CAN FD capable (MTU 72). Without it a new interface gets MTU 16
        (classic CAN only); an existing FD interface is left FD.

    Returns
    -------
    VcanLink
        The interface's state afterwards (up).

    Raises
    ------
    VcanError
        Not root, no kernel support, ``ip`` missing, or ``channel`` exists but
        is not a vcan interface. The message says what to do.
    ValueError
        ``channel`` is not a valid interface name.
    """
    link = vcan_link(channel)
    if link is None:
        modprobe_complaint = _load_vcan_module()
        if _is_unsupported_error(modprobe_complaint):
            raise VcanError(_message_no_kernel(channel, modprobe_complaint))
        try:
            _ip_link(channel, "create", "add", "dev", channel, "type", "vcan")
        except VcanError as exc:
            if modprobe_complaint and "CONFIG_CAN_VCAN" not in str(exc):
                raise VcanError(f"{exc} (and `modprobe vcan`: {modprobe_complaint})") from exc
            raise
        mtu = CANFD_MTU if fd else CAN_MTU
        _ip_link(channel, "configure", "set", "dev", channel, "mtu", str(mtu))
        _ip_link(channel, "raise", "set", "dev", channel, "up")
    else:
        if link.kind != "vcan":
            what = f"a {link.kind!r} interface" if link.kind else f"a {link.link_type!r} interface"
            raise VcanError(
                f"{channel} exists but is {what}, not vcan; pick another --channel"
                + (
                    f", or bring the adapter up with `ip link set {channel} up type can bitrate 500000`"
                    if link.link_type == "can"
                    else ""
                )
            )
        if fd and not link.is_fd:
            if link.is_up:
                _ip_link(channel, "configure", "set", "dev", channel, "down")
            _ip_link(channel, "configure", "set", "dev", channel, "mtu", str(CANFD_MTU))
            _ip_link(channel, "raise", "set", "dev", channel, "up")
        elif not link.is_up:
            _ip_link(channel, "raise", "set", "dev", channel, "up")
        else:
            return link
    final = vcan_link(channel)
    if final is None or not final.is_up:
        raise VcanError(f"{channel} was configured but is not up afterwards")
    return final


def vcan_down(channel: str = "vcan0") -> bool:
    """Remove a virtual CAN interface.

    Parameters
    ----------
    channel : str
        Interface name.

    Returns
    -------
    bool
        ``True`` if it was removed, ``False`` if it did not exist (nothing to do).

    Raises
    ------
    VcanError
        Not root, ``ip`` missing, or ``channel`` is not a vcan interface (a real
        adapter is never removed).
    ValueError
        ``channel`` is not a valid interface name.
    """
    link = vcan_link(channel)
    if link is None:
        return False
    if link.kind != "vcan":
        raise VcanError(f"{channel} is not a vcan interface (kind {link.kind!r}); not removing it")
    _ip_link(channel, "remove", "delete", "dev", channel)
    return True


def vcan_available(channel: str = "vcan0") -> tuple[bool, str]:
    """Whether ``channel`` is up or :func:`vcan_up` can make it so; changes nothing.

    Parameters
    ----------
    channel : str
        Interface name.

    Returns
    -------
    tuple of (bool, str)
        ``(True, why)`` if the interface is up or can be created/raised here,
        else ``(False, why not)``, the reason phrased for a pytest skip.
    """
    try:
        link = vcan_link(channel)
    except (VcanError, ValueError) as exc:
        return False, str(exc)
    if link is not None:
        if link.link_type != "can":
            return False, f"{channel} exists but is not a CAN interface ({link.link_type!r})"
        if link.is_up:
            return True, f"{link.describe()}"
        if link.kind != "vcan":
            return False, f"{channel} exists, is down and is not vcan (kind {link.kind!r})"
        if _has_net_admin():
            return True, f"{channel} exists and is down; vcan_up() can raise it"
        return False, _message_not_root(channel, "raise", "interface is down")
    missing = _kernel_vcan_missing()
    if missing is not None:
        return False, _message_no_kernel(channel, missing)
    if not _has_net_admin():
        return False, _message_not_root(channel, "create", "not root, no CAP_NET_ADMIN")
    return True, f"{channel} does not exist but can be created with vcan_up()"
