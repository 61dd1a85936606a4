"""What a path a user names is, when it is not a regular file to read: a missing file, a
folder, a FIFO, a device, a socket, a symbolic link that loops or points nowhere.  Reading
a FIFO or a device would block or never end; each gets its own one line."""
import errno
import os
import stat

from .errors import PreintError


def not_regular(path):
    """What is at ``path`` (``"missing"``, ``"a folder"``, ...), or None for a regular file."""
    try:
        mode = os.stat(path).st_mode
    except OSError as e:
        if e.errno == errno.ELOOP:
            return "a symbolic link that loops"
        if os.path.lexists(path):
            return "a symbolic link to nothing" if os.path.islink(path) else f"unreadable ({e.strerror})"
        return "missing"
    if stat.S_ISREG(mode):
        return None
    for test, what in ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a FIFO"),
                       (stat.S_ISCHR, "a device"), (stat.S_ISBLK, "a device"), (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return what
    return "not a regular file"


def problem(name, path, shown=None):
    """The one line for ``path`` (``shown``: as the message names it) when it is not a regular
    file, or None: "NAME: file not found: PATH", or "NAME: PATH is a folder, not a file"."""
    what = not_regular(path)
    if what is None:
        return None
    shown = path if shown is None else shown
    return f"{name}: file not found: {shown}" if what == "missing" else f"{name}: {shown} is {what}, not a file"


def check_file(name, path, shown=None):
    """Raise ``problem``'s line, if there is one."""
    line = problem(name, path, shown)
    if line:
        raise PreintError(line)
