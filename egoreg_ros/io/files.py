"""Files: the user-input error every reader raises, the guard every CSV reader goes through,
and atomic writes (a file is whole or absent)."""
from __future__ import annotations

import csv
import os
import tempfile
from pathlib import Path


class InputError(ValueError):
    """Bad user input (missing file, unreadable image, empty folder...): reported, not a traceback."""


def read_csv_file(path, what: str, read, error=InputError):
    """``read(path)`` for a CSV file of kind ``what`` ("cameras", "poses", "labels"), with the
    one set of messages for a missing file, a binary (non UTF-8) one and one that is not CSV,
    raised as ``error``."""
    path = Path(path)
    if not path.is_file():
        raise error(f"{what} file not found: {path}")
    try:
        return read(path)
    except UnicodeDecodeError:
        raise error(f"{path}: not a {what} file (binary or not UTF-8 text)") from None
    except csv.Error as exc:
        raise error(f"{path}: not a {what} file ({exc})") from None


def atomic_write_text(path, text: str) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix="." + path.name + ".", suffix=".tmp")
    try:
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the file the usual mode
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask
