"""What a robot URL may be, checked before pyserial sees it.

pyserial opens device paths and its URL handlers (``socket://HOST:PORT``, ``rfc2217://``,
``loop://`` …), but a URL it cannot use reaches the user as its internal text ("'<=' not
supported between instances of 'int' and 'NoneType'" for a missing port). `check_url` refuses
such a URL in words naming it and what was expected. No port is opened here (a local path is
only looked at: a regular file or a folder cannot be a robot), so config loaders and argument
parsers can check URLs before anything starts.
"""

from __future__ import annotations

import os
import re
import stat
from urllib.parse import parse_qsl

from p3dx.errors import InputError

__all__ = ["UrlError", "check_url"]


class UrlError(InputError):
    """A URL that cannot name a robot (bad scheme, no or bad port): bad input, exit status 2.
    Raised before pyserial sees the URL, so that its internal messages never reach a user."""


# pyserial's URL handlers with a network endpoint (host:port), with the options each takes
# after "?"; the other schemes it knows.
_NETWORK_SCHEMES: dict[str, tuple[str, ...]] = {
    "socket": ("logging",),
    "rfc2217": ("logging", "ign_set_control", "poll_modem", "timeout"),
}
_LOGGING_LEVELS = ("debug", "info", "warning", "error")
_OTHER_SCHEMES = ("loop", "hwgrep", "spy", "alt", "cp2110")


def _check_path(url: str) -> None:
    try:
        mode = os.stat(url).st_mode
    except (OSError, ValueError):
        return  # not there (yet): opening it says so
    if stat.S_ISDIR(mode):
        raise UrlError(f"{url}: is a folder; expected a serial device such as /dev/ttyUSB0, a "
                       f"pty path or socket://HOST:PORT")
    if not stat.S_ISCHR(mode):
        raise UrlError(f"{url}: is a file, not a serial device; expected a device such as "
                       f"/dev/ttyUSB0, a pty path or socket://HOST:PORT")


_HOST_PORT = re.compile(r"[A-Za-z0-9.-]+:[0-9]{1,5}")


def no_device(url: str) -> str:
    """What to say of a device path that does not exist: with the hint that fits, the
    socket:// scheme for what looks like HOST:PORT (``localhost:8101``), else where the
    adapters are."""
    if _HOST_PORT.fullmatch(url):
        return (f"{url}: no such device; a robot on the network is socket://{url} "
                f"(rfc2217://{url} for an RFC 2217 server)")
    return (f"{url}: no such device (is the USB serial adapter plugged in? ls /dev/ttyUSB* "
            "/dev/serial/by-id/ lists those there)")


def missing_device(url: str) -> str | None:
    """A device path that is not there (known before anything is opened): what to say, else
    None (network URLs and devices that exist)."""
    if "://" in url or os.path.exists(url):
        return None
    return no_device(url)


def _check_options(url: str, scheme: str, query: str) -> None:
    allowed = _NETWORK_SCHEMES[scheme]
    for key, value in parse_qsl(query, keep_blank_values=True):
        if key not in allowed:
            raise UrlError(f"{url}: unknown option {key!r} after '?'; {scheme}:// takes "
                           f"{', '.join(allowed)}")
        if key == "logging" and value not in _LOGGING_LEVELS:
            raise UrlError(f"{url}: logging={value!r}: expected one of "
                           f"{', '.join(_LOGGING_LEVELS)}")
        if key == "timeout":
            try:
                ok = float(value) > 0
            except ValueError:
                ok = False
            if not ok:
                raise UrlError(f"{url}: timeout={value!r}: expected seconds > 0")


def check_url(url: str) -> None:
    """Refuse a URL pyserial would mis-handle, in words a user can act on; UrlError."""
    if not url or not url.strip():
        raise UrlError("no URL: expected a device path (/dev/ttyUSB0), a pty path or "
                       "socket://HOST:PORT")
    if "://" not in url:
        _check_path(url)  # a device or pty path: opening it says whether it exists
        return
    scheme, _, rest = url.partition("://")
    if scheme in _OTHER_SCHEMES:
        return
    if scheme not in _NETWORK_SCHEMES:
        raise UrlError(f"{url}: unknown URL scheme {scheme!r}; expected a device path, "
                       f"socket://HOST:PORT or rfc2217://HOST:PORT")
    address, _, query = rest.partition("?")
    hostport = address.split("/", 1)[0]
    host, sep, port = hostport.rpartition(":")
    if not sep or not host:
        raise UrlError(f"{url}: expected {scheme}://HOST:PORT (e.g. {scheme}://127.0.0.1:8101)")
    if not port.isdigit() or not 1 <= int(port) <= 65535:
        raise UrlError(f"{url}: port {port!r}: expected a number from 1 to 65535")
    _check_options(url, scheme, query)
