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
    """Parse a YAML file; a missing file or bad YAML raises ``error`` with one line naming the
    file (and the line, where YAML knows it)."""
    import yaml

    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise error(f"{p}: cannot read the {what} ({exc.strerror})") from None
    try:
        return yaml.safe_load(text), p
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f":{mark.line + 1}" if mark is not None else ""
        raise error(f"{p}{where}: not valid YAML ({getattr(exc, 'problem', exc)})") from None
