"""The one YAML loader for every YAML the project reads: missions, params, daemon and fleet
configs, worlds, and mission text from the network.

PyYAML's ``safe_load`` is safe against code execution, not against size: a 1 kB file of
nested aliases expands to a billion nodes (an "alias bomb"), 5000 nested brackets overflow the
composer's recursion, and a 400-digit integer later overflows ``float()``. This loader refuses
them while it reads, with one line naming the source and the limit:

* the text: at most ``max_bytes`` (files are checked by size before they are read), UTF-8;
* nesting depth at most `MAX_DEPTH`;
* nodes at most ``max_nodes``, counting what aliases expand to (an alias to a subtree of n
  nodes counts n), so walking or printing the loaded value is bounded too;
* integers at most `MAX_INT_DIGITS` digits, strings at most `MAX_SCALAR_CHARS` characters.

It reads ``1e-5`` as a float, as YAML 1.2 does (1.1 wants ``1.0e-5``).

`quote` shortens a value for an error message, so that no message quotes a huge value whole.
"""

from __future__ import annotations

import re
import reprlib
from pathlib import Path
from typing import Any

import yaml

__all__ = ["MAX_DEPTH", "MAX_FILE_BYTES", "MAX_NODES", "Loader", "YamlLimitError", "load",
           "load_file", "quote"]

#: the largest YAML file the project reads (the bundled missions are 1–3 kB; a 1000-point
#: polyline is 30 kB)
MAX_FILE_BYTES = 1024 * 1024
MAX_NODES = 100_000
MAX_DEPTH = 64
MAX_INT_DIGITS = 30
MAX_SCALAR_CHARS = 100_000
#: characters of a value quoted in an error message
QUOTE_CHARS = 60


class YamlLimitError(yaml.YAMLError):
    """The text breaks one of the loader's limits (the message says which, ``line`` where)."""

    def __init__(self, line: int, problem: str) -> None:
        super().__init__(f"line {line}: {problem}")
        self.line = line
        self.problem = problem


class Loader(yaml.SafeLoader):
    """SafeLoader with limits on depth, expanded nodes, integer and string sizes."""

    max_nodes = MAX_NODES

    def __init__(self, stream: Any) -> None:
        super().__init__(stream)
        self._depth = 0
        self._nodes = 0
        self._sizes: dict[int, int] = {}  # id(node) -> nodes in its subtree

    def compose_node(self, parent: Any, index: Any) -> Any:
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            node = super().compose_node(parent, index)
            # An alias repeats its anchor's subtree: count it again, so that a bomb of
            # nested aliases is stopped while it is read, not after it was expanded.
            self._count(self._sizes.get(id(node), 1), event.start_mark)
            return node
        self._depth += 1
        if self._depth > MAX_DEPTH:
            mark = self.peek_event().start_mark
            raise YamlLimitError(mark.line + 1, f"nested deeper than {MAX_DEPTH} levels")
        before = self._nodes
        start = self.peek_event().start_mark
        self._count(1, start)
        node = super().compose_node(parent, index)
        self._depth -= 1
        self._sizes[id(node)] = self._nodes - before
        if isinstance(node, yaml.ScalarNode) and len(node.value) > MAX_SCALAR_CHARS:
            raise YamlLimitError(start.line + 1,
                                 f"a value longer than {MAX_SCALAR_CHARS} characters")
        return node

    def _count(self, n: int, mark: Any) -> None:
        self._nodes += n
        if self._nodes > self.max_nodes:
            raise YamlLimitError(mark.line + 1, f"more than {self.max_nodes} values (counting "
                                 f"what aliases repeat)")

    def construct_yaml_int(self, node: Any) -> int:
        digits = sum(c.isdigit() for c in str(node.value))
        if digits > MAX_INT_DIGITS:
            raise YamlLimitError(node.start_mark.line + 1, f"an integer of {digits} digits "
                                 f"(at most {MAX_INT_DIGITS})")
        return super().construct_yaml_int(node)  # type: ignore[no-any-return]


Loader.add_constructor("tag:yaml.org,2002:int", Loader.construct_yaml_int)
Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?[0-9][0-9_]*(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)


def _problem(source: str, exc: yaml.YAMLError) -> str:
    """``file:line: what``, as compilers say it."""
    if isinstance(exc, YamlLimitError):
        return f"{source}:{exc.line}: {exc.problem}"
    mark = getattr(exc, "problem_mark", None)
    where = f":{mark.line + 1}" if mark is not None else ""
    return f"{source}{where}: not valid YAML ({getattr(exc, 'problem', None) or exc})"


def load(text: str, source: str, error: type[Exception] = ValueError, *,
         max_bytes: int = MAX_FILE_BYTES, max_nodes: int = MAX_NODES) -> Any:
    """Parse YAML ``text`` within the limits; ``error("<source>: what is wrong")`` if not."""
    if len(text) > max_bytes:
        raise error(f"{source}: {len(text)} characters of YAML, more than the {max_bytes} "
                    f"allowed")
    loader = Loader(text)
    loader.max_nodes = max_nodes
    try:
        return loader.get_single_data()
    except yaml.YAMLError as exc:
        raise error(_problem(source, exc)) from None
    except RecursionError:  # a limit above should come first; never a traceback
        raise error(f"{source}: nested too deeply") from None
    finally:
        loader.dispose()


def read_text(path: str | Path, error: type[Exception], what: str,
              max_bytes: int = MAX_FILE_BYTES) -> tuple[str, Path]:
    """The UTF-8 text of a file of at most ``max_bytes``; ``error`` naming the file if not."""
    p = Path(path)
    try:
        with p.open("rb") as f:
            raw = f.read(max_bytes + 1)
    except IsADirectoryError:
        raise error(f"{p}: cannot read the {what}: it is a directory") from None
    except OSError as exc:
        raise error(f"{p}: cannot read the {what} ({exc.strerror or exc})") from None
    if len(raw) > max_bytes:
        raise error(f"{p}: the {what} is larger than {max_bytes // 1024} KiB: not a "
                    f"{what} this program reads")
    if b"\0" in raw:
        raise error(f"{p}: the {what} is binary, not YAML text")
    try:
        return raw.decode("utf-8"), p
    except UnicodeDecodeError as exc:
        raise error(f"{p}: the {what} is not UTF-8 text (byte {exc.start}: "
                    f"{raw[exc.start:exc.start + 1]!r})") from None


def load_file(path: str | Path, error: type[Exception], what: str) -> tuple[Any, Path]:
    """Read and parse a YAML file within the limits; ``error`` names the file (and line)."""
    text, p = read_text(path, error, what)
    return load(text, str(p), error), p


_REPR = reprlib.Repr()
_REPR.maxlevel, _REPR.maxdict, _REPR.maxlist, _REPR.maxtuple = 3, 4, 6, 6
_REPR.maxstring, _REPR.maxlong, _REPR.maxother = QUOTE_CHARS, 24, QUOTE_CHARS


def quote(value: Any, limit: int = QUOTE_CHARS) -> str:
    """``repr(value)`` for an error message, at most about ``limit`` characters: containers,
    strings and integers are shortened without building their whole repr (an aliased
    structure may be huge)."""
    text = _REPR.repr(value)
    return text if len(text) <= limit else text[: limit - 4] + "…" + text[-3:]
