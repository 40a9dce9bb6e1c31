"""A wall clock that is off, for the network tests: a process started with this directory
on PYTHONPATH and ``P3DX_TEST_CLOCK_OFFSET_S=0.3`` reads ``time.time()`` (and ``time_ns``)
0.3 s ahead, as on a computer whose clock is off; the monotonic clock is left alone, as NTP
leaves it. (libfaketime 0.9.10, Debian's, makes Python's ``time.sleep`` fail with EINVAL
when the monotonic clock is left alone, and hangs its waits when it is not.)"""

import os
import time

_offset = float(os.environ.get("P3DX_TEST_CLOCK_OFFSET_S", "0") or 0)
if _offset:
    _time, _time_ns = time.time, time.time_ns
    _offset_ns = int(round(_offset * 1e9))

    def _shifted() -> float:
        return _time() + _offset

    def _shifted_ns() -> int:
        return _time_ns() + _offset_ns

    time.time = _shifted
    time.time_ns = _shifted_ns
