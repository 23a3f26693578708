"""Blend-shape names: one spelling-insensitive form, so that every head and every capture
app's column names meet (``eyeBlinkLeft``, ``EyeBlinkLeft``, ``eyeBlink_L`` are one shape)."""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping

__all__ = ["canonical_name", "mirror_name_of", "resolve_names"]

_SEP = re.compile(r"[\s_\-.]+")


def canonical_name(name: str) -> str:
    """Lower case, separators dropped, a trailing ``left``/``right`` side written ``l``/``r``.

    >>> canonical_name("eyeBlink_L"), canonical_name("EyeBlinkLeft")
    ('eyeblinkl', 'eyeblinkl')
    """
    s = _SEP.sub("", str(name)).lower()
    for word, side in (("left", "l"), ("right", "r")):
        if s.endswith(word):
            return s[: -len(word)] + side
    return s


def mirror_name_of(canonical: str, known: Iterable[str]) -> str | None:
    """The other side of a sided canonical name if it is in ``known``, else ``None``."""
    known = set(known)
    for a, b in (("l", "r"), ("r", "l")):
        if canonical.endswith(a) and canonical[:-1] + b in known:
            return canonical[:-1] + b
    return None


def resolve_names(wanted: Iterable[str], table: Mapping[str, str]) -> tuple[str, ...] | None:
    """The head's shapes for a group of wanted names (``table``: canonical → head name).

    An unsided name the head only has per side (``browInnerUp`` on a head with
    ``browInnerUp_L`` / ``_R``) stands for both sides. ``None`` if any name is missing.
    """
    out: list[str] = []
    for name in wanted:
        c = canonical_name(name)
        if c in table:
            out.append(table[c])
        elif c + "l" in table and c + "r" in table:
            out.extend((table[c + "l"], table[c + "r"]))
        else:
            return None
    return tuple(dict.fromkeys(out))
