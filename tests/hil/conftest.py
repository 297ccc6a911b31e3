"""HIL tests run link forwarders as threads of the pytest process, whose heap holds what every earlier
test left behind (~200 000 objects: a full garbage collection takes 120–140 ms here), and a collection
stops those threads: real latency on a link these tests time to a fraction of a knot (seen once in CI
as 88 ms on one frame). Freezing the heap before each test leaves the collector only the test's own
objects; ``run_hil`` does the same for its own forwarders."""
import gc

import pytest


@pytest.fixture(autouse=True)
def frozen_heap():
    gc.collect()
    gc.freeze()
    yield
    gc.unfreeze()
