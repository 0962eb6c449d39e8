"""Reading a YAML file strictly: UTF-8, valid syntax, a mapping, no key given twice.

Every file under ``assets/`` (profiles, priors, containers, categories, the catalogue) is read
through :func:`load_yaml`, which raises :class:`hms.core.errors.ConfigError` naming the file and
the line.
"""

from __future__ import annotations

import re
from pathlib import Path

import yaml

from hms.core.errors import ConfigError


class _DuplicateKeyError(yaml.YAMLError):
    pass


#: libyaml's parser where PyYAML has it (its wheels do), else PyYAML's own: the same nodes and
#: marks (a syntax error names the same line and column; some problem texts are shorter). A ci
#: ``hms run`` calls :func:`load_yaml` ~230 times (each stage's profile and the priors, containers
#: and categories it names): ``load_profile("ci")`` took 88-107 ms with the pure-Python parser and
#: 12-13 ms with libyaml's (docs/BENCHMARKS.md, "Reading YAML")
_SAFE_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


class _UniqueKeyLoader(_SAFE_LOADER):
    """A safe loader that refuses a key given twice in one mapping (plain PyYAML keeps the last)."""

    def construct_mapping(self, node, deep=False):
        if isinstance(node, yaml.MappingNode):
            seen: dict = {}
            for key_node, _ in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":
                    continue
                key = self.construct_object(key_node, deep=True)
                try:
                    first = seen.get(key)
                except TypeError:  # an unhashable key: SafeLoader's own error says so
                    continue
                line = key_node.start_mark.line + 1
                if first is not None:
                    raise _DuplicateKeyError(f"line {line}: key {key!r} is given twice (first on line {first}); "
                                             f"keep one (YAML would silently use the last)")
                seen[key] = line
        return super().construct_mapping(node, deep=deep)


def load_yaml(path: Path) -> dict:
    """Read a YAML mapping, raising ConfigError naming the file on any problem."""
    if not path.exists():
        raise ConfigError(f"file not found: {path}")
    try:
        raw = path.read_bytes()
    except OSError as e:
        raise ConfigError(f"cannot read {path}: {e.strerror or e}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        line = raw[: e.start].count(b"\n") + 1
        raise ConfigError(f"{path}: line {line}: not UTF-8 text (byte 0x{raw[e.start]:02x}); "
                          f"save the file as UTF-8") from None
    try:
        data = yaml.load(text, Loader=_UniqueKeyLoader)
    except _DuplicateKeyError as e:
        raise ConfigError(f"{path}: {e}") from None
    except yaml.YAMLError as e:  # PyYAML's text spans several lines: the line, column and problem in one
        mark = getattr(e, "problem_mark", None) or getattr(e, "context_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
        what = " ".join(x for x in (getattr(e, "problem", None), getattr(e, "context", None)) if x) or str(e)
        what = re.sub(r"\s*\n\s*", " ", what)
        raise ConfigError(f"cannot parse {path}: {where}{what} (fix the YAML syntax there)") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping at the top level, got {type(data).__name__}")
    return data
