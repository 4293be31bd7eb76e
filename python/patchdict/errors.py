"""The exceptions patchdict raises, one class per kind of the library's error.

Every one is a :class:`PatchdictError`. Its message is the library's own, word for word
(the one ``patchdict`` prints after ``error:``), so it names the file and, where there is
one, the byte, line or record at fault. The attributes carry the same values:

========================  ====================================  =========================
class                     raised for (the Rust ``Error`` kind)  extra attributes
========================  ====================================  =========================
:class:`InputError`       ``Malformed``, ``Las``: a file is     ``byte``, ``line``,
                          not what its format requires          ``record`` (where known)
:class:`TruncatedError`   ``Truncated``: fewer points than the  ``counted``, ``read``,
                          header promises                       ``expected``
:class:`IoError`          ``Io``: cannot open, read or write    ``errno``, ``strerror``,
                          (also an :class:`OSError`)            ``filename``, ``what``
:class:`ParquetError`     ``Parquet``: reading or writing a
                          Parquet or Arrow file failed
:class:`BusyError`        ``Busy``: another patchdict holds     ``lock``
                          the output folder
:class:`ParamError`       ``Param``: a parameter with a value   ``key``, ``value``,
                          it cannot take (a :class:`ValueError`) ``expected``
:class:`MismatchError`    ``Mismatch``: the output folder holds ``what``,
                          work made with other parameters       ``differences``
:class:`UsageError`       ``Usage``: a bad config or call
                          (a :class:`ValueError`)
:class:`InternalError`    ``Internal``: a bug or an
                          environment failure
========================  ====================================  =========================

Every instance also has ``kind`` (the Rust variant's name, e.g. ``"Malformed"``), ``path``
(the file or folder involved, or ``None``), ``input_error`` (True where the command line
would exit with status 2: the input's fault, not the machine's) and, when a stage of
:func:`patchdict.run` failed, ``run`` and ``stage`` (else ``None``): the class is then the
stage's own error's, and the message starts with ``in run "NAME", stage STAGE:``.

Warnings the library gives while it works (a file without a CRS, a resumed run) are
issued with :func:`warnings.warn` as :class:`PatchdictWarning` when the call returns.
"""

from __future__ import annotations


class PatchdictError(Exception):
    """The base of every error patchdict raises; ``str(e)`` is the library's message."""

    kind: str = "Other"
    path: str | None = None
    input_error: bool = False
    run: str | None = None
    stage: str | None = None

    def __str__(self) -> str:
        # OSError's own __str__ would rebuild the message from errno and filename.
        return str(self.args[0]) if self.args else ""


class InputError(PatchdictError):
    """An input file is not what its format requires (``Malformed``, ``Las``)."""

    byte: int | None = None
    line: int | None = None
    record: tuple[str, int] | None = None


class TruncatedError(InputError):
    """A file's points end before the count its header promises (``Truncated``)."""

    counted: str = "point"
    read: int = 0
    expected: int = 0


class IoError(PatchdictError, OSError):
    """A file could not be opened, read or written (``Io``); ``errno`` is the OS's."""

    what: str = ""


class ParquetError(PatchdictError):
    """Reading or writing a Parquet or Arrow file failed (``Parquet``)."""


class BusyError(PatchdictError):
    """Another running patchdict holds the output folder's lock (``Busy``)."""

    lock: str | None = None


class ParamError(PatchdictError, ValueError):
    """A parameter has a value it cannot take (``Param``): ``key = value: expected ...``."""

    key: str = ""
    value: str = ""
    expected: str = ""


class MismatchError(PatchdictError):
    """An output folder holds work made with other parameters or inputs (``Mismatch``).

    ``differences`` lists ``(key, recorded, now)`` for each parameter that differs.
    """

    what: str = ""
    differences: list[tuple[str, str, str]] = []


class UsageError(PatchdictError, ValueError):
    """A config, or a call, that cannot be carried out as given (``Usage``)."""


class InternalError(PatchdictError):
    """A bug or an environment failure that is not the input's fault (``Internal``)."""


class PatchdictWarning(UserWarning):
    """Something the library reported that does not stop the work."""


_CLASSES: dict[str, type[PatchdictError]] = {
    "Io": IoError,
    "Malformed": InputError,
    "Las": InputError,
    "Truncated": TruncatedError,
    "Parquet": ParquetError,
    "Busy": BusyError,
    "Param": ParamError,
    "Mismatch": MismatchError,
    "Usage": UsageError,
    "Internal": InternalError,
}


def _from_native(kind: str, message: str, attrs: dict) -> PatchdictError:
    """Builds the exception for a library error; called by the native module."""
    cls = _CLASSES.get(kind, PatchdictError)
    e = cls(message)
    e.kind = kind
    for k, v in attrs.items():
        if k in ("path", "lock") and v is not None:
            v = str(v)
        setattr(e, k, v)
    if isinstance(e, OSError):
        # OSError's own fields, for code that handles any OSError (its message stays ours).
        e.filename = e.path
    return e
