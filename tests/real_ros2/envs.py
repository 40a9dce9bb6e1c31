"""Python 3.12 virtual environments with real ROS 2 (rclpy + rmw_fastrtps_cpp) for the tests.

ROS 2 Jazzy and Kilted are on the package registry as ``ros-<distro>-*`` wheels (rclpy, the
RMWs, the message packages) built for Python 3.12. `environment` makes one venv per
distribution under ``~/.cache/p3dx-ros2-envs/<distro>-<key>`` (``P3DX_ROS2_ENVS`` elsewhere),
``key`` being a hash of the pinned requirements (``requirements-<distro>.txt``, a full freeze)
and the interpreter's version, so a changed pin makes a new one. It is built once with pip from
the registry (about a minute per distribution on a 2-core machine), under a lock so that two test
workers do not build it at once, and marked complete only after pip succeeded.

The interpreter: ``P3DX_ROS2_PYTHON`` if set, else ``python3.12`` on the PATH, else pyenv's
3.12. Without one the tests fail, naming what is missing (they are not skipped).
"""

from __future__ import annotations

import fcntl
import glob
import hashlib
import os
import shutil
import subprocess
from pathlib import Path

HERE = Path(__file__).resolve().parent
DISTROS = ("jazzy", "kilted")
STAMP = "complete"


def requirements(distro: str) -> Path:
    return HERE / f"requirements-{distro}.txt"


def _is_312(python: str) -> bool:
    try:
        done = subprocess.run([python, "-c", "import sys; print(sys.version_info[:2])"],
                              capture_output=True, text=True, timeout=30)
    except OSError:
        return False
    return done.returncode == 0 and done.stdout.strip() == "(3, 12)"


def python312() -> str:
    """The Python 3.12 interpreter the ROS 2 wheels are built for (the first that runs:
    ``P3DX_ROS2_PYTHON``, ``python3.12`` on the PATH, pyenv's 3.12)."""
    candidates = [os.environ.get("P3DX_ROS2_PYTHON", "").strip(),
                  shutil.which("python3.12") or ""]
    for home in (os.environ.get("PYENV_ROOT", ""), os.path.expanduser("~/.pyenv")):
        if home:
            candidates += sorted(glob.glob(os.path.join(home, "versions", "3.12*", "bin",
                                                        "python")), reverse=True)
    for python in filter(None, candidates):
        if _is_312(python):
            return python
    raise RuntimeError("the real ROS 2 tests need Python 3.12 (the ros-jazzy-*/ros-kilted-* "
                       "wheels are built for it): put python3.12 on the PATH, install it with "
                       "pyenv, or set P3DX_ROS2_PYTHON (tried: "
                       + ", ".join(filter(None, candidates)) + ")")


def _key(python: str, distro: str) -> str:
    version = subprocess.run([python, "-c", "import sys; print(sys.version)"], check=True,
                             capture_output=True, text=True).stdout
    digest = hashlib.sha256(requirements(distro).read_bytes() + version.encode())
    return digest.hexdigest()[:16]


def cache_root() -> Path:
    return Path(os.environ.get("P3DX_ROS2_ENVS", "~/.cache/p3dx-ros2-envs")).expanduser()


def environment(distro: str) -> Path:
    """The interpreter of ``distro``'s environment, built if it is not there yet."""
    python = python312()
    root = cache_root()
    root.mkdir(parents=True, exist_ok=True)
    env = root / f"{distro}-{_key(python, distro)}"
    interpreter = env / "bin" / "python"
    with open(root / f"{distro}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # one builder at a time; the others wait, then reuse
        if (env / STAMP).exists():
            return interpreter
        if env.exists():
            shutil.rmtree(env)  # a build that did not finish
        subprocess.run([python, "-m", "venv", str(env)], check=True)
        result = subprocess.run(
            [str(interpreter), "-m", "pip", "install", "-q", "--disable-pip-version-check",
             "-r", str(requirements(distro))], capture_output=True, text=True)
        if result.returncode != 0:
            raise RuntimeError(f"pip could not build the ROS 2 {distro} environment in {env}:\n"
                               f"{result.stderr[-3000:]}")
        (env / STAMP).write_text("built from " + requirements(distro).name + "\n")
    return interpreter
