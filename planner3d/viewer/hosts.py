"""Where the viewer may listen: loopback unless deliberately exposed, a bounded name lookup, valid URLs.

The viewer serves the case's patient images to any browser that connects, without
authentication or encryption. So ``--host`` must resolve (within ``LOOKUP_TIMEOUT_S``) to loopback
addresses only, unless ``--allow-remote`` is given; then a warning names the risk.
"""

from __future__ import annotations

import ipaddress
import socket
import threading

from planner3d.errors import PlannerError

#: Longest wait for the name lookup of ``--host``, seconds.
LOOKUP_TIMEOUT_S = 3.0
RISK = (
    "the case's patient images are served to the network, to anyone who connects, without authentication or encryption"
)


def is_loopback(host: str) -> bool:
    """True for 127.0.0.0/8, ::1 and ``localhost`` (no lookup)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def resolve(host: str, timeout_s: float = LOOKUP_TIMEOUT_S) -> tuple[str, ...]:
    """The IP addresses ``host`` names, looked up in a thread that is waited on at most ``timeout_s``.

    Raises:
        PlannerError: the name does not resolve, or not within ``timeout_s``.
    """
    try:
        return (str(ipaddress.ip_address(host)),)  # a literal address: no lookup
    except ValueError:
        pass
    answer: dict = {}

    def look_up() -> None:
        try:
            answer["infos"] = socket.getaddrinfo(host, None, proto=socket.IPPROTO_TCP)
        except (OSError, UnicodeError) as exc:
            answer["error"] = exc

    thread = threading.Thread(target=look_up, name="planner3d-host-lookup", daemon=True)
    thread.start()
    thread.join(timeout_s)
    if thread.is_alive():
        raise PlannerError(f"--host {host!r}: the name lookup gave no answer within {timeout_s:g} s")
    if "error" in answer:
        raise PlannerError(f"--host {host!r}: not a known host name or address ({answer['error']})")
    return tuple(dict.fromkeys(info[4][0].split("%")[0] for info in answer["infos"]))


def check_bind_host(host: str, allow_remote: bool, timeout_s: float = LOOKUP_TIMEOUT_S) -> str | None:
    """Refuse a ``--host`` beyond loopback without ``allow_remote``; the warning to print, or None.

    Raises:
        PlannerError: unresolvable (or too slow to resolve) host; a non-loopback host without
            ``allow_remote`` (the message says why and which flag allows it).
    """
    addresses = resolve(host, timeout_s) if host else ("0.0.0.0",)
    beyond = [a for a in addresses if not ipaddress.ip_address(a).is_loopback]
    if not beyond:
        return None
    shown = ", ".join(beyond) + (
        " (every interface)" if any(ipaddress.ip_address(a).is_unspecified for a in beyond) else ""
    )
    if not allow_remote:
        raise PlannerError(
            f"--host {host!r} listens beyond this machine ({shown}): {RISK}; give --allow-remote to do it deliberately"
        )
    return f"WARNING: listening on {host} ({shown}): {RISK}"


def http_url(host: str, port: int) -> str:
    """The browser URL of a server bound to ``host``:``port`` (IPv6 in brackets; any-address shown as loopback)."""
    shown = {"": "127.0.0.1", "0.0.0.0": "127.0.0.1", "::": "::1"}.get(host, host)
    return f"http://[{shown}]:{port}" if ":" in shown else f"http://{shown}:{port}"
