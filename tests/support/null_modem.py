"""A null-modem cable between two pty devices, for serial HIL tests without socat."""

import os
import select
import threading
import tty


class NullModem:
    """Two pty pairs joined master to master: ``a`` and ``b`` are real tty devices wired
    to each other like a null-modem cable (what socat would make), without socat."""

    def __init__(self) -> None:
        self._fds = [os.openpty(), os.openpty()]
        for master, slave in self._fds:
            tty.setraw(slave)
        self.a, self.b = (os.ttyname(slave) for _, slave in self._fds)
        self._stop = os.pipe()
        self._thread = threading.Thread(target=self._pump, daemon=True)
        self._thread.start()

    def _pump(self) -> None:
        (ma, _), (mb, _) = self._fds
        peer = {ma: mb, mb: ma}
        while True:
            ready, _, _ = select.select([ma, mb, self._stop[0]], [], [])
            if self._stop[0] in ready:
                return
            for fd in ready:
                try:
                    data = os.read(fd, 65536)
                except OSError:  # EIO while the device is not open on the slave side
                    continue
                view = memoryview(data)
                while view:
                    view = view[os.write(peer[fd], view):]

    def close(self) -> None:
        os.write(self._stop[1], b"x")
        self._thread.join()
        for pair in self._fds:
            for fd in pair:
                os.close(fd)
        os.close(self._stop[0])
        os.close(self._stop[1])
