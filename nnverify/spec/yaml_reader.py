"""Reading property files: their text, bounded, and a YAML reader that no file can make expensive.

:func:`read_text` gives a property file's text or a PropertyError naming the file (missing,
unreadable, larger than :data:`MAX_FILE_BYTES`, not UTF-8). :func:`load_yaml` builds a YAML document
from PyYAML's parser events (libyaml's parser when present) in one loop, without recursion, so that
no nesting exhausts the stack and no alias expansion is ever copied; :func:`show` renders a value in
a short, bounded form for messages.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

from nnverify.errors import PropertyError

MAX_FILE_BYTES = 64 << 20  #: property files (YAML and VNN-LIB) larger than this are refused
MAX_VALUES = 10_000_000  #: input bounds and conditions read from one file, after aliases and defaults


def read_text(path) -> str:
    """The text of a property file, or a PropertyError naming it: missing, unreadable, too large or
    not UTF-8 (a byte-order mark is allowed). A ``.gz`` file is decompressed (at most MAX_FILE_BYTES
    of it)."""
    path = Path(path)
    try:
        if path.suffix.lower() == ".gz":
            import gzip

            with gzip.open(path, "rb") as f:
                data = f.read(MAX_FILE_BYTES + 1)
        else:
            with open(path, "rb") as f:
                data = f.read(MAX_FILE_BYTES + 1)
    except FileNotFoundError:
        raise PropertyError(f"{path}: no such file") from None
    except (OSError, EOFError) as e:  # gzip.BadGzipFile is an OSError; a truncated file an EOFError
        raise PropertyError(f"{path}: cannot read the file ({getattr(e, 'strerror', None) or e})") from None
    if len(data) > MAX_FILE_BYTES:
        raise PropertyError(f"{path}: the file is larger than {MAX_FILE_BYTES} bytes, the most a property "
                            "file may hold (nnverify.spec.yaml_reader.MAX_FILE_BYTES)")
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        line = data.count(b"\n", 0, e.start) + 1
        raise PropertyError(f"{path}:{line}: not UTF-8 text (byte 0x{data[e.start]:02x}); save the file "
                            "as UTF-8") from None


def show(v, depth: int = 1, limit: int = 60) -> str:
    """A short, bounded rendering of a value read from a file (a YAML alias can make a value whose
    full ``repr`` would not fit in memory)."""
    if isinstance(v, dict):
        if depth == 0:
            return "{...}"
        items = [f"{show(k, 0)}: {show(x, depth - 1)}" for k, x in list(v.items())[:4]]
        return "{" + ", ".join(items + ["..."] * (len(v) > 4)) + "}"
    if isinstance(v, (list, tuple)):
        if depth == 0:
            return "[...]"
        items = [show(x, depth - 1) for x in v[:6]]
        return "[" + ", ".join(items + ["..."] * (len(v) > 6)) + "]"
    if isinstance(v, str):
        return repr(v) if len(v) <= limit else repr(v[:limit]) + "..."
    if isinstance(v, (bool, int, float)) or v is None:
        text = repr(v)
        return text if len(text) <= limit else text[:limit] + "..."
    return f"a {type(v).__name__}"


# ---- the YAML reader: PyYAML's parser (libyaml's when present), the document built here ----
#
# The document is built from the parser's events in one loop, without recursion, so that no nesting
# exhausts the stack, and about seven times faster than PyYAML's composer and constructor. Scalars
# follow the YAML 1.2 core schema: ``1e3`` and ``.5`` are floats (YAML 1.1 wants a dot and a signed
# exponent), only ``true``/``false`` are booleans (YAML 1.1 also reads ``on``, ``off``, ``yes``, ``no``,
# words a file uses as names), ``1_000`` and ``1:30`` are strings. Mappings keep their line, refuse a
# key given twice, and take merge keys (``<<: *base``, explicit keys override merged ones).


class _Map(dict):
    line = 0


_INT = re.compile(r"[-+]?[0-9]+|0o[0-7]+|0x[0-9a-fA-F]+")
_FLOAT = re.compile(r"[-+]?(?:\.[0-9]+|[0-9]+(?:\.[0-9]*)?)(?:[eE][-+]?[0-9]+)?")
_WORDS = {**dict.fromkeys(("true", "True", "TRUE"), True), **dict.fromkeys(("false", "False", "FALSE"), False),
          **dict.fromkeys(("null", "Null", "NULL", "~", ""), None),
          **{s + w: float(s + "inf") for s in ("", "+", "-") for w in (".inf", ".Inf", ".INF")},
          **dict.fromkeys((".nan", ".NaN", ".NAN"), math.nan)}
_TAG = "tag:yaml.org,2002:"
_KEY, _MERGE = object(), object()  # a mapping waiting for its next key; the key <<


def _plain(v):
    """A plain (unquoted, untagged) scalar, resolved as YAML 1.2's core schema says."""
    if v in _WORDS:
        return _WORDS[v]
    if v[0] in "0123456789+-.":
        if _INT.fullmatch(v):
            return int(v, 0) if v[:2] in ("0o", "0x") else int(v) if len(v) < 300 else float(v)
        if _FLOAT.fullmatch(v):
            return float(v)
    return v


