"""Opening a file that comes from outside (a client, a command line) without trusting what it is.

One home for the check the payload loader and the recording readers both make: a regular
file only, after links are resolved, opened without ever blocking (a FIFO without a writer
would block the reader forever, ``/dev/zero`` would never end).
"""
from __future__ import annotations

import os
import stat

from avis.errors import InputError


class NotRegularFile(InputError):
    """The path is not a regular file (or cannot be opened); ``reason`` says what it is.

    Parameters
    ----------
    reason : str
        What is wrong, without the path (callers put it in their own located error).
    """

    def __init__(self, reason: str) -> None:
        self.reason = reason
        super().__init__(reason)


def open_regular_fd(path: str | os.PathLike, what: str) -> int:
    """A file descriptor of a regular file, opened for reading, blocking reads restored.

    Parameters
    ----------
    path : str or PathLike
        The file; links are followed (a link to a device is a device).
    what : str
        What the file should be, for the message (``a payload``, ``a recording``).

    Returns
    -------
    int
        The descriptor; the caller owns it.

    Raises
    ------
    NotRegularFile
        When it cannot be opened, or is a FIFO, a device, a directory or a socket.
    """
    try:
        # O_NONBLOCK: opening a FIFO without a writer returns at once instead of waiting.
        fd = os.open(os.fspath(path),
                     os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0) | getattr(os, "O_NOCTTY", 0))
    except OSError as exc:
        raise NotRegularFile(f"cannot read file: {exc.strerror or exc}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            kind = ("a FIFO" if stat.S_ISFIFO(st.st_mode) else "a device" if stat.S_ISCHR(st.st_mode)
                    or stat.S_ISBLK(st.st_mode) else "a directory" if stat.S_ISDIR(st.st_mode)
                    else "a socket" if stat.S_ISSOCK(st.st_mode) else "not a regular file")
            raise NotRegularFile(f"is {kind}: {what} must be a regular file")
        os.set_blocking(fd, True)
        return fd
    except BaseException:
        os.close(fd)
        raise
