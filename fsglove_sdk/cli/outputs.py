"""Output files of the writing commands: never onto an input, never over a file without ``--force``.

``check_output`` refuses an output that is one of the command's inputs (the same
inode, so hard links, symlinks and ``./x`` spellings count), a directory, or an
existing file without ``--force``. ``PendingOutput`` writes next to the target
under a hidden temporary name and renames it over the target only when asked,
so a failed or replaced write never leaves half a file at the target's name.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterable
from pathlib import Path

from fsglove_sdk.cli.main import CliError


def _identity(path: Path) -> tuple[int, int] | None:
    try:
        st = path.stat()
    except OSError:
        return None
    return st.st_dev, st.st_ino


def input_paths(specs: Iterable[str]) -> list[Path]:
    """Files named inside source or tracker specs (``replay:rec.mcap,speed=max``, ``serial:glove.toml``).

    Every token between ``:``, ``,``, ``?``, ``&`` and ``=`` that names an existing
    file counts: the writer must not destroy it whatever the spec's syntax.
    """
    out = []
    for spec in specs:
        token = ""
        for ch in spec + ",":
            if ch in ":,?&=":
                if token and Path(token).is_file():
                    out.append(Path(token))
                token = ""
            else:
                token += ch
        if Path(spec).is_file():
            out.append(Path(spec))
    return out


def check_output(path: Path, inputs: Iterable[Path], force: bool) -> None:
    """``CliError`` when writing ``path`` would destroy an input or, without ``force``, an existing file."""
    target = _identity(path)
    if target is None:
        if not path.parent.is_dir() and str(path.parent) != "":
            raise CliError(f"{path}: directory {path.parent} does not exist")
        return
    for source in inputs:
        if _identity(source) == target:
            raise CliError(f"{path} is also an input ({source}); writing it would destroy what is being read. "
                           "Choose another output file")  # fmt: skip
    if path.is_dir():
        raise CliError(f"{path} is a directory; give a file name")
    if not force:
        raise CliError(f"{path} exists; pass --force to replace it")


class PendingOutput:
    """A hidden temporary file beside ``target``, renamed onto it by ``commit`` or removed by ``discard``.

    The temporary name keeps ``target``'s suffix, so writers that look at the suffix see the same one.
    """

    def __init__(self, target: Path) -> None:
        self.target = Path(target)
        fd, name = tempfile.mkstemp(dir=self.target.parent or Path("."), prefix=f".{self.target.stem}.partial-",
                                    suffix=self.target.suffix)  # fmt: skip
        os.close(fd)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(name, 0o666 & ~umask)  # mkstemp makes it 0600; the result gets the usual permissions
        self.path = Path(name)
        self._done = False

    def commit(self) -> Path:
        """Move the written file onto the target (atomic on one file system). Idempotent."""
        if not self._done:
            self._done = True
            os.replace(self.path, self.target)
        return self.target

    def discard(self) -> None:
        """Remove the temporary file; the target is left as it was. Idempotent."""
        if not self._done:
            self._done = True
            try:
                self.path.unlink()
            except FileNotFoundError:
                pass
