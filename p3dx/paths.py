"""Where the bundled fixtures (params, missions, protocol vectors) live."""

from __future__ import annotations

from pathlib import Path


def fixtures_dir() -> Path:
    """The fixtures folder: the repository's in a checkout, else the installed copy."""
    here = Path(__file__).resolve().parent
    repo = here.parent / "fixtures"
    if repo.is_dir():
        return repo
    from importlib.resources import files

    return Path(str(files("p3dx.fixtures")))


def fixture(*parts: str) -> Path:
    return fixtures_dir().joinpath(*parts)


def read_yaml(path: str | Path, error: type[Exception], what: str) -> tuple[object, Path]:
    """Parse a YAML file with the project's limits (`p3dx.safe_yaml`); a missing, binary,
    oversized or bad file raises ``error`` with one line naming the file (and the line)."""
    from p3dx.safe_yaml import load_file

    return load_file(path, error, what)


def check_output(path: str | Path, option: str) -> None:
    """Refuse an output path that cannot be written, before a run starts (so a run on real
    robots does not fail at its end); InputError naming the option and the path."""
    import os

    from p3dx.errors import InputError

    p = Path(path)
    if p.is_dir():
        raise InputError(f"{option} {path}: is a folder; expected a file to write")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise InputError(f"{option} {path}: the folder {parent} does not exist")
    if p.exists() and not os.access(p, os.W_OK):
        raise InputError(f"{option} {path}: cannot write this file (permission denied)")
    if not p.exists() and not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"{option} {path}: cannot create a file in {parent} "
                         f"(permission denied)")


def bundled_missions() -> list[str]:
    """Names of the bundled missions (``p3dx run NAME``)."""
    return sorted(p.stem for p in fixture("missions").glob("*.yaml"))


def mission_file(given: str) -> Path:
    """The mission file ``given`` names: a path, else the bundled mission of that name. Neither:
    InputError with the closest bundled names (a typo such as ``sim-circel`` is the usual
    cause) and how to list them all."""
    import difflib

    from p3dx.errors import InputError

    path = Path(given)
    if path.exists():
        return path
    bundled = fixture("missions", given if given.endswith(".yaml") else given + ".yaml")
    if bundled.exists():
        return bundled
    close = difflib.get_close_matches(path.name.removesuffix(".yaml"), bundled_missions(),
                                      n=3, cutoff=0.5)
    hint = f"; did you mean {' or '.join(close)}?" if close else ""
    raise InputError(f"{given}: no such mission file, and no bundled mission of that name{hint} "
                     f"(p3dx run --list shows the bundled missions)")
