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


def check_output(path: str | Path, option: str, *, overwrite: bool = False) -> None:
    """Refuse an output path before a run starts (so that a run on real robots does not fail,
    or silently replace a file, at its end): InputError naming the option, the path and what
    is wrong. One rule for every output: an existing file is refused unless ``overwrite``
    (the commands' ``--overwrite``). Whether a new file can be made is tried, not guessed
    from permission bits (they say yes to root on a read-only file system such as /sys): a
    probe file is created and removed at once."""
    import errno
    import os

    from p3dx.errors import InputError

    p = Path(path)
    where = f"{option} {path}"
    if p.is_dir():
        raise InputError(f"{where}: is a folder; expected a file to write")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        # the nearest ancestor that exists says what is wrong: a file where a folder should
        # be, or a folder missing
        ancestor = parent
        while not ancestor.exists() and ancestor != ancestor.parent:
            ancestor = ancestor.parent
        if ancestor.exists() and not ancestor.is_dir():
            raise InputError(f"{where}: {ancestor} is a file, not a folder")
        raise InputError(f"{where}: the folder {parent} does not exist")
    if p.exists():
        if not overwrite:
            raise InputError(f"{where}: the file exists; not replacing it (--overwrite "
                             "replaces it)")
        try:
            with open(p, "ab"):  # can it be written? (appending nothing changes nothing)
                pass
        except OSError as exc:
            raise InputError(f"{where}: cannot write this file "
                             f"({exc.strerror or exc})") from None
        return
    try:
        fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
    except FileExistsError:  # made between the two looks: someone else's now
        raise InputError(f"{where}: the file exists; not replacing it") from None
    except OSError as exc:
        reason = exc.strerror or str(exc)
        if exc.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
            reason = f"{reason}: no file can be made in {parent}"
        raise InputError(f"{where}: cannot create this file ({reason})") from None
    os.close(fd)
    os.unlink(p)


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
