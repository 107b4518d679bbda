"""A fault for the store tests, installed in the workers through the worker hook
(``SATBAKE_WORKER_HOOK``, :func:`satbake.service.batch.run_worker_hook`), as
``tests/helpers/faults.py`` does for local folders.

``SATBAKE_FAULT_STORE_SLOW=SECONDS``: when a bake is published into ``OUT/<name>/`` on a store,
sleep after the first file is uploaded under its staging prefix, so the prefix is half written
(``satbake.service.stores._publish``).  The tests kill the worker then.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from typing import Any

from satbake.service import stores

HOOK = "tests.helpers.store_faults:install"
SLOW = "SATBAKE_FAULT_STORE_SLOW"


def env(slow: float) -> dict[str, str]:
    """The environment that installs the fault in the workers."""
    return {"SATBAKE_WORKER_HOOK": HOOK, SLOW: str(slow)}


def install() -> None:
    """Wrap ``stores._publish`` in this process (the worker hook)."""
    original = stores._publish

    def publish(
        fs: Any,
        dest: str,
        token: str,
        names: list[str],
        put: Callable[..., None],
        last: str = stores.MANIFEST,
    ) -> None:
        slow = float(os.environ.get(SLOW) or 0)
        first = [True]

        def slow_put(name: str, target: str) -> None:
            put(name, target)
            if first[0] and last == stores.MANIFEST and slow > 0:  # OUT's staging, not the cache's
                first[0] = False
                time.sleep(slow)

        original(fs, dest, token, names, slow_put, last)

    stores._publish = publish
