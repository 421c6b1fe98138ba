"""A small YAML subset reader for calibration files, so PyYAML is not needed.

Handles what ROS ``camera_info`` and EuRoC/Kalibr ``sensor.yaml`` files use: block mappings
by indentation, block sequences (``- item``), flow sequences ``[1, 2, 3]`` (also spanning
lines), flow mappings ``{a: 1}``, comments, ``%YAML`` directives, ``---``, tags (``!!foo``,
ignored), quoted strings and plain scalars (numbers, true/false, null). Anything else raises
:class:`VOError`; it never raises another exception type.
"""

from __future__ import annotations

from pathlib import Path

from vo.errors import VOError

_MAX_DEPTH = 50


def parse_yaml(text: str, path: Path | None = None) -> object:
    """Parse ``text``; errors name ``path`` and the line."""
    lines = _logical_lines(text, path)
    if not lines:
        return {}
    value, pos = _block(lines, 0, lines[0][1], path, 0)
    if pos != len(lines):
        raise VOError(f"line {lines[pos][0]}: unexpected indentation", path)
    return value


def _strip_comment(s: str) -> str:
    quote = ""
    for i, ch in enumerate(s):
        if quote:
            if ch == quote:
                quote = ""
        elif ch in "'\"":
            quote = ch
        elif ch == "#" and (i == 0 or s[i - 1] in " \t"):
            return s[:i]
    return s


def _logical_lines(text: str, path: Path | None) -> list[tuple[int, int, str]]:
    """(line number, indent, content) with comments removed and flow collections joined."""
    out: list[tuple[int, int, str]] = []
    pending: tuple[int, int, str] | None = None
    depth = 0
    for lineno, raw in enumerate(text.splitlines(), start=1):
        if "\t" in raw[: len(raw) - len(raw.lstrip())]:
            raise VOError(f"line {lineno}: tab in indentation", path)
        s = _strip_comment(raw).rstrip()
        if pending is not None:
            pending = (pending[0], pending[1], pending[2] + " " + s.strip())
            depth += _bracket_balance(s)
            if depth <= 0:
                out.append(pending)
                pending, depth = None, 0
            continue
        st = s.strip()
        if not st or st.startswith("%") or st in ("---", "..."):
            continue
        indent = len(s) - len(s.lstrip())
        depth = _bracket_balance(st)
        if depth > 0:
            pending = (lineno, indent, st)
        else:
            out.append((lineno, indent, st))
            depth = 0
    if pending is not None:
        raise VOError(f"line {pending[0]}: unclosed [ or {{", path)
    return out


def _bracket_balance(s: str) -> int:
    n, quote = 0, ""
    for ch in s:
        if quote:
            if ch == quote:
                quote = ""
        elif ch in "'\"":
            quote = ch
        elif ch in "[{":
            n += 1
        elif ch in "]}":
            n -= 1
    return n


def _split_key(s: str) -> tuple[str, str] | None:
    """``key: rest`` -> (key, rest), or None when ``s`` is not a mapping entry."""
    quote = ""
    for i, ch in enumerate(s):
        if quote:
            if ch == quote:
                quote = ""
        elif ch in "'\"" and i == 0:
            quote = ch
        elif ch in "[{" and i == 0:
            return None
        elif ch == ":" and (i + 1 == len(s) or s[i + 1] == " "):
            key = s[:i].strip()
            if len(key) >= 2 and key[0] == key[-1] and key[0] in "'\"":
                key = key[1:-1]
            return key, s[i + 1:].strip()
    return None


def _block(lines: list[tuple[int, int, str]], pos: int, indent: int, path: Path | None,
           depth: int) -> tuple[object, int]:
    if depth > _MAX_DEPTH:
        raise VOError(f"line {lines[pos][0]}: nested too deeply", path)
    lineno, ind, s = lines[pos]
    if s.startswith("- ") or s == "-":
        return _seq(lines, pos, ind, path, depth)
    if _split_key(s) is not None:
        return _map(lines, pos, ind, path, depth)
    if pos + 1 < len(lines) and lines[pos + 1][1] >= ind:
        raise VOError(f"line {lineno}: expected 'key: value'", path)
    return _scalar_or_flow(s, lineno, path, depth), pos + 1


def _value_after(lines: list[tuple[int, int, str]], pos: int, indent: int, rest: str,
                 path: Path | None, depth: int) -> tuple[object, int]:
    """The value of an entry whose inline text is ``rest``; nested block if it is empty."""
    lineno = lines[pos][0]
    rest = _drop_tag(rest)
    if rest:
        return _scalar_or_flow(rest, lineno, path, depth), pos + 1
    nxt = pos + 1
    if nxt < len(lines) and (lines[nxt][1] > indent or
                             (lines[nxt][1] == indent and lines[nxt][2].startswith("-"))):
        return _block(lines, nxt, lines[nxt][1], path, depth + 1)
    return None, nxt


