"""Every loaded BLAS held at one thread for a block of code (``with ONE_THREAD_BLAS: …``).

The matrices of identification are tall and thin (6N × ≤ 50) and the kernel's products small:
there OpenBLAS threads cost more than they give (measured 3–10× slower on 2 busy cores, and the
batched kernel up to 9× slower at 10 000 configurations). The libraries are found by threadpoolctl
(~0.1 ms a scan), scanned again only when modules were imported since the last scan (a new module
may have loaded another BLAS); nested blocks cost a counter.
"""
from __future__ import annotations

import sys
import threading


class OneThreadBLAS:
    """Every loaded BLAS held at one thread inside the block, restored after. The loaded
    libraries are scanned (threadpoolctl, ~0.1 ms) again only when modules were imported since
    the last scan (a new module may have loaded another BLAS)."""

    def __init__(self):
        self._libs, self._modules, self._saved, self._depth = [], -1, [], 0
        self._lock = threading.Lock()

    def __enter__(self):
        with self._lock:
            self._depth += 1
            if self._depth > 1:      # nested (or another thread's block): the outermost restores
                return self
            self._hold()
        return self

    def _hold(self):
        if len(sys.modules) != self._modules:
            from threadpoolctl import ThreadpoolController
            self._libs = ThreadpoolController().select(user_api="blas").lib_controllers
            self._modules = len(sys.modules)
        self._saved = []
        for lib in self._libs:
            n = lib.get_num_threads()
            if n != 1:
                lib.set_num_threads(1)
                self._saved.append((lib, n))

    def rescan(self) -> None:
        """Scan the loaded libraries again at the next block: call after loading a BLAS without
        an import (``ctypes.CDLL``), which the module count does not show."""
        with self._lock:
            self._modules = -1

    def __exit__(self, *exc):
        with self._lock:
            self._depth -= 1
            if not self._depth:
                for lib, n in self._saved:
                    lib.set_num_threads(n)
                self._saved = []
        return False


ONE_THREAD_BLAS = OneThreadBLAS()
