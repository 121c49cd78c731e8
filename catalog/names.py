"""Validation of the names users give to datasets, artifacts, tags and metadata keys.

Names end up in file names, SQL parameters and references (``dataset/name@tag``), so they
are restricted to a conservative alphabet: letters, digits, ``_``, ``-``, ``.`` and ``+``,
starting with a letter, digit or ``_``, at most 200 characters, never containing ``..``.
That excludes path separators, traversal, whitespace, control characters, quotes and ``@``.
"""

from __future__ import annotations

import re

from .errors import InvalidNameError

_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.+-]{0,199}")
_KEY = re.compile(r"[A-Za-z_][A-Za-z0-9_]{0,99}")
MAX_NAME_LENGTH = 200


def validate_name(name: object, what: str = "name") -> str:
    """Return ``name`` if it is a valid catalog name, else raise :class:`InvalidNameError`.

    Parameters
    ----------
    name : object
        The candidate; anything but a ``str`` is refused.
    what : str
        What the name is for ("dataset", "artifact", "tag"), used in the message.
    """
    if not isinstance(name, str):
        raise InvalidNameError(f"{what} name must be a string, got {type(name).__name__}")
    if not _NAME.fullmatch(name) or ".." in name:
        raise InvalidNameError(
            f"invalid {what} name {name!r}: use letters, digits and _ - . + "
            f"(starting with a letter, digit or _, at most {MAX_NAME_LENGTH} characters, no '..')"
        )
    return name


def validate_tag(tag: object) -> str:
    """Validate a tag name: a catalog name that is not all digits (digits mean a version)."""
    tag = validate_name(tag, "tag")
    if tag.isdigit():
        raise InvalidNameError(f"invalid tag name {tag!r}: all-digit names are versions")
    return tag


def validate_key(key: object, what: str = "key") -> str:
    """Validate a metadata or parameter key used in a filter (an identifier)."""
    if not isinstance(key, str) or not _KEY.fullmatch(key):
        raise InvalidNameError(
            f"invalid {what} {key!r}: use an identifier (letters, digits, _; not starting with a digit)"
        )
    return key


def sanitize_name(text: str) -> str:
    """Turn arbitrary text (a file stem) into a valid catalog name, or raise if nothing is left."""
    cleaned = re.sub(r"[^A-Za-z0-9_.+-]+", "_", text)
    cleaned = re.sub(r"\.{2,}", ".", cleaned).lstrip(".-+")[:MAX_NAME_LENGTH]
    return validate_name(cleaned or "_", "artifact")
