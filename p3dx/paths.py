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
