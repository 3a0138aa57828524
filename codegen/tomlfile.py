"""TOML input files read within a budget: a regular file, at most :data:`MAX_BYTES`, at most
:data:`MAX_KEYS` keys, :data:`MAX_KEY_PARTS` parts to a dotted key and :data:`MAX_DEPTH` levels
of brackets, each checked before the parser sees the text.

The checks come first because the parser's cost is not linear in the text: tomllib keeps the
whole prefix of a dotted key at every level, so one key of 100 000 parts (a 200 kB line) costs
memory quadratic in its length (tens of GB), and deep brackets exhaust the recursion limit. A
FIFO or a device (``/dev/zero``) is refused rather than read: it may never end.
"""

import os
import re
import stat
import tomllib
from pathlib import Path

from .errors import SpecError

__all__ = ["MAX_BYTES", "MAX_DEPTH", "MAX_KEYS", "MAX_KEY_PARTS", "check_shape", "read_toml"]

MAX_BYTES = 1 << 20  #: 1 MiB; the shipped rig specs are about 3 kB
MAX_KEYS = 10_000  #: ``key = value`` pairs; the shipped specs have about 80
MAX_KEY_PARTS = 16  #: parts of one dotted key or table header (``[sensors.gyro]`` has 2)
MAX_DEPTH = 16  #: nested ``[`` and ``{`` in a value

_STRINGS = re.compile(r'"""(?:\\.|[^\\])*?"""|\'\'\'.*?\'\'\'|"(?:\\.|[^"\\\n])*"|\'[^\'\n]*\'', re.DOTALL)
_COMMENT = re.compile(r"#[^\n]*")
_KEY = re.compile(r"(?:^|[{,])[ \t]*([^=\n{},\[\]]+?)[ \t]*=", re.MULTILINE)
_HEADER = re.compile(r"^[ \t]*\[\[?([^\]\n]*)\]", re.MULTILINE)


def check_shape(text, where):
    """Raise :class:`SpecError` if ``text`` exceeds a key, dotted-key or nesting limit.

    Strings (any quoting) and comments are blanked first, so dots and brackets inside them count
    for nothing; a quoted key part is one part.
    """
    bare = _COMMENT.sub("", _STRINGS.sub('""', text))
    keys = 0
    for m in _KEY.finditer(bare):
        keys += 1
        if keys > MAX_KEYS:
            raise SpecError(where, "<file>", f"more than {MAX_KEYS} keys")
        if m.group(1).count(".") + 1 > MAX_KEY_PARTS:
            raise SpecError(
                where, "<file>", f"a dotted key of more than {MAX_KEY_PARTS} parts: {m.group(1)[:40].strip()}…"
            )
    for m in _HEADER.finditer(bare):
        if m.group(1).count(".") + 1 > MAX_KEY_PARTS:
            raise SpecError(where, "<file>", f"a table header of more than {MAX_KEY_PARTS} parts")
    depth = 0
    for c in re.sub(r"^[ \t]*\[\[?[^\]\n]*\]\]?", "", bare, flags=re.MULTILINE):
        if c in "[{":
            depth += 1
            if depth > MAX_DEPTH:
                raise SpecError(where, "<file>", f"brackets nested more than {MAX_DEPTH} deep")
        elif c in "]}":
            depth = max(0, depth - 1)


def read_toml(path, max_bytes=MAX_BYTES):
    """The parsed TOML document at ``path``; :class:`SpecError` names the file and what is wrong."""
    p = Path(path)
    try:
        fd = os.open(p, os.O_RDONLY | os.O_NONBLOCK)  # a FIFO must not block the open itself
    except OSError as e:
        raise SpecError(p, "<file>", f"cannot read: {e.strerror}") from None
    if not stat.S_ISREG(os.fstat(fd).st_mode):
        os.close(fd)
        raise SpecError(p, "<file>", "not a regular file (a FIFO, a device or a directory is not read)")
    with os.fdopen(fd, "rb") as f:
        try:
            raw = f.read(max_bytes + 1)
        except OSError as e:
            raise SpecError(p, "<file>", f"cannot read: {e.strerror}") from None
    if len(raw) > max_bytes:
        raise SpecError(p, "<file>", f"larger than {max_bytes} bytes")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise SpecError(p, "<file>", f"not valid TOML: not UTF-8 ({e.reason} at byte {e.start})") from None
    check_shape(text, p)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise SpecError(p, "<file>", f"not valid TOML: {e}") from None
    except RecursionError:
        raise SpecError(p, "<file>", "not valid TOML: nested too deeply") from None