def _map(lines: list[tuple[int, int, str]], pos: int, indent: int, path: Path | None,
         depth: int) -> tuple[dict, int]:
    out: dict[str, object] = {}
    while pos < len(lines):
        lineno, ind, s = lines[pos]
        if ind < indent:
            break
        if ind > indent:
            raise VOError(f"line {lineno}: unexpected indentation", path)
        kv = _split_key(s)
        if kv is None:
            raise VOError(f"line {lineno}: expected 'key: value'", path)
        key, rest = kv
        value, pos = _value_after(lines, pos, indent, rest, path, depth)
        out[key] = value
    return out, pos


def _seq(lines: list[tuple[int, int, str]], pos: int, indent: int, path: Path | None,
         depth: int) -> tuple[list, int]:
    out: list[object] = []
    while pos < len(lines):
        lineno, ind, s = lines[pos]
        if ind < indent or not (s.startswith("- ") or s == "-"):
            if ind > indent:
                raise VOError(f"line {lineno}: unexpected indentation", path)
            break
        if ind > indent:
            raise VOError(f"line {lineno}: unexpected indentation", path)
        item = s[1:].strip()
        if item and _split_key(item) is not None:
            # "- key: value" opens a mapping whose further keys are indented past the dash.
            sub_indent = ind + (len(s) - len(s[1:].lstrip()))
            lines[pos] = (lineno, sub_indent, item)
            value, pos = _map(lines, pos, sub_indent, path, depth + 1)
        else:
            value, pos = _value_after(lines, pos, ind, item, path, depth)
        out.append(value)
    return out, pos


def _drop_tag(s: str) -> str:
    while s.startswith("!"):
        parts = s.split(None, 1)
        s = parts[1] if len(parts) > 1 else ""
    return s


def _scalar_or_flow(s: str, lineno: int, path: Path | None, depth: int) -> object:
    s = _drop_tag(s.strip())
    if s.startswith(("[", "{")):
        value, end = _flow(s, 0, lineno, path, depth)
        if s[end:].strip():
            raise VOError(f"line {lineno}: text after a closing bracket", path)
        return value
    return _scalar(s, lineno, path)


def _flow(s: str, i: int, lineno: int, path: Path | None, depth: int) -> tuple[object, int]:
    if depth > _MAX_DEPTH:
        raise VOError(f"line {lineno}: nested too deeply", path)
    opening = s[i]
    closing = "]" if opening == "[" else "}"
    items: list[object] = []
    mapping: dict[str, object] = {}
    i += 1
    while True:
        while i < len(s) and s[i] in " ,":
            i += 1
        if i >= len(s):
            raise VOError(f"line {lineno}: missing {closing!r}", path)
        if s[i] == closing:
            return (items if opening == "[" else mapping), i + 1
        if s[i] in "]}":
            raise VOError(f"line {lineno}: mismatched {s[i]!r}", path)
        if s[i] in "[{":
            value, i = _flow(s, i, lineno, path, depth + 1)
            if opening == "{":
                raise VOError(f"line {lineno}: collection used as a mapping key", path)
            items.append(value)
            continue
        j = i
        quote = ""
        while j < len(s):
            ch = s[j]
            if quote:
                if ch == quote:
                    quote = ""
            elif ch in "'\"" and j == i:
                quote = ch
            elif ch in ",]}" or ch in "[{":
                break
            j += 1
        token = s[i:j].strip()
        i = j
        if opening == "{":
            kv = _split_key(token)
            if kv is None:
                raise VOError(f"line {lineno}: expected 'key: value' in {{...}}", path)
            key, rest = kv
            if not rest and i < len(s) and s[i] in "[{":
                value, i = _flow(s, i, lineno, path, depth + 1)
            else:
                value = _scalar(rest, lineno, path)
            mapping[key] = value
        else:
            items.append(_scalar(token, lineno, path))


def _scalar(s: str, lineno: int, path: Path | None) -> object:
    s = s.strip()
    if len(s) >= 2 and s[0] == s[-1] and s[0] in "'\"":
        return s[1:-1]
    if s[:1] in ("'", '"'):
        raise VOError(f"line {lineno}: unterminated quoted string", path)
    low = s.lower()
    if low in ("", "~", "null"):
        return None
    if low == "true":
        return True
    if low == "false":
        return False
    try:
        return int(s)
    except ValueError:
        pass
    try:
        return float(s)
    except ValueError:
        return s
