"""Test doubles shared by the bag and recorder tests."""

import errno
import os
from pathlib import Path


class FullDisk:
    """File object that fails with ENOSPC once ``limit`` bytes have been written."""

    def __init__(self, path: Path, limit: int) -> None:
        self._fh = open(path, "xb")  # noqa: SIM115
        self._limit = limit
        self.written = 0

    def write(self, data: bytes) -> int:
        if self.written + len(data) > self._limit:
            room = self._limit - self.written
            if room > 0:  # a short write, then the disk is full
                self._fh.write(bytes(data[:room]))
                self.written += room
            self._fh.flush()
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self.written += len(data)
        return self._fh.write(data)

    def tell(self) -> int:
        return self.written

    def flush(self) -> None:
        self._fh.flush()

    def fileno(self) -> int:
        return self._fh.fileno()

    def close(self) -> None:
        self._fh.close()