def _scalar(ev, where):
    tag = ev.tag
    if tag is None:
        return _plain(ev.value) if ev.implicit[0] else ev.value
    if tag in ("!", _TAG + "str"):
        return ev.value
    kind = tag[len(_TAG):] if tag.startswith(_TAG) else None
    value = _plain(ev.value)
    if kind == "int" and isinstance(value, int) and not isinstance(value, bool) or \
            kind == "float" and isinstance(value, (int, float)) and not isinstance(value, bool) or \
            kind == "bool" and isinstance(value, bool) or kind == "null" and value is None:
        return float(value) if kind == "float" else value
    raise PropertyError(f"{where}:{ev.start_mark.line + 1}: the tag {tag} is not supported here "
                        f"(on {show(ev.value)})")


def _parser():
    """PyYAML's event parser: libyaml's when present."""
    import yaml

    return getattr(yaml, "CBaseLoader", yaml.BaseLoader)


def load_yaml(path):
    """The YAML document of a file (None when empty), built as described above."""
    import yaml  # here, not at the top: a run on VNN-LIB files never pays for it

    text = read_text(path)
    try:
        return _build(_parser()(text).get_event, path)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        line = f":{mark.line + 1}" if mark else ""
        raise PropertyError(f"{path}{line}: not valid YAML ({getattr(e, 'problem', None) or e})") from None


def _build(next_event, path):
    import yaml

    anchors, open_anchors = {}, set()
    stack = []  # [list] or [mapping, pending key or _KEY, its merge sources, explicit keys]
    root, documents, merged = None, 0, 0
    while True:
        ev = next_event()
        kind = type(ev)
        if kind is yaml.ScalarEvent:
            value = _scalar(ev, path)
        elif kind is yaml.AliasEvent:
            if ev.anchor not in anchors:
                raise PropertyError(f"{path}:{ev.start_mark.line + 1}: the alias *{ev.anchor} names no anchor")
            if ev.anchor in open_anchors:
                raise PropertyError(f"{path}:{ev.start_mark.line + 1}: the alias *{ev.anchor} is inside what it names")
            value = anchors[ev.anchor]
        elif kind is yaml.SequenceStartEvent or kind is yaml.MappingStartEvent:
            if ev.tag not in (None, "!", _TAG + ("seq" if kind is yaml.SequenceStartEvent else "map")):
                raise PropertyError(f"{path}:{ev.start_mark.line + 1}: the tag {ev.tag} is not supported here")
            if kind is yaml.SequenceStartEvent:
                stack.append([[]])
            else:
                m = _Map()
                m.line = ev.start_mark.line + 1
                stack.append([m, _KEY, [], set()])
            if ev.anchor:
                anchors[ev.anchor] = stack[-1][0]
                open_anchors.add(ev.anchor)
            stack[-1].append(ev.anchor)
            continue
        elif kind is yaml.SequenceEndEvent or kind is yaml.MappingEndEvent:
            frame = stack.pop()
            value = frame[0]
            if kind is yaml.MappingEndEvent:
                for source in frame[2]:  # explicit keys win over merged ones, the first merged over the next
                    merged += len(source)
                    if merged > MAX_VALUES:
                        raise PropertyError(f"{path}:{value.line}: merge keys (<<) copy more than {MAX_VALUES} "
                                            "keys in this file")
                    for k, v in source.items():
                        value.setdefault(k, v)
            open_anchors.discard(frame[-1])
        elif kind is yaml.DocumentStartEvent:
            documents += 1
            if documents > 1:
                raise PropertyError(f"{path}:{ev.start_mark.line + 1}: a second YAML document; a property file "
                                    "holds one")
            continue
        elif kind is yaml.StreamEndEvent:
            return root
        else:
            continue
        if kind is yaml.ScalarEvent and ev.anchor:
            anchors[ev.anchor] = value
        if not stack:
            root = value
            continue
        frame = stack[-1]
        container = frame[0]
        if type(container) is list:
            container.append(value)
        elif frame[1] is _KEY:
            line = ev.start_mark.line + 1
            if kind is yaml.ScalarEvent and ev.value == "<<" and ev.tag is None and ev.implicit[0]:
                frame[1] = (_MERGE, line)
                continue
            try:
                hash(value)
            except TypeError:
                raise PropertyError(f"{path}:{line}: a mapping key must be a name or a number, got "
                                    f"{show(value)}") from None
            if value in frame[3]:
                raise PropertyError(f"{path}:{line}: the key {show(value)} appears twice")
            frame[3].add(value)
            frame[1] = (value, line)
        else:
            key, line = frame[1]
            frame[1] = _KEY
            if key is _MERGE:
                sources = value if isinstance(value, list) else [value]
                if not all(isinstance(v, dict) for v in sources):
                    raise PropertyError(f"{path}:{line}: a merge key (<<) takes a mapping or a list of mappings, "
                                        f"got {show(value)}")
                frame[2].extend(sources)
            else:
                container[key] = value
