"""What a robot URL may be, checked before pyserial sees it.

pyserial opens device paths and its URL handlers (``socket://HOST:PORT``, ``rfc2217://``,
``loop://`` …), but a URL it cannot use reaches the user as its internal text ("'<=' not
supported between instances of 'int' and 'NoneType'" for a missing port). `check_url` refuses
such a URL in words naming it and what was expected. Pure: no port is opened here, so config
loaders and argument parsers can check URLs before anything starts.
"""

from __future__ import annotations

from p3dx.errors import InputError

__all__ = ["UrlError", "check_url"]


class UrlError(InputError):
    """A URL that cannot name a robot (bad scheme, no or bad port): bad input, exit status 2.
    Raised before pyserial sees the URL, so that its internal messages never reach a user."""


# pyserial's URL handlers with a network endpoint (host:port); the other schemes it knows.
_NETWORK_SCHEMES = ("socket", "rfc2217")
_OTHER_SCHEMES = ("loop", "hwgrep", "spy", "alt", "cp2110")


def check_url(url: str) -> None:
    """Refuse a URL pyserial would mis-handle, in words a user can act on; UrlError."""
    if not url or not url.strip():
        raise UrlError("no URL: expected a device path (/dev/ttyUSB0), a pty path or "
                       "socket://HOST:PORT")
    if "://" not in url:
        return  # a device or pty path: opening it says whether it exists
    scheme, _, rest = url.partition("://")
    if scheme in _OTHER_SCHEMES:
        return
    if scheme not in _NETWORK_SCHEMES:
        raise UrlError(f"{url}: unknown URL scheme {scheme!r}; expected a device path, "
                       f"socket://HOST:PORT or rfc2217://HOST:PORT")
    hostport = rest.split("?", 1)[0].split("/", 1)[0]
    host, sep, port = hostport.rpartition(":")
    if not sep or not host:
        raise UrlError(f"{url}: expected {scheme}://HOST:PORT (e.g. {scheme}://127.0.0.1:8101)")
    if not port.isdigit() or not 1 <= int(port) <= 65535:
        raise UrlError(f"{url}: port {port!r}: expected a number from 1 to 65535")
