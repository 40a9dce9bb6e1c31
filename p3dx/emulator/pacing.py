"""One direction of an emulated link: faults, the serial line's timing, a USB adapter's timer.

A `Pipe` takes the bytes one end wrote at ``now`` and says when each part reaches the other end.
What can happen to them on the way, in order:

* **Faults** (`p3dx.emulator.Faults`): a severed link loses them, bytes are dropped or get a
  flipped bit.
* **The wire** (``pace`` given to `Pipe.send`): a UART sends 8N1, ten bits a byte (start, eight
  data, stop), one byte after the other, so byte ``k`` of a write that starts at ``t`` has
  arrived at ``t + (k + 1) * 10 / pace`` and the next write waits for the line to be free. A
  50-byte SIP takes 52 ms at 9600 baud, 13 ms at 38400. Lost bytes took their time on the
  wire too (noise does not make a line faster).
* **A USB serial adapter** (``usb_latency_s``): an FTDI chip hands received bytes to the host
  in USB packets. It sends one when its latency timer expires (a free-running timer, 16 ms by
  default, 1 ms with the Linux ``low_latency`` flag) or at once when a packet's payload is full
  (62 bytes), which also restarts the timer. A byte therefore waits up to the timer period.
* **Latency** (``latency_s``): a fixed delay on top (a radio link, a loaded router).

The receiver acts on whole frames (ARCOS frames are ``0xFA 0xFB count …``): so that a command
acts when its last byte has arrived, and not when the last byte of the write it came in has,
every write is cut after each complete frame and each part is delivered at its own time. That
keeps the lock-step World exact with a handful of deliveries per cycle instead of one per byte.

Whether the bytes are intact at the other end (both UARTs at the same baud) is decided at
delivery by the caller, who knows the receiver's baud then: see `Pipe.garble`.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any, NamedTuple

import numpy as np

from p3dx.emulator.faults import Faults

__all__ = [
    "BITS_PER_BYTE",
    "FTDI_PAYLOAD_BYTES",
    "FrameCutter",
    "Piece",
    "Pipe",
    "UsbTimer",
    "wire_time",
]

#: 8N1: a start bit, eight data bits, a stop bit
BITS_PER_BYTE = 10
#: bytes of received data an FTDI chip puts in one 64-byte full-speed USB packet
FTDI_PAYLOAD_BYTES = 62
_EPS = 1e-9


def wire_time(n_bytes: int, baud: int) -> float:
    """Seconds that ``n_bytes`` take on a serial line at ``baud`` (8N1)."""
    return n_bytes * BITS_PER_BYTE / baud


class Piece(NamedTuple):
    """Bytes that reach the other end at ``t``. ``baud``: the rate the sender's UART ran at
    (None: not a serial line); ``tag``/``wire_start``: what the sender attached to the write
    and when its first byte went on the wire (set on the write's last piece only)."""

    t: float
    data: bytes
    baud: int | None
    tag: Any = None
    wire_start: float | None = None


class FrameCutter:
    """Finds where ARCOS frames end in a byte stream (state kept across writes).

    A frame is 0xFA 0xFB, a count, and count more bytes (the last two the checksum). Bytes that
    are not part of a frame (garbage, a modem string) go with the frame that follows them.
    """

    __slots__ = ("_stage", "_left")

    def __init__(self) -> None:
        self._stage = 0  # 0 look for 0xFA, 1 saw 0xFA, 2 saw 0xFA 0xFB, 3 inside a frame
        self._left = 0

    def cuts(self, data: bytes) -> list[int]:
        """Offsets just past each frame that completes in ``data``."""
        out: list[int] = []
        i, n = 0, len(data)
        stage, left = self._stage, self._left
        while i < n:
            if stage == 3:
                step = min(left, n - i)
                i += step
                left -= step
                if left == 0:
                    out.append(i)
                    stage = 0
                continue
            b = data[i]
            i += 1
            if stage == 0:
                stage = 1 if b == 0xFA else 0
            elif stage == 1:
                stage = 2 if b == 0xFB else (1 if b == 0xFA else 0)
            else:
                stage, left = 3, b
                if left == 0:
                    out.append(i)
                    stage = 0
        self._stage, self._left = stage, left
        return out


class UsbTimer:
    """An FTDI chip's latency timer on the bytes it receives (see the module docstring).

    ``release(arrivals)`` takes the times at which bytes reached the chip (ascending, after any
    given before) and returns, for each, when the host gets it. ``phase`` places the free-running
    timer's first expiry (chips are powered up at no particular moment).
    """

    __slots__ = ("period", "tick", "buffered", "fills")

    def __init__(self, period_s: float, phase: float = 0.0) -> None:
        if not period_s > 0:
            raise ValueError(f"usb latency: expected a period > 0 s, got {period_s!r}")
        self.period = float(period_s)
        self.tick = float(phase) % self.period or self.period  # next expiry
        self.buffered = 0  # bytes waiting for ``tick``
        self.fills = 0  # packets sent because the payload was full

    def _catch_up(self, t: float) -> None:
        """Advance the timer to its first expiry at or after ``t`` (emptying the buffer)."""
        if self.tick < t - _EPS:
            self.buffered = 0
            self.tick += math.ceil((t - self.tick) / self.period - _EPS) * self.period

    def release(self, arrivals: np.ndarray) -> tuple[np.ndarray, float | None]:
        """Release times of bytes arriving at ``arrivals``, and the time of the first buffer-full
        flush if one moved bytes queued earlier (they leave with it), else None."""
        out = np.empty(len(arrivals))
        early_flush: float | None = None
        for k, a in enumerate(arrivals.tolist()):
            self._catch_up(a)
            self.buffered += 1
            if self.buffered >= FTDI_PAYLOAD_BYTES:
                # A full packet goes at once, with everything buffered before it.
                if early_flush is None and self.buffered > k + 1:
                    early_flush = a
                out[: k + 1][out[: k + 1] > a] = a
                out[k] = a
                self.buffered = 0
                self.fills += 1
                self.tick = a + self.period
            else:
                out[k] = self.tick
        return out, early_flush


class Pipe:
    """One direction of an emulated link (see the module docstring).

    ``faults``: the robot's `Faults` (drop, flip, latency, sever act here); ``usb_latency_s``:
    an FTDI-style adapter's timer period on the bytes this direction carries (0: none);
    ``seed``: of the fault generator (and the timer's phase).
    """

    def __init__(self, faults: Faults | None = None, *, seed: int = 0,
                 usb_latency_s: float = 0.0) -> None:
        self.faults = faults or Faults()
        self._rng = np.random.default_rng(seed)
        self._queue: deque[Piece] = deque()
        self._cutter = FrameCutter()
        self._free_at = -math.inf  # when the line has sent everything written so far
        self._last_t = -math.inf  # deliveries stay in order
        self.usb = (UsbTimer(usb_latency_s, phase=float(self._rng.random()) * usb_latency_s)
                    if usb_latency_s > 0 else None)
        #: (tag, wire_start, delivery time) of the last tagged write delivered
        self.delivered: tuple[Any, float | None, float] | None = None
        #: the latest of those, oldest first (a reader on another thread may be behind)
        self.delivered_log: deque[tuple[Any, float | None, float]] = deque(maxlen=16)
        self.sent = 0
        self.dropped = 0
        self.flipped = 0
        self.garbled = 0
        self.severed = 0

    @property
    def paced(self) -> bool:
        """Whether anything here spreads bytes over time (a wire or a USB timer)."""
        return self._free_at > -math.inf or self.usb is not None

    def send(self, data: bytes, now: float, *, baud: int | None = None, pace: int | None = None,
             tag: Any = None) -> float | None:
        """``data`` written at ``now`` by a UART at ``baud`` (None: not a serial line), paced
        at ``pace`` baud (None: all at once); ``tag`` goes with it to `delivered`. Returns when
        its last surviving byte reaches the other end (None: nothing will)."""
        if not data:
            return None
        f = self.faults
        n = len(data)
        self.sent += n
        if f.sever_at_s is not None and now >= f.sever_at_s and (
            f.sever_for_s is None or now < f.sever_at_s + f.sever_for_s
        ):
            self.severed += n
            return None
        start = now
        bt = 0.0
        if pace:
            bt = BITS_PER_BYTE / pace
            start = max(now, self._free_at)
            self._free_at = start + n * bt
        index: np.ndarray | None = None  # where the surviving bytes were in the write
        if f.drop_p or f.flip_p:
            arr = np.frombuffer(data, dtype=np.uint8).copy()
            if f.flip_p:
                hit = self._rng.random(arr.size) < f.flip_p
                k = int(hit.sum())
                if k:
                    arr[hit] ^= (1 << self._rng.integers(0, 8, k)).astype(np.uint8)
                    self.flipped += k
            if f.drop_p:
                keep = self._rng.random(arr.size) >= f.drop_p
                self.dropped += int(arr.size - keep.sum())
                index = np.flatnonzero(keep)
                arr = arr[keep]
            data = arr.tobytes()
            if not data:
                return None
        if not bt and self.usb is None:
            # No wire, no timer: the whole write arrives together (the fast, old path).
            return self._put(Piece(max(now + f.latency_s, self._last_t), data, baud, tag, start))
        pos = np.arange(len(data)) if index is None else index
        arrivals = start + (pos + 1) * bt
        if self.usb is not None:
            arrivals, early = self.usb.release(arrivals)
            if early is not None:
                self._pull_forward(early + f.latency_s)
        arrivals = arrivals + f.latency_s
        ends = self._cutter.cuts(data)
        if not ends or ends[-1] != len(data):
            ends.append(len(data))
        # Parts that reach the other end at the same moment travel together.
        lo = 0
        last = None
        for j, hi in enumerate(ends):
            t = max(float(arrivals[hi - 1]), self._last_t)
            final = j == len(ends) - 1
            q = self._queue
            if q and q[-1].t == t and q[-1].tag is None and q[-1].baud == baud:
                q[-1] = Piece(t, q[-1].data + data[lo:hi], q[-1].baud, tag if final else None,
                              start if final else None)
                last = t
            else:
                last = self._put(Piece(t, data[lo:hi], baud, tag if final else None,
                                       start if final else None))
            lo = hi
        return last

    def _put(self, piece: Piece) -> float:
        self._queue.append(piece)
        self._last_t = piece.t
        return piece.t

    def _pull_forward(self, t: float) -> None:
        # A full USB packet took bytes that were waiting for the timer along with it.
        q = self._queue
        for k in range(len(q) - 1, -1, -1):
            if q[k].t <= t:
                break
            q[k] = q[k]._replace(t=t)
        if q:
            self._last_t = q[-1].t

    def garble(self, data: bytes) -> bytes:
        """What a UART at the wrong rate makes of ``data``: about a third of the bytes lost and
        the rest random (random bytes make a valid frame about once in 2**32 tries)."""
        n = len(data)
        self.garbled += n
        keep = int(self._rng.binomial(n, 2.0 / 3.0))
        return self._rng.integers(0, 256, keep, dtype=np.uint8).tobytes()

    def next_delivery(self) -> float:
        return self._queue[0].t if self._queue else math.inf

    def pop_due(self, now: float) -> Piece | None:
        """The oldest piece if it is due by ``now``."""
        q = self._queue
        if q and q[0].t <= now + _EPS:
            piece = q.popleft()
            if piece.tag is not None:
                self.delivered = (piece.tag, piece.wire_start, piece.t)
                self.delivered_log.append(self.delivered)
            return piece
        return None

    def receive(self, now: float) -> bytes:
        """Everything due by ``now``, as it was sent (no baud check)."""
        out = bytearray()
        while (piece := self.pop_due(now)) is not None:
            out += piece.data
        return bytes(out)
