"""The process-wide executor (core.parallel.default_executor) ends its workers at interpreter exit: a Python that
used it exits without the "Exception ignored in ... weakref_cb" lines a torn-down pool printed on stderr."""

from __future__ import annotations

import os
import subprocess
import sys

from tests.cli_helpers import REPO

#: a child interpreter that maps two tasks on the default executor, then keeps the executor's module and the pool's
#: (imported after it, so torn down before it) alive into the interpreter's module teardown: a daemon thread holds
#: them, as a pytest-xdist worker's modules are held
CHILD = """
import math, threading
import core.parallel
import concurrent.futures.process
print(core.parallel.default_executor().map(math.sqrt, [(0,), (1,)], [4.0, 9.0]))
forever = threading.Event()
def hold(module=core.parallel, pool_module=concurrent.futures.process):
    forever.wait()
threading.Thread(target=hold, daemon=True).start()
"""


def test_an_interpreter_that_used_the_default_executor_exits_quietly():
    env = dict(os.environ, PYTHONPATH=str(REPO))
    done = subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True, timeout=300, cwd=REPO,
                          env=env)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[2.0, 3.0]"
    assert done.stderr == "", done.stderr
