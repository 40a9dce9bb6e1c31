"""One emulated robot for the network tests: ``python netns_robot.py PORT X,Y,YAW_DEG FILE``.

The robot `p3dx emulate` serves (the same `p3dx.emulator.Server`), on TCP 127.0.0.1:PORT
of the namespace it runs in, with its axle centre at X, Y, YAW_DEG, and what a test needs
to judge the fleet from outside the network: FILE gets, as JSON lines every 50 ms, the
robot's true state at each SIP (``{"t": wall s, "s": [x, y, yaw, v, w]}``) and each command
as its firmware received it (``{"t": wall s, "cmd": "E_STOP"}``), on this computer's real
clock (the daemon's may be made off; this process's never is). Prints ``ready``.
"""

from __future__ import annotations

import json
import math
import signal
import sys
import threading
from pathlib import Path

from p3dx.emulator import RobotSpec, Server
from p3dx.tools.bench_fleet import RecordingWorld


def main(port: int, pose: tuple[float, float, float], out: Path) -> None:
    world = RecordingWorld([RobotSpec(name="robot1", pose=pose)])
    server = Server(world, tcp_base=port, host="127.0.0.1")
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: (stop.set(), server.stop()))
    signal.signal(signal.SIGINT, lambda *_: (stop.set(), server.stop()))

    def flush() -> None:
        done_truth = done_cmds = 0
        with open(out, "a") as f:
            while True:
                quit_ = stop.wait(0.05)
                truth, cmds = world.truth[0], world.commands[0]
                n, m = len(truth), len(cmds)
                for t, s in truth[done_truth:n]:
                    f.write(json.dumps({"t": t, "s": [round(float(v), 5) for v in s]}) + "\n")
                for t, name, _fields in cmds[done_cmds:m]:
                    if name not in ("PULSE", "VEL2", "VEL", "RVEL"):
                        f.write(json.dumps({"t": t, "cmd": name}) + "\n")
                done_truth, done_cmds = n, m
                f.flush()
                if quit_:
                    return

    writer = threading.Thread(target=flush, daemon=True)
    writer.start()
    print("ready", flush=True)
    try:
        server.serve_forever()
    finally:
        stop.set()
        writer.join(2.0)
        server.close()


if __name__ == "__main__":
    x, y, yaw = (float(v) for v in sys.argv[2].split(","))
    main(int(sys.argv[1]), (x, y, math.radians(yaw)), Path(sys.argv[3]))
