"""Typed errors of the ingest package.

Every error names the file (``source``), where in it (``line``, 1-based, or ``offset`` in
bytes) and what was expected, so a user can open the file at the right place.
"""

from __future__ import annotations

# Messages quote what they found; a hostile file must not get its content echoed whole into
# terminals and run records.
MAX_MESSAGE_CHARS = 500


class IngestError(Exception):
    """Base class of every error raised while reading or converting input files.

    Parameters
    ----------
    message : str
        What is wrong and what was expected.
    source : str, optional
        The file (or other source name) being read.
    line : int, optional
        1-based line number in ``source``.
    offset : int, optional
        Byte offset in ``source``, for binary formats.
    """

    def __init__(self, message: str, *, source: str | None = None, line: int | None = None,
                 offset: int | None = None):
        if len(message) > MAX_MESSAGE_CHARS:
            message = message[:MAX_MESSAGE_CHARS] + "..."
        self.message = message
        self.source = source
        self.line = line
        self.offset = offset
        super().__init__(str(self))

    def __str__(self) -> str:
        where = self.source or "<input>"
        if self.line is not None:
            where += f":{self.line}"
        elif self.offset is not None:
            where += f" (byte {self.offset})"
        return f"{where}: {self.message}"

    def __reduce__(self):  # keep the fields when dask ships the error between processes
        return (_rebuild, (type(self), self.message, self.source, self.line, self.offset))


def _rebuild(cls, message, source, line, offset):
    return cls(message, source=source, line=line, offset=offset)


class BvhSyntaxError(IngestError):
    """The HIERARCHY section (or the MOTION header) does not follow the BVH grammar."""


class BvhDataError(IngestError):
    """The MOTION data: wrong value counts, non-numeric, NaN/inf values, frame count mismatch."""


class NotTextError(IngestError):
    """The file is binary or not decodable as text."""


class UnsupportedError(IngestError):
    """Valid input using a feature this reader refuses (documented where it applies)."""


class DeepMimicError(IngestError):
    """A DeepMimic motion clip that is not of the humanoid3d layout."""


class SegFileError(IngestError):
    """A manual segmentation (``.seg``) file that does not parse."""


class MotionError(IngestError):
    """Invalid in-memory motion data (shapes, units, joint names) or a bad normalization option."""


class ManifestError(IngestError):
    """A sidecar manifest (TSV/CSV of labels) that does not parse."""


class SessionError(IngestError):
    """A capture-session MCAP file is unusable."""


class SessionTruncatedError(SessionError):
    """The file ends before its records do (a cut-off copy or an unfinished recording)."""


class SessionCorruptError(SessionError):
    """Bad magic, a CRC mismatch, a record or message that does not parse."""


class MissingCalibrationError(SessionError):
    """A camera without its calibration, pose or background frames."""


class UnknownEncodingError(SessionError):
    """An image format, raw encoding, schema or distortion model pdbv does not read."""


class SessionMismatchError(SessionError):
    """Images whose size differs from the calibration, time stamps that do not increase, no complete frame set."""
