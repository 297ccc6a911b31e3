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
# the verdict's open-loop cache (cosim.open_loop_cache) of this session only: a run of the suite neither reads what
# an earlier run or the user's runs left in build/open_loop, nor leaves anything there
_OPEN_LOOP_CACHE = None
if "COSIM_OPEN_LOOP_CACHE" not in os.environ:
    import tempfile
    _OPEN_LOOP_CACHE = os.environ["COSIM_OPEN_LOOP_CACHE"] = tempfile.mkdtemp(prefix="cosim-test-open-loop-")


def pytest_unconfigure(config):
    if _OPEN_LOOP_CACHE:
        import shutil
        shutil.rmtree(_OPEN_LOOP_CACHE, ignore_errors=True)


@pytest.fixture
def frozen_heap():
    gc.collect()
    gc.freeze()
    yield
    gc.unfreeze()


#: test files that time real processes and sockets on the wall clock: under ``make test`` (pytest-xdist) they run
#: one at a time on one worker, so two of them never load the cores against each other; every other file keeps
#: its tests together on one worker (its module fixtures computed once), as ``--dist loadfile`` would
WALL_CLOCK = ("tests/hil/", "tests/channel/test_udp_forwarder.py", "tests/channel/test_attack.py",
              "tests/cli/test_process_group.py")


def pytest_collection_modifyitems(config, items):
    for item in items:
        path = item.nodeid.split("::")[0]
        item.add_marker(pytest.mark.xdist_group("wall-clock" if path.startswith(WALL_CLOCK) else path))
