"""Test-session setup: single-threaded OpenBLAS before numpy is imported (see cosim/__init__.py), and the
``frozen_heap`` fixture for tests whose forwarder threads are timed.

Link forwarders run as threads of the pytest process, whose heap holds what every earlier test left
behind (~200 000 objects: a full garbage collection takes 120–140 ms here), and a collection stops those
threads: real latency on a link that tests time to a fraction of a knot (seen in CI as 88 ms on one
frame). Freezing the heap before the test leaves the collector only the test's own objects; ``run_hil``
does the same for its own forwarders."""
import gc
import os

import pytest

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


@pytest.fixture
def frozen_heap():
    gc.collect()
    gc.freeze()
    yield
    gc.unfreeze()
